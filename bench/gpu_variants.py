"""Where the scanner's GPU time goes: the same 256 scans under culling variants (rays/s each)."""
import dataclasses
import json
import time

import jax

from curiojax.benchmarks.scan import rooms_and_poses
from curiojax.perception.scanner import ScannerConfig, scan_raw

scenes, poses = rooms_and_poses(256)
base = ScannerConfig(noise=0.0)
variants = {"default": {}, "no_fallback": {"fallback_rays": 0}, "k4": {"candidates": 4}, "k4_nofb": {"candidates": 4, "fallback_rays": 0},
            "k12": {"candidates": 12}, "tile8": {"tile": 8}, "tile24": {"tile": 24, "candidates": 12}, "fb512": {"fallback_rays": 512}}
out = {}
for name, kw in variants.items():
    cfg = dataclasses.replace(base, **kw)
    fn = jax.jit(jax.vmap(lambda s, p: scan_raw(s, p, cfg)))
    r, info = jax.block_until_ready(fn(scenes, poses))
    t = time.perf_counter()
    for _ in range(5):
        r, info = fn(scenes, poses)
    jax.block_until_ready(r)
    sec = (time.perf_counter() - t) / 5
    out[name] = {"rays_per_s": 256 * 720 * 720 / sec, "inexact": int(info.inexact_rays.sum()), "uncert": float(info.uncertified_rays.mean())}
    print(name, json.dumps(out[name]), flush=True)
