"""The wandering controller: priority order and tie-breaks, the nothing-afforded turn, the scene update
after physics, the objects an episode left out and ran into (touching round objects, slot overflow, the
failed action not retried), a pushed sphere, the oracle around a box,
vmap over rooms against single runs, the classifiers' file. MJX compiles dominate: one compiled wander
function (the oracle over two rooms at once) serves every physics test, with a box and a sphere slot
only (no cylinder meshes to compile)."""
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from curiojax import control as C, physics as ph
from curiojax.control import comparison
from curiojax.data.config import DataConfig
from curiojax.infra.errors import ConfigError
from curiojax.world import scene as sc

CFG = C.WanderConfig(steps=2, physics=ph.PhysicsConfig(slots=(1, 1, 0)))
ROOM = 2.0
POSE = jnp.array([-0.6, 0.0, 0.0])


def room(objects):
    """A 2 m room of (kind, size (3,), x, y) objects, yaw 0, padded to 3 slots (one shape for all tests)."""
    n = 3
    kind, size, xy = np.zeros(n, np.int32), np.full((n, 3), 0.1, np.float32), np.zeros((n, 2), np.float32)
    valid = np.zeros(n, bool)
    for i, (k, s, x, y) in enumerate(objects):
        kind[i], size[i], xy[i], valid[i] = k, s, (x, y), True
    xy[~valid] = (0.8, 0.8)
    return sc.Scene(kind=jnp.asarray(kind), size=jnp.asarray(size), xy=jnp.asarray(xy),
                    yaw=jnp.zeros(n, jnp.float32), valid=jnp.asarray(valid), room_size=jnp.float32(ROOM),
                    wall_height=jnp.float32(1.0))


# the robot's front face is at x = -0.375; objects start 0.05 m ahead of it
SPHERE_AHEAD = room([(sc.SPHERE, [.24] * 3, -0.375 + 0.05 + 0.12, 0.0)])
BOX_AHEAD = room([(sc.BOX, [.3, .3, .3], -0.375 + 0.05 + 0.15, 0.0)])
# boxes hugging both long sides and the front: no action is traversable and no turn in place is free
BOXED_IN = room([(sc.BOX, [.3, .6, .3], -0.375 + 0.005 + 0.15, 0.0),
                 (sc.BOX, [.5, .2, .3], -0.6, 0.165 + 0.005 + 0.1),
                 (sc.BOX, [.5, .2, .3], -0.6, -0.165 - 0.005 - 0.1)])
# two spheres in line ahead: the near one (in the robot's turning circle, so forced) is pushed into the far
# one, and the single sphere slot cannot hold both
IN_LINE = room([(sc.SPHERE, [.24] * 3, -0.375 + 0.05 + 0.12, 0.0), (sc.SPHERE, [.24] * 3, 0.055, 0.0)])
KEY = jax.random.key(3)


def stack(*trees):
    return jax.tree.map(lambda *a: jnp.stack(a), *trees)


@pytest.fixture(scope="module")
def oracle_rooms():
    """The oracle wander vmapped over two rooms: the one MJX compile of this module (~40 s on 2 cores)."""
    run = C._rooms_runner(CFG, "oracle")  # the one compare() uses: its test below reuses this compile
    return lambda scenes, keys: run(None, stack(*scenes), jnp.stack([POSE] * len(scenes)), jnp.stack(keys))


@pytest.fixture(scope="module")
def runs(oracle_rooms):
    """(sphere ahead, box ahead) in one batch, (boxed in, sphere ahead) in another, each room r of a batch
    with its own key; Trajectories as numpy, per room."""
    k1, k2 = KEY, jax.random.key(5)
    first = jax.tree.map(np.asarray, oracle_rooms((SPHERE_AHEAD, BOX_AHEAD), (k1, k2)))
    second = jax.tree.map(np.asarray, oracle_rooms((BOXED_IN, SPHERE_AHEAD), (k2, k1)))
    third = jax.tree.map(np.asarray, oracle_rooms((IN_LINE, BOX_AHEAD), (k1, k2)))
    one = lambda t, r: jax.tree.map(lambda a: a[r], t)
    return {"sphere": one(first, 0), "box": one(first, 1), "boxed_in": one(second, 0), "sphere_again": one(second, 1),
            "in_line": one(third, 0)}


