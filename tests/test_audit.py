"""The learnability audit: the ladder's rungs on planted data (a nonlinear label only the probe reads, a
linear one the SVM reads), its files through `curiojax audit`, and the full ladder of a built dataset."""
import json

import jax
import numpy as np
import pytest
from test_dataset import TINY, fake_path  # noqa: F401 (the module fixture: a built dataset)

from curiojax import audit, cli
from curiojax.data.file import load_dataset
from curiojax.experiment import config


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    """An npz of 600 + 300 samples, 20 features; action 0 = sign(x0 x1) (XOR: no linear model reads it),
    action 1 = x2 > 0.3 (linear)."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(900, 20)).astype(np.float32)
    Y = np.stack([X[:, 0] * X[:, 1] > 0, X[:, 2] > 0.3]).astype(np.int32)
    path = tmp_path_factory.mktemp("planted") / "planted.npz"
    np.savez(path, X_train=X[:600], y_train=Y[:, :600], X_test=X[600:], y_test=Y[:, 600:])
    toml = path.parent / "planted.toml"
    toml.write_text("[learn]\nn_select = 20\nneighbours = 10\n")
    return path, toml


def test_the_ladder_reads_what_each_rung_can(planted, tmp_path):
    path, toml = planted
    out = tmp_path / "audit"
    assert cli.main(["audit", str(toml), "--dataset", str(path), "--out", str(out), "--repeat-poses", "0"]) == 0
    result = json.loads((out / "audit.json").read_text())
    xor, lin = (e["rungs"] for e in result["actions"])
    assert xor["majority"]["balanced_accuracy"] == 0.5 and xor["majority"]["auc"] == 0.5
    assert xor["linear"]["auc"] < 0.65 < 0.85 < xor["probe"]["auc"]           # only the MLP reads XOR
    assert lin["linear"]["accuracy"] > 0.9 and lin["probe"]["auc"] > 0.9
    assert "oracle" not in xor and "repeatability" not in result["actions"][0]   # a plain npz has no rooms
    assert (out / "ladder-action1.png").stat().st_size > 0 and "| probe |" in (out / "audit.md").read_text()


def test_full_ladder_of_a_built_dataset(fake_path):  # noqa: F811
    """Oracle and repeatability need the rooms: a built dataset has them. Its labels are the fake
    labeller's, so only the shapes and ranges are checked here (the oracle itself: tests/test_oracle.py)."""
    ds = load_dataset(fake_path)
    learn = config.parse("[learn]\nn_select = 50\n").learn
    cfg = audit.AuditConfig(repeat_poses=2, probe=audit.ProbeConfig(steps=50, eval_every=10))
    result = audit.run_audit(ds, learn, TINY.physics, cfg, jax.random.key(1))
    assert len(result["actions"]) == len(TINY.physics.angles_deg)
    for e in result["actions"]:
        assert set(e["rungs"]) == set(audit.RUNGS)
        assert all(0 <= s["accuracy"] <= 1 for s in e["rungs"].values())
        r = e["repeatability"]
        assert r["poses"] == 2 and (r["agreement"] is None or 0 <= r["agreement"] <= 1)
        assert sum(k["episodes"] for k in e["per_kind"].values()) == TINY.train_poses + TINY.test_poses
        for name, k in e["per_kind"].items():  # where it was touched: before or after the success distance
            assert name == "none" or k["before"]["episodes"] + k["after"]["episodes"] == k["episodes"]
    assert np.array_equal(np.isnan(ds.train.first_travel), ds.train.first_kind < 0)
    assert set(np.unique(ds.train.first_travel[ds.train.first_kind >= 0])) <= {np.float32(0.05), np.float32(0.5)}
    assert "Repeatability" in audit.audit_md(result, "tiny")
