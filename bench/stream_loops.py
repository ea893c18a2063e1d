"""Where the online stream's time goes: its while loops counted, and its time at several numbers of
orderings (issue 33: the learnable world's 100 orderings on one GPU).

    python bench/stream_loops.py [--dataset FILE.npz] [--config sweeps/learnable100.toml]
        [--orderings 10 50] [--actions 0 1 2 3 4 5 6] [--repeat 2] [--json FILE]

For each --orderings O, one chunk of O orderings (R = O x actions x distinct cells runs side by side on an
accelerator, as `run_grid` runs a chunk): `grid.select` and `grid.start` once, then `grid.run_streams`
compiled (its compiled memory beside `grid.bytes_per_ordering`'s estimate, which sizes the chunks) and
timed warm (the median of --repeat), then compiled again with every while loop of
`learning.stream` counted: each loop's runs and iterations by its site (function:line), one
`jax.debug.callback` per run of a loop (that run's time is not reported), and after every labelling the
runs still learning (what a labelling reads for runs that are done). With two or more O, the warm
seconds against R give what a labelling costs per run (the slots read) beside what it costs at any R (the
launches). --trace: one more warm call of the first chunk size under `jax.profiler`, the device's
lines summed (kernels and XLA ops by seconds, busy against wall seconds: how launch-bound the stream is).
Without --dataset: synthetic data at the paper's shapes (`benchmarks.learn.synthetic`).
Writes results/bench/stream-loops-<config name>-<platform>.json.
"""
from __future__ import annotations

import argparse
import collections
import dataclasses
import functools
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.benchmarks.learn import same_sums, stage_data
from curiojax.experiment import config
from curiojax.infra.io import device_info, write_text_atomic
from curiojax.infra.memory import device_memory
from curiojax.learning import grid, stream
from curiojax.learning.scaling import pool_stats


def counted(f, *args):
    """f(*args) traced with every jax.lax.while_loop counted: ({site: {"runs", "iterations"}}, the runs
    still learning after each labelling, in order, where the runs went through one stream, else [])."""
    counts = collections.defaultdict(lambda: [0, 0])
    live = []
    plain = jax.lax.while_loop

    def record(site, n):
        counts[site][0] += 1
        counts[site][1] += int(n)

    def labelled(i, n):
        live.append((int(i), int(n)))

    def while_loop(cond, body, init):
        caller = sys._getframe(1)
        site = f"{caller.f_code.co_name}:{caller.f_lineno}"

        def counting(c):
            new = body(c[0])
            if isinstance(new, stream._Learning):   # the labellings: how many runs are still learning
                jax.debug.callback(labelled, c[1], jnp.sum(~new.reading.done))
            return new, c[1] + 1

        out, n = plain(lambda c: cond(c[0]), counting, (init, jnp.int32(0)))
        jax.debug.callback(functools.partial(record, site), n)
        return out

    jax.clear_caches()   # or a new jit of the same function reuses the plain trace
    jax.lax.while_loop = while_loop
    try:
        jax.block_until_ready(same_sums(f)(*args))
        jax.effects_barrier()
    finally:
        jax.lax.while_loop = plain
        jax.clear_caches()
    streams = sum(v[0] for k, v in counts.items() if k.startswith("stream:"))
    # with one stream (an accelerator's layout) its labellings in order; a CPU's several streams: none
    return {k: dict(runs=v[0], iterations=v[1]) for k, v in sorted(counts.items())}, \
        [n for _, n in sorted(live)] if streams == 1 else []


def device_time(f, *args, top: int = 15, plane: str = "/device:") -> dict:
    """One call of f(*args) (compiled already) under the profiler, its device planes summed: per line
    (a GPU's streams, its XLA ops) the events, their seconds and the `top` names by seconds; the busy
    seconds (the union of the line's events) against the call's wall seconds. Empty without a device plane."""
    folder = tempfile.mkdtemp(prefix="stream-trace-")
    jax.profiler.start_trace(folder)
    t0 = time.perf_counter()
    jax.block_until_ready(f(*args))
    wall = time.perf_counter() - t0
    jax.profiler.stop_trace()
    lines = {}
    for path in Path(folder).rglob("*.xplane.pb"):
        for xplane in jax.profiler.ProfileData.from_file(str(path)).planes:
            if not xplane.name.startswith(plane):
                continue
            for line in xplane.lines:
                spans = sorted((e.start_ns, e.start_ns + e.duration_ns, e.name) for e in line.events)
                if not spans:
                    continue
                by_name = collections.defaultdict(lambda: [0, 0.0])
                busy, end = 0.0, -np.inf
                for a, b, name in spans:
                    by_name[name][0] += 1
                    by_name[name][1] += (b - a) * 1e-9
                    busy += max(0.0, b - max(a, end)) * 1e-9
                    end = max(end, b)
                names = sorted(by_name.items(), key=lambda kv: -kv[1][1])[:top]
                lines[f"{xplane.name} {line.name}"] = dict(
                    events=len(spans), seconds=sum(v[1] for v in by_name.values()), busy_s=busy,
                    top=[dict(name=k[:120], calls=v[0], seconds=v[1]) for k, v in names])
    shutil.rmtree(folder, ignore_errors=True)
    return dict(wall_s=wall, lines=lines)


