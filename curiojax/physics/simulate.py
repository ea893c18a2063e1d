"""One step loop for the device engines: episodes in, `Outcome`s out, pure under jit and vmap.

`make_simulator(config, trace_every=0, worlds=None)` compiles the template once and returns
`simulate(ep: Episode) -> Outcome`, or with trace_every > 0 `simulate(ep) -> (Outcome, Trace)`;
`make_labeller(config, poses)` returns `label(scene, pose (3,) m/rad) -> Outcome` with a leading action
axis (A,); `drop_flagged(out) -> (Outcome, n_dropped)` keeps the episodes that got a label.

Each episode is written into the leaves of the compiled template (sizes, bounding radii, inertias, the
robot's start and heading, the room's walls) and stepped by `jax.lax.scan` for `config.n_steps` steps of
`config.timestep` s. The two device engines differ in four places only: how the data is allocated, which
model leaves carry an episode's cylinder sizes (MJX-JAX: scaled mesh twins; Warp: its broad phase's
boxes), where the world's own geoms are placed, and where an episode's contacts live. Each engine is a
small frozen object with those methods (`MjxJax`, `MjWarp`), picked once from `BACKENDS` by
`config.engine`, so the loop has no engine branch (as Brax picks a pipeline).

No silent garbage: an episode is `flagged` (and gets traversable=False) when a state turns non-finite, a
contact penetrates deeper than `max_penetration`, a body moves faster than `max_speed` or spins faster
than `max_spin`, an object's centre rises `max_rise` above its start or sinks below the floor, or (Warp)
the contact buffer overflows.

`mujoco.mjx` is imported where it is used: it takes seconds, and configurations, episodes and the C
reference do without it.
"""
from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from curiojax.physics.config import Episode, Outcome, PhysicsConfig
from curiojax.physics.episode import make_episode
from curiojax.physics.model import (WALL_NAMES, WALL_NORMALS, _heading_quat, _inertia, controls, episode_mjcf,
                                    initial_qpos)
from curiojax.world.scene import Scene

# Warp's constraint rows that name a contact (efc_id is then the contact's index)
_CONTACT_ROWS = tuple(int(t) for t in (mujoco.mjtConstraint.mjCNSTR_CONTACT_FRICTIONLESS,
                                       mujoco.mjtConstraint.mjCNSTR_CONTACT_PYRAMIDAL,
                                       mujoco.mjtConstraint.mjCNSTR_CONTACT_ELLIPTIC))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trace:
    """Paths sampled every trace_every steps (world frame, m; leading batch axes as the episodes).

    robot_xy: (T, 2) the robot's centre. object_xy: (T, K, 2) the slots' centres.
    """

    robot_xy: jax.Array
    object_xy: jax.Array


@dataclasses.dataclass(frozen=True)
class _Layout:
    """Where an episode goes in the compiled template: its geom and body ids (numpy, trace-time constants)."""

    group: np.ndarray   # (K,) slot group: 0 box, 1 sphere, 2 cylinder
    obj_g: np.ndarray   # (K,) each slot's geom (under MJX-JAX a cylinder's mesh twin)
    obj_b: np.ndarray   # (K,) each slot's body
    cyl_g: np.ndarray   # (C,) the geoms that carry the cylinders' (r, L/2)
    wall_g: np.ndarray  # (4,) in WALL_NAMES order
    robot_g: int
    robot_b: int

    @classmethod
    def of(cls, mj, config: PhysicsConfig, backend) -> "_Layout":
        body = lambda n: mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, n)
        k, group = config.k_objects, config.slot_group
        return cls(group=group, obj_g=np.array([_geom(mj, f"obj{i}") for i in range(k)]),
                   obj_b=np.array([body(f"obj{i}") for i in range(k)]),
                   cyl_g=backend.cylinder_geoms(mj, np.flatnonzero(group == 2)),
                   wall_g=np.array([_geom(mj, n) for n in WALL_NAMES]), robot_g=_geom(mj, "robot"),
                   robot_b=body("robot"))

    def slots(self, g: int) -> np.ndarray:
        """The slots of group g."""
        return np.flatnonzero(self.group == g)


def _geom(mj, name: str) -> int:
    return mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, name)


