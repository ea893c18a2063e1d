"""GPU sanity check: the scanner on the accelerator against MuJoCo's C mj_multiRay on the host CPU."""
import json
import sys

import jax
import numpy as np

from curiojax.perception.scanner import ScannerConfig, grid_world_directions, scan_raw, sensor_origin
from curiojax.world import scene as sc
from curiojax.world.mjcf import reference_ranges

cfg = ScannerConfig(noise=0.0)
worst, rows = 0.0, []
for seed in range(int(sys.argv[1]) if len(sys.argv) > 1 else 4):
    key = jax.random.PRNGKey(seed)
    scene = sc.random_scene(key)
    pose, scene = sc.place_robot(jax.random.fold_in(key, 1), scene)
    ranges, info = jax.jit(scan_raw, static_argnums=2)(scene, pose, cfg)
    ref = reference_ranges(scene, np.asarray(sensor_origin(pose, cfg)),
                           np.asarray(grid_world_directions(pose, cfg.height, cfg.width, cfg)), cfg.max_range)
    err = np.abs(np.asarray(ranges) - ref)
    rows.append({"seed": seed, "max_err_m": float(err.max()), "rays_over_1mm": int((err > 1e-3).sum()),
                 "inexact_rays": int(info.inexact_rays)})
print(json.dumps({"device": jax.devices()[0].device_kind, "scans": rows}))
