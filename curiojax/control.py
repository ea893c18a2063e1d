"""Using the affordances: a priority controller that wanders a cluttered room (the paper's Fig. 7).

The loop, one step (`make_wander`; a pure, jitted function of (classifiers, scene, pose, key) that
`jax.vmap` maps over rooms, `jax.lax.scan` over steps):

1. **Priority order.** Forward first, then the turns by increasing |angle| (`PhysicsConfig.angles_deg`:
   0, +-20, +-40, +-60 deg). The two turns of equal |angle| are ordered at random, afresh at every step
   (`priority_order`), so the robot has no side bias.
2. **Afforded actions**, by the policy (a static choice; everything else is one code path):
   * "classifier": the robot scans (`scanner.scan`, noisy) and computes its 35,100 features
     (`featurize.features`) at its pose in the room as it is now; each action's `Classifiers` decision
     f(x) = w . (x[index] - mean) / std + b on its selected features affords the action when f(x) > 0
     (the learner's convention: traversable = 1 = positive side).
   * "forward": only forward is afforded (an always-forward robot).
   * "oracle": every action is simulated from the current state and the true labels
     (`Outcome.traversable`) afford.
3. **Execution.** The first afforded action in priority order is simulated in MJX (`physics.make_episode`
   and `physics.make_simulator`: turn in place, then drive), and the room is updated with its outcome:
   the robot's pose from `Outcome.robot_pose`, and every simulated object (the episode's active slots,
   `Episode.index`) gets its final centre (x, y) and its yaw from `Outcome.object_quat`, so pushed spheres
   and rolled lying cylinders stay where physics left them for every later scan and episode.
4. **Nothing afforded** (`turn_in_place`): the robot turns in place by the largest |angle| of the action
   set (60 deg) to a random side, without driving, and scans again at the next step. A physics episode
   always drives after its turn, so this turn is kinematic: it is taken only if the robot's footprint
   stays inside the walls and off every object (1 cm of contact tolerated, `WanderConfig.turn_tolerance`)
   at a third, two thirds and all of the turn; else the other side is tried; if both are blocked the robot
   stays where it is (`stuck`). Counted as `no_affordance` and `stuck` steps.
5. **Objects left out of the episode.** An episode simulates only the K objects nearest the action's
   corridor. Any object that starts within the robot's turning circle is forced into the slots first. After
   the simulation, an object that was not simulated may overlap the robot's final footprint, or the final
   footprint of an object the episode moved, by more than `WanderConfig.overlap_tolerance`. If so, it is
   forced in and the action simulated again, at most `WanderConfig.resimulate` times (`missed_objects`).
   The objects a simulation moved stay forced too (`moved_objects`), so that a forced object cannot
   evict one that was pushed. When the forced objects of one kind group outnumber its slots
   (`overflows`), no episode can hold them all and re-simulating stops there: the step is missed, and
   counted as an `overflow`.
   Without this, a pushed sphere or a rolled cylinder ends up inside an object that was never simulated,
   and the room holds interpenetrating objects from then on. A later episode that simulates both starts
   centimetres deep and is flagged.
6. **Flagged simulations** (`Outcome.flagged`: an implausible state) and actions that still run into
   unsimulated objects after the last re-simulation change nothing: robot and room stay as they were.
   Such a step is counted as `flagged` (not as a stall). The failed action is not chosen again from that
   unchanged state (`failed_from_state`, remembered until the robot or the room changes): the next step
   takes the next afforded action in priority order, or turns in place when none is left, instead of
   repeating the same simulation.

A **stall** is an executed, unflagged action whose displacement along its heading is below
`success_fraction` x the free-drive distance (`PhysicsConfig`): the robot was stopped by a contact.
It is a stall *against an object* when the robot touched an object in that episode (the object was not
moved out of the way: `first_kind` tells which kind it first touched), else against a wall.
An object is *pushed* in a step when it moved more than `WanderConfig.push_threshold` (5 cm) on the floor.

Per-step records are a `Trajectory`; `metrics` reduces one (or a batch, vmapped) to the numbers of
metrics.json and the comparison (`compare`).

`Classifiers` are trained by `train_classifiers` as in the paper and `grid.py` (a random ordering of the
training pool; ReliefF on its first n_bootstrap samples picks the top-m features per action; scaled as
`grid.GridConfig.scaling` says ("none", "bootstrap": the bootstrap set's mean and std, "pool": the
whole pool's; a std below 1e-6 counts as 1); the online SVM with the curiosity band
over the rest of the ordering, `learner.fit_online`; weights `learner.primal`), and saved as a pickle-free
npz (`save_classifiers` / `load_classifiers`).
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.errors import ConfigError, check
from curiojax import learner, relief
from curiojax import physics as ph
from curiojax import scene as sc
from curiojax.featurize import features, n_features
from curiojax.grid import SCALINGS, scale_stats
from curiojax.io import savez_atomic
from curiojax.perception import PerceptionConfig
from curiojax.scanner import scan
from curiojax.scene import RobotConfig, Scene

POLICIES = ("classifier", "forward", "oracle")
CLASSIFIERS_FILE = "classifiers.npz"
CLASSIFIERS_FORMAT = "curiojax-classifiers/1"
TURN_IN_PLACE = -1  # Trajectory.action of a nothing-afforded step
# bumped whenever the loop changes what a run does, so that `compare` never resumes an older run's parts
WANDER_VERSION = 3


# ----------------------------------------------------------------------------------------------
# Classifiers

@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Classifiers:
    """One linear classifier per action, on its own selected features (A actions, m features each).

    index: (A, m) int32 feature indices into the (F,) feature vector. mean, std: (A, m) float32 the
    standardisation of those features (std >= 1e-6 or 1). w: (A, m) float32, b: (A,) float32: the primal
    SVM. An action is afforded when `decision(x) > 0`.
    """

    index: jax.Array
    mean: jax.Array
    std: jax.Array
    w: jax.Array
    b: jax.Array

    def decision(self, x: jax.Array) -> jax.Array:
        """(A,) decision values f(x) of a feature vector x (F,) (margin units)."""
        z = (x[self.index] - self.mean) / self.std
        return jnp.sum(z * self.w, axis=-1) + self.b

    @property
    def n_actions(self) -> int:
        return self.index.shape[0]


def train_classifiers(dataset, key: jax.Array, n_bootstrap: int = 50, tau: float = 0.5, rule: str = "curious",
                      budget: int | None = None, n_select: int = 2500, relief_k: int = 10,
                      svm: learner.SVMConfig = learner.SVMConfig(),
                      scaling: str = "none") -> tuple[Classifiers, dict]:
    """Trains one classifier per action on a dataset's training pool, as in the paper.

    dataset: anything with X_train (n, F) and y_train (A, n) in {0, 1} (`dataset.Dataset`, `grid.LearnData`).
    key: the pool's ordering (shared by the actions, as in `grid`) and the learner's draws.
    n_bootstrap: labelled before the stream; ReliefF runs on them. tau: curiosity threshold (margin units;
    inf: interact with every candidate). rule: `learner.RULES`. budget: stop after this many interactions
    (bootstrap included; None: the whole pool). The paper's controller: tau = 0.5, n_bootstrap = 50; the
    no-curiosity baseline: tau = inf, budget = 400. n_select: m, clipped to F. scaling: as
    `grid.GridConfig.scaling` ("none": mean 0 and std 1 in the Classifiers).

    Returns the Classifiers and a JSON-ready dict of how they were trained (interactions per action,
    whether the budget was reached).
    """
    X = np.asarray(dataset.X_train, np.float32)
    y = np.atleast_2d(np.asarray(dataset.y_train)).astype(np.int32)
    n, d = X.shape
    check(y.shape[1:] == (n,), "y_train", f"of shape (A, {n})", y.shape)
    check(isinstance(n_bootstrap, int) and 2 <= n_bootstrap < n, "n_bootstrap",
           f"an integer in 2..{n - 1} (the pool has {n} candidates)", n_bootstrap)
    check(float(tau) >= 0, "tau", "in [0, inf]", tau)
    check(rule in learner.RULES, "rule", f"one of {sorted(learner.RULES)}", rule)
    check(scaling in SCALINGS, "scaling", f"one of {', '.join(SCALINGS)}", scaling)
    check(budget is None or (isinstance(budget, int) and budget >= 1), "budget", "None or an integer >= 1", budget)
    m = min(int(n_select), d)
    k_perm, k_learn = jax.random.split(key)
    perm = np.asarray(jax.random.permutation(k_perm, n))
    Xp, yp = X[perm], y[:, perm]
    out = {f: [] for f in ("index", "mean", "std", "w", "b")}
    info = {"n_bootstrap": n_bootstrap, "tau": "inf" if math.isinf(tau) else float(tau), "rule": rule,
            "budget": budget, "n_select": m, "relief_k": relief_k, "C": svm.C, "pool": n, "interactions": [],
            "budget_reached": []}
    for a in range(y.shape[0]):
        top = np.asarray(_relief_top(jnp.asarray(Xp[:n_bootstrap]), jnp.asarray(yp[a, :n_bootstrap]), relief_k, m))
        Z = Xp[:, top]
        boot = (np.arange(n) < n_bootstrap).astype(np.float32) / n_bootstrap
        mu, sd = scale_stats(Z, scaling, boot, xp=np)
        Zs = (Z - mu) / sd
        ckpt = None if budget is None else (budget,)
        w, b, res = learner.fit_online(Zs, yp[a], n_bootstrap, tau, rule, jax.random.fold_in(k_learn, a), ckpt, svm)
        if budget is not None:  # the model when the budget-th interaction was learnt (or the final one)
            w, b = learner.primal(res.snapshots[0], yp[a], jnp.asarray(Zs))
            info["budget_reached"].append(bool(res.reached[0]))
            info["interactions"].append(int(min(budget, int(res.interactions))))
        else:
            info["interactions"].append(int(res.interactions))
        for f, v in (("index", top), ("mean", mu), ("std", sd), ("w", w), ("b", b)):
            out[f].append(np.asarray(v))
    c = Classifiers(index=jnp.asarray(np.stack(out["index"]), jnp.int32),
                    mean=jnp.asarray(np.stack(out["mean"]), jnp.float32),
                    std=jnp.asarray(np.stack(out["std"]), jnp.float32),
                    w=jnp.asarray(np.stack(out["w"]), jnp.float32), b=jnp.asarray(np.stack(out["b"]), jnp.float32))
    return c, info


@functools.partial(jax.jit, static_argnums=(2, 3))
def _relief_top(X, y, k, m):
    return relief.top_features(relief.relieff_weights(X, y, None, k), m)


def save_classifiers(classifiers: Classifiers, directory: str | Path, info: dict | None = None,
                     n_feature: int | None = None) -> Path:
    """Writes `directory/classifiers.npz` (no pickles): index, mean, std, w, b, format, info_json."""
    c = jax.tree.map(np.asarray, classifiers)
    return savez_atomic(Path(directory) / CLASSIFIERS_FILE, format=np.array(CLASSIFIERS_FORMAT),
                        index=c.index.astype(np.int32), mean=c.mean.astype(np.float32),
                        std=c.std.astype(np.float32), w=c.w.astype(np.float32), b=c.b.astype(np.float32),
                        n_features=np.int64(-1 if n_feature is None else n_feature),
                        info_json=np.array(json.dumps(info or {}, sort_keys=True)))


def load_classifiers(directory: str | Path) -> tuple[Classifiers, dict]:
    """Reads `directory/classifiers.npz` of `save_classifiers`; ConfigError (one line) if it is missing,
    unreadable or malformed."""
    path = Path(directory) / CLASSIFIERS_FILE
    try:
        f = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ConfigError(f"--classifiers: {path} could not be read as npz ({e.__class__.__name__}); "
                          f"write one with `curiojax wander --out DIR` (then pass DIR/classifiers/curious)") from None
    with f:
        missing = [k for k in ("format", "index", "mean", "std", "w", "b") if k not in f.files]
        check(not missing, f"--classifiers {path}", "a file of save_classifiers", f"missing {missing}")
        check(str(f["format"]) == CLASSIFIERS_FORMAT, f"--classifiers {path} format", repr(CLASSIFIERS_FORMAT),
               str(f["format"]))
        a, m = f["index"].shape
        for k in ("mean", "std", "w"):
            check(f[k].shape == (a, m), f"--classifiers {path}: {k}", f"of shape ({a}, {m})", f[k].shape)
        check(f["b"].shape == (a,), f"--classifiers {path}: b", f"of shape ({a},)", f["b"].shape)
        c = Classifiers(index=jnp.asarray(f["index"], jnp.int32), mean=jnp.asarray(f["mean"]),
                        std=jnp.asarray(f["std"]), w=jnp.asarray(f["w"]), b=jnp.asarray(f["b"]))
        info = json.loads(str(f["info_json"])) if "info_json" in f.files else {}
        info["n_features"] = int(f["n_features"]) if "n_features" in f.files else -1
    return c, info


# ----------------------------------------------------------------------------------------------
# The controller's pieces (pure)

@dataclasses.dataclass(frozen=True)
class WanderConfig:
    """steps: actions per run. physics: the actions and their simulation. perception: the robot's scanner
    and features (its `scene` is unused: the room is an argument). push_threshold: an object moved more
    than this (m) in a step was pushed. turn_tolerance: overlap (m) a nothing-afforded kinematic turn
    in place may have with an object or wall (the robot is often in contact after a stall). resimulate:
    the most re-simulations of an action with the objects it ran into unsimulated forced in;
    overlap_tolerance: the overlap (m) of such an object with the robot's or a moved object's final
    footprint that calls for one (see the module docstring, step 5)."""

    steps: int = 100
    physics: ph.PhysicsConfig = ph.PhysicsConfig()
    perception: PerceptionConfig = PerceptionConfig()
    push_threshold: float = 0.05
    turn_tolerance: float = 0.01
    resimulate: int = 3
    overlap_tolerance: float = 0.005

    def __post_init__(self):
        check(isinstance(self.steps, int) and 1 <= self.steps <= 100_000, "steps", "an integer in [1, 100000]",
               self.steps)
        check(isinstance(self.physics, ph.PhysicsConfig), "physics", "a PhysicsConfig", self.physics)
        check(isinstance(self.perception, PerceptionConfig), "perception", "a PerceptionConfig", self.perception)
        check(0.0 < self.push_threshold <= 1.0, "push_threshold", "in (0, 1] m", self.push_threshold)
        check(0.0 <= self.turn_tolerance <= 0.1, "turn_tolerance", "in [0, 0.1] m", self.turn_tolerance)
        check(isinstance(self.resimulate, int) and 0 <= self.resimulate <= 10, "resimulate",
               "an integer in [0, 10]", self.resimulate)
        check(0.0 <= self.overlap_tolerance <= 0.05, "overlap_tolerance", "in [0, 0.05] m", self.overlap_tolerance)

    @property
    def n_actions(self) -> int:
        return len(self.physics.angles_deg)

    @property
    def n_features(self) -> int:
        return n_features(self.perception.scanner, self.perception.features)


def priority_groups(angles_deg) -> np.ndarray:
    """(A,) int rank of each action's |angle| among the distinct |angles| (0: the smallest, forward)."""
    mags = np.round(np.abs(np.asarray(angles_deg, np.float64)), 6)
    return np.searchsorted(np.unique(mags), mags)


