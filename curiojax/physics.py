"""Traversability labels out of physics: the seven actions of the robot simulated with MJX.

An *episode* is one (room, pose, action): the robot first turns in place by the action's angle, then
drives forward for a fixed time; the action is *traversable* when the robot's displacement along the
intended heading reaches `PhysicsConfig.success_fraction` of the free-drive distance. Pushing or rolling
an object away counts as traversable; walls, and objects it cannot move, stall it.

Model (`episode_mjcf`), one fixed structure for every episode so that one compiled MJX model serves them
all, batched with `jax.vmap`:

* Robot: a 0.45 x 0.33 x 0.47 m box of 22 kg (Kurt3D-like), held 1 cm above the floor on three joints in
  a frame turned to the final heading: slide-x (forward), slide-y (lateral), hinge-z (yaw). Differential
  drive is three velocity servos with force limits: forward speed (`speed` m/s, kv 400 N s/m, at most
  `drive_force` N), lateral speed held at 0 (wheels do not slip sideways: at most `lateral_force` N) and
  yaw rate (kv 20 N m s, at most `turn_torque` N m). Against what it cannot move the servo saturates and
  the robot stalls. The robot has no floor contact (its wheels are the servos).
* Objects: K free bodies in kind-typed slots (`PhysicsConfig.slots`, default 4 boxes, 4 spheres and 6
  cylinders, upright and lying sharing one group): per group, the objects of the room nearest the
  action's swept corridor; the rest of the room is left out. Each slot has one geom type fixed at compile
  time, so that MJX collides one small group of same-type pairs per function, and sizes, poses and
  inertias are written into the compiled model per episode. Slots with no object float still 10 m above
  the room (gravity compensated).
* The MJX gaps: MJX has no box-cylinder and no mesh-cylinder collision, and its plane-cylinder contact is
  wrong for a cylinder standing upright on the floor (float32: the axis-parallel test `len < 1e-12` fails
  on rounding noise and the contact points take a random direction, reported 6 cm deep; C MuJoCo is
  right). So a cylinder is two geoms on one body: a primitive cylinder that meets only spheres and
  cylinders (exact round contact), and a convex-mesh twin (a 16-sided prism) that meets the robot, boxes,
  the floor and the walls (`_PARTNERS` routes each pair through contype/conaffinity bits). A mesh cannot
  be resized in MJX by a geom size, so the template holds a unit prism per slot and each episode scales
  its convex-mesh leaves (vertices, face vertices, face normals by the inverse-transpose) by
  (radius, radius, half-length); `tests/test_physics.py` checks this against C `mj_step` on a model
  compiled with the scaled mesh.
* Cost: MJX collides every candidate pair at every step. `max_geom_pairs` = 3 keeps only the nearest
  three pairs (by bounding sphere) of each same-type group and `max_contact_points` = 48 the deepest 48
  contacts, so the constraint solver sees 192 rows instead of ~1,200. On one H200 at batch 4,096 this
  ran 9x faster than colliding everything (148k against 16k env-steps/s, `results/bench/`), with the same
  labels on 99.9% of random episodes (measured with slots (3, 3, 4), before the mesh-twin floor contact).
* MuJoCo Warp (`PhysicsConfig.engine = "warp"`, MJX's `impl="warp"`, needs warp-lang): it collides every
  pair type natively, box-cylinder included, and its plane-cylinder contact showed no false penetration
  under upright cylinders in the tests and benchmarks, so its template has
  one primitive cylinder per cylinder slot (no mesh twin; the C reference then compiles the same model)
  and no pair or contact caps. Two differences to the JAX path: the contacts of all worlds share one
  buffer (`make_simulator(worlds=...)` sizes it; an overflow flags the batch), so an episode finds its own
  contacts through its constraint rows; and the world's geoms (the walls) are placed once, in the data,
  so each episode writes its room's walls there. Measured on the 2-core CPU: labels equal to C's on the
  canonical scenes (tests) and on 58 of 59 random episodes (`results/bench/physics-cpu-warp.json`); C
  flagged 5 of those 64 and Warp none. In another 64-episode sample, every C flag that Warp did not share
  came from C's own plane-cylinder contact reporting 3-6 cm penetrations under an upright cylinder. On one H100 (`results/bench/physics-gpu-warp*.json`): 1.20e6
  env-steps/s at batch 4,096, 11.6x MJX-JAX on the same episodes, with the same labels on 97.8% of them,
  and 1.80e6 at batch 16,384; the first call compiles Warp's kernels (197 s with an empty cache).
* Walls are planes (every object-wall pair is a cheap plane pair); the floor is a plane.
* Every object has the same mass `object_mass` (40 kg) and friction 0.8 whatever its size, so that
  sliding any object needs mu m g = 314 N, far above the 40 N drive (boxes, upright cylinders and lying
  cylinders pushed along their axis block), while a rolling object only needs its inertia accelerated
  (spheres and lying cylinders across the push roll away). 40 kg also keeps the tallest, thinnest objects
  (0.1 wide, 0.4 tall: tipping needs about m g w / 2h = 49 N) from toppling under the 40 N drive.
* Newton solver, 10 iterations (4, as in shared/NOTES.md, let MJX blow up a robot pushing a 40 kg box
  that C held still), timestep 0.01 s.

Measured (tests/test_physics.py; labels equal in MJX and C): spheres of 0.12-0.38 m roll away; boxes of
0.12-0.38 m and upright cylinders (0.10 x 0.40, 0.30 x 0.20) block; lying cylinders (0.2 x 0.35, 0.3 x 0.25)
roll when the axis is across the push (90 deg) and block along it (0 deg) and at 30 deg. The 'rolls' /
'blocks' boundary of a lying 0.2 x 0.35 m cylinder 0.3 m ahead lies between 30 and 60 deg for C mj_step
(60 and 75 deg roll: 0.50, 0.51 m of 0.6) but between 75 and 90 deg for MJX (60 and 75 deg: 0.23, 0.28 m
with 10 Newton iterations, 0.39, 0.41 m with 20): oblique lying cylinders are where MJX and C part.
(Boundary measured with the earlier all-mesh model; the robot, floor and walls still meet the mesh twin.)

No silent garbage: an episode is `flagged` (and gets traversable=False; `drop_flagged` takes it out of a
dataset and counts it) when a state turns non-finite, a contact penetrates deeper than `max_penetration`,
a body moves faster than `max_speed` or spins faster than `max_spin`, or an object's centre rises
`max_rise` above its start or sinks below the floor.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.errors import check
from curiojax import scene as sc
from curiojax.mjcf import cylinder_mesh_vertices
from curiojax.scene import RobotConfig, Scene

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
ENGINES = ("mjx", "warp")  # who steps the model on the device: MJX in JAX, or MuJoCo Warp through MJX
_MJX_IMPL = {"mjx": "jax", "warp": "warp"}   # MJX's own name of each engine (mjx.put_model's impl)
WARP_INSTALL = "pip install warp-lang==1.18.0"


def warp_installed() -> bool:
    """MuJoCo Warp's one extra requirement, warp-lang, is importable (engine "warp" needs it)."""
    import importlib.util
    return importlib.util.find_spec("warp") is not None


