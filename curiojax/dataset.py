"""Datasets of the paper's protocol: two rooms, one scan and seven physics labels per pose, cached on disk.

Protocol (Ugur et al. 2007, Sec. IV): a training room gives `DataConfig.train_poses` candidate poses and a
second room drawn with the same statistics gives `test_poses` test poses. Per pose the robot is set down
(`scene.place_robot`: the objects under its footprint are cleared away), scans once (35,100 features,
`featurize.features`) and is labelled by physics (`physics.make_labeller`: one MJX episode per action, in
the order of `PhysicsConfig.angles_deg`, applied to the room as cleared at that pose). One jitted step per
batch of `batch` poses does all of it on the device: poses -> scans -> features -> labels, `jax.vmap` over
the batch; each room is drawn on the device once (`scene.random_scene`) and passed to every batch. On a
CPU (`DataConfig.engine` "c", the default there) the step stops at the episodes and MuJoCo's C `mj_step`
labels them on the host's cores while the next batch is scanned: same model, same checks (MJX and C
agree on the labels: tests/test_physics.py; speeds in docs/design.md).

Randomness: key = PRNGKey(seed); split(key) -> (rooms, poses); split(rooms) -> (train room, test room);
split(poses) -> (train poses, test poses); draw i of a split uses fold_in(its pose key, i). So a pose does
not depend on the batch size or on how many poses before it were rejected.

Flagged episodes (`Outcome.flagged`: an implausible simulation, no label): a pose with any flagged action
is rejected and further poses are drawn, in draw order, until `train_poses` (`test_poses`) unflagged ones
exist; at most MAX_DRAW_FACTOR times the requested number are drawn, else `DatasetError`. The kept poses
are the first unflagged draws; the rejected ones are kept in the file (pose and flagged actions).

File format (`build_dataset` writes `<cache_dir>/<config_hash>.npz`; `numpy.load(path)` reads it without
pickles). A = actions, n = poses kept in the split, m = poses rejected there, N = object slots of a room,
G = grids (900), H = histogram bins per grid (36), P = pixels per grid (144):

=============================  ===========  ==========================================================
key                            shape        dtype, meaning (units)
=============================  ===========  ==========================================================
format                         ()           str "curiojax-dataset/1"
config_json, config_hash       ()           str: `dataclasses.asdict(DataConfig)` as JSON; `config_hash`
labeller                       ()           str: the engine, "mjx" (physics.make_labeller) or "c"
                                            (physics.RolloutEngine), or the injected function
versions_json, device          ()           str: package versions; the device that built it
actions_deg                    (A,)         float32 turn of each action (deg, counter-clockwise)
expected, success_fraction     ()           float32 free-drive displacement (m); label threshold (1)
hist_table                     (P + 1,)     float32: hist_table[k] is the feature value of a histogram
                                            entry holding k of the grid's P pixels (k / P as rounded
                                            by the device's featurize)
{s}_dist                       (n, G, 3)    float32 min, max, mean range of each grid (m)
{s}_hist                       (n, G, H)    uint8 pixel counts (k of P) of the normal histograms
                                            (uint16 when P > 255; float32 feature values, as is, in
                                            the unexpected case that a value was not k / P exactly)
{s}_y                          (A, n)       uint8 traversable (1) or not (0)
{s}_displacement               (A, n)       float32 robot travel along the intended heading (m)
{s}_contact                    (A, n)       bool the robot touched an object
{s}_first_kind                 (A, n)       int8 kind code of the first object touched, -1 none (absent
                                            when the labeller does not give it)
{s}_first_travel               (A, n)       float32 robot travel along the heading (m) at that first
                                            touch, NaN none (absent when the labeller does not give it)
{s}_poses                      (n, 3)       float32 x, y (m), yaw (rad)
{s}_present                    (n, N)       bool objects left in the room at that pose
{s}_draw_index                 (n,)         int32 draw i of each kept pose (key: see above)
{s}_uncertified_rays,          (n,)         int32 scanner diagnostics (`scanner.ScanInfo`)
{s}_inexact_rays
{s}_draws                      ()           int32 poses drawn up to the last kept one
{s}_flagged_poses              (m, 3)       float32 the rejected poses
{s}_flagged_actions            (m, A)       bool which of their actions were flagged
{s}_flagged_index              (m,)         int32 their draw indices
{s}_scene_kind                 (N,)         int8 the room as drawn (`scene.Scene`; kind codes there)
{s}_scene_size, _xy, _yaw      (N, 3), ...  float32 (m, m, rad)
{s}_scene_valid                (N,)         bool
{s}_scene_room_size,           ()           float32 (m)
{s}_scene_wall_height
=============================  ===========  ==========================================================

with {s} = train, test. Feature vector of a pose: concatenate(dist, hist_table[hist]) along the last axis,
flattened, which is `featurize`'s order (grid-major, 39 channels: 3 distances then the histograms); the
round trip is exact (checked for every pose when the file is written, and by tests/test_dataset.py).

`load_dataset` also reads a user's plain npz of `X_train` (n, d), `y_train` (n,) or (A, n) in {0, 1},
`X_test`, `y_test` (the format of `curiojax sweep --dataset`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import sys
import time
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from curiojax.errors import ConfigError, check
from curiojax import physics as ph
from curiojax import shard
from curiojax.datafile import check_learn_arrays, read_npz
from curiojax.featurize import N_DIST
from curiojax.grid import LearnData, memory_budget
from curiojax.io import device_label, package_versions, savez_atomic
from curiojax.perception import PerceptionConfig, perceive
from curiojax.progress import task as progress_task
from curiojax.scene import KIND_NAMES, WALL_TOLERANCE, Scene, SceneConfig, random_scene, through_walls
from curiojax.spec import key, validate

FORMAT = "curiojax-dataset/1"
AUTO_BATCH = 256  # the batch tried first when DataConfig.batch is not set
DATA_SHARE = 0.75  # of grid.memory_budget() for the data step's buffers; the rest holds the rows built so far
EPISODE_CHUNK = 8  # poses whose episodes are set up side by side (`_batch_step`)
MAX_DRAW_FACTOR = 2  # at most this many times the requested poses are drawn per split
SPLITS = ("train", "test")
ENGINES = ("auto", "mjx", "warp", "c")
# Modules whose code shapes the data: their source is part of the hash, so an edited physics or scanner
# never silently reuses a stale cache. A package (physics) counts with every module in it.
_SOURCES = ("scene", "scanner", "featurize", "perception", "physics", "mjcf", "dataset")


class DatasetError(ConfigError):
    """A dataset cannot be built or read as configured; the message says why (one line)."""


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
    construction: "c" when JAX's default backend is the CPU, else "mjx"); the resolved engine is in the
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
                      'host\'s cores (`mujoco.rollout` on Warp\'s model, same checks), `"auto"`: `"c"` when JAX '
                      'runs on the CPU, else `"mjx"` (the resolved engine is in the data hash)', choices=ENGINES)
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
    here = Path(__file__).parent
    for name in _SOURCES:
        files = sorted((here / name).glob("*.py")) if (here / name).is_dir() else [here / f"{name}.py"]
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


# ----------------------------------------------------------------------------------------------
# The jitted step

def _pixels(cfg: PerceptionConfig) -> int:
    return cfg.features.grid ** 2


@functools.lru_cache(maxsize=4)
def _table(pixels: int) -> np.ndarray:
    return np.asarray(jax.jit(lambda k: k.astype(jnp.float32) / pixels)(np.arange(pixels + 1, dtype=np.int32)))


def histogram_table(cfg: PerceptionConfig) -> np.ndarray:
    """(P + 1,) float32: the feature value of a histogram entry holding k of a grid's P pixels, computed by
    the default device the way `featurize.features` does (k / P: XLA may multiply by the reciprocal,
    so numpy's correctly rounded division can differ in the last bit). The input is a runtime argument so
    that XLA cannot constant-fold the division with exact arithmetic."""
    return _table(_pixels(cfg)).copy()


def _count_dtype(pixels: int):
    return np.uint8 if pixels <= 255 else np.uint16


@functools.lru_cache(maxsize=8)
def _batch_step(perception: PerceptionConfig, physics: ph.PhysicsConfig, batch: int, labeller, engine: str = "mjx",
                devices: tuple = ()):
    """The jitted step (scene, pose key, first draw index, hist_table) -> dict of (batch, ...) arrays.
    Cached per (robot/scanner/features, physics, batch, labeller, engine): `perceive` reads the room only
    from the scene pytree, so rooms of other sizes (same slot count) reuse the compiled step. With
    engine "c" (and no labeller) the step gives each pose's episodes ("episodes": `physics.Episode` of
    (batch, A, ...)) instead of its labels, for the host to step. devices: more than one splits the
    poses over them (`curiojax.shard`; the batch is padded to a multiple of their number inside the
    step, the padding dropped: pose i is keyed by i alone, so the rows do not change)."""
    on_host = labeller is None and engine == "c"
    label = None if on_host else (ph.make_labeller(physics, poses=batch) if labeller is None else labeller)
    angles = jnp.deg2rad(jnp.asarray(physics.angles_deg, jnp.float32))
    pixels = _pixels(perception)
    channels = perception.features.channels
    count_dtype = _count_dtype(pixels)

    def one(scene: Scene, key: jax.Array, table: jax.Array) -> dict:
        pose, here, feats, info = perceive(scene, key, perception)
        grids = feats.reshape(-1, channels)
        hist = grids[:, N_DIST:]
        counts = jnp.clip(jnp.round(hist * pixels), 0, pixels).astype(jnp.int32)
        row = {"poses": pose, "present": here.valid, "feats": feats, "dist": grids[:, :N_DIST],
               "hist": counts.astype(count_dtype), "exact": jnp.all(table[counts] == hist),
               "uncertified_rays": info.uncertified_rays, "inexact_rays": info.inexact_rays}
        if not on_host:
            row.update(_label_row(label(here, pose)))
        return row, here

    def episodes(here: Scene, poses: jax.Array) -> ph.Episode:
        """(B, A) episodes of B poses, EPISODE_CHUNK poses side by side (the last chunk padded): XLA's
        vectorised float code rounds by the shape it runs at (the objects' quaternions moved with the
        batch), and a pose's episodes must not depend on how many poses its batch holds."""
        b = poses.shape[0]
        more = -b % EPISODE_CHUNK
        pad = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], more, 0)]).reshape(  # noqa: E731
            (-1, EPISODE_CHUNK) + x.shape[1:])
        per_pose = jax.vmap(ph.make_episode, in_axes=(None, None, 0, None))
        eps = jax.lax.map(lambda hp: jax.vmap(per_pose, in_axes=(0, 0, None, None))(*hp, angles, physics),
                          jax.tree.map(pad, (here, poses)))
        return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:])[:b], eps)

    def rows(scene: Scene, keys: jax.Array, table: jax.Array) -> dict:
        row, here = jax.vmap(one, in_axes=(None, 0, None))(scene, keys, table)
        if on_host:
            row["episodes"] = episodes(here, row["poses"])
        return row

    padded = batch
    if len(devices) > 1:
        padded = shard.shares(batch, len(devices)) * len(devices)
        rows = jax.shard_map(rows, mesh=shard.make_mesh(devices), in_specs=(P(), P(shard.AXIS), P()),
                             out_specs=P(shard.AXIS), check_vma=False)

    @jax.jit
    def step(scene: Scene, key: jax.Array, start: jax.Array, table: jax.Array) -> dict:
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(start + jnp.arange(padded))
        return jax.tree.map(lambda x: x[:batch], rows(scene, keys, table))

    return step


