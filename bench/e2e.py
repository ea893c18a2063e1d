"""End-to-end wall time of a sweep file, as `curiojax run` does it (data -> sweep -> report), with the
compilation told apart.

    python bench/e2e.py sweeps/paper.toml [--out results/paper] [--cache DIR] [--json results/bench/paper-<device>.json]
        [--engine c|mjx|warp] [--compile-cache DIR|none] [--no-warm]
    python bench/e2e.py sweeps/quick.toml --runs 2 [--compile-cache DIR] [--json FILE]

The dataset is always built (a fresh cache directory, default a temporary one), so the data step is timed.
Compilation: XLA's own compile seconds and the compilation cache's hits and misses
(`compile_cache.stats`); also the data step's first batch of each split against the median of its later
batches, and the grid and the ceiling run a second time, warm, on the same data (unless --no-warm).
Writes the results folder and the JSON. `--runs 2`: the same command twice, each in a fresh process
with a fresh results folder (under --out as first/ and second/, else temporary) and dataset cache but
one compilation cache (default: a new temporary folder, so that the first run is cold); with --cache
the datasets stay, as data0/ and data1/ in it; both runs' stage times, peak memory and tables hash side
by side in results/bench/<config name>-compile-cache-<platform>.json.
"""
from __future__ import annotations

import time

T_START = time.perf_counter()

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

from curiojax.data import build as dataset  # noqa: E402
from curiojax.data.config import config_hash  # noqa: E402
from curiojax.data.file import load_dataset  # noqa: E402
from curiojax.data.stats import label_stats  # noqa: E402
from curiojax.experiment import config, report, sweep  # noqa: E402
from curiojax.experiment.ceiling import batch_ceiling  # noqa: E402
from curiojax.experiment.prepare import data_config  # noqa: E402
from curiojax.infra import compile_cache  # noqa: E402
from curiojax.infra.io import device_info, peak_rss_gib, write_text_atomic  # noqa: E402
from curiojax.infra.memory import device_memory  # noqa: E402
from curiojax.learning.grid import bytes_per_ordering, orderings_per_chunk, run_grid  # noqa: E402

TARGET_S = 60.0  # the target: the whole paper, data included, on one H100


def _first_batch_excess(seconds: list[float]) -> float | None:
    """Seconds the first batch took beyond a typical later one (None with a single batch)."""
    if len(seconds) < 2:
        return None
    later = np.diff(seconds)
    return float(seconds[0] - np.median(later))


