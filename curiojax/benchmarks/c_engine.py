"""`curiojax bench physics --engine c [mjx]`: the CPU data engine, old and new, on the same episodes and
cores, in both worlds (the paper's, `DataConfig()`; the learnable one, sweeps/learnable.toml's [data]).

Timed: today's C engine before this one (`ReferencePool`: each episode compiled from its own XML, mesh
twins, stepped from Python, one process per core), the rollout engine (`RolloutEngine`: one template,
`mujoco.rollout` on every core, and on one thread; and with sleeping off), and the bare `mj_step` loop on
the rollout engine's own model (sleeping on), one thread, nothing recorded: the floor the rollout engine
is held to. Labels: the rollout
engine against today's engine, against the same primitive-cylinder model compiled from each episode's
XML (`reference_outcome`), and with "mjx" in --engine against MJX-JAX (on a CPU about one episode a
second). Agreement counts the episodes flagged by neither side. With a baseline revision (--baseline REV
or a folder holding its curiojax/), its rollout engine runs beside today's on the same episodes and cores,
each in its own process, alternating (`beside_baseline`). Writes results/bench/physics-c-<tag>.json.
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from curiojax import physics as ph
from curiojax.data.config import DataConfig
from curiojax.infra.io import device_info, write_text_atomic
from curiojax.physics import rollout as ro
from curiojax.world import scene as sc

LEARNABLE = Path(__file__).resolve().parents[2] / "sweeps" / "learnable.toml"


def worlds() -> dict:
    """{name: DataConfig} of the two worlds (the learnable one when its sweep file is there)."""
    out = {"paper": DataConfig()}
    if LEARNABLE.exists():
        from curiojax.experiment import config as cf
        out["learnable"] = DataConfig(**cf.load(LEARNABLE).data_kwargs)
    return out


def world_episodes(dcfg, n: int, seed: int = 0) -> ph.Episode:
    """n episodes (numpy) of a world: random rooms, one pose each set down as the datasets do, the
    actions cycling through the physics' angles."""
    physics, robot, scene_cfg = dcfg.physics, dcfg.physics.robot, dcfg.perception.scene
    a = len(physics.angles_deg)
    keys = jax.random.split(jax.random.PRNGKey(seed), -(-n // a))
    angles = jnp.deg2rad(jnp.asarray(physics.angles_deg, jnp.float32))

    def one(key):
        scene = sc.random_scene(key, scene_cfg)
        pose, scene = sc.place_robot(jax.random.fold_in(key, 1), scene, robot)
        return jax.vmap(ph.make_episode, in_axes=(None, None, 0, None))(scene, pose, angles, physics)

    eps = jax.jit(jax.vmap(one))(keys)
    return jax.tree.map(lambda x: np.asarray(x).reshape((-1,) + x.shape[2:])[:n], eps)


def _agreement(a: ph.Outcome, b: ph.Outcome) -> dict:
    ok = ~np.asarray(a.flagged) & ~np.asarray(b.flagged)
    same = np.asarray(a.traversable) == np.asarray(b.traversable)
    return {"compared": int(ok.sum()), "label_agreement": float(same[ok].mean()) if ok.any() else None,
            "flag_agreement": float(np.mean(np.asarray(a.flagged) == np.asarray(b.flagged))),
            "max_displacement_diff_m": float(np.abs(np.asarray(a.displacement) - np.asarray(b.displacement))[ok].max())
            if ok.any() else None}


def bare_loop(physics: ph.PhysicsConfig, eps: ph.Episode) -> float:
    """Seconds of `mj_step` alone for the episodes, one thread, on the rollout engine's model (each
    episode written into it first, untimed)."""
    cfg = ro.rollout_config(physics)
    t = ro._Template.compile(cfg, float(eps.room_size[0]))
    m, d = t.model, mujoco.MjData(t.model)
    fields = ro._fields(eps, t, cfg)
    total = 0.0
    for i in range(len(eps.turn)):
        ro._write(m, t, fields, i, d)
        mujoco.mj_resetData(m, d)
        mujoco.mj_setState(m, d, fields.state0[i], ro._FULL)
        ctrl = fields.control[i]
        t0 = time.perf_counter()
        for s in range(cfg.n_steps):
            d.ctrl[:] = ctrl[s]
            mujoco.mj_step(m, d)
        total += time.perf_counter() - t0
    return total


def _timed(engine, eps: ph.Episode, warm: ph.Episode) -> tuple[ph.Outcome, float]:
    """The engine's outcomes of eps and their seconds, after a call on `warm` (workers started, the
    template compiled)."""
    engine.outcomes(warm)
    t0 = time.perf_counter()
    out = engine.outcomes(eps)
    return out, time.perf_counter() - t0


def engine_seconds(world: str, episodes: str, threads: int, calls: int, out: str) -> dict:
    """In this process (today's package, or a baseline's first on the path): the rollout engine's outcomes
    of the episodes saved in `episodes` (.npz of `Episode` fields) written to `out` (.npz of `Outcome`
    fields), and the seconds of each of `calls` calls after a first one (threads started, template built)."""
    with np.load(episodes) as f:
        eps = ph.Episode(**{k: f[k] for k in f.files})
    physics = worlds()[world].physics
    with ph.RolloutEngine(physics, threads=threads) as engine:
        engine.outcomes(jax.tree.map(lambda x: x[:threads], eps))
        seconds = []
        for _ in range(calls):
            t0 = time.perf_counter()
            outcome = engine.outcomes(eps)
            seconds.append(time.perf_counter() - t0)
    np.savez(out, **{f.name: getattr(outcome, f.name) for f in dataclasses.fields(outcome)})
    return {"seconds": seconds, "module": ro.__file__}


def beside_baseline(world: str, eps: ph.Episode, baseline: str, threads: int, rounds: int = 2) -> dict:
    """Today's rollout engine and a baseline revision's on the same episodes and threads, each in its own
    process, alternating `rounds` times (2 timed calls each): seconds and whether the outcomes are the
    same bit for bit."""
    # imported here, not at the top: the children run this file against a baseline's package, which may lack it
    from curiojax.benchmarks.baseline import ROOT, child, unpack
    with tempfile.TemporaryDirectory() as tmp:
        old = unpack(baseline, tmp + "/tree")
        if old is None:
            return {"baseline": baseline, "run": False, "reason": "not available (git archive failed)"}
        np.savez(tmp + "/eps.npz", **{f.name: getattr(eps, f.name) for f in dataclasses.fields(eps)})
        row = {"baseline": baseline, "threads": threads, "episodes": int(np.size(eps.turn)), "today_s": [],
               "baseline_s": []}
        for _ in range(rounds):
            for name, tree in (("today", ROOT), ("baseline", old)):
                # JAX on the CPU: the parent holds the accelerator's memory (the engine needs none of it)
                ok, res = child(__file__, tree, "engine_seconds",
                                [world, tmp + "/eps.npz", str(threads), "2", f"{tmp}/{name}.npz"], 3600,
                                JAX_PLATFORMS="cpu")
                if not ok:
                    return dict(row, run=False, reason=f"{name}: {res}")
                row[f"{name}_s"] += res["seconds"]
                row[f"{name}_module"] = res["module"]
        with np.load(tmp + "/today.npz") as a, np.load(tmp + "/baseline.npz") as b:
            row["identical_outcomes"] = all(np.array_equal(a[k], b[k], equal_nan=True) for k in a.files)
        row["speedup_min_over_min"] = min(row["baseline_s"]) / min(row["today_s"])
    return dict(row, run=True)


def _rate(n_eps: int, n_steps: int, sec: float) -> dict:
    return {"seconds": sec, "episodes_per_s": n_eps / sec, "env_steps_per_s": n_eps * n_steps / sec}


def run(out_dir: str = "results/bench", quick: bool = False, tag: str | None = None, with_mjx: bool = False,
        episodes: int | None = None, baseline: str | None = None) -> int:
    n = episodes or (28 if quick else 560)
    cores = os.cpu_count() or 1
    result = {"benchmark": "physics-c", "device": device_info(), "cores": cores, "episodes": n, "worlds": {}}
    path = Path(out_dir) / f"physics-c-{tag or 'cpu'}.json"
    for name, dcfg in worlds().items():
        physics = dcfg.physics
        eps = world_episodes(dcfg, n)
        steps = physics.n_steps
        row = {"objects": dcfg.objects, "room_size": dcfg.room_size, "n_steps": steps}
        with ph.ReferencePool(physics, processes=cores) as pool:
            old, sec = _timed(pool, eps, jax.tree.map(lambda x: x[:cores], eps))
        row["today_xml_pool"] = dict(_rate(n, steps, sec), processes=cores)
        first = jax.tree.map(lambda x: x[:1], eps)
        for threads in sorted({cores, 1}, reverse=True):
            with ph.RolloutEngine(physics, threads=threads) as engine:
                new, sec = _timed(engine, eps, first)
            row[f"rollout_{threads}_thread{'s' if threads > 1 else ''}"] = dict(_rate(n, steps, sec), threads=threads)
        with ph.RolloutEngine(physics, threads=cores, sleep=False) as engine:
            awake, sec = _timed(engine, eps, first)
        row["rollout_no_sleep"] = dict(_rate(n, steps, sec), threads=cores)
        m_bare = min(n, 56)
        row["bare_mj_step_1_thread"] = dict(_rate(m_bare, steps, bare_loop(physics, jax.tree.map(lambda x: x[:m_bare],
                                                                                               eps))), episodes=m_bare)
        fast = row[f"rollout_{cores}_thread{'s' if cores > 1 else ''}"]
        row["speedup_vs_today_same_cores"] = fast["env_steps_per_s"] / row["today_xml_pool"]["env_steps_per_s"]
        row["rollout_1_thread_vs_bare_loop"] = (row["bare_mj_step_1_thread"]["env_steps_per_s"]
                                               / row["rollout_1_thread"]["env_steps_per_s"])
        prim = jax.tree.map(lambda *xs: np.stack(xs), *[
            ph.reference_outcome(jax.tree.map(lambda x: x[i], eps), ro.rollout_config(physics)) for i in range(n)])
        row["agreement"] = {"with_today_c": _agreement(new, old), "with_xml_same_model": _agreement(new, prim),
                            "with_no_sleep": _agreement(new, awake),
                            "today_c_with_xml_same_model": _agreement(old, prim)}
        row["flagged_share"] = {"rollout": float(np.asarray(new.flagged).mean()),
                                "rollout_no_sleep": float(np.asarray(awake.flagged).mean()),
                                "today_c": float(np.asarray(old.flagged).mean())}
        row["traversable_rate"] = {"rollout": float(np.asarray(new.traversable).mean()),
                                   "today_c": float(np.asarray(old.traversable).mean())}
        if baseline:
            row["rollout_beside_baseline"] = beside_baseline(name, eps, baseline, cores)
        result["worlds"][name] = row
        print(json.dumps({name: row}), flush=True)
        write_text_atomic(path, json.dumps(result, indent=1))
        if with_mjx:
            simulate = jax.jit(jax.vmap(ph.make_simulator(dataclasses.replace(physics, engine="mjx"))))
            t0 = time.perf_counter()
            size = min(64, n)   # the last chunk padded with copies, so that it reuses the compiled batch
            idx = np.minimum(np.arange(-(-n // size) * size), n - 1).reshape(-1, size)
            chunks = [jax.tree.map(np.asarray, simulate(jax.tree.map(lambda x: x[i], eps))) for i in idx]
            mjx_out = jax.tree.map(lambda *xs: np.concatenate(xs)[:n], *chunks)
            row["agreement"]["with_mjx_jax"] = dict(_agreement(new, mjx_out), seconds=time.perf_counter() - t0)
            row["agreement"]["today_c_with_mjx_jax"] = _agreement(old, mjx_out)
            print(json.dumps({name: row["agreement"]}), flush=True)
            write_text_atomic(path, json.dumps(result, indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":   # a child of beside_baseline, against today's package or a baseline's
    fn, *args = sys.argv[1:]
    print(json.dumps({"engine_seconds": engine_seconds}[fn](args[0], args[1], int(args[2]), int(args[3]), args[4])))
