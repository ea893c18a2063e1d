"""Episodes from scenes: which of a room's objects one action meets, as the arrays of an `Episode`.

`make_episode(scene, pose (3,) m/rad, angle () rad, config) -> Episode` picks, per slot group (boxes,
spheres, cylinders), the objects nearest the corridor that the robot's centre sweeps on this action
(`corridor_distance`, (N,) m); the rest of the room is left out of the simulation. Fixed slot counts keep
every episode the same shape, so that one compiled model serves them all; slots that find no object stay
inactive (their kind is still their group's, so that their geom and inertia stay well defined).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from curiojax.physics.config import Episode, PhysicsConfig, kind_group
from curiojax.world import scene as sc
from curiojax.world.scene import Scene


def _quat_of(rot: jax.Array) -> jax.Array:
    """(..., 4) quaternion (w, x, y, z) of (..., 3, 3) rotations (all proper; branch-free Shepperd)."""
    m = rot
    t = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = jnp.stack([
        jnp.stack([1 + t, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
        jnp.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                   m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        jnp.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                   1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], m[..., 1, 2] + m[..., 2, 1]], -1),
        jnp.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                   1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1)], -2)
    diag = jnp.stack([t, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = jnp.take_along_axis(cands, jnp.argmax(diag, -1)[..., None, None], -2)[..., 0, :]
    q = best / jnp.linalg.norm(best, axis=-1, keepdims=True)
    return q * jnp.where(q[..., :1] < 0, -1.0, 1.0)


def corridor_distance(scene: Scene, pose: jax.Array, heading: jax.Array, length: float) -> jax.Array:
    """(N,) gap (m) between each object's footprint circle and the segment the robot's centre sweeps,
    from pose[:2] for `length` m along `heading`; invalid slots get +inf."""
    d = jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    rel = scene.xy - pose[:2]
    along = jnp.clip(rel @ d, 0.0, length)
    dist = jnp.linalg.norm(rel - along[:, None] * d, axis=-1) - sc.footprint_radius(scene)
    return jnp.where(scene.valid, dist, jnp.inf)


def make_episode(scene: Scene, pose: jax.Array, angle: jax.Array, config: PhysicsConfig = PhysicsConfig(),
                 force: jax.Array | None = None) -> Episode:
    """The episode of action `angle` (rad) from `pose` (x, y, yaw) in `scene`: per slot group, the objects
    nearest the corridor swept by the robot's centre (drive distance, the robot's half-length and the largest
    object, which a pushed object can carry ahead of it). force: (N,) bool, objects taken before every
    other of their group (as many as the group's slots hold, nearest the corridor first), e.g. the ones
    a first simulation ran into without simulating them. Pure."""
    heading = pose[2] + angle
    # a pushed object runs ahead of the robot's front face and can hit objects up to its own size further on
    reach = config.expected + 0.5 * config.robot.length + config.max_object_size
    gap = corridor_distance(scene, pose, heading, reach)
    if force is not None:
        gap = jnp.where(force & scene.valid, gap - 1e3, gap)   # first, and among themselves by the corridor
    group = kind_group(scene.kind)
    idx, active = [], []
    for g, n in enumerate(config.slots):
        if n == 0:
            continue
        mine = jnp.where(group == g, gap, jnp.inf)
        take = min(n, scene.n_slots)
        _, i = jax.lax.top_k(-mine, take)
        a = jnp.isfinite(mine[i])
        if take < n:
            i = jnp.concatenate([i, jnp.zeros(n - take, i.dtype)])
            a = jnp.concatenate([a, jnp.zeros(n - take, bool)])
        idx.append(i)
        active.append(a)
    idx, active = jnp.concatenate(idx), jnp.concatenate(active)
    idx = jnp.where(active, idx, 0)
    slot_group = jnp.asarray(config.slot_group)
    # an inactive slot still needs a kind of its own group, so that its inertia and geom stay well defined
    kind = jnp.where(active, scene.kind[idx], slot_group)
    half = jnp.where(active[:, None], 0.5 * scene.size[idx], 0.05)
    return Episode(robot_xy=pose[:2], heading=heading, turn=jnp.asarray(angle, jnp.float32), active=active,
                   index=idx, kind=kind, half=half, pos=sc.centre(scene)[idx],
                   quat=_quat_of(sc.rotation(scene)[idx]), room_size=scene.room_size)
