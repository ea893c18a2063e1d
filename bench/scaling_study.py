"""Which features should the SVM see: as they are, or standardised with the bootstrap set's statistics?

Runs the grid (`curiojax.grid.run_grid`) on a built dataset with each `GridConfig.scaling`, the paper's
Fig. 5 and Fig. 6 cells, and, as an independent reference, scikit-learn's LinearSVC (C = 1, hinge) trained
on each ordering's first n_bootstrap candidates with all features, raw and standardised the same way.
Every accuracy is set against the majority-class rate (`sweep.majority_rate`: "always blocked").

    python bench/scaling_study.py results/cache/<hash>.npz [--orderings 4] [--out results/bench/scaling-study-cpu.json]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

import jax
import numpy as np

from curiojax import grid
from curiojax.io import device_info
from curiojax.dataset import load_dataset
from curiojax.io import write_text_atomic
from curiojax.sweep import majority_rate

SETTINGS = grid.PAPER_CELLS


def sklearn_reference(ds, orderings: int, sizes, seed: int) -> dict:
    """LinearSVC on the first nb candidates of random orderings, all features; per scaling, per nb: mean
    test accuracy over actions and orderings."""
    from sklearn.svm import LinearSVC
    rng = np.random.default_rng(seed)
    n = ds.X_train.shape[0]
    out = {"none": {}, "bootstrap": {}}
    perms = [rng.permutation(n) for _ in range(orderings)]
    for nb in sizes:
        acc = {"none": [], "bootstrap": []}
        for p in perms:
            Xb = ds.X_train[p[:nb]]
            mu, sd = Xb.mean(0), Xb.std(0)
            sd = np.where(sd > 1e-6, sd, 1.0)
            for a in range(ds.y_train.shape[0]):
                yb = ds.y_train[a, p[:nb]]
                for scaling, (tr, te) in {"none": (Xb, ds.X_test),
                                          "bootstrap": ((Xb - mu) / sd, (ds.X_test - mu) / sd)}.items():
                    if yb.min() == yb.max():  # one class only: the model answers it
                        acc[scaling].append(float(np.mean(ds.y_test[a] == yb[0])))
                        continue
                    clf = LinearSVC(C=1.0, loss="hinge", dual=True, max_iter=20000).fit(tr, yb)
                    acc[scaling].append(float(np.mean(clf.predict(te) == ds.y_test[a])))
        for scaling in out:
            out[scaling][str(nb)] = round(float(np.mean(acc[scaling])), 4)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--orderings", type=int, default=4)
    ap.add_argument("--out", default="results/bench/scaling-study-cpu.json")
    ap.add_argument("--no-sklearn", action="store_true", help="leave out the scikit-learn reference")
    ap.add_argument("--scalings", nargs="+", default=list(grid.SCALINGS), choices=grid.SCALINGS,
                    help="scalings to run (default all); results of others already in --out are kept")
    args = ap.parse_args()
    ds = load_dataset(args.dataset)
    data = ds.learn_data()
    majority = majority_rate(data, tuple(range(ds.y_train.shape[0])))
    result = {"study": "feature scaling", "device": device_info(), "dataset": str(args.dataset),
              "config_hash": ds.config_hash, "labeller": ds.labeller,
              "train": list(ds.X_train.shape), "test": list(ds.X_test.shape),
              "train_traversable_rate": ds.y_train.mean(1).round(4).tolist(),
              "test_majority_rate": majority.round(4).tolist(), "test_majority_mean": round(float(majority.mean()), 4),
              "orderings": args.orderings, "grid": {}}
    try:  # keep what an earlier run of other scalings measured on the same dataset
        old = json.loads(open(args.out).read())
        if old.get("config_hash") == ds.config_hash and old.get("orderings") == args.orderings:
            result["grid"] = old.get("grid", {})
            if "sklearn_linearsvc_all_features" in old:
                result["sklearn_linearsvc_all_features"] = old["sklearn_linearsvc_all_features"]
    except (OSError, ValueError):
        pass
    n = ds.X_train.shape[0]
    report_at = tuple(c for c in (25, 100, 250, 400) if c < n)
    for scaling in args.scalings:
        cfg = grid.GridConfig(cells=SETTINGS, orderings=args.orderings, checkpoints=report_at,
                              curve_every=max(report_at), scaling=scaling)
        t0 = time.perf_counter()
        res = jax.block_until_ready(grid.run_grid(data, cfg, jax.random.key(0)))
        acc = np.asarray(res.accuracy)                     # (A, O, S, Q)
        reached = np.asarray(res.reached)
        q = [cfg.score_at.index(c) for c in report_at]
        cells = []
        for si, s in enumerate(SETTINGS):
            cells.append({"n_bootstrap": s.n_bootstrap, "tau": "inf" if math.isinf(s.tau) else s.tau,
                          "median_accuracy": {str(c): round(float(np.median(acc[:, :, si, qi])), 4)
                                              for c, qi in zip(report_at, q)},
                          "mean_accuracy": {str(c): round(float(acc[:, :, si, qi].mean()), 4)
                                            for c, qi in zip(report_at, q)},
                          "reached": {str(c): round(float(reached[:, :, si, qi].mean()), 3)
                                      for c, qi in zip(report_at, q)},
                          "interactions_mean": round(float(np.asarray(res.interactions)[:, :, si].mean()), 1)})
        result["grid"][scaling] = {"seconds": round(time.perf_counter() - t0, 2), "cells": cells}
        print(scaling, json.dumps(cells), file=sys.stderr, flush=True)
        write_text_atomic(args.out, json.dumps(result, indent=1))
    if not args.no_sklearn:
        result["sklearn_linearsvc_all_features"] = sklearn_reference(ds, args.orderings, (10, 25, 50, 100), 0)
        write_text_atomic(args.out, json.dumps(result, indent=1))
        print(json.dumps(result["sklearn_linearsvc_all_features"]), file=sys.stderr)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