def test_priority_order_and_tie_breaks():
    angles = CFG.physics.angles_deg
    orders = np.stack([np.asarray(C.priority_order(jax.random.key(i), angles)) for i in range(200)])
    mags = np.abs(np.asarray(angles))[orders]
    assert (orders[:, 0] == 0).all()                                  # forward first
    assert (np.diff(mags, axis=1) >= 0).all()                         # then by increasing |angle|
    for pair in ((1, 2), (3, 4), (5, 6)):                             # each +- pair in both orders, ~half each
        first_plus = np.mean([list(o).index(pair[0]) < list(o).index(pair[1]) for o in orders])
        assert 0.35 < first_plus < 0.65
    order = jnp.array([0, 2, 1, 4, 3, 6, 5])
    assert [bool(v) if i == 0 else int(v) for i, v in enumerate(C.choose(jnp.array([0, 1, 1, 0, 0, 0, 0], bool), order))] \
        == [True, 2]
    go, a = C.choose(jnp.zeros(7, bool), order)
    assert not bool(go) and int(a) == 0
    # failed actions are remembered while the state stays the same, a stuck step included
    none, t, f = jnp.zeros(7, bool), jnp.bool_(True), jnp.bool_(False)
    failed = C.failed_from_state(none, t, jnp.int32(2), f, f)                  # action 2 not executed
    np.testing.assert_array_equal(failed, none.at[2].set(True))
    np.testing.assert_array_equal(C.failed_from_state(failed, f, jnp.int32(0), f, f), failed)       # stuck
    np.testing.assert_array_equal(C.failed_from_state(failed, t, jnp.int32(4), f, t), failed.at[4].set(True))
    assert not C.failed_from_state(failed, f, jnp.int32(0), f, t).any()        # turned in place
    assert not C.failed_from_state(failed, t, jnp.int32(4), t, t).any()        # executed


def test_nothing_afforded_turns_in_place_or_stays():
    open_room = room([])
    sides = []
    for i in range(20):
        pose, turned = C.turn_in_place(open_room, POSE, jax.random.key(i), math.radians(60))
        assert bool(turned) and np.allclose(pose[:2], POSE[:2])
        sides.append(round(math.degrees(float(pose[2]))))
    assert set(sides) == {60, -60}
    # one side blocked by a box beside the robot's front-left corner: always the other side
    left = room([(sc.BOX, [.2, .2, .3], -0.40, 0.3)])
    for i in range(10):
        pose, turned = C.turn_in_place(left, POSE, jax.random.key(i), math.radians(60))
        assert bool(turned) and round(math.degrees(float(pose[2]))) == -60
    pose, turned = C.turn_in_place(BOXED_IN, POSE, jax.random.key(0), math.radians(60))
    assert not bool(turned) and np.allclose(pose, POSE)


def test_scene_update_writes_back_moved_objects():
    scene = room([(sc.BOX, [.2, .2, .2], 0.0, 0.0), (sc.LYING_CYLINDER, [.2, .2, .3], 0.5, 0.0)])
    ep = ph.make_episode(scene, POSE, jnp.float32(0.0), CFG.physics)
    assert bool(ep.active[0]) and not bool(ep.active[1]) and int(ep.index[0]) == 0   # box slot; no cylinder slot
    yaw = 0.4
    out = ph.Outcome(traversable=True, displacement=0.6, lateral=0.0, contact=True, first_kind=0, first_travel=0.1,
                     flagged=False, object_travel=jnp.array([0.3, 0.0]), robot_pose=jnp.zeros(3),
                     object_pos=jnp.array([[0.3, 0.1, 0.1], [9.0, 9.0, 9.0]]),
                     object_quat=jnp.array([[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)], [1.0, 0, 0, 0]]),
                     sim_time=2.8)
    new = C.apply_outcome(scene, ep, out)
    assert np.allclose(new.xy[0], [0.3, 0.1]) and np.isclose(float(new.yaw[0]), yaw, atol=1e-6)
    assert np.allclose(new.xy[1:], scene.xy[1:]) and np.allclose(new.yaw[1:], scene.yaw[1:])  # inactive: kept
    # a lying cylinder rolled about its own axis (local z) keeps its yaw, the axis direction
    lying = dataclasses.replace(scene, yaw=scene.yaw.at[1].set(0.7))
    roll = jnp.array([[math.cos(1.0), -math.sin(1.0), 0], [math.sin(1.0), math.cos(1.0), 0], [0, 0, 1]])
    q = ph._quat_of(sc.rotation(lying)[1] @ roll)
    assert np.isclose(float(C.yaw_of(jnp.array([sc.LYING_CYLINDER]), q[None])[0]), 0.7, atol=1e-5)
    assert np.isclose(float(C.yaw_of(jnp.array([sc.BOX]), ph._quat_of(sc.rotation(lying)[0])[None])[0]), 0.0,
                      atol=1e-6)


