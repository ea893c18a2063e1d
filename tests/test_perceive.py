"""Batched perception and the `curiojax scan` command."""
import os
import subprocess
import sys

import jax
import numpy as np

from curiojax.perception import batch as pc, featurize as ft, scanner as sn
from curiojax.world import scene as sc, scene_json
from curiojax.world.mjcf import reference_ranges

SMALL = pc.PerceptionConfig(scene=sc.SceneConfig(n_objects=30),
                            scanner=sn.ScannerConfig(width=144, height=144, tile=8))


def test_batch_equals_one_episode_at_a_time_and_chunking_changes_nothing():
    key = jax.random.PRNGKey(0)
    big = pc.make_perceive_batch(SMALL, rooms=2, poses_per_room=3, chunk=4)(key)
    tiny = pc.make_perceive_batch(SMALL, rooms=2, poses_per_room=3, chunk=1)(key)
    n_feat = ft.n_features(SMALL.scanner, SMALL.features)
    assert big.features.shape == (2, 3, n_feat) and big.poses.shape == (2, 3, 3)
    np.testing.assert_allclose(np.asarray(big.features), np.asarray(tiny.features), atol=1e-5)
    assert int(big.inexact_rays.sum()) == 0
    # Episode (1, 2) redone alone from the same room and key.
    k_rooms, k_eps = jax.random.split(key)
    scene = jax.tree.map(lambda a: a[1], big.scenes)
    pose, here, feats, _ = jax.jit(pc.perceive, static_argnums=2)(scene, jax.random.split(k_eps, 6)[5], SMALL)
    np.testing.assert_allclose(np.asarray(pose), np.asarray(big.poses[1, 2]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(feats), np.asarray(big.features[1, 2]), atol=1e-5)
    assert np.array_equal(np.asarray(here.valid), np.asarray(big.present[1, 2]))
    def clear(r, p):
        here = jax.tree.map(lambda a: a[r], big.scenes)
        return sc.footprint_clear(sc.Scene(**{**here.__dict__, "valid": big.present[r, p]}), big.poses[r, p])
    assert all(bool(jax.jit(clear)(r, p)) for r in range(2) for p in range(3))


def run_cli(*args):
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run([sys.executable, "-m", "curiojax.cli", *args], capture_output=True, text=True, env=env,
                          timeout=600)


def test_cli_saves_raw_scan_that_mujoco_confirms(tmp_path):
    scene_file = tmp_path / "s.json"
    scene_file.write_text('{"room": {"size": 3.0}, "objects": [{"kind": "cylinder", "size": [0.3, 0.3], '
                          '"xy": [0.9, 0.1], "yaw": 0.4, "lying": true}, {"kind": "sphere", "size": [0.2], "xy": [0.6, -0.5]}]}')
    out = run_cli("scan", "--scene", str(scene_file), "--pose", "-0.5", "0", "0.1", "--noise", "0",
                  "--save", str(tmp_path / "raw.npz"), "--out", str(tmp_path / "pic.png"))
    assert out.returncode == 0, out.stderr
    data = np.load(tmp_path / "raw.npz", allow_pickle=False)
    assert data["ranges"].shape == (720, 720) and data["origins"].shape == (720, 720, 3)
    assert data["dirs"].shape == (720, 720, 3) and float(data["max_range"]) == 8.0
    scene = scene_json.load_scene(scene_file)
    ref = reference_ranges(scene, data["origins"][0, 0].astype(np.float64), data["dirs"].astype(np.float64), 8.0)
    assert np.abs(ref - data["ranges"]).max() < 1e-3
    assert (tmp_path / "pic.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_user_errors_are_one_line_exit_2():
    out = run_cli("scan", "--seed", "1", "--channel", "99", "--out", "x.png")
    assert out.returncode == 2
    lines = [ln for ln in out.stderr.splitlines() if ln.strip() and "warp" not in ln.lower()]
    assert len(lines) == 1 and "--channel" in lines[0] and "Traceback" not in out.stderr
    out = run_cli("scan", "--scene", "/nonexistent.json", "--pose", "0", "0", "0", "--out", "x.png")
    assert out.returncode == 2 and "Traceback" not in out.stderr
