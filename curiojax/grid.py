"""The sweep: actions x orderings x cells (selection rule, n_bootstrap, tau) under one `jit`.

`run_grid(LearnData, GridConfig, key) -> GridResult` (accuracies (A, O, C, Q)). For every ordering (a
random permutation of the candidate pool) and every distinct n_bootstrap, the first n_bootstrap
candidates of the ordering are the bootstrap set, and one (action, bootstrap set) goes through the
stages `select_features` (ReliefF's top m) -> `prepare` (scaled features and the Gram) ->
`learner.bootstrap` -> `learner.stream` (each cell with that n_bootstrap) -> `accuracy`. The models kept
at `GridConfig.score_at` (every `curve_every` interactions and the `checkpoints`) are scored on the test
set at the end, in one product per action and n_bootstrap for all its cells. The batch ceiling
(`curiojax.sweep.batch_ceiling`) runs the same stages once, on the whole pool.

Cells equal in (rule, n_bootstrap, tau) are run once (`distinct_cells`). The features are kept as
rows, (m, n): selecting them copies whole rows. The (action, n_bootstrap) pairs are prepared one after
the other, so that on a CPU each Gram matrix is one unbatched product (a batched one runs far slower
there); an accelerator still batches each over the orderings of a chunk.

Memory: per ordering and action, each distinct n_bootstrap holds the pool's selected features (m, n),
the test set's (m, n_test) and the kernel (n, n), float32; `orderings_per_chunk` orderings are run at
a time (default: as many as fit `memory_budget()`), the chunks one after the other inside the `jit`.

Devices: with several, the orderings are split into equal shares (padded) with `jax.shard_map`, one
share per device, each mapping its own chunks (`curiojax.shard`); an ordering's results do not depend
on the share it fell in.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from curiojax.errors import check
from curiojax import learner, relief, scores, shard


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LearnData:
    """A labelled pool and test set; actions share the features and differ in labels.

    X_train: (n, d) float32 candidate features. y_train: (A, n) int32 labels in {0, 1} (1 = traversable).
    X_test: (n_test, d) float32. y_test: (A, n_test) int32.
    """

    X_train: jax.Array
    y_train: jax.Array
    X_test: jax.Array
    y_test: jax.Array

    @classmethod
    def create(cls, X_train, y_train, X_test, y_test) -> "LearnData":
        """Checked construction; y of shape (n,) is taken as one action."""
        X_train, X_test = np.asarray(X_train, np.float32), np.asarray(X_test, np.float32)
        y_train, y_test = np.atleast_2d(np.asarray(y_train)), np.atleast_2d(np.asarray(y_test))
        check(X_train.ndim == 2 and X_train.shape[0] >= 2, "X_train", "a 2-D array (n >= 2, d)", X_train.shape)
        check(X_test.ndim == 2 and X_test.shape[1] == X_train.shape[1], "X_test",
               f"a 2-D array (n_test, {X_train.shape[1]})", X_test.shape)
        check(bool(np.isfinite(X_train).all() and np.isfinite(X_test).all()), "X_train/X_test",
               "finite", "non-finite values")
        check(y_train.shape[1:] == (X_train.shape[0],), "y_train", f"of shape (A, {X_train.shape[0]})", y_train.shape)
        check(y_test.shape == (y_train.shape[0], X_test.shape[0]), "y_test",
               f"of shape ({y_train.shape[0]}, {X_test.shape[0]})", y_test.shape)
        for name, y in (("y_train", y_train), ("y_test", y_test)):
            check(bool(np.isin(y, (0, 1)).all()), name, "labels in {0, 1}", np.unique(y)[:5].tolist())
        return cls(jnp.asarray(X_train), jnp.asarray(y_train, jnp.int32), jnp.asarray(X_test),
                   jnp.asarray(y_test, jnp.int32))


@dataclasses.dataclass(frozen=True)
class Cell:
    """rule: "curious", "random" or "lasvm" (see `curiojax.learner`). n_bootstrap: bootstrap samples.
    tau: curiosity threshold in margin units (used by "curious" only; inf = interact always)."""

    rule: str = "curious"
    n_bootstrap: int = 50
    tau: float = 0.5


# Fig. 5: n_bootstrap at tau = 0.5; Fig. 6: tau at n_bootstrap = 50 (its tau = 0.5 run repeats one of Fig. 5's).
PAPER_CELLS = (tuple(Cell("curious", nb, 0.5) for nb in (10, 25, 50, 100))
                  + tuple(Cell("curious", 50, t) for t in (0.05, 0.1, 0.5, 1.0, math.inf)))
SCALINGS = ("none", "bootstrap", "pool", "minmax", "center")
BEYOND_CELLS = (Cell("random", 50, math.inf), Cell("lasvm", 50, math.inf))
Setting = Cell  # the older name of a cell


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """cells: the (rule, n_bootstrap, tau) cells. orderings: random orderings of the pool.
    n_select: features kept by ReliefF (m). neighbours: ReliefF hits and misses per sample.
    checkpoints: interaction counts reported; curve_every: learning-curve spacing (interactions).
    svm: the learner's settings. orderings_per_chunk: orderings run at once (None: as fit memory).
    scaling: what the SVM sees of the selected features: "none", the features as they are (metres and
    histogram fractions); "bootstrap", each standardised with the bootstrap set's mean and std; "pool",
    each standardised with the mean and std of the whole candidate pool (its scans, not its labels: the
    candidates are there before the robot acts); "minmax", the pool's range of each mapped onto [0, 1]
    (LIBSVM's svm-scale); "center", the pool's mean taken off, the scale kept. A std (range) below 1e-6
    counts as 1. The measured comparison: docs/design.md, "Feature scaling"."""

    cells: tuple[Cell, ...] = PAPER_CELLS
    orderings: int = 10
    n_select: int = 2500
    neighbours: int = 10
    checkpoints: tuple[int, ...] = (100, 250, 400)
    curve_every: int = 10
    svm: learner.SVMConfig = learner.SVMConfig()
    orderings_per_chunk: int | None = None
    scaling: str = "none"

    @property
    def score_at(self) -> tuple[int, ...]:
        """Sorted interaction counts at which the model is kept and scored."""
        top = max(self.checkpoints)
        return tuple(sorted(set(range(self.curve_every, top + 1, self.curve_every)) | set(self.checkpoints)))

    @property
    def bootstrap_sizes(self) -> tuple[int, ...]:
        """The distinct n_bootstrap values, ascending: one ReliefF selection each per ordering and action."""
        return tuple(sorted({s.n_bootstrap for s in self.cells}))

    def validate(self, data: LearnData) -> None:
        n, d = data.X_train.shape
        check(len(self.cells) >= 1, "cells", "a non-empty tuple of Cell", self.cells)
        for i, s in enumerate(self.cells):
            check(s.rule in learner.RULES, f"cells[{i}].rule", f"one of {sorted(learner.RULES)}", s.rule)
            check(isinstance(s.n_bootstrap, int) and 1 <= s.n_bootstrap < n, f"cells[{i}].n_bootstrap",
                   f"an integer in 1..{n - 1} (the pool has {n} candidates)", s.n_bootstrap)
            check(float(s.tau) >= 0, f"cells[{i}].tau", "in [0, inf]", s.tau)
        check(self.orderings >= 1, "orderings", ">= 1", self.orderings)
        check(1 <= self.n_select <= d, "n_select", f"in 1..{d} (the number of features)", self.n_select)
        check(self.neighbours >= 1, "neighbours", ">= 1", self.neighbours)
        check(len(self.checkpoints) >= 1 and all(int(c) >= 1 for c in self.checkpoints), "checkpoints",
               "a non-empty tuple of interaction counts >= 1", self.checkpoints)
        check(self.curve_every >= 1, "curve_every", ">= 1", self.curve_every)
        check(self.svm.C > 0, "svm.C", "> 0", self.svm.C)
        check(self.svm.reprocess >= 0, "svm.reprocess", ">= 0", self.svm.reprocess)
        check(self.svm.tol > 0, "svm.tol", "> 0", self.svm.tol)
        check(self.svm.bootstrap_steps >= 1, "svm.bootstrap_steps", ">= 1", self.svm.bootstrap_steps)
        check(self.svm.lasvm_candidates >= 1, "svm.lasvm_candidates", ">= 1", self.svm.lasvm_candidates)
        check(self.orderings_per_chunk is None or self.orderings_per_chunk >= 1, "orderings_per_chunk",
               "None or >= 1", self.orderings_per_chunk)
        check(self.scaling in SCALINGS, "scaling", f"one of {', '.join(SCALINGS)}", self.scaling)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GridResult:
    """Axes: A actions, O orderings, S cells (as in GridConfig.cells), Q scored counts (score_at), U distinct
    n_bootstrap (GridConfig.bootstrap_sizes), m selected features.

    accuracy: (A, O, S, Q) float32 test accuracy (fraction) of the model at each checkpoint;
    balanced_accuracy, auc: the same models' balanced accuracy and ROC AUC (`curiojax.scores`; auc NaN
    when the test labels have one class).
    reached: (A, O, S, Q) bool the checkpoint's interaction happened; else the final model was scored.
    consumed: (A, O, S, Q) int32 candidates used (bootstrap included) when the checkpoint was reached.
    interactions, candidates: (A, O, S) int32 totals at the end of the stream.
    selected: (A, O, U, m) int32 ReliefF's features, best first.
    """

    accuracy: jax.Array
    balanced_accuracy: jax.Array
    auc: jax.Array
    reached: jax.Array
    consumed: jax.Array
    interactions: jax.Array
    candidates: jax.Array
    selected: jax.Array


def scale_stats(Z, scaling: str, boot_weights=None, axis: int = 0, xp=jnp):
    """Per-feature offset and scale of a `GridConfig.scaling`: the SVM sees a feature x as
    (x - offset) / scale. Z: the pool's features, samples along `axis` and features along the other.
    boot_weights: (n,) weights of the bootstrap samples, summing to 1 (for "bootstrap"; None: every
    sample alike, as for "pool"). Returns (offset, scale), each (m,); a scale below 1e-6 counts as 1."""
    m = Z.shape[1 - axis]
    if scaling == "none":
        return xp.zeros(m, Z.dtype), xp.ones(m, Z.dtype)
    if scaling == "minmax":
        offset, scale = Z.min(axis), Z.max(axis) - Z.min(axis)
    elif scaling == "center":
        offset, scale = Z.mean(axis), xp.ones(m, Z.dtype)
    else:  # "pool", or "bootstrap" with its samples' weights
        n = Z.shape[axis]
        w = boot_weights if scaling == "bootstrap" and boot_weights is not None else xp.full(n, 1.0 / n, Z.dtype)
        offset = xp.tensordot(w, Z, axes=([0], [axis]))
        dev = Z - (offset[None, :] if axis == 0 else offset[:, None])
        scale = xp.sqrt(xp.tensordot(w, dev ** 2, axes=([0], [axis])))
    return offset, xp.where(scale > 1e-6, scale, 1.0)


def bytes_per_ordering(data: LearnData, cfg: GridConfig) -> int:
    """Rough peak device memory of one ordering (bytes)."""
    (a, n), (n_test, d), m, u = data.y_train.shape, data.X_test.shape, cfg.n_select, len(cfg.bootstrap_sizes)
    kept = a * u * (n * m + n_test * m + n * n)                  # features and kernel of every (action, U)
    prepare_tmp = n * d + 2 * (n * m + n_test * m)              # the ordering's pool, one pair in flight
    stream = a * len(cfg.cells) * (len(cfg.score_at) + 8 + 2 * (1 + cfg.svm.reprocess)) * n
    relief_tmp = 2 * u * max(cfg.bootstrap_sizes) * d
    return 4 * (kept + prepare_tmp + stream + relief_tmp)


def memory_budget() -> int:
    """Bytes a grid may use: 70% of the device's memory where it says, else a quarter of the host RAM."""
    stats = jax.devices()[0].memory_stats() or {}
    if "bytes_limit" in stats:
        return int(0.7 * stats["bytes_limit"])
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 4


