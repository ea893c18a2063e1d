"""`curiojax bench physics`: episodes/s and env-steps/s of the MJX labeller (`make_simulator`, K objects,
one (room, pose, action) per episode) at several batch sizes, for each MJX implementation asked for
(`--engine mjx warp`: the same episodes, side by side, with the ratio and the label agreement to the first),
the compile time, where a step's time goes (MJX-JAX: collision alone against the whole step; MuJoCo
Warp, on a GPU: each stage of its step, `warp_step_breakdown`), and the label statistics of the batch:
traversable rate per action, per kind of the object the robot touched first, and the share of flagged
episodes. Each row also says whether a repeat call on the same episodes gave bitwise the same outcome.
Writes results/bench/physics-<tag>.json (tag: cpu or gpu unless given)."""
from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from curiojax import physics as ph
from curiojax.infra.io import device_info, write_text_atomic
from curiojax.world import scene as sc


def random_rooms(n: int, config: ph.PhysicsConfig, seed: int = 0):
    """Enough random 100-object 3 x 3 m rooms for n episodes (one pose each, every action): (scenes with a
    leading room axis, poses (R, 3)). The room count fixes the keys, so n must be the same to get the same
    rooms."""
    keys = jax.random.split(jax.random.PRNGKey(seed), -(-n // len(config.angles_deg)))
    scenes = jax.jit(jax.vmap(sc.random_scene))(keys)
    poses, scenes = jax.jit(jax.vmap(sc.place_robot))(jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys), scenes)
    return scenes, poses


def room_episodes(scenes, poses, n: int, config: ph.PhysicsConfig) -> ph.Episode:
    """The first n episodes of `random_rooms`' rooms, actions cycling through config.angles_deg."""
    angles = jnp.deg2rad(jnp.asarray(config.angles_deg, jnp.float32))
    per_action = lambda scene, pose: jax.vmap(ph.make_episode, in_axes=(None, None, 0, None))(scene, pose, angles, config)
    eps = jax.jit(jax.vmap(per_action))(scenes, poses)
    return jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:])[:n], eps)


def episodes(n: int, config: ph.PhysicsConfig, seed: int = 0) -> ph.Episode:
    """n episodes: random 100-object 3 x 3 m rooms and poses, actions cycling through config.angles_deg."""
    return room_episodes(*random_rooms(n, config, seed), n, config)


def _timed(fn, arg, repeats):
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = jax.block_until_ready(fn(arg))
    return (time.perf_counter() - t0) / repeats, out


def _same(a, b) -> bool:
    """Whether two outcomes of the same episodes are bitwise identical."""
    return all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def label_stats(out: ph.Outcome, config: ph.PhysicsConfig) -> dict:
    """Traversable rate per action and per kind of the first object the robot touched, flagged share."""
    o = jax.tree.map(np.asarray, out)
    _, dropped = ph.drop_flagged(out)
    action = np.arange(len(o.flagged)) % len(config.angles_deg)
    ok = ~o.flagged
    per_action = {f"{a:+.0f}": float(o.traversable[(action == i) & ok].mean()) for i, a in enumerate(config.angles_deg)}
    per_kind = {}
    for k, name in [(-1, "none")] + list(enumerate(sc.KIND_NAMES)):
        m = ok & (o.first_kind == k)
        per_kind[name] = {"episodes": int(m.sum()), "traversable": float(o.traversable[m].mean()) if m.any() else None}
    return {"episodes": int(len(o.flagged)), "flagged_dropped": dropped, "flagged_share": float(o.flagged.mean()),
            "traversable_rate": float(o.traversable[ok].mean()), "contact_rate": float(o.contact[ok].mean()),
            "per_action": per_action, "per_first_touched_kind": per_kind}


def _c_pair(args):
    """(label with the configured slots, label with every object of the room) by C mj_step, one episode."""
    scene, pose, angle, config = args
    everything = dataclasses.replace(config, slots=ph.slots_for_every_object(scene))
    near = ph.reference_outcome(ph.make_episode(scene, pose, angle, config), config)
    full = ph.reference_outcome(ph.make_episode(scene, pose, angle, everything), everything)
    return bool(near.traversable), bool(near.flagged), bool(full.traversable), bool(full.flagged)