def priority_order(key: jax.Array, angles_deg) -> jax.Array:
    """(A,) action indices in priority order: by increasing |angle| (forward first), actions of equal
    |angle| (a +-turn pair) in a random order drawn from `key`."""
    groups = jnp.asarray(priority_groups(angles_deg), jnp.float32)
    # a uniform jitter in [0, 0.5) only reorders within a group: groups are >= 1 apart
    return jnp.argsort(groups + 0.5 * jax.random.uniform(key, groups.shape)).astype(jnp.int32)


def choose(afforded: jax.Array, order: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The first afforded action in `order`: (any afforded () bool, action index () int32; order[0] when
    none is afforded). afforded: (A,) bool; order: (A,) int32."""
    ok = afforded[order]
    return jnp.any(ok), order[jnp.argmax(ok)]


def failed_from_state(failed: jax.Array, go: jax.Array, chosen: jax.Array, executed: jax.Array,
                      turned: jax.Array) -> jax.Array:
    """(A,) bool: the actions that failed (were chosen and not executed) from the state the next step
    starts in. The step's chosen action joins them when it was not executed; they are forgotten once the
    state changed: an executed action, or a turn in place on a nothing-afforded step (go False, turned)."""
    changed = executed | (~go & turned)
    tried = go & ~executed & (jnp.arange(failed.shape[-1]) == chosen)
    return jnp.where(changed, False, failed | tried)


def _footprint_free(scene: Scene, pose: jax.Array, tolerance: float) -> jax.Array:
    """() bool: the robot's rectangle at pose is inside the walls and overlaps no valid object by more
    than `tolerance` m."""
    robot = RobotConfig()
    hx, hy = 0.5 * robot.length, 0.5 * robot.width
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    corners = jnp.array([[hx, hy], [hx, -hy], [-hx, hy], [-hx, -hy]])
    world = pose[:2] + corners @ jnp.array([[c, s], [-s, c]])
    inside = jnp.all(jnp.abs(world) <= 0.5 * scene.room_size + tolerance)
    fyaw, fhx, fhy, frho = sc.footprint(scene)
    gap = sc.footprints_gap(pose[:2], pose[2], hx, hy, 0.0, scene.xy, fyaw, fhx, fhy, frho)
    return inside & jnp.all((gap >= -tolerance) | ~scene.valid)


def turn_in_place(scene: Scene, pose: jax.Array, key: jax.Array, angle: float,
                  tolerance: float = 0.01) -> tuple[jax.Array, jax.Array]:
    """The nothing-afforded move: pose (3,) after turning in place by `angle` rad to a random side, or to
    the other side if the first is blocked, or the same pose if both are (returns (pose, turned () bool)).
    A side is free when the footprint is free (`tolerance` m of overlap allowed) at 1/3, 2/3 and all of
    the turn."""
    first = jnp.where(jax.random.bernoulli(key), 1.0, -1.0)
    sides = jnp.stack([first, -first])
    frac = jnp.array([1 / 3, 2 / 3, 1.0])
    yaws = pose[2] + sides[:, None] * angle * frac[None]                                  # (2, 3)
    poses = jnp.concatenate([jnp.broadcast_to(pose[:2], (2, 3, 2)), yaws[..., None]], -1)
    free = jax.vmap(jax.vmap(lambda p: _footprint_free(scene, p, tolerance)))(poses).all(-1)   # (2,)
    yaw = jnp.where(free[0], yaws[0, -1], jnp.where(free[1], yaws[1, -1], pose[2]))
    return jnp.stack([pose[0], pose[1], _wrap(yaw)]), jnp.any(free)


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def yaw_of(kind: jax.Array, quat: jax.Array) -> jax.Array:
    """(K,) scene yaw of objects of `kind` (K,) at orientation quat (K, 4) (w, x, y, z): the heading of
    the local x axis, or of the axis (local z) of a lying cylinder; 0 for spheres (as `random_scene`)."""
    w, x, y, z = (quat[..., i] for i in range(4))
    yaw_x = jnp.arctan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))
    yaw_z = jnp.arctan2(2 * (y * z - w * x), 2 * (x * z + w * y))
    return jnp.where(kind == sc.SPHERE, 0.0, jnp.where(kind == sc.LYING_CYLINDER, yaw_z, yaw_x))


def _room_index(ep: ph.Episode, n_slots: int) -> jax.Array:
    """(K,) the room object of each episode slot; inactive slots get n_slots, which a scatter with
    mode="drop" leaves out."""
    return jnp.where(ep.active, ep.index, n_slots)


def apply_outcome(scene: Scene, ep: ph.Episode, out: ph.Outcome) -> Scene:
    """The scene after an episode: each active slot's object (at scene slot ep.index) gets its final
    centre (x, y) and yaw. Inactive slots change nothing."""
    idx = _room_index(ep, scene.n_slots)
    xy = scene.xy.at[idx].set(out.object_pos[:, :2].astype(scene.xy.dtype), mode="drop")
    yaw = scene.yaw.at[idx].set(yaw_of(ep.kind, out.object_quat).astype(scene.yaw.dtype), mode="drop")
    return dataclasses.replace(scene, xy=xy, yaw=yaw)


def simulated_mask(n_slots: int, ep: ph.Episode) -> jax.Array:
    """(N,) bool: the room's objects that the episode simulates (its active slots)."""
    return jnp.zeros(n_slots, bool).at[_room_index(ep, n_slots)].set(True, mode="drop")


def near_robot(scene: Scene, pose: jax.Array, margin: float = 0.02) -> jax.Array:
    """(N,) bool: valid objects whose footprint comes within `margin` (m) of the circle the robot's
    footprint sweeps when it turns in place at `pose`."""
    robot = RobotConfig()
    radius = 0.5 * math.hypot(robot.length, robot.width)
    yaw, hx, hy, rho = sc.footprint(scene)
    gap = sc.footprints_gap(pose[:2], 0.0, 0.0, 0.0, radius, scene.xy, yaw, hx, hy, rho)
    return scene.valid & (gap < margin)


def moved_objects(scene: Scene, ep: ph.Episode, out: ph.Outcome, threshold: float = 1e-3) -> jax.Array:
    """(N,) bool: the room's objects that the episode simulated and moved more than `threshold` (m) on
    the floor."""
    travel = jnp.zeros(scene.n_slots).at[_room_index(ep, scene.n_slots)].set(
        jnp.linalg.norm(out.object_pos[:, :2] - ep.pos[:, :2], axis=-1), mode="drop")
    return simulated_mask(scene.n_slots, ep) & (travel > threshold)


def missed_objects(scene: Scene, ep: ph.Episode, out: ph.Outcome, tolerance: float) -> jax.Array:
    """(N,) bool: valid objects the episode did not simulate that overlap, by more than `tolerance` (m),
    the robot's final footprint, or the final footprint of an object the episode moved by more than
    `tolerance` deeper than that object's footprint overlapped it at the start. Every object rests on the
    floor, so footprints decide; the growth matters for round objects, whose footprints overlap while
    they touch (two spheres of radii r1 and r2 by (sqrt(r1) - sqrt(r2))^2, up to 5 cm)."""
    robot = RobotConfig()
    simulated = simulated_mask(scene.n_slots, ep)
    after = apply_outcome(scene, ep, out)
    yaw, hx, hy, rho = sc.footprint(after)
    pose = out.robot_pose
    robot_gap = sc.footprints_gap(pose[:2], pose[2], 0.5 * robot.length, 0.5 * robot.width, 0.0,
                                  after.xy, yaw, hx, hy, rho)
    moved = moved_objects(scene, ep, out)
    pair = lambda a: a[:, None]

    def gaps(s, fp):
        y, x, h, r = fp
        return sc.footprints_gap(pair(s.xy), pair(y), pair(x), pair(h), pair(r),
                                 s.xy[None], y[None], x[None], h[None], r[None])      # (N, N)
    before, now = gaps(scene, sc.footprint(scene)), gaps(after, (yaw, hx, hy, rho))
    deeper = (now < -tolerance) & (now < jnp.minimum(before, 0.0) - tolerance)
    hit_by_moved = jnp.any(moved[:, None] & deeper, axis=0)
    return scene.valid & ~simulated & ((robot_gap < -tolerance) | hit_by_moved)


def overflows(scene: Scene, force: jax.Array, slots) -> jax.Array:
    """() bool: some kind group has more forced valid objects than `slots` (its `PhysicsConfig.slots`)
    holds, so that no episode can simulate them all."""
    group = ph.kind_group(scene.kind)
    counts = jnp.sum((force & scene.valid)[:, None] & (group[:, None] == jnp.arange(3)), axis=0)
    return jnp.any(counts > jnp.asarray(slots))


# ----------------------------------------------------------------------------------------------
# The loop

@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory:
    """One run of T steps in a room of N object slots (A actions, K simulated slots); leading axes added
    by vmap. Units m, rad.

    poses: (T + 1, 3) robot (x, y, yaw) before each step and at the end. object_xy: (T + 1, N, 2) and
    object_yaw: (T + 1, N): the room before each step and at the end. afforded: (T, A) bool the policy's
    answer per action. action: (T,) int32 executed action, TURN_IN_PLACE (-1) when nothing was afforded.
    no_affordance (nothing afforded, or every afforded action already failed from this state), stuck
    (no_affordance and no free side to turn to), flagged, missed, stalled,
    overflow, contact: (T,) bool; flagged: the chosen action was not executed, because physics flagged its
    episode or because it still ran into objects left out of it after the last re-simulation (missed);
    overflow: missed because one kind's objects to simulate outnumbered its slots.
    first_kind: (T,) int32 kind of the first object touched (-1 none). displacement: (T,) robot travel
    along the action's heading (0 unless an action was executed). distance: (T,) robot (x, y) travel.
    pushed: (T, N) bool objects moved more than push_threshold in the step. valid: (N,) bool; kind: (N,)
    int32 the room's objects.
    """

    poses: jax.Array
    object_xy: jax.Array
    object_yaw: jax.Array
    afforded: jax.Array
    action: jax.Array
    no_affordance: jax.Array
    stuck: jax.Array
    flagged: jax.Array
    missed: jax.Array
    overflow: jax.Array
    stalled: jax.Array
    contact: jax.Array
    first_kind: jax.Array
    displacement: jax.Array
    distance: jax.Array
    pushed: jax.Array
    valid: jax.Array
    kind: jax.Array


def make_wander(config: WanderConfig = WanderConfig(), policy: str = "classifier", rooms: int = 1):
    """Returns `wander(classifiers, scene, pose, key) -> Trajectory`, pure and jitted; `jax.vmap` over
    (scene, pose, key) runs many rooms at once (classifiers: None for the "forward" and "oracle"
    policies, or shared with in_axes None). policy: "classifier", "forward" or "oracle" (static).
    rooms: with physics engine "warp", the most rooms vmapped at once (it sizes Warp's contact buffer).
    Randomness per step t: fold_in(key, t) split into the scan noise, the tie-break of the priority
    order and the side of a nothing-afforded turn, so runs of different policies with one key share them.
    """
    check(policy in POLICIES, "policy", f"one of {', '.join(POLICIES)}", policy)
    pc = config.physics
    angles_deg = pc.angles_deg
    angles = jnp.deg2rad(jnp.asarray(angles_deg, jnp.float32))
    forward = int(np.argmin(np.abs(angles_deg)))
    largest = math.radians(max(abs(a) for a in angles_deg))
    worlds = rooms * (len(angles_deg) if policy == "oracle" else 1) if pc.engine == "warp" else None
    simulate = ph.make_simulator(pc, worlds=worlds)
    threshold = pc.success_fraction * pc.expected
    scanner, feat_cfg = config.perception.scanner, config.perception.features

    def resimulated(scene, pose, angle, force, ep, out, go):
        """(episode, outcome, objects still missed, overflow) after re-simulating with the missed objects
        forced in (only for an action that is to be executed: go). The objects a simulation moved stay
        forced, so that forcing new ones cannot evict them; once a kind's forced objects outnumber its
        slots, no episode holds them all and the loop stops there (overflow)."""
        def check(i, force, ep, out):
            missed = missed_objects(scene, ep, out, config.overlap_tolerance)
            wanted = force | missed | moved_objects(scene, ep, out)
            return i, wanted, ep, out, missed, overflows(scene, wanted, pc.slots)

        def again(c):
            i, force, _, _, _, _ = c
            ep = ph.make_episode(scene, pose, angle, pc, force)
            return check(i + 1, force, ep, simulate(ep))

        _, _, ep, out, missed, overflow = jax.lax.while_loop(
            lambda c: go & (c[0] < config.resimulate) & jnp.any(c[4]) & ~c[5], again, check(0, force, ep, out))
        missed = jnp.any(missed)
        return ep, out, missed, missed & overflow

    def step(classifiers, carry, t, key):
        scene, pose, failed = carry
        k_scan, k_tie, k_turn = jax.random.split(jax.random.fold_in(key, t), 3)
        near = near_robot(scene, pose)
        order = priority_order(k_tie, angles_deg)
        if policy == "classifier":
            x = features(scan(scene, pose, k_scan, scanner), scanner, feat_cfg)
            afforded = classifiers.decision(x) > 0
        elif policy == "forward":
            afforded = jnp.arange(len(angles_deg)) == forward
        else:
            eps = jax.vmap(ph.make_episode, in_axes=(None, None, 0, None, None))(scene, pose, angles, pc, near)
            outs = jax.vmap(simulate)(eps)
            afforded = outs.traversable
        # an action that could not be executed from this very state is not tried again from it
        go, chosen = choose(afforded & ~failed, order)
        if policy == "oracle":  # the chosen action's episode was simulated already
            ep, out = jax.tree.map(lambda a: a[chosen], (eps, outs))
        else:
            ep = ph.make_episode(scene, pose, angles[chosen], pc, near)
            out = simulate(ep)
        ep, out, missed, overflow = resimulated(scene, pose, angles[chosen], near, ep, out, go)
        turned_pose, turned = turn_in_place(scene, pose, k_turn, largest, config.turn_tolerance)
        executed = go & ~out.flagged & ~missed
        moved = apply_outcome(scene, ep, out)
        new_scene = jax.tree.map(lambda a, b: jnp.where(executed, a, b), moved, scene)
        new_pose = jnp.where(executed, out.robot_pose.astype(pose.dtype), jnp.where(go, pose, turned_pose))
        new_pose = new_pose.at[2].set(_wrap(new_pose[2]))
        unchanged = go & ~executed
        new_failed = failed_from_state(failed, go, chosen, executed, turned)
        travel = jnp.zeros(scene.n_slots).at[_room_index(ep, scene.n_slots)].set(out.object_travel, mode="drop")
        rec = dict(afforded=afforded, action=jnp.where(go, chosen, TURN_IN_PLACE).astype(jnp.int32),
                   no_affordance=~go, stuck=~go & ~turned, flagged=unchanged,
                   missed=go & missed, overflow=go & overflow,
                   stalled=executed & (out.displacement < threshold), contact=executed & out.contact,
                   first_kind=jnp.where(executed, out.first_kind, -1).astype(jnp.int32),
                   displacement=jnp.where(executed, out.displacement, 0.0),
                   distance=jnp.linalg.norm(new_pose[:2] - pose[:2]),
                   pushed=executed & (travel > config.push_threshold),
                   pose=pose, xy=scene.xy, yaw=scene.yaw)
        return (new_scene, new_pose, new_failed), rec

    @jax.jit
    def wander(classifiers: Classifiers | None, scene: Scene, pose: jax.Array, key: jax.Array) -> Trajectory:
        pose = jnp.asarray(pose, jnp.float32)
        start = (scene, pose, jnp.zeros(len(angles_deg), bool))
        (scene_t, pose_t, _), rec = jax.lax.scan(lambda c, t: step(classifiers, c, t, key), start,
                                                 jnp.arange(config.steps))
        cat = lambda seq, last: jnp.concatenate([seq, last[None]], 0)
        return Trajectory(poses=cat(rec["pose"], pose_t), object_xy=cat(rec["xy"], scene_t.xy),
                          object_yaw=cat(rec["yaw"], scene_t.yaw), afforded=rec["afforded"], action=rec["action"],
                          no_affordance=rec["no_affordance"], stuck=rec["stuck"], flagged=rec["flagged"],
                          missed=rec["missed"], overflow=rec["overflow"], stalled=rec["stalled"], contact=rec["contact"],
                          first_kind=rec["first_kind"],
                          displacement=rec["displacement"], distance=rec["distance"], pushed=rec["pushed"],
                          valid=scene.valid, kind=scene.kind)

    return wander


def final_scene(scene: Scene, traj: Trajectory) -> Scene:
    """The room at the end of a run (one, unbatched)."""
    return dataclasses.replace(scene, xy=traj.object_xy[-1], yaw=traj.object_yaw[-1])


def metrics(traj: Trajectory, n_actions: int) -> dict:
    """The run's numbers as () or (K,) arrays (jnp; vmap adds a room axis). Counts are over the T steps.

    steps; distance (m, robot x-y travel in all) and distance_per_action; action_counts (A + 1,): per
    action, then nothing-afforded turns in place; no_affordance, stuck, flagged (missed among them, and
    overflow among those); stalls and stalls_per_100 (per 100 steps); stalls_against_objects (the robot touched an object it did not move)
    and its split stalls_by_kind (4,) by the first kind touched, stalls_against_walls; push_events (object
    pushes, summed over steps), pushed_by_kind (4,) of them by kind, objects_pushed (distinct objects
    pushed at least once) and objects_pushed_by_kind (4,). Spheres and lying cylinders are where the
    robot drives through (it cannot drive over anything: 1 cm of ground clearance), so their pushes are
    the 'driven through' counts.
    """
    T = traj.action.shape[-1]
    kinds = jnp.arange(4)
    hist = jnp.sum(traj.action[..., None] == jnp.concatenate([jnp.arange(n_actions), jnp.array([TURN_IN_PLACE])]),
                   axis=-2)
    stall_obj = traj.stalled & (traj.first_kind >= 0)
    kind_hit = traj.first_kind[..., None] == kinds                                        # (T, 4)
    onehot = (traj.kind[..., None] == kinds) & traj.valid[..., None]                      # (N, 4)
    pushes = traj.pushed.astype(jnp.int32)                                                # (T, N)
    ever = jnp.any(traj.pushed, axis=-2)                                                  # (N,)
    stalls = jnp.sum(traj.stalled, -1)
    dist = jnp.sum(traj.distance, -1)
    return dict(
        steps=jnp.full_like(stalls, T), distance=dist, distance_per_action=dist / T, action_counts=hist,
        no_affordance=jnp.sum(traj.no_affordance, -1), stuck=jnp.sum(traj.stuck, -1),
        flagged=jnp.sum(traj.flagged, -1), missed=jnp.sum(traj.missed, -1), overflow=jnp.sum(traj.overflow, -1),
        stalls=stalls,
        stalls_per_100=100.0 * stalls / T,
        stalls_against_objects=jnp.sum(stall_obj, -1),
        stalls_by_kind=jnp.sum(stall_obj[..., None] & kind_hit, -2),
        stalls_against_walls=jnp.sum(traj.stalled & (traj.first_kind < 0), -1),
        push_events=jnp.sum(pushes, (-2, -1)),
        pushed_by_kind=jnp.sum(jnp.sum(pushes, -2)[..., None] * onehot, -2),
        objects_pushed=jnp.sum(ever, -1), objects_pushed_by_kind=jnp.sum(ever[..., None] & onehot, -2))


def metrics_json(m: dict, angles_deg) -> dict:
    """One run's `metrics` (unbatched) as plain JSON: named actions and kinds."""
    kinds = {name: i for i, name in enumerate(sc.KIND_NAMES)}
    h = np.asarray(m["action_counts"])
    out = {k: (float(v) if np.asarray(v).dtype.kind == "f" else int(v)) for k, v in m.items() if np.ndim(v) == 0}
    out["distance"] = round(out["distance"], 4)
    out["distance_per_action"] = round(out["distance_per_action"], 4)
    out["stalls_per_100"] = round(out["stalls_per_100"], 3)
    out["actions_taken"] = {**{f"{a:+g} deg": int(h[i]) for i, a in enumerate(angles_deg)},
                            "turn in place (nothing afforded)": int(h[-1])}
    for key in ("stalls_by_kind", "pushed_by_kind", "objects_pushed_by_kind"):
        out[key] = {name: int(np.asarray(m[key])[i]) for name, i in kinds.items()}
    out["spheres_pushed"] = out["objects_pushed_by_kind"]["sphere"]
    out["lying_cylinders_pushed"] = out["objects_pushed_by_kind"]["lying cylinder"]
    return out


# ----------------------------------------------------------------------------------------------
# Rooms, the comparison

CONTROLLERS = ("curious", "no curiosity, 400", "always forward", "oracle")


def random_rooms(key: jax.Array, rooms: int, scene_config: sc.SceneConfig = sc.SceneConfig()):
    """R random rooms with the robot placed (`scene.place_robot`) and a run key each: (scenes with a
    leading (R,) axis, poses (R, 3), keys (R,)). Room r uses fold_in(key, r) only, so room r is the same
    whatever R."""
    def one(r):
        k_room, k_pose, k_run = jax.random.split(jax.random.fold_in(key, r), 3)
        pose, scene = sc.place_robot(k_pose, sc.random_scene(k_room, scene_config))
        return scene, pose, k_run
    return jax.jit(jax.vmap(one))(jnp.arange(rooms))


def run_rooms(config: WanderConfig, policy: str, classifiers: Classifiers | None, scenes: Scene, poses, keys,
              chunk: int | None = None) -> Trajectory:
    """The wander of `policy` in every room (leading axis R), `chunk` rooms at a time (None: all at once),
    as numpy Trajectory arrays with a leading (R,) axis."""
    r = poses.shape[0]
    chunk = r if chunk is None else max(1, min(chunk, r))
    run = _rooms_runner(config, policy, chunk if config.physics.engine == "warp" else 1)
    parts = []
    for s in range(0, r, chunk):
        idx = jnp.arange(s, min(s + chunk, r))
        if len(idx) < chunk:  # pad the last chunk so that it reuses the compiled batch size
            idx = jnp.concatenate([idx, jnp.full(chunk - len(idx), idx[-1])])
        part = run(classifiers, jax.tree.map(lambda a: a[idx], scenes), poses[idx], keys[idx])
        parts.append(jax.tree.map(lambda a: np.asarray(a)[:min(chunk, r - s)], part))
    return jax.tree.map(lambda *a: np.concatenate(a), *parts)


@functools.lru_cache(maxsize=8)
def _rooms_runner(config: WanderConfig, policy: str, rooms: int = 1):
    """One compiled, room-vmapped wander per (config, policy, rooms): both learned controllers share one.
    rooms: the rooms run at once, needed by physics engine "warp" only (1 otherwise, one compile for all)."""
    return jax.jit(jax.vmap(make_wander(config, policy, rooms), in_axes=(None, 0, 0, 0)))


def _stats(v) -> dict:
    v = np.asarray(v, np.float64)
    return {"mean": round(float(v.mean()), 4), "sd": round(float(v.std(ddof=1)) if v.size > 1 else 0.0, 4),
            "median": round(float(np.median(v)), 4), "per_room": [round(float(x), 4) for x in v]}


def compare(config: WanderConfig, controllers: dict, scenes: Scene, poses, keys, chunk: int | None = None,
            parts: str | Path | None = None) -> dict:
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
        else:
            traj, resumed = run_rooms(config, policy, clf, scenes, poses, keys, chunk), False
            if part is not None:
                savez_atomic(part, **{f.name: getattr(traj, f.name) for f in dataclasses.fields(traj)})
        m = jax.tree.map(np.asarray, jax.vmap(lambda t: metrics(t, config.n_actions))(
            jax.tree.map(jnp.asarray, traj)))
        steps = m["steps"].astype(np.float64)
        per100 = lambda k: 100.0 * m[k] / steps
        out[name] = {
            "policy": policy, "resumed": resumed,
            "stalls_per_100": _stats(m["stalls_per_100"]),
            "distance_per_action": _stats(m["distance_per_action"]),
            "stalls_against_objects_per_100": _stats(per100("stalls_against_objects")),
            "stalls_against_walls_per_100": _stats(per100("stalls_against_walls")),
            "no_affordance_per_100": _stats(per100("no_affordance")),
            "objects_pushed": _stats(m["objects_pushed"]),
            "pooled": {"steps": int(steps.sum()), "stalls": int(m["stalls"].sum()),
                       "stalls_per_100": round(float(100 * m["stalls"].sum() / steps.sum()), 3),
                       "distance_m": round(float(m["distance"].sum()), 3),
                       "distance_per_action": round(float(m["distance"].sum() / steps.sum()), 4),
                       "stalls_by_kind": dict(zip(sc.KIND_NAMES, m["stalls_by_kind"].sum(0).tolist())),
                       "objects_pushed_by_kind": dict(zip(sc.KIND_NAMES, m["objects_pushed_by_kind"].sum(0).tolist())),
                       "no_affordance": int(m["no_affordance"].sum()), "stuck": int(m["stuck"].sum()),
                       "flagged": int(m["flagged"].sum()), "missed": int(m["missed"].sum()),
                       "overflow": int(m["overflow"].sum()),
                       "action_counts": dict(zip([f"{a:+g} deg" for a in config.physics.angles_deg]
                                                 + ["turn in place"], m["action_counts"].sum(0).tolist()))}}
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
    return "\n".join(rows) + "\n"
