"""A geometric oracle of traversability: each action's label from the room's true geometry, no physics, no scan.

One rung of the learnability ladder: the best perception could do knowing every object's true kind, shape
and position, the outcome judged by a few geometric rules instead of simulated.

`oracle_labels(scene, poses (n, 3) m/rad, present (n, N) bool, config) -> (A, n) bool`, A =
len(config.angles_deg): traversable per action and pose, with the objects `scene.valid & present[i]` (the
dataset clears those under the robot). `oracle_outcomes` adds the first kind touched and the rule that blocked.

Every contact is `scene.footprints_gap` < 0: the robot a length x width rectangle, the objects their
`scene.footprint` (round ones discs); walls by the robot's corners (`robot_wall_gaps`, as `walls_gap`). A
contact's normal n is minus the gap's gradient; its closing rate c = n . d (d the motion) is 1 head-on.
1. Turn in place, sampled every 5 deg: a wall or a blocking object touched stalls the turn at the last free
   sample, and the robot drives on at that yaw along the heading, as in physics (turn_stall=False: it
   blocks). Blocking: a box, an upright cylinder, a lying cylinder whose axis is more than `roll_deg` (30)
   off perpendicular to the push (here the turn's tangent at its centre). Spheres, rolling cylinders: ignored.
2. Drive 0.42 m (success_fraction * expected) along the heading, sampled every 2 cm. A wall or blocking
   object (the push: n) touched at travel x blocks unless the robot slides past (`slide`): the velocity
   servos (gain SERVO_KV, drive capped at drive_force) balance the sideways share of the contact at
   v = min(speed (1 - c^2), drive_force (1 - c^2) / (c^2 kv)); blocked if x + v * (time left) < 0.42.
3. A touched sphere or rolling lying cylinder is pushed along n by the drive left times c; its footprint
   swept so must meet no wall and no other object (movable ones too: conservative) within `jam_deg` (30)
   of head-on, else the push jams and blocks. More than 3 pushed objects block (conservative).
Every object touched counts, not only the first. slide=False, jam_deg=90, turn_stall=False: the plain rules
(every contact blocks). Left out: masses, friction, a push slowing the robot, objects moved in the turn, the
robot's yaw and path bent by a contact, a lying cylinder's own rolling direction, chains of pushes, tipping.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.physics.config import PhysicsConfig
from curiojax.world import scene as sc
from curiojax.world.scene import Scene

# why an action was blocked (OracleOutcome.reason)
FREE, TURN, WALL, BLOCKER, PUSH = 0, 1, 2, 3, 4
REASONS = ("free", "turn", "wall", "blocking object", "push jammed")
SERVO_KV = 400.0  # (N s/m) gain of the robot's forward and lateral velocity servos (physics/model.py)
_WALL_AXES = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], np.float32)  # +x -x +y -y, outward


@dataclasses.dataclass(frozen=True)
class OracleOutcome:
    """(A, n) arrays: traversable bool; first_kind int, the kind of the first object touched, turn before
    drive (-1: none); reason int, the first rule that blocked (FREE, TURN, WALL, BLOCKER, PUSH); closing
    float, the closing rate c = n . d of that first contact when it is in the drive (1: head-on, 0: a graze;
    NaN: first touched in the turn, or nothing touched)."""

    traversable: np.ndarray
    first_kind: np.ndarray
    reason: np.ndarray
    closing: np.ndarray


def _first_index(hit: jax.Array, axis: int = 0) -> jax.Array:
    """Index of the first True along `axis`; its length where there is none."""
    return jnp.where(jnp.any(hit, axis), jnp.argmax(hit, axis), hit.shape[axis])


def _unit(v: jax.Array) -> jax.Array:
    return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def robot_wall_gaps(centre, yaw, hx, hy, half_room) -> jax.Array:
    """(..., 4) gap (m) of the rectangle (centre (..., 2), yaw (...), half-sides hx, hy) to the walls +x,
    -x, +y, -y of a room of half-side half_room; their minimum is `scene.walls_gap`."""
    c, s = jnp.cos(yaw)[..., None], jnp.sin(yaw)[..., None]
    corners = jnp.array([[hx, hy], [hx, -hy], [-hx, hy], [-hx, -hy]], jnp.float32)       # (4, 2)
    wx = centre[..., :1] + corners[:, 0] * c - corners[:, 1] * s                          # (..., 4)
    wy = centre[..., 1:] + corners[:, 0] * s + corners[:, 1] * c
    return half_room - jnp.stack([wx.max(-1), -wx.min(-1), wy.max(-1), -wy.min(-1)], -1)


def _segment_gap(p, a, u, length):
    """Distance (m) of points p (..., 2) to the segments from a (..., 2) along unit u (..., 2) for length (...)."""
    rel = p - a
    t = jnp.clip(jnp.sum(rel * u, -1), 0.0, length)
    return jnp.linalg.norm(rel - t[..., None] * u, axis=-1)


def _make_one(config: PhysicsConfig, roll_deg, slide, jam_deg, turn_stall, turn_step_deg, drive_step, max_pushed,
              n_cand):
    """The rules for one (pose, action): (room, mask (N,), pose (3,), angle ()) -> (ok, first kind, reason,
    first closing rate, need). Only the n_cand objects nearest the robot's path, and those nearest each push, are tested; need
    is how many were in reach (more than n_cand: rerun with more)."""
    hx, hy = 0.5 * config.robot.length, 0.5 * config.robot.width
    dist = config.success_fraction * config.expected
    n_turn = max(2, math.ceil(max(abs(a) for a in config.angles_deg) / turn_step_deg) + 1)
    n_drive = max(2, math.ceil(dist / drive_step) + 1)
    roll_cos = math.sin(math.radians(roll_deg))   # |axis . push| at most this: the axis is across the push
    jam_cos = math.cos(math.radians(jam_deg)) if jam_deg < 90 else -1.0
    lag = config.speed * config.robot_mass / (2 * config.drive_force)  # (s) start-up: accelerating to speed
    robot_r = math.hypot(hx, hy) + 1e-3

    def reaches(s_k, g_k, c):
        """The robot still makes `dist` after a contact first sampled at travel s_k (gap g_k < 0, closing
        rate c): it met it at x, then slides on at speed v for the drive time left."""
        c = jnp.clip(c, 1e-3, 1.0)
        x = jnp.maximum(jnp.clip(s_k + g_k / c, s_k - drive_step, s_k), 0.0)
        if not slide:
            return x >= dist
        s2 = 1.0 - c ** 2
        v = jnp.minimum(config.speed * s2, config.drive_force * s2 / (c ** 2 * SERVO_KV))
        return x + v * jnp.maximum(config.drive_time - x / config.speed - lag, 0.0) >= dist

    def one(room, mask, pose, angle):
        heading = pose[2] + angle
        d = jnp.stack([jnp.cos(heading), jnp.sin(heading)])
        # the candidates: objects whose footprint circle comes within the robot's circle on its path
        reach_all = jnp.where(mask, _segment_gap(room[1], pose[:2], d, dist) - room[7] - robot_r, jnp.inf)
        m = min(n_cand, room[0].shape[0])
        _, cand = jax.lax.top_k(-reach_all, m)
        kind, xy, fyaw, fhx, fhy, frho = (a[cand] for a in room[:6])
        half_room = room[6]
        live = reach_all[cand] < 0                                             # (M,)
        need = jnp.sum(reach_all < 0)
        lying = kind == sc.LYING_CYLINDER
        fixed = (kind == sc.BOX) | (kind == sc.CYLINDER)
        axis = jnp.stack([jnp.cos(fyaw), jnp.sin(fyaw)], -1)                  # (M, 2) a lying cylinder's axis
        blocks = lambda push: fixed | (lying & (jnp.abs(jnp.sum(axis * push, -1)) > roll_cos))
        robot_gap = lambda c, yaw: sc.footprints_gap(c, yaw, hx, hy, 0.0, xy, fyaw, fhx, fhy, frho)

        # 1. the turn in place
        yaws = pose[2] + jnp.linspace(0.0, 1.0, n_turn) * angle                # (T,)
        turn_touch = (robot_gap(pose[:2], yaws[:, None]) < 0) & live            # (T, M)
        tangent = _unit(jnp.stack([pose[1] - xy[:, 1], xy[:, 0] - pose[0]], -1))
        walls_t = robot_wall_gaps(jnp.broadcast_to(pose[:2], (n_turn, 2)), yaws, hx, hy, half_room).min(-1)
        stop = jnp.any(turn_touch & blocks(tangent), axis=1) | (walls_t < 0)    # (T,)
        k = _first_index(stop)
        if turn_stall:  # the turn ends at the last free sample; the drive is along the heading at that yaw
            body, turn_bad = jnp.where(k < n_turn, yaws[jnp.maximum(k - 1, 0)], heading), jnp.zeros((), bool)
        else:
            body, turn_bad = heading, k < n_turn

        # 2. the drive along the heading
        s = jnp.linspace(0.0, dist, n_drive)                                   # (S,)
        centres = pose[:2] + s[:, None] * d                                    # (S, 2)
        g = robot_gap(centres[:, None], body)                                  # (S, M)
        touch_i = _first_index((g < 0) & live)                                 # (M,) n_drive: never
        touched = touch_i < n_drive
        ki = jnp.minimum(touch_i, n_drive - 1)
        grad = jax.vmap(jax.grad(lambda c, *o: sc.footprints_gap(c, body, hx, hy, 0.0, *o)))(
            centres[ki], xy, fyaw, fhx, fhy, frho)
        normal = -_unit(grad)                                                  # (M, 2) robot -> object, at first touch
        closing = normal @ d
        blocker = blocks(normal)
        block_bad = jnp.any(touched & blocker & ~reaches(s[ki], g[ki, jnp.arange(m)], closing))
        walls_d = robot_wall_gaps(centres, jnp.broadcast_to(body, (n_drive,)), hx, hy, half_room)   # (S, 4)
        wi = _first_index(walls_d < 0)                                         # (4,)
        wk = jnp.minimum(wi, n_drive - 1)
        wall_bad = jnp.any((wi < n_drive) & ~reaches(s[wk], walls_d[wk, jnp.arange(4)], jnp.asarray(_WALL_AXES) @ d))

        # 3. the pushed objects, first touched first, each swept along n by what is left of the drive times c
        movable = touched & ~blocker
        p = min(max_pushed, m)
        neg, pushed = jax.lax.top_k(-jnp.where(movable, touch_i, n_drive + 1), p)
        pushed_on = -neg < n_drive                                             # (P,)
        pdir = normal[pushed]                                                  # (P, 2)
        reach = (dist - s[ki[pushed]]) * jnp.maximum(closing[pushed], 0.0)
        own = [a[pushed] for a in (xy, fyaw, fhx, fhy, frho)]
        # what each push can meet: the room's objects nearest its sweep
        near = _segment_gap(room[1][None], own[0][:, None], pdir[:, None], reach[:, None]) - room[7][None] \
            - room[7][cand[pushed]][:, None] - 1e-3                            # (P, N)
        near = jnp.where(mask[None] & (jnp.arange(room[0].shape[0])[None] != cand[pushed][:, None]), near, jnp.inf)
        need = jnp.maximum(need, jnp.max(jnp.where(pushed_on, jnp.sum(near < 0, -1), 0)))
        _, obs = jax.lax.top_k(-near, m)                                       # (P, M)
        o_live = jnp.take_along_axis(near, obs, 1) < 0
        o_geom = [a[obs] for a in room[1:6]]                                   # (P, M, ...)
        pxy = own[0][:, None] + jnp.linspace(0.0, 1.0, n_drive)[None, :, None] * reach[:, None, None] \
            * pdir[:, None]                                                    # (P, S, 2)
        swept = sc.footprints_gap(pxy[:, :, None], *(a[:, None, None] for a in own[1:]),
                                  *(a[:, None] for a in o_geom))               # (P, S, M)
        meet_i = _first_index((swept < 0) & o_live[:, None], 1)                # (P, M)
        at = jnp.take_along_axis(pxy, jnp.minimum(meet_i, n_drive - 1)[..., None], 1)     # (P, M, 2)
        pgrad = jax.grad(lambda c: jnp.sum(sc.footprints_gap(c, *(a[:, None] for a in own[1:]), *o_geom)))(at)
        pnormal = -_unit(pgrad)                                                # (P, M, 2) pushed -> obstacle
        jam = jnp.any((meet_i < n_drive) & (jnp.sum(pnormal * pdir[:, None], -1) >= jam_cos), axis=1)   # (P,)
        cs, sn = jnp.abs(jnp.cos(own[1])), jnp.abs(jnp.sin(own[1]))
        ext = jnp.stack([own[2] * cs + own[3] * sn, own[2] * sn + own[3] * cs], -1) + own[4][:, None]  # (P, 2)
        pw = half_room - jnp.concatenate([pxy + ext[:, None], ext[:, None] - pxy], -1)   # (P, S, 4): +x +y -x -y
        jam |= jnp.any(jnp.any(pw < 0, axis=1) & (pdir @ jnp.asarray(_WALL_AXES[[0, 2, 1, 3]]).T >= jam_cos), axis=1)
        push_bad = jnp.any(pushed_on & jam) | (jnp.sum(movable) > p)

        reason = jnp.select([turn_bad, wall_bad, block_bad, push_bad], [TURN, WALL, BLOCKER, PUSH], FREE)
        ti = _first_index(turn_touch)  # the first object touched: in the turn (by sample), else in the drive
        first_turn, first_drive = jnp.argmin(ti), jnp.argmin(touch_i)
        in_turn = ti[first_turn] < n_turn
        first = jnp.where(in_turn, kind[first_turn], jnp.where(touched[first_drive], kind[first_drive], -1))
        first_c = jnp.where(~in_turn & touched[first_drive], closing[first_drive], jnp.nan)
        return (reason == FREE, first.astype(jnp.int32), reason.astype(jnp.int32), first_c.astype(jnp.float32),
                need.astype(jnp.int32))

    return one


_CACHE: dict = {}


def _compiled(*key):
    """jit(vmap over actions of vmap over poses) of the rules, one per setting."""
    if key not in _CACHE:
        per_pose = jax.vmap(_make_one(*key), in_axes=(None, 0, 0, None))
        _CACHE[key] = jax.jit(jax.vmap(per_pose, in_axes=(None, None, None, 0)))
    return _CACHE[key]


def oracle_outcomes(scene: Scene, poses, present, config: PhysicsConfig = PhysicsConfig(), *,
                    roll_deg: float = 30.0, slide: bool = True, jam_deg: float = 30.0, turn_stall: bool = True,
                    turn_step_deg: float = 5.0, drive_step: float = 0.02, max_pushed: int = 3,
                    candidates: int = 12, chunk: int = 1024) -> OracleOutcome:
    """The oracle's labels with their reasons (see the module docstring), (A, n) numpy arrays.

    scene: one unbatched room. poses: (n, 3) x, y (m), yaw (rad). present: (n, N) bool. roll_deg: a lying
    cylinder rolls when its axis is within this of perpendicular to the push. slide: the robot slides past
    glancing contacts (False: every contact blocks). jam_deg: a pushed object jams on what it meets within
    this of head-on (90: on anything). turn_stall: a turn contact stalls the turn (False: blocks the
    action). candidates: objects tested per path (the nearest; more are taken where more are in reach,
    so the result does not depend on it, only the speed). chunk: poses per jitted call."""
    poses = np.asarray(poses, np.float32).reshape(-1, 3)
    present = np.asarray(present, bool).reshape(len(poses), -1) & np.asarray(scene.valid, bool)
    fyaw, fhx, fhy, frho = sc.footprint(scene)
    room = (jnp.asarray(scene.kind), jnp.asarray(scene.xy, jnp.float32), fyaw, fhx, fhy, frho,
            0.5 * jnp.asarray(scene.room_size, jnp.float32), sc.footprint_radius(scene))
    n_slots = int(room[0].shape[0])
    angles = jnp.deg2rad(jnp.asarray(config.angles_deg, jnp.float32))
    key = (config, float(roll_deg), bool(slide), float(jam_deg), bool(turn_stall), float(turn_step_deg),
           float(drive_step), int(max_pushed))
    n = len(poses)
    if n == 0:
        empty = np.zeros((len(config.angles_deg), 0), np.int32)
        return OracleOutcome(traversable=empty.astype(bool), first_kind=empty, reason=empty,
                             closing=empty.astype(np.float32))
    chunk = max(1, min(chunk, n))
    outs = []
    for start in range(0, n, chunk):
        p, m = poses[start:start + chunk], present[start:start + chunk]
        pad = chunk - len(p)
        if pad:  # one shape for every chunk: the last one padded with copies of its first pose
            p, m = np.concatenate([p, np.repeat(p[:1], pad, 0)]), np.concatenate([m, np.repeat(m[:1], pad, 0)])
        n_cand = min(candidates, n_slots)
        while True:  # exact: more candidates while some path had more objects in reach than were tested
            res = [np.asarray(x)[:, :chunk - pad] for x in _compiled(*key, n_cand)(room, jnp.asarray(m),
                                                                                 jnp.asarray(p), angles)]
            need = int(res[4].max(initial=0))
            if need <= n_cand or n_cand >= n_slots:
                break
            n_cand = min(n_slots, 1 << (need - 1).bit_length())
        outs.append(res[:4])
    ok, first, reason, closing = (np.concatenate(x, axis=1) for x in zip(*outs))
    return OracleOutcome(traversable=ok, first_kind=first, reason=reason, closing=closing)


def oracle_labels(scene: Scene, poses, present, config: PhysicsConfig = PhysicsConfig(), **kw) -> np.ndarray:
    """(A, n) bool: the oracle's traversability of each action (config.angles_deg) at each pose (n, 3) m/rad,
    with the objects `scene.valid & present` (n, N). Keywords as `oracle_outcomes` (roll_deg=30, ...)."""
    return oracle_outcomes(scene, poses, present, config, **kw).traversable
