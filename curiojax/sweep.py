"""The sweep runner: a parsed sweep file and labelled data in, a results folder out.

The results folder (every file written atomically with `curiojax.io`):

    config.toml     the sweep file, verbatim
    config.json     {"hash", "data_id", "config"}: the parsed configuration and the hash of its parts
    meta.json       package versions, the device, timings (seconds per part; the process's compilations,
                    `compile_cache.stats`)
    results.csv     long format, one row per action x ordering x rule x tau x n_bootstrap x checkpoint
    curves.csv      the learning curves: the same keys at every `curve_every` interactions (and checkpoints)
    ceiling.csv     per action: the batch SVM on all training candidates (when learn.ceiling)
    label_stats.json  the dataset's label statistics (when the runner built the data)
    parts/          one npz per finished part: `<hash>-action<a>.npz` (or `<hash>-actions<a>_<b>_...npz`),
                    `<hash>-ceiling.npz`

Resume. The grid is run a part at a time, a part being one or more actions (`part_size`: one action
on a CPU, all on an accelerator, unless learn.part_actions says); an action's results do not depend
on the other actions of its part beyond float rounding, and every part uses the same key, so every
action sees the same orderings, as in one `run_grid` on all actions. A finished part is stored under
parts/ keyed by the hash of the [learn] table and the data's identity, with a record of what it is and
a checksum (`curiojax.parts`); a part that fails a check is reported and recomputed, never used.
A rerun skips every part that is already there and sound, so an interrupted run resumes at the first unfinished
action, and the tables are built from the parts alone: the same whether or not the run was
interrupted, and the same for the same configuration, data and seed. A results folder holding another
configuration's hash is refused rather than mixed.
"""
from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import io
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.errors import ConfigError
from curiojax import batch_svm, compile_cache, config as cf
from curiojax import datafile, grid, learner, parts as part_files, scores
from curiojax.grid import LearnData, run_grid
from curiojax.io import device_info, package_versions, write_text_atomic
from curiojax.progress import task as progress_task

METRICS = ("accuracy", "balanced_accuracy", "auc")   # test scores of every model (`curiojax.scores`)
RESULT_COLUMNS = ("action", "ordering", "rule", "tau", "n_bootstrap", "checkpoint") + METRICS + (
    "violation", "candidates_used", "reached")
CURVE_COLUMNS = ("action", "ordering", "rule", "tau", "n_bootstrap", "interactions") + METRICS + (
    "violation", "reached")
CEILING_COLUMNS = ("action",) + METRICS + ("train_accuracy", "features", "candidates", "converged", "violation",
                                           "passes", "majority")
_PART_FIELDS = METRICS + ("violation", "reached", "consumed", "interactions", "candidates", "selected")


@dataclasses.dataclass(frozen=True)
class SweepRun:
    """What a run did: its folder, its hash, and the parts computed now and those found finished."""

    out_dir: Path
    hash: str
    computed: tuple[str, ...]
    reused: tuple[str, ...]


