"""The learner's settings side by side on one dataset: scaling x bias x REPROCESS budget.

Runs the grid (`curiojax.learning.grid.run_grid`) with the cells (curious, n_bootstrap, inf) and (curious,
n_bootstrap, 0.5) for each setting `SCALING:BIAS:REPROCESS[:FINISH]` and records, per checkpoint, the mean
test accuracy of both cells, the KKT violations of their models (median, max, the share within tol) and
the grid's seconds. The batch SVMs on the same samples are `curiojax bench online`'s job.

    python bench/learner_settings.py DATASET.npz --settings none:regularised:4:0 pool:free:20 \
        [--orderings 6] [--n-bootstrap 50] --out results/bench/learner-settings-<world>-cpu.json
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import jax
import numpy as np

from curiojax.benchmarks import online
from curiojax.infra.io import device_info, package_versions, write_text_atomic
from curiojax.learning import grid

CHECKPOINTS = (100, 250, 400)


def setting(text: str) -> dict:
    """SCALING:BIAS:REPROCESS[:FINISH] -> its fields (FINISH: SVMConfig's default when left out)."""
    parts = text.split(":")
    if len(parts) not in (3, 4):
        raise SystemExit(f"--settings: SCALING:BIAS:REPROCESS[:FINISH] (got {text!r})")
    out = dict(scaling=parts[0], bias=parts[1], reprocess=int(parts[2]))
    if len(parts) == 4:
        out["finish"] = int(parts[3])
    return out


def measure(data, s: dict, orderings: int, n_bootstrap: int) -> dict:
    n, d = data.X_train.shape
    cfg = online.grid_config(n, d, n_bootstrap, orderings, CHECKPOINTS, s["scaling"], s["bias"])
    svm = dataclasses.replace(cfg.svm, **{k: v for k, v in s.items() if k in ("reprocess", "finish")})
    cfg = dataclasses.replace(cfg, svm=svm)
    t = time.perf_counter()
    res = jax.block_until_ready(grid.run_grid(data, cfg, jax.random.key(online.KEY)))
    seconds = time.perf_counter() - t
    q = [cfg.score_at.index(k) for k in CHECKPOINTS]
    acc, viol = np.asarray(res.accuracy)[..., q], np.asarray(res.violation)[..., q]   # (A, O, 2, K)
    cells = {}
    for ci, name in enumerate(("tau_inf", "tau_0.5")):
        a, v = acc[:, :, ci], viol[:, :, ci]
        cells[name] = dict(accuracy=a.mean((0, 1)).round(4).tolist(),
                           violation_median=np.median(v, (0, 1)).tolist(), violation_max=v.max((0, 1)).tolist(),
                           converged_fraction=(v <= svm.tol).mean((0, 1)).round(4).tolist())
    return dict(setting=dict(s, finish=svm.finish, tol=svm.tol), seconds=round(seconds, 1), **cells)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset")
    p.add_argument("--settings", nargs="+", required=True, type=setting)
    p.add_argument("--orderings", type=int, default=6)
    p.add_argument("--n-bootstrap", type=int, default=50)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    data = online.load_file(args.dataset)
    rows = []
    for s in args.settings:
        rows.append(measure(data, s, args.orderings, args.n_bootstrap))
        print(json.dumps(rows[-1]), flush=True)
    out = dict(benchmark="learner-settings", command=" ".join(["python", "bench/learner_settings.py"] + sys.argv[1:]),
               device=device_info(), packages=package_versions(), dataset=args.dataset,
               data=dict(n_pool=int(data.X_train.shape[0]), n_test=int(data.X_test.shape[0]),
                         actions=int(data.y_train.shape[0])),
               orderings=args.orderings, n_bootstrap=args.n_bootstrap, checkpoints=list(CHECKPOINTS), rows=rows)
    write_text_atomic(args.out, json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