def _con(bit: int, engine: str = "mjx") -> str:
    return f'contype="{bit}" conaffinity="{(_PARTNERS_WARP if engine == "warp" else _PARTNERS)[bit]}"'


def kind_group(kind):
    """Slot group (0 box, 1 sphere, 2 cylinder) of scene kind codes; upright and lying cylinders share one."""
    return jnp.minimum(kind, 2)


def slots_for_every_object(scene: Scene) -> tuple[int, int, int]:
    """`PhysicsConfig.slots` that hold every object of `scene` (one, unbatched; concrete, not traced)."""
    group = np.asarray(kind_group(scene.kind))[np.asarray(scene.valid)]
    return tuple(int((group == g).sum()) for g in range(3))


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """Actions, robot drive and checks of the physics episodes (m, s, rad, N, kg).

    angles_deg: the actions' turns in place (deg, positive = counter-clockwise), forward first.
    speed, drive_time: forward speed (m/s) and time driven after the turn (s); the expected displacement
        is speed * drive_time. turn_time: time of the turn phase (s), the same for every action.
    success_fraction: traversable when displacement >= success_fraction * expected.
    slots: object slots per episode (boxes, spheres, cylinders): the nearest objects of each group to the
        action's swept corridor; K = sum(slots). Measured agreement with all objects in
        `tests/test_physics.py` and the module docstring.
    max_geom_pairs: MJX broad phase: of each group of same-type geom pairs only this many nearest (by
        bounding sphere) are collided each step (-1: all). max_contact_points: contacts kept per step,
        the deepest (-1: all). Both only shape the MJX-JAX model; C MuJoCo collides every pair.
    engine: who steps the model on the device, "mjx" (MJX in JAX, with the cylinders' mesh twins) or
        "warp" (MuJoCo Warp through MJX, `pip install warp-lang`: every pair collided natively, each
        cylinder one primitive geom); the C reference compiles the model of the engine given.
        warp_contacts: with "warp", contacts allocated per episode (world), and 4x as many constraint
        rows; an episode that overflows them is flagged.
    robot: the robot's body (its box and footprint). max_object_size: the largest object size (m), how
        far ahead of the robot a pushed object can carry a contact (the rooms' `SceneConfig.max_size`).
    impl: init-only older spelling of engine ("jax" = "mjx", "warp"); it wins over engine when given.
    """

    angles_deg: tuple[float, ...] = (0.0, 20.0, -20.0, 40.0, -40.0, 60.0, -60.0)
    speed: float = 0.3
    drive_time: float = 2.0
    turn_time: float = 0.8
    success_fraction: float = 0.7
    slots: tuple[int, int, int] = (4, 4, 6)
    max_geom_pairs: int = 3
    max_contact_points: int = 48
    engine: str = "mjx"
    warp_contacts: int = 64
    timestep: float = 0.01
    iterations: int = 10
    robot_mass: float = 22.0
    drive_force: float = 40.0
    lateral_force: float = 100.0
    turn_torque: float = 20.0
    object_mass: float = 40.0
    friction: float = 0.8
    robot_friction: float = 0.1
    max_penetration: float = 0.03
    max_speed: float = 3.0
    max_spin: float = 60.0
    max_rise: float = 0.3
    robot: RobotConfig = RobotConfig()
    max_object_size: float = 0.40
    impl: dataclasses.InitVar[str | None] = None

    def __post_init__(self, impl):
        _c = check
        if impl is not None:
            _c(impl in ("jax", "warp"), "impl", '"jax" or "warp" (the older spelling of engine)', impl)
            object.__setattr__(self, "engine", "mjx" if impl == "jax" else impl)
        _c(1 <= len(self.angles_deg) <= 32 and all(-180 <= a <= 180 for a in self.angles_deg),
           "angles_deg", "1 to 32 angles in [-180, 180] deg", self.angles_deg)
        _c(0.01 <= self.speed <= 2.0, "speed", "in [0.01, 2] m/s", self.speed)
        _c(0.1 <= self.drive_time <= 20.0, "drive_time", "in [0.1, 20] s", self.drive_time)
        _c(0.05 <= self.turn_time <= 10.0, "turn_time", "in [0.05, 10] s", self.turn_time)
        _c(0.0 < self.success_fraction <= 1.0, "success_fraction", "in (0, 1]", self.success_fraction)
        _c(len(self.slots) == 3 and all(isinstance(n, int) and 0 <= n <= 64 for n in self.slots)
           and sum(self.slots) >= 1, "slots", "3 integers (boxes, spheres, cylinders) in [0, 64], sum >= 1",
           self.slots)
        _c(self.engine in ENGINES, "engine", " or ".join(f'"{e}"' for e in ENGINES), self.engine)
        _c(isinstance(self.robot, RobotConfig), "robot", "a RobotConfig", self.robot)
        _c(0.01 <= self.max_object_size <= 10.0, "max_object_size", "in [0.01, 10] m", self.max_object_size)
        _c(isinstance(self.warp_contacts, int) and 8 <= self.warp_contacts <= 1024, "warp_contacts",
           "an integer in [8, 1024]", self.warp_contacts)
        for name in ("max_geom_pairs", "max_contact_points"):
            v = getattr(self, name)
            _c(isinstance(v, int) and (v == -1 or v >= 1), name, "-1 (all) or an integer >= 1", v)
        _c(0.001 <= self.timestep <= 0.02, "timestep", "in [0.001, 0.02] s", self.timestep)
        for name in ("robot_mass", "drive_force", "lateral_force", "turn_torque", "object_mass"):
            _c(getattr(self, name) > 0, name, "positive", getattr(self, name))
        _c(0.0 <= self.friction <= 5.0, "friction", "in [0, 5]", self.friction)
        _c(0.0 <= self.robot_friction <= 5.0, "robot_friction", "in [0, 5]", self.robot_friction)

    @property
    def k_objects(self) -> int:
        """K: object slots of an episode."""
        return sum(self.slots)

    @property
    def slot_group(self) -> np.ndarray:
        """(K,) group of each slot: boxes first, then spheres, then cylinders."""
        return np.repeat(np.arange(3), self.slots)

    @property
    def expected(self) -> float:
        """Free-drive displacement (m)."""
        return self.speed * self.drive_time

    @property
    def n_turn(self) -> int:
        return int(round(self.turn_time / self.timestep))

    @property
    def n_steps(self) -> int:
        return self.n_turn + int(round(self.drive_time / self.timestep))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Episode:
    """The physical parameters of one episode (leading batch axes allowed), K object slots in the order
    of `PhysicsConfig.slot_group`.

    robot_xy: (2,) start (m). heading: () final heading (rad). turn: () turn in place (rad).
    active: (K,) slot holds an object. index: (K,) the object's slot in the scene (0 where inactive).
    kind: (K,) kind code. half: (K, 3) box half-sizes, or (r, r, L/2) for round kinds (m).
    pos: (K, 3) centres (m). quat: (K, 4) orientations (w, x, y, z). room_size: () m.
    """

    robot_xy: jax.Array
    heading: jax.Array
    turn: jax.Array
    active: jax.Array
    index: jax.Array
    kind: jax.Array
    half: jax.Array
    pos: jax.Array
    quat: jax.Array
    room_size: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Outcome:
    """Result of episodes (leading batch axes as the input).

    traversable: bool. displacement: robot travel along the heading (m). lateral: across it (m).
    contact: the robot touched an object. first_kind: kind code of the first object it touched (-1: none).
    flagged: implausible state, no label. object_travel: (K,) how far each object's centre moved on the
    floor (m). robot_pose: (3,) final (x, y, yaw) in the world (m, rad). object_pos: (K, 3) final centres
    (m); object_quat: (K, 4) final orientations. sim_time: simulated seconds.
    """

    traversable: jax.Array
    displacement: jax.Array
    lateral: jax.Array
    contact: jax.Array
    first_kind: jax.Array
    flagged: jax.Array
    object_travel: jax.Array
    robot_pose: jax.Array
    object_pos: jax.Array
    object_quat: jax.Array
    sim_time: jax.Array


