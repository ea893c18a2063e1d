"""The sweep on a small user dataset: shapes, determinism, chunking, and cells that must agree."""
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from curiojax.data.file import LearnData
from curiojax.infra.errors import ConfigError
from curiojax.learning import grid
from curiojax.learning.grid import run_grid, summary
from curiojax.learning.grid_config import Cell, GridConfig

SETTINGS = (Cell("curious", 20, 0.5), Cell("curious", 40, 0.5), Cell("curious", 40, 0.0),
            Cell("curious", 40, math.inf), Cell("random", 40, math.inf), Cell("lasvm", 20, math.inf))
CFG = GridConfig(cells=SETTINGS, orderings=3, n_select=30, checkpoints=(50, 100, 150), curve_every=25,
                 orderings_per_chunk=2)


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    n, n_test, d = 300, 200, 120
    X = rng.normal(size=(n + n_test, d)).astype(np.float32)
    # Two actions, each decided by its own 4 features.
    y = np.stack([(X[:, 4 * a:4 * a + 4].sum(1) + 0.3 * rng.normal(size=n + n_test) > 0) for a in (0, 1)])
    return LearnData.create(X[:n], y[:, :n], X[n:], y[:, n:])


@pytest.fixture(scope="module")
def result(data):
    return run_grid(data, CFG, jax.random.key(7))


def test_shapes_and_learning(data, result):
    q = len(CFG.score_at)
    assert CFG.score_at == (25, 50, 75, 100, 125, 150)
    assert result.accuracy.shape == (2, 3, len(SETTINGS), q)
    assert result.selected.shape == (2, 3, 2, 30)
    # ReliefF finds each action's own features; the model learns them (LinearSVC on the same selected
    # features and 150 samples scores 0.72-0.94 on these orderings).
    for a in (0, 1):
        assert set(range(4 * a, 4 * a + 4)) <= set(np.asarray(result.selected[a, :, 1]).ravel().tolist())
    acc = np.asarray(result.accuracy[:, :, 3])
    assert acc[..., -1].mean() > 0.7 and acc[..., -1].mean() > acc[..., 0].mean() + 0.05


def test_cells_that_must_agree(result):
    acc = np.asarray(result.accuracy)
    # tau = inf is random selection in stream order: the same runs.
    np.testing.assert_array_equal(acc[:, :, 3], acc[:, :, 4])
    # tau = 0 never interacts after the bootstrap: its curve is the bootstrap model's throughout.
    assert (np.asarray(result.interactions[:, :, 2]) == 40).all()
    assert (acc[:, :, 2] == acc[:, :, 2, :1]).all()
    assert not np.asarray(result.reached[:, :, 2, 1:]).any()
    # Learning stops at the last checkpoint (150): the always-interacting rules stop there, one candidate
    # per interaction; the curious ones read the whole pool before reaching it (or never do: tau = 0).
    cand, inter = np.asarray(result.candidates), np.asarray(result.interactions)
    assert (cand[:, :, 3:] == 150).all() and (inter[:, :, 3:] == 150).all()
    assert (cand[:, :, :3] == 300).all() and (inter[:, :, :3] < 150).all()
    consumed = np.asarray(result.consumed)
    assert (consumed[:, :, 3] == np.maximum(np.array(CFG.score_at), 40)).all()
    assert (consumed[:, :, 0] >= np.array(CFG.score_at)).all()


def test_deterministic(data, result):
    again = run_grid(data, CFG, jax.random.key(7))
    raw = run_grid(data, CFG, jax.random.PRNGKey(7))  # a raw uint32 key: the same draws
    for a, b, c in zip(jax.tree.leaves(result), jax.tree.leaves(again), jax.tree.leaves(raw)):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


def test_a_key_that_is_not_one_is_refused_in_one_line(data):
    with pytest.raises(TypeError, match=r"^key must be a PRNG key, jax.random.key\(seed\) or"):
        run_grid(data, CFG, 7)


def test_finishing_in_groups_steps_each_run_as_all_together(data, result, monkeypatch):
    """A CPU runs each cell's runs in a stream of their own and finishes a checkpoint's models one
    gathered run at a time (`xla.side_by_side`); every run stepping side by side in one stream, as an
    accelerator does, must give the same arrays, bit for bit."""
    from curiojax.infra import xla
    assert xla.side_by_side(len(SETTINGS)) < len(SETTINGS)
    monkeypatch.setitem(xla.SIDE_BY_SIDE, jax.default_backend(), 10**6)
    jax.clear_caches()   # the grid is traced again with the new group size
    together = run_grid(data, CFG, jax.random.key(7))
    monkeypatch.undo()
    jax.clear_caches()
    for a, b in zip(jax.tree.leaves(result), jax.tree.leaves(together)):
        np.testing.assert_array_equal(a, b)


def test_deterministic_and_independent_of_chunking(data, result):
    again = run_grid(data, dataclasses.replace(CFG, orderings_per_chunk=3), jax.random.key(7))
    for a, b in zip(jax.tree.leaves(result), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a, b)
    other = run_grid(data, dataclasses.replace(CFG, orderings_per_chunk=3), jax.random.key(8))
    assert not np.array_equal(other.accuracy, again.accuracy)


def test_summary_is_json_ready(result):
    import json
    s = summary(result, CFG)
    cell = s["cells"][0]
    assert set(cell["at"]) == {50, 100, 150} and len(cell["curve"]) == len(CFG.score_at)
    assert json.loads(json.dumps(s))["cells"][2 * 3]["tau"] == "inf"  # setting 3, action 0


