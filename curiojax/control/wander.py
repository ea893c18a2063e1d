"""The wandering controller: a priority controller that drives a robot through a cluttered room on its
affordances, each action simulated in physics and the room updated with the outcome (the paper's Fig. 7).

Entry points: `make_wander(config, policy) -> wander(classifiers, scene, pose (3,), key) -> Trajectory`, a
pure, jitted run of `config.steps` steps (m, rad) that `jax.vmap` maps over rooms; `metrics(traj, n_actions)
-> Metrics`, its numbers; `final_scene`, the room at the end. The pieces of a step are pure functions of
their own, tested one by one.

One step (`lax.scan` over steps; carry `WanderState`, record `Step`):

1. **Priority order.** Forward first, then the turns by increasing |angle| (`PhysicsConfig.angles_deg`).
   The two turns of equal |angle| are ordered at random afresh at every step (`priority_order`), so the
   robot has no side bias.
2. **Afforded actions**, by the policy (static; everything else is one code path):
   "classifier": the robot scans (`scanner.scan`, noisy) at its pose in the room as it is now, and each
   action's `Classifiers.decision` on the (F,) features (`featurize.features`) affords it when > 0;
   "forward": only forward is afforded; "oracle": every action is simulated from the current state and
   the true labels (`Outcome.traversable`) afford.
3. **Execution.** The first afforded action in priority order is simulated (`physics.make_episode`,
   `physics.make_simulator`: turn in place, then drive) and the room takes its outcome (`apply_outcome`):
   the robot's pose, and each simulated object's final centre (x, y) and yaw, so that pushed spheres and
   rolled lying cylinders stay where physics left them for every later scan and episode.
4. **Nothing afforded** (`turn_in_place`): the robot turns in place by the largest |angle| of the action
   set to a random side, without driving, and scans again at the next step. An episode always drives after
   its turn, so this turn is kinematic: taken only if the robot's footprint stays inside the walls and off
   every object (`WanderConfig.turn_tolerance` of contact tolerated) at a third, two thirds and all of the
   turn; else the other side is tried; if both are blocked the robot stays (`stuck`).
5. **Objects left out of the episode.** An episode simulates only the K objects nearest the action's
   corridor; objects within the robot's turning circle are forced in first (`near_robot`). An unsimulated
   object that overlaps the robot's final footprint, or the final footprint of an object the episode moved,
   by more than `WanderConfig.overlap_tolerance` is forced in and the action simulated again, at most
   `WanderConfig.resimulate` times (`missed_objects`). The objects a simulation moved stay forced
   (`moved_objects`), so that a forced object cannot evict a pushed one. Once the forced objects of a kind
   group outnumber its slots (`overflows`), no episode holds them all: the step is missed (`overflow`).
   Without this, a pushed object ends up inside one never simulated, and a later episode that simulates
   both starts centimetres deep and is flagged.
6. **Flagged simulations** (`Outcome.flagged`) and actions still missing objects after the last
   re-simulation change nothing: robot and room stay as they were (`flagged`, not a stall). The failed
   action is not chosen again from that unchanged state (`failed_from_state`, remembered until the robot or
   the room changes): the next step takes the next afforded action, or turns in place when none is left.

A **stall** is an executed, unflagged action whose displacement along its heading is below
`success_fraction` x the free-drive distance (`PhysicsConfig`): a contact stopped the robot. It is a stall
*against an object* when the robot touched an object in that episode (`first_kind` tells which kind it
touched first), else against a wall. An object is *pushed* in a step when it moved more than
`WanderConfig.push_threshold` on the floor.

Design: the robot is `config.physics.robot`, passed to every piece that needs its footprint
(`WanderConfig` refuses a perception robot that differs); the carry, the step record and the re-simulation
loop's carry are named pytrees, so that no code reads a tuple by position.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from curiojax import physics as ph
from curiojax.control.classifiers import Classifiers
from curiojax.control.room import (_room_index, _wrap, apply_outcome, missed_objects, moved_objects, near_robot,
                                   overflows, turn_in_place)
from curiojax.infra.errors import check
from curiojax.infra.progress import tick
from curiojax.perception.featurize import features, n_features
from curiojax.perception.batch import PerceptionConfig
from curiojax.perception.scanner import scan
from curiojax.world.scene import Scene

POLICIES = ("classifier", "forward", "oracle")
TURN_IN_PLACE = -1  # Trajectory.action of a nothing-afforded step
# bumped whenever the loop changes what a run does, so that `compare` never resumes an older run's parts
WANDER_VERSION = 3


@dataclasses.dataclass(frozen=True)
class WanderConfig:
    """steps: actions per run. physics: the actions, the robot and their simulation. perception: the
    robot's scanner and features (its `scene` is unused: the room is an argument; its robot must be the
    physics robot). push_threshold: an object moved more than this (m) in a step was pushed.
    turn_tolerance: overlap (m) a nothing-afforded kinematic turn in place may have with an object or wall
    (the robot is often in contact after a stall). resimulate: the most re-simulations of an action with
    the objects it ran into unsimulated forced in; overlap_tolerance: the overlap (m) of such an object
    with the robot's or a moved object's final footprint that calls for one (module docstring, step 5)."""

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
        check(self.perception.robot == self.physics.robot, "perception.robot", "physics.robot (one robot)",
              self.perception.robot)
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


# ----------------------------------------------------------------------------------------------
# The controller's pieces (pure)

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


# ----------------------------------------------------------------------------------------------
# The loop

@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class WanderState:
    """The loop's carry between steps. scene: the room as it is now (N slots). pose: (3,) the robot's
    (x, y, yaw) (m, rad). failed: (A,) bool the actions that could not be executed from this very state."""

    scene: Scene
    pose: jax.Array
    failed: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Step:
    """One step's record (A actions, N object slots; units m, rad). poses (3,), object_xy (N, 2),
    object_yaw (N,): the robot and the room the step starts from. afforded: (A,) bool the policy's answer
    per action. action: () int32 executed action, TURN_IN_PLACE (-1) when nothing was afforded.
    no_affordance (nothing afforded, or every afforded action already failed from this state), stuck
    (no_affordance and no free side to turn to), flagged, missed, overflow, stalled, contact: () bool;
    flagged: the chosen action was not executed, because physics flagged its episode or because it still
    ran into objects left out of it after the last re-simulation (missed); overflow: missed because one
    kind's objects to simulate outnumbered its slots. first_kind: () int32 kind of the first object
    touched (-1 none). displacement: () robot travel along the action's heading (0 unless an action was
    executed). distance: () robot (x, y) travel. pushed: (N,) bool objects moved more than push_threshold.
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


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory(Step):
    """One run of T steps: every `Step` field stacked along a leading (T,) axis, except that the state
    fields poses (T + 1, 3), object_xy (T + 1, N, 2) and object_yaw (T + 1, N) also hold the state at the
    end; valid: (N,) bool and kind: (N,) int32 the room's objects. Leading axes added by vmap."""

    valid: jax.Array
    kind: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Resimulation:
    """The re-simulation loop's carry. tries: () int32 re-simulations so far. force: (N,) bool the objects
    the next episode must hold. episode, outcome: the latest simulation. missed: (N,) bool the objects it
    left out and ran into. overflow: () bool force outnumbers some kind group's slots."""

    tries: jax.Array
    force: jax.Array
    episode: ph.Episode
    outcome: ph.Outcome
    missed: jax.Array
    overflow: jax.Array