def run_grid(data: LearnData, cfg: GridConfig, key: jax.Array, devices=None) -> GridResult:
    """All cells of the sweep; deterministic for a key (an ordering's results do not depend on chunking).

    devices: the orderings are split over these (default: every visible device, `curiojax.shard`);
    with one device the grid runs unsharded. The result does not depend on the number of devices."""
    cfg.validate(data)
    devices = shard.device_list(devices)
    if cfg.orderings_per_chunk is None:
        fit = max(1, memory_budget() // bytes_per_ordering(data, cfg))
        cfg = dataclasses.replace(cfg, orderings_per_chunk=min(shard.shares(cfg.orderings, len(devices)), fit))
    if len(devices) == 1:
        return _run_grid(data, cfg, key)
    return shard.to_host(_run_grid(data, cfg, key, shard.make_mesh(devices)))


def distinct_cells(cells: tuple[Cell, ...]) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The cells that need a run of their own, and the run of each cell.

    Settings with equal (rule, n_bootstrap, tau) give equal results (the stream key only matters to
    "lasvm", whose cells all keep their own run), so each is run once: e.g. the paper's tau = 0.5,
    n_bootstrap = 50 cell, in both Fig. 5 and Fig. 6. Returns (first setting index of each run,
    run index of each setting)."""
    first, run_of, seen = [], [], {}
    for i, st in enumerate(cells):
        key = (st.rule, st.n_bootstrap, float(st.tau)) if st.rule != "lasvm" else i
        if key not in seen:
            seen[key] = len(first)
            first.append(i)
        run_of.append(seen[key])
    return tuple(first), tuple(run_of)


# ----------------------------------------------------------------------------------------------
# The stages of one (action, bootstrap set): select -> scale -> Gram -> solve -> score. The grid runs
# them per ordering; the batch ceiling (`curiojax.sweep.batch_ceiling`) runs them once on the whole pool.

def select_features(X: jax.Array, Y: jax.Array, neighbours: int, n_select: int) -> jax.Array:
    """(A, m) ReliefF's top-m feature indices per action on the samples X (n, d) with labels Y (A, n);
    vmapped over y only, so that the sample-to-sample distances are shared by the actions."""
    return relief.top_features(jax.vmap(lambda y: relief.relieff_weights(X, y, None, neighbours))(Y), n_select)


def prepare(XT_pool: jax.Array, XT_test: jax.Array, idx: jax.Array, boot: jax.Array, scaling: str,
            precision=jax.lax.Precision.HIGH) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The scaled pool (m, n) and test (m, n_test) features of selection idx (m,) and the pool's Gram
    K = Z Z^T + 1 (n, n). XT_pool (d, n), XT_test (d, n_test): features as rows, so that a selection
    copies whole rows and the Gram is a contraction over rows. boot: (n,) the bootstrap samples' weights
    (summing to 1) for scaling "bootstrap"."""
    Zp, Zt = XT_pool[idx], XT_test[idx]
    if scaling != "none":
        mu, sd = scale_stats(Zp, scaling, boot, axis=1)
        Zp, Zt = (Zp - mu[:, None]) / sd[:, None], (Zt - mu[:, None]) / sd[:, None]
    K = jax.lax.dot_general(Zp, Zp, (((0,), (0,)), ((), ())), precision=precision) + 1.0
    return Zp, Zt, K


def decision(Zp: jax.Array, Zt: jax.Array, y: jax.Array, alphas: jax.Array) -> jax.Array:
    """(R, n_test) decision values on the samples Zt (m, n_test) of R dual models alphas (R, n) over the
    pool Zp (m, n) with labels y (n,): `learner.primal` with the pool's features as rows, contracting
    over n without a transposed copy."""
    sa = alphas * (2.0 * y.astype(jnp.float32) - 1.0)
    w = jax.lax.dot_general(sa, Zp, (((1,), (1,)), ((), ())), precision=jax.lax.Precision.HIGHEST)
    return jnp.dot(w, Zt, precision=jax.lax.Precision.HIGH) + sa.sum(-1)[:, None]


def accuracy(Zp: jax.Array, Zt: jax.Array, y: jax.Array, y_test: jax.Array, alphas: jax.Array) -> jax.Array:
    """(R,) accuracy on Zt with labels y_test (n_test,) of the models of `decision`."""
    return jnp.mean((decision(Zp, Zt, y, alphas) > 0) == (y_test[None] == 1), axis=1)


def score_models(Zp: jax.Array, Zt: jax.Array, y: jax.Array, y_test: jax.Array, alphas: jax.Array) -> jax.Array:
    """(R, 3) accuracy, balanced accuracy and ROC AUC on Zt (labels y_test (n_test,)) of the models of
    `decision` (`scores.batched`)."""
    return jnp.stack(scores.batched(y_test, decision(Zp, Zt, y, alphas)), -1)


@functools.partial(jax.jit, static_argnames=("cfg", "mesh"))
def _run_grid(data: LearnData, cfg: GridConfig, key: jax.Array, mesh=None) -> GridResult:
    """Every ordering; with a mesh, the orderings split into equal shares (padded) over its devices."""
    n_devices = 1 if mesh is None else mesh.size
    per_device = shard.shares(cfg.orderings, n_devices, cfg.orderings_per_chunk)
    # fold_in, not split: an ordering's key must not depend on how many orderings are padded in.
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n_devices * per_device))
    if mesh is None:
        out = _map_orderings(data, cfg, keys)
    else:
        typed = jnp.issubdtype(keys.dtype, jax.dtypes.prng_key)
        impl = jax.random.key_impl(keys) if typed else None
        wrap = (lambda raw: jax.random.wrap_key_data(raw, impl=impl)) if typed else (lambda raw: raw)
        out = jax.shard_map(lambda data, raw: _map_orderings(data, cfg, wrap(raw)), mesh=mesh,
                            in_specs=(P(), P(shard.AXIS)), out_specs=P(shard.AXIS), check_vma=False)(
            data, jax.random.key_data(keys) if typed else keys)   # shard_map takes plain arrays
    return jax.tree.map(lambda x: jnp.moveaxis(x[:cfg.orderings], 0, 1), out)   # (O, A, ...) -> (A, O, ...)


