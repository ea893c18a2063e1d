"""The controllers compared: the same random rooms, start poses and step keys for each, the numbers pooled.

Entry points: `random_rooms(key, R)` -> (scenes with a leading (R,) axis, poses (R, 3) (m, rad), keys
(R,)); `run_rooms(config, policy, classifiers, scenes, poses, keys)` -> numpy `Trajectory` with a leading
(R,) axis; `compare(config, controllers, scenes, poses, keys)` -> JSON-ready summary per controller (means
over rooms and pooled totals of `metrics`), `compare_table` its markdown. CONTROLLERS names the paper's four.

Design: one compiled, room-vmapped wander per (config, policy) (`_rooms_runner`, cached) serves every
controller of a policy and every chunk of rooms; each controller's trajectories are saved as soon as they
are done, so that an interrupted comparison resumes where it stopped.
"""
from __future__ import annotations

import dataclasses
import functools
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.control.classifiers import Classifiers
from curiojax.control.metrics import metrics
from curiojax.control.wander import Trajectory, WanderConfig, make_wander
from curiojax.infra.io import savez_atomic
from curiojax.infra.progress import advance
from curiojax.world import scene as sc
from curiojax.world.scene import RobotConfig, Scene

CONTROLLERS = ("curious", "no curiosity, 400", "always forward", "oracle")


def random_rooms(key: jax.Array, rooms: int, scene_config: sc.SceneConfig = sc.SceneConfig(),
                 robot: RobotConfig = RobotConfig()):
    """R random rooms with the robot placed (`scene.place_robot`) and a run key each: (scenes with a
    leading (R,) axis, poses (R, 3), keys (R,)). Room r uses fold_in(key, r) only, so room r is the same
    whatever R."""
    def one(r):
        k_room, k_pose, k_run = jax.random.split(jax.random.fold_in(key, r), 3)
        pose, scene = sc.place_robot(k_pose, sc.random_scene(k_room, scene_config), robot)
        return scene, pose, k_run
    return jax.jit(jax.vmap(one))(jnp.arange(rooms))


def run_rooms(config: WanderConfig, policy: str, classifiers: Classifiers | None, scenes: Scene, poses, keys,
              chunk: int | None = None, progress: bool = False) -> Trajectory:
    """The wander of `policy` in every room (leading axis R), `chunk` rooms at a time (None: all at once),
    as numpy Trajectory arrays with a leading (R,) axis. progress: see `make_wander`."""
    r = poses.shape[0]
    chunk = r if chunk is None else max(1, min(chunk, r))
    run = _rooms_runner(config, policy, chunk if config.physics.engine == "warp" else 1, progress)
    parts = []
    for s in range(0, r, chunk):
        idx = jnp.arange(s, min(s + chunk, r))
        if len(idx) < chunk:  # pad the last chunk so that it reuses the compiled batch size
            idx = jnp.concatenate([idx, jnp.full(chunk - len(idx), idx[-1])])
        part = run(classifiers, jax.tree.map(lambda a: a[idx], scenes), poses[idx], keys[idx])
        parts.append(jax.tree.map(lambda a: np.asarray(a)[:min(chunk, r - s)], part))
        if progress and chunk > r - s:   # the padding's copies ticked too
            jax.effects_barrier()
            advance("wander", -(chunk - (r - s)) * config.steps)
    return jax.tree.map(lambda *a: np.concatenate(a), *parts)


def _rooms_runner(config: WanderConfig, policy: str, rooms: int = 1, progress: bool = False):
    """One compiled, room-vmapped wander per (config, policy, rooms, progress): both learned controllers
    share one. rooms: the rooms run at once, needed by physics engine "warp" only (1 otherwise, one
    compile for all)."""
    return _runner(config, policy, rooms, progress)   # one cache key however the defaults are spelt


@functools.lru_cache(maxsize=8)
def _runner(config: WanderConfig, policy: str, rooms: int, progress: bool):
    return jax.jit(jax.vmap(make_wander(config, policy, rooms, progress), in_axes=(None, 0, 0, 0)))


def _stats(v) -> dict:
    v = np.asarray(v, np.float64)
    return {"mean": round(float(v.mean()), 4), "sd": round(float(v.std(ddof=1)) if v.size > 1 else 0.0, 4),
            "median": round(float(np.median(v)), 4), "per_room": [round(float(x), 4) for x in v]}


