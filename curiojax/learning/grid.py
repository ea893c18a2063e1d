"""The sweep: actions x orderings x cells (selection rule, n_bootstrap, tau) under one `jit`.

`run_grid(LearnData, GridConfig, key) -> GridResult` (accuracies (A, O, C, Q)). For every ordering (a
random permutation of the candidate pool) and every distinct n_bootstrap, the first n_bootstrap
candidates of the ordering are the bootstrap set, and a chunk of orderings goes through four stages,
each a function of its own (timed one by one by bench/grid_stages.py): `select` (ReliefF's top m of
every bootstrap set, `select_features`, and their scaling, `scale_stats`, `pool_stats`) -> `start`
(the bootstrap models, `learner.bootstrap`) -> `run_streams` (the online runs of every cell, `stream`)
-> `score`. The models kept at `GridConfig.score_at` (every `curve_every` interactions and the
`checkpoints`) are scored on the test set at the end, in one product per (ordering, action,
n_bootstrap) for all its cells. The batch ceiling
(`curiojax.experiment.ceiling.batch_ceiling`) runs the same stages once, on the whole pool.

Cells equal in (rule, n_bootstrap, tau) are run once (`distinct_cells`). Every run reads the pool where
it lies (`learner.Pool`: the (n, d) features and the orderings' permutations), so nothing of size n is
kept per run beyond LASVM's flags, and nothing n x n at all: `bytes_per_ordering` is independent of n
but for those flags. The runs of a chunk of orderings (orderings x actions x distinct cells) go side by
side through one `stream` on an accelerator, a cell's runs at a time on a CPU (`run_streams`).

Memory: per ordering and (action, cell), L = max(n_bootstrap, last checkpoint) slots of m features and
an L x L kernel (`learner`); `orderings_per_chunk` orderings are run at a time (default: as many as fit
`memory_budget()`), the chunks one after the other inside the `jit`. Time: O(n m) per run to read the
candidates, O(L^2 m) to label them (measured: docs/design.md, "The learner at any pool size").

Devices: with several, the orderings are split into equal shares (padded) with `jax.shard_map`, one
share per device, each mapping its own chunks (`curiojax.infra.shard`); an ordering's results do not depend
on the share it fell in.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from curiojax.data.file import LearnData
from curiojax.infra import prng, shard, xla
from curiojax.infra.memory import memory_budget
from curiojax.learning import learner, relief, scores
from curiojax.learning.grid_config import GridConfig, GridResult, distinct_cells
from curiojax.learning.scaling import pool_stats, scale_stats
from curiojax.learning.stream import StreamResult, stream, weights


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


def run_grid(data: LearnData, cfg: GridConfig, key: jax.Array, devices=None) -> GridResult:
    """All cells of the sweep; deterministic for a key, and an ordering's results, bit for bit, do not
    depend on the chunking (`orderings_per_chunk`, by default from the machine's memory): the grid is
    compiled with `infra.xla.SAME_SUMS`, without which XLA:CPU adds up a batched sum in another order
    once it is large enough, so that near-ties in the curiosity band sent curious and lasvm runs down
    other paths with the chunk size (issue 29).

    devices: the orderings are split over these (default: every visible device, `curiojax.infra.shard`);
    with one device the grid runs unsharded. The result does not depend on the number of devices.
    key: typed or raw (`jax.random.PRNGKey`), the same results."""
    cfg.validate(data)
    key = prng.typed_key(key)
    devices = shard.device_list(devices)
    if cfg.orderings_per_chunk is None:
        cfg = dataclasses.replace(cfg, orderings_per_chunk=orderings_per_chunk(data, cfg, len(devices)))
    if len(devices) == 1:
        return _run_grid(data, cfg, key)
    return shard.to_host(_run_grid(data, cfg, key, shard.make_mesh(devices)))


def orderings_per_chunk(data: LearnData, cfg: GridConfig, n_devices: int = 1) -> int:
    """The orderings a device runs at once when the config leaves it open: as few chunks of its share
    as `memory_budget()` holds by `bytes_per_ordering`, and equal ones, so that padding adds no ordering
    it need not."""
    fit = max(1, memory_budget() // bytes_per_ordering(data, cfg))
    share = shard.shares(cfg.orderings, n_devices)
    return -(-share // -(-share // fit))


# ----------------------------------------------------------------------------------------------
# The stages of one (action, bootstrap set): select -> scale -> solve -> score. The grid runs them per
# ordering; the batch ceiling (`curiojax.experiment.ceiling.batch_ceiling`) runs them once on the whole pool.

def select_features(X: jax.Array, Y: jax.Array, neighbours: int, n_select: int) -> jax.Array:
    """(A, m) ReliefF's top-m feature indices per action on the samples X (n, d) with labels Y (A, n);
    vmapped over y only, so that the sample-to-sample distances are shared by the actions."""
    return relief.top_features(jax.vmap(lambda y: relief.relieff_weights(X, y, None, neighbours))(Y), n_select)


@functools.partial(jax.jit, static_argnames=("cfg", "mesh"), compiler_options=xla.SAME_SUMS)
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


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Selected:
    """`select`'s output for O orderings, U bootstrap sizes, A actions: perms (O, n) the orderings;
    k_stream (O,) their stream keys; top (O, U, A, m) ReliefF's features of each bootstrap set; offset,
    scale (O, U, A, m) what the SVM subtracts from and divides them by."""

    perms: jax.Array
    k_stream: jax.Array
    top: jax.Array
    offset: jax.Array
    scale: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Started:
    """`start`'s output: pool, the candidates of every run; lanes (O, U, A), what each bootstrap set's
    runs read of it; boot (O * U * A,) their bootstrap models."""

    pool: learner.Pool
    lanes: learner.Lane
    boot: learner.SVMState


def select(data: LearnData, stats, cfg: GridConfig, keys: jax.Array) -> Selected:
    """Stage 1: the orderings of `keys` (O,) and ReliefF's top m features of every (ordering, bootstrap
    size, action), each bootstrap set at its own size (not padded to the largest: the cost goes as
    n_bootstrap^2), vmapping y so that the distances stay out of the action axis; then their scaling.
    stats: `pool_stats` (offset, scale), each (d,)."""
    n = data.X_train.shape[0]
    sizes = cfg.bootstrap_sizes
    nb_max = sizes[-1]
    k_perm, k_stream = jnp.moveaxis(jax.vmap(jax.random.split)(keys), 1, 0)
    perms = jax.vmap(lambda k: _permutation(k, n))(k_perm)                        # (O, n)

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
    return Selected(perms, k_stream, top, offset, scale)


def start(data: LearnData, cfg: GridConfig, sel: Selected) -> Started:
    """Stage 2: the bootstrap model of every (ordering, bootstrap size, action)."""
    n = data.X_train.shape[0]
    n_ord, n_u, n_actions = sel.top.shape[:3]
    sizes = cfg.bootstrap_sizes
    pool = learner.Pool(data.X_train, data.y_train, sel.perms)
    o, u, a = (x.astype(jnp.int32) for x in jnp.meshgrid(jnp.arange(n_ord), jnp.arange(n_u), jnp.arange(n_actions),
                                                         indexing="ij"))
    lanes = learner.Lane(o, a, sel.top, sel.offset, sel.scale)                    # (O, U, A) lanes
    slots = learner.slots_for(cfg.score_at, sizes[-1], n)
    boot = jax.vmap(lambda lane, nb: learner.bootstrap(pool, lane, nb, slots, cfg.svm))(
        jax.tree.map(_flat, lanes), jnp.asarray(sizes, jnp.int32)[u.ravel()])
    return Started(pool, lanes, boot)


def _size_of_runs(cfg: GridConfig) -> list[int]:
    """The bootstrap size (its index in `GridConfig.bootstrap_sizes`) of each distinct cell's run."""
    return [cfg.bootstrap_sizes.index(cfg.cells[i].n_bootstrap) for i in distinct_cells(cfg.cells)[0]]