def _map_orderings(data: LearnData, cfg: GridConfig, keys: jax.Array) -> GridResult:
    """The orderings of `keys` (O,), `orderings_per_chunk` at a time (O a multiple of it); fields as
    GridResult with the ordering axis first."""
    XT_test = data.X_test.T  # (d, n_test): a feature subset is then whole rows, copied, not single elements
    chunks = keys.reshape((-1, cfg.orderings_per_chunk) + keys.shape[1:])
    out = jax.lax.map(jax.vmap(lambda k: _one_ordering(data, XT_test, cfg, k)), chunks)
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), out)


def _one_ordering(data: LearnData, XT_test: jax.Array, cfg: GridConfig, key: jax.Array) -> GridResult:
    """One ordering; fields as GridResult without the O axis. XT_test: (d, n_test) the test features."""
    n = data.X_train.shape[0]
    n_actions = data.y_train.shape[0]
    sizes = cfg.bootstrap_sizes
    nb_max = sizes[-1]
    first, run_of = distinct_cells(cfg.cells)
    runs = [cfg.cells[i] for i in first]
    u_of = [sizes.index(s.n_bootstrap) for s in runs]
    n_boot = jnp.asarray([s.n_bootstrap for s in runs])
    rule = jnp.asarray([learner.RULES[s.rule] for s in runs])
    tau = jnp.asarray([s.tau for s in runs], jnp.float32)
    rules = frozenset(learner.RULES[s.rule] for s in runs)
    k_perm, k_stream = jax.random.split(key)
    perm = jax.random.permutation(k_perm, n)
    y_pool = data.y_train[:, perm]                                          # (A, n) in stream order
    boot_mask = jnp.arange(nb_max)[None] < jnp.asarray(sizes)[:, None]     # (U, nb_max)

    # ReliefF for every (U, A): each bootstrap set at its own size (not padded to the largest: the cost
    # goes as n_bootstrap^2), vmapping y so that the distances stay out of the action axis.
    Xb = data.X_train[perm[:nb_max]]
    top = jnp.stack([select_features(Xb[:nb], y_pool[:, :nb], cfg.neighbours, cfg.n_select)
                     for nb in sizes])                                      # (U, A, m)

    # Features as rows (d, n): a selection is whole rows, and the Gram a contraction over rows.
    XT_pool = data.X_train[perm].T

    def prepare_pair(args):
        idx, mask = args
        boot = jnp.zeros(n, XT_pool.dtype).at[:nb_max].set(mask / mask.sum())
        return prepare(XT_pool, XT_test, idx, boot, cfg.scaling)

    # One pair at a time, not vmapped: XLA CPU ran a batched Gram at ~40% of an unbatched one's speed.
    pairs = (jnp.swapaxes(top, 0, 1).reshape(-1, cfg.n_select),
             jnp.broadcast_to(boot_mask, (n_actions,) + boot_mask.shape).reshape(-1, nb_max))
    Zp, Zt, K = jax.tree.map(lambda x: x.reshape((n_actions, len(sizes)) + x.shape[1:]),
                             jax.lax.map(prepare_pair, pairs))
    # Zp: (A, U, m, n), Zt: (A, U, m, n_test), K: (A, U, n, n)
    stream_keys = jax.random.split(k_stream, len(cfg.cells))[jnp.asarray(first)]

    def per_action(K, y):
        boot = jax.vmap(lambda u, nb: learner.bootstrap(learner.Gram(K, u), y, nb, cfg.svm))(
            jnp.arange(len(sizes)), jnp.asarray(sizes))

        def run(u, nb, r, t, k):
            start = jax.tree.map(lambda x: x[u], boot)
            return learner.stream(learner.Gram(K, u), y, start, nb, r, t, k, cfg.score_at, cfg.svm,
                                  n_steps=n - sizes[0], rules=rules)

        return jax.vmap(run)(jnp.asarray(u_of), n_boot, rule, tau, stream_keys)

    res = jax.vmap(per_action)(K, y_pool)

    # Scoring: the snapshots of all runs sharing a U in one product per action, over its features.
    n_q = len(cfg.score_at)
    acc = [None] * len(runs)
    for u in range(len(sizes)):
        ci = [c for c in range(len(runs)) if u_of[c] == u]
        if not ci:
            continue

        snaps = res.snapshots[:, jnp.asarray(ci)].reshape(n_actions, len(ci) * n_q, n)
        a_u = jax.lax.map(lambda args: score_models(*args), (Zp[:, u], Zt[:, u], y_pool, data.y_test, snaps)
                          ).reshape(n_actions, len(ci), n_q, 3)
        for j, c in enumerate(ci):
            acc[c] = a_u[:, j]
    acc = jnp.stack(acc, axis=1)                                            # (A, runs, Q, 3)
    per_setting = jnp.asarray(run_of)
    out = (acc[..., 0], acc[..., 1], acc[..., 2], res.reached, res.consumed, res.interactions, res.candidates)
    return GridResult(*(x[:, per_setting] for x in out), jnp.swapaxes(top, 0, 1))


