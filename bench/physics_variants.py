"""Compares MJX model variants of the physics labeller on one device: compile time, env-steps/s and
label agreement with the first variant on the same random episodes. Usage:
python bench/physics_variants.py OUT.json BATCH 'dict(...)' 'dict(...)' ..."""
import json
import sys
import time

import jax
import numpy as np

from curiojax import physics as ph
from curiojax.benchmarks.physics import episodes
from curiojax.infra.io import device_info

out_path, batch = sys.argv[1], int(sys.argv[2])
rows, ref = [], None
for spec in sys.argv[3:]:
    cfg = ph.PhysicsConfig(**eval(spec))
    eps = episodes(batch, cfg)
    fn = jax.jit(jax.vmap(ph.make_simulator(cfg)))
    t0 = time.perf_counter()
    o = jax.block_until_ready(fn(eps))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    o = jax.tree.map(np.asarray, jax.block_until_ready(fn(eps)))
    sec = time.perf_counter() - t0
    if ref is None:
        ref = o
    row = dict(variant=spec, batch=batch, first_call_s=first, seconds=sec, env_steps_per_s=batch * cfg.n_steps / sec,
               traversable=float(o.traversable.mean()), flagged=int(o.flagged.sum()),
               agree_with_first=float((o.traversable == ref.traversable).mean()))
    rows.append(row)
    print(json.dumps(row), flush=True)
    with open(out_path, "w") as f:
        json.dump(dict(device=device_info(), rows=rows), f, indent=1)