def one(data, sweep, orderings: int, repeat: int, trace: bool = False) -> dict:
    """The stream of one chunk of `orderings` orderings: times, loop counts, sizes."""
    cfg = sweep.learn.grid(int(data.X_train.shape[1]))
    cfg = dataclasses.replace(cfg, orderings=orderings, orderings_per_chunk=orderings)
    key = jax.random.key(sweep.learn.seed)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(orderings))
    stats = jax.jit(pool_stats, static_argnames="scaling")(data.X_train, cfg.scaling)
    sel = jax.block_until_ready(same_sums(grid.select)(data, stats, cfg, keys))
    st = jax.block_until_ready(same_sums(grid.start)(data, cfg, sel))
    t0 = time.perf_counter()
    run = same_sums(grid.run_streams).lower(cfg, sel, st).compile()
    compile_s = time.perf_counter() - t0
    memory = run.memory_analysis()
    t0 = time.perf_counter()
    res = jax.block_until_ready(run(sel, st))
    first = time.perf_counter() - t0
    warm = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = jax.block_until_ready(run(sel, st))
        warm.append(time.perf_counter() - t0)
    profile = device_time(run, sel, st) if trace else None
    loops, live = counted(grid.run_streams, cfg, sel, st)
    R, L = (int(x) for x in res.snapshots.shape[::2])
    m = int(res.final.Z.shape[-1])
    gib = lambda b: None if b is None else b / 2**30   # noqa: E731
    return dict(orderings=orderings, runs=R, slots=L, m=m, compile_s=compile_s, first_s=first,
                warm_s=statistics.median(warm),
                memory_gib=dict(temp=gib(getattr(memory, "temp_size_in_bytes", None)),
                                arguments=gib(getattr(memory, "argument_size_in_bytes", None)),
                                outputs=gib(getattr(memory, "output_size_in_bytes", None)),
                                estimate=gib(orderings * grid.bytes_per_ordering(data, cfg)),
                                device=device_memory()),
                warm_all_s=warm, labelled=int(res.interactions.sum()), read=int(res.candidates.sum()),
                slot_bytes_per_run=4 * L * (m + L), loops=loops, labellings=len(live),
                live_mean=float(np.mean(live)) if live else None,
                live_at_tenths=[live[int(f * (len(live) - 1))] for f in np.linspace(0, 1, 11)] if live else None,
                profile=profile)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", help="a dataset npz (default: synthetic data at the paper's shapes)")
    ap.add_argument("--config", default="sweeps/learnable100.toml", help="the sweep file whose [learn] sets the cells")
    ap.add_argument("--orderings", type=int, nargs="+", default=[10, 50])
    ap.add_argument("--actions", type=int, nargs="+", default=list(range(7)))
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--trace", action="store_true", help="profile one more warm call of the first chunk size")
    ap.add_argument("--shape", type=int, nargs=3, default=(3000, 2000, 35_100), metavar=("N", "N_TEST", "D"),
                    help="the synthetic data's pool, test set and features")
    ap.add_argument("--json")
    args = ap.parse_args()
    sweep = config.load(args.config)
    data = stage_data(args.dataset, args.shape, args.actions)
    rows = []
    for o in args.orderings:
        rows.append(one(data, sweep, o, args.repeat, trace=args.trace and o == args.orderings[0]))
        r = rows[-1]
        print(f"{o} orderings, R = {r['runs']}: {r['warm_s']:.2f} s warm ({r['first_s']:.1f} s first); "
              + ", ".join(f"{k} {v['iterations']}" for k, v in r["loops"].items()), file=sys.stderr)
    fit = None
    if len(rows) > 1:   # warm seconds = a + b R: b what a run adds, a what any R pays
        b, a = np.polyfit([r["runs"] for r in rows], [r["warm_s"] for r in rows], 1)
        fit = dict(seconds_at_any_R=float(a), seconds_per_run=float(b))
    info = device_info()
    path = Path(args.json or f"results/bench/stream-loops-{sweep.name}-{info['platform']}.json")
    out = dict(benchmark="stream-loops", config=args.config, dataset=args.dataset or f"synthetic {tuple(args.shape)}",
               device=info, actions=args.actions, svm=dataclasses.asdict(sweep.learn.svm()), chunks=rows, fit=fit)
    write_text_atomic(path, json.dumps(out, indent=1) + "\n")
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
