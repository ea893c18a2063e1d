"""The sweep: actions x orderings x cells (selection rule, n_bootstrap, tau) under one `jit`.

`run_grid(LearnData, GridConfig, key) -> GridResult` (accuracies (A, O, C, Q)). For every ordering (a
random permutation of the candidate pool) and every distinct n_bootstrap, the first n_bootstrap
candidates of the ordering are the bootstrap set, and one (action, bootstrap set) goes through the
stages `select_features` (ReliefF's top m) -> scaling (`scale_stats`, `pool_stats`) ->
`learner.bootstrap` -> `learner.stream` (each cell with that n_bootstrap) -> scoring. The models kept
at `GridConfig.score_at` (every `curve_every` interactions and the `checkpoints`) are scored on the test
set at the end, in one product per (ordering, action, n_bootstrap) for all its cells. The batch ceiling
(`curiojax.sweep.batch_ceiling`) runs the same stages once, on the whole pool.

Cells equal in (rule, n_bootstrap, tau) are run once (`distinct_cells`). Every run reads the pool where
it lies (`learner.Pool`: the (n, d) features and the orderings' permutations), so nothing of size n is
kept per run beyond LASVM's flags, and nothing n x n at all: `bytes_per_ordering` is independent of n
but for those flags. The runs of a chunk of orderings (orderings x actions x distinct cells) go side by
side through one `learner.stream`.

Memory: per ordering and (action, cell), L = max(n_bootstrap, last checkpoint) slots of m features and
an L x L kernel (`learner`); `orderings_per_chunk` orderings are run at a time (default: as many as fit
`memory_budget()`), the chunks one after the other inside the `jit`. Time: O(n m) per run to read the
candidates, O(L^2 m) to label them (measured: docs/design.md, "The learner at any pool size").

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
from curiojax import learner, prng, relief, scores, shard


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
    histogram fractions); "bootstrap", each standardised with the bootstrap set's mean and std; "pool"
    (default), each standardised with the mean and std of the whole candidate pool (its scans, not its
    labels: the candidates are there before the robot acts); "minmax", the pool's range of each mapped onto [0, 1]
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
    scaling: str = "pool"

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
        check(self.svm.bias in learner.BIASES, "svm.bias", f"one of {', '.join(learner.BIASES)}", self.svm.bias)
        check(self.svm.reprocess >= 0, "svm.reprocess", ">= 0", self.svm.reprocess)
        check(self.svm.finish >= 0, "svm.finish", ">= 0", self.svm.finish)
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
    violation: (A, O, S, Q) float32 the scored model's KKT violation on the samples it had labelled
    (margin units, `learner.violation`): <= svm.tol where the solver converged.
    reached: (A, O, S, Q) bool the checkpoint's interaction happened; else the final model was scored.
    consumed: (A, O, S, Q) int32 candidates used (bootstrap included) when the checkpoint was reached.
    interactions, candidates: (A, O, S) int32 totals at the end of the stream.
    selected: (A, O, U, m) int32 ReliefF's features, best first.
    """

    accuracy: jax.Array
    balanced_accuracy: jax.Array
    auc: jax.Array
    violation: jax.Array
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
    """Rough peak memory of one ordering (bytes), beyond the data shared by all (`learner`'s costs):
    per (action, cell) run L slots of features and kernel and its checkpoints' models; per (action,
    bootstrap size) the bootstrap model's; ReliefF's distances; one flag a candidate for LASVM's draws."""
    (a, n), (n_test, d), m, u = data.y_train.shape, data.X_test.shape, cfg.n_select, len(cfg.bootstrap_sizes)
    sizes, q, runs = cfg.bootstrap_sizes, len(cfg.score_at), len(distinct_cells(cfg.cells)[0])
    slots = learner.slots_for(cfg.score_at, sizes[-1], n)
    state = slots * (m + slots + 4) + m
    run = 2 * state + slots + q * (2 * slots + m + 2) + 3 * m
    if any(c.rule == "lasvm" for c in cfg.cells):
        run += n
    relief_tmp = 2 * u * sizes[-1] * d + sizes[-1] ** 2 * a
    return 4 * (a * runs * run + a * u * state + relief_tmp + 2 * n + m * n_test)


