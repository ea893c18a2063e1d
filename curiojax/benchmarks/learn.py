"""`curiojax bench learn`: learner-candidates per second of the paper grid, against the loop a user
would write today (skrebate's ReliefF, then scikit-learn's SGDClassifier(loss="hinge").partial_fit with
the same curiosity rule), on synthetic data of the paper's sizes.

A learner-candidate is one candidate of one cell's stream (action x ordering x setting), all stages
counted: ReliefF, bootstrap, stream and test scoring. On an accelerator the whole paper grid runs; on
a CPU one ordering of it (all actions and settings) and the rate is per candidate. The scikit-learn
baseline is timed on one action and ordering, every setting (skrebate once per distinct n_bootstrap,
the online loop once per setting), and its rate extrapolated as a user's loop over all cells, which
calls skrebate once per cell. Without scikit-learn or skrebate the baseline is reported as not measured.
"""
from __future__ import annotations

import dataclasses
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

from curiojax.data.file import LearnData, load_dataset
from curiojax.infra import xla
from curiojax.infra.io import device_info, write_text_atomic
from curiojax.learning.grid import run_grid
from curiojax.learning.grid_config import GridConfig, PAPER_CELLS

FULL = dict(n_pool=3000, n_test=2000, n_features=35_100, n_select=2500, n_actions=7, orderings=10)
QUICK = dict(n_pool=400, n_test=200, n_features=600, n_select=100, n_actions=2, orderings=2)


def synthetic(n_pool: int, n_test: int, n_features: int, n_actions: int, seed: int = 0):
    """Features (n, d) float32 and labels (A, n): each action thresholds a noisy sum of 20 features."""
    rng = np.random.default_rng(seed)
    # Drawn in blocks of rows (the same numbers as one draw), so that no float64 copy of X is ever whole.
    X = np.empty((n_pool + n_test, n_features), np.float32)
    for i in range(0, len(X), 4096):
        X[i:i + 4096] = rng.normal(size=(len(X[i:i + 4096]), n_features))
    cols = rng.choice(n_features, size=(n_actions, 20), replace=False)
    y = np.stack([(X[:, c].sum(1) + 2.0 * rng.normal(size=len(X)) > 0) for c in cols]).astype(np.int32)
    return X[:n_pool], y[:, :n_pool], X[n_pool:], y[:, n_pool:]


def stage_data(dataset: str | None, shape: tuple[int, int, int], actions: list[int]) -> LearnData:
    """The data of the grid's stage benchmarks (bench/grid_stages.py, bench/stream_loops.py): a dataset
    npz, else `synthetic` data of shape (pool, test, features); the labels of `actions` only."""
    if dataset:
        data = load_dataset(dataset).learn_data()
    else:
        data = LearnData.create(*synthetic(*shape, max(actions) + 1))
    idx = np.asarray(actions)
    return LearnData(data.X_train, data.y_train[idx], data.X_test, data.y_test[idx])


def same_sums(stage):
    """A grid stage jitted on its own, compiled as the grid is (`xla.SAME_SUMS`)."""
    return jax.jit(stage, static_argnames="cfg", compiler_options=xla.SAME_SUMS)


def time_jax(data: LearnData, cfg: GridConfig) -> dict:
    key = jax.random.key(0)
    t0 = time.perf_counter()
    jax.block_until_ready(run_grid(data, cfg, key))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = jax.block_until_ready(run_grid(data, cfg, jax.random.key(1)))
    run = time.perf_counter() - t0
    a, n = data.y_train.shape
    cells = a * cfg.orderings * len(cfg.cells)
    return dict(cells=cells, actions=a, orderings=cfg.orderings, settings=len(cfg.cells),
                compile_and_first_run_s=first, run_s=run, candidates_per_s=cells * n / run,
                mean_accuracy_at_last_report=float(np.asarray(res.accuracy)[..., -1].mean()))


