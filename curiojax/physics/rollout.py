"""The C engine at MuJoCo's own speed: one compiled template, episodes written into model copies, stepped
by `mujoco.rollout` on the host's threads, outcomes from the recorded states and contact sensors.

`RolloutEngine(config, threads).outcomes(eps) -> Outcome` takes numpy episodes with any leading axes, as
`ReferencePool` does. Per room size one template is compiled (`episode_mjcf(None, ..., contact_sensors=
True)`): primitive cylinders (C collides them natively; the mesh twins exist for MJX-JAX's gaps, so this
is the model of engine "warp"), K robot-slot contact sensors and one over all contacts. Each episode is
written into a reused copy of it: geom sizes, bounding radii and boxes, masses, inertias, gravity
compensation, the robot's frame, the objects' reference poses (qpos0), then `mj_setConst` recomputes what
the compiler derives from them, so that a copy is the model the episode's own XML compiles to. The
rollout records the full physics state and the sensors of every step; first touch (a robot-slot contact
within 1 mm), the flags and the outcome are computed afterwards, the same tests as `reference_outcome`.

Sleeping (`mjENBL_SLEEP`, on unless sleep=False): objects at rest sleep until something touches them,
so the dozens of resting floor contacts of a full room cost nothing and no longer jitter into implausible
penetrations (the cause of most flagged episodes). Each episode is rolled out alone from freshly reset
data, on a pool of threads (mujoco.rollout releases the GIL), because the sleep state is not part of the
state a rollout sets: outcomes are bitwise the same whatever the threads and the chunking.
"""
from __future__ import annotations

import copy
import dataclasses
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import jax
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from curiojax.physics.config import Episode, Outcome, PhysicsConfig
from curiojax.physics.model import ROBOT_CLEARANCE, _inertia, _park, controls, episode_mjcf, initial_qpos
from curiojax.physics.simulate import Trace, _final_pose, _first_kind, _too_fast

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS
TOUCH = 1e-3   # (m) a robot-object contact this close or closer is a touch (as in the device engines)


def rollout_config(config: PhysicsConfig) -> PhysicsConfig:
    """The model the rollout engine steps: `config` with primitive cylinders (engine "warp"'s model)."""
    return dataclasses.replace(config, engine="warp")


@dataclasses.dataclass(frozen=True)
class _Template:
    """A compiled template and the ids an episode is written through (numpy)."""

    model: mujoco.MjModel
    obj_g: np.ndarray
    obj_b: np.ndarray
    robot_b: int
    group: np.ndarray
    nq: int
    nv: int

    @classmethod
    def compile(cls, config: PhysicsConfig, room_size: float, sleep: bool = True) -> "_Template":
        m = mujoco.MjModel.from_xml_string(episode_mjcf(None, config, contact_sensors=True, room_size=room_size))
        if sleep:
            m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP
        name = lambda kind, n: mujoco.mj_name2id(m, kind, n)
        k = config.k_objects
        return cls(model=m, obj_g=np.array([name(mujoco.mjtObj.mjOBJ_GEOM, f"obj{i}") for i in range(k)]),
                   obj_b=np.array([name(mujoco.mjtObj.mjOBJ_BODY, f"obj{i}") for i in range(k)]),
                   robot_b=name(mujoco.mjtObj.mjOBJ_BODY, "robot"), group=np.asarray(config.slot_group),
                   nq=m.nq, nv=m.nv)


