"""Traversability labels out of physics: the robot's actions simulated in MuJoCo, batched on a device.

An *episode* is one (room, pose, action): the robot first turns in place by the action's angle, then
drives forward for a fixed time; the action is *traversable* when the robot's displacement along the
intended heading reaches `PhysicsConfig.success_fraction` of the free-drive distance (speed * drive_time,
m). Pushing or rolling an object away counts as traversable; walls, and objects it cannot move, stall it.

Entry points (m, s, rad; K = sum(PhysicsConfig.slots) object slots, A = len(angles_deg) actions):
* `make_episode(scene, pose (3,), angle (), config) -> Episode`: the K objects nearest the action's path.
* `make_simulator(config, trace_every, worlds) -> simulate(ep) -> Outcome` (or `(Outcome, Trace)`), pure
  and jit/vmap-able; `make_labeller(config, poses) -> label(scene, pose) -> Outcome (A, ...)`.
* `reference_outcome(ep, config) -> Outcome`, `ReferencePool`: the same episode in C `mj_step` (numpy),
  compiled from its own XML: the reference.
* `RolloutEngine(config).outcomes(eps) -> Outcome`: C MuJoCo at its own speed, one compiled template and
  `mujoco.rollout` over the host's threads: the CPU engine ("c") of the datasets (`physics.rollout`).
* `drop_flagged(out) -> (Outcome, n_dropped)`: implausible episodes are flagged, never labelled.

Design: one fixed model structure for every episode (`model.episode_mjcf`), compiled once; each episode
writes its sizes, poses and walls into the compiled model's leaves, so that one XLA program serves every
episode under `jax.vmap`. Two device engines, MJX in JAX ("mjx") and MuJoCo Warp through MJX ("warp"),
share one step loop (`simulate`); what differs between them is a small backend object picked once by
`PhysicsConfig.engine`. C MuJoCo, compiling each episode's own XML, is the reference both are tested on.

Modules: `config` (PhysicsConfig, Episode, Outcome), `episode` (episodes from scenes), `model` (the MJCF
model, controls, start state), `simulate` (the device step loop and its backends), `reference` (C,
per-episode XML), `rollout` (C, one template).
"""
from curiojax.physics.config import (ENGINES, Episode, Outcome, PhysicsConfig, WARP_INSTALL, kind_group,
                                     resolve_engine, slots_for_every_object, warp_installed)
from curiojax.physics.episode import _quat_of, corridor_distance, make_episode
from curiojax.physics.model import (MESH_SEGMENTS, PARK_HEIGHT, ROBOT_CLEARANCE, WALL_NAMES, WALL_NORMALS, controls,
                                    episode_mjcf, initial_qpos)
from curiojax.physics.reference import ReferencePool, cpu_worker, reference_outcome
from curiojax.physics.rollout import RolloutEngine, rollout_config
from curiojax.physics.simulate import BACKENDS, MjWarp, MjxJax, Trace, drop_flagged, make_labeller, make_simulator

__all__ = ["BACKENDS", "ENGINES", "MESH_SEGMENTS", "PARK_HEIGHT", "ROBOT_CLEARANCE", "WALL_NAMES", "WALL_NORMALS",
           "WARP_INSTALL", "Episode", "MjWarp", "MjxJax", "Outcome", "PhysicsConfig", "ReferencePool", "Trace",
           "_quat_of", "controls", "corridor_distance", "cpu_worker", "drop_flagged", "episode_mjcf",
           "initial_qpos", "kind_group", "make_episode", "make_labeller", "make_simulator", "reference_outcome",
           "RolloutEngine", "resolve_engine", "rollout_config", "slots_for_every_object", "warp_installed"]
