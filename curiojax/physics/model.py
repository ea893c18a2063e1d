"""The MuJoCo model of an episode: one fixed structure for every episode, written as MJCF XML.

`episode_mjcf(ep, config) -> str` is the XML of one unbatched episode (what the C reference compiles), or
with ep None of the template: every slot parked, unit sizes, which the device engines compile once and
write each episode into (`curiojax.physics.simulate`). `controls(ep, t, config) -> (3, ...)` are the servo
targets at times t (s, any shape) and `initial_qpos(ep, config) -> (3 + 7K,)` the start state; both take
xp=np for the C reference.

* Robot: a `RobotConfig` box (0.45 x 0.33 x 0.47 m, Kurt3D-like) of `robot_mass`, held ROBOT_CLEARANCE
  above the floor on three joints in a frame turned to the final heading: slide-x (forward), slide-y
  (lateral), hinge-z (yaw). Differential drive is three velocity servos with force limits: forward speed
  (`speed` m/s, kv 400 N s/m, at most `drive_force` N), lateral speed held at 0 (wheels do not slip
  sideways: at most `lateral_force` N) and yaw rate (kv 20 N m s, at most `turn_torque` N m). Against what
  it cannot move the servo saturates and the robot stalls. The robot has no floor contact (its wheels are
  the servos).
* Objects: K free bodies in kind-typed slots (`PhysicsConfig.slots`). Each slot has one geom type fixed
  at compile time, so that MJX collides one small group of same-type pairs per function; sizes, poses and
  inertias are the episode's. Slots with no object float still PARK_HEIGHT above the room (gravity
  compensated), out of every broad phase.
* Cylinders under MJX-JAX: MJX has no box-cylinder and no mesh-cylinder collision, and its plane-cylinder
  contact is wrong for a cylinder standing upright on the floor (float32: the axis-parallel test
  `len < 1e-12` fails on rounding noise and the contact points take a random direction, reported deep
  inside the floor; C MuJoCo is right). So a cylinder is two geoms on one body: a primitive cylinder that
  meets only spheres and cylinders (exact round contact), and a convex-mesh twin (a MESH_SEGMENTS-sided
  prism) that meets the robot, boxes, the floor and the walls. Contact routing does this: each geom's
  contype is its own bit and its conaffinity the bits of its partners (`_PARTNERS`), so a pair collides
  exactly when it is listed there. The template holds a unit prism per slot, scaled per episode.
* Cylinders under MuJoCo Warp: it collides every pair type natively, box-cylinder included, and its
  plane-cylinder contact is right, so a cylinder is one primitive geom with the partners of both twins
  (`_PARTNERS_WARP`); the C reference then compiles the same model.
* Cost (MJX-JAX only): MJX collides every candidate pair at every step. `max_geom_pairs` keeps only the
  nearest pairs (by bounding sphere) of each same-type group and `max_contact_points` the deepest contacts
  (3 and 48: the constraint solver sees 192 rows instead of ~1,200). Warp and C collide every pair.
* Walls are planes (every object-wall pair is a cheap plane pair); the floor is a plane.
* By default every object has the same mass `object_mass` (40 kg; `rolling_mass` and `blocking_mass`
  set the rolling and the blocking kinds apart) and friction 0.8 whatever its size, so that
  sliding any object needs mu m g = 314 N, far above the 40 N drive (boxes, upright cylinders and lying
  cylinders pushed along their axis block), while a rolling object only needs its inertia accelerated
  (spheres and lying cylinders across the push roll away). 40 kg also keeps the tallest, thinnest objects
  (0.1 wide, 0.4 tall: tipping needs about m g w / 2h = 49 N) from toppling under the 40 N drive.
* Newton solver, `iterations` 10 (with 4, MJX blew up a robot pushing a 40 kg box that C held still),
  timestep 0.01 s.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.physics.config import Episode, PhysicsConfig
from curiojax.world import scene as sc
from curiojax.world.mjcf import cylinder_mesh_vertices

PARK_HEIGHT = 10.0  # (m) where empty slots float
MESH_SEGMENTS = 16
WALL_NAMES = ("wall_px", "wall_nx", "wall_py", "wall_ny")
WALL_NORMALS = ((-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0))  # inward; wall i lies at -normal * room/2
ROBOT_CLEARANCE = 0.01  # (m) the robot body's bottom above the floor
# Contact routing: each geom's contype is its own bit and its conaffinity the bits of its partners, so a
# pair collides exactly when it is listed in _PARTNERS (MuJoCo's rule is symmetric in the two geoms).
_FLOOR, _WALL, _ROBOT, _BOX, _SPHERE, _CYL, _CYL_MESH = 1, 2, 4, 8, 16, 32, 64
_PARTNERS = {
    _FLOOR: _BOX | _SPHERE | _CYL_MESH,
    _WALL: _ROBOT | _BOX | _SPHERE | _CYL_MESH,
    _ROBOT: _WALL | _BOX | _SPHERE | _CYL_MESH,
    _BOX: _FLOOR | _WALL | _ROBOT | _BOX | _SPHERE | _CYL_MESH,
    _SPHERE: _FLOOR | _WALL | _ROBOT | _BOX | _SPHERE | _CYL,
    _CYL: _SPHERE | _CYL,
    _CYL_MESH: _FLOOR | _WALL | _ROBOT | _BOX,
}
# MuJoCo Warp collides every pair type natively (cylinder-box included, its plane-cylinder is right), so
# there a cylinder is a single primitive geom with the partners of both twins.
_PARTNERS_WARP = {bit: (p | _CYL if p & _CYL_MESH else p) & ~_CYL_MESH for bit, p in _PARTNERS.items()
                  if bit != _CYL_MESH}
_PARTNERS_WARP[_CYL] = _PARTNERS[_CYL] | _PARTNERS[_CYL_MESH]
_ROUTING = {"mjx": _PARTNERS, "warp": _PARTNERS_WARP}


def _con(bit: int, engine: str = "mjx") -> str:
    return f'contype="{bit}" conaffinity="{_ROUTING[engine][bit]}"'


def _inertia(kind, half, mass, xp=jnp):
    """(..., 3) principal inertia (kg m^2) about the geom's local axes of objects of `kind` (...) and
    half-sizes `half` (..., 3); mass: one number for all, or (...) per object."""
    per_axis = mass if np.ndim(mass) == 0 else xp.asarray(mass)[..., None]
    box = per_axis / 3 * xp.stack([half[..., 1] ** 2 + half[..., 2] ** 2, half[..., 0] ** 2 + half[..., 2] ** 2,
                                half[..., 0] ** 2 + half[..., 1] ** 2], -1)
    r, h = half[..., 0], half[..., 2]
    sphere = xp.repeat((0.4 * mass * r ** 2)[..., None], 3, -1)
    side = mass * (3 * r ** 2 + 4 * h ** 2) / 12
    cyl = xp.stack([side, side, 0.5 * mass * r ** 2], -1)
    return xp.where((kind == sc.BOX)[..., None], box, xp.where((kind == sc.SPHERE)[..., None], sphere, cyl))


def _heading_quat(heading):
    return jnp.stack([jnp.cos(heading / 2), 0.0 * heading, 0.0 * heading, jnp.sin(heading / 2)], -1)


def _park(config: PhysicsConfig, xp=jnp):
    """(K, 3) where empty slots float: 10 m up, 1 m apart, out of every broad phase."""
    k = config.k_objects
    return xp.stack([xp.zeros(k), xp.zeros(k), PARK_HEIGHT + xp.arange(k, dtype=xp.float32)], -1)


def _template(config: PhysicsConfig) -> Episode:
    k = config.k_objects
    return Episode(robot_xy=jnp.zeros(2), heading=jnp.float32(0), turn=jnp.float32(0), active=jnp.zeros(k, bool),
                   index=jnp.zeros(k, jnp.int32), kind=jnp.asarray(config.slot_group, jnp.int32),
                   half=jnp.full((k, 3), 0.05), pos=_park(config), quat=jnp.tile(jnp.array([1.0, 0, 0, 0]), (k, 1)),
                   room_size=jnp.float32(3.0))


def episode_mjcf(ep: Episode | None, config: PhysicsConfig = PhysicsConfig(), contact_sensors: bool = False,
                 room_size: float | None = None) -> str:
    """MJCF XML of one (unbatched) episode, or of the template (every slot parked, unit meshes) when ep is
    None. The MJX path compiles the template once and writes each episode into its leaves
    (`make_simulator`); the C reference compiles this XML per episode. contact_sensors: K + 1 contact
    sensors (found, min dist), robot-slot k for k < K and then all contacts, for C rollouts
    (`physics.rollout`). room_size: the template's walls (default 3 m)."""
    template = ep is None
    engine = config.engine
    con = lambda bit: _con(bit, engine)
    e = jax.tree.map(np.asarray, _template(config) if template else ep)
    if template and room_size is not None:
        e = dataclasses.replace(e, room_size=np.float32(room_size))
    rl, rw, rh = config.robot.length, config.robot.width, config.robot.height
    half = float(e.room_size) / 2
    unit = cylinder_mesh_vertices(MESH_SEGMENTS)
    f = lambda v: " ".join(f"{x:.9g}" for x in np.ravel(v))
    assets = ['<material name="plain" rgba=".7 .7 .7 1"/>']
    world = [f'<geom name="floor" type="plane" size="{half} {half} 0.1" {con(_FLOOR)} '
             f'material="plain"/>']
    for name, axis in zip(WALL_NAMES, WALL_NORMALS):
        pos = -half * np.asarray(axis, float) + np.array([0.0, 0.0, 0.5])
        world.append(f'<geom name="{name}" type="plane" size="{half} 0.5 0.1" pos="{f(pos)}" zaxis="{f(axis)}" '
                     f'{con(_WALL)}/>')
    hq = np.asarray(_heading_quat(e.heading))
    world.append(
        f'<body name="robot" pos="{f(e.robot_xy)} {rh / 2 + ROBOT_CLEARANCE}" quat="{f(hq)}">'
        f'<joint name="fwd" type="slide" axis="1 0 0"/><joint name="lat" type="slide" axis="0 1 0"/>'
        f'<joint name="yaw" type="hinge" axis="0 0 1"/>'
        f'<inertial pos="0 0 0" mass="{config.robot_mass}" '
        f'diaginertia="{f(config.robot_mass / 12 * np.array([rw**2 + rh**2, rl**2 + rh**2, rl**2 + rw**2]))}"/>'
        f'<geom name="robot" type="box" size="{rl / 2} {rw / 2} {rh / 2}" {con(_ROBOT)} '
        f'friction="{config.robot_friction}" priority="1"/></body>')
    mass = np.asarray(config.kind_mass)[np.asarray(e.kind)]
    inertia = np.asarray(_inertia(e.kind, e.half, config.object_mass if config.uniform_mass else mass))
    park = np.asarray(_park(config))
    fr = f'friction="{config.friction}"'
    for i, g in enumerate(config.slot_group):
        active = bool(e.active[i])
        pos = e.pos[i] if active else park[i]
        quat = e.quat[i] if active else np.array([1.0, 0, 0, 0])
        h = e.half[i] if not template else np.ones(3)
        if g == 0:
            geom = f'<geom name="obj{i}" type="box" size="{f(h)}" {con(_BOX)} {fr}/>'
        elif g == 1:
            geom = f'<geom name="obj{i}" type="sphere" size="{h[0]:.9g}" {con(_SPHERE)} {fr}/>'
        elif engine == "warp":
            geom = f'<geom name="obj{i}" type="cylinder" size="{h[0]:.9g} {h[2]:.9g}" {con(_CYL)} {fr}/>'
        else:
            assets.append(f'<mesh name="cyl{i}" vertex="{f(unit * h)}"/>')
            geom = (f'<geom name="obj{i}" type="mesh" mesh="cyl{i}" {con(_CYL_MESH)} {fr}/>'
                    f'<geom name="cyl{i}" type="cylinder" size="{h[0]:.9g} {h[2]:.9g}" {con(_CYL)} {fr}/>')
        world.append(
            f'<body name="obj{i}" pos="{f(pos)}" quat="{f(quat)}" gravcomp="{1 if template or not active else 0}">'
            f'<freejoint/><inertial pos="0 0 0" mass="{float(mass[i])}" diaginertia="{f(inertia[i])}"/>'
            f'{geom}</body>')
    servo = lambda joint, kv, lim: (f'<velocity joint="{joint}" kv="{kv}" forcelimited="true" '
                                    f'forcerange="{-lim} {lim}"/>')
    acts = (servo("fwd", 400, config.drive_force) + servo("lat", 400, config.lateral_force)
            + servo("yaw", 20, config.turn_torque))
    custom = "".join(f'<numeric name="{n}" data="{getattr(config, n)}"/>'
                     for n in ("max_geom_pairs", "max_contact_points") if getattr(config, n) > 0 and engine == "mjx")
    sensors = ""
    if contact_sensors:
        touch = "".join(f'<contact name="touch{i}" geom1="robot" geom2="obj{i}" data="found dist" reduce="mindist" '
                        f'num="1"/>' for i in range(config.k_objects))
        sensors = f'<sensor>{touch}<contact name="nearest" data="found dist" reduce="mindist" num="1"/></sensor>\n'
    return (f'<mujoco>\n<compiler inertiafromgeom="false"/>\n'
            f'<option timestep="{config.timestep}" solver="Newton" iterations="{config.iterations}" '
            f'ls_iterations="{2 * config.iterations}"/>\n'
            + (f"<custom>{custom}</custom>\n" if custom else "")
            + '<asset>\n' + "\n".join(assets) + "\n</asset>\n<worldbody>\n" + "\n".join(world)
            + f"\n</worldbody>\n<actuator>{acts}</actuator>\n" + sensors + "</mujoco>\n")


def controls(ep: Episode, t: jax.Array, config: PhysicsConfig, xp=jnp) -> jax.Array:
    """(3, ...) servo targets at time t (s, any shape): yaw rate during the turn phase, forward speed after it."""
    turning = t < config.n_turn * config.timestep
    return xp.stack([xp.where(turning, 0.0, config.speed), 0.0 * t,
                     xp.where(turning, ep.turn / (config.n_turn * config.timestep), 0.0)])


def initial_qpos(ep: Episode, config: PhysicsConfig, xp=jnp) -> jax.Array:
    """(3 + 7K,) start state: the robot's frame faces the final heading, so its hinge starts at -turn."""
    pos = xp.where(ep.active[:, None], ep.pos, _park(config, xp))
    quat = xp.where(ep.active[:, None], ep.quat, xp.array([1.0, 0, 0, 0]))
    return xp.concatenate([xp.stack([0.0, 0.0, -ep.turn]), xp.concatenate([pos, quat], -1).ravel()])
