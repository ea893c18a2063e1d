"""Random rooms, poses and the JSON scene format."""
import json
import math

import jax
import numpy as np
import pytest

from curiojax.infra.errors import ConfigError
from curiojax.world import scene as sc, scene_json

EXAMPLE = {"room": {"size": 3.0},
           "objects": [
               {"kind": "box", "size": [0.20, 0.30, 0.25], "xy": [1.0, 0.2], "yaw": 0.5},
               {"kind": "sphere", "size": [0.30], "xy": [0.5, -0.4]},
               {"kind": "cylinder", "size": [0.20, 0.40], "xy": [-0.6, 0.3], "yaw": 1.2, "lying": True}]}

random_scene = jax.jit(sc.random_scene, static_argnums=1)


def inside_footprint(scene, i, pts):
    """Independent point-in-footprint test written from the kind definitions (not the SAT code)."""
    s = jax.tree.map(np.asarray, scene)
    rel = pts - s.xy[i]
    c, sn = math.cos(s.yaw[i]), math.sin(s.yaw[i])
    u, v = rel @ [c, sn], rel @ [-sn, c]
    k, size = int(s.kind[i]), s.size[i]
    if k == sc.BOX:
        return (np.abs(u) <= size[0] / 2) & (np.abs(v) <= size[1] / 2)
    if k == sc.LYING_CYLINDER:  # axis along yaw: length size[2], width = diameter
        return (np.abs(u) <= size[2] / 2) & (np.abs(v) <= size[0] / 2)
    return np.hypot(rel[:, 0], rel[:, 1]) <= size[0] / 2


def sample_footprint(scene, i, rng, n=400):
    s = jax.tree.map(np.asarray, scene)
    r = float(np.asarray(sc.footprint_radius(scene))[i])
    pts = s.xy[i] + rng.uniform(-r, r, (n, 2))
    return pts[inside_footprint(scene, i, pts)]


def test_random_scene_is_jittable_vmappable_and_fixed_shape():
    cfg = sc.SceneConfig(n_objects=40)
    scenes = jax.jit(jax.vmap(sc.random_scene, in_axes=(0, None)), static_argnums=1)(
        jax.random.split(jax.random.PRNGKey(0), 5), cfg)
    assert scenes.kind.shape == (5, 40) and scenes.size.shape == (5, 40, 3) and scenes.valid.shape == (5, 40)
    one = random_scene(jax.random.PRNGKey(0), cfg)
    assert np.array_equal(np.asarray(one.xy), np.asarray(random_scene(jax.random.PRNGKey(0), cfg).xy))


def test_random_objects_follow_the_distribution_rest_on_the_floor_and_do_not_overlap():
    rng = np.random.default_rng(0)
    scene = random_scene(jax.random.PRNGKey(1), sc.SceneConfig())
    s = jax.tree.map(np.asarray, scene)
    valid = np.flatnonzero(s.valid)
    assert len(valid) >= 50, "a 3 x 3 m room should hold dozens of the 100 objects"
    assert set(s.kind[valid]) == {0, 1, 2, 3}
    assert s.size[valid].min() >= 0.10 - 1e-6 and s.size[valid].max() <= 0.40 + 1e-6
    spheres = valid[s.kind[valid] == sc.SPHERE]
    assert np.allclose(s.size[spheres], s.size[spheres][:, :1])
    np.testing.assert_allclose(np.asarray(sc.centre(scene))[valid, 2], np.asarray(sc.height(scene))[valid] / 2)
    samples = {i: sample_footprint(scene, i, rng) for i in valid}
    for i in valid:
        assert np.all(np.abs(samples[i]) <= 1.5), "objects stay inside the walls"
        for j in valid:
            if j != i:
                assert not inside_footprint(scene, j, samples[i]).any(), f"objects {i} and {j} overlap"


