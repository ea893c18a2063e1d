"""Today's scanner against a git revision's, in one process on the same poses: seconds a scan of
`scan_raw` (median of interleaved repeats) and whether the ranges are the same bits.

    python bench/scanner_revision.py [--revision 4078f3e] [--rooms 4] [--poses 16] [--repeat 5] [--json FILE]

The revision's `curiojax/perception/scanner.py` is loaded from `git show` as a module of its own (its imports
are today's package). Writes results/bench/scanner-revision-<platform>.json.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from curiojax.infra.io import device_info, write_text_atomic
from curiojax.perception import scanner
from curiojax.perception.batch import PerceptionConfig
from curiojax.world.scene import place_robot, random_scene


def _module_at(revision: str):
    src = subprocess.run(["git", "show", f"{revision}:curiojax/perception/scanner.py"], check=True,
                         capture_output=True, text=True).stdout
    with tempfile.TemporaryDirectory() as tmp:   # the file is read once, when the module is run
        path = Path(tmp) / "scanner_at_revision.py"
        path.write_text(src)
        spec = importlib.util.spec_from_file_location("scanner_at_revision", path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod   # its dataclasses look their module up
        spec.loader.exec_module(mod)
    return mod


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--revision", default="4078f3e")
    ap.add_argument("--rooms", type=int, default=4)
    ap.add_argument("--poses", type=int, default=16, help="poses per room, vmapped in one call")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json")
    args = ap.parse_args()
    cfg = PerceptionConfig()
    scanners = {"revision": _module_at(args.revision), "today": scanner}
    fns = {k: jax.jit(jax.vmap(lambda h, p, m=m: m.scan_raw(h, p, cfg.scanner))) for k, m in scanners.items()}
    seconds = {k: [] for k in fns}
    same, fallback = True, 0
    for room in range(args.rooms):
        scene = random_scene(jax.random.key(100 + room), cfg.scene)
        keys = jax.random.split(jax.random.key(room), args.poses)
        poses, here = jax.jit(jax.vmap(lambda k: place_robot(k, scene, cfg.robot)))(keys)
        out = {k: jax.block_until_ready(f(here, poses)) for k, f in fns.items()}   # compiled, warm
        same &= bool(np.array_equal(np.asarray(out["revision"][0]), np.asarray(out["today"][0])))
        fallback += int(out["today"][1].uncertified_rays.sum())
        for _ in range(args.repeat):
            for k, f in fns.items():
                t0 = time.perf_counter()
                jax.block_until_ready(f(here, poses))
                seconds[k].append((time.perf_counter() - t0) / args.poses)
    info = device_info()
    res = dict(benchmark="scanner-revision", revision=args.revision, device=info, rooms=args.rooms,
               poses_per_call=args.poses, repeat=args.repeat,
               ms_per_scan={k: 1e3 * statistics.median(v) for k, v in seconds.items()},
               ranges_bit_identical=same, rays_through_the_fallback=fallback)
    res["speedup"] = res["ms_per_scan"]["revision"] / res["ms_per_scan"]["today"]
    path = Path(args.json or f"results/bench/scanner-revision-{info['platform']}.json")
    write_text_atomic(path, json.dumps(res, indent=1) + "\n")
    print(json.dumps(res["ms_per_scan"]), "identical", same, file=sys.stderr)
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
