"""`curiojax wander`: the curious controller in a random room (trajectory.png, wander.gif, metrics.json,
trajectory.npz), or with --compare four controllers over several rooms (compare.md, compare.json,
compare.png); the classifiers are trained first unless --classifiers names saved ones."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from curiojax import control as ctl, physics as ph
from curiojax.data import build as D
from curiojax.data.config import DataConfig
from curiojax.data.file import load_dataset
from curiojax.experiment import plots
from curiojax.infra.errors import ConfigError, check
from curiojax.infra.io import check_folder_destination, device_label, save_figure, savez_atomic, write_text_atomic
from curiojax.infra.progress import task


def _world(args) -> dict:
    """The [data] keys of the rooms: --world's, or --objects and --room-size."""
    if not args.world:
        return {"objects": args.objects, "room_size": args.room_size}
    from curiojax.experiment import config as cf
    keep = ("objects", "density", "room_size", "wall_margin", "turn_clearance", "rolling_mass", "blocking_mass",
            "physics")
    world = {k: v for k, v in cf.load(args.world).data_kwargs.items() if k in keep}
    if world.get("density") is not None:   # density sets the objects; the default count is not the world's
        world.pop("objects", None)
    return world


def _dataset_for(args, world: dict, progress=True):
    """The training data: --dataset FILE, or a small dataset of the world built with curiojax.data (cached)."""
    if args.dataset:
        return load_dataset(args.dataset)
    cfg = DataConfig(train_poses=args.train_poses, test_poses=1, seed=args.seed, batch=min(64, args.train_poses),
                       **(world if args.world else {}))
    return load_dataset(D.build_dataset(cfg, args.cache, progress=progress))


def _check_classifiers(clf: ctl.Classifiers, info: dict, config: ctl.WanderConfig, where: str) -> None:
    check(clf.n_actions == config.n_actions, where, f"{config.n_actions} classifiers (one per action)", clf.n_actions)
    f = config.n_features
    check(info.get("n_features", -1) in (-1, f) and int(np.max(np.asarray(clf.index))) < f, where,
           f"classifiers on the {f} features of this scanner", info.get("n_features"))