def compare(config: WanderConfig, controllers: dict, scenes: Scene, poses, keys, chunk: int | None = None,
            parts: str | Path | None = None, progress: bool = False) -> dict:
    """Runs each controller in the same rooms with the same keys; JSON-ready summary.

    controllers: name -> (policy, Classifiers or None). parts: a folder where each controller's trajectories
    are saved as soon as they are done (`<name>.npz`) and read back instead of rerun, so that an interrupted
    comparison resumes; the caller keys the folder by everything the trajectories depend on. Returns
    {name: {stalls_per_100, distance_per_action, stalls_against_objects_per_100, no_affordance_per_100,
    objects_pushed, ... : mean/sd/median over rooms and per room; pooled totals}}.
    """
    out = {}
    for name, (policy, clf) in controllers.items():
        part = Path(parts) / (re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_") + ".npz") if parts else None
        if part is not None and part.exists():
            with np.load(part) as z:
                traj = Trajectory(**{f.name: z[f.name] for f in dataclasses.fields(Trajectory)})
            resumed = True
            if progress:
                advance("wander", traj.action.size)   # (R, T): the steps this controller did before
        else:
            traj, resumed = run_rooms(config, policy, clf, scenes, poses, keys, chunk, progress), False
            if part is not None:
                savez_atomic(part, **{f.name: getattr(traj, f.name) for f in dataclasses.fields(traj)})
        m = jax.tree.map(np.asarray, jax.vmap(lambda t: metrics(t, config.n_actions))(
            jax.tree.map(jnp.asarray, traj)))
        steps = m.steps.astype(np.float64)
        per100 = lambda v: 100.0 * v / steps
        out[name] = {
            "policy": policy, "resumed": resumed,
            "stalls_per_100": _stats(m.stalls_per_100),
            "distance_per_action": _stats(m.distance_per_action),
            "stalls_against_objects_per_100": _stats(per100(m.stalls_against_objects)),
            "stalls_against_walls_per_100": _stats(per100(m.stalls_against_walls)),
            "no_affordance_per_100": _stats(per100(m.no_affordance)),
            "objects_pushed": _stats(m.objects_pushed),
            "pooled": {"steps": int(steps.sum()), "stalls": int(m.stalls.sum()),
                       "stalls_per_100": round(float(100 * m.stalls.sum() / steps.sum()), 3),
                       "distance_m": round(float(m.distance.sum()), 3),
                       "distance_per_action": round(float(m.distance.sum() / steps.sum()), 4),
                       "stalls_by_kind": dict(zip(sc.KIND_NAMES, m.stalls_by_kind.sum(0).tolist())),
                       "objects_pushed_by_kind": dict(zip(sc.KIND_NAMES, m.objects_pushed_by_kind.sum(0).tolist())),
                       "no_affordance": int(m.no_affordance.sum()), "stuck": int(m.stuck.sum()),
                       "flagged": int(m.flagged.sum()), "missed": int(m.missed.sum()),
                       "overflow": int(m.overflow.sum()),
                       "action_counts": dict(zip([f"{a:+g} deg" for a in config.physics.angles_deg]
                                                 + ["turn in place"], m.action_counts.sum(0).tolist()))}}
    return out


def compare_table(result: dict) -> str:
    """Markdown table of `compare`'s result: mean +- sd over rooms, then pooled."""
    rows = ["| controller | stalls / 100 actions | distance / action (m) | stalls on objects / 100 | "
            "nothing afforded / 100 | objects pushed | pooled stalls / 100 | pooled m / action | "
            "flagged (missed, overflow) |",
            "|---|---|---|---|---|---|---|---|---|"]
    pm = lambda s: f"{s['mean']:.2f} ± {s['sd']:.2f}"
    for name, r in result.items():
        p = r["pooled"]
        rows.append(f"| {name} | {pm(r['stalls_per_100'])} | {r['distance_per_action']['mean']:.3f} ± "
                    f"{r['distance_per_action']['sd']:.3f} | {pm(r['stalls_against_objects_per_100'])} | "
                    f"{pm(r['no_affordance_per_100'])} | {pm(r['objects_pushed'])} | {p['stalls_per_100']:.2f} | "
                    f"{p['distance_per_action']:.3f} | {p['flagged']} ({p['missed']}, {p['overflow']}) |")
    return "\n".join(rows) + "\n\n" + fig7_table(result)


def fig7_table(result: dict) -> str:
    """What the paper's Fig. 7 shows, as pooled counts per controller: the objects the robot drove
    through (spheres and lying cylinders pushed: distinct objects moved), and how often it ran into what
    it should avoid (stalls whose first contact was a box or an upright cylinder) or what it could have
    pushed (stalls on spheres or lying cylinders)."""
    rows = ["| controller | spheres pushed | lying cylinders pushed | stalls on boxes | stalls on upright "
            "cylinders | stalls on spheres, lying cylinders | boxes, upright cylinders pushed |",
            "|---|---|---|---|---|---|---|"]
    for name, r in result.items():
        stall, push = r["pooled"]["stalls_by_kind"], r["pooled"]["objects_pushed_by_kind"]
        rows.append(f"| {name} | {push['sphere']} | {push['lying cylinder']} | {stall['box']} | "
                    f"{stall['upright cylinder']} | {stall['sphere'] + stall['lying cylinder']} | "
                    f"{push['box'] + push['upright cylinder']} |")
    return "\n".join(rows) + "\n"
