"""End-to-end wall time of a sweep file, as `curiojax run` does it (data -> sweep -> report), with the
compilation told apart.

    python bench/e2e.py sweeps/paper.toml [--out results/paper] [--cache DIR] [--json results/bench/paper-<device>.json]

The dataset is always built (a fresh cache directory, default a temporary one), so the data step is timed.
Compilation: the data step's first batch of each split against the median of its later batches; the
grid and the ceiling are run a second time, warm, on the same data. Writes the results folder and the JSON.
"""
from __future__ import annotations

import time

T_START = time.perf_counter()

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

from curiojax import config, dataset, report, sweep  # noqa: E402
from curiojax.io import device_info  # noqa: E402
from curiojax.grid import run_grid  # noqa: E402
from curiojax.io import write_text_atomic  # noqa: E402

TARGET_S = 60.0  # the target: the whole paper, data included, on one H100


def _first_batch_excess(seconds: list[float]) -> float | None:
    """Seconds the first batch took beyond a typical later one (None with a single batch)."""
    if len(seconds) < 2:
        return None
    later = np.diff(seconds)
    return float(seconds[0] - np.median(later))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--out", help="results folder (default results/<config name>)")
    ap.add_argument("--cache", help="dataset cache directory (default: a fresh temporary one)")
    ap.add_argument("--json", help="timing JSON (default results/bench/<config name>-<platform>.json)")
    args = ap.parse_args()
    t_imports = time.perf_counter() - T_START
    info = device_info()
    cfg = config.load(args.config)
    out = Path(args.out or f"results/{cfg.name}")
    cache = Path(args.cache or tempfile.mkdtemp(prefix="curiojax-e2e-"))
    json_path = Path(args.json or f"results/bench/{cfg.name}-{info['platform']}.json")

    t0 = time.perf_counter()
    dcfg = sweep.data_config(cfg)
    batches: dict = {}
    path = dataset.build_dataset(dcfg, cache_dir=cache, progress=True, timing=batches)
    ds = dataset.load_dataset(path)
    data = ds.learn_data()
    stats = dataset.label_stats(ds)
    t_data = time.perf_counter() - t0

    t0 = time.perf_counter()
    sweep.run_sweep(cfg, data, out, data_id=f"dataset:{dataset.config_hash(dcfg)}", label_stats=stats,
                    timings=dict(data_s=t_data))
    t_sweep = time.perf_counter() - t0
    t0 = time.perf_counter()
    report.make_report(out)
    t_report = time.perf_counter() - t0
    total = time.perf_counter() - T_START

    # Warm reruns: the same shapes hit the compiled grid and ceiling.
    meta = json.loads((out / "meta.json").read_text())
    parts = meta["timings"]["parts_s"]
    learn = cfg.learn
    gcfg = learn.grid(data.X_train.shape[1])
    actions = tuple(range(data.y_train.shape[0])) if learn.actions is None else learn.actions
    size = sweep.part_size(learn, len(actions))
    t0 = time.perf_counter()
    for i in range(0, len(actions), size):  # the parts of run_sweep, same shapes
        jax.block_until_ready(run_grid(sweep._action_data(data, actions[i:i + size]), gcfg, jax.random.key(learn.seed)))
    grid_warm = time.perf_counter() - t0
    grid_first = sum(v for k, v in parts.items() if k != "ceiling")
    ceiling_first = parts.get("ceiling")
    ceiling_warm = None
    if learn.ceiling:
        t0 = time.perf_counter()
        sweep.batch_ceiling(data, actions, gcfg.n_select, learn.neighbours, learn.svm(), gcfg.scaling)
        ceiling_warm = time.perf_counter() - t0

    compile_s = {"data_train": _first_batch_excess(batches.get("train", [])),
                 "data_test": _first_batch_excess(batches.get("test", [])),
                 "grid": grid_first - grid_warm,
                 "ceiling": None if ceiling_warm is None else ceiling_first - ceiling_warm}
    known = sum(v for v in compile_s.values() if v is not None)
    result = {"benchmark": "end-to-end", "config": str(args.config), "device": info,
              "data": {"train": int(data.X_train.shape[0]), "test": int(data.X_test.shape[0]),
                       "features": int(data.X_train.shape[1]), "actions": int(data.y_train.shape[0]),
                       "engine": dcfg.engine, "batch": dcfg.batch, "config_hash": dataset.config_hash(dcfg)},
              "grid": {"cells": len(gcfg.cells), "orderings": gcfg.orderings, "m": gcfg.n_select},
              "wall_s": {"imports": t_imports, "data": t_data, "sweep": t_sweep, "report": t_report,
                         "total": total},
              "parts_s": parts, "grid_warm_s": grid_warm, "ceiling_warm_s": ceiling_warm,
              "data_batch_seconds": batches, "compile_estimate_s": compile_s,
              "total_without_compile_s": total - known,
              "target_s": TARGET_S, "target_met": bool(total <= TARGET_S), "results": str(out),
              "dataset": str(path)}
    write_text_atomic(json_path, json.dumps(result, indent=1) + "\n")
    print(json.dumps(result["wall_s"]), json.dumps(compile_s), file=sys.stderr)
    print(json_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