class RolloutEngine:
    """C MuJoCo for batches of episodes through `mujoco.rollout` (see the module docstring). threads:
    worker threads (default os.cpu_count()); chunk: episodes written and recorded at once (memory: about
    0.45 MB of recorded state per episode); sleep: MuJoCo's sleeping islands. A context manager."""

    def __init__(self, config: PhysicsConfig = PhysicsConfig(), threads: int | None = None, chunk: int = 256,
                 sleep: bool = True):
        self.config = rollout_config(config)
        self.sleep = sleep
        self.threads = max(1, threads or os.cpu_count() or 1)
        self.chunk = max(1, chunk)
        self._templates: dict[float, _Template] = {}
        self._models: dict[float, list[mujoco.MjModel]] = {}
        self._local = threading.local()                  # each worker thread's MjData
        self._pool = ThreadPoolExecutor(self.threads)    # mujoco.rollout releases the GIL

    def _template(self, room_size: float) -> _Template:
        if room_size not in self._templates:
            t = _Template.compile(self.config, room_size, self.sleep)
            self._templates[room_size] = t
            self._models[room_size] = [copy.copy(t.model) for _ in range(self.chunk)]
        return self._templates[room_size]

    def outcomes(self, eps: Episode, trace_every: int = 0):
        """eps: numpy arrays with leading axes B (any shape) -> Outcome of numpy arrays with the same axes;
        with trace_every > 0, (Outcome, Trace) with the paths sampled every trace_every steps."""
        lead = np.shape(eps.turn)
        n = int(np.prod(lead))
        flat = jax.tree.map(lambda x: np.asarray(x).reshape((n,) + np.shape(x)[len(lead):]), eps)
        rooms = np.unique(flat.room_size)
        outs, traces, order = [], [], []
        for room in rooms:   # one template per room size (a dataset has one)
            idx = np.flatnonzero(flat.room_size == room)
            for s in range(0, len(idx), self.chunk):
                part = idx[s:s + self.chunk]
                o, tr = self._run(jax.tree.map(lambda x: x[part], flat), float(room), trace_every)
                outs.append(o)
                traces.append(tr)
                order.append(part)
        inv = np.argsort(np.concatenate(order))
        cat = lambda *xs: np.concatenate(xs)[inv].reshape(lead + np.shape(xs[0])[1:])   # noqa: E731
        out = jax.tree.map(cat, *outs)
        return (out, jax.tree.map(cat, *traces)) if trace_every else out

    def _run(self, e: Episode, room: float, trace_every: int):
        """One rollout of b <= chunk episodes (numpy, leading axis b) of one room size."""
        config, t = self.config, self._template(room)
        b, n_steps = e.turn.shape[0], config.n_steps
        models = self._models[room][:b]
        episodes = [jax.tree.map(lambda x: x[i], e) for i in range(b)]
        mass = np.asarray(config.kind_mass, np.float64)[e.kind]                               # (b, K)
        inertia = _inertia(e.kind, e.half, config.object_mass if config.uniform_mass else mass, np)
        park = np.asarray(_park(config, np))
        steps = np.arange(n_steps) * config.timestep
        n_state = mujoco.mj_stateSize(t.model, _FULL)
        state = np.empty((b, n_steps, n_state))
        sensors = np.empty((b, n_steps, t.model.nsensordata))

        def one(i: int) -> None:
            # Each worker writes its episode into its model copy (its MjData the scratch of mj_setConst),
            # then rolls it out from freshly reset data (warmstart zero, every body awake): what
            # mj_setState leaves out (the sleep state) never carries over, whichever thread ran what before.
            data = getattr(self._local, "data", None)
            if data is None:
                data = self._local.data = mujoco.MjData(t.model)
            ep = episodes[i]
            _write(models[i], t, ep, mass[i], inertia[i], park, config, data)
            mujoco.mj_resetData(models[i], data)
            state0 = np.zeros((1, n_state))
            state0[0, 1:1 + t.nq] = initial_qpos(ep, config, np)
            mj_rollout.rollout(models[i], data, state0, np.asarray(controls(ep, steps, config, np)).T[None],
                               nstep=n_steps, initial_warmstart=np.zeros((1, t.nv)), state=state[i:i + 1],
                               sensordata=sensors[i:i + 1])

        list(self._pool.map(one, range(b)))
        return _outcomes(e, episodes, state, sensors, t, config, trace_every)

    def close(self) -> None:
        self._pool.shutdown()
        self._models.clear()
        self._templates.clear()

    def __enter__(self) -> "RolloutEngine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _write(m: mujoco.MjModel, t: _Template, e: Episode, mass, inertia, park, config: PhysicsConfig,
           scratch: mujoco.MjData) -> None:
    """One episode (numpy, unbatched) into the model copy m, as its own XML would compile."""
    half, group = e.half, t.group
    size = np.where((group == 0)[:, None], half,
                    np.where((group == 1)[:, None], np.stack([half[:, 0], 0 * half[:, 0], 0 * half[:, 0]], -1),
                             np.stack([half[:, 0], half[:, 2], 0 * half[:, 0]], -1)))
    ext = np.where((group == 0)[:, None], half, np.where((group == 1)[:, None], half[:, [0, 0, 0]], half[:, [0, 0, 2]]))
    m.geom_size[t.obj_g] = size
    m.geom_rbound[t.obj_g] = np.where(group == 0, np.linalg.norm(half, axis=-1),
                                      np.where(group == 1, half[:, 0], np.linalg.norm(half[:, 1:], axis=-1)))
    m.geom_aabb[t.obj_g, :3] = 0.0
    m.geom_aabb[t.obj_g, 3:] = ext
    m.body_mass[t.obj_b] = mass
    m.body_inertia[t.obj_b] = inertia
    m.body_gravcomp[t.obj_b] = np.where(e.active, 0.0, 1.0)
    pos = np.where(e.active[:, None], e.pos, park)
    quat = np.where(e.active[:, None], e.quat, np.array([1.0, 0, 0, 0]))
    m.body_pos[t.obj_b] = pos
    m.body_quat[t.obj_b] = quat
    m.body_pos[t.robot_b] = [e.robot_xy[0], e.robot_xy[1], config.robot.height / 2 + ROBOT_CLEARANCE]
    h = float(e.heading)
    m.body_quat[t.robot_b] = [np.cos(h / 2), 0.0, 0.0, np.sin(h / 2)]   # model._heading_quat
    m.qpos0[:] = np.concatenate([np.zeros(3), np.concatenate([pos, quat], -1).ravel()])
    mujoco.mj_setConst(m, scratch)


