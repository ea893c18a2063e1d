"""Sharding (curiojax.shard): on 4 CPU devices the sweep's tables, the grid and a dataset are the same
as on one. The 4 devices need XLA_FLAGS before JAX starts, so they live in a child process
(tests/shard_child.py); the one-device sweep runs here."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from curiojax import cli
from test_sweep import SMALL, _arrays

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
