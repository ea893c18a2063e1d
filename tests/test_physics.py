"""Physics labels: canonical one-object scenes (MJX), MJX against C mj_step, K nearest objects against
all, flags. One MJX compile (one slot per kind) serves the whole module; the rest is C MuJoCo."""
import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from curiojax import physics as ph
from curiojax.infra.errors import ConfigError
from curiojax.world import scene as sc

CFG = ph.PhysicsConfig(slots=(1, 1, 1))
ROBOT_X = -0.8  # the robot starts here facing +x; the room is 3 m, so 2.3 m of floor lie ahead


def one_object(kind, size, gap, yaw=0.0, y=0.0):
    """A room with one object whose footprint starts `gap` m ahead of the robot's front face."""
    size = np.asarray(size, np.float32)
    if kind == sc.BOX:
        ext = size[0] / 2
    elif kind == sc.LYING_CYLINDER:
        ext = abs(math.cos(yaw)) * size[2] / 2 + abs(math.sin(yaw)) * size[0] / 2
    else:
        ext = size[0] / 2
    x = ROBOT_X + 0.225 + gap + ext
    return sc.Scene(kind=jnp.array([kind], jnp.int32), size=jnp.asarray(size)[None], xy=jnp.array([[x, y]]),
                    yaw=jnp.array([yaw], jnp.float32), valid=jnp.array([True]), room_size=jnp.float32(3.0),
                    wall_height=jnp.float32(1.0))


POSE = jnp.array([ROBOT_X, 0.0, 0.0])
# (name, scene, action angle (deg), expected label): the paper's affordances at several sizes and gaps.
CASES = [
    ("sphere 0.12 gap 0.05", one_object(sc.SPHERE, [.12] * 3, 0.05), 0, True),
    ("sphere 0.24 gap 0.20", one_object(sc.SPHERE, [.24] * 3, 0.20), 0, True),
    ("sphere 0.38 gap 0.05", one_object(sc.SPHERE, [.38] * 3, 0.05), 0, True),
    ("box 0.12 gap 0.05", one_object(sc.BOX, [.12, .12, .12], 0.05), 0, False),
    ("box 0.25x0.10x0.38 gap 0.20", one_object(sc.BOX, [.25, .10, .38], 0.20), 0, False),
    ("box 0.38 gap 0.05", one_object(sc.BOX, [.38, .38, .20], 0.05), 0, False),
    ("upright cyl 0.10x0.40 gap 0.05", one_object(sc.CYLINDER, [.10, .10, .40], 0.05), 0, False),
    ("upright cyl 0.30x0.20 gap 0.20", one_object(sc.CYLINDER, [.30, .30, .20], 0.20), 0, False),
    ("lying cyl 0.2x0.35 along gap 0.05", one_object(sc.LYING_CYLINDER, [.2, .2, .35], 0.05, 0.0), 0, False),
    ("lying cyl 0.2x0.35 30deg gap 0.05", one_object(sc.LYING_CYLINDER, [.2, .2, .35], 0.05, math.radians(30)), 0, False),
    ("lying cyl 0.2x0.35 across gap 0.05", one_object(sc.LYING_CYLINDER, [.2, .2, .35], 0.05, math.pi / 2), 0, True),
    ("lying cyl 0.3x0.25 across gap 0.15", one_object(sc.LYING_CYLINDER, [.3, .3, .25], 0.15, math.pi / 2), 0, True),
    # turning first: the object ahead of the +40 deg heading blocks it, the free -40 deg heading is clear
    ("box on the +40 deg path", one_object(sc.BOX, [.3, .3, .3], 0.10, 0.0, 0.40), 40, False),
    ("free -40 deg path", one_object(sc.BOX, [.3, .3, .3], 0.10, 0.0, 0.40), -40, True),
]


def canonical_batch() -> ph.Episode:
    """The canonical cases' episodes, then a wall ahead (3 m and 2 m rooms) and an overlap."""
    eps = [ph.make_episode(s, POSE, jnp.float32(math.radians(a)), CFG) for _, s, a, _ in CASES]
    wall = ph.make_episode(one_object(sc.SPHERE, [.1] * 3, 0.05, 0.0, 1.2), jnp.array([1.0, 0.0, 0.0]),
                           jnp.float32(0.0), CFG)  # 0.275 m from the +x wall, object off the path
    small = one_object(sc.SPHERE, [.1] * 3, 0.05, 0.0, 0.7)
    small = dataclasses.replace(small, room_size=jnp.float32(2.0))
    wall_small = ph.make_episode(small, jnp.array([0.5, 0.0, 0.0]), jnp.float32(0.0), CFG)  # 2 m room: wall 0.275 m ahead
    # an object left overlapping the robot: the contact starts 0.1 m deep and must be flagged
    overlap = ph.make_episode(one_object(sc.BOX, [.3, .3, .3], -0.35), POSE, jnp.float32(0.0), CFG)
    return jax.tree.map(lambda *a: jnp.stack(a), *eps, wall, overlap, wall_small)