def test_random_pose_is_free_of_objects_and_walls():
    rng = np.random.default_rng(1)
    scene = random_scene(jax.random.PRNGKey(2), sc.SceneConfig(n_objects=25))
    poses, oks = jax.jit(jax.vmap(sc.random_pose, in_axes=(0, None)))(jax.random.split(jax.random.PRNGKey(3), 20), scene)
    assert np.asarray(oks).mean() > 0.5
    for pose in np.asarray(poses)[np.asarray(oks)]:
        c, s = math.cos(pose[2]), math.sin(pose[2])
        local = rng.uniform(-1, 1, (2000, 2)) * [0.225, 0.165]
        pts = pose[:2] + local @ np.array([[c, s], [-s, c]])
        assert np.all(np.abs(pts) <= 1.5)
        for i in np.flatnonzero(np.asarray(scene.valid)):
            assert not inside_footprint(scene, i, pts).any()


def test_place_robot_clears_the_spot_in_a_full_room():
    scene = random_scene(jax.random.PRNGKey(4), sc.SceneConfig())
    pose, here = jax.jit(sc.place_robot)(jax.random.PRNGKey(5), scene)
    assert bool(sc.footprint_clear(here, pose))
    removed = np.asarray(scene.valid) & ~np.asarray(here.valid)
    assert removed.sum() <= 8 and np.all(np.asarray(here.valid) <= np.asarray(scene.valid))


def test_json_example_loads_exactly_and_round_trips(tmp_path):
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(EXAMPLE))
    scene = scene_json.load_scene(path)
    assert list(np.asarray(scene.kind)) == [sc.BOX, sc.SPHERE, sc.LYING_CYLINDER]
    np.testing.assert_allclose(np.asarray(scene.size), [[0.2, 0.3, 0.25], [0.3, 0.3, 0.3], [0.2, 0.2, 0.4]], atol=1e-7)
    np.testing.assert_allclose(np.asarray(sc.centre(scene))[:, 2], [0.125, 0.15, 0.1], atol=1e-7)
    # A lying cylinder's axis (local z) is horizontal along its yaw.
    axis = np.asarray(sc.rotation(scene))[2][:, 2]
    np.testing.assert_allclose(axis, [math.cos(1.2), math.sin(1.2), 0.0], atol=1e-6)
    scene_json.save_scene(scene, tmp_path / "again.json")
    again = json.loads((tmp_path / "again.json").read_text())
    assert again["room"] == EXAMPLE["room"]
    for a, b in zip(again["objects"], EXAMPLE["objects"]):
        assert a["kind"] == b["kind"] and np.allclose(a["size"], b["size"]) and np.allclose(a["xy"], b["xy"])
        assert a.get("lying", False) == b.get("lying", False)


def test_random_scene_saves_to_json_and_loads_back(tmp_path):
    scene = random_scene(jax.random.PRNGKey(6), sc.SceneConfig(n_objects=30))
    scene_json.save_scene(scene, tmp_path / "r.json")
    back = scene_json.load_scene(tmp_path / "r.json")
    keep = np.asarray(scene.valid)
    assert int(back.valid.sum()) == keep.sum()
    np.testing.assert_allclose(np.asarray(back.xy), np.asarray(scene.xy)[keep], atol=1e-6)
    np.testing.assert_array_equal(np.asarray(back.kind), np.asarray(scene.kind)[keep])