def _twice(args) -> int:
    """`--runs 2`: this script twice, each in its own process, sharing one compilation cache."""
    cfg = config.load(args.config)
    cc = args.compile_cache or tempfile.mkdtemp(prefix="curiojax-compile-")
    runs = []
    with tempfile.TemporaryDirectory(prefix="curiojax-e2e-") as tmp:
        for i in range(2):
            j = Path(tmp) / f"run{i}.json"
            out = f"{args.out}/{('first', 'second')[i]}" if args.out else f"{tmp}/out{i}"
            argv = [sys.executable, __file__, args.config, "--out", out, "--cache", f"{args.cache or tmp}/data{i}",
                    "--json", str(j), "--compile-cache", cc, "--no-warm"] + (["--engine", args.engine] if args.engine
                                                                               else [])
            t0 = time.perf_counter()
            subprocess.run(argv, check=True)
            run = json.loads(j.read_text())
            run["process_wall_s"] = time.perf_counter() - t0
            runs.append(run)
    info = runs[0]["device"]
    json_path = Path(args.json or f"results/bench/{cfg.name}-compile-cache-{info['platform']}.json")
    pair = lambda get: {"first": get(runs[0]), "second": get(runs[1])}   # noqa: E731
    result = {"benchmark": "compile-cache", "config": str(args.config), "device": info, "compile_cache": cc,
              "engine": runs[0]["data"]["engine"],
              "wall_s": {name: pair(lambda r: r["wall_s"][name]) for name in runs[0]["wall_s"]},
              **{key: pair(lambda r: r[key]) for key in ("process_wall_s", "compilation", "parts_s", "peak_rss_gib")},
              "data": runs[0]["data"],
              "same_tables": runs[0]["tables_sha256"] == runs[1]["tables_sha256"], "tables_sha256": runs[0]["tables_sha256"]}
    write_text_atomic(json_path, json.dumps(result, indent=1) + "\n")
    print(json.dumps(result["wall_s"]), json.dumps(result["compilation"]), file=sys.stderr)
    print(json_path)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--out", help="results folder (default results/<config name>)")
    ap.add_argument("--cache", help="dataset cache directory (default: a fresh temporary one)")
    ap.add_argument("--json", help="timing JSON (default results/bench/<config name>-<platform>.json)")
    ap.add_argument("--engine", choices=("c", "mjx", "warp"), help="[data] engine for this run (default: the file's)")
    ap.add_argument("--compile-cache", help="compilation cache folder, as `curiojax --compile-cache` (default: "
                                            "the command line's; with --runs 2 a new temporary one)")
    ap.add_argument("--no-warm", action="store_true", help="skip the warm reruns of the grid and the ceiling")
    ap.add_argument("--runs", type=int, choices=(1, 2), default=1, help="2: twice, in two processes (above)")
    args = ap.parse_args()
    if args.runs == 2:
        return _twice(args)
    compile_cache.enable(args.compile_cache)
    t_imports = time.perf_counter() - T_START
    info = device_info()
    cfg = config.load(args.config)
    out = Path(args.out or f"results/{cfg.name}")
    cache = Path(args.cache or tempfile.mkdtemp(prefix="curiojax-e2e-"))
    json_path = Path(args.json or f"results/bench/{cfg.name}-{info['platform']}.json")

    t0 = time.perf_counter()
    dcfg = data_config(cfg)
    if args.engine:
        dcfg = dataclasses.replace(dcfg, engine=args.engine)
    batches: dict = {}
    path = dataset.build_dataset(dcfg, cache_dir=cache, progress=True, timing=batches)
    ds = load_dataset(path)
    data = ds.learn_data()
    stats = label_stats(ds)
    t_data = time.perf_counter() - t0
    rss = {"data": peak_rss_gib()}

    t0 = time.perf_counter()
    sweep.run_sweep(cfg, data, out, data_id=f"dataset:{config_hash(dcfg)}", label_stats=stats,
                    timings=dict(data_s=t_data))
    t_sweep = time.perf_counter() - t0
    rss["sweep"] = peak_rss_gib()
    t0 = time.perf_counter()
    report.make_report(out)
    t_report = time.perf_counter() - t0
    total = time.perf_counter() - T_START
    compilation = compile_cache.stats().as_dict()
    tables_sha256 = hashlib.sha256(b"".join((out / t).read_bytes() for t in ("results.csv", "curves.csv"))).hexdigest()

    # Warm reruns: the same shapes hit the compiled grid and ceiling.
    meta = json.loads((out / "meta.json").read_text())
    parts = meta["timings"]["parts_s"]
    learn = cfg.learn
    gcfg = learn.grid(data.X_train.shape[1])
    actions = tuple(range(data.y_train.shape[0])) if learn.actions is None else learn.actions
    size = sweep.part_size(learn, len(actions))
    grid_warm = ceiling_warm = None
    if not args.no_warm:
        t0 = time.perf_counter()
        for i in range(0, len(actions), size):  # the parts of run_sweep, same shapes
            jax.block_until_ready(run_grid(sweep._action_data(data, actions[i:i + size]), gcfg,
                                           jax.random.key(learn.seed)))
        grid_warm = time.perf_counter() - t0
    grid_first = sum(v for k, v in parts.items() if k != "ceiling")
    part = sweep._action_data(data, actions[:size])   # a part's data: what run_grid sizes its chunks by
    chunk = gcfg.orderings_per_chunk or orderings_per_chunk(part, gcfg, len(jax.devices()))
    ceiling_first = parts.get("ceiling")
    if learn.ceiling and not args.no_warm:
        t0 = time.perf_counter()
        batch_ceiling(data, actions, gcfg.n_select, learn.neighbours, learn.svm(), gcfg.scaling,
                            learn.ceiling_passes)
        ceiling_warm = time.perf_counter() - t0

    compile_s = {"data_step": batches.get("compile_s"),
                 "data_train": _first_batch_excess(batches.get("train", [])),
                 "data_test": _first_batch_excess(batches.get("test", [])),
                 "grid": None if grid_warm is None else grid_first - grid_warm,
                 "ceiling": None if ceiling_warm is None else ceiling_first - ceiling_warm}
    known = sum(v for v in compile_s.values() if v is not None)
    result = {"benchmark": "end-to-end", "config": str(args.config), "device": info,
              "data": {"train": int(data.X_train.shape[0]), "test": int(data.X_test.shape[0]),
                       "features": int(data.X_train.shape[1]), "actions": int(data.y_train.shape[0]),
                       "engine": dcfg.engine, "batch": batches.get("batch"), "config_hash": config_hash(dcfg)},
              "grid": {"cells": len(gcfg.cells), "orderings": gcfg.orderings, "m": gcfg.n_select,
                       "orderings_per_chunk": chunk, "estimate_gib": chunk * bytes_per_ordering(part, gcfg) / 2**30},
              "device_memory_gib": {**device_memory(), "note": "the device's peak over the whole process (data "
                                    "step included), where the device keeps memory stats (a GPU)"},
              "wall_s": {"imports": t_imports, "data": t_data, "sweep": t_sweep, "report": t_report,
                         "total": total},
              "peak_rss_gib": {**rss, "note": "the process's peak resident memory (ru_maxrss) by the end of "
                               "each stage: data; then the sweep's grid and ceiling (the larger of all so far)"},
              "parts_s": parts, "grid_warm_s": grid_warm, "ceiling_warm_s": ceiling_warm,
              "data_batch_seconds": batches, "compile_estimate_s": compile_s, "compilation": compilation,
              "tables_sha256": tables_sha256,
              "total_without_compile_s": total - known,
              "target_s": TARGET_S, "target_met": bool(total <= TARGET_S), "results": str(out),
              "dataset": str(path)}
    write_text_atomic(json_path, json.dumps(result, indent=1) + "\n")
    print(json.dumps(result["wall_s"]), json.dumps(compile_s), file=sys.stderr)
    print(json_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