def _trajectory(steps: Step, end: WanderState, start: Scene) -> Trajectory:
    """The Trajectory of the stacked Step records (T,), the states closed by the final one."""
    cat = lambda seq, last: jnp.concatenate([seq, last[None]], 0)
    fields = {f.name: getattr(steps, f.name) for f in dataclasses.fields(Step)}
    fields.update(poses=cat(steps.poses, end.pose), object_xy=cat(steps.object_xy, end.scene.xy),
                  object_yaw=cat(steps.object_yaw, end.scene.yaw))
    return Trajectory(**fields, valid=start.valid, kind=start.kind)


def make_wander(config: WanderConfig = WanderConfig(), policy: str = "classifier", rooms: int = 1,
                progress: bool = False):
    """Returns `wander(classifiers, scene, pose, key) -> Trajectory`, pure and jitted; `jax.vmap` over
    (scene, pose, key) runs many rooms at once (classifiers: None for the "forward" and "oracle"
    policies, or shared with in_axes None). policy: "classifier", "forward" or "oracle" (static).
    rooms: with physics engine "warp", the most rooms vmapped at once (it sizes Warp's contact buffer).
    progress: every step of every room advances the open `curiojax.infra.progress` task "wander".
    Randomness per step t: fold_in(key, t) split into the scan noise, the tie-break of the priority
    order and the side of a nothing-afforded turn, so runs of different policies with one key share them.
    """
    check(policy in POLICIES, "policy", f"one of {', '.join(POLICIES)}", policy)
    pc = config.physics
    robot = pc.robot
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
        def checked(tries, force, ep, out):
            missed = missed_objects(scene, ep, out, config.overlap_tolerance, robot)
            wanted = force | missed | moved_objects(scene, ep, out)
            return _Resimulation(tries, wanted, ep, out, missed, overflows(scene, wanted, pc.slots))

        def again(c: _Resimulation) -> _Resimulation:
            ep = ph.make_episode(scene, pose, angle, pc, c.force)
            return checked(c.tries + 1, c.force, ep, simulate(ep))

        def more(c: _Resimulation) -> jax.Array:
            return go & (c.tries < config.resimulate) & jnp.any(c.missed) & ~c.overflow

        end = jax.lax.while_loop(more, again, checked(0, force, ep, out))
        missed = jnp.any(end.missed)
        return end.episode, end.outcome, missed, missed & end.overflow

    def step(classifiers, state: WanderState, t, key) -> tuple[WanderState, Step]:
        scene, pose = state.scene, state.pose
        k_scan, k_tie, k_turn = jax.random.split(jax.random.fold_in(key, t), 3)
        near = near_robot(scene, pose, robot)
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
        go, chosen = choose(afforded & ~state.failed, order)
        if policy == "oracle":  # the chosen action's episode was simulated already
            ep, out = jax.tree.map(lambda a: a[chosen], (eps, outs))
        else:
            ep = ph.make_episode(scene, pose, angles[chosen], pc, near)
            out = simulate(ep)
        ep, out, missed, overflow = resimulated(scene, pose, angles[chosen], near, ep, out, go)
        turned_pose, turned = turn_in_place(scene, pose, k_turn, largest, robot, config.turn_tolerance)
        executed = go & ~out.flagged & ~missed
        moved = apply_outcome(scene, ep, out)
        new_pose = jnp.where(executed, out.robot_pose.astype(pose.dtype), jnp.where(go, pose, turned_pose))
        new = WanderState(scene=jax.tree.map(lambda a, b: jnp.where(executed, a, b), moved, scene),
                          pose=new_pose.at[2].set(_wrap(new_pose[2])),
                          failed=failed_from_state(state.failed, go, chosen, executed, turned))
        travel = jnp.zeros(scene.n_slots).at[_room_index(ep, scene.n_slots)].set(out.object_travel, mode="drop")
        record = Step(poses=pose, object_xy=scene.xy, object_yaw=scene.yaw, afforded=afforded,
                      action=jnp.where(go, chosen, TURN_IN_PLACE).astype(jnp.int32),
                      no_affordance=~go, stuck=~go & ~turned, flagged=go & ~executed,
                      missed=go & missed, overflow=go & overflow,
                      stalled=executed & (out.displacement < threshold), contact=executed & out.contact,
                      first_kind=jnp.where(executed, out.first_kind, -1).astype(jnp.int32),
                      displacement=jnp.where(executed, out.displacement, 0.0),
                      distance=jnp.linalg.norm(new.pose[:2] - pose[:2]),
                      pushed=executed & (travel > config.push_threshold))
        if progress:
            tick("wander", pose[0])   # pose is batched when rooms are vmapped: one tick per room
        return new, record

    @jax.jit
    def wander(classifiers: Classifiers | None, scene: Scene, pose: jax.Array, key: jax.Array) -> Trajectory:
        start = WanderState(scene=scene, pose=jnp.asarray(pose, jnp.float32), failed=jnp.zeros(len(angles_deg), bool))
        end, steps = jax.lax.scan(lambda s, t: step(classifiers, s, t, key), start, jnp.arange(config.steps))
        return _trajectory(steps, end, scene)

    return wander


def final_scene(scene: Scene, traj: Trajectory) -> Scene:
    """The room at the end of a run (one, unbatched)."""
    return dataclasses.replace(scene, xy=traj.object_xy[-1], yaw=traj.object_yaw[-1])
