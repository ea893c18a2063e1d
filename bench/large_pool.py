"""A `curiojax sweep --dataset` on a large synthetic pool: the learner at any pool size, end to end.

    python bench/large_pool.py [--n 100000] [--features 300] [--n-select 100] [--orderings 10]

Writes a scikit-learn `make_classification` dataset (n training + 2,000 test samples, one action) as a
user npz, runs the paper's nine cells on it through the command line (`curiojax sweep`, no ceiling:
its ReliefF on the whole pool takes O(n^2 d) time), and records the wall time and the peak resident
memory of the sweep process in results/bench/sweep-large-pool-<tag>.json.
"""
from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from curiojax.infra.io import peak_rss_gib

ROOT = Path(__file__).resolve().parents[1]
TOML = """[learn]
actions = "all"
orderings = {orderings}
checkpoints = [100, 250, 400]
curve_every = 10
n_select = {n_select}
neighbours = 10
C = 1.0
seed = 0
ceiling = false

[[learn.grid]]
rules = ["curious"]
tau = [0.5]
n_bootstrap = [10, 25, 50, 100]

[[learn.grid]]
rules = ["curious"]
tau = [0.05, 0.1, 0.5, 1.0, "none"]
n_bootstrap = [50]
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--features", type=int, default=300)
    ap.add_argument("--n-select", type=int, default=100)
    ap.add_argument("--orderings", type=int, default=10)
    ap.add_argument("--tag", default="cpu")
    args = ap.parse_args()
    from sklearn.datasets import make_classification
    from curiojax.infra.io import device_info, write_text_atomic
    X, y = make_classification(n_samples=args.n + 2000, n_features=args.features, n_informative=20,
                               n_redundant=10, flip_y=0.05, random_state=0)
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "pool.npz"
        np.savez(data, X_train=X[:args.n].astype(np.float32), y_train=y[:args.n], X_test=X[args.n:].astype(np.float32),
                 y_test=y[args.n:])
        toml = Path(tmp) / "large.toml"
        toml.write_text(TOML.format(orderings=args.orderings, n_select=args.n_select))
        out = Path(tmp) / "out"
        t0 = time.perf_counter()
        child = subprocess.run([sys.executable, "-m", "curiojax.cli", "sweep", str(toml), "--dataset", str(data),
                                "--out", str(out)], cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        peak = peak_rss_gib(children=True)
        if child.returncode != 0:
            print(child.stderr[-2000:], file=sys.stderr)
            return child.returncode
        acc = {}
        with open(out / "results.csv", newline="") as f:
            records = list(csv.DictReader(f))
        for rec in records:
            if rec["checkpoint"] == "400":
                acc.setdefault(f"{rec['rule']} n_bootstrap={rec['n_bootstrap']} tau={rec['tau']}", []).append(
                    float(rec["accuracy"]))
        meta = json.loads((out / "meta.json").read_text())
    record = dict(benchmark="sweep-large-pool", command="curiojax sweep <toml> --dataset <make_classification npz>",
                  n=args.n, n_test=2000, features=args.features, n_select=args.n_select, orderings=args.orderings,
                  cells=9, wall_s=wall, peak_rss_gb=peak, parts_s=meta["timings"]["parts_s"],
                  mean_accuracy_at_400={k: float(np.mean(v)) for k, v in acc.items()}, device=device_info())
    path = ROOT / "results" / "bench" / f"sweep-large-pool-{args.tag}.json"
    write_text_atomic(path, json.dumps(record, indent=1))
    print(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