def _label_row(out) -> dict:
    """The label columns of a row from an Outcome-like object (jax or numpy) of shape (A,) or (B, A)."""
    row = {"traversable": out.traversable, "flagged": out.flagged,
           "displacement": out.displacement.astype(np.float32), "contact": out.contact}
    if hasattr(out, "first_kind"):
        row["first_kind"] = out.first_kind.astype(np.int8)
    if hasattr(out, "first_travel"):
        row["first_travel"] = out.first_travel.astype(np.float32)
    return row


def _label_on_host(pool, eps: ph.Episode) -> ph.Outcome:
    """The C engine's outcomes of a batch's episodes (B, A, ...). With several processes (`curiojax
    --distributed`) each labels its share of the poses and every process gets all of them back."""
    if jax.process_count() == 1:
        return pool.outcomes(eps)
    b = eps.turn.shape[0]
    per = shard.shares(b, jax.process_count())
    mine = np.minimum(np.arange(jax.process_index() * per, (jax.process_index() + 1) * per), b - 1)  # padded
    out = pool.outcomes(jax.tree.map(lambda x: x[mine], eps))
    return jax.tree.map(lambda a: shard.gather_rows(a)[:b], out)


def _step_for(cfg: DataConfig, batch: int, labeller, devices=None):
    generic = dataclasses.replace(cfg.perception, scene=SceneConfig())  # the step does not read it
    return _batch_step(generic, cfg.physics, batch, labeller, cfg.engine, shard.device_list(devices))


