"""What a physics episode is made of: its configuration, its parameters and its result.

`PhysicsConfig` (frozen, checked on construction) fixes the actions, the robot's drive, the object slots,
the engine and the plausibility thresholds; `Episode` is one (room, pose, action) as arrays with K object
slots, `Outcome` what simulating it gave. Both are registered dataclasses, so batches of them are pytrees
with leading axes that `jax.vmap` maps over. Nothing here imports MuJoCo: the configuration is cheap to
build, check and hash.
"""
from __future__ import annotations

import dataclasses
import importlib.util

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.infra.errors import check
from curiojax.infra.spec import is_number
from curiojax.world.scene import RobotConfig, Scene

ENGINES = ("mjx", "warp")  # who steps the model on the device: MJX in JAX, or MuJoCo Warp through MJX
WARP_INSTALL = "pip install warp-lang==1.18.0"


def warp_installed() -> bool:
    """MuJoCo Warp's one extra requirement, warp-lang, is importable (engine "warp" needs it)."""
    return importlib.util.find_spec("warp") is not None


def resolve_engine(engine: str, field: str = "engine", others: str = '"mjx", "c", "auto"') -> str:
    """The engine a name stands for: "auto" is "c", C MuJoCo on the host's cores, the fastest measured on
    a CPU and on one H100 with 16 host cores (the paper's data in 67 s, MJX-JAX's in 176 s: docs/design.md,
    "Engines"); "warp" is refused (ConfigError on `field`) without warp-lang installed. others: the choices
    the message offers."""
    if engine == "auto":
        return "c"
    if engine == "warp":
        check(warp_installed(), field, f'"warp" with warp-lang installed ({WARP_INSTALL}), or {others}', engine)
    return engine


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
        action's swept corridor; K = sum(slots). `tests/test_physics.py` checks that they give the labels
        of all the room's objects.
    max_geom_pairs: MJX broad phase: of each group of same-type geom pairs only this many nearest (by
        bounding sphere) are collided each step (-1: all). max_contact_points: contacts kept per step,
        the deepest (-1: all). Both only shape the MJX-JAX model; C MuJoCo collides every pair.
    engine: who steps the model on the device, "mjx" (MJX in JAX, with the cylinders' mesh twins) or
        "warp" (MuJoCo Warp through MJX, `pip install warp-lang`: every pair collided natively, each
        cylinder one primitive geom); the C reference compiles the model of the engine given.
        warp_contacts: with "warp", contacts allocated per episode (world), and 4x as many constraint
        rows; an episode that overflows them is flagged.
    object_mass: every object's mass (kg), whatever its size; rolling_mass (spheres and lying cylinders)
        and blocking_mass (boxes and upright cylinders) override it per kind (None: object_mass).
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
    rolling_mass: float | None = None
    blocking_mass: float | None = None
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
        for name in ("rolling_mass", "blocking_mass"):
            v = getattr(self, name)
            _c(v is None or (is_number(v) and 0.1 <= v <= 1000), name, "None (object_mass) or in [0.1, 1000] kg", v)
        _c(0.0 <= self.friction <= 5.0, "friction", "in [0, 5]", self.friction)
        _c(0.0 <= self.robot_friction <= 5.0, "robot_friction", "in [0, 5]", self.robot_friction)

    @property
    def kind_mass(self) -> tuple[float, float, float, float]:
        """(4,) mass (kg) of each object kind, by kind code: box, sphere, upright and lying cylinder."""
        roll = self.object_mass if self.rolling_mass is None else float(self.rolling_mass)
        block = self.object_mass if self.blocking_mass is None else float(self.blocking_mass)
        return (block, roll, block, roll)

    @property
    def uniform_mass(self) -> bool:
        """Every kind weighs object_mass (the compiled template's masses then never change)."""
        return all(m == self.object_mass for m in self.kind_mass)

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
    first_travel: the robot's displacement along the heading (m) when it first touched one (NaN: none;
    an object first touched beyond success_fraction * expected cannot have decided the label).
    flagged: implausible state, no label. object_travel: (K,) how far each object's centre moved on the
    floor (m). robot_pose: (3,) final (x, y, yaw) in the world (m, rad). object_pos: (K, 3) final centres
    (m); object_quat: (K, 4) final orientations. sim_time: simulated seconds.
    """

    traversable: jax.Array
    displacement: jax.Array
    lateral: jax.Array
    contact: jax.Array
    first_kind: jax.Array
    first_travel: jax.Array
    flagged: jax.Array
    object_travel: jax.Array
    robot_pose: jax.Array
    object_pos: jax.Array
    object_quat: jax.Array
    sim_time: jax.Array