def _flat(x):
    return x.reshape((-1,) + x.shape[3:])


def run_streams(cfg: GridConfig, sel: Selected, st: Started) -> StreamResult:
    """Stage 3: every distinct cell's run of every (ordering, action), each from its bootstrap set's model
    (runs R = O x A x distinct cells, in that order). An accelerator runs them all side by side in one
    `stream`; a CPU runs each cell's O x A runs in a stream of their own (`xla.side_by_side`), one cell
    after another (a `lax.map` over the cells of each rule): a batched labelling reads every run's slots,
    and side by side the runs that finish early (tau = inf reaches its last checkpoint in a few hundred
    candidates, a small tau reads the whole pool) are read at every labelling until the slowest ends.
    A run's steps do not depend on the runs beside it, so the results are the same bit for bit."""
    n_ord, n_u, n_actions = sel.top.shape[:3]
    first, _ = distinct_cells(cfg.cells)
    runs = [cfg.cells[i] for i in first]
    n_runs = len(runs)
    u_of = jnp.asarray(_size_of_runs(cfg))

    def per_run(x):
        x = x.reshape((n_ord, n_u, n_actions) + x.shape[1:])[:, u_of]             # (O, runs, A, ...)
        return jnp.swapaxes(x, 1, 2)                                              # (O, A, runs, ...)
    boot, lanes = jax.tree.map(per_run, st.boot), jax.tree.map(lambda x: per_run(_flat(x)), st.lanes)
    codes = [learner.RULES[s.rule] for s in runs]
    tau = jnp.broadcast_to(jnp.asarray([s.tau for s in runs], jnp.float32), (n_ord, n_actions, n_runs))
    stream_keys = jax.vmap(lambda k: jax.random.split(k, len(cfg.cells))[jnp.asarray(first)])(sel.k_stream)
    stream_keys = jnp.broadcast_to(stream_keys[:, None], (n_ord, n_actions, n_runs))   # (O, A, runs)
    args = (lanes, boot, tau, stream_keys)

    def streams(cells: list[int], per: int) -> StreamResult:
        """The runs of `cells` (one rule when per < len(cells)), a stream of O x A x per of them at a
        time (padded with the last cell); fields (O, A, len(cells), ...)."""
        order = np.asarray(cells + cells[-1:] * (-len(cells) % per)).reshape(-1, per)   # (G, per)
        rule = tuple(np.broadcast_to([codes[c] for c in order[0]], (n_ord, n_actions, per)).ravel().tolist())

        def one(idx):
            flat = lambda x: x[:, :, idx].reshape((-1,) + x.shape[3:])             # noqa: E731
            ln, bt, ta, ks = jax.tree.map(flat, args)
            res = stream(st.pool, ln, bt, rule, ta, ks, cfg.score_at, cfg.svm)
            return jax.tree.map(lambda x: x.reshape((n_ord, n_actions, per) + x.shape[1:]), res)

        if len(order) == 1:
            out = one(order[0])
        else:   # (G, O, A, per, ...) -> (O, A, G * per, ...)
            out = jax.tree.map(lambda x: jnp.moveaxis(x, 0, 2).reshape(x.shape[1:3] + (-1,) + x.shape[4:]),
                               jax.lax.map(one, jnp.asarray(order)))
        return jax.tree.map(lambda x: x[:, :, :len(cells)], out)

    if xla.side_by_side(n_runs) >= n_runs:   # an accelerator: every run in one stream
        groups = [list(range(n_runs))]
        pers = [n_runs]
    else:                                    # a CPU: the cells of each rule, side_by_side at a time
        groups = [[c for c in range(n_runs) if codes[c] == code] for code in sorted(set(codes))]
        pers = [xla.side_by_side(len(g)) for g in groups]
    parts = [streams(g, per) for g, per in zip(groups, pers)]
    back = np.argsort(np.concatenate(groups))
    return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=2)[:, :, back].reshape((-1,) + xs[0].shape[3:]), *parts)


