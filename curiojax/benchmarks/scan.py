"""`curiojax bench scan`: scans/s and rays/s of the analytic scanner at several batch sizes, side by side
in the same run with `vmap(mjx.ray)` (cylinders as meshes) and, on the CPU, MuJoCo's C `mj_multiRay`
on the same scenes and cores. Writes results/bench/scan-<tag>.json (tag: cpu or gpu unless given)."""
from __future__ import annotations

import concurrent.futures
import json
import os
import time

import jax
import numpy as np

from curiojax.infra.io import device_info, write_text_atomic
from curiojax.perception.scanner import ScannerConfig, grid_world_directions, scan_raw, sensor_origin
from curiojax.world import scene as sc
from curiojax.world.mjcf import scene_to_mjcf


def _timed(fn, *args, repeats: int):
    jax.block_until_ready(fn(*args))
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / repeats


def rooms_and_poses(n: int, seed: int = 0):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    scenes = jax.jit(jax.vmap(sc.random_scene))(keys)
    poses, scenes = jax.jit(jax.vmap(sc.place_robot))(jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys), scenes)
    return scenes, poses


def bench_ours(batch: int, cfg: ScannerConfig, chunk: int) -> dict:
    scenes, poses = rooms_and_poses(batch)
    one = lambda s, p: scan_raw(s, p, cfg)
    fn = jax.jit(lambda s, p: jax.lax.map(lambda a: one(*a), (s, p), batch_size=min(chunk, batch)))
    t_compile = time.perf_counter()
    ranges, info = jax.block_until_ready(fn(scenes, poses))
    t_compile = time.perf_counter() - t_compile
    repeats = 1 if batch * cfg.width * cfg.height > 2e8 and jax.devices()[0].platform == "cpu" else 3
    sec = _timed(fn, scenes, poses, repeats=repeats)
    rays = batch * cfg.width * cfg.height
    return {"batch": batch, "seconds_per_batch": sec, "scans_per_s": batch / sec, "rays_per_s": rays / sec,
            "first_call_s": t_compile, "inexact_rays": int(info.inexact_rays.sum()),
            "uncertified_rays_per_scan": float(info.uncertified_rays.mean())}


def bench_mjx_ray(cfg: ScannerConfig, n_rays: int) -> dict:
    """vmap(mjx.ray) over n_rays rays of one scan of a 100-object room (cylinders as meshes)."""
    import mujoco
    from mujoco import mjx
    scenes, poses = rooms_and_poses(1)
    scene, pose = jax.tree.map(lambda a: a[0], scenes), poses[0]
    model = mujoco.MjModel.from_xml_string(scene_to_mjcf(scene, cylinders_as_mesh=True, mesh_segments=20))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    mx, dx = mjx.put_model(model), mjx.put_data(model, data)
    dirs = grid_world_directions(pose, cfg.height, cfg.width, cfg).reshape(-1, 3)
    pick = np.linspace(0, dirs.shape[0] - 1, n_rays).astype(int)
    dirs = dirs[pick]
    origin = sensor_origin(pose, cfg)
    fn = jax.jit(jax.vmap(lambda v: mjx.ray(mx, dx, origin, v)[0]))
    t_compile = time.perf_counter()
    jax.block_until_ready(fn(dirs))
    t_compile = time.perf_counter() - t_compile
    sec = _timed(fn, dirs, repeats=2)
    ours = jax.jit(lambda s, p: scan_raw(s, p, cfg)[0])
    ours_sec = _timed(ours, scene, pose, repeats=2)
    return {"rays": n_rays, "rays_per_s": n_rays / sec, "first_call_s": t_compile,
            "same_scene_ours_rays_per_s": cfg.width * cfg.height / ours_sec,
            "note": "one 100-object room, cylinders as 20-sided meshes; a subset of the 720x720 rays"}


def bench_mj_multiray(cfg: ScannerConfig, threads: int) -> dict:
    """MuJoCo's C mj_multiRay on the same rooms and rays, one call per scan, split over `threads`."""
    import mujoco
    scenes, poses = rooms_and_poses(4)
    jobs = []
    for i in range(4):
        scene, pose = jax.tree.map(lambda a: a[i], scenes), poses[i]
        model = mujoco.MjModel.from_xml_string(scene_to_mjcf(scene))
        dirs = np.ascontiguousarray(np.asarray(grid_world_directions(pose, cfg.height, cfg.width, cfg), np.float64)
                                    .reshape(-1, 3))
        jobs.append((model, np.asarray(sensor_origin(pose, cfg), np.float64), dirs))

    def cast(job, lo, hi):
        model, origin, dirs = job
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        n = hi - lo
        dist, gid = np.zeros(n), np.zeros(n, np.int32)
        mujoco.mj_multiRay(model, data, origin, np.ascontiguousarray(dirs[lo:hi]).ravel(), None, 1, -1, gid, dist,
                           None, n, cfg.max_range)

    n = cfg.width * cfg.height
    bounds = np.linspace(0, n, threads + 1).astype(int)
    with concurrent.futures.ThreadPoolExecutor(threads) as pool:
        t0 = time.perf_counter()
        for job in jobs:
            list(pool.map(lambda b: cast(job, *b), zip(bounds[:-1], bounds[1:])))
        sec = (time.perf_counter() - t0) / len(jobs)
    ours = jax.jit(lambda s, p: scan_raw(s, p, cfg)[0])
    ours_sec = np.mean([_timed(ours, jax.tree.map(lambda a: a[i], scenes), poses[i], repeats=2) for i in range(4)])
    return {"threads": threads, "rays_per_s": n / sec, "same_scenes_ours_rays_per_s": n / ours_sec,
            "ratio_ours_to_mj_multiRay": sec / ours_sec}


def run(out_dir: str = "results/bench", quick: bool = False, tag: str | None = None) -> int:
    """Times the scanner and its baselines; writes out_dir/scan-<tag>.json."""
    cfg = ScannerConfig(noise=0.0)
    info = device_info()
    on_gpu = info["platform"] == "gpu"
    batches = [1, 4] if quick else [1, 64, 1024]
    result = {"benchmark": "scan", "device": info, "scanner": {"width": cfg.width, "height": cfg.height,
              "tile": cfg.tile, "candidates": cfg.candidates, "objects": 100, "room_size": 3.0}, "ours": []}
    for b in batches:
        chunk = 256 if on_gpu else 16
        row = bench_ours(b, cfg, chunk)
        row["chunk"] = min(chunk, b)
        result["ours"].append(row)
        print(json.dumps(row))
    result["mjx_ray"] = bench_mjx_ray(cfg, 256 if quick else (65536 if on_gpu else 2048))
    print(json.dumps(result["mjx_ray"]))
    result["ratio_ours_to_mjx_ray"] = result["mjx_ray"]["same_scene_ours_rays_per_s"] / result["mjx_ray"]["rays_per_s"]
    threads = os.cpu_count() if not on_gpu else 1
    result["mj_multiRay"] = bench_mj_multiray(cfg, min(threads, 16))
    print(json.dumps(result["mj_multiRay"]))
    tag = tag or ("gpu" if on_gpu else "cpu")
    path = write_text_atomic(os.path.join(out_dir, f"scan-{tag}.json"), json.dumps(result, indent=1))
    print(f"wrote {path}")
    return 0