def data_fingerprint(data: LearnData) -> str:
    """sha256 (16 hex digits) of the data's arrays: the data's identity when it has no name of its own."""
    h = hashlib.sha256()
    for a in (data.X_train, data.y_train, data.X_test, data.y_test):
        a = np.ascontiguousarray(np.asarray(a))
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def file_fingerprint(path: str | Path) -> str:
    """sha256 (16 hex digits) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def check_out_dir(out_dir: str | Path, run_hash: str) -> None:
    """Refuse a folder that holds the results of another configuration (or data)."""
    p = Path(out_dir) / "config.json"
    if p.exists():
        try:
            old = json.loads(p.read_text()).get("hash")
        except (OSError, ValueError, AttributeError):
            old = None
        if old != run_hash:
            raise ConfigError(f"{out_dir} holds the results of another configuration or dataset (hash {old}, "
                              f"this one {run_hash}); choose another --out or remove it")


def run_sweep(cfg: cf.SweepConfig, data: LearnData, out_dir: str | Path, key: jax.Array | None = None, *,
              data_id: str | None = None, label_stats: dict | None = None, timings: dict | None = None,
              log: Callable[[str], None] | None = _stderr, progress: bool = True) -> SweepRun:
    """Run (or resume) the sweep of `cfg.learn` on `data` and write the results folder `out_dir`.

    data: A actions (the axis of y). key: the grid's PRNG key (default: key(learn.seed)); every action
    uses it, so every action sees the same orderings. data_id: the data's identity for the parts' hash
    (default: a hash of the arrays). label_stats: written as label_stats.json. timings: extra entries
    for meta.json (e.g. the data step's seconds). log: where damaged parts are reported. progress: the
    parts' progress on stderr (`curiojax.progress`). Raises ConfigError, before writing anything, when
    the configuration does not fit the data or the folder holds another configuration.
    """
    t_start = time.perf_counter()
    log = log or (lambda msg: None)
    learn = cfg.learn
    n, d = data.X_train.shape
    n_actions = data.y_train.shape[0]
    cf.check_fits(learn, n, n_actions)
    actions = tuple(range(n_actions)) if learn.actions is None else learn.actions
    gcfg = learn.grid(d)
    gcfg.validate(_action_data(data, actions[:1]))
    data_id = data_fingerprint(data) if data_id is None else data_id
    if key is None:
        key, hash_id = jax.random.key(learn.seed), data_id
    else:
        # A key of the caller's, not learn.seed's, must key the parts too.
        raw = np.asarray(jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key)
        hash_id = f"{data_id}:key:{hashlib.sha256(raw.tobytes()).hexdigest()[:16]}"
    run_hash = cf.learn_hash(cfg, hash_id)
    out = Path(out_dir)
    check_out_dir(out, run_hash)

    write_text_atomic(out / "config.toml", cfg.text)
    write_text_atomic(out / "config.json", json.dumps(dict(hash=run_hash, data_id=data_id, config=cfg.to_dict()),
                                                      indent=1) + "\n")
    size = part_size(learn, len(actions))
    chunks = [actions[i:i + size] for i in range(0, len(actions), size)]
    with progress_task("sweep", len(chunks) + bool(learn.ceiling), unit="part", show=progress) as bar:
        done = _run_parts(chunks, data, gcfg, learn, key, out, run_hash, log, bar)
    parts, seconds, computed, reused, ceiling = done.parts, done.seconds, done.computed, done.reused, done.ceiling
    if reused:
        log(f"sweep: {len(reused)} finished part{'s' if len(reused) > 1 else ''} reused ({', '.join(reused)})")

    results, curves = tables(parts, gcfg.cells, gcfg.score_at, gcfg.checkpoints)
    write_text_atomic(out / "results.csv", results)
    write_text_atomic(out / "curves.csv", curves)
    if ceiling is not None:
        write_text_atomic(out / "ceiling.csv", ceiling_table(ceiling, majority_rate(data, actions), actions, n))
    if label_stats is not None:
        write_text_atomic(out / "label_stats.json", json.dumps(label_stats, indent=1, default=_json_default) + "\n")
    first = [seconds[c] for c in computed if c != "ceiling"]
    timing = dict(timings or {}, parts_s=seconds, computed=computed, reused=reused,
                  sweep_s=time.perf_counter() - t_start, compilation=compile_cache.stats().as_dict())
    if len(first) >= 2:
        # The first computed part also compiled the grid; the others reuse it (same shapes).
        timing["compile_estimate_s"] = first[0] - float(np.median(first[1:]))
    meta = dict(hash=run_hash, packages=package_versions(), device=device_info(), timings=timing,
                data=dict(train=n, test=int(data.X_test.shape[0]), features=d, actions=n_actions),
                grid=dict(cells=len(gcfg.cells), orderings=gcfg.orderings, m=gcfg.n_select,
                          checkpoints=list(gcfg.checkpoints)))
    write_text_atomic(out / "meta.json", json.dumps(meta, indent=1, default=_json_default) + "\n")
    return SweepRun(out, run_hash, tuple(computed), tuple(reused))


@dataclasses.dataclass(frozen=True)
class _PartsDone:
    """The parts of a run: parts {action: grid arrays}, ceiling (arrays or None), seconds {name: s}, and
    the names computed now and reused."""

    parts: dict
    ceiling: dict | None
    seconds: dict
    computed: list
    reused: list


def _part_name(chunk: tuple[int, ...]) -> str:
    """action<a>, actions<a>_<b>_..., or for more than 16 actions actions<first>-<last> (a file name stays
    short; the part's record lists its actions)."""
    if len(chunk) == 1:
        return f"action{chunk[0]}"
    return "actions" + ("_".join(map(str, chunk)) if len(chunk) <= 16 else f"{chunk[0]}-{chunk[-1]}")


def _run_parts(chunks, data: LearnData, gcfg: grid.GridConfig, learn: cf.LearnConfig, key, out: Path, run_hash: str,
               log, bar) -> _PartsDone:
    """Every grid part (one per chunk of actions) and the ceiling (when learn.ceiling), each reused when a
    sound part is stored, else computed and stored."""
    n, d = data.X_train.shape
    seconds, computed, reused = {}, [], []

    def part(name: str, spec: part_files.PartSpec, compute, what: str) -> dict:
        path = out / "parts" / f"{run_hash}-{name}.npz"
        arrays = _reuse(path, spec, log)
        if arrays is None:
            t0 = time.perf_counter()
            arrays = compute()
            arrays["seconds"] = np.float64(time.perf_counter() - t0)
            part_files.save(path, spec, arrays)
            computed.append(name)
            bar.update(1, f"{name}: {what} in {float(arrays['seconds']):.1f} s")
        else:
            reused.append(name)
            bar.skip(1)   # the ETA counts the parts left to compute
        seconds[name] = float(arrays["seconds"])
        return arrays

    def grid_part(chunk):
        res = jax.block_until_ready(run_grid(_action_data(data, chunk), gcfg, key))
        return {f: np.asarray(getattr(res, f)) for f in _PART_FIELDS}

    parts = {}
    for chunk in chunks:
        spec = part_files.grid_spec(run_hash, chunk, gcfg.orderings, len(gcfg.cells), len(gcfg.score_at),
                                    len(gcfg.bootstrap_sizes), gcfg.n_select, n, d)
        arrays = part(_part_name(chunk), spec, lambda: grid_part(chunk),
                      f"{len(gcfg.cells)} cells x {gcfg.orderings} orderings")
        for i, a in enumerate(chunk):
            parts[a] = {f: arrays[f][i] for f in _PART_FIELDS}
    ceiling = None
    if learn.ceiling:
        actions = tuple(a for chunk in chunks for a in chunk)
        spec = part_files.ceiling_spec(run_hash, actions, gcfg.n_select, int(data.X_test.shape[0]))
        ceiling = part("ceiling", spec, lambda: batch_ceiling(data, actions, gcfg.n_select, learn.neighbours,
                                                              learn.svm(), gcfg.scaling, learn.ceiling_passes),
                       f"batch SVM on all {n} candidates")
    return _PartsDone(parts, ceiling, seconds, computed, reused)


# ----------------------------------------------------------------------------------------------
# The data of a sweep: built from [data] by `curiojax.dataset`, or a user's npz.

@dataclasses.dataclass(frozen=True)
class Prepared:
    """Data ready for `run_sweep`: the arrays, their identity (for the parts' hash), the dataset's label
    statistics (None for a user's file) and the seconds it took to get them."""

    data: LearnData
    data_id: str
    label_stats: dict | None
    seconds: float


def data_config(cfg: cf.SweepConfig):
    """The DataConfig of [data]; its own validation errors are named under data."""
    from curiojax import dataset  # lazy: pulls in the physics (MuJoCo, MJX)
    try:
        return dataset.DataConfig(**cfg.data_kwargs)
    except ConfigError as e:
        msg = str(e)
        raise ConfigError(msg if msg.startswith("data.") else f"data.{msg}") from None


def build_data(cfg: cf.SweepConfig, cache_dir: str | Path = "results/cache") -> Path:
    """Build [data]'s dataset (or find it in the cache, by its configuration hash); its npz path."""
    from curiojax import dataset
    return dataset.build_dataset(data_config(cfg), cache_dir=cache_dir, progress=True)


def sweep_data(cfg: cf.SweepConfig, out_dir: str | Path, cache_dir: str | Path = "results/cache") -> Prepared:
    """The dataset of [data], built or loaded from the cache, after every check that needs no data
    (so that a bad file or a folder of another configuration fails before any data is drawn)."""
    from curiojax import dataset
    dcfg = data_config(cfg)
    n_actions = len(dcfg.physics.angles_deg)
    cf.check_fits(cfg.learn, dcfg.train_poses, n_actions, "[data]")
    data_id = f"dataset:{dataset.config_hash(dcfg)}"
    check_out_dir(out_dir, cf.learn_hash(cfg, data_id))
    t0 = time.perf_counter()
    ds = dataset.load_dataset(dataset.build_dataset(dcfg, cache_dir=cache_dir, progress=True))
    data = ds.learn_data()
    return Prepared(data, data_id, dataset.label_stats(ds), time.perf_counter() - t0)


def user_data(cfg: cf.SweepConfig, path: str | Path, out_dir: str | Path) -> Prepared:
    """A user's npz (`datafile.check_learn_arrays`) or a dataset file of `curiojax data` (any cache, any
    version of the code that shares its format: `dataset.load_dataset`); [data] is ignored."""
    t0 = time.perf_counter()
    arrays = datafile.read_npz(path, "dataset")
    if "format" in arrays:
        from curiojax import dataset  # lazy: pulls in the physics
        data = dataset.dataset_from_arrays(arrays, Path(path)).learn_data()
    else:
        data = datafile.check_learn_arrays(arrays, path)
    del arrays
    cf.check_fits(cfg.learn, int(data.X_train.shape[0]), int(data.y_train.shape[0]), str(path))
    data_id = f"file:{file_fingerprint(path)}"
    check_out_dir(out_dir, cf.learn_hash(cfg, data_id))
    return Prepared(data, data_id, None, time.perf_counter() - t0)


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


def part_size(learn: cf.LearnConfig, n_actions: int) -> int:
    """Actions per part: learn.part_actions, or "auto": one on a CPU (each part then takes seconds to
    minutes, a fine unit of resume, and a CPU runs one action as fast per action as seven), all of
    them on an accelerator (the grid's stream is a sequential scan whose steps cost about the same
    for one action as for seven; docs/design.md)."""
    if learn.part_actions is not None:
        return learn.part_actions
    return 1 if jax.default_backend() == "cpu" else n_actions


def _action_data(data: LearnData, actions: tuple[int, ...]) -> LearnData:
    """The data of some actions; the features are shared, not copied."""
    idx = jnp.asarray(actions)
    return LearnData(data.X_train, data.y_train[idx], data.X_test, data.y_test[idx])


def _reuse(path: Path, spec: part_files.PartSpec, log) -> dict | None:
    """A finished part that proves itself (`curiojax.parts`), or None: absent, or damaged and reported."""
    part, why = part_files.load(path, spec)
    if why is not None:
        log(f"parts/{path.name} is damaged ({why}); recomputing it")
    return part


def format_tau(t: float) -> str:
    return "inf" if math.isinf(t) else f"{t:g}"


def tables(parts: dict[int, dict], cells, score_at: tuple[int, ...], checkpoints: tuple[int, ...]) -> tuple[str, str]:
    """results.csv and curves.csv text from the parts {action: arrays (O, C, Q) of GridResult fields}.

    results: the `checkpoints`; curves: every scored interaction count (`GridConfig.score_at`).
    accuracy, balanced_accuracy, auc: test scores (fractions; auc empty when the test labels have one
    class); violation: the model's KKT violation on the samples it had labelled (margin units; converged
    at <= [learn] tol); candidates_used: candidates of the pool consumed, bootstrap included; reached: 1
    when the checkpoint's interaction happened (else the final model was scored)."""
    q_of = {c: i for i, c in enumerate(score_at)}
    res, cur = io.StringIO(), io.StringIO()
    wr, wc = csv.writer(res, lineterminator="\n"), csv.writer(cur, lineterminator="\n")
    wr.writerow(RESULT_COLUMNS)
    wc.writerow(CURVE_COLUMNS)
    for a in sorted(parts):
        p = parts[a]
        reached, consumed, viol = p["reached"], p["consumed"], p["violation"]
        for o in range(reached.shape[0]):
            for ci, cell in enumerate(cells):
                head = (a, o, cell.rule, format_tau(cell.tau), cell.n_bootstrap)
                for c in checkpoints:
                    q = q_of[c]
                    wr.writerow(head + (c,) + tuple(_score(p[m][o, ci, q]) for m in METRICS)
                                + (_violation(viol[o, ci, q]), int(consumed[o, ci, q]), int(reached[o, ci, q])))
                for c, q in q_of.items():
                    wc.writerow(head + (c,) + tuple(_score(p[m][o, ci, q]) for m in METRICS)
                                + (_violation(viol[o, ci, q]), int(reached[o, ci, q])))
    return res.getvalue(), cur.getvalue()


def _score(v) -> str:
    """A score as written in the tables: 6 decimals, empty when undefined (NaN)."""
    return "" if np.isnan(v) else f"{v:.6f}"


def _violation(v) -> str:
    """A KKT violation as written in the tables: 3 significant digits (margin units)."""
    return f"{v:.3g}"


def majority_rate(data: LearnData, actions: tuple[int, ...]) -> np.ndarray:
    """(A,) test accuracy of always answering each action's commoner training label: the floor any
    classifier must beat."""
    idx = np.asarray(actions)
    common = np.asarray(data.y_train)[idx].mean(1) >= 0.5
    return (np.asarray(data.y_test)[idx] == common[:, None]).mean(1)


def ceiling_table(ceiling: dict, majority: np.ndarray, actions: tuple[int, ...], n: int) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CEILING_COLUMNS)
    for i, a in enumerate(actions):
        w.writerow((a,) + tuple(_score(ceiling[m][i]) for m in METRICS) + (
            f"{ceiling['train_accuracy'][i]:.6f}", int(ceiling["features"]), n, int(ceiling["converged"][i]),
            _violation(ceiling["gap"][i]), int(ceiling["passes"][i]), f"{majority[i]:.6f}"))
    return buf.getvalue()


# ----------------------------------------------------------------------------------------------
# The ceiling: the learner's pipeline with every training candidate labelled.

def batch_ceiling(data: LearnData, actions: tuple[int, ...], m: int, k: int, svm: learner.SVMConfig,
                  scaling: str = "none", passes: int = cf.LearnConfig.ceiling_passes) -> dict:
    """The batch linear SVM of each action trained on ALL n training candidates, scored on the test set.

    The same pipeline as one cell of the grid with n_bootstrap = n: ReliefF (k neighbours) on the whole
    pool picks the top-m features, scaled as the grid's `scaling` says ("bootstrap" and "pool": with the
    pool's mean and std, the pool being this cell's bootstrap set), and the hinge objective with C and
    svm.bias is solved by `batch_svm.SOLVERS[svm.bias]` ("free": SVC(kernel="linear")'s, by SMO
    decomposition; "regularised": LinearSVC's, by dual coordinate descent) until its gap <= svm.tol or
    after `passes` passes ([learn] ceiling_passes; outer iterations for "free"; `converged` says which).
    Two jitted stages, `ceiling_features` then `ceiling_fit`. Memory O(n m) for the selected features;
    ReliefF on the whole pool takes O(n^2 d) time (bounded memory): the ceiling's cost at large n.
    Returns arrays over the actions: accuracy, balanced_accuracy, auc, train_accuracy (float32,
    fractions), converged (bool), gap (the solver's KKT violation at the end, margin units), passes (int),
    decision (A, n_test) the test samples' decision values (margin units);
    and features (m)."""
    idx = jnp.asarray(actions)
    tops = ceiling_features(data.X_train, data.y_train[idx], k, m)
    fit = ceiling_fit(data.X_train, data.y_train[idx], data.X_test, data.y_test[idx], tops, svm, scaling, passes)
    f, y_test = np.asarray(fit.decision), np.asarray(data.y_test)[np.asarray(actions)]
    other = [scores.scores(y, v) for y, v in zip(y_test, f)]
    return dict(accuracy=np.asarray(fit.accuracy),
                balanced_accuracy=np.array([s["balanced_accuracy"] for s in other], np.float32),
                auc=np.array([np.nan if s["auc"] is None else s["auc"] for s in other], np.float32),
                train_accuracy=np.asarray(fit.train_accuracy), converged=np.asarray(fit.converged),
                gap=np.asarray(fit.gap, np.float32), passes=np.asarray(fit.passes, np.int64), features=np.int64(m),
                decision=f)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CeilingFit:
    """`ceiling_fit`'s arrays over the actions A: accuracy, train_accuracy (A,) fractions; converged (A,)
    bool; passes (A,) int32 made; gap (A,) the solver's KKT violation at the end (margin units); decision
    (A, n_test) the test samples' decision values."""

    accuracy: jax.Array
    train_accuracy: jax.Array
    converged: jax.Array
    passes: jax.Array
    gap: jax.Array
    decision: jax.Array


@functools.partial(jax.jit, static_argnames=("k", "m"))
def ceiling_features(X, Y, k: int, m: int) -> jax.Array:
    """The ceiling's first stage, ReliefF on the whole pool: (A, m) feature indices (X (n, d), Y (A, n))."""
    return grid.select_features(X, Y, k, m)


@functools.partial(jax.jit, static_argnames=("svm", "scaling", "passes"), compiler_options=batch_svm.XLA_OPTIONS)
def ceiling_fit(X, Y, X_test, Y_test, tops, svm: learner.SVMConfig, scaling: str, passes: int) -> CeilingFit:
    """The ceiling's second stage: X (n, d), Y (A, n), X_test (n_test, d), Y_test (A, n_test), tops (A, m)
    from `ceiling_features`. The grid's stages with the whole pool as the bootstrap set: "bootstrap" and
    "pool" scaling agree here."""
    offset, scale = grid.pool_stats(X, "pool" if scaling == "bootstrap" else scaling)

    def one(top, y, y_test):
        off, sc = offset[top], scale[top]
        Z, Zt = (X[:, top] - off) / sc, (X_test[:, top] - off) / sc
        fit = batch_svm.SOLVERS[svm.bias](Z, y, svm.C, svm.tol, passes, jax.random.key(0))
        f_test = jnp.dot(Zt, fit.w, precision=jax.lax.Precision.HIGHEST) + fit.b
        f_train = jnp.dot(Z, fit.w, precision=jax.lax.Precision.HIGHEST) + fit.b
        return CeilingFit(accuracy=jnp.mean((f_test > 0) == (y_test == 1)),
                          train_accuracy=jnp.mean((f_train > 0) == (y == 1)), converged=fit.converged,
                          passes=fit.passes, gap=fit.gap, decision=f_test)

    # vmapped: the solver's loops are sequential chains of small steps, so the actions run side by side.
    return jax.vmap(one)(tops, Y, Y_test)