def memory_budget() -> int:
    """Bytes a grid may use: 70% of the device's memory where it says, else a quarter of the host RAM.
    The device is this process's first (another process's cannot be asked: `curiojax --distributed`)."""
    stats = jax.local_devices()[0].memory_stats() or {}
    if "bytes_limit" in stats:
        return int(0.7 * stats["bytes_limit"])
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 4


def run_grid(data: LearnData, cfg: GridConfig, key: jax.Array, devices=None) -> GridResult:
    """All cells of the sweep; deterministic for a key and a chunking. Known defect (issue 29): with the
    converged learner a curious or lasvm run's float rounding depends on how many runs share its chunk
    (`orderings_per_chunk`, by default from the machine's memory), and near-ties in the curiosity band
    then change its path; tau = inf, random and tau = 0 runs do not depend on it.

    devices: the orderings are split over these (default: every visible device, `curiojax.shard`);
    with one device the grid runs unsharded. The result does not depend on the number of devices.
    key: typed or raw (`jax.random.PRNGKey`), the same results."""
    cfg.validate(data)
    key = prng.typed_key(key)
    devices = shard.device_list(devices)
    if cfg.orderings_per_chunk is None:
        fit = max(1, memory_budget() // bytes_per_ordering(data, cfg))
        share = shard.shares(cfg.orderings, len(devices))
        # as few chunks as fit, and equal ones, so that padding adds no ordering it need not
        cfg = dataclasses.replace(cfg, orderings_per_chunk=-(-share // -(-share // fit)))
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
# The stages of one (action, bootstrap set): select -> scale -> solve -> score. The grid runs them per
# ordering; the batch ceiling (`curiojax.sweep.batch_ceiling`) runs them once on the whole pool.

def select_features(X: jax.Array, Y: jax.Array, neighbours: int, n_select: int) -> jax.Array:
    """(A, m) ReliefF's top-m feature indices per action on the samples X (n, d) with labels Y (A, n);
    vmapped over y only, so that the sample-to-sample distances are shared by the actions."""
    return relief.top_features(jax.vmap(lambda y: relief.relieff_weights(X, y, None, neighbours))(Y), n_select)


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
        impl = jax.random.key_impl(keys)  # shard_map takes plain arrays: the key data, wrapped inside
        out = jax.shard_map(lambda data, raw: _map_orderings(data, cfg, jax.random.wrap_key_data(raw, impl=impl)),
                            mesh=mesh, in_specs=(P(), P(shard.AXIS)), out_specs=P(shard.AXIS), check_vma=False)(
            data, jax.random.key_data(keys))
    return jax.tree.map(lambda x: jnp.moveaxis(x[:cfg.orderings], 0, 1), out)   # (O, A, ...) -> (A, O, ...)


def _permutation(key: jax.Array, n: int) -> jax.Array:
    return jax.random.permutation(key, n).astype(jnp.int32)


def ordering_permutations(key: jax.Array, orderings: int, n: int) -> jax.Array:
    """(orderings, n) int32: the candidates of the pool in the stream order of each ordering of
    `run_grid(data, cfg, key)` (ordering o's first n_bootstrap are its bootstrap set), e.g. to train a
    batch SVM on exactly the samples a run labelled."""
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(orderings))
    return jax.vmap(lambda k: _permutation(jax.random.split(k)[0], n))(keys)


def _map_orderings(data: LearnData, cfg: GridConfig, keys: jax.Array) -> GridResult:
    """The orderings of `keys` (O,), `orderings_per_chunk` at a time (O a multiple of it); fields as
    GridResult with the ordering axis first."""
    XT_test = data.X_test.T  # (d, n_test): a feature subset is then whole rows, copied, not single elements
    stats = pool_stats(data.X_train, cfg.scaling)
    chunks = keys.reshape((-1, cfg.orderings_per_chunk) + keys.shape[1:])
    out = jax.lax.map(lambda k: _orderings(data, XT_test, stats, cfg, k), chunks)
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), out)


