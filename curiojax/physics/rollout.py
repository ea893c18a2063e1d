"""The C engine at MuJoCo's own speed: one compiled template, episodes written into model copies, stepped
by `mujoco.rollout` on the host's threads, outcomes from the recorded states and contact sensors.

`RolloutEngine(config, threads).outcomes(eps) -> Outcome` takes numpy episodes with any leading axes, as
`ReferencePool` does. Per room size one template is compiled (`episode_mjcf(None, ..., contact_sensors=
True)`): primitive cylinders (C collides them natively; the mesh twins exist for MJX-JAX's gaps, so this
is the model of engine "warp"), K robot-slot contact sensors and one over all contacts. Each episode is
written into a reused copy of it: geom sizes, bounding radii and boxes, masses, inertias, gravity
compensation, the robot's frame, the objects' reference poses (qpos0), then `mj_setConst` recomputes what
the compiler derives from them, so that a copy is the model the episode's own XML compiles to. The
rollout records the full physics state and the sensors of every step into its thread's buffers, which the
same thread reduces at once to first touch (a robot-slot contact within 1 mm) and the flags, the same tests
as `reference_outcome`. What holds the GIL per episode is kept small (the fields are computed for the whole
batch first, the rollout object persists): with 16 threads, per-episode Python was most of a batch's time.

Sleeping (`mjENBL_SLEEP`, on unless sleep=False): objects at rest sleep until something touches them,
so the dozens of resting floor contacts of a full room cost nothing and no longer jitter into implausible
penetrations (the cause of most flagged episodes). Each episode is rolled out alone from freshly reset
data, on a pool of threads (mujoco.rollout releases the GIL), because the sleep state is not part of the
state a rollout sets: outcomes are bitwise the same whatever the threads and however a batch is split.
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
from curiojax.physics.model import ROBOT_CLEARANCE, _inertia, _park, episode_mjcf
from curiojax.physics.simulate import Trace, _too_fast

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
    n_state: int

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
                   nq=m.nq, nv=m.nv, n_state=mujoco.mj_stateSize(m, _FULL))


@dataclasses.dataclass(frozen=True)
class _Fields:
    """What n episodes write into their model copies and start from (numpy, leading axis n; `_fields`)."""

    geom_size: np.ndarray      # (n, K, 3)
    geom_rbound: np.ndarray    # (n, K)
    geom_aabb: np.ndarray      # (n, K, 6)
    body_mass: np.ndarray      # (n, K)
    body_inertia: np.ndarray   # (n, K, 3)
    body_gravcomp: np.ndarray  # (n, K)
    body_pos: np.ndarray       # (n, K + 1, 3): the objects', then the robot's
    body_quat: np.ndarray      # (n, K + 1, 4)
    qpos0: np.ndarray          # (n, nq)
    state0: np.ndarray         # (n, n_state): the full physics state the rollout starts from
    control: np.ndarray        # (n, T, 3)


def _fields(e: Episode, t: _Template, config: PhysicsConfig) -> _Fields:
    """The model fields of n episodes (numpy, leading axis n), as each episode's own XML would compile."""
    half, group, n, k = e.half, t.group, e.turn.shape[0], config.k_objects
    zero = 0 * half[..., 0]
    size = np.where((group == 0)[:, None], half,
                    np.where((group == 1)[:, None], np.stack([half[..., 0], zero, zero], -1),
                             np.stack([half[..., 0], half[..., 2], zero], -1)))
    ext = np.where((group == 0)[:, None], half,
                   np.where((group == 1)[:, None], half[..., [0, 0, 0]], half[..., [0, 0, 2]]))
    rbound = np.where(group == 0, np.linalg.norm(half, axis=-1),
                      np.where(group == 1, half[..., 0], np.linalg.norm(half[..., 1:], axis=-1)))
    mass = np.asarray(config.kind_mass, np.float64)[e.kind]
    inertia = _inertia(e.kind, half, config.object_mass if config.uniform_mass else mass, np)
    pos = np.where(e.active[..., None], e.pos, np.asarray(_park(config, np)))
    quat = np.where(e.active[..., None], e.quat, np.array([1.0, 0, 0, 0]))
    h = e.heading.astype(np.float64)
    robot_pos = np.stack([e.robot_xy[:, 0], e.robot_xy[:, 1],
                          np.full(n, config.robot.height / 2 + ROBOT_CLEARANCE)], -1)   # float64
    robot_quat = np.stack([np.cos(h / 2), np.zeros(n), np.zeros(n), np.sin(h / 2)], -1)   # model._heading_quat
    objects = np.concatenate([pos, quat], -1).reshape(n, 7 * k)
    state0 = np.zeros((n, t.n_state))
    state0[:, 3] = -e.turn                                                     # initial_qpos
    state0[:, 4:1 + t.nq] = objects
    steps = np.arange(config.n_steps) * config.timestep
    turning = steps < config.n_turn * config.timestep                          # controls
    yaw_rate = np.where(turning, e.turn[:, None] / (config.n_turn * config.timestep), 0.0)
    control = np.stack([np.broadcast_to(np.where(turning, 0.0, config.speed), yaw_rate.shape),
                        np.zeros(yaw_rate.shape), yaw_rate], -1)
    return _Fields(geom_size=size, geom_rbound=rbound, geom_aabb=np.concatenate([np.zeros_like(ext), ext], -1),
                   body_mass=mass, body_inertia=inertia,
                   body_gravcomp=np.where(e.active, 0.0, 1.0),
                   body_pos=np.concatenate([pos, robot_pos[:, None]], 1),
                   body_quat=np.concatenate([quat, robot_quat[:, None]], 1),
                   qpos0=np.concatenate([np.zeros((n, 3)), objects], -1), state0=state0, control=control)