# ----------------------------------------------------------------------------------------------
# Episodes from scenes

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


# ----------------------------------------------------------------------------------------------
# The MuJoCo model

def _inertia(kind, half, mass):
    """(..., 3) principal inertia (kg m^2) about the geom's local axes."""
    box = mass / 3 * jnp.stack([half[..., 1] ** 2 + half[..., 2] ** 2, half[..., 0] ** 2 + half[..., 2] ** 2,
                                half[..., 0] ** 2 + half[..., 1] ** 2], -1)
    r, h = half[..., 0], half[..., 2]
    sphere = jnp.repeat((0.4 * mass * r ** 2)[..., None], 3, -1)
    side = mass * (3 * r ** 2 + 4 * h ** 2) / 12
    cyl = jnp.stack([side, side, 0.5 * mass * r ** 2], -1)
    return jnp.where((kind == sc.BOX)[..., None], box, jnp.where((kind == sc.SPHERE)[..., None], sphere, cyl))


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


def episode_mjcf(ep: Episode | None, config: PhysicsConfig = PhysicsConfig()) -> str:
    """MJCF XML of one (unbatched) episode, or of the template (every slot parked, unit meshes) when ep is
    None. The MJX path compiles the template once and writes each episode into its leaves
    (`make_simulator`); the C reference compiles this XML per episode."""
    template = ep is None
    engine = config.engine
    con = lambda bit: _con(bit, engine)
    e = jax.tree.map(np.asarray, _template(config) if template else ep)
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
    inertia = np.asarray(_inertia(e.kind, e.half, config.object_mass))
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
            f'<freejoint/><inertial pos="0 0 0" mass="{config.object_mass}" diaginertia="{f(inertia[i])}"/>'
            f'{geom}</body>')
    servo = lambda joint, kv, lim: (f'<velocity joint="{joint}" kv="{kv}" forcelimited="true" '
                                    f'forcerange="{-lim} {lim}"/>')
    acts = (servo("fwd", 400, config.drive_force) + servo("lat", 400, config.lateral_force)
            + servo("yaw", 20, config.turn_torque))
    custom = "".join(f'<numeric name="{n}" data="{getattr(config, n)}"/>'
                     for n in ("max_geom_pairs", "max_contact_points") if getattr(config, n) > 0 and engine == "mjx")
    return (f'<mujoco>\n<compiler inertiafromgeom="false"/>\n'
            f'<option timestep="{config.timestep}" solver="Newton" iterations="{config.iterations}" '
            f'ls_iterations="{2 * config.iterations}"/>\n'
            + (f"<custom>{custom}</custom>\n" if custom else "")
            + '<asset>\n' + "\n".join(assets) + "\n</asset>\n<worldbody>\n" + "\n".join(world)
            + f"\n</worldbody>\n<actuator>{acts}</actuator>\n</mujoco>\n")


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
    trace_every > 0 `simulate(ep) -> (Outcome, robot_xy (T, 2), object_xy (T, K, 2))` sampled every
    trace_every steps (world frame, m).

    worlds: with `config.engine` "warp", the most episodes one call simulates at once (all vmapped axes
    together): MuJoCo Warp holds the contacts of every world in one buffer of worlds * warp_contacts,
    allocated here. A larger batch overflows it, and then every episode of that batch is flagged."""
    import mujoco
    from mujoco import mjx
    warp = config.engine == "warp"
    if warp and not worlds:
        raise ValueError("make_simulator: engine 'warp' needs worlds (the batch size)")
    mj = mujoco.MjModel.from_xml_string(episode_mjcf(None, config))
    base = mjx.put_model(mj, impl=_MJX_IMPL[config.engine])
    k = config.k_objects
    group = config.slot_group
    gid = lambda n: mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, n)
    obj_g = np.array([gid(f"obj{i}") for i in range(k)])
    box_s, sph_s, cyl_s = (np.flatnonzero(group == g) for g in range(3))
    # the geoms that carry a cylinder's true size: the primitive twins (jax), the cylinders themselves (warp)
    prim_g = obj_g[cyl_s] if warp else np.array([gid(f"cyl{i}") for i in cyl_s], int)
    wall_g = np.array([gid(n) for n in WALL_NAMES])
    robot_g = gid("robot")
    robot_b = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, "robot")
    obj_b = np.array([mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, f"obj{i}") for i in range(k)])
    if warp:
        njmax = 4 * config.warp_contacts
        data0 = mjx.make_data(mj, impl="warp", naconmax=worlds * config.warp_contacts, njmax=njmax)
        contact_rows = jnp.asarray([int(mujoco.mjtConstraint.mjCNSTR_CONTACT_FRICTIONLESS),
                                    int(mujoco.mjtConstraint.mjCNSTR_CONTACT_PYRAMIDAL),
                                    int(mujoco.mjtConstraint.mjCNSTR_CONTACT_ELLIPTIC)])
    else:
        mesh_ids = [int(mj.geom_dataid[obj_g[i]]) for i in cyl_s]
        unit_mesh = [base._impl.mesh_convex[m] for m in mesh_ids]
        data0 = mjx.make_data(base)
    n_steps = config.n_steps

    def contacts(d):
        """(geom (n, 2), dist (n,), overflow ()) of this episode's contacts after a step. MJX-JAX keeps them
        per episode (candidates that do not touch have a positive dist); MuJoCo Warp keeps one buffer for
        every world, so they are found through this world's constraint rows, which name their contact."""
        if not warp:
            return d._impl.contact.geom, d._impl.contact.dist, jnp.bool_(False)
        nefc, nacon = d._impl.nefc.reshape(()), d._impl.nacon.reshape(())
        rows = jnp.arange(njmax) < nefc
        rows &= jnp.isin(d._impl.efc__type, contact_rows)
        cid = jnp.where(rows, d._impl.efc__id, 0)
        geom = jnp.where(rows[:, None], d._impl.contact__geom[cid], -1)
        dist = jnp.where(rows, d._impl.contact__dist[cid], jnp.inf)
        return geom, dist, (nefc > njmax) | (nacon >= worlds * config.warp_contacts)

    def model_for(ep: Episode):
        half = ep.half
        rb = jnp.where(group == 0, jnp.linalg.norm(half, axis=-1),
                       jnp.where(group == 1, half[:, 0], jnp.linalg.norm(half[:, 1:], axis=-1)))
        size = base.geom_size.at[obj_g[box_s]].set(half[box_s]).at[obj_g[sph_s]].set(half[sph_s])
        size = size.at[prim_g].set(half[cyl_s][:, jnp.array([0, 2, 2])])
        inertia = jnp.where(ep.active[:, None], _inertia(ep.kind, half, config.object_mass), 1.0)
        inv = base.body_invweight0.at[obj_b].set(
            jnp.stack([jnp.full(k, 1 / config.object_mass), jnp.mean(1 / inertia, -1)], -1))
        mx = base.replace(
            geom_size=size, geom_rbound=base.geom_rbound.at[obj_g].set(rb).at[prim_g].set(rb[cyl_s]),
            body_inertia=base.body_inertia.at[obj_b].set(inertia), body_invweight0=inv,
            body_gravcomp=base.body_gravcomp.at[obj_b].set(jnp.where(ep.active, 0.0, 1.0)),
            body_pos=base.body_pos.at[robot_b].set(jnp.concatenate([ep.robot_xy, base.body_pos[robot_b, 2:]])),
            body_quat=base.body_quat.at[robot_b].set(_heading_quat(ep.heading)),
            geom_pos=base.geom_pos.at[wall_g].set(jnp.asarray(WALL_NORMALS) * -0.5 * ep.room_size
                                                  + jnp.array([0.0, 0.0, 0.5])))
        if warp:  # Warp's broad phase reads each geom's box (centre, half extents in its frame)
            r, hl = half[:, 0], half[:, 2]
            ext = jnp.where((group == 2)[:, None], jnp.stack([r, r, hl], -1), jnp.where((group == 1)[:, None],
                            jnp.stack([r, r, r], -1), half))
            return mx.replace(geom_aabb=base.geom_aabb.at[obj_g, 1].set(ext))
        meshes = list(base._impl.mesh_convex)
        for j, m in enumerate(mesh_ids):
            s = half[cyl_s[j]]
            u = unit_mesh[j]
            n = u.face_normal / s
            meshes[m] = u.replace(vert=u.vert * s, face=u.face * s,
                                  face_normal=n / jnp.linalg.norm(n, axis=-1, keepdims=True))
        return mx.tree_replace({"_impl.mesh_convex": tuple(meshes)})

    def simulate(ep: Episode):
        mx = model_for(ep)
        d = data0.replace(qpos=initial_qpos(ep, config))
        if warp:  # Warp places the world's own geoms once, in make_data: the walls of this room go in here
            d = d.replace(geom_xpos=d.geom_xpos.at[wall_g].set(mx.geom_pos[wall_g]))
        z0 = ep.pos[:, 2]
        xy0 = jnp.where(ep.active[:, None], ep.pos[:, :2], 0.0)

        def body(carry, step):
            d, touch_step, bad = carry
            d = d.replace(ctrl=controls(ep, step * config.timestep, config))
            d = mjx.step(mx, d)
            geom, dist, overflow = contacts(d)
            robot_hit = jnp.any(geom == robot_g, -1) & (dist < 1e-3)                          # (ncon,)
            hit = jnp.any(robot_hit[:, None] & jnp.any(geom[:, :, None] == obj_g, 1), 0)      # (K,)
            touch_step = jnp.where(hit & (touch_step == n_steps), step, touch_step)
            obj = d.xpos[obj_b]
            bad = bad | ~jnp.all(jnp.isfinite(d.qpos)) | ~jnp.all(jnp.isfinite(d.qvel)) | _too_fast(d.qvel, config)
            bad = bad | (jnp.min(dist) < -config.max_penetration) | overflow
            bad = bad | jnp.any(ep.active & ((obj[:, 2] > z0 + config.max_rise) | (obj[:, 2] < 0.0)))
            out = (d.xpos[robot_b, :2], obj[:, :2]) if trace_every else None
            return (d, touch_step, bad), out

        init = (d, jnp.full(k, n_steps, jnp.int32), jnp.bool_(False))
        (d, touch_step, bad), trace = jax.lax.scan(body, init, jnp.arange(n_steps))
        disp, lat = d.qpos[0], d.qpos[1]
        travel = jnp.where(ep.active, jnp.linalg.norm(d.xpos[obj_b, :2] - xy0, axis=-1), 0.0)
        free = d.qpos[3:].reshape(k, 7)
        out = Outcome(traversable=~bad & (disp >= config.success_fraction * config.expected),
                      displacement=disp, lateral=lat, contact=jnp.any(touch_step < n_steps),
                      first_kind=_first_kind(ep, touch_step, n_steps), flagged=bad, object_travel=travel,
                      robot_pose=_final_pose(ep, d.qpos), object_pos=free[:, :3], object_quat=free[:, 3:],
                      sim_time=jnp.float32(n_steps * config.timestep))
        if trace_every:
            rxy, oxy = trace
            return out, rxy[::trace_every], oxy[::trace_every]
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


