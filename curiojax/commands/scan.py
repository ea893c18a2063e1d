"""`curiojax scan`: a picture of a random or JSON room and its scan, and/or the raw scan as npz."""
from __future__ import annotations

import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.experiment import plots
from curiojax.infra.errors import ConfigError, check
from curiojax.infra.io import check_file_destination, save_figure, savez_atomic
from curiojax.perception.featurize import FeatureConfig, features
from curiojax.perception.scanner import (ScannerConfig, add_noise, downscale, grid_world_directions, scan_raw,
                                         sensor_origin)
from curiojax.world import scene as sc, scene_json


def main(args) -> int:
    base = ScannerConfig()
    scanner = base if args.noise is None else dataclasses.replace(base, noise=args.noise)
    feature_cfg = FeatureConfig()
    check(0 <= args.channel < feature_cfg.channels, "--channel", f"in [0, {feature_cfg.channels - 1}]", args.channel)
    if not (args.out or args.save):
        raise ConfigError("--out FILE.png or --save FILE.npz must be given")
    for field, path in (("--out", args.out), ("--save", args.save)):
        if path:
            check_file_destination(path, field)
    key = jax.random.PRNGKey(args.seed)
    k_room, k_pose, k_noise = jax.random.split(key, 3)
    if args.scene:
        if args.pose is None:
            raise ConfigError("--pose X Y YAW must be given with --scene")
        scene = scene_json.load_scene(args.scene)
        through = scene_json.through_walls_phrase(scene)
        if through:  # the scanner draws such scenes as they are (its tests use them); physics refuses them
            print(f"curiojax scan: warning: {through}; scanned as given", file=sys.stderr)
        if not scene_json.check_pose(scene, args.pose, allow_overlap=args.allow_overlap):
            print("curiojax scan: warning: the robot's footprint at this pose overlaps an object or a wall",
                  file=sys.stderr)
        pose = jnp.asarray(args.pose, jnp.float32)
    else:
        if args.pose is not None:
            raise ConfigError("--pose needs --scene (a random room draws its own pose)")
        scene = sc.random_scene(k_room, sc.SceneConfig(room_size=args.room_size, n_objects=args.objects))
        pose, scene = sc.place_robot(k_pose, scene)
    ranges, info = jax.jit(scan_raw, static_argnums=2)(scene, pose, scanner)
    ranges = add_noise(k_noise, ranges, scanner)
    if args.save:
        dirs = np.asarray(grid_world_directions(pose, scanner.height, scanner.width, scanner), np.float32)
        origin = np.asarray(sensor_origin(pose, scanner), np.float32)
        savez_atomic(args.save, ranges=np.asarray(ranges, np.float32),
                     origins=np.broadcast_to(origin, dirs.shape).copy(), dirs=dirs,
                     max_range=np.float32(scanner.max_range))
        print(f"saved {args.save}: ranges {tuple(ranges.shape)}, exact rays: {int(info.inexact_rays) == 0}")
    if args.out:
        image = downscale(ranges, scanner.downscale)
        feats = np.asarray(features(image, scanner, feature_cfg))
        save_figure(plots.scan_figure(scene, pose, np.asarray(image), feats, args.channel, scanner, feature_cfg),
                    args.out)
        print(f"wrote {args.out}")
    return 0
