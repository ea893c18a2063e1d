"""Pictures: a room from above with the robot and its field of view, beside its range image and one
feature channel. Drawing only; every number comes from the functional API."""
from __future__ import annotations

import dataclasses
import io
import math

import jax
import jax.numpy as jnp
import numpy as np

from curiojax import scene as sc
from curiojax.featurize import FeatureConfig, features
from curiojax.io import savez_atomic, write_bytes_atomic
from curiojax.scanner import ScannerConfig, add_noise, downscale, grid_world_directions, scan_raw, sensor_origin

KIND_COLOURS = ("tab:red", "tab:green", "tab:orange", "tab:blue")


def draw_room(ax, scene: sc.Scene, pose=None, robot: sc.RobotConfig = sc.RobotConfig(), fov_radius: float = 1.5,
              scanner: ScannerConfig = ScannerConfig()) -> None:
    """Top view of one scene (objects coloured by kind) and, if given, the robot and its field of view."""
    import matplotlib.patches as mp
    s = jax.tree.map(np.asarray, scene)
    half = float(s.room_size) / 2
    room_patch = ax.add_patch(mp.Rectangle((-half, -half), 2 * half, 2 * half, fill=False, lw=2, color="k"))
    yaw_f, hx, hy, rho = (np.asarray(a) for a in sc.footprint(scene))
    for i in np.flatnonzero(s.valid):
        colour = KIND_COLOURS[int(s.kind[i])]
        if rho[i] > 0:
            ax.add_patch(mp.Circle(s.xy[i], rho[i], color=colour, alpha=0.8))
        else:
            ax.add_patch(_rect(s.xy[i], hx[i], hy[i], yaw_f[i], colour, mp))
    if pose is not None:
        pose = np.asarray(pose)
        ax.add_patch(_rect(pose[:2], robot.length / 2, robot.width / 2, pose[2], "0.3", mp))
        origin = np.asarray(sensor_origin(jnp.asarray(pose), scanner))
        a0 = math.degrees(pose[2]) - scanner.fov_deg / 2
        wedge = ax.add_patch(mp.Wedge(origin[:2], fov_radius, a0, a0 + scanner.fov_deg, color="gold", alpha=0.25))
        wedge.set_clip_path(room_patch)
        ax.arrow(pose[0], pose[1], 0.3 * math.cos(pose[2]), 0.3 * math.sin(pose[2]), width=0.02, color="k")
    handles = [mp.Patch(color=c, label=n) for c, n in zip(KIND_COLOURS, sc.KIND_NAMES)]
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.8)
    ax.set_xlim(-half - 0.1, half + 0.1)
    ax.set_ylim(-half - 0.1, half + 0.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _rect(xy, hx, hy, yaw, colour, mp):
    c, s = math.cos(yaw), math.sin(yaw)
    corner = np.asarray(xy) - np.array([c * hx - s * hy, s * hx + c * hy])
    return mp.Rectangle(corner, 2 * hx, 2 * hy, angle=math.degrees(yaw), color=colour, alpha=0.8)


def scan_figure(scene: sc.Scene, pose, image: np.ndarray, feats: np.ndarray, channel: int,
                scanner: ScannerConfig, feature_cfg: FeatureConfig):
    """Figure with the top view, the range image and feature `channel` on the grid."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.2), gridspec_kw={"width_ratios": [1, 1.1, 1.1]})
    draw_room(axes[0], scene, pose, scanner=scanner)
    axes[0].set_title("room from above")
    extent = (scanner.fov_deg / 2, -scanner.fov_deg / 2, scanner.el_min_deg, scanner.el_max_deg)
    # Scale colours to the hits: the few no-hit rays at max_range would otherwise wash out the image.
    hits = image[image < scanner.max_range - 1e-3]
    vmax = float(np.percentile(hits, 99.5)) if hits.size else scanner.max_range
    im = axes[1].imshow(image, cmap="viridis", extent=extent, aspect="auto", vmax=vmax)
    axes[1].set_title(f"range image {image.shape[0]}x{image.shape[1]} (m; no hit = {scanner.max_range:g} m)")
    axes[1].set_xlabel("azimuth (deg, left +)")
    axes[1].set_ylabel("elevation (deg)")
    fig.colorbar(im, ax=axes[1])
    rows, cols = image.shape[0] // feature_cfg.grid, image.shape[1] // feature_cfg.grid
    grid = feats.reshape(rows, cols, feature_cfg.channels)[..., channel]
    im = axes[2].imshow(grid, cmap="magma", extent=extent, aspect="auto")
    axes[2].set_title(f"feature channel {channel} ({_channel_name(channel, feature_cfg)}) on the {rows}x{cols} grid")
    axes[2].set_xlabel("azimuth (deg, left +)")
    fig.colorbar(im, ax=axes[2])
    fig.tight_layout()
    return fig


def _channel_name(c: int, cfg: FeatureConfig) -> str:
    if c < 3:
        return ("min range", "max range", "mean range")[c]
    if c < 3 + cfg.phi_bins:
        return f"phi bin {c - 3}"
    return f"theta bin {c - 3 - cfg.phi_bins}"


def scan_command(args) -> int:
    """`curiojax scan`: a picture of a random or JSON room, and/or the raw scan saved as npz."""
    base = ScannerConfig()
    scanner = base if args.noise is None else dataclasses.replace(base, noise=args.noise)
    feature_cfg = FeatureConfig()
    sc._check(0 <= args.channel < feature_cfg.channels, "--channel", f"in [0, {feature_cfg.channels - 1}]", args.channel)
    if not (args.out or args.save):
        raise sc.ConfigError("--out FILE.png or --save FILE.npz must be given")
    key = jax.random.PRNGKey(args.seed)
    k_room, k_pose, k_noise = jax.random.split(key, 3)
    if args.scene:
        if args.pose is None:
            raise sc.ConfigError("--pose X Y YAW must be given with --scene")
        scene = sc.load_scene(args.scene)
        pose = jnp.asarray(args.pose, jnp.float32)
        if not bool(sc.footprint_clear(scene, pose, dataclasses.replace(sc.RobotConfig(), clearance=0.0))):
            print("curiojax scan: warning: the robot's footprint at this pose overlaps an object or a wall")
    else:
        if args.pose is not None:
            raise sc.ConfigError("--pose needs --scene (a random room draws its own pose)")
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
        fig = scan_figure(scene, pose, np.asarray(image), feats, args.channel, scanner, feature_cfg)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        write_bytes_atomic(args.out, buf.getvalue())
        print(f"wrote {args.out}")
    return 0