def test_objects_left_out_of_an_episode_are_found_and_forced_in():
    """With one box slot, the box nearer the path is simulated and the other left out. An outcome that
    moves the simulated box onto the other one, or leaves the robot on it, names the left-out box as
    missed. Forced, that box takes the slot."""
    near_box, far_box = (sc.BOX, [.2, .2, .2], 0.0, 0.0), (sc.BOX, [.2, .2, .2], 0.2, 0.45)
    scene = room([near_box, far_box])
    ep = ph.make_episode(scene, POSE, jnp.float32(0.0), CFG.physics)
    assert bool(ep.active[0]) and int(ep.index[0]) == 0                    # the box on the path
    tol = C.WanderConfig().overlap_tolerance

    def outcome(box_xy, robot_pose):
        return ph.Outcome(traversable=True, displacement=0.6, lateral=0.0, contact=True, first_kind=0,
                          first_travel=0.1, flagged=False, object_travel=jnp.zeros(2), robot_pose=jnp.asarray(robot_pose),
                          object_pos=jnp.array([[*box_xy, 0.1], [9.0, 9.0, 9.0]]),
                          object_quat=jnp.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]]), sim_time=2.8)

    clear = C.missed_objects(scene, ep, outcome((0.2, 0.0), (-0.3, 0.0, 0.0)), tol)
    pushed_into = C.missed_objects(scene, ep, outcome((0.2, 0.3), (-0.3, 0.0, 0.0)), tol)   # 5 cm deep
    driven_into = C.missed_objects(scene, ep, outcome((0.0, 0.0), (0.2, 0.2, 0.0)), tol)
    assert not clear.any()
    np.testing.assert_array_equal(pushed_into, [False, True, False])
    np.testing.assert_array_equal(driven_into, [False, True, False])
    forced = ph.make_episode(scene, POSE, jnp.float32(0.0), CFG.physics, pushed_into)
    assert bool(forced.active[0]) and int(forced.index[0]) == 1
    np.testing.assert_array_equal(C.simulated_mask(scene.n_slots, forced), [False, True, False])
    # the robot's turning circle reaches the box 5 cm ahead of its front face, not the one 0.45 m aside
    np.testing.assert_array_equal(C.near_robot(room([(sc.BOX, [.2, .2, .2], -0.375 + 0.05 + 0.1, 0.0),
                                                     far_box]), POSE), [True, False, False])


def test_touching_round_objects_and_slot_overflow():
    """Two touching spheres of radii 0.05 and 0.2 m: their floor footprints overlap by
    (sqrt(0.2) - sqrt(0.05))^2 = 5 cm from the start. The simulated small one moving 1 cm along the big
    one is no miss; 2 cm into it is. Forcing both spheres overflows the one sphere slot."""
    small, big = (sc.SPHERE, [.1] * 3, 0.0, 0.0), (sc.SPHERE, [.4] * 3, 0.0, 2 * math.sqrt(0.05 * 0.2))
    scene = room([small, big])
    ep = ph.make_episode(scene, POSE, jnp.float32(0.0), CFG.physics)
    assert bool(ep.active[1]) and int(ep.index[1]) == 0                    # the sphere slot holds the small one
    tol = C.WanderConfig().overlap_tolerance

    def outcome(xy):
        return ph.Outcome(traversable=True, displacement=0.6, lateral=0.0, contact=True, first_kind=1,
                          first_travel=0.1, flagged=False, object_travel=jnp.zeros(2), robot_pose=POSE,
                          object_pos=jnp.array([[9.0, 9.0, 9.0], [*xy, 0.05]]),
                          object_quat=jnp.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]]), sim_time=2.8)

    along, into = outcome((0.01, 0.0)), outcome((0.0, 0.02))
    np.testing.assert_array_equal(C.moved_objects(scene, ep, along), [True, False, False])
    assert not C.missed_objects(scene, ep, along, tol).any()
    np.testing.assert_array_equal(C.missed_objects(scene, ep, into, tol), [False, True, False])
    slots = CFG.physics.slots
    assert bool(C.overflows(scene, jnp.array([True, True, False]), slots))
    assert not bool(C.overflows(scene, jnp.array([True, False, True]), slots))   # slot 2 is an invalid pad
    assert not bool(C.overflows(room([small, (sc.BOX, [.2] * 3, 0.5, 0.0)]), jnp.ones(3, bool), slots))