def pool_stats(X: jax.Array, scaling: str) -> tuple[jax.Array, jax.Array]:
    """`scale_stats` of every feature over the whole pool X (n, d), for the scalings that use the pool
    ("pool", "minmax", "center"; else offset 0, scale 1): (d,) each, as reductions that XLA fuses, so
    that no (n, d) temporary is made."""
    d = X.shape[1]
    if scaling == "minmax":
        offset, scale = X.min(0), X.max(0) - X.min(0)
    elif scaling == "center":
        offset, scale = X.mean(0), jnp.ones(d, X.dtype)
    elif scaling == "pool":
        offset = X.mean(0)
        scale = jnp.sqrt(jnp.mean(jnp.square(X - offset), 0))
    else:
        return jnp.zeros(d, X.dtype), jnp.ones(d, X.dtype)
    return offset, jnp.where(scale > 1e-6, scale, 1.0)


def _orderings(data: LearnData, XT_test: jax.Array, stats, cfg: GridConfig, keys: jax.Array) -> GridResult:
    """The orderings of `keys` (O,), their runs side by side; fields as GridResult with the O axis first.
    XT_test: (d, n_test) the test features; stats: `pool_stats` (offset, scale), each (d,)."""
    n = data.X_train.shape[0]
    n_actions = data.y_train.shape[0]
    n_ord = keys.shape[0]
    sizes = cfg.bootstrap_sizes
    nb_max, n_u = sizes[-1], len(sizes)
    first, run_of = distinct_cells(cfg.cells)
    runs = [cfg.cells[i] for i in first]
    n_runs = len(runs)
    u_list = [sizes.index(s.n_bootstrap) for s in runs]
    u_of = jnp.asarray(u_list)
    k_perm, k_stream = jnp.moveaxis(jax.vmap(jax.random.split)(keys), 1, 0)
    perms = jax.vmap(lambda k: _permutation(k, n))(k_perm)                        # (O, n)

    # ReliefF for every (O, U, A): each bootstrap set at its own size (not padded to the largest: the cost
    # goes as n_bootstrap^2), vmapping y so that the distances stay out of the action axis.
    def relief_of(perm):
        Xb, yb = data.X_train[perm[:nb_max]], data.y_train[:, perm[:nb_max]]
        return jnp.stack([select_features(Xb[:nb], yb[:, :nb], cfg.neighbours, cfg.n_select) for nb in sizes])

    top = jax.vmap(relief_of)(perms)                                              # (O, U, A, m)
    if cfg.scaling == "bootstrap":   # each bootstrap set's own mean and std of its selected features
        weights = (jnp.arange(nb_max)[None] < jnp.asarray(sizes)[:, None]) / jnp.asarray(sizes, jnp.float32)[:, None]
        rows = data.X_train[perms[:, :nb_max]]                                    # (O, nb_max, d)
        offset, scale = jax.vmap(lambda r, tops: jax.vmap(lambda idx, w: jax.vmap(
            lambda i: scale_stats(r[:, i], "bootstrap", w))(idx))(tops, weights))(rows, top)
    else:
        offset, scale = stats[0][top], stats[1][top]
    pool = learner.Pool(data.X_train, data.y_train, perms)
    o, u, a = (x.astype(jnp.int32) for x in jnp.meshgrid(jnp.arange(n_ord), jnp.arange(n_u), jnp.arange(n_actions),
                                                         indexing="ij"))
    lanes = learner.Lane(o, a, top, offset, scale)                                # (O, U, A) lanes
    slots = learner.slots_for(cfg.score_at, nb_max, n)
    flat = lambda x: x.reshape((-1,) + x.shape[3:])                              # noqa: E731
    boot = jax.vmap(lambda lane, nb: learner.bootstrap(pool, lane, nb, slots, cfg.svm))(
        jax.tree.map(flat, lanes), jnp.asarray(sizes, jnp.int32)[u.ravel()])

    # The runs: (O, A, runs), each from its bootstrap set's model, flattened into one axis R.
    def per_run(x):
        x = x.reshape((n_ord, n_u, n_actions) + x.shape[1:])[:, u_of]             # (O, runs, A, ...)
        return jnp.swapaxes(x, 1, 2).reshape((-1,) + x.shape[3:])
    start, run_lanes = jax.tree.map(per_run, boot), jax.tree.map(lambda x: per_run(flat(x)), lanes)
    each = lambda v: jnp.broadcast_to(v, (n_ord, n_actions) + v.shape[-1:]).reshape(-1)   # noqa: E731
    rule = tuple(np.broadcast_to([learner.RULES[s.rule] for s in runs], (n_ord, n_actions, n_runs)).ravel().tolist())
    tau = each(jnp.asarray([s.tau for s in runs], jnp.float32))
    stream_keys = jax.vmap(lambda k: jax.random.split(k, len(cfg.cells))[jnp.asarray(first)])(k_stream)  # (O, runs)
    stream_keys = jnp.broadcast_to(stream_keys[:, None], (n_ord, n_actions, n_runs)).reshape(-1)
    res = learner.stream(pool, run_lanes, start, rule, tau, stream_keys, cfg.score_at, cfg.svm)

    # Scoring: each (ordering, action, U)'s test features once, for the checkpoints of all its runs.
    w, b = learner.weights(res)
    n_q = len(cfg.score_at)
    by_run = lambda x: x.reshape((n_ord, n_actions, n_runs) + x.shape[1:])      # noqa: E731
    w, b = by_run(w), by_run(b)
    acc = [None] * n_runs
    for ui in range(n_u):
        ci = [c for c in range(n_runs) if u_list[c] == ui]
        if not ci:
            continue

        def score(args):
            oi, ai, w_c, b_c = args
            idx, off, sc = top[oi, ui, ai], offset[oi, ui, ai], scale[oi, ui, ai]
            Zt = (XT_test[idx] - off[:, None]) / sc[:, None]                        # (m, n_test)
            f = jnp.dot(w_c.reshape(-1, w_c.shape[-1]), Zt, precision=jax.lax.Precision.HIGH) + b_c.reshape(-1, 1)
            return jnp.stack(scores.batched(data.y_test[ai], f), -1).reshape(len(ci), n_q, 3)

        oa = jnp.meshgrid(jnp.arange(n_ord), jnp.arange(n_actions), indexing="ij")
        sel = jnp.asarray(ci)
        a_u = jax.lax.map(score, (oa[0].ravel(), oa[1].ravel(), w[:, :, sel].reshape((-1, len(ci)) + w.shape[3:]),
                                  b[:, :, sel].reshape(-1, len(ci), n_q)))
        a_u = a_u.reshape(n_ord, n_actions, len(ci), n_q, 3)
        for j, c in enumerate(ci):
            acc[c] = a_u[:, :, j]
    acc = jnp.stack(acc, axis=2)[:, :, jnp.asarray(run_of)]                       # (O, A, S, Q, 3)
    per_setting = jnp.asarray(run_of)
    fields = (res.violation, res.reached, res.consumed, res.interactions, res.candidates)
    fields = tuple(by_run(x)[:, :, per_setting] for x in fields)
    return GridResult(acc[..., 0], acc[..., 1], acc[..., 2], *fields, jnp.swapaxes(top, 1, 2))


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
