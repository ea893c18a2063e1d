"""`curiojax bench scale`: wall time of the sweep grid and of the data step against the number of devices.

The grid is `sweeps/dense.toml`'s (100 orderings x 20 tau x 10 n_bootstrap x 7 actions = 140,000
learners) on synthetic data of the paper's shape (`benchmarks.learn.synthetic`: the time does not depend
on the labels); the data step is `build.build_dataset` of `poses` training poses (scans, features and
MJX labels on an accelerator; the C engine on a CPU). Each is run on the first k devices for k = 1, 2,
4, ... and all of them, compiled first and then timed; scaling efficiency(k) = t(1) / (k t(k)). The
target is >= 0.9 from one to all GPUs of a machine. `--quick`: small shapes, for a smoke run
(e.g. on a CPU with XLA_FLAGS=--xla_force_host_platform_device_count=4).
"""
from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import time

import jax

from curiojax.benchmarks.learn import synthetic
from curiojax.data import build as dataset
from curiojax.data.config import DataConfig
from curiojax.data.file import LearnData
from curiojax.experiment import config
from curiojax.infra.io import device_info, write_text_atomic
from curiojax.learning.grid import run_grid

# sweeps/dense.toml's cells (tests/test_sweep.py checks that the file parses to them)
DENSE_TAUS = (0.02, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.25, 1.5, 2.0, 3.0, 5.0,
              float("inf"))
DENSE_BOOTSTRAP = (10, 20, 30, 40, 50, 60, 70, 80, 90, 100)
DENSE = config.LearnConfig(orderings=100, sets=(config.CellSet(tau=DENSE_TAUS, n_bootstrap=DENSE_BOOTSTRAP),),
                           curve_every=50, ceiling=False)
FULL = dict(n_pool=3000, n_test=2000, n_features=35_100, poses=4096, batch=512)
QUICK = dict(n_pool=200, n_test=100, n_features=400, poses=16, batch=8)


def device_counts(n: int) -> list[int]:
    counts = [1]
    while counts[-1] * 2 <= n:
        counts.append(counts[-1] * 2)
    return counts if counts[-1] == n else counts + [n]


def grid_config(quick: bool) -> config.LearnConfig:
    if quick:
        return dataclasses.replace(DENSE, orderings=8, checkpoints=(20, 50), n_select=50,
                                   sets=(config.CellSet(tau=(0.1, 0.5, float("inf")), n_bootstrap=(10, 20)),))
    return DENSE


def run(out_dir: str = "results/bench", quick: bool = False, tag: str | None = None) -> int:
    """Times the dense grid and the data step over 1, 2, 4, ... devices; writes out_dir/scale-<tag>.json."""
    sizes = QUICK if quick else FULL
    devices = jax.devices()
    info = device_info()
    info["devices"] = [f"{d.platform}:{d.id} {d.device_kind}" for d in devices]
    learn = grid_config(quick)
    X, y, Xt, yt = synthetic(sizes["n_pool"], sizes["n_test"], sizes["n_features"], 7)
    data = LearnData.create(X, y, Xt, yt)
    gcfg = learn.grid(sizes["n_features"])
    tag = tag or f"{info['platform']}-{len(devices)}dev"
    path = os.path.join(out_dir, f"scale-{tag}.json")
    result = {"benchmark": "scale", "device": info,
              "grid": {"learners": 7 * gcfg.orderings * len(gcfg.cells), "orderings": gcfg.orderings,
                       "cells": len(gcfg.cells), "pool": sizes["n_pool"], "test": sizes["n_test"],
                       "features": sizes["n_features"], "m": gcfg.n_select, "rows": []},
              "data": {"poses": sizes["poses"], "batch": sizes["batch"], "rows": []}}
    for k in device_counts(len(devices)):
        use = devices[:k]
        t0 = time.perf_counter()
        jax.block_until_ready(run_grid(data, gcfg, jax.random.key(0), devices=use))
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(run_grid(data, gcfg, jax.random.key(1), devices=use))
        sec = time.perf_counter() - t0
        result["grid"]["rows"].append({"devices": k, "seconds": sec, "compile_and_first_s": first})
        print(json.dumps({"grid": result["grid"]["rows"][-1]}), flush=True)
        write_text_atomic(path, json.dumps(result, indent=1))
    for k in device_counts(len(devices)):
        cfg = DataConfig(train_poses=sizes["poses"], test_poses=sizes["batch"], batch=sizes["batch"])
        with tempfile.TemporaryDirectory() as cache:
            timing: dict = {}
            dataset.build_dataset(cfg, cache, progress=False, timing=timing, devices=devices[:k])
        train = timing["train"]
        warm = train[-1] - train[0]  # every batch after the first (which compiled the step)
        result["data"]["rows"].append({"devices": k, "engine": cfg.engine, "batches": len(train),
                                       "seconds_after_first_batch": warm, "first_batch_s": train[0],
                                       "poses_per_s": (sizes["poses"] - sizes["batch"]) / warm if warm > 0 else None})
        print(json.dumps({"data": result["data"]["rows"][-1]}), flush=True)
        write_text_atomic(path, json.dumps(result, indent=1))
    for part, key in (("grid", "seconds"), ("data", "seconds_after_first_batch")):
        rows = result[part]["rows"]
        t1 = rows[0][key]
        for r in rows:
            r["efficiency"] = t1 / (r["devices"] * r[key]) if r[key] else None
    result["target_efficiency"] = 0.9
    write_text_atomic(path, json.dumps(result, indent=1))
    print(f"wrote {path}")
    return 0