def agreement(n: int, config: ph.PhysicsConfig, out: ph.Outcome, scenes, poses) -> dict:
    """On the first n episodes of the rooms (`random_rooms`) that gave `out`: MJX (config.engine) against C
    mj_step on the same model, and the configured slots against every object of the room (both by C)."""
    import multiprocessing
    n = min(n, len(out.flagged))
    a = len(config.angles_deg)
    angles = np.deg2rad(np.asarray(config.angles_deg, np.float32))
    jobs = [(jax.tree.map(lambda x: np.asarray(x[i // a]), scenes), np.asarray(poses[i // a]), angles[i % a], config)
            for i in range(n)]
    with multiprocessing.get_context("spawn").Pool(os.cpu_count(), initializer=ph.cpu_worker) as pool:
        res = np.array(pool.map(_c_pair, jobs))
    o = jax.tree.map(lambda x: np.asarray(x)[:n], out)
    ok = ~o.flagged & ~res[:, 1]
    ok_all = ~res[:, 1] & ~res[:, 3]
    return {"episodes": n, "mjx_vs_c_label_agreement": float((o.traversable == res[:, 0])[ok].mean()),
            "mjx_vs_c_flag_agreement": float((o.flagged == res[:, 1]).mean()),
            "slots_vs_all_objects_agreement_c": float((res[:, 0] == res[:, 2])[ok_all].mean()),
            "compared_mjx_c": int(ok.sum()), "compared_slots_all": int(ok_all.sum())}


def warp_step_breakdown(config: ph.PhysicsConfig, ep: ph.Episode, worlds: int,
                        steps: int | None = None) -> dict:
    """Where a MuJoCo Warp step's time goes: one episode's model (`episode_mjcf`, engine "warp") stepped
    directly by mujoco_warp in `worlds` identical worlds, its controls applied, every stage timed by
    mujoco_warp's own CUDA events (`EventTracer`). Milliseconds per step, averaged over the episode's
    steps, for the step's stages and, one level down, theirs. GPU only (the events are CUDA's)."""
    import mujoco
    import warp as wp
    from mujoco.mjx.third_party import mujoco_warp as mjw
    from mujoco.mjx.third_party.mujoco_warp._src.warp_util import EventTracer
    config = dataclasses.replace(config, engine="warp")
    e = jax.tree.map(np.asarray, ep)
    mj = mujoco.MjModel.from_xml_string(ph.episode_mjcf(e, config))
    md = mujoco.MjData(mj)
    md.qpos[:] = ph.initial_qpos(e, config, np)
    mujoco.mj_forward(mj, md)
    steps = steps or config.n_steps
    m = mjw.put_model(mj)
    fresh = lambda: mjw.put_data(mj, md, nworld=worlds, naconmax=worlds * config.warp_contacts,
                                 njmax=4 * config.warp_contacts)
    d = fresh()
    ctrl = ph.controls(e, np.arange(steps) * config.timestep, config, np).T.astype(np.float32)   # (steps, nu)
    ctrl = wp.array(np.repeat(ctrl[:, None], worlds, 1), dtype=float)                           # (steps, worlds, nu)
    wp.copy(d.ctrl, ctrl[0])
    mjw.step(m, d)  # compile and warm
    wp.synchronize()
    d = fresh()  # the timed episode starts from the initial state again
    totals: dict = {}

    def add(trace, prefix=""):
        for name, (events, sub) in trace.items():
            key = prefix + name
            totals[key] = totals.get(key, 0.0) + float(sum(events))
            if not prefix:
                add(sub, name + "/")

    t0 = time.perf_counter()
    for i in range(steps):
        with EventTracer() as tracer:
            wp.copy(d.ctrl, ctrl[i])
            mjw.step(m, d)
            wp.synchronize()
            add(tracer.trace())
    wall = time.perf_counter() - t0
    per_step = {k: v / steps for k, v in sorted(totals.items(), key=lambda kv: -kv[1])}
    top = per_step.get("step", sum(v for k, v in per_step.items() if "/" not in k))
    return {"worlds": worlds, "steps": steps, "contacts_all_worlds_last_step": int(d.nacon.numpy()[0]),
            "ms_per_step": per_step, "share_of_step": {k: v / top for k, v in per_step.items() if top},
            "wall_ms_per_step_traced": 1e3 * wall / steps,
            "env_steps_per_s_traced": worlds * steps / wall,
            "note": "one episode (the first of the batch that touched an object) copied into every world; "
                    "mujoco_warp called directly, not through MJX-JAX, and synchronised after each step"}


def run(out_dir: str = "results/bench", quick: bool = False, tag: str | None = None,
        batches: list[int] | None = None, engines: list[str] | None = None, baseline: str | None = None) -> int:
    """Times the labeller at `batches` (default 256 4096 16384 on a GPU, 64 on a CPU; 16 with quick) for
    each of `engines` (default ["mjx"]) and writes out_dir/physics-<tag>.json (tag: default gpu / cpu)."""
    engines = list(engines or ["mjx"])
    if "c" in engines:   # the CPU data engine: its own benchmark (curiojax.benchmarks.c_engine)
        from curiojax.benchmarks import c_engine
        return c_engine.run(out_dir, quick=quick, tag=tag, with_mjx="mjx" in engines,
                            episodes=batches[0] if batches else None, baseline=baseline)
    info = device_info()
    on_gpu = info["platform"] == "gpu"
    batches = list(batches or ([16] if quick else ([256, 4096, 16384] if on_gpu else [64])))
    config = ph.PhysicsConfig()
    result = {"benchmark": "physics", "device": info, "config": {"slots": list(config.slots), "max_geom_pairs": config.max_geom_pairs,
              "max_contact_points": config.max_contact_points, "warp_contacts": config.warp_contacts,
              "n_steps": config.n_steps, "timestep": config.timestep, "solver": f"Newton x{config.iterations}",
              "angles_deg": list(config.angles_deg)}, "engines": engines, "rows": []}
    tag = tag or ("gpu" if on_gpu else "cpu")
    path = os.path.join(out_dir, f"physics-{tag}.json")
    last = {}  # engine -> (outcome, rooms, episodes, seconds) of its largest batch that ran
    for b in batches:
        rooms = random_rooms(b, config)
        eps = room_episodes(*rooms, b, config)
        for engine in engines:  # side by side: the same episodes for every implementation
            cfg = dataclasses.replace(config, engine=engine)
            fn = jax.jit(jax.vmap(ph.make_simulator(cfg, worlds=b if engine == "warp" else None)))
            try:
                t0 = time.perf_counter()
                first_out = jax.block_until_ready(fn(eps))
                first = time.perf_counter() - t0
                sec, out = _timed(fn, eps, repeats=1 if not on_gpu else 2)
            except Exception as e:  # out of device memory at this batch size: record and stop growing
                result["rows"].append({"engine": engine, "batch": b, "error": f"{type(e).__name__}: {str(e)[:200]}"})
                print(json.dumps(result["rows"][-1]))
                continue
            row = {"engine": engine, "batch": b, "seconds_per_batch": sec, "episodes_per_s": b / sec,
                   "env_steps_per_s": b * config.n_steps / sec, "first_call_s": first,
                   "flagged_share": float(np.asarray(out.flagged).mean()),
                   "traversable_rate": float(np.asarray(out.traversable).mean()),
                   # Warp appends contacts with atomics: on a GPU their order, hence the sums, may vary
                   "repeat_bitwise_identical": _same(first_out, out)}
            if engine != engines[0] and engines[0] in last and len(last[engines[0]][2].turn) == b:
                ref = last[engines[0]][0]
                row[f"ratio_to_{engines[0]}"] = last[engines[0]][3] / sec
                ok = ~np.asarray(out.flagged) & ~np.asarray(ref.flagged)
                row[f"label_agreement_with_{engines[0]}"] = float((np.asarray(out.traversable) == np.asarray(ref.traversable))[ok].mean())
            result["rows"].append(row)
            print(json.dumps(row), flush=True)
            last[engine] = (out, rooms, eps, sec)
            write_text_atomic(path, json.dumps(result, indent=1))  # a run cut short keeps its rows
        if any(r.get("seconds_per_batch", 0) > 120 for r in result["rows"][-len(engines):]):
            break  # the next batch would run past the device's 10-minute command limit
    if not on_gpu and last:
        # The CPU engine of the datasets: C mj_step over the host's cores, the last batch's episodes.
        out0, _, eps0, sec0 = next(iter(last.values()))
        eps = jax.tree.map(np.asarray, eps0)
        b = len(eps.turn)
        with ph.ReferencePool(config) as pool:
            pool.outcomes(jax.tree.map(lambda x: x[:pool.processes], eps))  # workers started and warm
            t0 = time.perf_counter()
            pool.outcomes(eps)
            sec = time.perf_counter() - t0
        result["c_engine"] = {"batch": b, "processes": pool.processes, "seconds_per_batch": sec,
                              "episodes_per_s": b / sec, "env_steps_per_s": b * config.n_steps / sec,
                              f"ratio_to_{next(iter(last))}_same_batch": sec0 / sec}
        print(json.dumps(result["c_engine"]), flush=True)
        write_text_atomic(path, json.dumps(result, indent=1))
    n_agree = 16 if quick else (448 if on_gpu else 84)
    # Written after each stage: a run cut short by the device's time limit keeps what it finished.
    result["labels"] = {engine: label_stats(out, dataclasses.replace(config, engine=engine)) for engine, (out, *_) in last.items()}
    print(json.dumps(result["labels"]))
    write_text_atomic(path, json.dumps(result, indent=1))
    result["agreement"] = {}
    for engine, (out, (scenes, poses), _, _) in last.items():
        cfg = dataclasses.replace(config, engine=engine)
        result["agreement"][engine] = agreement(min(n_agree, len(out.flagged)), cfg, out, scenes, poses)
        print(json.dumps({engine: result["agreement"][engine]}))
        write_text_atomic(path, json.dumps(result, indent=1))
    if on_gpu and "warp" in last:
        out, _, eps, _ = last["warp"]
        touched = np.flatnonzero(np.asarray(out.contact) & ~np.asarray(out.flagged))
        first = int(touched[0]) if len(touched) else 0
        result["warp_step_breakdown"] = warp_step_breakdown(config, jax.tree.map(lambda x: x[first], eps),
                                                            len(eps.turn))
        print(json.dumps(result["warp_step_breakdown"]))
        write_text_atomic(path, json.dumps(result, indent=1))
    if "mjx" not in engines:
        print(f"wrote {path}")
        return 0
    # where the time goes (MJX-JAX): the collision stage alone against a whole step
    from mujoco import mjx
    import mujoco
    mj = mujoco.MjModel.from_xml_string(ph.episode_mjcf(None, config))
    mx = mjx.put_model(mj)
    b = batches[0]
    d = jax.vmap(lambda _: mjx.make_data(mx))(jnp.arange(b))
    d = jax.jit(jax.vmap(lambda d: mjx.forward(mx, d)))(d)
    coll = jax.jit(jax.vmap(lambda d: mjx.collision(mx, d)))
    step = jax.jit(jax.vmap(lambda d: mjx.step(mx, d)))
    jax.block_until_ready(coll(d))
    jax.block_until_ready(step(d))
    reps = 20
    t_coll, _ = _timed(coll, d, reps)
    t_step, _ = _timed(step, d, reps)
    result["step_breakdown"] = {"batch": b, "collision_s_per_step": t_coll, "full_step_s_per_step": t_step,
                                "collision_share": t_coll / t_step,
                                "contact_candidates": int(d._impl.contact.dist.shape[-1]),
                                "note": "template model, every slot parked: the collision share at rest"}
    print(json.dumps(result["step_breakdown"]))
    write_text_atomic(path, json.dumps(result, indent=1))
    print(f"wrote {path}")
    return 0