@pytest.fixture(scope="module", params=ph.ENGINES + ("c",))
def mjx_outcomes(request):
    """(config, episodes, outcomes) of every canonical case, for each engine: "mjx", "warp" (MuJoCo
    Warp, its own model without mesh twins; skipped without warp-lang) and "c" (the C rollouts of
    `physics.RolloutEngine`, on Warp's model; its config here is the model's)."""
    if request.param == "warp":
        pytest.importorskip("warp")
    cfg = ph.rollout_config(CFG) if request.param == "c" else dataclasses.replace(CFG, engine=request.param)
    n = len(CASES) + 3
    if request.param == "c":
        engine = ph.RolloutEngine(CFG)
        simulate = lambda eps: engine.outcomes(jax.tree.map(np.asarray, eps))   # noqa: E731
    else:
        simulate = jax.jit(jax.vmap(ph.make_simulator(cfg, worlds=n if request.param == "warp" else None)))
    batch = canonical_batch()
    out = jax.tree.map(np.asarray, simulate(batch))
    return cfg, batch, out


def test_canonical_affordances(mjx_outcomes):
    _, _, out = mjx_outcomes
    for i, (name, _, _, want) in enumerate(CASES):
        assert not out.flagged[i], name
        assert bool(out.traversable[i]) == want, (name, out.displacement[i])
    pushed = [i for i, c in enumerate(CASES) if c[3] and "free" not in c[0]]
    assert np.all(out.contact[pushed]) and np.all(out.object_travel[pushed].max(-1) > 0.1)  # pushed away, not missed
    held = [i for i, c in enumerate(CASES) if c[0].startswith(("box", "upright"))]
    assert np.all(out.object_travel[held].max(-1) < 0.05)  # what blocks stays put (a 30 deg cylinder may slide off)
    for i, (name, _, angle, _) in enumerate(CASES):  # straight ahead, the first touch comes after the gap
        if angle == 0:
            gap = float(name.split("gap ")[1])
            assert abs(out.first_travel[i] - gap) < 0.02, (name, out.first_travel[i])
    free = [i for i, c in enumerate(CASES) if c[0].startswith("free")]
    assert np.all(np.isnan(out.first_travel[free])) and np.all(out.first_kind[free] == -1)


def test_wall_blocks_and_overlap_is_flagged(mjx_outcomes):
    _, _, out = mjx_outcomes
    wall, overlap, wall_small = len(CASES), len(CASES) + 1, len(CASES) + 2
    for w in (wall, wall_small):  # the walls follow the room's size
        assert not out.flagged[w] and not out.traversable[w]
        assert 0.2 < out.displacement[w] < 0.3  # it stops at the wall, 0.275 m ahead
    assert out.flagged[overlap] and not out.traversable[overlap]
    kept, dropped = ph.drop_flagged(out)
    assert dropped == int(out.flagged.sum()) >= 1 and len(kept.traversable) == len(out.flagged) - dropped


def test_mjx_matches_c_mj_step(mjx_outcomes):
    """The episode compiled from its own XML (scaled mesh; for warp, plain cylinders) and stepped by C
    gives MJX's label."""
    cfg, batch, out = mjx_outcomes
    for i in range(len(CASES) + 3):
        ref = ph.reference_outcome(jax.tree.map(lambda a: a[i], batch), cfg)
        name = CASES[i][0] if i < len(CASES) else "wall/overlap"
        assert bool(ref.traversable) == bool(out.traversable[i]), name
        assert bool(ref.flagged) == bool(out.flagged[i]), name
        if not out.flagged[i]:
            assert abs(float(ref.displacement) - float(out.displacement[i])) < 0.05, name
            assert int(ref.first_kind) == int(out.first_kind[i]), name
            assert np.isnan(ref.first_travel) == np.isnan(out.first_travel[i]), name
            if not np.isnan(ref.first_travel):
                assert abs(float(ref.first_travel) - float(out.first_travel[i])) < 0.01, name


def test_per_kind_masses_reach_both_engines():
    """rolling_mass makes a sphere too heavy to push: blocked in C mj_step and in MJX (whose compiled
    template then writes each slot's mass per episode), rolled away at the default 40 kg."""
    heavy = dataclasses.replace(CFG, slots=(1, 1, 0), rolling_mass=1000.0)   # an empty box slot: masses differ
    assert heavy.kind_mass == (40.0, 1000.0, 40.0, 1000.0) and not heavy.uniform_mass
    scene = one_object(sc.SPHERE, [.24] * 3, 0.05)
    ep = ph.make_episode(scene, POSE, jnp.float32(0.0), heavy)
    assert not bool(ph.reference_outcome(ep, heavy).traversable)
    assert bool(ph.reference_outcome(ep, dataclasses.replace(heavy, rolling_mass=None)).traversable)
    out = jax.jit(ph.make_simulator(heavy))(ep)
    assert not bool(out.traversable) and not bool(out.flagged) and bool(out.contact)


