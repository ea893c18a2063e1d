"""The C reference: an episode compiled from its own XML and stepped by MuJoCo's C `mj_step` on the host.

`reference_outcome(ep, config) -> Outcome` runs one unbatched episode (numpy in, numpy out) with the
device engines' flag thresholds, checked at every step; it is what the tests hold MJX and Warp to, and the
CPU engine ("c") of `curiojax.data`. `ReferencePool(config, processes).outcomes(eps) -> Outcome`
maps it over worker processes (numpy, any leading batch axes). Each episode compiles its own XML, with
its true sizes in it (scaled meshes, no leaves written afterwards), so that the reference also checks how
the device engines write an episode into their one compiled template.
"""
from __future__ import annotations

import multiprocessing
import os

import jax
import mujoco
import numpy as np

from curiojax.physics.config import Episode, Outcome, PhysicsConfig
from curiojax.physics.model import controls, episode_mjcf, initial_qpos
from curiojax.physics.simulate import _final_pose, _first_kind, _too_fast


def reference_outcome(ep: Episode, config: PhysicsConfig = PhysicsConfig()) -> Outcome:
    """The same episode compiled from `episode_mjcf` and stepped by MuJoCo's C `mj_step` (one episode,
    numpy in, numpy out). Uses the same flag thresholds, checked at every step."""
    mj = mujoco.MjModel.from_xml_string(episode_mjcf(ep, config))
    d = mujoco.MjData(mj)
    e = jax.tree.map(np.asarray, ep)
    d.qpos[:] = initial_qpos(e, config, np)
    k, n_steps = config.k_objects, config.n_steps
    robot_g = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, "robot")
    obj_g = np.array([mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, f"obj{i}") for i in range(k)])
    obj_b = [mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, f"obj{i}") for i in range(k)]
    z0 = e.pos[:, 2]
    touch_step = np.full(k, n_steps)
    ctrls = controls(e, np.arange(n_steps) * config.timestep, config, np).T
    # The state of every step is recorded and checked at the end, in one vectorised pass.
    qpos_t, qvel_t = np.empty((n_steps, mj.nq)), np.empty((n_steps, mj.nv))
    z_t = np.empty((n_steps, k))
    min_dist = np.inf
    for step in range(n_steps):
        d.ctrl[:] = ctrls[step]
        mujoco.mj_step(mj, d)
        if d.ncon:
            geom, dist = d.contact.geom, d.contact.dist
            min_dist = min(min_dist, dist.min())
            robot_hit = (geom == robot_g).any(1) & (dist < 1e-3)
            if robot_hit.any():
                hit = (geom[robot_hit][:, :, None] == obj_g).any((0, 1))
                touch_step = np.where(hit & (touch_step == n_steps), step, touch_step)
        qpos_t[step], qvel_t[step] = d.qpos, d.qvel
        z_t[step] = d.xpos[obj_b, 2]
    bad = bool(min_dist < -config.max_penetration)
    bad |= not (np.all(np.isfinite(qpos_t)) and np.all(np.isfinite(qvel_t)))
    bad |= bool(_too_fast(qvel_t, config, np).any())
    bad |= bool(np.any(e.active & ((z_t > z0 + config.max_rise) | (z_t < 0.0))))
    disp, lat = float(d.qpos[0]), float(d.qpos[1])
    xy0 = np.where(e.active[:, None], e.pos[:, :2], 0.0)
    travel = np.where(e.active, np.linalg.norm(d.xpos[obj_b, :2] - xy0, axis=-1), 0.0)
    free = d.qpos[3:].reshape(k, 7)
    first_step = int(touch_step.min())
    first_travel = qpos_t[first_step, 0] if first_step < n_steps else np.nan
    return Outcome(traversable=np.bool_(not bad and disp >= config.success_fraction * config.expected),
                   displacement=np.float64(disp), lateral=np.float64(lat), contact=np.bool_((touch_step < n_steps).any()),
                   first_kind=np.int32(_first_kind(e, touch_step, n_steps, np)),
                   first_travel=np.float64(first_travel), flagged=np.bool_(bad),
                   object_travel=travel, robot_pose=_final_pose(e, d.qpos, np), object_pos=free[:, :3].copy(),
                   object_quat=free[:, 3:].copy(), sim_time=np.float64(n_steps * config.timestep))


def cpu_worker() -> None:
    """Pool initializer: keep a worker's JAX on the CPU. On a GPU machine every spawned worker would
    otherwise claim most of the GPU's memory (JAX preallocates) and the second one runs out of it."""
    jax.config.update("jax_platforms", "cpu")


def _reference_job(args) -> Outcome:
    ep, config = args
    return reference_outcome(ep, config)


class ReferencePool:
    """`reference_outcome` (C `mj_step`) for batches of episodes, over worker processes: the CPU physics
    engine of `curiojax.data` (`curiojax bench physics`, "c_engine", times it against MJX).
    processes: workers (default os.cpu_count(); 1 runs in this process). A context manager."""

    def __init__(self, config: PhysicsConfig = PhysicsConfig(), processes: int | None = None):
        self.config = config
        self.processes = max(1, processes or os.cpu_count() or 1)
        # spawn, not fork: the parent holds JAX's threads
        self._pool = (multiprocessing.get_context("spawn").Pool(self.processes, initializer=cpu_worker)
                      if self.processes > 1 else None)

    def outcomes(self, eps: Episode) -> Outcome:
        """eps: numpy arrays with leading axes B (any shape) -> Outcome of numpy arrays with the same axes."""
        lead = np.shape(eps.turn)
        n = int(np.prod(lead))
        flat = jax.tree.map(lambda x: np.asarray(x).reshape((n,) + np.shape(x)[len(lead):]), eps)
        jobs = [(jax.tree.map(lambda x: x[i], flat), self.config) for i in range(n)]
        if self._pool is None:
            res = [_reference_job(j) for j in jobs]
        else:
            res = self._pool.map(_reference_job, jobs, chunksize=max(1, n // (4 * self.processes)))
        return jax.tree.map(lambda *xs: np.stack(xs).reshape(lead + np.shape(xs[0])), *res)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool.join()
            self._pool = None

    def __enter__(self) -> "ReferencePool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
