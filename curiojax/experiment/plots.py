"""Every matplotlib figure of curiojax: a room from above, a scan, simulated paths, a wander run and the
controllers' comparison, and the sweep report's box and curve panels.

Drawing only: every number comes from the functional API, and every function returns a figure (save it
with `curiojax.infra.io.save_figure`) or writes one file atomically. Figures are bare `matplotlib.figure.Figure`
objects on the Agg canvas, so no pyplot state or GUI backend is touched.
"""
from __future__ import annotations

import dataclasses
import math
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.infra.io import write_bytes_atomic
from curiojax.perception.featurize import FeatureConfig
from curiojax.perception.scanner import ScannerConfig, sensor_origin
from curiojax.world import scene as sc

KIND_COLOURS = ("tab:red", "tab:green", "tab:orange", "tab:blue")


def _figure(*args, **subplots):
    """A bare Agg figure and its axes: `_figure(figsize, rows, cols, **subplots_kwargs)`."""
    from matplotlib.figure import Figure
    figsize, *shape = args
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*shape, **subplots)


# ----------------------------------------------------------------------------------------------
# Rooms and scans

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
        wedge = ax.add_patch(mp.Wedge(origin[:2], fov_radius, a0, a0 + scanner.fov_deg, color="gold", alpha=0.25,
                                         zorder=0))   # under the objects: their colours stay true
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
    """The top view, the range image (H, W) in m and feature `channel` of feats (F,) on the grid."""
    fig, axes = _figure((16, 5.2), 1, 3, gridspec_kw={"width_ratios": [1, 1.1, 1.1]})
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


# ----------------------------------------------------------------------------------------------
# Physics

def paths_figure(scene: sc.Scene, pose, eps, out, trace, angles_deg):
    """The simulated actions from one pose: the robot's path per action (green traversable, red blocked,
    grey flagged) and the pushed objects' paths (dotted). eps: `physics.Episode` (A, ...); out: its
    `Outcome` (numpy); trace: its `physics.Trace` (robot_xy (A, T, 2), object_xy (A, T, K, 2), m)."""
    robot_xy, obj_xy = np.asarray(trace.robot_xy), np.asarray(trace.object_xy)
    fig, ax = _figure((6.5, 6.5), 1, 1)
    draw_room(ax, scene, pose)
    active = np.asarray(eps.active)
    for i, angle in enumerate(angles_deg):
        colour = "tab:green" if out.traversable[i] else ("tab:gray" if out.flagged[i] else "tab:red")
        ax.plot(robot_xy[i, :, 0], robot_xy[i, :, 1], color=colour, lw=1.5)
        ax.annotate(f"{angle:+.0f}", robot_xy[i, -1], fontsize=7, color=colour)
        for k in np.flatnonzero(active[i] & (out.object_travel[i] > 0.01)):
            ax.plot(obj_xy[i, :, k, 0], obj_xy[i, :, k, 1], color="k", lw=1, ls=":")
    ax.set_title("simulated actions: green traversable, red blocked, grey flagged; dotted: pushed objects",
                 fontsize=8)
    return fig


# ----------------------------------------------------------------------------------------------
# Wandering

def _draw_state(ax, scene: sc.Scene, traj, t: int, title: str) -> None:
    s = dataclasses.replace(scene, xy=jnp.asarray(traj.object_xy[t]), yaw=jnp.asarray(traj.object_yaw[t]))
    draw_room(ax, s, np.asarray(traj.poses[t]), fov_radius=0.6)
    path = np.asarray(traj.poses[:t + 1, :2])
    ax.plot(path[:, 0], path[:, 1], color="k", lw=1.2)
    moved = np.linalg.norm(traj.object_xy[t] - traj.object_xy[0], axis=-1) > 0.05
    for i in np.flatnonzero(moved & np.asarray(traj.valid)):
        a, b = traj.object_xy[0, i], traj.object_xy[t, i]
        ax.annotate("", b, a, arrowprops=dict(arrowstyle="->", color="purple", lw=1.2))
        ax.plot(*a, marker="o", mfc="none", mec="purple", ms=5)
    steps = np.arange(t)
    stall = steps[np.asarray(traj.stalled[:t])]
    if stall.size:
        ax.plot(traj.poses[stall + 1, 0], traj.poses[stall + 1, 1], "x", color="red", ms=7, mew=2, label="stall")
    none = steps[np.asarray(traj.no_affordance[:t])]
    if none.size:
        ax.plot(traj.poses[none, 0], traj.poses[none, 1], "s", mfc="none", mec="blue", ms=6)
    ax.set_title(title, fontsize=8)