# ----------------------------------------------------------------------------------------------
# C reference

def reference_outcome(ep: Episode, config: PhysicsConfig = PhysicsConfig()) -> Outcome:
    """The same episode compiled from `episode_mjcf` and stepped by MuJoCo's C `mj_step` (one episode,
    numpy in, numpy out). Uses the same flag thresholds, checked at every step."""
    import mujoco
    mj = mujoco.MjModel.from_xml_string(episode_mjcf(ep, config))
    d = mujoco.MjData(mj)
    e = jax.tree.map(np.asarray, ep)
    d.qpos[:] = initial_qpos(e, config, np)
    k, n_steps = config.k_objects, config.n_steps
    robot_g = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, "robot")
    obj_g = np.array([mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, f"obj{i}") for i in range(k)])
    obj_b = [mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, f"obj{i}") for i in range(k)]
    z0 = e.pos[:, 2]
    touch_step = np.full(k, n_steps)
    ctrls = controls(e, np.arange(n_steps) * config.timestep, config, np).T
    # The state of every step is recorded and checked at the end, in one vectorised pass.
    qpos_t, qvel_t = np.empty((n_steps, mj.nq)), np.empty((n_steps, mj.nv))
    z_t = np.empty((n_steps, k))
    min_dist = np.inf
    for step in range(n_steps):
        d.ctrl[:] = ctrls[step]
        mujoco.mj_step(mj, d)
        if d.ncon:
            geom, dist = d.contact.geom, d.contact.dist
            min_dist = min(min_dist, dist.min())
            robot_hit = (geom == robot_g).any(1) & (dist < 1e-3)
            if robot_hit.any():
                hit = (geom[robot_hit][:, :, None] == obj_g).any((0, 1))
                touch_step = np.where(hit & (touch_step == n_steps), step, touch_step)
        qpos_t[step], qvel_t[step] = d.qpos, d.qvel
        z_t[step] = d.xpos[obj_b, 2]
    bad = bool(min_dist < -config.max_penetration)
    bad |= not (np.all(np.isfinite(qpos_t)) and np.all(np.isfinite(qvel_t)))
    bad |= bool(_too_fast(qvel_t, config, np).any())
    bad |= bool(np.any(e.active & ((z_t > z0 + config.max_rise) | (z_t < 0.0))))
    disp, lat = float(d.qpos[0]), float(d.qpos[1])
    xy0 = np.where(e.active[:, None], e.pos[:, :2], 0.0)
    travel = np.where(e.active, np.linalg.norm(d.xpos[obj_b, :2] - xy0, axis=-1), 0.0)
    free = d.qpos[3:].reshape(k, 7)
    return Outcome(traversable=np.bool_(not bad and disp >= config.success_fraction * config.expected),
                   displacement=np.float64(disp), lateral=np.float64(lat), contact=np.bool_((touch_step < n_steps).any()),
                   first_kind=np.int32(_first_kind(e, touch_step, n_steps, np)), flagged=np.bool_(bad),
                   object_travel=travel, robot_pose=_final_pose(e, d.qpos, np), object_pos=free[:, :3].copy(),
                   object_quat=free[:, 3:].copy(), sim_time=np.float64(n_steps * config.timestep))


