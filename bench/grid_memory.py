"""The grid's compiled memory against the estimate that sizes its chunks (`grid.bytes_per_ordering`).

    python bench/grid_memory.py [--config sweeps/learnable100.toml] [--orderings 1 2 4 8 16]
        [--shape 3000 2000 35100] [--actions 7] [--side-by-side] [--json FILE]

For each O: the whole grid of one chunk of O orderings (`grid._run_grid`, as `run_grid` compiles it) is
lowered on abstract arrays of the data's shapes (nothing is allocated or run) and compiled; XLA's
memory analysis (temporaries, arguments, outputs) beside O x `bytes_per_ordering`. The slope of the
temporaries over O is what an ordering really adds on this backend; `run_grid` takes as many orderings
a chunk as `memory_budget()` holds by the estimate. --side-by-side: on a CPU, every run in one stream as on
an accelerator (a CPU's own layout runs each cell in a stream of its own). Writes
results/bench/grid-memory-<config name>-<platform>.json.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.data.file import LearnData
from curiojax.experiment import config
from curiojax.infra import xla
from curiojax.infra.io import device_info, write_text_atomic
from curiojax.infra.memory import memory_budget
from curiojax.learning import grid


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="sweeps/learnable100.toml")
    ap.add_argument("--orderings", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    ap.add_argument("--shape", type=int, nargs=3, default=(3000, 2000, 35_100), metavar=("N", "N_TEST", "D"))
    ap.add_argument("--actions", type=int, default=7)
    ap.add_argument("--side-by-side", action="store_true", help="a CPU: every run in one stream")
    ap.add_argument("--json")
    args = ap.parse_args()
    if args.side_by_side:
        xla.SIDE_BY_SIDE.pop(jax.default_backend(), None)
    sweep = config.load(args.config)
    (n, n_test, d), a = args.shape, args.actions
    S = jax.ShapeDtypeStruct
    data = LearnData(S((n, d), jnp.float32), S((a, n), jnp.int32), S((n_test, d), jnp.float32),
                     S((a, n_test), jnp.int32))
    rows = []
    for o in args.orderings:
        cfg = dataclasses.replace(sweep.learn.grid(d), orderings=o, orderings_per_chunk=o)
        t0 = time.perf_counter()
        mem = grid._run_grid.lower(data, cfg, jax.random.key(0)).compile().memory_analysis()
        rows.append(dict(orderings=o, compile_s=time.perf_counter() - t0, temp_gib=mem.temp_size_in_bytes / 2**30,
                         arguments_gib=mem.argument_size_in_bytes / 2**30, outputs_gib=mem.output_size_in_bytes / 2**30,
                         estimate_gib=o * grid.bytes_per_ordering(data, cfg) / 2**30))
        print(json.dumps(rows[-1]), file=sys.stderr)
    fit = None
    if len(rows) > 1:
        slope, fixed = np.polyfit([r["orderings"] for r in rows], [r["temp_gib"] for r in rows], 1)
        fit = dict(per_ordering_gib=float(slope), fixed_gib=float(fixed),
                   estimate_per_ordering_gib=rows[-1]["estimate_gib"] / rows[-1]["orderings"])
    info = device_info()
    path = Path(args.json or f"results/bench/grid-memory-{sweep.name}-{info['platform']}.json")
    write_text_atomic(path, json.dumps(dict(
        benchmark="grid-memory", config=args.config, device=info, shape=dict(n=n, n_test=n_test, d=d, actions=a),
        side_by_side=bool(args.side_by_side) or jax.default_backend() != "cpu",
        memory_budget_gib=memory_budget() / 2**30, rows=rows, fit=fit), indent=1) + "\n")
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