def summary(result: GridResult, cfg: GridConfig) -> dict:
    """Mean test accuracy over orderings at `checkpoints` and as a curve, per action and setting; JSON-ready."""
    q = {c: i for i, c in enumerate(cfg.score_at)}
    acc = np.asarray(result.accuracy)
    reached = np.asarray(result.reached)
    consumed = np.asarray(result.consumed)
    final = np.asarray(result.interactions)
    cells = []
    for si, s in enumerate(cfg.cells):
        for a in range(acc.shape[0]):
            at = {c: dict(accuracy=float(acc[a, :, si, q[c]].mean()),
                          accuracy_std=float(acc[a, :, si, q[c]].std()),
                          reached_fraction=float(reached[a, :, si, q[c]].mean()),
                          candidates_per_interaction=float((consumed[a, :, si, q[c]] / np.where(
                              reached[a, :, si, q[c]], max(c, s.n_bootstrap), final[a, :, si])).mean()))
                  for c in cfg.checkpoints}
            cells.append(dict(action=a, rule=s.rule, n_bootstrap=s.n_bootstrap,
                              tau="inf" if math.isinf(s.tau) else s.tau, at=at,
                              curve=acc[a, :, si, :].mean(axis=0).round(4).tolist()))
    return dict(checkpoints=list(cfg.score_at), cells=cells)