def test_an_overflowing_action_is_not_executed_nor_tried_again(runs):
    """Forward pushes the near sphere into the far one, which no episode of one sphere slot can hold
    with it: the step is missed (overflow) and changes nothing, and the next step, from the same state,
    takes another action."""
    t = runs["in_line"]
    assert int(t.action[0]) == 0 and bool(t.afforded[0, 0])
    assert bool(t.missed[0]) and bool(t.overflow[0]) and bool(t.flagged[0]) and not bool(t.stalled[0])
    np.testing.assert_array_equal(t.poses[1], t.poses[0])
    np.testing.assert_array_equal(t.object_xy[1], t.object_xy[0])
    assert int(t.action[1]) != 0
    m = C.metrics(jax.tree.map(jnp.asarray, t), CFG.n_actions)
    assert int(m.overflow) >= 1 and int(m.missed) >= int(m.overflow)


def test_oracle_pushes_a_sphere_avoids_a_box_and_turns_when_boxed_in(runs):
    t = runs["sphere"]
    assert int(t.action[0]) == 0 and bool(t.afforded[0, 0])           # forward is traversable: the sphere rolls
    assert bool(t.pushed[0, 0]) and float(t.object_xy[1, 0, 0] - t.object_xy[0, 0, 0]) > 0.1
    assert float(t.poses[1, 0] - t.poses[0, 0]) > 0.7 * CFG.physics.expected and not bool(t.stalled[0])
    assert np.allclose(t.object_xy[1, 1:], t.object_xy[0, 1:])        # empty slots untouched
    m = C.metrics(jax.tree.map(jnp.asarray, t), CFG.n_actions)
    assert int(m.objects_pushed_by_kind[sc.SPHERE]) == 1 and int(m.push_events) >= 1

    t = runs["box"]
    assert not bool(t.afforded[0, 0])                                 # forward blocked by the box
    assert int(t.action[0]) != 0 and not t.stalled.any() and not t.flagged.any() and not t.missed.any()
    assert np.allclose(t.object_xy[-1], t.object_xy[0], atol=0.02)    # the box was never pushed
    assert float(t.distance.sum()) > 0.5

    t = runs["boxed_in"]
    assert not t.afforded.any() and (t.action == C.TURN_IN_PLACE).all()
    assert t.stuck.all() and np.allclose(t.poses[-1], POSE)
    m = C.metrics(jax.tree.map(jnp.asarray, t), CFG.n_actions)
    assert int(m.no_affordance) == CFG.steps and int(m.action_counts[-1]) == CFG.steps and int(m.stalls) == 0


def test_oracle_with_warp_physics_takes_the_same_actions(runs):
    """The oracle's wander with MuJoCo Warp physics (its own model, `PhysicsConfig.engine` "warp") in the
    sphere and box rooms: the same afforded actions, choices and outcomes as with MJX-JAX."""
    pytest.importorskip("warp")
    cfg = dataclasses.replace(CFG, physics=dataclasses.replace(CFG.physics, engine="warp"))
    traj = C.run_rooms(cfg, "oracle", None, stack(SPHERE_AHEAD, BOX_AHEAD), jnp.stack([POSE, POSE]),
                       jnp.stack([KEY, jax.random.key(5)]))
    for r, name in enumerate(("sphere", "box")):
        want = runs[name]
        for field in ("afforded", "action", "stalled", "pushed", "flagged", "missed", "overflow"):
            np.testing.assert_array_equal(getattr(traj, field)[r], getattr(want, field), err_msg=f"{name} {field}")
        np.testing.assert_allclose(traj.poses[r], want.poses, atol=0.02, err_msg=name)


