"""Time and convergence of the batch ceiling (`sweep.batch_ceiling`) on a dataset, for several budgets
of passes, as a sweep file's [learn] sets it up (all actions, its n_select, neighbours, C, scaling).

    python bench/ceiling.py DATASET.npz [--config sweeps/paper.toml] [--passes 1000 10000] [--json FILE]

Each budget runs twice (compilation, then warm). Writes results/bench/ceiling-<config name>-<platform>.json.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from curiojax import config, dataset, sweep
from curiojax.io import device_info, write_text_atomic


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--config", default="sweeps/paper.toml")
    ap.add_argument("--passes", type=int, nargs="+", default=[1000, 10_000])
    ap.add_argument("--json")
    args = ap.parse_args()
    cfg = config.load(args.config)
    data = dataset.load_dataset(args.dataset).learn_data()
    learn = cfg.learn
    actions = tuple(range(data.y_train.shape[0]))
    m = min(learn.n_select, data.X_train.shape[1])
    info = device_info()
    rows = []
    for passes in args.passes:
        seconds = []
        for _ in range(2):
            t0 = time.perf_counter()
            out = sweep.batch_ceiling(data, actions, m, learn.neighbours, learn.svm(), learn.scaling, passes)
            seconds.append(time.perf_counter() - t0)
        rows.append(dict(passes=passes, first_s=seconds[0], warm_s=seconds[1],
                         converged=np.asarray(out["converged"]).tolist(),
                         accuracy=[round(float(a), 4) for a in out["accuracy"]],
                         train_accuracy=[round(float(a), 4) for a in out["train_accuracy"]]))
        print(json.dumps(rows[-1]), flush=True)
    majority = [round(float(a), 4) for a in sweep.majority_rate(data, actions)]
    result = dict(benchmark="ceiling", dataset=str(args.dataset), config=args.config, device=info,
                  n=int(data.X_train.shape[0]), n_test=int(data.X_test.shape[0]), d=int(data.X_train.shape[1]),
                  m=m, scaling=learn.scaling, C=learn.C, majority=majority, rows=rows)
    path = Path(args.json or f"results/bench/ceiling-{cfg.name}-{info['platform']}.json")
    write_text_atomic(path, json.dumps(result, indent=1) + "\n")
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