@pytest.mark.parametrize("change, field", [
    (dict(n_select=500), "n_select"),
    (dict(cells=(Cell("curious", 300, 0.5),)), "cells[0].n_bootstrap"),
    (dict(cells=(Cell("greedy", 20, 0.5),)), "cells[0].rule"),
    (dict(cells=(Cell("curious", 20, -1.0),)), "cells[0].tau"),
    (dict(checkpoints=()), "checkpoints"),
])
def test_config_errors_name_the_field(data, change, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        run_grid(data, dataclasses.replace(CFG, **change), jax.random.key(0))


def test_labels_must_be_binary():
    X = np.zeros((10, 3), np.float32)
    with pytest.raises(ConfigError, match="y_train"):
        LearnData.create(X, np.full(10, 2), X, np.zeros(10))


@pytest.mark.parametrize("scaling", ["none", "bootstrap", "pool", "minmax", "center"])
def test_bootstrap_model_matches_svc_under_each_scaling(data, scaling):
    """tau = 0 keeps the bootstrap model: it must be SVC(kernel="linear")'s (the default free bias) on the
    bootstrap set's selected features, as they are ("none") or standardised with the bootstrap set's or
    the whole pool's statistics.
    Features are rescaled by up to 30x and offset so that the scalings give different models."""
    from sklearn.metrics import balanced_accuracy_score, roc_auc_score
    from sklearn.svm import SVC
    rng = np.random.default_rng(1)
    scales = (10.0 ** rng.uniform(-1.0, 1.5, data.X_train.shape[1])).astype(np.float32)
    offsets = (rng.uniform(0.0, 3.0, data.X_train.shape[1]) * scales).astype(np.float32)  # all-positive-ish, as scans
    X, Xt = np.asarray(data.X_train) * scales + offsets, np.asarray(data.X_test) * scales + offsets
    d2 = LearnData.create(X, data.y_train, Xt, data.y_test)
    nb = 40
    cfg = GridConfig(cells=(Cell("curious", nb, 0.0),), orderings=2, n_select=30, checkpoints=(50,),
                     curve_every=50, scaling=scaling)
    key = jax.random.key(3)
    res = run_grid(d2, cfg, key)
    for o in range(2):
        # the grid's ordering o: fold_in(key, o), split, the first half permutes the pool
        perm = np.asarray(jax.random.permutation(jax.random.split(jax.random.fold_in(key, o))[0], X.shape[0]))
        for a in range(2):
            top = np.asarray(res.selected[a, o, 0])
            Zb, Zt = X[perm[:nb]][:, top], Xt[:, top]
            if scaling == "minmax":
                lo, hi = X[:, top].min(0), X[:, top].max(0)
                Zb, Zt = (Zb - lo) / (hi - lo), (Zt - lo) / (hi - lo)
            elif scaling == "center":
                Zb, Zt = Zb - X[:, top].mean(0), Zt - X[:, top].mean(0)
            elif scaling != "none":
                ref = Zb if scaling == "bootstrap" else X[:, top]   # "pool": every candidate, unlabelled
                mu, sd = ref.mean(0), ref.std(0)
                Zb, Zt = (Zb - mu) / sd, (Zt - mu) / sd
            ref = SVC(kernel="linear", C=1.0, tol=1e-6).fit(
                Zb, np.asarray(data.y_train)[a, perm[:nb]])
            ref_acc = float(np.mean(ref.predict(Zt) == np.asarray(data.y_test)[a]))
            assert abs(float(res.accuracy[a, o, 0, 0]) - ref_acc) <= 0.02, (scaling, o, a, ref_acc)
            y_t = np.asarray(data.y_test)[a]   # the other scores of the same model, by scikit-learn
            assert abs(float(res.balanced_accuracy[a, o, 0, 0]) - balanced_accuracy_score(y_t, ref.predict(Zt))) <= 0.03
            assert abs(float(res.auc[a, o, 0, 0]) - roc_auc_score(y_t, ref.decision_function(Zt))) <= 0.03


def test_public_functions_take_raw_and_typed_keys_with_the_same_draws():
    from curiojax.learning import batch_svm
    from curiojax.world import scene as sc
    from curiojax.learning.stream import fit_online
    rng = np.random.default_rng(0)
    X = rng.normal(size=(60, 4)).astype(np.float32) + 5.0
    y = (X[:, 0] > 5.0).astype(np.int32)
    room = lambda k: sc.random_scene(k, sc.SceneConfig(n_objects=8))
    calls = {
        "random_scene": room,
        "random_pose": lambda k: sc.random_pose(k, room(jax.random.key(1))),
        "place_robot": lambda k: sc.place_robot(k, room(jax.random.key(1))),
        "ordering_permutations": lambda k: grid.ordering_permutations(k, 3, 10),
        "fit_online": lambda k: fit_online(jnp.asarray(X), jnp.asarray(y), 10, key=k)[0],
        **{f"SOLVERS[{b}]": (lambda k, b=b: batch_svm.SOLVERS[b](jnp.asarray(X - 5.0), jnp.asarray(y), 1.0, 1e-3, 50, k).w)
           for b in batch_svm.SOLVERS},
    }
    for name, f in calls.items():
        for a, b in zip(jax.tree.leaves(f(jax.random.PRNGKey(3))), jax.tree.leaves(f(jax.random.key(3)))):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