@dataclasses.dataclass(frozen=True)
class MjxJax:
    """Engine "mjx": MJX in JAX. Contacts live per episode (candidates that do not touch have a positive
    dist); a cylinder's collision shape is its mesh twin, whose unit prism is scaled per episode."""

    impl: ClassVar[str] = "jax"  # mjx.put_model's name of it

    @classmethod
    def of(cls, config: PhysicsConfig, worlds: int | None) -> "MjxJax":
        return cls()

    def cylinder_geoms(self, mj, cyl_slots: np.ndarray) -> np.ndarray:
        """(C,) the primitive twins: the mesh twins' sizes live in their meshes."""
        return np.array([_geom(mj, f"cyl{i}") for i in cyl_slots], int)

    def make_data(self, mj, base):
        from mujoco import mjx
        return mjx.make_data(base)

    def write_model(self, mx, at: _Layout, half: jax.Array):
        """Scales the cylinders' unit prisms to (r, r, L/2): vertices, face vertices, and face normals by
        the inverse transpose (a mesh cannot be resized by a geom size in MJX)."""
        meshes = list(mx._impl.mesh_convex)
        for i in at.slots(2):
            m = int(mx.geom_dataid[at.obj_g[i]])
            s, u = half[i], meshes[m]
            n = u.face_normal / s
            meshes[m] = u.replace(vert=u.vert * s, face=u.face * s,
                                  face_normal=n / jnp.linalg.norm(n, axis=-1, keepdims=True))
        return mx.tree_replace({"_impl.mesh_convex": tuple(meshes)})

    def place_world(self, d, mx, at: _Layout):
        return d  # MJX-JAX places the world's geoms from the model at every step

    def contacts(self, d):
        """(geom (n, 2), dist (n,), overflow ()) of this episode's contacts after a step."""
        return d._impl.contact.geom, d._impl.contact.dist, jnp.bool_(False)


@dataclasses.dataclass(frozen=True)
class MjWarp:
    """Engine "warp": MuJoCo Warp through MJX. The contacts of all worlds share one buffer of worlds *
    per_world (a batch larger than `worlds` overflows it, and then every episode of it is flagged), so an
    episode finds its own through its constraint rows; the world's geoms are placed once, in the data."""

    worlds: int      # the most episodes one call simulates (all vmapped axes together)
    per_world: int   # contacts allocated per episode (PhysicsConfig.warp_contacts)
    impl: ClassVar[str] = "warp"

    @classmethod
    def of(cls, config: PhysicsConfig, worlds: int | None) -> "MjWarp":
        if not worlds:
            raise ValueError("make_simulator: engine 'warp' needs worlds (the batch size)")
        return cls(worlds, config.warp_contacts)

    @property
    def njmax(self) -> int:
        """Constraint rows per world."""
        return 4 * self.per_world

    def cylinder_geoms(self, mj, cyl_slots: np.ndarray) -> np.ndarray:
        """(C,) the cylinders themselves (no twins under Warp)."""
        return np.array([_geom(mj, f"obj{i}") for i in cyl_slots], int)

    def make_data(self, mj, base):
        from mujoco import mjx
        return mjx.make_data(mj, impl="warp", naconmax=self.worlds * self.per_world, njmax=self.njmax)

    def write_model(self, mx, at: _Layout, half: jax.Array):
        """Warp's broad phase reads each geom's box (centre, half extents in its frame): resized here."""
        r, hl = half[:, 0], half[:, 2]
        ext = jnp.where((at.group == 2)[:, None], jnp.stack([r, r, hl], -1), jnp.where((at.group == 1)[:, None],
                        jnp.stack([r, r, r], -1), half))
        return mx.replace(geom_aabb=mx.geom_aabb.at[at.obj_g, 1].set(ext))

    def place_world(self, d, mx, at: _Layout):
        """The walls of this room: Warp placed the world's geoms once, in make_data."""
        return d.replace(geom_xpos=d.geom_xpos.at[at.wall_g].set(mx.geom_pos[at.wall_g]))

    def contacts(self, d):
        """(geom (n, 2), dist (n,), overflow ()) of this episode's contacts after a step, through the
        constraint rows that name them (-1 and +inf elsewhere)."""
        nefc, nacon = d._impl.nefc.reshape(()), d._impl.nacon.reshape(())
        rows = jnp.arange(self.njmax) < nefc
        rows &= jnp.isin(d._impl.efc__type, jnp.asarray(_CONTACT_ROWS))
        cid = jnp.where(rows, d._impl.efc__id, 0)
        geom = jnp.where(rows[:, None], d._impl.contact__geom[cid], -1)
        dist = jnp.where(rows, d._impl.contact__dist[cid], jnp.inf)
        return geom, dist, (nefc > self.njmax) | (nacon >= self.worlds * self.per_world)