@dataclasses.dataclass(frozen=True)
class _Rows:
    """What each episode's worker keeps of its recorded rollout (numpy, leading axis n; `_Rows.empty`)."""

    touch_step: np.ndarray    # (n, K) int: first step with the slot touching the robot (T: never)
    nearest: np.ndarray       # (n,) deepest contact over the rollout (m, negative: penetration)
    unsound: np.ndarray       # (n,) bool: a non-finite state, a speed or spin too high, an object risen
    last: np.ndarray          # (n, nq) the final joint state
    first_travel: np.ndarray  # (n,) the robot's forward joint at its first touch (NaN: none)
    path: np.ndarray          # (n, T', 2) the robot's (fwd, lat) joints every trace_every steps
    object_xy: np.ndarray     # (n, T', K, 2) the slots' centres every trace_every steps

    @classmethod
    def empty(cls, n: int, t: _Template, k: int, n_trace: int) -> "_Rows":
        return cls(touch_step=np.empty((n, k), np.int64), nearest=np.empty(n), unsound=np.empty(n, bool),
                   last=np.empty((n, t.nq)), first_travel=np.empty(n), path=np.empty((n, n_trace, 2)),
                   object_xy=np.empty((n, n_trace, k, 2)))


class _Worker:
    """One thread's model copy, scratch data, persistent single-thread rollout and recording buffers."""

    def __init__(self, t: _Template, n_steps: int):
        self.model = copy.copy(t.model)
        self.data = mujoco.MjData(t.model)
        self.rollout = mj_rollout.Rollout(nthread=0)
        self.state = np.empty((1, n_steps, t.n_state))
        self.sensors = np.empty((1, n_steps, t.model.nsensordata))
        self.warmstart = np.zeros((1, t.nv))

    def run(self, t: _Template, f: _Fields, i: int, e: Episode, config: PhysicsConfig, rows: _Rows,
            trace_every: int) -> None:
        """Episode i: written into the model copy (its MjData the scratch of mj_setConst), rolled out from
        freshly reset data (warmstart zero, every body awake: what mj_setState leaves out, the sleep state,
        never carries over, whichever thread ran what before), reduced into row i of `rows`."""
        m, d = self.model, self.data
        _write(m, t, f, i, d)
        mujoco.mj_resetData(m, d)
        self.rollout.rollout([m], [d], f.state0[i:i + 1], f.control[i:i + 1], skip_checks=True,
                             nstep=config.n_steps, control_spec=mujoco.mjtState.mjSTATE_CTRL.value,
                             initial_warmstart=self.warmstart, state=self.state, sensordata=self.sensors)
        _reduce(self.state[0], self.sensors[0], t, e, i, config, rows, trace_every)