def trajectory_figure(scene: sc.Scene, traj):
    """Top view of the room at the end of one run (`control.Trajectory`, numpy): objects coloured by kind,
    the robot's path (black), stalls (red x), nothing-afforded turns (blue squares), objects' moves from
    their start (purple arrows)."""
    fig, ax = _figure((6.5, 6.5), 1, 1)
    t = len(traj.action)
    _draw_state(ax, scene, traj, t, f"{t} steps: path (black), stalls (red x), nothing afforded (blue square), "
                                    "pushed objects (purple: start -> end)")
    return fig


def write_wander_gif(path: str | Path, scene: sc.Scene, traj, angles_deg, fps: int = 4) -> None:
    """Animated GIF of a run, one frame per step (matplotlib's PillowWriter), written atomically."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    fig, ax = _figure((5, 5), 1, 1)
    names = [f"{a:+g} deg" for a in angles_deg]

    def frame(t):
        ax.clear()
        last = "" if t == 0 else (" action " + ("turn in place" if traj.action[t - 1] < 0 else names[traj.action[t - 1]])
                                  + (" STALL" if traj.stalled[t - 1] else ""))
        _draw_state(ax, scene, traj, t, f"step {t}{last}")

    anim = FuncAnimation(fig, frame, frames=len(traj.action) + 1)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d) / "run.gif"
        anim.save(tmp, writer=PillowWriter(fps=fps), dpi=70)
        write_bytes_atomic(path, tmp.read_bytes())


def compare_figure(result: dict):
    """Two panels of `control.compare`'s result: stalls per 100 actions and distance per action, one box
    (over rooms) per controller."""
    names = list(result)
    fig, axes = _figure((11, 4.2), 1, 2)
    for ax, key, label in ((axes[0], "stalls_per_100", "stalls per 100 actions"),
                           (axes[1], "distance_per_action", "distance per action (m)")):
        data = [result[n][key]["per_room"] for n in names]
        ax.boxplot(data, showmeans=True)
        for i, d in enumerate(data):
            ax.scatter(np.full(len(d), i + 1) + np.linspace(-0.12, 0.12, len(d)), d, s=8, color="k", alpha=0.5)
        ax.set_xticks(range(1, len(names) + 1), names, fontsize=8)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    n_rooms = len(result[names[0]]["stalls_per_100"]["per_room"])
    fig.suptitle(f"wandering a cluttered room: {n_rooms} rooms, the same rooms and seeds for every controller",
                 fontsize=9)
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------------------------
# Sweep reports. `table` is a `report.Table`: cells, actions, at (checkpoints or interactions) and
# acc (C, A, O, Q) scores of the metric metric_name.

def _grid(n: int, width: float, height: float):
    """A figure of n panels (sharing y), 4 to a row; (fig, the n axes, columns)."""
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = _figure((width * cols, height * rows), rows, cols, squeeze=False, sharey=True)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    return fig, axes.ravel()[:n], cols


def _panels(n_actions: int):
    """One panel per action, after a pooled one when there are several."""
    fig, axes, _ = _grid(n_actions + 1 if n_actions > 1 else 1, 4.2, 3.4)
    return fig, axes


def _panel_data(table, x: np.ndarray):
    """[(title, (C, O, Q) values)]: pooled first (when several actions), then each action."""
    if len(table.actions) == 1:
        return [(f"action {table.actions[0]}", x[:, 0])]
    return ([("all actions (mean)", x.mean(axis=1))]
            + [(f"action {a}", x[:, i]) for i, a in enumerate(table.actions)])


def box_figure(table, title: str, groups: list[tuple[str, tuple]], xlabel: str):
    """One group per (label, cell), one box per checkpoint in the group, each box over the orderings."""
    from matplotlib import colormaps
    from matplotlib.patches import Rectangle
    ci = {c: i for i, c in enumerate(table.cells)}
    q = len(table.at)
    colours = colormaps["viridis"](np.linspace(0.15, 0.85, q))
    fig, axes = _panels(len(table.actions))
    width = 0.8 / q
    for ax, (name, x) in zip(axes, _panel_data(table, table.acc)):
        for j in range(q):
            pos = np.arange(len(groups)) + (j - (q - 1) / 2) * width
            b = ax.boxplot([x[ci[c], :, j] for _, c in groups], positions=pos, widths=width * 0.9,
                           patch_artist=True, manage_ticks=False, medianprops=dict(color="k"))
            for patch in b["boxes"]:
                patch.set_facecolor(colours[j])
        ax.set_xticks(np.arange(len(groups)), [g for g, _ in groups], fontsize=8)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel(f"test {table.metric_name}")
    handles = [Rectangle((0, 0), 1, 1, color=colours[j]) for j in range(q)]
    fig.legend(handles, [f"{c}th interaction" for c in table.at], loc="upper right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 0.9, 0.95))
    return fig


def curve_figure(table, labels: list[str]):
    """Median and interquartile band over the orderings against interactions, one line per cell
    (labels: one per table.cells)."""
    from matplotlib import colormaps
    colours = colormaps["tab20"](np.linspace(0, 1, max(len(table.cells), 2)))
    fig, axes = _panels(len(table.actions))
    for ax, (name, x) in zip(axes, _panel_data(table, table.acc)):
        for i, label in enumerate(labels):
            lo, med, hi = np.percentile(x[i], [25, 50, 75], axis=0)
            ax.plot(table.at, med, color=colours[i], lw=1.2, label=label)
            ax.fill_between(table.at, lo, hi, color=colours[i], alpha=0.15, lw=0)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("interactions", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"test {table.metric_name}")
    h, lab = axes[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="center right", fontsize=7)
    fig.suptitle("Learning curves: median and interquartile range over the orderings")
    fig.tight_layout(rect=(0, 0, 0.82, 0.95))
    return fig


# ----------------------------------------------------------------------------------------------
# The learnability audit

def ladder_figure(entry: dict, title: str):
    """One action's ladder (`audit.run_audit`'s entry): accuracy and balanced accuracy of each rung on
    the test room, the majority rate as a line."""
    rungs = list(entry["rungs"])
    acc = [entry["rungs"][r]["accuracy"] for r in rungs]
    bal = [entry["rungs"][r]["balanced_accuracy"] for r in rungs]
    fig, ax = _figure((5.5, 3.4), 1, 1)
    x = np.arange(len(rungs))
    ax.bar(x - 0.2, acc, 0.4, label="accuracy", color="tab:blue")
    ax.bar(x + 0.2, bal, 0.4, label="balanced accuracy", color="tab:orange")
    ax.axhline(entry["rungs"]["majority"]["accuracy"], color="k", lw=0.8, ls=":", label="majority rate")
    ax.set_xticks(x, rungs)
    ax.set_ylim(0, 1)
    ax.set_ylabel("test room")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    rate = entry["traversable_rate"]["test"]
    ax.set_title(f"{title}: {100 * rate:.0f}% traversable", fontsize=9)
    fig.tight_layout()
    return fig


def worlds_figure(audits: dict[str, dict], metric: str = "balanced_accuracy"):
    """Several worlds' ladders side by side (audits: name -> `audit.run_audit` result): one panel per
    action, the rungs' test `metric` per world, each world's traversable rate in its legend label."""
    names = list(audits)
    n_actions = len(audits[names[0]]["actions"])
    rungs = [r for r in audits[names[0]]["actions"][0]["rungs"]]
    fig, axes, cols = _grid(n_actions, 3.4, 3.0)
    width = 0.8 / len(names)
    colours = ["tab:grey", "tab:green", "tab:blue", "tab:orange"]
    for a, ax in enumerate(axes):
        for w, name in enumerate(names):
            e = audits[name]["actions"][a]
            vals = [e["rungs"][r][metric] if r in e["rungs"] else np.nan for r in rungs]
            ax.bar(np.arange(len(rungs)) + (w - (len(names) - 1) / 2) * width, vals, width,
                   color=colours[w % len(colours)],
                   label=f"{name} ({100 * e['traversable_rate']['test']:.0f}% traversable)")
        angle = audits[names[0]]["actions"][a].get("angle_deg")
        ax.set_title(f"action {a}" + ("" if angle is None else f" ({angle:+g}°)"), fontsize=9)
        ax.set_xticks(np.arange(len(rungs)), rungs, fontsize=7, rotation=30)
        ax.set_ylim(0, 1)
        ax.grid(axis="y", alpha=0.3)
    for ax in axes[::cols]:
        ax.set_ylabel(f"test {metric.replace('_', ' ')}")
    axes[0].legend(fontsize=6, loc="lower left")
    fig.tight_layout()
    return fig
