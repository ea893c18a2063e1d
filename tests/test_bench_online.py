"""`curiojax bench online`: the batch references are fit on exactly the samples the tau = inf run
labelled (its ordering's first k), on its ReliefF features scaled as the grid scales them; the JSON's
differences are online - reference; bad input is one line and exit code 2."""
import dataclasses
import json

import jax
import numpy as np
import pytest

from curiojax import cli
from curiojax.benchmarks import online
from curiojax.data.file import LearnData
from curiojax.learning import grid

N_POOL, N_TEST, D, NB, KS, M = 300, 200, 30, 20, (40, 80), 10


def _arrays(n: int, seed: int = 0):
    """(n, D) features around a large common offset (what "pool" scaling takes off) and 2 actions, each a
    noisy threshold of its own 3 features."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, D)).astype(np.float32) + 100.0
    y = np.stack([X[:, 3 * a:3 * a + 3].sum(1) - 300.0 + 0.3 * rng.normal(size=n) > 0 for a in range(2)])
    return X, y.astype(np.int32)


@pytest.fixture(scope="module")
def run():
    X, y = _arrays(N_POOL + N_TEST)
    data = LearnData.create(X[:N_POOL], y[:, :N_POOL], X[N_POOL:], y[:, N_POOL:])
    cfg = online.grid_config(N_POOL, D, NB, 2, KS, scaling="pool")
    cfg = dataclasses.replace(cfg, n_select=M)   # fewer than d, so that the features' restriction matters
    return data, cfg, online.compare(data, cfg, jax.random.key(online.KEY))


def test_references_fit_exactly_the_first_k_samples_of_each_ordering(run):
    from sklearn.svm import SVC, LinearSVC
    data, cfg, cmp = run
    X, Y, Xt, Yt = (np.asarray(v) for v in (data.X_train, data.y_train, data.X_test, data.y_test))
    assert cmp.online_inf.shape == cmp.linear_svc.shape == cmp.svc.shape == (2, 2, len(KS))
    assert cmp.labelled_first_k.all()          # the tau = inf run used exactly k candidates at interaction k
    assert cmp.selected.shape == (2, 2, M)
    for o in range(2):   # the orders are the grid's: its ReliefF on their first NB samples is what the grid chose
        boot = cmp.orders[o, :NB]
        again = grid.select_features(jax.numpy.asarray(X[boot]), jax.numpy.asarray(Y[:, boot]), cfg.neighbours, M)
        np.testing.assert_array_equal(np.asarray(again), cmp.selected[:, o])
    # one (action, ordering, k), recomputed from scratch: the pool's mean and std, the first k of ordering o
    a, o, j = 1, 1, len(KS) - 1
    idx, rows = cmp.selected[a, o], cmp.orders[o, :KS[j]]
    mu, sd = X[:, idx].astype(np.float64).mean(0), X[:, idx].astype(np.float64).std(0)
    Z, Zt = (X[:, idx] - mu) / sd, (Xt[:, idx] - mu) / sd
    lin = LinearSVC(loss="hinge", C=cfg.svm.C, tol=1e-5, max_iter=100000, dual=True, random_state=0)
    svc = SVC(kernel="linear", C=cfg.svm.C, tol=1e-4)
    for model, got in ((lin, cmp.linear_svc[a, o, j]), (svc, cmp.svc[a, o, j])):
        want = model.fit(Z[rows], Y[a, rows]).score(Zt, Yt[a])
        assert abs(got - want) <= 1.0 / N_TEST + 1e-9, (model, got, want)   # float32 vs float64 scaling: <= 1 sample
    assert cmp.linear_svc_converged.all() and cmp.svc_converged.all()
    assert cmp.linear_svc.mean() > 0.65 and cmp.svc.mean() > 0.65   # above chance (balanced labels): they learnt


def test_report_json_has_the_fields_and_online_minus_reference(run, tmp_path):
    data, cfg, cmp = run
    src = online.Source("file", "synthetic.npz", "synthetic")
    out = json.loads(json.dumps(online.report(cmp, data, cfg, src, online.command_line(src, cfg, None, "o", None))))
    for k in ("benchmark", "command", "device", "packages", "data", "grid", "references", "interval", "target",
              "target_met", "labelled_first_k", "checkpoints", "per_action", "pairs", "seconds"):
        assert k in out, k
    assert out["benchmark"] == "online" and out["labelled_first_k"] is True
    assert out["command"].startswith("curiojax bench online --dataset synthetic.npz --orderings 2 --n-bootstrap 20")
    assert {"platform", "device_kind"} <= set(out["device"]) and out["packages"]["scikit-learn"]
    assert [c["tau"] for c in out["grid"]["cells"]] == ["inf", 0.5] and out["grid"]["scaling"] == "pool"
    assert [r["k"] for r in out["checkpoints"]] == list(KS) and len(out["per_action"]) == 2
    for j, r in enumerate(out["checkpoints"]):
        for f in online.REFERENCES:
            d = r["difference"][f]
            diff = cmp.online_inf[..., j] - getattr(cmp, f)[..., j]
            assert d["pairs"] == 4 and d["mean"] == pytest.approx(diff.mean(), abs=1e-12)
            assert d["median"] == pytest.approx(np.median(diff), abs=1e-12)
            assert d["ci95_low"] <= d["mean"] <= d["ci95_high"]
            assert r[f] == pytest.approx(getattr(cmp, f)[..., j].mean())
        better = max(online.REFERENCES, key=lambda f: r[f])
        assert r["better_reference"] == better
        assert r["target_met"] == (abs(r["difference"][better]["mean"]) <= online.TARGET + 1e-9)
    assert out["target_met"] == all(r["target_met"] for r in out["checkpoints"])
    a1 = out["per_action"][1]["checkpoints"][0]["difference"]["svc"]
    assert a1["pairs"] == 2 and a1["mean"] == pytest.approx((cmp.online_inf[1, :, 0] - cmp.svc[1, :, 0]).mean())
    assert np.asarray(out["pairs"]["online_inf"]).shape == (2, 2, len(KS))


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    X, y = _arrays(90)
    small = tmp_path / "small.npz"
    np.savez(small, X_train=X[:60], y_train=y[:, :60], X_test=X[60:], y_test=y[:, 60:])
    base = ["bench", "online", "--out-dir", str(tmp_path)]
    cases = [(["--dataset", str(tmp_path / "missing.npz")], "--dataset"),
             (["--dataset", str(small), "--public", "digits"], "--dataset / --public"),
             ([], "--dataset / --public"),
             (["--public", "iris"], "--public"),
             (["--dataset", str(small), "--n-bootstrap", "10", "--checkpoints", "30", "61"], "--checkpoints"),
             (["--dataset", str(small), "--n-bootstrap", "10", "--scaling", "zscore"], "--scaling")]
    for args, flag in cases:
        assert cli.main(base + args) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"curiojax bench: error: {flag}"), (args, err)
    assert not list(tmp_path.glob("online-*.json"))
