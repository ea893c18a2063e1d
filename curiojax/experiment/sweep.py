"""The sweep runner: a parsed sweep file and labelled data in, a results folder out.

The results folder (every file written atomically with `curiojax.infra.io`):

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
a checksum (`curiojax.experiment.parts`); a part that fails a check is reported and recomputed, never used.
A rerun skips every part that is already there and sound, so an interrupted run resumes at the first unfinished
action, and the tables are built from the parts alone: the same whether or not the run was
interrupted, and the same for the same configuration, data and seed. A results folder holding another
configuration's hash is refused rather than mixed.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.data.file import LearnData
from curiojax.experiment import config as cf, parts as part_files
from curiojax.experiment.ceiling import batch_ceiling
from curiojax.experiment.tables import METRICS, ceiling_table, majority_rate, tables
from curiojax.infra import compile_cache
from curiojax.infra.errors import ConfigError
from curiojax.infra.io import device_info, package_versions, write_text_atomic
from curiojax.infra.progress import task as progress_task
from curiojax.learning.grid import run_grid
from curiojax.learning.grid_config import GridConfig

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
    parts' progress on stderr (`curiojax.infra.progress`). Raises ConfigError, before writing anything, when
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


def _run_parts(chunks, data: LearnData, gcfg: GridConfig, learn: cf.LearnConfig, key, out: Path, run_hash: str,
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
    """A finished part that proves itself (`curiojax.experiment.parts`), or None: absent, or damaged and reported."""
    part, why = part_files.load(path, spec)
    if why is not None:
        log(f"parts/{path.name} is damaged ({why}); recomputing it")
    return part