def fit_batch(cfg: DataConfig, scene: Scene, table, labeller=None, devices=None, budget: int | None = None):
    """(batch, compiled step): `cfg.batch` (not set: AUTO_BATCH, or the larger split's poses if fewer)
    where the step's buffers, as XLA assigns them (`memory_analysis`), fit DATA_SHARE of
    `grid.memory_budget()` (or `budget` bytes), else the largest batch that fits (they grow linearly
    with it), with one line on stderr when a batch the configuration gave is lowered. The features and
    labels do not depend on the batch."""
    budget = int(DATA_SHARE * memory_budget()) if budget is None else budget
    want = cfg.batch or min(AUTO_BATCH, max(cfg.train_poses, cfg.test_poses))

    def compiled(b: int):
        key = jax.random.PRNGKey(0)  # any raw key: only its shape and dtype are compiled for
        exe = _step_for(cfg, b, labeller, devices).lower(scene, key, jnp.int32(0), table).compile()
        m = exe.memory_analysis()
        need = 0 if m is None else m.temp_size_in_bytes + m.output_size_in_bytes + m.argument_size_in_bytes
        return exe, need

    exe, need = compiled(want)
    if need <= budget:
        return want, exe
    b = max(1, want * budget // need)
    if cfg.batch is not None:
        print(f"data: batch {want} needs {need / 2**30:.1f} GiB for its step, more than the {budget / 2**30:.1f} "
              f"GiB this machine gives it; using batch {b} (the features and labels are the same at any batch)",
              file=sys.stderr, flush=True)
    return b, compiled(b)[0]


_draw_room = jax.jit(random_scene, static_argnums=1)


def check_room(scene: Scene, name: str) -> None:
    """Refuse a room with an object through a wall (physics would start it in penetration); the rooms
    `random_scene` draws keep `SceneConfig.gap` from the walls, so this guards a change to it."""
    past = float(jnp.max(through_walls(scene)))
    check(past <= WALL_TOLERANCE, f"the {name} room", "free of objects reaching through its walls",
          f"an object {past:.3g} m through")


def _keys(seed: int):
    k_rooms, k_poses = jax.random.split(jax.random.PRNGKey(seed))
    return dict(zip(SPLITS, jax.random.split(k_rooms))), dict(zip(SPLITS, jax.random.split(k_poses)))


def _draw_split(name, step, b: int, scene, key, need, table, progress, n_actions, pool=None,
                batch_seconds: list | None = None) -> dict:
    """Runs batches of b poses until `need` unflagged poses exist among its first MAX_DRAW_FACTOR * need draws.
    Returns the split's host arrays (batch rows concatenated, in draw order). pool: the
    `physics.RolloutEngine` that labels the episodes of engine "c". batch_seconds: gets the wall time
    from the split's start to each batch's rows being on the host."""
    max_draws = MAX_DRAW_FACTOR * need
    kept, rejected = [], []  # per batch: dicts of numpy rows
    n_kept = n_rejected = 0
    start = 0
    pending = []  # dispatched, not yet fetched: the device runs batch k + 1 while the host reads batch k
    t0 = time.perf_counter()
    done = False
    with progress_task(f"data: {name}", need, unit="pose", show=progress) as shown:
        while not done:
            # Dispatch another batch only if it may be needed even if every pending pose is kept.
            while (len(pending) < 2 and start < max_draws and n_kept + b * len(pending) < need):
                pending.append((start, step(scene, key, jnp.int32(start), table)))
                start += b
            if not pending:
                break
            first, out = pending.pop(0)
            host = shard.to_host({k: v for k, v in out.items() if k != "feats"})
            if "episodes" in host:
                host.update(_label_row(_label_on_host(pool, host.pop("episodes"))))
            if not host["exact"].all():  # a histogram value not k / P: keep the float32 values as they are
                host["hist"] = np.asarray(out["feats"]).reshape(*host["dist"].shape[:2], -1)[..., N_DIST:]
            del out
            if host["traversable"].shape[1:] != (n_actions,):
                raise DatasetError(f"the labeller gave outcomes of shape {host['traversable'].shape[1:]}, "
                                   f"expected ({n_actions},), one per action of physics.angles_deg")
            index = first + np.arange(b)
            bad = host["flagged"].any(axis=1)
            take_kept = ~bad & (index < max_draws)
            take_kept &= np.cumsum(take_kept) <= need - n_kept
            last = np.flatnonzero(take_kept)[-1] if take_kept.any() else -1
            if n_kept + take_kept.sum() >= need:
                done = True
                upto = last + 1  # draws after the last kept pose are not examined: the counts do not
            else:                # depend on the batch size
                upto = int(np.sum(index < max_draws))
            take_rej = bad & (np.arange(b) < upto)
            host["draw_index"] = index.astype(np.int32)
            kept.append({k: v[take_kept] for k, v in host.items()})
            rejected.append({"poses": host["poses"][take_rej], "actions": host["flagged"][take_rej],
                             "index": host["draw_index"][take_rej]})
            n_kept += int(take_kept.sum())
            n_rejected += int(take_rej.sum())
            if batch_seconds is not None:
                batch_seconds.append(time.perf_counter() - t0)
            shown.update(int(take_kept.sum()), note=f"batch {len(kept)}, {n_rejected} rejected (flagged)")
    if n_kept < need:
        raise DatasetError(
            f"{name}: only {n_kept} of {need} poses got unflagged physics labels in {max_draws} draws "
            f"({n_rejected} had a flagged action); the simulation is implausible too often for this "
            f"configuration (see physics.PhysicsConfig and its checks)")
    if any(r["hist"].dtype == np.float32 for r in kept):  # counts of the exact batches -> their values
        for r in kept:
            r["hist"] = r["hist"] if r["hist"].dtype == np.float32 else table[r["hist"]]
    rows = {k: np.concatenate([r[k] for r in kept]) for k in kept[0]}
    rej = {k: np.concatenate([r[k] for r in rejected]) for k in rejected[0]}
    rows["draws"] = np.int32(n_kept + n_rejected)
    rows["rejected"] = rej
    return rows


def _labeller_tag(labeller, engine: str = "mjx") -> str:
    if labeller is None:
        return engine
    return f"{getattr(labeller, '__module__', '?')}.{getattr(labeller, '__qualname__', type(labeller).__name__)}"


def _cached(path: Path, digest: str, tag: str) -> bool:
    """The file at `path` is a complete dataset of this hash and labeller (atomic writes: a file that
    exists is complete, but it may be of another format version or labeller)."""
    try:
        with np.load(path, allow_pickle=False) as f:
            return (str(f["format"]) == FORMAT and str(f["config_hash"]) == digest
                    and str(f["labeller"]) == tag)
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return False


def build_dataset(cfg: DataConfig, cache_dir: str | Path = "results/cache", progress: bool = True,
                  labeller=None, timing: dict | None = None, devices=None) -> Path:
    """Builds the dataset of `cfg` (module docstring) into `cache_dir/<config_hash(cfg)>.npz` and returns
    the path; an existing complete file of the same hash (and labeller) is returned without recomputing.

    labeller: replaces `physics.make_labeller(cfg.physics)` (tests, other simulators): a function
    (scene, pose (3,)) -> object with traversable, flagged, displacement, contact (and optionally
    first_kind) of shape (A,), A = len(cfg.physics.angles_deg), jit/vmap-able. Its qualified name is
    stored, and a cached file of another labeller is rebuilt. progress: one line per batch on stderr.
    timing: filled (when built) with {"train": [...], "test": [...]}: seconds from each split's start to
    each of its batches on the host; "batch": the batch used and "compile_s": the seconds to choose it
    and compile the step (`fit_batch`). devices: the poses of each batch are split over these (default
    every visible device; `curiojax.shard`).
    """
    digest = config_hash(cfg)
    tag = _labeller_tag(labeller, cfg.engine)
    path = Path(cache_dir) / f"{digest}.npz"
    if path.exists() and _cached(path, digest, tag):
        if progress:
            print(f"data: reusing {path}", file=sys.stderr, flush=True)
        return path
    n_actions = len(cfg.physics.angles_deg)
    table = histogram_table(cfg.perception)
    room_keys, pose_keys = _keys(cfg.seed)
    scenes = {name: _draw_room(room_keys[name], cfg.perception.scene) for name in SPLITS}
    for name, scene in scenes.items():
        check_room(scene, name)
    t0 = time.perf_counter()
    batch, step = fit_batch(cfg, scenes["train"], table, labeller, devices)  # both rooms: the same shapes
    if timing is not None:
        timing.update(batch=batch, compile_s=time.perf_counter() - t0)
    arrays = {}
    has_kind = None
    on_host = labeller is None and cfg.engine == "c"
    with ph.RolloutEngine(cfg.physics) if on_host else contextlib.nullcontext() as pool:
        rows_of = {}
        for name, need in zip(SPLITS, (cfg.train_poses, cfg.test_poses)):
            seconds = timing.setdefault(name, []) if timing is not None else None
            rows_of[name] = _draw_split(name, step, batch, scenes[name], pose_keys[name], need, table, progress,
                                        n_actions, pool, seconds)
    for name in SPLITS:
        scene, rows = scenes[name], rows_of[name]
        has_kind = "first_kind" in rows
        s = jax.tree.map(np.asarray, scene)
        arrays.update({
            f"{name}_dist": rows["dist"], f"{name}_hist": rows["hist"],
            f"{name}_y": rows["traversable"].T.astype(np.uint8),
            f"{name}_displacement": rows["displacement"].T, f"{name}_contact": rows["contact"].T,
            f"{name}_poses": rows["poses"].astype(np.float32), f"{name}_present": rows["present"],
            f"{name}_draw_index": rows["draw_index"], f"{name}_uncertified_rays": rows["uncertified_rays"],
            f"{name}_inexact_rays": rows["inexact_rays"], f"{name}_draws": rows["draws"],
            f"{name}_flagged_poses": rows["rejected"]["poses"].astype(np.float32),
            f"{name}_flagged_actions": rows["rejected"]["actions"],
            f"{name}_flagged_index": rows["rejected"]["index"],
            f"{name}_scene_kind": s.kind.astype(np.int8), f"{name}_scene_size": s.size, f"{name}_scene_xy": s.xy,
            f"{name}_scene_yaw": s.yaw, f"{name}_scene_valid": s.valid, f"{name}_scene_room_size": s.room_size,
            f"{name}_scene_wall_height": s.wall_height})
        if has_kind:
            arrays[f"{name}_first_kind"] = rows["first_kind"].T
        if "first_travel" in rows:
            arrays[f"{name}_first_travel"] = rows["first_travel"].T
    # One split with exact counts and one with float32 values would decode differently; unify.
    if arrays["train_hist"].dtype != arrays["test_hist"].dtype:
        for name in SPLITS:
            h = arrays[f"{name}_hist"]
            arrays[f"{name}_hist"] = h if h.dtype == np.float32 else table[h]
    arrays.update(format=np.array(FORMAT), config_json=np.array(json.dumps(cfg.identity(), sort_keys=True)),
                  config_hash=np.array(digest), labeller=np.array(tag),
                  versions_json=np.array(json.dumps(_versions(), sort_keys=True)),
                  device=np.array(device_label()),
                  actions_deg=np.asarray(cfg.physics.angles_deg, np.float32),
                  expected=np.float32(cfg.physics.expected),
                  success_fraction=np.float32(cfg.physics.success_fraction), hist_table=table)
    savez_atomic(path, **arrays)
    if progress:
        print(f"data: wrote {path}", file=sys.stderr, flush=True)
    return path


# ----------------------------------------------------------------------------------------------
# Reading

@dataclasses.dataclass(frozen=True)
class SplitInfo:
    """What a split of a built dataset holds besides features and labels (numpy; A actions, n kept
    poses, m rejected, N object slots).

    poses (n, 3) x, y (m), yaw (rad); present (n, N) bool; displacement (A, n) m; contact (A, n) bool;
    first_kind (A, n) int32 kind code of the first object touched, -1 none (None: not given by the
    labeller); first_travel (A, n) robot travel (m) at that first touch, NaN none (None: not given);
    draw_index (n,); uncertified_rays, inexact_rays (n,); draws: poses drawn up to the last
    kept one; flagged_poses (m, 3), flagged_actions (m, A) bool, flagged_index (m,): the rejected draws;
    scene: the room as drawn (`scene.Scene` of numpy arrays).
    """

    poses: np.ndarray
    present: np.ndarray
    displacement: np.ndarray
    contact: np.ndarray
    first_kind: np.ndarray | None
    first_travel: np.ndarray | None
    draw_index: np.ndarray
    uncertified_rays: np.ndarray
    inexact_rays: np.ndarray
    draws: int
    flagged_poses: np.ndarray
    flagged_actions: np.ndarray
    flagged_index: np.ndarray
    scene: Scene

    @property
    def resampled(self) -> int:
        """Poses rejected for a flagged action (and replaced by further draws)."""
        return int(len(self.flagged_index))

    @property
    def flagged_episodes(self) -> int:
        return int(self.flagged_actions.sum())


@dataclasses.dataclass(frozen=True)
class Dataset:
    """Features and labels, numpy. X_train (n, d) float32; y_train (A, n) int32 in {0, 1} (1 =
    traversable); X_test (n_test, d); y_test (A, n_test). train/test: `SplitInfo` (None for a user's
    plain file); actions_deg (A,) or None; config: the DataConfig as a dict, config_hash, labeller (str),
    or None; path: the file read."""

    X_train: np.ndarray
    y_train: np.ndarray
    X_test: np.ndarray
    y_test: np.ndarray
    train: SplitInfo | None = None
    test: SplitInfo | None = None
    actions_deg: tuple[float, ...] | None = None
    config: dict | None = None
    config_hash: str | None = None
    labeller: str | None = None
    path: Path | None = None

    def learn_data(self) -> LearnData:
        """The checked `grid.LearnData` of these arrays."""
        return LearnData.create(self.X_train, self.y_train, self.X_test, self.y_test)


def decode_features(dist: np.ndarray, hist: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(n, G*(3+H)) float32 feature rows from dist (n, G, 3) and hist (n, G, H) counts (or float32
    values), in `featurize`'s order."""
    values = hist if hist.dtype == np.float32 else table[hist]
    return np.concatenate([dist.astype(np.float32), values], axis=-1).reshape(len(dist), -1)


def _split(f: dict, s: str) -> SplitInfo:
    scene = Scene(kind=f[f"{s}_scene_kind"].astype(np.int32), size=f[f"{s}_scene_size"], xy=f[f"{s}_scene_xy"],
                  yaw=f[f"{s}_scene_yaw"], valid=f[f"{s}_scene_valid"], room_size=f[f"{s}_scene_room_size"],
                  wall_height=f[f"{s}_scene_wall_height"])
    kind = f[f"{s}_first_kind"].astype(np.int32) if f"{s}_first_kind" in f else None
    travel = f[f"{s}_first_travel"] if f"{s}_first_travel" in f else None
    return SplitInfo(poses=f[f"{s}_poses"], present=f[f"{s}_present"], displacement=f[f"{s}_displacement"],
                     contact=f[f"{s}_contact"], first_kind=kind, first_travel=travel, draw_index=f[f"{s}_draw_index"],
                     uncertified_rays=f[f"{s}_uncertified_rays"], inexact_rays=f[f"{s}_inexact_rays"],
                     draws=int(f[f"{s}_draws"]), flagged_poses=f[f"{s}_flagged_poses"],
                     flagged_actions=f[f"{s}_flagged_actions"], flagged_index=f[f"{s}_flagged_index"], scene=scene)


def load_dataset(path: str | Path) -> Dataset:
    """Reads a file of `build_dataset` (module docstring) or a user's plain npz of X_train, y_train,
    X_test, y_test (checked by `datafile.check_learn_arrays`). Raises DatasetError (one line) for a
    missing, damaged or unreadable file or missing arrays."""
    try:
        arrays = read_npz(Path(path), "dataset")
    except ConfigError as e:
        raise DatasetError(str(e)) from None
    return dataset_from_arrays(arrays, Path(path))


def dataset_from_arrays(f: dict[str, np.ndarray], path: Path) -> Dataset:
    """`load_dataset` of a file's arrays already read (`datafile.read_npz`)."""
    try:
        if "format" not in f:
            data = check_learn_arrays(f, path)
            return Dataset(X_train=np.asarray(data.X_train), y_train=np.asarray(data.y_train),
                           X_test=np.asarray(data.X_test), y_test=np.asarray(data.y_test), path=path)
        fmt = str(f["format"])
        check(fmt == FORMAT, "dataset format", f"{FORMAT!r} (rebuild the dataset)", fmt)
        table = f["hist_table"]
        X = {s: decode_features(f[f"{s}_dist"], f[f"{s}_hist"], table) for s in SPLITS}
        y = {s: f[f"{s}_y"].astype(np.int32) for s in SPLITS}
        return Dataset(X_train=X["train"], y_train=y["train"], X_test=X["test"], y_test=y["test"],
                       train=_split(f, "train"), test=_split(f, "test"),
                       actions_deg=tuple(float(a) for a in f["actions_deg"]),
                       config=json.loads(str(f["config_json"])), config_hash=str(f["config_hash"]),
                       labeller=str(f["labeller"]), path=path)
    except KeyError as e:
        raise DatasetError(f"dataset {path} has no array {e} (damaged or of another version; rebuild it)") from None
    except ConfigError as e:
        raise DatasetError(str(e)) from None


# ----------------------------------------------------------------------------------------------
# Statistics

def _rate(num, den):
    return None if den == 0 else round(float(num) / float(den), 6)


def label_stats(ds: Dataset) -> dict:
    """JSON-ready label statistics.

    traversable_rate: per action over train and test poses together, and per split; per_kind: for each
    object kind (the kind of the first object the robot touched, "none" when it touched none) the
    episodes, how many were traversable, the rate overall and per action (None where no episode);
    {"available": False} when the dataset has no first_kind. flagged: per split the poses drawn, the
    poses rejected for a flagged action (resampled) and the flagged episodes; scanner: rays beyond the
    exact budget. Rates are fractions in [0, 1].
    """
    n_actions = ds.y_train.shape[0]
    actions = list(ds.actions_deg) if ds.actions_deg is not None else list(range(n_actions))
    y_all = np.concatenate([ds.y_train, ds.y_test], axis=1)
    out = {"actions_deg": actions,
           "poses": {"train": int(ds.y_train.shape[1]), "test": int(ds.y_test.shape[1])},
           "traversable_rate": [_rate(r.sum(), r.size) for r in y_all],
           "splits": {s: {"traversable_rate": [_rate(r.sum(), r.size) for r in y]}
                      for s, y in (("train", ds.y_train), ("test", ds.y_test))}}
    infos = {"train": ds.train, "test": ds.test}
    if ds.train is None or ds.train.first_kind is None:
        out["per_kind"] = {"available": False}
    else:
        kind = np.concatenate([ds.train.first_kind, ds.test.first_kind], axis=1)  # (A, n_all)
        kinds = {}
        for code, name in [(c, n) for c, n in enumerate(KIND_NAMES)] + [(-1, "none")]:
            hit = kind == code
            kinds[name] = {"episodes": int(hit.sum()), "traversable": int((y_all * hit).sum()),
                           "rate": _rate((y_all * hit).sum(), hit.sum()),
                           "rate_by_action": [_rate((y_all[a] * hit[a]).sum(), hit[a].sum()) for a in range(n_actions)]}
        out["per_kind"] = {"available": True, "kinds": kinds}
    if ds.train is None:
        out["flagged"] = None
        return out
    out["flagged"] = {s: {"draws": i.draws, "resampled_poses": i.resampled, "flagged_episodes": i.flagged_episodes,
                          "flagged_episode_rate": _rate(i.flagged_episodes, i.draws * n_actions)}
                      for s, i in infos.items()}
    out["flagged"]["total"] = {k: sum(out["flagged"][s][k] for s in SPLITS)
                               for k in ("draws", "resampled_poses", "flagged_episodes")}
    for s, i in infos.items():
        out["splits"][s]["contact_rate"] = [_rate(c.sum(), c.size) for c in i.contact]
        out["splits"][s]["mean_displacement"] = [round(float(d.mean()), 6) for d in i.displacement]
    out["scanner"] = {"inexact_rays": int(sum(i.inexact_rays.sum() for i in infos.values())),
                      "uncertified_rays": int(sum(i.uncertified_rays.sum() for i in infos.values()))}
    return out
