"""`curiojax bench learn --pool N [N ...]`: the learner's time and peak memory against the pool size n.

Each n runs in its own process (`python -m curiojax.benchmarks.learn_pool N ...`), so that its peak
resident memory (`ru_maxrss`) is its own: the paper's nine cells on synthetic data (`learn.synthetic`:
d = 300 features, m = 100 selected, 1,000 test samples; 1 action and 1 ordering unless given), compiled
and run once, then run again (warm). Beside each measurement, `grid.bytes_per_ordering`'s estimate; an n
whose estimate exceeds `--max-gb` is reported as not run. Today's solver keeps an n x n Gram per
(action, bootstrap size): its memory grows as n squared (the learner issue's baseline).
Writes results/bench/learn-pool-<tag>.json.
"""
from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

from curiojax.io import device_info, write_text_atomic

SIZES = dict(n_features=300, n_select=100, n_test=1000, actions=1, orderings=1)


def measure(n: int, n_features: int, n_select: int, n_test: int, actions: int, orderings: int) -> dict:
    """One pool size, in this process: seconds cold and warm, peak RSS (GB)."""
    import jax
    from curiojax.benchmarks.learn import synthetic
    from curiojax.grid import PAPER_CELLS, GridConfig, LearnData, run_grid
    X, y, Xt, yt = synthetic(n, n_test, n_features, actions)
    data = LearnData.create(X, y, Xt, yt)
    cfg = GridConfig(cells=PAPER_CELLS, orderings=orderings, n_select=n_select)
    t0 = time.perf_counter()
    jax.block_until_ready(run_grid(data, cfg, jax.random.key(0)))
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(run_grid(data, cfg, jax.random.key(1)))
    warm = time.perf_counter() - t0
    return dict(n=n, cold_s=cold, warm_s=warm, peak_rss_gb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20)


def estimate_gb(n: int, n_features: int, n_select: int, n_test: int, actions: int, orderings: int) -> float:
    """`grid.bytes_per_ordering` times the orderings, without building the data (GB)."""
    import jax
    from curiojax.grid import PAPER_CELLS, GridConfig, bytes_per_ordering
    shapes = SimpleNamespace(y_train=jax.ShapeDtypeStruct((actions, n), "int32"),   # only the shapes are read
                             X_test=jax.ShapeDtypeStruct((n_test, n_features), "float32"))
    return orderings * bytes_per_ordering(shapes, GridConfig(cells=PAPER_CELLS, n_select=n_select)) / 2**30


def run(pools: list[int], out_dir: str = "results/bench", tag: str | None = None, max_gb: float = 16.0,
        timeout_s: int = 1800, **sizes) -> int:
    sizes = dict(SIZES, **sizes)
    rows = []
    path = Path(out_dir) / f"learn-pool-{tag or 'cpu'}.json"
    for n in pools:
        est = estimate_gb(n, **sizes)
        if est > max_gb:
            rows.append(dict(n=n, run=False, estimate_gb=est, reason=f"estimate above --max-gb {max_gb:g}"))
        else:
            args = [str(n)] + [str(sizes[k]) for k in SIZES]
            child = subprocess.run([sys.executable, "-m", "curiojax.benchmarks.learn_pool", *args],
                                   capture_output=True, text=True, timeout=timeout_s)
            if child.returncode == 0:
                rows.append(dict(json.loads(child.stdout.strip().splitlines()[-1]), run=True, estimate_gb=est))
            else:
                rows.append(dict(n=n, run=False, estimate_gb=est, reason=child.stderr.strip().splitlines()[-1][:200]))
        print(json.dumps(rows[-1]), flush=True)
        write_text_atomic(path, json.dumps(dict(benchmark="learn-pool", solver="dual with an n x n Gram (today's)",
                                                device=device_info(), sizes=sizes, cells=9, rows=rows), indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    n, *rest = (int(a) for a in sys.argv[1:])
    print(json.dumps(measure(n, *rest)))
