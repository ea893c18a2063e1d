"""`curiojax bench learn --pool N [N ...]`: the learner's time and peak memory against the pool size n,
today's solver beside a baseline revision's, in one run.

Each (solver, n) runs in its own process (`python -m curiojax.benchmarks.learn_pool N ...`), so that its
peak resident memory (`ru_maxrss`) is its own: the paper's nine cells on synthetic data
(`learn.synthetic`: d features, m selected, n_test test samples; A actions, O orderings; by default
d = 300, m = 100, 1,000, 1, 1), compiled and run once, then run again (warm). The baseline is the
package as it was at a git revision (default `BASELINE`: the last with the n x n Gram solver), unpacked
with `git archive` into a temporary folder (or a folder already holding it) and run the same way; an n
whose estimate (that revision's `grid.bytes_per_ordering`) exceeds `--max-gb` is reported, not run.
Writes results/bench/learn-pool-<tag>.json.
"""
from __future__ import annotations

import json
import resource  # not curiojax.infra.io.peak_rss_gib: measure() runs against a baseline package too
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

SIZES = dict(n_features=300, n_select=100, n_test=1000, actions=1, orderings=1)
BASELINE = "3aafa25"   # the dual solver with an n x n Gram per (action, bootstrap size)


def _grid_api() -> SimpleNamespace:
    """The grid's names from the package on the path: today's stage folders, or a baseline's flat modules.
    Told apart by the package's files, not by trying an import: an editable install would serve today's
    subpackages under a baseline's `curiojax` (setuptools' finder maps the children of the name it installed)."""
    import curiojax
    if (Path(curiojax.__file__).parent / "grid.py").exists():  # a revision before the stage folders
        from curiojax.grid import PAPER_CELLS, GridConfig, LearnData, bytes_per_ordering, run_grid
    else:
        from curiojax.data.file import LearnData
        from curiojax.learning.grid import bytes_per_ordering, run_grid
        from curiojax.learning.grid_config import PAPER_CELLS, GridConfig
    return SimpleNamespace(LearnData=LearnData, run_grid=run_grid, bytes_per_ordering=bytes_per_ordering,
                           PAPER_CELLS=PAPER_CELLS, GridConfig=GridConfig)


def measure(n: int, n_features: int, n_select: int, n_test: int, actions: int, orderings: int, warm: int = 1) -> dict:
    """One pool size, in this process: seconds cold and (when `warm`) warm, peak RSS (GB)."""
    import jax
    from curiojax.benchmarks.learn import synthetic
    g = _grid_api()
    X, y, Xt, yt = synthetic(n, n_test, n_features, actions)
    data = g.LearnData.create(X, y, Xt, yt)
    del X, Xt
    cfg = g.GridConfig(cells=g.PAPER_CELLS, orderings=orderings, n_select=n_select)
    t0 = time.perf_counter()
    jax.block_until_ready(g.run_grid(data, cfg, jax.random.key(0)))
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = jax.block_until_ready(g.run_grid(data, cfg, jax.random.key(1))) if warm else None
    warm_s = time.perf_counter() - t0 if warm else None
    return dict(n=n, cold_s=cold, warm_s=warm_s, peak_rss_gb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
                mean_accuracy_at_400=None if res is None else float(res.accuracy[..., -1].mean()))


def estimate_gb(n: int, n_features: int, n_select: int, n_test: int, actions: int, orderings: int) -> float:
    """`grid.bytes_per_ordering` times the orderings, plus the data, without building it (GB)."""
    import jax
    g = _grid_api()
    shapes = SimpleNamespace(y_train=jax.ShapeDtypeStruct((actions, n), "int32"),   # only the shapes are read
                             X_test=jax.ShapeDtypeStruct((n_test, n_features), "float32"))
    cfg = g.GridConfig(cells=g.PAPER_CELLS, orderings=orderings, n_select=n_select)
    data = 4 * (n + 2 * n_test) * n_features
    return (orderings * g.bytes_per_ordering(shapes, cfg) + data) / 2**30


def run(pools: list[int], out_dir: str = "results/bench", tag: str | None = None, max_gb: float = 16.0,
        timeout_s: int = 3600, baseline: str | None = BASELINE, cold_only: bool = False, **sizes) -> int:
    # imported here, not at the top: the children import this file against a baseline's package too
    from curiojax.benchmarks.baseline import ROOT, child, unpack
    from curiojax.infra.io import device_info, write_text_atomic
    sizes = dict(SIZES, **{k: v for k, v in sizes.items() if v is not None})
    path = Path(out_dir) / f"learn-pool-{tag or 'cpu'}.json"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        old = unpack(baseline, tmp) if baseline not in (None, "none") else None
        solvers = [("today", ROOT)] + ([(f"baseline {baseline}", old)] if old else [])
        for n in pools:
            args = [str(n)] + [str(sizes[k]) for k in SIZES]
            for name, cwd in solvers:
                ok, est = child(__file__, cwd, "estimate_gb", args, timeout_s)
                row = dict(solver=name, n=n, estimate_gb=est if ok else None)
                if ok and est > max_gb:
                    row.update(run=False, reason=f"estimate above --max-gb {max_gb:g}")
                else:
                    ok, out = child(__file__, cwd, "measure", args + (["0"] if cold_only else []), timeout_s)
                    row.update(dict(out, run=True) if ok else dict(run=False, reason=out))
                rows.append(row)
                print(json.dumps(row), flush=True)
                write_text_atomic(path, json.dumps(dict(
                    benchmark="learn-pool", solvers=[s for s, _ in solvers], device=device_info(), sizes=sizes,
                    cells=9, baseline=baseline if old else ("none asked for" if baseline in (None, "none")
                                                            else f"{baseline}: not available (git archive failed)"),
                    rows=rows), indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    fn, *numbers = sys.argv[1:]
    print(json.dumps(dict(measure=measure, estimate_gb=estimate_gb)[fn](*(int(a) for a in numbers))))