def test_vmapped_rooms_run_independently(runs):
    """A room's run does not depend on the other rooms of its batch or its place in it: the sphere room
    with the same key, first beside the box room, then second beside the boxed-in room. (Against an
    unbatched run this would need a second MJX compile, ~40 s more.)"""
    a, b = runs["sphere"], runs["sphere_again"]
    for name in ("poses", "object_xy", "object_yaw", "displacement"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-5, err_msg=name)
    for name in ("action", "afforded", "stalled", "pushed", "no_affordance"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_compare_saves_each_controller_and_resumes(runs, tmp_path, monkeypatch):
    """compare() saves each controller's trajectories as it finishes and, run again, reads them back instead
    of simulating (an interrupted comparison loses nothing); the summary is the same either way."""
    scenes, poses = stack(SPHERE_AHEAD, BOX_AHEAD), jnp.stack([POSE, POSE])
    keys = jnp.stack([KEY, jax.random.key(5)])
    ctrl = {"oracle": ("oracle", None)}
    first = C.compare(CFG, ctrl, scenes, poses, keys, parts=tmp_path)
    assert (tmp_path / "oracle.npz").exists() and not first["oracle"]["resumed"]
    assert first["oracle"]["pooled"]["steps"] == 2 * CFG.steps
    assert first["oracle"]["objects_pushed"]["per_room"][0] >= 1  # the sphere room: the sphere was pushed
    fig7 = C.compare_table(first).split("\n\n")[1].splitlines()   # Fig. 7's counts: the sphere driven through
    assert fig7[0].startswith("| controller | spheres pushed |") and len(fig7) == 3
    spheres = int(fig7[2].split("|")[2])
    assert spheres == first["oracle"]["pooled"]["objects_pushed_by_kind"]["sphere"] >= 1

    def no_simulation(*a, **k):
        raise AssertionError("a saved controller was simulated again")
    monkeypatch.setattr(comparison, "run_rooms", no_simulation)
    again = C.compare(CFG, ctrl, scenes, poses, keys, parts=tmp_path)
    assert again["oracle"]["resumed"]
    assert {k: v for k, v in again["oracle"].items() if k != "resumed"} == \
        {k: v for k, v in first["oracle"].items() if k != "resumed"}


def test_classifiers_decide_and_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    n, d = 80, 30
    X = rng.normal(size=(n, d)).astype(np.float32)
    y = np.stack([(X[:, a] > 0).astype(np.int32) for a in range(7)])          # action a: feature a decides
    data = type("D", (), {"X_train": X, "y_train": y})()
    clf, info = C.train_classifiers(data, jax.random.key(0), n_bootstrap=20, tau=0.5, n_select=5)
    base, base_info = C.train_classifiers(data, jax.random.key(0), n_bootstrap=20, tau=math.inf, budget=30, n_select=5)
    assert clf.index.shape == (7, 5) and base_info["interactions"] == [30] * 7 and all(base_info["budget_reached"])
    assert all(int(np.asarray(clf.index[a, 0])) == a for a in range(7))  # ReliefF finds the deciding feature
    f = jax.vmap(clf.decision)(jnp.asarray(X))                               # (n, A)
    assert np.mean((np.asarray(f) > 0) == (y.T == 1)) > 0.9
    C.save_classifiers(clf, tmp_path, info, d)
    back, info2 = C.load_classifiers(tmp_path)
    for name in ("index", "mean", "std", "w", "b"):
        np.testing.assert_array_equal(getattr(back, name), getattr(clf, name))
    assert info2["n_features"] == d and info2["tau"] == 0.5
    with pytest.raises(ConfigError, match="classifiers"):
        C.load_classifiers(tmp_path / "missing")
    with pytest.raises(ConfigError, match="policy"):
        C.make_wander(CFG, "random")
    with pytest.raises(ConfigError, match="steps"):
        C.WanderConfig(steps=0)


def test_wander_refuses_bad_slots_in_one_line(tmp_path, capsys):
    from curiojax import cli
    for slots in (["0", "0", "0"], ["4", "70", "6"]):
        assert cli.main(["wander", "--slots", *slots, "--out", str(tmp_path / "w")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--slots" in err[0] and "[0, 64]" in err[0]
    assert not (tmp_path / "w").exists()


def test_wander_world_comes_from_a_sweep_file(tmp_path, capsys):
    """--world: the rooms, start poses and masses of a sweep file's [data]; a bad [data] key is one line."""
    import argparse
    from curiojax import cli
    from curiojax.commands import wander
    world = tmp_path / "w.toml"
    world.write_text("[data]\ndensity = 2.0\nroom_size = 3.0\nturn_clearance = 0.35\nrolling_mass = 10.0\n"
                     "train_poses = 7\n")
    got = wander._world(argparse.Namespace(world=str(world), objects=100, room_size=3.0))
    assert {"density": 2.0, "room_size": 3.0, "turn_clearance": 0.35, "rolling_mass": 10.0}.items() <= got.items()
    assert "objects" not in got
    room = DataConfig(**got)
    assert room.objects == 18 and room.physics.rolling_mass == 10.0 and room.physics.robot.turn_clearance == 0.35
    world.write_text("[data]\nrolling_mass = -1.0\n")
    assert cli.main(["wander", "--world", str(world), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rolling_mass" in err[0] and not (tmp_path / "o").exists()