def _write(m: mujoco.MjModel, t: _Template, f: _Fields, i: int, scratch: mujoco.MjData) -> None:
    """Episode i of `f` into the model copy m; `mj_setConst` then recomputes what the compiler derives."""
    m.geom_size[t.obj_g] = f.geom_size[i]
    m.geom_rbound[t.obj_g] = f.geom_rbound[i]
    m.geom_aabb[t.obj_g] = f.geom_aabb[i]
    m.body_mass[t.obj_b] = f.body_mass[i]
    m.body_inertia[t.obj_b] = f.body_inertia[i]
    m.body_gravcomp[t.obj_b] = f.body_gravcomp[i]
    m.body_pos[t.obj_b] = f.body_pos[i, :-1]
    m.body_quat[t.obj_b] = f.body_quat[i, :-1]
    m.body_pos[t.robot_b] = f.body_pos[i, -1]
    m.body_quat[t.robot_b] = f.body_quat[i, -1]
    m.qpos0[:] = f.qpos0[i]
    mujoco.mj_setConst(m, scratch)


def _reduce(state: np.ndarray, sensors: np.ndarray, t: _Template, e: Episode, i: int, config: PhysicsConfig,
            rows: _Rows, trace_every: int) -> None:
    """Row i of `rows` from episode i's recorded state (T, n_state) and sensors (T, 2(K + 1)): first touch
    (a robot-slot contact within TOUCH), the deepest contact and the plausibility tests of
    `reference_outcome`."""
    n_steps, k = state.shape[0], config.k_objects
    qpos, qvel = state[:, 1:1 + t.nq], state[:, 1 + t.nq:1 + t.nq + t.nv]
    found, dist = sensors[:, 0::2], sensors[:, 1::2]                     # (T, K + 1)
    hit = (found[:, :k] > 0) & (dist[:, :k] < TOUCH)                     # (T, K)
    touch = np.where(hit.any(0), hit.argmax(0), n_steps)
    obj = qpos[:, 3:].reshape(n_steps, k, 7)                             # free joints: centre, quat
    risen = (e.active[i] & ((obj[..., 2] > e.pos[i, :, 2] + config.max_rise) | (obj[..., 2] < 0.0))).any()
    rows.touch_step[i] = touch
    rows.nearest[i] = np.where(found[:, k] > 0, dist[:, k], np.inf).min()
    rows.unsound[i] = (~(np.isfinite(qpos).all() & np.isfinite(qvel).all()) | _too_fast(qvel, config, np).any()
                       | risen)
    rows.last[i] = qpos[-1]
    first = touch.min()
    rows.first_travel[i] = qpos[first, 0] if first < n_steps else np.nan
    if trace_every:
        rows.path[i] = qpos[::trace_every, :2]
        rows.object_xy[i] = obj[::trace_every, :, :2]


