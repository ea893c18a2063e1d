"""The jitted data step: a batch of poses -> scans -> features -> physics labels, `jax.vmap` over the
batch, on the device (`_batch_step`); on a CPU (engine "c") the step stops at the episodes and MuJoCo's
C `mj_step` labels them on the host's cores (`_label_on_host`). `fit_batch` picks the largest batch
whose step's buffers fit the machine; `histogram_table` maps the stored histogram counts back to the
feature values the device computes.
"""
from __future__ import annotations

import dataclasses
import functools
import sys

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from curiojax import physics as ph
from curiojax.data.config import AUTO_BATCH, DataConfig
from curiojax.infra import shard
from curiojax.infra.memory import memory_budget
from curiojax.perception.featurize import N_DIST
from curiojax.perception.batch import PerceptionConfig, perceive
from curiojax.world.scene import Scene, SceneConfig


DATA_SHARE = 0.75  # of memory.memory_budget() for the data step's buffers; the rest holds the rows built so far
EPISODE_CHUNK = 8  # poses whose episodes are set up side by side (`_batch_step`)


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
    poses over them (`curiojax.infra.shard`; the batch is padded to a multiple of their number inside the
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
    `memory.memory_budget()` (or `budget` bytes), else the largest batch that fits (they grow linearly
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