def score(data: LearnData, XT_test: jax.Array, cfg: GridConfig, sel: Selected, res: StreamResult) -> GridResult:
    """Stage 4: each (ordering, action, bootstrap size)'s test features once, for the models of all its
    runs at `score_at`. XT_test: (d, n_test) the test features."""
    n_ord, n_u, n_actions = sel.top.shape[:3]
    first, run_of = distinct_cells(cfg.cells)
    u_list = _size_of_runs(cfg)
    n_runs = len(first)
    top, offset, scale = sel.top, sel.offset, sel.scale
    w, b = weights(res)
    n_q = len(cfg.score_at)
    by_run = lambda x: x.reshape((n_ord, n_actions, n_runs) + x.shape[1:])      # noqa: E731
    w, b = by_run(w), by_run(b)
    acc = [None] * n_runs
    for ui in range(n_u):
        ci = [c for c in range(n_runs) if u_list[c] == ui]
        if not ci:
            continue

        def score_one(args):
            oi, ai, w_c, b_c = args
            idx, off, sc = top[oi, ui, ai], offset[oi, ui, ai], scale[oi, ui, ai]
            Zt = (XT_test[idx] - off[:, None]) / sc[:, None]                        # (m, n_test)
            f = jnp.dot(w_c.reshape(-1, w_c.shape[-1]), Zt, precision=jax.lax.Precision.HIGH) + b_c.reshape(-1, 1)
            return jnp.stack(scores.batched(data.y_test[ai], f), -1).reshape(len(ci), n_q, 3)

        oa = jnp.meshgrid(jnp.arange(n_ord), jnp.arange(n_actions), indexing="ij")
        sel_c = jnp.asarray(ci)
        a_u = jax.lax.map(score_one, (oa[0].ravel(), oa[1].ravel(),
                                      w[:, :, sel_c].reshape((-1, len(ci)) + w.shape[3:]),
                                      b[:, :, sel_c].reshape(-1, len(ci), n_q)))
        a_u = a_u.reshape(n_ord, n_actions, len(ci), n_q, 3)
        for j, c in enumerate(ci):
            acc[c] = a_u[:, :, j]
    acc = jnp.stack(acc, axis=2)[:, :, jnp.asarray(run_of)]                       # (O, A, S, Q, 3)
    per_setting = jnp.asarray(run_of)
    fields = (res.violation, res.reached, res.consumed, res.interactions, res.candidates)
    fields = tuple(by_run(x)[:, :, per_setting] for x in fields)
    return GridResult(acc[..., 0], acc[..., 1], acc[..., 2], *fields, jnp.swapaxes(top, 1, 2))


def _orderings(data: LearnData, XT_test: jax.Array, stats, cfg: GridConfig, keys: jax.Array) -> GridResult:
    """The orderings of `keys` (O,), their runs side by side, through the four stages; fields as GridResult
    with the O axis first. XT_test: (d, n_test) the test features; stats: `pool_stats` (offset, scale)."""
    sel = select(data, stats, cfg, keys)
    st = start(data, cfg, sel)
    return score(data, XT_test, cfg, sel, run_streams(cfg, sel, st))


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
