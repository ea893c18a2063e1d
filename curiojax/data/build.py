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

The file: `curiojax.data.file`.
"""
from __future__ import annotations

import contextlib
import json
import sys
import time
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from curiojax import physics as ph
from curiojax.data.config import DataConfig, _versions, config_hash
from curiojax.data.file import DatasetError, FORMAT, SPLITS
from curiojax.data.step import _label_on_host, _label_row, fit_batch, histogram_table
from curiojax.infra import shard
from curiojax.infra.errors import check
from curiojax.infra.io import device_label, savez_atomic
from curiojax.infra.progress import task as progress_task
from curiojax.perception.featurize import N_DIST
from curiojax.world.scene import Scene, WALL_TOLERANCE, random_scene, through_walls

MAX_DRAW_FACTOR = 2  # at most this many times the requested poses are drawn per split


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
    every visible device; `curiojax.infra.shard`).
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
