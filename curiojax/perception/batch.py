"""Batched perception: rooms -> robot poses -> scans -> features, under one `jit`.

`perceive` is the per-episode pure function; `make_perceive_batch` vmaps it over rooms x poses and
chunks the episodes with `lax.map(batch_size=...)` so that memory stays bounded for large batches.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from curiojax.infra.errors import check
from curiojax.perception.featurize import FeatureConfig, features
from curiojax.perception.scanner import ScannerConfig, add_noise, downscale, scan_raw
from curiojax.world.scene import RobotConfig, Scene, SceneConfig, place_robot, random_scene


@dataclasses.dataclass(frozen=True)
class PerceptionConfig:
    """Everything that shapes what the robot perceives."""

    scene: SceneConfig = SceneConfig()
    robot: RobotConfig = RobotConfig()
    scanner: ScannerConfig = ScannerConfig()
    features: FeatureConfig = FeatureConfig()


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Observations:
    """A batch of R rooms x P poses. scenes: Scene with leading axis R (all objects as drawn);
    poses (R, P, 3); present (R, P, N) bool: objects left in the room at that pose (those under the
    robot are cleared away, see `scene.place_robot`); features (R, P, F) float32;
    uncertified_rays, inexact_rays (R, P) int32 scanner diagnostics (inexact is 0 when all is exact)."""

    scenes: Scene
    poses: jax.Array
    present: jax.Array
    features: jax.Array
    uncertified_rays: jax.Array
    inexact_rays: jax.Array


def perceive(scene: Scene, key: jax.Array, config: PerceptionConfig = PerceptionConfig()):
    """One episode: places the robot in `scene`, scans and computes the features.

    Returns (pose (3,), scene at that pose, features (F,), ScanInfo).
    """
    k_pose, k_noise = jax.random.split(key)
    pose, here = place_robot(k_pose, scene, config.robot)
    ranges, info = scan_raw(here, pose, config.scanner)
    image = downscale(add_noise(k_noise, ranges, config.scanner), config.scanner.downscale)
    return pose, here, features(image, config.scanner, config.features), info


def make_perceive_batch(config: PerceptionConfig, rooms: int, poses_per_room: int, chunk: int = 64):
    """A jitted function key -> Observations for `rooms` random rooms x `poses_per_room` poses each.

    Episodes run `chunk` at a time (vmapped inside `lax.map`); peak memory grows with `chunk`, not
    with the batch. No Python loop over rooms, poses, rays or objects.
    """
    check(rooms >= 1, "rooms", "at least 1", rooms)
    check(poses_per_room >= 1, "poses_per_room", "at least 1", poses_per_room)
    check(chunk >= 1, "chunk", "at least 1", chunk)
    episodes = rooms * poses_per_room

    @jax.jit
    def run(key: jax.Array) -> Observations:
        k_rooms, k_eps = jax.random.split(key)
        scenes = jax.vmap(random_scene, in_axes=(0, None))(jax.random.split(k_rooms, rooms), config.scene)
        room_of = jnp.repeat(jnp.arange(rooms), poses_per_room)

        def one(args):
            room, k = args
            scene = jax.tree.map(lambda a: a[room], scenes)
            pose, here, feats, info = perceive(scene, k, config)
            return pose, here.valid, feats, info.uncertified_rays, info.inexact_rays

        out = jax.lax.map(one, (room_of, jax.random.split(k_eps, episodes)), batch_size=min(chunk, episodes))
        pose, present, feats, unc, inexact = (a.reshape(rooms, poses_per_room, *a.shape[1:]) for a in out)
        return Observations(scenes=scenes, poses=pose, present=present, features=feats,
                            uncertified_rays=unc, inexact_rays=inexact)

    return run
