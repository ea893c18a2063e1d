"""The geometric oracle (`curiojax.audit.oracle`): canonical one-object rooms, each checked against C
`mj_step` too, and its agreement with C physics on random rooms. No MJX compile; C takes ~50 ms an episode."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from curiojax import physics as ph
from curiojax.audit.oracle import BLOCKER, FREE, PUSH, WALL, oracle_outcomes, robot_wall_gaps
from curiojax.world import scene as sc

CFG = ph.PhysicsConfig()
ROBOT_X = -0.8   # the robot starts here facing +x in a 3 m room, as in tests/test_physics.py
FRONT = ROBOT_X + 0.5 * CFG.robot.length
POSE = np.array([ROBOT_X, 0.0, 0.0], np.float32)
FAR = (sc.SPHERE, [.1] * 3, (-1.3, -1.3), 0.0)  # a small sphere in a corner, off every path


def room(*objects):
    """A 3 m room of two slots (one compile serves every case): (kind, size, (x, y), yaw) each; unused invalid."""
    n = len(objects)
    objects = list(objects) + [FAR] * (2 - n)   # an empty room holds FAR, invalid slots too
    return sc.Scene(kind=jnp.array([o[0] for o in objects], jnp.int32),
                    size=jnp.array([o[1] for o in objects], jnp.float32), xy=jnp.array([o[2] for o in objects], jnp.float32),
                    yaw=jnp.array([o[3] for o in objects], jnp.float32), valid=jnp.array([True, n == 2]),
                    room_size=jnp.float32(3.0), wall_height=jnp.float32(1.0))


def ahead(kind, size, gap, yaw=0.0, y=0.0):
    """An object whose footprint starts `gap` m ahead of the robot's front face (as test_physics.one_object)."""
    ext = (abs(math.cos(yaw)) * size[2] + abs(math.sin(yaw)) * size[0]) / 2 if kind == sc.LYING_CYLINDER else size[0] / 2
    return (kind, size, (FRONT + gap + ext, y), yaw)


def polar(kind, size, deg, r):
    """An object centred r m from the robot's centre at `deg` from its heading."""
    return (kind, size, (ROBOT_X + r * math.cos(math.radians(deg)), r * math.sin(math.radians(deg))), 0.0)


def wall_pose(deg):
    """A pose 5 cm from the +x wall, heading `deg` off the wall's normal."""
    yaw = math.radians(deg)
    ext = 0.5 * (CFG.robot.length * math.cos(yaw) + CFG.robot.width * math.sin(yaw))
    return np.array([1.5 - ext - 0.05, 0.3, yaw], np.float32)


# (name, scene, pose, action (deg), traversable, the oracle's reason): C mj_step must agree on the label
CASES = [
    ("nothing ahead", room(), POSE, 0, True, FREE),
    ("box 0.3 m ahead", room(ahead(sc.BOX, [.2, .2, .2], 0.30)), POSE, 0, False, BLOCKER),
    ("sphere ahead", room(ahead(sc.SPHERE, [.24] * 3, 0.10)), POSE, 0, True, FREE),
    ("lying cylinder across", room(ahead(sc.LYING_CYLINDER, [.2, .2, .35], 0.05, math.pi / 2)), POSE, 0, True, FREE),
    ("lying cylinder along", room(ahead(sc.LYING_CYLINDER, [.2, .2, .35], 0.05)), POSE, 0, False, BLOCKER),
    ("upright cylinder", room(ahead(sc.CYLINDER, [.2, .2, .3], 0.10)), POSE, 0, False, BLOCKER),
    # the box lies beyond the robot's 0.42 m but in the pushed sphere's way: the sphere cannot roll away
    ("box behind a sphere", room(ahead(sc.SPHERE, [.2] * 3, 0.05), ahead(sc.BOX, [.3, .3, .3], 0.45)), POSE, 0,
     False, PUSH),
    ("wall 0.3 m ahead", room(), np.array([1.5 - 0.3 - 0.225, 0.0, 0.0], np.float32), 0, False, WALL),
    ("box beside the path", room(ahead(sc.BOX, [.2, .2, .2], 0.10, 0.0, 0.32)), POSE, 0, True, FREE),
    # the front-left corner turning +60 deg runs into the box (which stands on the 60 deg path too)
    ("box hit turning, +60", room(polar(sc.BOX, [.2, .2, .2], 80, 0.33)), POSE, 60, False, BLOCKER),
    ("box hit turning, 0", room(polar(sc.BOX, [.2, .2, .2], 80, 0.33)), POSE, 0, True, FREE),
    # a box behind-right stalls the +60 turn (back corner) at ~40 deg, and physics drives on along 60 deg
    ("turn stalled behind, +60", room(polar(sc.BOX, [.16, .16, .2], -125, 0.32)), POSE, 60, True, FREE),
    # a wall met 70 deg off head-on: the robot slides along it; 20 deg off: it stops
    ("wall glancing 70 deg", room(), wall_pose(70), 0, True, FREE),
    ("wall at 20 deg", room(), wall_pose(20), 0, False, WALL),
]


@pytest.fixture(scope="module")
def c_outcomes():
    return [ph.reference_outcome(ph.make_episode(s, jnp.asarray(p), jnp.float32(math.radians(a)), CFG), CFG)
            for _, s, p, a, _, _ in CASES]


def oracle_of(scene, pose, angle, **kw):
    out = oracle_outcomes(scene, pose[None], np.ones((1, scene.n_slots), bool), CFG, **kw)
    i = CFG.angles_deg.index(angle)
    return bool(out.traversable[i, 0]), int(out.reason[i, 0])