def cpu_worker() -> None:
    """Pool initializer: keep a worker's JAX on the CPU. On a GPU machine every spawned worker would
    otherwise claim most of the GPU's memory (JAX preallocates) and the second one runs out of it."""
    jax.config.update("jax_platforms", "cpu")


def _reference_job(args) -> Outcome:
    ep, config = args
    return reference_outcome(ep, config)


class ReferencePool:
    """`reference_outcome` (C `mj_step`) for batches of episodes, over worker processes: the CPU physics
    engine of `curiojax.dataset` (on a 2-core CPU ~50x faster than MJX: `curiojax bench physics`,
    "c_engine"). processes: workers (default os.cpu_count(); 1 runs in this process). A context manager."""

    def __init__(self, config: PhysicsConfig = PhysicsConfig(), processes: int | None = None):
        import multiprocessing
        import os
        self.config = config
        self.processes = max(1, processes or os.cpu_count() or 1)
        # spawn, not fork: the parent holds JAX's threads
        self._pool = (multiprocessing.get_context("spawn").Pool(self.processes, initializer=cpu_worker)
                      if self.processes > 1 else None)

    def outcomes(self, eps: Episode) -> Outcome:
        """eps: numpy arrays with leading axes B (any shape) -> Outcome of numpy arrays with the same axes."""
        lead = np.shape(eps.turn)
        n = int(np.prod(lead))
        flat = jax.tree.map(lambda x: np.asarray(x).reshape((n,) + np.shape(x)[len(lead):]), eps)
        jobs = [(jax.tree.map(lambda x: x[i], flat), self.config) for i in range(n)]
        if self._pool is None:
            res = [_reference_job(j) for j in jobs]
        else:
            res = self._pool.map(_reference_job, jobs, chunksize=max(1, n // (4 * self.processes)))
        return jax.tree.map(lambda *xs: np.stack(xs).reshape(lead + np.shape(xs[0])), *res)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool.join()
            self._pool = None

    def __enter__(self) -> "ReferencePool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