def test_k_nearest_objects_give_the_labels_of_all_objects():
    """C mj_step with the default slots against all objects of the room, random 100-object rooms (12
    episodes here; 48 of 48 agreed in a longer run, see PhysicsConfig.k_objects)."""
    cfg = ph.PhysicsConfig()
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    scenes = jax.jit(jax.vmap(sc.random_scene))(keys)
    poses, scenes = jax.jit(jax.vmap(sc.place_robot))(jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys), scenes)
    import multiprocessing
    import os
    from curiojax.benchmarks.physics import _c_pair  # (slots label, flagged, all-objects label, flagged)
    jobs = [(jax.tree.map(lambda x: np.asarray(x[r]), scenes), np.asarray(poses[r]), np.float32(math.radians(angle)),
             cfg) for r in range(len(keys)) for angle in (0.0, 20.0, -40.0, 60.0)]
    with multiprocessing.get_context("spawn").Pool(os.cpu_count(), initializer=ph.cpu_worker) as pool:
        res = np.array(pool.map(_c_pair, jobs, chunksize=1))
    assert not res[:, 1].any() and not res[:, 3].any()
    agree = int((res[:, 0] == res[:, 2]).sum())
    assert agree / len(jobs) >= 0.99, (agree, len(jobs))


def test_config_errors():
    with pytest.raises(ConfigError, match="slots"):
        ph.PhysicsConfig(slots=(0, 0, 0))
    with pytest.raises(ConfigError, match="success_fraction"):
        ph.PhysicsConfig(success_fraction=1.5)


def test_label_cli_user_errors(tmp_path, capsys):
    from curiojax.cli import main
    path = tmp_path / "room.json"
    path.write_text('{"room": {"size": 3.0}, "objects": [{"kind": "sphere", "size": [0.2], "xy": [0.5, 0.0]}]}')
    assert main(["label", "--scene", str(path)]) == 2
    assert main(["label", "--scene", str(path), "--pose", "2.0", "0", "0"]) == 2
    assert "--pose must be" in capsys.readouterr().err


def test_label_cli_c_engine_answers_without_compiling_mjx(tmp_path, capsys):
    """`label --engine auto` is C on a CPU: a box right ahead blocks the forward action, the wide turns
    pass it, and the paths picture comes from C's own trace."""
    from curiojax.cli import main
    path = tmp_path / "room.json"
    path.write_text('{"room": {"size": 3.0}, "objects": [{"kind": "box", "size": [0.4, 0.4, 0.4], "xy": [0.55, 0.0]}]}')
    assert main(["label", "--scene", str(path), "--pose", "0", "0", "0", "--out", str(tmp_path / "p.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["engine"] == "c"
    by_angle = {a["angle_deg"]: a for a in out["actions"]}
    assert not by_angle[0.0]["traversable"] and by_angle[0.0]["contact"]
    assert by_angle[60.0]["traversable"] and by_angle[-60.0]["traversable"]
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"


def test_c_engine_trace_follows_the_robot():
    """The C engine's trace (label --out) starts at the pose and ends where its outcome puts the robot,
    and the objects it did not touch stay where they were."""
    cfg = ph.PhysicsConfig()
    scene = sc.Scene(kind=jnp.zeros(1, jnp.int32), size=jnp.full((1, 3), 0.2), xy=jnp.array([[1.0, 1.0]]),
                     yaw=jnp.zeros(1), valid=jnp.ones(1, bool), room_size=jnp.float32(3.0),
                     wall_height=jnp.float32(1.0))
    ep = jax.tree.map(lambda x: np.asarray(x)[None], ph.make_episode(scene, jnp.array([-0.5, 0.0, 0.3]), jnp.float32(0.0), cfg))
    with ph.RolloutEngine(cfg) as engine:
        out, trace = engine.outcomes(ep, trace_every=1)
    assert trace.robot_xy.shape == (1, cfg.n_steps, 2) and trace.object_xy.shape[1:] == (cfg.n_steps, cfg.k_objects, 2)
    assert np.abs(trace.robot_xy[0, -1] - out.robot_pose[0, :2]).max() < 1e-6
    assert np.abs(trace.robot_xy[0, 0] - np.array([-0.5, 0.0])).max() < 0.01
    assert not out.contact[0] and np.abs(trace.object_xy[0, -1] - trace.object_xy[0, 0]).max() < 1e-3


def test_rollout_engine_is_deterministic_over_threads_and_calls():
    """The same episodes give bitwise the same outcomes on one thread or several, in one call or split
    over several in another order: each episode starts from its own full state with a zero warmstart in
    its thread's model copy, whichever thread ran what before."""
    eps = jax.tree.map(np.asarray, canonical_batch())
    n = len(eps.turn)
    with ph.RolloutEngine(CFG, threads=1) as one, ph.RolloutEngine(CFG, threads=2) as two:
        a = one.outcomes(eps)
        tail, head = (two.outcomes(jax.tree.map(lambda x, s=s: x[s], eps)) for s in (slice(5, n), slice(0, 5)))
    b = jax.tree.map(lambda x, y: np.concatenate([x, y]), head, tail)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        assert np.array_equal(x, y, equal_nan=True)