@pytest.mark.parametrize("i", range(len(CASES)), ids=[c[0] for c in CASES])
def test_canonical_case_matches_c(i, c_outcomes):
    name, scene, pose, angle, want, reason = CASES[i]
    ref = c_outcomes[i]
    assert not bool(ref.flagged), name
    assert bool(ref.traversable) == want, (name, float(ref.displacement))
    assert oracle_of(scene, pose, angle) == (want, reason), name


def test_plain_rules():
    """slide=False and turn_stall=False: every contact blocks, a turn contact included."""
    plain = dict(slide=False, jam_deg=90.0, turn_stall=False)
    for name in ("wall glancing 70 deg", "turn stalled behind, +60", "box hit turning, +60"):
        _, scene, pose, angle, _, _ = next(c for c in CASES if c[0] == name)
        assert not oracle_of(scene, pose, angle, **plain)[0], name
    _, scene, pose, angle, _, _ = CASES[0]
    assert oracle_of(scene, pose, angle, **plain) == (True, FREE)


def test_candidates_and_walls():
    """The result does not depend on how many candidates are tested first (more are taken when needed);
    robot_wall_gaps' minimum is scene.walls_gap; present clears objects."""
    _, scene, pose, _, _, _ = CASES[6]
    one = oracle_outcomes(scene, pose[None], np.ones((1, 2), bool), CFG, candidates=1)
    assert not one.traversable[0, 0] and one.reason[0, 0] == PUSH
    gone = oracle_outcomes(scene, pose[None], np.array([[True, False]]), CFG)   # the box taken away
    assert gone.traversable[0, 0] and gone.first_kind[0, 0] == sc.SPHERE
    for p in (wall_pose(20), wall_pose(70), POSE, np.array([1.1, -1.0, 2.0], np.float32)):
        g = robot_wall_gaps(jnp.asarray(p[:2]), jnp.asarray(p[2]), 0.225, 0.165, 1.5)
        assert abs(float(g.min()) - float(sc.walls_gap(scene, jnp.asarray(p)))) < 1e-6


def test_agreement_with_c_on_random_rooms():
    """30 random 30-object rooms, one pose each, 7 actions: the oracle's labels against C mj_step's (the
    rollout engine of `[data] engine = "c"`)."""
    @jax.jit
    def rooms(keys):
        scenes = jax.vmap(lambda k: sc.random_scene(k, sc.SceneConfig(n_objects=30)))(keys)
        poses, cleared = jax.vmap(sc.place_robot)(jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys), scenes)
        angles = jnp.deg2rad(jnp.asarray(CFG.angles_deg, jnp.float32))
        eps = jax.vmap(lambda s, p: jax.vmap(lambda a: ph.make_episode(s, p, a, CFG))(angles))(cleared, poses)
        return scenes, poses, cleared, eps

    keys = jax.random.split(jax.random.PRNGKey(20), 30)
    scenes, poses, cleared, eps = rooms(keys)
    with ph.RolloutEngine(CFG) as engine:   # C mj_step as the datasets' CPU engine runs it
        ref = engine.outcomes(jax.tree.map(np.asarray, eps))                  # (rooms, A)
    oracle = np.stack([oracle_outcomes(jax.tree.map(lambda x: x[r], scenes), np.asarray(poses[r])[None],
                                       np.asarray(cleared.valid[r])[None], CFG).traversable[:, 0]
                       for r in range(len(keys))])                           # (rooms, A)
    ok = ~ref.flagged
    agree = float((oracle == ref.traversable)[ok].mean())
    by_kind = {}
    for k in range(-1, 4):
        m = ok & (ref.first_kind == k)
        by_kind["none" if k < 0 else sc.KIND_NAMES[k]] = (round(float((oracle == ref.traversable)[m].mean()), 3), int(m.sum()))
    print(f"oracle vs C: agreement {agree:.3f} on {int(ok.sum())} episodes; traversable {oracle[ok].mean():.3f} "
          f"(oracle) vs {ref.traversable[ok].mean():.3f} (C); by C's first kind touched {by_kind}")
    assert agree >= 0.75, agree


def test_first_contact_closing_rate():
    """The closing rate of the first contact: about 1 for a box met by the front face (the gradient at the
    first 2 cm sample tilts it by up to 15°), cos 44° for an upright cylinder met by the front corner (centre
    7 cm beyond the robot's side, radius 10 cm), NaN untouched."""
    hy = 0.5 * CFG.robot.width
    corner = room((sc.CYLINDER, [.2, .2, .3], (FRONT + 0.2, hy + 0.07), 0.0))
    i = CFG.angles_deg.index(0)
    c = [float(oracle_outcomes(s, POSE[None], np.ones((1, 2), bool), CFG).closing[i, 0])
         for s in (CASES[1][1], corner, CASES[0][1])]
    assert c[0] > 0.95 and abs(c[1] - math.sqrt(0.1 ** 2 - 0.07 ** 2) / 0.1) < 0.08 and math.isnan(c[2])


def test_contact_split_counts():
    """audit's split of the C labels by the oracle's contact angle, on hand-made arrays (1 action, 5 episodes):
    only episodes where C and the oracle name the same kind count."""
    from curiojax.audit.ladder import contact_split
    kind_c = np.array([[sc.BOX, sc.BOX, sc.BOX, sc.BOX, -1]])
    kind_o = np.array([[sc.BOX, sc.BOX, sc.BOX, sc.SPHERE, -1]])
    closing = np.array([[1.0, 0.9, 0.2, 1.0, np.nan]], np.float32)   # 0°, 26°, 78°, -, none
    y = np.array([[0, 1, 1, 1, 1]])
    box = contact_split(kind_c, kind_o, closing, y)[0]["box"]
    assert box["0-30"] == {"episodes": 2, "rate": 0.5} and box["60-90"] == {"episodes": 1, "rate": 1.0}
    assert box["30-60"] == {"episodes": 0, "rate": None}
