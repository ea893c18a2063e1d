"""The room as a wander run changes it: an episode's outcome written back into the scene (robot pose,
the simulated objects' centres and yaws), the objects an episode must hold (near the robot, moved,
missed by the last simulation, more than the slots), and the kinematic turn in place when nothing is
afforded. Pure functions of (scene, episode, outcome), tested one by one."""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from curiojax import physics as ph
from curiojax.world import scene as sc
from curiojax.world.scene import RobotConfig, Scene, footprint_clear


def turn_in_place(scene: Scene, pose: jax.Array, key: jax.Array, angle: float, robot: RobotConfig = RobotConfig(),
                  tolerance: float = 0.01) -> tuple[jax.Array, jax.Array]:
    """The nothing-afforded move: pose (3,) after turning in place by `angle` rad to a random side, or to
    the other side if the first is blocked, or the same pose if both are (returns (pose, turned () bool)).
    A side is free when the robot's footprint is clear (`scene.footprint_clear`, `tolerance` m of overlap
    allowed) at 1/3, 2/3 and all of the turn."""
    first = jnp.where(jax.random.bernoulli(key), 1.0, -1.0)
    sides = jnp.stack([first, -first])
    frac = jnp.array([1 / 3, 2 / 3, 1.0])
    yaws = pose[2] + sides[:, None] * angle * frac[None]                                  # (2, 3)
    poses = jnp.concatenate([jnp.broadcast_to(pose[:2], (2, 3, 2)), yaws[..., None]], -1)
    free = jax.vmap(jax.vmap(lambda p: footprint_clear(scene, p, robot, clearance=-tolerance)))(poses).all(-1)
    yaw = jnp.where(free[0], yaws[0, -1], jnp.where(free[1], yaws[1, -1], pose[2]))
    return jnp.stack([pose[0], pose[1], _wrap(yaw)]), jnp.any(free)


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def yaw_of(kind: jax.Array, quat: jax.Array) -> jax.Array:
    """(K,) scene yaw of objects of `kind` (K,) at orientation quat (K, 4) (w, x, y, z): the heading of
    the local x axis, or of the axis (local z) of a lying cylinder; 0 for spheres (as `random_scene`)."""
    w, x, y, z = (quat[..., i] for i in range(4))
    yaw_x = jnp.arctan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))
    yaw_z = jnp.arctan2(2 * (y * z - w * x), 2 * (x * z + w * y))
    return jnp.where(kind == sc.SPHERE, 0.0, jnp.where(kind == sc.LYING_CYLINDER, yaw_z, yaw_x))


def _room_index(ep: ph.Episode, n_slots: int) -> jax.Array:
    """(K,) the room object of each episode slot; inactive slots get n_slots, which a scatter with
    mode="drop" leaves out."""
    return jnp.where(ep.active, ep.index, n_slots)


def apply_outcome(scene: Scene, ep: ph.Episode, out: ph.Outcome) -> Scene:
    """The scene after an episode: each active slot's object (at scene slot ep.index) gets its final
    centre (x, y) and yaw. Inactive slots change nothing."""
    idx = _room_index(ep, scene.n_slots)
    xy = scene.xy.at[idx].set(out.object_pos[:, :2].astype(scene.xy.dtype), mode="drop")
    yaw = scene.yaw.at[idx].set(yaw_of(ep.kind, out.object_quat).astype(scene.yaw.dtype), mode="drop")
    return dataclasses.replace(scene, xy=xy, yaw=yaw)


def simulated_mask(n_slots: int, ep: ph.Episode) -> jax.Array:
    """(N,) bool: the room's objects that the episode simulates (its active slots)."""
    return jnp.zeros(n_slots, bool).at[_room_index(ep, n_slots)].set(True, mode="drop")


def near_robot(scene: Scene, pose: jax.Array, robot: RobotConfig = RobotConfig(), margin: float = 0.02) -> jax.Array:
    """(N,) bool: valid objects whose footprint comes within `margin` (m) of the circle the robot's
    footprint sweeps when it turns in place at `pose`."""
    radius = 0.5 * math.hypot(robot.length, robot.width)
    yaw, hx, hy, rho = sc.footprint(scene)
    gap = sc.footprints_gap(pose[:2], 0.0, 0.0, 0.0, radius, scene.xy, yaw, hx, hy, rho)
    return scene.valid & (gap < margin)


def moved_objects(scene: Scene, ep: ph.Episode, out: ph.Outcome, threshold: float = 1e-3) -> jax.Array:
    """(N,) bool: the room's objects that the episode simulated and moved more than `threshold` (m) on
    the floor."""
    travel = jnp.zeros(scene.n_slots).at[_room_index(ep, scene.n_slots)].set(
        jnp.linalg.norm(out.object_pos[:, :2] - ep.pos[:, :2], axis=-1), mode="drop")
    return simulated_mask(scene.n_slots, ep) & (travel > threshold)


def missed_objects(scene: Scene, ep: ph.Episode, out: ph.Outcome, tolerance: float,
                   robot: RobotConfig = RobotConfig()) -> jax.Array:
    """(N,) bool: valid objects the episode did not simulate that overlap, by more than `tolerance` (m),
    the robot's final footprint, or the final footprint of an object the episode moved by more than
    `tolerance` deeper than that object's footprint overlapped it at the start. Every object rests on the
    floor, so footprints decide; the growth matters for round objects, whose footprints overlap while
    they touch (two spheres of radii r1 and r2 by (sqrt(r1) - sqrt(r2))^2)."""
    simulated = simulated_mask(scene.n_slots, ep)
    after = apply_outcome(scene, ep, out)
    yaw, hx, hy, rho = sc.footprint(after)
    pose = out.robot_pose
    robot_gap = sc.footprints_gap(pose[:2], pose[2], 0.5 * robot.length, 0.5 * robot.width, 0.0,
                                  after.xy, yaw, hx, hy, rho)
    moved = moved_objects(scene, ep, out)
    pair = lambda a: a[:, None]

    def gaps(s, fp):
        y, x, h, r = fp
        return sc.footprints_gap(pair(s.xy), pair(y), pair(x), pair(h), pair(r),
                                 s.xy[None], y[None], x[None], h[None], r[None])      # (N, N)
    before, now = gaps(scene, sc.footprint(scene)), gaps(after, (yaw, hx, hy, rho))
    deeper = (now < -tolerance) & (now < jnp.minimum(before, 0.0) - tolerance)
    hit_by_moved = jnp.any(moved[:, None] & deeper, axis=0)
    return scene.valid & ~simulated & ((robot_gap < -tolerance) | hit_by_moved)


def overflows(scene: Scene, force: jax.Array, slots) -> jax.Array:
    """() bool: some kind group has more forced valid objects than `slots` (its `PhysicsConfig.slots`)
    holds, so that no episode can simulate them all."""
    group = ph.kind_group(scene.kind)
    counts = jnp.sum((force & scene.valid)[:, None] & (group[:, None] == jnp.arange(3)), axis=0)
    return jnp.any(counts > jnp.asarray(slots))