BACKENDS = {"mjx": MjxJax, "warp": MjWarp}  # keyed by PhysicsConfig.engine (config.ENGINES)


def _too_fast(qvel: jax.Array, config: PhysicsConfig, xp=jnp) -> jax.Array:
    """(...) bool: a linear speed above max_speed (m/s) or a spin above max_spin (rad/s). qvel (..., 3 + 6K)
    is the robot's (fwd, lat, yaw) then per object free joint (linear world, angular local)."""
    obj = qvel[..., 3:].reshape(qvel.shape[:-1] + (-1, 6))
    lin = xp.concatenate([xp.abs(qvel[..., :2]), xp.linalg.norm(obj[..., :3], axis=-1)], axis=-1)
    ang = xp.concatenate([xp.abs(qvel[..., 2:3]), xp.linalg.norm(obj[..., 3:], axis=-1)], axis=-1)
    return (xp.max(lin, axis=-1) > config.max_speed) | (xp.max(ang, axis=-1) > config.max_spin)


def _final_pose(ep: Episode, qpos, xp=jnp):
    """(3,) the robot's world (x, y, yaw) from its joint state (fwd, lat, yaw in the heading frame)."""
    c, s = xp.cos(ep.heading), xp.sin(ep.heading)
    return xp.stack([ep.robot_xy[0] + c * qpos[0] - s * qpos[1], ep.robot_xy[1] + s * qpos[0] + c * qpos[1],
                     ep.heading + qpos[2]])


def _first_kind(ep: Episode, touch_step, n_steps, xp=jnp):
    first = xp.argmin(touch_step)
    return xp.where(touch_step[first] < n_steps, ep.kind[first], -1).astype(xp.int32)