class RolloutEngine:
    """C MuJoCo for batches of episodes through `mujoco.rollout` (see the module docstring). threads:
    worker threads (default os.cpu_count()), each with its own model copy; sleep: MuJoCo's sleeping
    islands. A context manager."""

    def __init__(self, config: PhysicsConfig = PhysicsConfig(), threads: int | None = None, sleep: bool = True):
        self.config = rollout_config(config)
        self.sleep = sleep
        self.threads = max(1, threads or os.cpu_count() or 1)
        self._templates: dict[float, _Template] = {}
        self._local = threading.local()                  # each worker thread's _Worker per room size
        self._pool = ThreadPoolExecutor(self.threads)    # mujoco.rollout releases the GIL

    def _template(self, room_size: float) -> _Template:
        if room_size not in self._templates:
            self._templates[room_size] = _Template.compile(self.config, room_size, self.sleep)
        return self._templates[room_size]

    def outcomes(self, eps: Episode, trace_every: int = 0):
        """eps: numpy arrays with leading axes B (any shape) -> Outcome of numpy arrays with the same axes;
        with trace_every > 0, (Outcome, Trace) with the paths sampled every trace_every steps."""
        lead = np.shape(eps.turn)
        n = int(np.prod(lead))
        flat = jax.tree.map(lambda x: np.asarray(x).reshape((n,) + np.shape(x)[len(lead):]), eps)
        outs, traces, order = [], [], []
        for room in np.unique(flat.room_size):   # one template per room size (a dataset has one)
            idx = np.flatnonzero(flat.room_size == room)
            o, tr = self._run(jax.tree.map(lambda x: x[idx], flat), float(room), trace_every)
            outs.append(o)
            traces.append(tr)
            order.append(idx)
        inv = np.argsort(np.concatenate(order))
        cat = lambda *xs: np.concatenate(xs)[inv].reshape(lead + np.shape(xs[0])[1:])   # noqa: E731
        out = jax.tree.map(cat, *outs)
        return (out, jax.tree.map(cat, *traces)) if trace_every else out

    def _run(self, e: Episode, room: float, trace_every: int):
        """The episodes (numpy, leading axis n) of one room size, one task per episode on the pool."""
        config, t = self.config, self._template(room)
        n = e.turn.shape[0]
        fields = _fields(e, t, config)
        rows = _Rows.empty(n, t, config.k_objects, -(-config.n_steps // trace_every) if trace_every else 0)

        def one(i: int) -> None:
            workers = self._local.__dict__.setdefault("workers", {})
            if room not in workers:
                workers[room] = _Worker(t, config.n_steps)
            workers[room].run(t, fields, i, e, config, rows, trace_every)

        list(self._pool.map(one, range(n)))
        return _outcomes(e, rows, config, trace_every)

    def close(self) -> None:
        self._pool.shutdown()
        self._templates.clear()

    def __enter__(self) -> "RolloutEngine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _outcomes(e: Episode, rows: _Rows, config: PhysicsConfig, trace_every: int):
    """Outcome (and Trace) of n episodes (numpy, leading axis n) from their workers' rows."""
    n_steps, k = config.n_steps, config.k_objects
    bad = (rows.nearest < -config.max_penetration) | rows.unsound
    last = rows.last
    disp, lat = last[:, 0], last[:, 1]
    obj = last[:, 3:].reshape(-1, k, 7)
    xy0 = np.where(e.active[..., None], e.pos[..., :2], 0.0)
    first_step = rows.touch_step.min(1)
    first = np.argmin(rows.touch_step, 1)
    c, s = np.cos(e.heading), np.sin(e.heading)
    out = Outcome(traversable=~bad & (disp >= config.success_fraction * config.expected),
                  displacement=disp, lateral=lat, contact=first_step < n_steps,
                  first_kind=np.where(first_step < n_steps, np.take_along_axis(e.kind, first[:, None], 1)[:, 0],
                                      -1).astype(np.int32),
                  first_travel=rows.first_travel, flagged=bad,
                  object_travel=np.where(e.active, np.linalg.norm(obj[..., :2] - xy0, axis=-1), 0.0),
                  robot_pose=np.stack([e.robot_xy[:, 0] + c * disp - s * lat, e.robot_xy[:, 1] + s * disp + c * lat,
                                       e.heading + last[:, 2]], -1),   # simulate._final_pose
                  object_pos=obj[..., :3].copy(), object_quat=obj[..., 3:].copy(),
                  sim_time=np.full(len(disp), n_steps * config.timestep))
    if not trace_every:
        return out, None
    fwd, side = rows.path[..., 0], rows.path[..., 1]
    c, s = c[:, None], s[:, None]
    robot = np.stack([e.robot_xy[:, :1] + c * fwd - s * side, e.robot_xy[:, 1:] + s * fwd + c * side], -1)
    return out, Trace(robot_xy=robot, object_xy=rows.object_xy)
