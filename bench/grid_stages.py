"""Where the grid's time goes, stage by stage (issue 31): the pool's scaling statistics (`pool_stats`,
once), then for a chunk of orderings `select` (ReliefF on every bootstrap set and the scaling), `start`
(the bootstrap models), `run_streams` (the online learning of every run) and `score` (the test
products), each compiled on its own and timed warm, beside the whole `run_grid` of the same cells, data
and orderings in one jit (the sum of the stages should be close to it).

    python bench/grid_stages.py [--dataset FILE.npz] [--config sweeps/paper.toml] [--actions 0]
        [--orderings 10] [--repeat 2] [--json FILE]

One action and 10 orderings in one chunk is one part of `curiojax run` on a CPU. Without --dataset:
synthetic data at the paper's shapes (3,000 + 2,000 poses, 35,100 features; `benchmarks.learn.synthetic`).
Writes results/bench/grid-stages-<config name>-<platform>.json: per stage its compile and warm seconds
(the median of --repeat runs) and its share of their sum; the whole grid's warm seconds.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from curiojax.benchmarks.learn import same_sums, stage_data
from curiojax.experiment import config
from curiojax.infra.io import device_info, write_text_atomic
from curiojax.learning import grid
from curiojax.learning.scaling import pool_stats


def _timed(f, *args, repeat: int) -> tuple[float, float, object]:
    """(seconds of the first call, its compilation included; median warm seconds; the result)."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(f(*args))
    first = time.perf_counter() - t0
    warm = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(f(*args))
        warm.append(time.perf_counter() - t0)
    return first, statistics.median(warm), out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", help="a dataset npz (default: synthetic data at the paper's shapes)")
    ap.add_argument("--config", default="sweeps/paper.toml", help="the sweep file whose [learn] sets the cells")
    ap.add_argument("--actions", type=int, nargs="+", default=[0])
    ap.add_argument("--orderings", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--shape", type=int, nargs=3, default=(3000, 2000, 35_100), metavar=("N", "N_TEST", "D"),
                    help="the synthetic data's pool, test set and features")
    ap.add_argument("--json")
    args = ap.parse_args()
    sweep = config.load(args.config)
    data = stage_data(args.dataset, args.shape, args.actions)
    cfg = sweep.learn.grid(int(data.X_train.shape[1]))
    cfg = dataclasses.replace(cfg, orderings=args.orderings, orderings_per_chunk=args.orderings)
    key = jax.random.key(sweep.learn.seed)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(args.orderings))

    stages = {}
    first, warm, stats = _timed(jax.jit(pool_stats, static_argnames="scaling"), data.X_train, cfg.scaling,
                                repeat=args.repeat)
    stages["pool_stats"] = dict(first_s=first, warm_s=warm)
    XT_test = jnp.asarray(data.X_test.T)
    first, warm, sel = _timed(same_sums(grid.select), data, stats, cfg, keys, repeat=args.repeat)
    stages["select"] = dict(first_s=first, warm_s=warm)
    first, warm, st = _timed(same_sums(grid.start), data, cfg, sel, repeat=args.repeat)
    stages["start"] = dict(first_s=first, warm_s=warm)
    first, warm, res = _timed(same_sums(grid.run_streams), cfg, sel, st, repeat=args.repeat)
    stages["run_streams"] = dict(first_s=first, warm_s=warm, labelled=int(res.interactions.sum()),
                                 read=int(res.candidates.sum()), runs=int(res.interactions.shape[0]))
    first, warm, _ = _timed(same_sums(grid.score), data, XT_test, cfg, sel, res,
                            repeat=args.repeat)
    stages["score"] = dict(first_s=first, warm_s=warm)
    total = sum(s["warm_s"] for s in stages.values())
    for s in stages.values():
        s["share"] = round(s["warm_s"] / total, 4)
    first, warm, _ = _timed(lambda: grid.run_grid(data, cfg, key), repeat=args.repeat)
    info = device_info()
    path = Path(args.json or f"results/bench/grid-stages-{sweep.name}-{info['platform']}.json")
    out = dict(benchmark="grid-stages", config=args.config, dataset=args.dataset or f"synthetic {tuple(args.shape)}",
               device=info, actions=args.actions, orderings=args.orderings, cells=len(cfg.cells),
               distinct_runs=len(grid.distinct_cells(cfg.cells)[0]), n=int(data.X_train.shape[0]),
               d=int(data.X_train.shape[1]), m=cfg.n_select, n_test=int(data.X_test.shape[0]),
               score_at=len(cfg.score_at), repeat=args.repeat, stages=stages, stages_warm_s=total,
               run_grid=dict(first_s=first, warm_s=warm))
    write_text_atomic(path, json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: round(v["warm_s"], 2) for k, v in stages.items()}), f"run_grid warm {warm:.2f} s",
          file=sys.stderr)
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