def make_simulator(config: PhysicsConfig = PhysicsConfig(), trace_every: int = 0, worlds: int | None = None):
    """Compiles the template once and returns `simulate(ep) -> Outcome` (pure, jit/vmap-able), or with
    trace_every > 0 `simulate(ep) -> (Outcome, Trace)`, the paths sampled every trace_every steps.

    worlds: with `config.engine` "warp", the most episodes one call simulates at once (all vmapped axes
    together): MuJoCo Warp holds the contacts of every world in one buffer of worlds * warp_contacts,
    allocated here. A larger batch overflows it, and then every episode of that batch is flagged."""
    from mujoco import mjx
    backend = BACKENDS[config.engine].of(config, worlds)
    mj = mujoco.MjModel.from_xml_string(episode_mjcf(None, config))
    base = mjx.put_model(mj, impl=backend.impl)
    at = _Layout.of(mj, config, backend)
    k, n_steps, group = config.k_objects, config.n_steps, at.group
    box_s, sph_s, cyl_s = at.slots(0), at.slots(1), at.slots(2)
    obj_g, obj_b, robot_b = at.obj_g, at.obj_b, at.robot_b
    data0 = backend.make_data(mj, base)

    def model_for(ep: Episode):
        half = ep.half
        rb = jnp.where(group == 0, jnp.linalg.norm(half, axis=-1),
                       jnp.where(group == 1, half[:, 0], jnp.linalg.norm(half[:, 1:], axis=-1)))
        size = base.geom_size.at[obj_g[box_s]].set(half[box_s]).at[obj_g[sph_s]].set(half[sph_s])
        size = size.at[at.cyl_g].set(half[cyl_s][:, jnp.array([0, 2, 2])])
        if config.uniform_mass:  # the template's masses hold: written exactly as they always were
            mass, inv_mass, body_mass = config.object_mass, jnp.full(k, 1 / config.object_mass), base.body_mass
        else:
            mass = jnp.asarray(config.kind_mass, jnp.float32)[ep.kind]
            inv_mass, body_mass = 1 / mass, base.body_mass.at[obj_b].set(mass)
        inertia = jnp.where(ep.active[:, None], _inertia(ep.kind, half, mass), 1.0)
        inv = base.body_invweight0.at[obj_b].set(jnp.stack([inv_mass, jnp.mean(1 / inertia, -1)], -1))
        mx = base.replace(body_mass=body_mass,
            geom_size=size, geom_rbound=base.geom_rbound.at[obj_g].set(rb).at[at.cyl_g].set(rb[cyl_s]),
            body_inertia=base.body_inertia.at[obj_b].set(inertia), body_invweight0=inv,
            body_gravcomp=base.body_gravcomp.at[obj_b].set(jnp.where(ep.active, 0.0, 1.0)),
            body_pos=base.body_pos.at[robot_b].set(jnp.concatenate([ep.robot_xy, base.body_pos[robot_b, 2:]])),
            body_quat=base.body_quat.at[robot_b].set(_heading_quat(ep.heading)),
            geom_pos=base.geom_pos.at[at.wall_g].set(jnp.asarray(WALL_NORMALS) * -0.5 * ep.room_size
                                                     + jnp.array([0.0, 0.0, 0.5])))
        return backend.write_model(mx, at, half)

    def simulate(ep: Episode):
        mx = model_for(ep)
        d = backend.place_world(data0.replace(qpos=initial_qpos(ep, config)), mx, at)
        z0 = ep.pos[:, 2]
        xy0 = jnp.where(ep.active[:, None], ep.pos[:, :2], 0.0)

        def body(carry, step):
            d, touch_step, first_travel, bad = carry
            d = d.replace(ctrl=controls(ep, step * config.timestep, config))
            d = mjx.step(mx, d)
            geom, dist, overflow = backend.contacts(d)
            robot_hit = jnp.any(geom == at.robot_g, -1) & (dist < 1e-3)                       # (ncon,)
            hit = jnp.any(robot_hit[:, None] & jnp.any(geom[:, :, None] == obj_g, 1), 0)      # (K,)
            first_travel = jnp.where(jnp.any(hit) & jnp.all(touch_step == n_steps), d.qpos[0], first_travel)
            touch_step = jnp.where(hit & (touch_step == n_steps), step, touch_step)
            obj = d.xpos[obj_b]
            bad = bad | ~jnp.all(jnp.isfinite(d.qpos)) | ~jnp.all(jnp.isfinite(d.qvel)) | _too_fast(d.qvel, config)
            bad = bad | (jnp.min(dist) < -config.max_penetration) | overflow
            bad = bad | jnp.any(ep.active & ((obj[:, 2] > z0 + config.max_rise) | (obj[:, 2] < 0.0)))
            path = Trace(robot_xy=d.xpos[robot_b, :2], object_xy=obj[:, :2]) if trace_every else None
            return (d, touch_step, first_travel, bad), path

        init = (d, jnp.full(k, n_steps, jnp.int32), jnp.full((), jnp.nan, d.qpos.dtype), jnp.bool_(False))
        (d, touch_step, first_travel, bad), trace = jax.lax.scan(body, init, jnp.arange(n_steps))
        disp, lat = d.qpos[0], d.qpos[1]
        travel = jnp.where(ep.active, jnp.linalg.norm(d.xpos[obj_b, :2] - xy0, axis=-1), 0.0)
        free = d.qpos[3:].reshape(k, 7)
        out = Outcome(traversable=~bad & (disp >= config.success_fraction * config.expected),
                      displacement=disp, lateral=lat, contact=jnp.any(touch_step < n_steps),
                      first_kind=_first_kind(ep, touch_step, n_steps), first_travel=first_travel, flagged=bad,
                      object_travel=travel,
                      robot_pose=_final_pose(ep, d.qpos), object_pos=free[:, :3], object_quat=free[:, 3:],
                      sim_time=jnp.float32(n_steps * config.timestep))
        if trace_every:
            return out, jax.tree.map(lambda a: a[::trace_every], trace)
        return out

    return simulate


def make_labeller(config: PhysicsConfig = PhysicsConfig(), poses: int | None = None):
    """Returns `label(scene, pose) -> Outcome` with a leading action axis (len(config.angles_deg),), in the
    order of config.angles_deg (forward first). Pure; jit/vmap over (scene, pose) adds batch axes.
    poses: with engine "warp", the most poses labelled at once (`make_simulator`'s worlds / actions)."""
    simulate = make_simulator(config, worlds=poses and poses * len(config.angles_deg))
    angles = jnp.deg2rad(jnp.asarray(config.angles_deg, jnp.float32))

    def label(scene: Scene, pose: jax.Array) -> Outcome:
        eps = jax.vmap(make_episode, in_axes=(None, None, 0, None))(scene, pose, angles, config)
        return jax.vmap(simulate)(eps)

    return label


def drop_flagged(out: Outcome) -> tuple[Outcome, int]:
    """The episodes of a batch (flattened, numpy) that got a label, and how many flagged ones were dropped."""
    o = jax.tree.map(lambda a: np.asarray(a).reshape((-1,) + np.shape(a)[np.ndim(out.flagged):]), out)
    keep = ~o.flagged
    return jax.tree.map(lambda a: a[keep], o), int((~keep).sum())