def main(args) -> int:
    out = check_folder_destination(args.out, "--out")
    check(args.steps >= 1, "--steps", "an integer >= 1", args.steps)
    check(args.rooms >= 1, "--rooms", "an integer >= 1", args.rooms)
    check(args.train_poses >= 60, "--train-poses", "an integer >= 60 (n_bootstrap is 50)", args.train_poses)
    if args.compare and args.classifiers:
        raise ConfigError("--compare trains both learned controllers from --dataset (or a small built one); "
                          "leave out --classifiers")
    slots = tuple(args.slots) if args.slots else ph.PhysicsConfig().slots
    check(all(0 <= n <= 64 for n in slots) and sum(slots) >= 1, "--slots",
           "3 integers in [0, 64] (boxes, spheres, cylinders), at least 1 in all", list(slots))
    world = _world(args)
    room = DataConfig(**world)     # the world's rooms, robot and physics, validated as [data] is
    # Warp's contact buffer: the default 64 per world for the default 14 simulated objects, scaled with them
    physics = dataclasses.replace(room.physics, engine=args.engine, slots=slots,
                                  warp_contacts=64 * math.ceil(sum(slots) / 14))
    config = ctl.WanderConfig(steps=args.steps, physics=physics, perception=room.perception)
    objects, room_size = room.objects, room.room_size
    ph.resolve_engine(args.engine, "--engine", '"mjx"')   # refuses "warp" without warp-lang
    scene_cfg = room.perception.scene
    log = lambda msg: print(f"wander: {msg}", file=sys.stderr, flush=True)
    key = jax.random.PRNGKey(args.seed)
    k_train, k_rooms = jax.random.split(key)
    t0 = time.perf_counter()
    if args.classifiers:
        curious, info = ctl.load_classifiers(args.classifiers)
        _check_classifiers(curious, info, config, f"--classifiers {args.classifiers}")
        data_note = f"loaded from {args.classifiers}"
    else:
        ds = _dataset_for(args, world)
        check(ds.X_train.shape[1] == config.n_features, "dataset features", f"{config.n_features} per pose",
               ds.X_train.shape[1])
        data_note = f"trained on {ds.path} ({ds.X_train.shape[0]} training poses)"
        log(f"training the curious classifiers (tau 0.5, n_bootstrap 50) on {ds.X_train.shape[0]} poses")
        curious, info = ctl.train_classifiers(ds, k_train, 50, 0.5, scaling=args.scaling)
        ctl.save_classifiers(curious, out / "classifiers" / "curious", info, config.n_features)
        if args.compare:
            log("training the no-curiosity classifiers (tau inf, 400 interactions)")
            plain, plain_info = ctl.train_classifiers(ds, k_train, 50, math.inf, budget=400, scaling=args.scaling)
            ctl.save_classifiers(plain, out / "classifiers" / "no_curiosity_400", plain_info, config.n_features)
    t_train = time.perf_counter() - t0
    meta = {"steps": args.steps, "seed": args.seed, "objects": objects, "room_size": room_size, "world": world,
            "engine": args.engine, "slots": list(slots), "scaling": args.scaling,
            "classifiers": data_note, "training": info, "device": device_label(),
            "train_s": round(t_train, 1)}
    if args.compare:
        meta["baseline_training"] = plain_info
        scenes, poses, keys = ctl.random_rooms(k_rooms, args.rooms, scene_cfg, physics.robot)
        ctrl = {"curious": ("classifier", curious), "no curiosity, 400": ("classifier", plain),
                "always forward": ("forward", None), "oracle": ("oracle", None)}
        t1 = time.perf_counter()
        # The trajectories depend on the rooms (count, seed, objects, size), the wander's configuration (steps,
        # physics, re-simulation), the classifiers and the loop's version, nothing else.
        h = hashlib.sha256(json.dumps([ctl.WANDER_VERSION, args.rooms, args.seed, objects, room_size,
                                       repr(config)]).encode())
        for leaf in jax.tree.leaves((curious, plain)):
            h.update(np.ascontiguousarray(leaf).tobytes())
        with task("wander", len(ctrl) * args.rooms * args.steps, unit="step", interval=30.0):
            result = ctl.compare(config, ctrl, scenes, poses, keys, args.chunk, parts=out / "parts" / h.hexdigest()[:16],
                                 progress=True)
        meta["run_s"] = round(time.perf_counter() - t1, 1)
        note = (f"\n{args.rooms} random rooms ({objects} objects, {room_size:g} m), {args.steps} actions "
                f"each, seed {args.seed}; the same rooms, start poses and step keys for every controller. Curious: "
                f"tau 0.5, n_bootstrap 50, {np.mean(info['interactions']):.0f} interactions on average over the "
                f"actions; no curiosity: tau inf, 400 interactions (reached for "
                f"{sum(plain_info['budget_reached'])} of {len(plain_info['budget_reached'])} actions; a pool of "
                f"{plain_info['pool']} poses). Classifiers {data_note}. Mean ± sd over rooms; pooled: totals over "
                f"rooms. Stalls: an executed action that moved the robot less than 70% of the free drive.\n")
        write_text_atomic(out / "compare.md", "# Wander comparison\n\n" + ctl.compare_table(result) + note)
        write_text_atomic(out / "compare.json", json.dumps({"meta": meta, "controllers": result}, indent=1))
        save_figure(plots.compare_figure(result), out / "compare.png")
        print(ctl.compare_table(result))
        print(out)
        return 0
    scenes, poses, keys = ctl.random_rooms(k_rooms, 1, scene_cfg, physics.robot)
    scene, pose, k_run = jax.tree.map(lambda a: a[0], (scenes, poses, keys))
    t1 = time.perf_counter()
    with task("wander", args.steps, unit="step", interval=30.0):
        traj = jax.tree.map(np.asarray, ctl.make_wander(config, "classifier", progress=True)(curious, scene, pose, k_run))
    meta["run_s"] = round(time.perf_counter() - t1, 1)
    m = ctl.metrics_json(ctl.metrics(jax.tree.map(jnp.asarray, traj), config.n_actions), config.physics.angles_deg)
    write_text_atomic(out / "metrics.json", json.dumps({**m, "meta": meta}, indent=1))
    savez_atomic(out / "trajectory.npz", **{f.name: getattr(traj, f.name) for f in dataclasses.fields(traj)})
    save_figure(plots.trajectory_figure(scene, traj), out / "trajectory.png")
    plots.write_wander_gif(out / "wander.gif", scene, traj, config.physics.angles_deg)
    print(json.dumps(m))
    print(out)
    return 0
