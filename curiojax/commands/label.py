"""`curiojax label`: the actions' labels of a JSON scene and pose as one JSON object on stdout, and/or
(--out) a picture of the simulated paths of a random (or the given) room and pose."""
from __future__ import annotations

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from curiojax import physics as ph
from curiojax import plots
from curiojax import scene as sc
from curiojax.errors import ConfigError, check
from curiojax.io import save_figure


def main(args) -> int:
    config = ph.PhysicsConfig(slots=tuple(args.slots)) if args.slots else ph.PhysicsConfig()
    if args.scene:
        if args.pose is None:
            raise ConfigError("--pose X Y YAW must be given with --scene")
        scene = sc.load_scene(args.scene)
        pose = jnp.asarray(args.pose, jnp.float32)
        half = float(scene.room_size) / 2
        check(bool(np.all(np.isfinite(args.pose))) and abs(args.pose[0]) < half and abs(args.pose[1]) < half,
              "--pose", f"finite, with |x|, |y| < {half} m (inside the room)", args.pose)
    else:
        if args.pose is not None:
            raise ConfigError("--pose needs --scene (a random room draws its own pose)")
        k_room, k_pose = jax.random.split(jax.random.PRNGKey(args.seed))
        pose, scene = sc.place_robot(k_pose, sc.random_scene(k_room, sc.SceneConfig()))
    angles = jnp.deg2rad(jnp.asarray(config.angles_deg, jnp.float32))
    eps = jax.vmap(ph.make_episode, in_axes=(None, None, 0, None))(scene, pose, angles, config)
    simulate = ph.make_simulator(config, trace_every=10 if args.out else 0)
    result = jax.jit(jax.vmap(simulate))(eps)
    out, trace = result if args.out else (result, None)
    o = jax.tree.map(np.asarray, out)
    actions = [{"angle_deg": float(a), "traversable": bool(o.traversable[i]),
                "displacement": round(float(o.displacement[i]), 4), "expected": round(config.expected, 4),
                "flagged": bool(o.flagged[i]), "contact": bool(o.contact[i])}
               for i, a in enumerate(config.angles_deg)]
    print(json.dumps({"actions": actions, "pose": [round(float(v), 6) for v in np.asarray(pose)],
                      "slots": list(config.slots), "sim_time_s": float(o.sim_time[0]),
                      "success_fraction": config.success_fraction}))
    if args.out:
        save_figure(plots.paths_figure(scene, pose, eps, o, trace, config.angles_deg), args.out)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0