def _outcomes(e: Episode, episodes: list[Episode], state: np.ndarray, sensors: np.ndarray, t: _Template,
              config: PhysicsConfig, trace_every: int):
    """Outcome (and Trace) of b episodes (e batched, `episodes` the same one by one) from their recorded
    state (b, T, nstate) and sensors (b, T, 2(K+1))."""
    b, n_steps, k = state.shape[0], state.shape[1], config.k_objects
    qpos, qvel = state[..., 1:1 + t.nq], state[..., 1 + t.nq:1 + t.nq + t.nv]
    found, dist = sensors[..., 0::2], sensors[..., 1::2]                  # (b, T, K + 1)
    hit = (found[..., :k] > 0) & (dist[..., :k] < TOUCH)                   # (b, T, K)
    touch_step = np.where(hit.any(1), hit.argmax(1), n_steps)              # (b, K)
    nearest = np.where(found[..., k] > 0, dist[..., k], np.inf).min(1)    # (b,)
    obj = qpos[..., 3:].reshape(b, n_steps, k, 7)                          # free joints: centre, quat
    z, z0 = obj[..., 2], e.pos[:, None, :, 2]
    bad = nearest < -config.max_penetration
    bad |= ~(np.isfinite(qpos).all((1, 2)) & np.isfinite(qvel).all((1, 2)))
    bad |= _too_fast(qvel, config, np).any(1)
    bad |= (e.active[:, None] & ((z > z0 + config.max_rise) | (z < 0.0))).any((1, 2))
    last = qpos[:, -1]
    disp, lat = last[:, 0], last[:, 1]
    xy0 = np.where(e.active[..., None], e.pos[..., :2], 0.0)
    travel = np.where(e.active, np.linalg.norm(obj[:, -1, :, :2] - xy0, axis=-1), 0.0)
    first_step = touch_step.min(1)
    first_travel = np.where(first_step < n_steps, qpos[np.arange(b), np.minimum(first_step, n_steps - 1), 0], np.nan)
    out = Outcome(traversable=~bad & (disp >= config.success_fraction * config.expected),
                  displacement=disp, lateral=lat, contact=first_step < n_steps,
                  first_kind=np.array([_first_kind(ep, touch_step[i], n_steps, np) for i, ep in enumerate(episodes)],
                                      np.int32),
                  first_travel=first_travel, flagged=bad, object_travel=travel,
                  robot_pose=np.stack([_final_pose(ep, last[i], np) for i, ep in enumerate(episodes)]),
                  object_pos=obj[:, -1, :, :3].copy(), object_quat=obj[:, -1, :, 3:].copy(),
                  sim_time=np.full(b, n_steps * config.timestep))
    if not trace_every:
        return out, None
    c, s = np.cos(e.heading)[:, None], np.sin(e.heading)[:, None]
    fwd, side = qpos[..., 0], qpos[..., 1]
    robot = np.stack([e.robot_xy[:, :1] + c * fwd - s * side, e.robot_xy[:, 1:] + s * fwd + c * side], -1)
    return out, Trace(robot_xy=robot[:, ::trace_every], object_xy=obj[:, ::trace_every, :, :2].copy())
