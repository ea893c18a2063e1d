"""Sharding (curiojax.infra.shard): on 4 CPU devices the sweep's tables, the grid and a dataset are the same
as on one. The 4 devices need XLA_FLAGS before JAX starts, so they live in a child process
(tests/shard_child.py); the one-device sweep runs here."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from test_sweep import SMALL, _arrays

from curiojax import cli

HERE = Path(__file__).resolve().parent


def test_four_devices_give_the_one_device_results(tmp_path):
    X, y, Xt, yt = _arrays(2)
    npz = tmp_path / "two.npz"
    np.savez(npz, X_train=X, y_train=y, X_test=Xt, y_test=yt)
    toml = tmp_path / "small.toml"
    toml.write_text(SMALL)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    child = subprocess.run([sys.executable, str(HERE / "shard_child.py"), str(npz), str(toml), str(tmp_path / "out4"),
                            str(tmp_path / "cache")], env=env, capture_output=True, text=True, timeout=900)
    assert child.returncode == 0, child.stderr[-3000:]
    report = json.loads(child.stdout.strip().splitlines()[-1])
    assert report == {"devices": 4, "grid_equal": True, "dataset_equal": True}
    assert cli.main(["sweep", str(toml), "--dataset", str(npz), "--out", str(tmp_path / "out1")]) == 0
    for name in ("results.csv", "curves.csv"):
        assert (tmp_path / "out1" / name).read_bytes() == (tmp_path / "out4" / name).read_bytes(), name
    meta = json.loads((tmp_path / "out4" / "meta.json").read_text())
    assert meta["device"]["device_count"] == 4


def _dist_config():
    from curiojax import physics as ph
    from curiojax.data.config import DataConfig
    return DataConfig(train_poses=4, test_poses=2, objects=10, room_size=2.0, batch=4, engine="c",
                      physics=ph.PhysicsConfig(slots=(1, 1, 1)))


DIST = _dist_config()


def test_two_processes_build_the_one_process_dataset(tmp_path):
    """`curiojax --distributed` on one host: two processes (one CPU device each) share every batch's
    poses and its C labels, and each writes the dataset one process alone writes, byte for byte."""
    import socket
    from curiojax.data import build as D
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    kids = [subprocess.Popen([sys.executable, str(HERE / "dist_child.py"), str(i), "2", str(port),
                              str(tmp_path / f"cache{i}")], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True) for i in range(2)]
    outs = [k.communicate(timeout=900) for k in kids]
    for k, (out, err) in zip(kids, outs):
        assert k.returncode == 0, err[-3000:]
    paths = [Path(out.strip().splitlines()[-1]) for out, _ in outs]
    alone = D.build_dataset(DIST, tmp_path / "alone", progress=False)
    assert paths[0].name == paths[1].name == alone.name
    with np.load(alone) as a:
        for p in paths:
            with np.load(p) as b:
                assert sorted(a.files) == sorted(b.files)
                for key in a.files:
                    assert a[key].tobytes() == b[key].tobytes(), key
