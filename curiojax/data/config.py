"""What shapes a dataset (`DataConfig`: rooms, poses, physics, perception; the sweep file's [data]) and
its identity: `config_hash`, over the configuration, the file format, the package versions and the
source of the modules that shape the data, so that an edited physics or scanner never reuses a stale
cache. The batch is for memory and speed only: it is neither in the hash nor in the file.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from pathlib import Path

from curiojax import physics as ph
from curiojax.data.file import FORMAT
from curiojax.infra.errors import check
from curiojax.infra.io import package_versions
from curiojax.infra.spec import key, validate
from curiojax.perception.batch import PerceptionConfig

AUTO_BATCH = 256  # the batch tried first when DataConfig.batch is not set
ENGINES = ("auto", "mjx", "warp", "c")
# Modules whose code shapes the data: their source is part of the hash, so an edited physics or scanner
# never silently reuses a stale cache. A folder counts with every module in it.
_SOURCES = ("world", "perception", "physics", "data/config.py", "data/step.py", "data/build.py")


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Everything that shapes a dataset.

    train_poses, test_poses: poses kept (unflagged) from the training and the test room. objects: object
    slots of each room; room_size: its side (m); both override `perception.scene`. seed: the random seed.
    batch: poses per jitted step, for memory and speed: pose i is keyed by i alone, so its features,
    labels, poses and outcomes are the same at any batch (not in the hash; the C engine's episodes are set
    up `EPISODE_CHUNK` poses at a time for that). None: the largest that fits (`fit_batch`),
    and a batch that would not fit is lowered. engine: who steps the physics: "mjx" (inside the jitted
    step, on the device), "warp" (the same through MuJoCo Warp, `physics.PhysicsConfig.engine` "warp":
    needs warp-lang), "c" (MuJoCo's C `mj_step` through `mujoco.rollout` on the host's threads,
    `physics.RolloutEngine`, on the model of engine "warp": primitive cylinders) or "auto" (resolved at
    construction: "c", `physics.resolve_engine`); the resolved engine is in the
    hash. physics: the labels (`physics.PhysicsConfig`); engine "mjx" and "warp" set physics.engine.
    density: objects per m² (sets objects from room_size). wall_margin, turn_clearance: how the robot is
    set down (`scene.RobotConfig`). rolling_mass, blocking_mass: per-kind masses (`PhysicsConfig`). These
    world knobs change the robot's and the physics' values only where set (not 0 / None).
    perception: robot, scanner and features (`perception.PerceptionConfig`); its scene is the room
    statistics, with n_objects = objects and room_size = room_size; its robot and the scene's max_size
    are the physics' too (`PhysicsConfig.robot`, `max_object_size`).
    """

    train_poses: int = key(3000, "candidate poses of the training room (the pool)", lo=2, hi=10_000_000)
    test_poses: int = key(2000, "poses of the second, test room", lo=1, hi=10_000_000)
    objects: int = key(100, "object slots per room", lo=1, hi=10_000)
    room_size: float = key(3.0, "side of the square rooms (m); at least 4 x the largest object", lo=1.0, hi=100.0)
    seed: int = key(0, "rooms, poses and scan noise", lo=0, hi=2**31 - 1)
    batch: int | None = key(None, "poses per jitted data step (speed and memory: features and labels are the same "
                                  "at any batch); lowered, with a line saying so, where it would not fit", int, lo=1,
                            hi=65_536, optional=True, shown=f"not set: the largest that fits, at most {AUTO_BATCH}")
    engine: str = key("auto", 'who steps the physics: `"mjx"` inside the jitted step on the device, `"warp"` '
                      'the same through MuJoCo Warp (needs `pip install warp-lang==1.18.0`), `"c"` C MuJoCo on the '
                      'host\'s cores (`mujoco.rollout` on Warp\'s model, same checks), `"auto"`: `"c"`, the '
                      'fastest measured on a CPU and on one H100 (the resolved engine is in the data hash)', choices=ENGINES)
    density: float | None = key(None, "objects per m² of floor; when set, objects = round(density × room_size²)",
                                float, lo=0.0, hi=10.0, optional=True, shown="not set: `objects`")
    wall_margin: float = key(0.0, "a further gap (m) the robot keeps from the walls when it is set down",
                             lo=0.0, hi=5.0)
    turn_clearance: float = key(0.0, "radius (m) around each pose also cleared of objects (0: only the "
                                "footprint; its corners sweep 0.28 m turning in place)", lo=0.0, hi=5.0)
    rolling_mass: float | None = key(None, "mass (kg) of spheres and lying cylinders", float, lo=0.1, hi=1000.0,
                                     optional=True, shown="not set: 40, as every object")
    blocking_mass: float | None = key(None, "mass (kg) of boxes and upright cylinders", float, lo=0.1, hi=1000.0,
                                      optional=True, shown="not set: 40, as every object")
    physics: ph.PhysicsConfig = ph.PhysicsConfig()
    perception: PerceptionConfig = PerceptionConfig()

    def __post_init__(self):
        validate(self)
        if self.density is not None:
            objects = round(self.density * self.room_size ** 2)
            check(1 <= objects <= 10_000, "density", f"giving 1..10000 objects in a {self.room_size:g} m room",
                  self.density)
            object.__setattr__(self, "objects", objects)
        check(isinstance(self.perception, PerceptionConfig), "perception", "a PerceptionConfig", self.perception)
        lo = max(1.0, 4 * self.perception.scene.max_size)  # SceneConfig: objects at most room_size / 4
        check(self.room_size >= lo, "room_size", f"a number in [{lo:g}, 100] m", self.room_size)
        check(isinstance(self.physics, ph.PhysicsConfig), "physics", "a PhysicsConfig", self.physics)
        object.__setattr__(self, "engine", ph.resolve_engine(self.engine))
        # The world knobs override the robot's and the physics' own values only where they are set.
        poses = {k: getattr(self, k) for k in ("wall_margin", "turn_clearance") if getattr(self, k) != 0.0}
        robot = dataclasses.replace(self.perception.robot, **poses)
        masses = {k: getattr(self, k) for k in ("rolling_mass", "blocking_mass") if getattr(self, k) is not None}
        physics = dataclasses.replace(self.physics, robot=robot, max_object_size=self.perception.scene.max_size,
                                      **masses)
        if self.engine in ("mjx", "warp"):
            physics = dataclasses.replace(physics, engine=self.engine)
        object.__setattr__(self, "physics", physics)
        scene = dataclasses.replace(self.perception.scene, room_size=self.room_size, n_objects=self.objects)
        object.__setattr__(self, "perception", dataclasses.replace(self.perception, scene=scene, robot=robot))

    def to_dict(self) -> dict:
        """JSON-ready nested dict (tuples as lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def identity(self) -> dict:
        """`to_dict` without what leaves the data unchanged (the batch): what the hash and the file keep."""
        return {k: v for k, v in self.to_dict().items() if k != "batch"}


def _versions() -> dict:
    """The versions of the packages whose code shapes a dataset (in its hash)."""
    return package_versions(("curiojax", "jax", "mujoco", "mujoco-mjx"), python=False)


@functools.lru_cache(maxsize=1)
def _source_digest() -> str:
    h = hashlib.sha256()
    here = Path(__file__).parent.parent  # the package
    for name in _SOURCES:
        files = sorted((here / name).rglob("*.py")) if (here / name).is_dir() else [here / name]
        for path in files:
            h.update(path.relative_to(here).as_posix().encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def config_hash(cfg: DataConfig) -> str:
    """16 hex digits of SHA-256 over the configuration (sorted JSON), the file format, the versions of
    curiojax, jax, mujoco and mujoco-mjx and the source of the modules that shape the data. Equal
    configurations give equal hashes in any process and on any machine with the same code."""
    blob = json.dumps({"config": cfg.identity(), "format": FORMAT, "versions": _versions(),
                       "source": _source_digest()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