@pytest.mark.parametrize("bad, field", [
    ({"room": {"size": 3.0}, "objects": [{"kind": "cone", "size": [0.2], "xy": [0, 0]}]}, "objects[0].kind"),
    ({"room": {"size": 3.0}, "objects": [{"kind": "box", "size": [0.2, 0.3], "xy": [0, 0]}]}, "objects[0].size"),
    ({"room": {"size": -1}, "objects": []}, "room.size"),
    ({"objects": []}, "room.size"),
])
def test_bad_scene_files_name_the_field(bad, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        scene_json.scene_from_dict(bad)


def test_bad_scene_config_names_the_field():
    with pytest.raises(ConfigError, match="objects"):
        sc.SceneConfig(n_objects=-3)
    with pytest.raises(ConfigError, match="room_size"):
        sc.SceneConfig(room_size=0.2)


def test_turn_clearance_clears_the_turning_circle_and_wall_margin_keeps_poses_off_the_walls():
    """The world knobs of `RobotConfig`: with turn_clearance r no object is left within r of the pose
    centre (0 leaves the scene as the footprint alone clears it); with wall_margin every pose, free or
    fallback, keeps clearance + margin from the walls."""
    scene = random_scene(jax.random.PRNGKey(4), sc.SceneConfig())
    keys = jax.random.split(jax.random.PRNGKey(6), 16)
    place = lambda robot: jax.jit(jax.vmap(lambda k: sc.place_robot(k, scene, robot)))(keys)
    base_pose, base = place(sc.RobotConfig())
    robot = sc.RobotConfig(turn_clearance=0.3, wall_margin=0.25)
    poses, here = place(robot)
    fp = sc.footprint(scene)
    for i in range(len(keys)):
        disc = sc.footprints_gap(poses[i, :2], 0.0, 0.0, 0.0, 0.3, scene.xy, *fp)
        assert not np.any(np.asarray(here.valid[i]) & (np.asarray(disc) < 0))
        assert float(sc.walls_gap(scene, poses[i], robot)) >= 0.02 + 0.25 - 1e-6
        assert np.all(np.asarray(here.valid[i]) <= np.asarray(scene.valid))
    assert np.asarray(here.valid).sum() < np.asarray(base.valid).sum()   # the circles took more objects
    default = jax.jit(jax.vmap(lambda p: sc.clear_footprint(scene, p)))(base_pose)
    np.testing.assert_array_equal(np.asarray(default.valid), np.asarray(base.valid))
    with pytest.raises(ConfigError, match="turn_clearance"):
        sc.RobotConfig(turn_clearance=-0.1)


def test_through_walls_measures_how_far_a_footprint_reaches_past_a_wall():
    objects = [
        {"kind": "box", "size": [0.4, 0.4, 0.2], "xy": [1.45, 0.0]},                 # 0.15 m through x = 1.5
        {"kind": "box", "size": [0.4, 0.2, 0.2], "xy": [0.0, -1.3], "yaw": 0.7},    # corner past y = -1.5
        {"kind": "sphere", "size": [0.3], "xy": [-1.4, 0.0]},                         # 0.05 m through
        {"kind": "cylinder", "size": [0.2, 0.4], "xy": [1.35, 0.5], "lying": True},  # its length along x
        {"kind": "cylinder", "size": [0.2, 0.4], "xy": [1.35, -0.5], "yaw": math.pi / 2, "lying": True},
        {"kind": "cylinder", "size": [0.2, 0.3], "xy": [0.0, 1.0]},                   # well inside
    ]
    scene = scene_json.scene_from_dict({"room": {"size": 3.0}, "objects": objects})
    past = np.asarray(sc.through_walls(scene))
    rng = np.random.default_rng(0)
    for i in range(len(objects)):   # oracle: the farthest of many points sampled inside the footprint
        pts = sample_footprint(scene, i, rng, 20_000)
        far = np.abs(pts).max() - 1.5
        assert far <= past[i] + 1e-6 and far >= past[i] - 0.01, (i, far, past[i])
    assert past[0] == pytest.approx(0.15, abs=1e-6) and past[2] == pytest.approx(0.05, abs=1e-6)
    assert (past > 0).tolist() == [True, True, True, True, False, False]
    assert scene_json.objects_through_walls(scene)[0].startswith("objects[0] reaches 0.15 m through a wall")
    with pytest.raises(ConfigError, match=r"^--scene: objects\[0\] reaches .* \(and 3 more\); physics would"):
        scene_json.check_inside_walls(scene)
    from curiojax.data import build as dataset# the builder's guard on its drawn rooms
    with pytest.raises(ConfigError, match="^the train room must be free of objects reaching through its walls"):
        dataset.check_room(scene, "train")
    dataset.check_room(random_scene(jax.random.PRNGKey(1), sc.SceneConfig()), "train")
