"""`curiojax label`: the actions' labels of a JSON scene and pose as one JSON object on stdout, and/or
(--out) a picture of the simulated paths of a random (or the given) room and pose."""
from __future__ import annotations

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from curiojax import physics as ph
from curiojax.experiment import plots
from curiojax.infra.errors import ConfigError
from curiojax.infra.io import check_file_destination, save_figure
from curiojax.world import scene as sc, scene_json

TRACE_EVERY = 10   # steps between the picture's path samples


def _c_engine(eps: ph.Episode, config: ph.PhysicsConfig, trace: bool):
    """The seven episodes stepped by C MuJoCo as the datasets' engine "c" steps them (numpy)."""
    with ph.RolloutEngine(config) as engine:
        result = engine.outcomes(jax.tree.map(np.asarray, eps), TRACE_EVERY if trace else 0)
    return result if trace else (result, None)


def _device_engine(eps: ph.Episode, config: ph.PhysicsConfig, trace: bool):
    simulate = ph.make_simulator(config, trace_every=TRACE_EVERY if trace else 0)
    result = jax.jit(jax.vmap(simulate))(eps)
    out, paths = result if trace else (result, None)
    return jax.tree.map(np.asarray, out), paths


def main(args) -> int:
    # auto: C, as [data] engine resolves it
    engine = ph.resolve_engine(args.engine, "--engine", '"c", "mjx", "auto"')
    # the C engine picks its own model (`physics.rollout_config`), as [data] engine = "c" does
    config = ph.PhysicsConfig(slots=tuple(args.slots or ph.PhysicsConfig().slots),
                              engine="warp" if engine == "warp" else "mjx")
    if args.out:
        check_file_destination(args.out, "--out")
    if args.scene:
        if args.pose is None:
            raise ConfigError("--pose X Y YAW must be given with --scene")
        scene = scene_json.load_scene(args.scene)
        scene_json.check_inside_walls(scene)
        if not scene_json.check_pose(scene, args.pose, allow_overlap=args.allow_overlap):
            print("curiojax label: warning: the robot's footprint at this pose overlaps an object or a wall",
                  file=sys.stderr)
        pose = jnp.asarray(args.pose, jnp.float32)
    else:
        if args.pose is not None:
            raise ConfigError("--pose needs --scene (a random room draws its own pose)")
        k_room, k_pose = jax.random.split(jax.random.PRNGKey(args.seed))
        pose, scene = sc.place_robot(k_pose, sc.random_scene(k_room, sc.SceneConfig()))
    angles = jnp.deg2rad(jnp.asarray(config.angles_deg, jnp.float32))
    eps = jax.jit(jax.vmap(ph.make_episode, in_axes=(None, None, 0, None)), static_argnums=3)(scene, pose, angles, config)
    o, trace = (_c_engine if engine == "c" else _device_engine)(eps, config, bool(args.out))
    actions = [{"angle_deg": float(a), "traversable": bool(o.traversable[i]),
                "displacement": round(float(o.displacement[i]), 4), "expected": round(config.expected, 4),
                "flagged": bool(o.flagged[i]), "contact": bool(o.contact[i])}
               for i, a in enumerate(config.angles_deg)]
    print(json.dumps({"actions": actions, "pose": [round(float(v), 6) for v in np.asarray(pose)],
                      "slots": list(config.slots), "engine": engine, "sim_time_s": float(o.sim_time[0]),
                      "success_fraction": config.success_fraction}))
    if args.out:
        save_figure(plots.paths_figure(scene, pose, eps, o, trace, config.angles_deg), args.out)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0