def _sklearn_cell(X, y, X_test, y_test, n_bootstrap, tau, m, k, report_at, rng):
    """One cell the way a user writes it; returns (ReliefF seconds, stream seconds, test accuracy at the
    last report count reached)."""
    from sklearn.linear_model import SGDClassifier
    from skrebate import ReliefF

    order = rng.permutation(len(X))
    X, y = X[order], y[order]
    t0 = time.perf_counter()
    top = ReliefF(n_neighbors=k, n_features_to_select=m).fit(X[:n_bootstrap], y[:n_bootstrap]).top_features_[:m]
    t1 = time.perf_counter()
    Xs = X[:, top]
    mu, sd = Xs[:n_bootstrap].mean(0), Xs[:n_bootstrap].std(0)
    sd[sd < 1e-6] = 1.0
    Xs, Xt = (Xs - mu) / sd, (X_test[:, top] - mu) / sd
    clf = SGDClassifier(loss="hinge")
    for _ in range(20):  # "to convergence" on the bootstrap set, as epochs of partial_fit
        clf.partial_fit(Xs[:n_bootstrap], y[:n_bootstrap], classes=[0, 1])
    count, accuracy = n_bootstrap, None
    for i in range(n_bootstrap, len(Xs)):
        if abs(clf.decision_function(Xs[i:i + 1])[0]) < tau:
            clf.partial_fit(Xs[i:i + 1], y[i:i + 1])
            count += 1
            if count in report_at:
                accuracy = clf.score(Xt, y_test)
    return t1 - t0, time.perf_counter() - t1, accuracy


def time_sklearn(X, y, X_test, y_test, cfg: GridConfig) -> dict:
    try:
        import sklearn  # noqa: F401
        import skrebate  # noqa: F401
    except ImportError as e:
        return dict(measured=False, reason=f"{e.name} is not installed")
    rng = np.random.default_rng(0)
    relief_s, stream_s, accuracy = {}, [], []
    for s in cfg.cells:
        r, t, a = _sklearn_cell(X, y[0], X_test, y_test[0], s.n_bootstrap, s.tau, cfg.n_select, cfg.neighbours,
                             set(cfg.checkpoints), rng)
        relief_s.setdefault(s.n_bootstrap, r)
        stream_s.append(t)
        accuracy.append(a)
    # A user's loop runs skrebate in every cell; cells of one setting cost the same across actions/orderings.
    per_cell = [relief_s[s.n_bootstrap] + t for s, t in zip(cfg.cells, stream_s)]
    n = len(X)
    return dict(measured=True, timed="1 action x 1 ordering x every setting; extrapolated per candidate",
                skrebate_s_by_n_bootstrap={str(k): v for k, v in relief_s.items()},
                stream_s_by_setting=stream_s, accuracy_at_last_report_reached=accuracy,
                candidates_per_s=len(per_cell) * n / sum(per_cell))


def run(out_dir: str = "results/bench", quick: bool = False, tag: str | None = None) -> int:
    """Times the paper grid and its scikit-learn baseline; writes out_dir/learn-<tag>.json."""
    sizes = QUICK if quick else FULL
    device = jax.devices()[0]
    on_cpu = device.platform == "cpu"
    X, y, X_test, y_test = synthetic(sizes["n_pool"], sizes["n_test"], sizes["n_features"], sizes["n_actions"])
    cfg = GridConfig(cells=PAPER_CELLS, orderings=sizes["orderings"], n_select=sizes["n_select"])
    data = LearnData.create(X, y, X_test, y_test)
    run_cfg = dataclasses.replace(cfg, orderings=1) if on_cpu and not quick else cfg
    jax_fig = time_jax(data, run_cfg)
    grid_s = cfg.orderings * len(cfg.cells) * sizes["n_actions"] * sizes["n_pool"] / jax_fig["candidates_per_s"]
    jax_fig["paper_grid_s"] = grid_s if run_cfg is cfg else None
    jax_fig["paper_grid_s_extrapolated"] = grid_s
    base = time_sklearn(X, y, X_test, y_test, cfg)
    ratio = jax_fig["candidates_per_s"] / base["candidates_per_s"] if base["measured"] else None
    out = dict(
        benchmark="learn", quick=bool(quick),
        device=dict(device_info(), cpu=platform.processor() or platform.machine()),
        sizes=dict(sizes, settings=len(cfg.cells), checkpoints=len(cfg.score_at),
                   reprocess=cfg.svm.reprocess),
        jax=jax_fig, sklearn_loop=base, speedup_vs_sklearn_loop=ratio,
        targets=dict(speedup_vs_sklearn_on_same_cpu=">= 100", paper_grid_on_h100_s="< 1"),
        note=("baseline measured on this machine's CPU; on an accelerator the ratio compares it with the "
              "accelerator" if base["measured"] else "baseline not measured"),
    )
    tag = tag or ("cpu" if on_cpu else "gpu")
    path = write_text_atomic(Path(out_dir) / f"learn-{tag}.json", json.dumps(out, indent=2) + "\n")
    print(f"{path}: {jax_fig['candidates_per_s']:.3g} learner-candidates/s on {device.device_kind}"
          + (f", {ratio:.0f}x the scikit-learn loop" if ratio else ", baseline not measured"))
    return 0
