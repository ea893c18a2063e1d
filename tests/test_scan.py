"""The scanner against MuJoCo's C ray caster (`mj_ray` / `mj_multiRay`, which handles cylinders)."""
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from curiojax.infra.errors import ConfigError
from curiojax.perception import scanner as sn
from curiojax.world import scene as sc, scene_json
from curiojax.world.mjcf import reference_ranges, scene_to_mjcf

TOL = 1e-3  # m
FULL = sn.ScannerConfig(noise=0.0)
scan_raw = jax.jit(sn.scan_raw, static_argnums=2)
random_scene = jax.jit(sc.random_scene, static_argnums=1)
place_robot = jax.jit(sc.place_robot)


def world_rays(pose, cfg=FULL):
    origin = np.asarray(sn.sensor_origin(pose, cfg))
    dirs = np.asarray(sn.grid_world_directions(pose, cfg.height, cfg.width, cfg))
    return origin, dirs


def geom_hits(scene, origin, dirs):
    """Per ray, the name of the geom MuJoCo's mj_multiRay hits ('' for none)."""
    model = mujoco.MjModel.from_xml_string(scene_to_mjcf(scene))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    flat = np.ascontiguousarray(dirs.reshape(-1, 3), np.float64)
    gid = np.zeros(len(flat), np.int32)
    dist = np.zeros(len(flat))
    mujoco.mj_multiRay(model, data, origin.astype(np.float64), flat.ravel(), None, 1, -1, gid, dist, None,
                       len(flat), 1e6)
    names = np.array([""] + [model.geom(i).name for i in range(model.ngeom)])
    return names[gid + 1].reshape(dirs.shape[:-1])


def rim_ties(scene, origin, dirs, ours, ref, cfg):
    """Mismatched rays for which MuJoCo itself gives our range when the ray turns by 1e-6 rad: rays that
    graze a rim to within float32 rounding, where either answer is right."""
    ties = []
    for i, j in zip(*np.nonzero(np.abs(ours - ref) >= TOL)):
        d = dirs[i, j].astype(np.float64)
        wiggles = np.array([d + 1e-6 * e for e in np.vstack([np.eye(3), -np.eye(3)])])
        wiggles /= np.linalg.norm(wiggles, axis=1, keepdims=True)
        if np.any(np.abs(reference_ranges(scene, origin, wiggles, cfg.max_range) - ours[i, j]) < TOL):
            ties.append((i, j))
    return ties


def assert_matches_mujoco(scene, pose, cfg=FULL):
    """Every ray within 1 mm of mj_multiRay, except at most 10 rim ties per scan (see rim_ties)."""
    ranges, info = scan_raw(scene, pose, cfg)
    origin, dirs = world_rays(pose, cfg)
    ref = reference_ranges(scene, origin, dirs, cfg.max_range)
    ours = np.asarray(ranges)
    bad = np.abs(ours - ref) >= TOL
    assert int(info.inexact_rays) == 0
    ties = rim_ties(scene, origin, dirs, ours, ref, cfg) if bad.sum() <= 10 else []
    assert bad.sum() == len(ties), f"{bad.sum()} rays off by up to {np.abs(ours - ref).max():.4f} m"
    return ranges, origin, dirs


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_rooms_match_mj_ray_on_every_ray(seed):
    key = jax.random.PRNGKey(seed)
    scene = random_scene(key)
    pose, scene = place_robot(jax.random.fold_in(key, 1), scene)
    ranges, origin, dirs = assert_matches_mujoco(scene, pose)
    hits = geom_hits(scene, origin, dirs)
    hit_kinds = {int(scene.kind[int(n[3:])]) for n in np.unique(hits) if n.startswith("obj")}
    assert len(hit_kinds) >= 3, "a random room should show most object kinds"
    assert (ranges < FULL.max_range).mean() > 0.5


def hand_scene(objects, room=3.0):
    return scene_json.scene_from_dict({"room": {"size": room}, "objects": objects})


EDGE_CASES = {
    # An upright cylinder right below the scanner's steep rays: its top cap and its side.
    "upright cylinder cap": ([{"kind": "cylinder", "size": [0.4, 0.4], "xy": [0.55, 0.0]}], [0.0, 0.0, 0.0]),
    # A lying cylinder whose axis points at the robot: the ray grid meets its flat end face.
    "lying cylinder end-on": ([{"kind": "cylinder", "size": [0.35, 0.4], "xy": [0.8, 0.0], "yaw": 0.0, "lying": True}],
                              [0.0, 0.0, 0.0]),
    "lying cylinder across": ([{"kind": "cylinder", "size": [0.3, 0.4], "xy": [0.7, 0.1], "yaw": 1.2, "lying": True}],
                              [0.0, 0.0, 0.0]),
    # Objects flush against the walls and in a corner, seen together with the wall behind them.
    "objects touching walls": ([{"kind": "box", "size": [0.2, 0.4, 0.3], "xy": [1.4, 0.3], "yaw": 0.0},
                                {"kind": "sphere", "size": [0.3], "xy": [1.35, -0.5]},
                                {"kind": "cylinder", "size": [0.2, 0.3], "xy": [1.4, 1.4]}], [0.4, 0.0, 0.3]),
    # A small box hidden behind a big one, and a sphere peeking out from behind a cylinder.
    "hidden behind another": ([{"kind": "box", "size": [0.3, 0.8, 0.4], "xy": [0.8, 0.0], "yaw": 0.0},
                               {"kind": "box", "size": [0.15, 0.15, 0.15], "xy": [1.2, 0.0], "yaw": 0.3},
                               {"kind": "cylinder", "size": [0.3, 0.4], "xy": [0.7, 0.6]},
                               {"kind": "sphere", "size": [0.3], "xy": [1.0, 0.75]}], [0.0, 0.0, 0.0]),
}


@pytest.mark.parametrize("case", sorted(EDGE_CASES))
def test_hand_built_edge_cases_match_mj_ray(case):
    objects, pose = EDGE_CASES[case]
    scene = hand_scene(objects)
    pose = jnp.asarray(pose, jnp.float32)
    _, origin, dirs = assert_matches_mujoco(scene, pose)
    hits = geom_hits(scene, origin, dirs)
    assert (hits == "obj0").sum() > 100, "the case must actually show its object"


def test_end_cap_and_end_face_are_hit():
    """The rays that MuJoCo sends onto a cylinder's flat faces get the same distances from us."""
    scene = hand_scene([{"kind": "cylinder", "size": [0.35, 0.4], "xy": [0.8, 0.0], "yaw": 0.0, "lying": True}])
    pose = jnp.zeros(3)
    origin, dirs = world_rays(pose)
    ranges, _ = scan_raw(scene, pose, FULL)
    model = mujoco.MjModel.from_xml_string(scene_to_mjcf(scene))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    on_face = 0
    normal = np.zeros(3)
    gid = np.zeros(1, np.int32)
    for i in range(0, 720, 9):
        for j in range(0, 720, 9):
            d = mujoco.mj_ray(model, data, origin.astype(np.float64), dirs[i, j].astype(np.float64), None, 1, -1,
                              gid, normal)
            if gid[0] >= 0 and model.geom(gid[0]).name == "obj0" and normal[0] < -0.99:
                on_face += 1
                assert abs(float(ranges[i, j]) - d) < TOL
    assert on_face > 20


def grazing_rays(centre, radius):
    """Rays from the scanner that pass a sphere or a cylinder side 0.1 mm inside and outside its rim."""
    origin = np.array([0.0, 0.0, 0.5])
    to_c = np.asarray(centre) - origin
    dist = np.linalg.norm(to_c)
    u = to_c / dist
    side = np.cross(u, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    rays = []
    for offset in (radius - 1e-4, radius + 1e-4, radius - 2e-3, radius + 2e-3):
        ang = math.asin(offset / dist)
        rays.append(math.cos(ang) * u + math.sin(ang) * side)
    return origin, np.array(rays)


@pytest.mark.parametrize("obj", [
    {"kind": "sphere", "size": [0.3], "xy": [1.0, 0.2]},
    {"kind": "cylinder", "size": [0.3, 1.0], "xy": [1.0, 0.2]},
])
def test_grazing_rays_match_mj_ray(obj):
    scene = hand_scene([obj])
    centre = [obj["xy"][0], obj["xy"][1], 0.15 if obj["kind"] == "sphere" else 0.5]
    origin, rays = grazing_rays(centre, 0.15)
    ours = np.asarray(sn.cast_rays(scene, jnp.asarray(origin), jnp.asarray(rays, jnp.float32), 8.0))
    ref = reference_ranges(scene, origin, rays, 8.0)
    assert np.all(np.abs(ours - ref) < TOL)
    # Inside the rim the ray stops on the object, outside it goes on to the floor or a wall.
    assert ours[0] + 0.05 < ours[1] and ours[2] + 0.05 < ours[3]


def test_grazing_along_box_top_and_side():
    """Rays skimming 0.1 mm above a box's top face and beside its side face miss it, as in MuJoCo."""
    scene = hand_scene([{"kind": "box", "size": [0.3, 0.3, 0.3], "xy": [1.0, 0.0], "yaw": 0.0}])
    origin = np.array([0.0, 0.0, 0.3001])
    rays = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, -1e-3], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    rays[2] = np.array([1.0, 0.1501, 0.2]) - origin
    rays[3] = np.array([1.0, 0.1499, 0.2]) - origin
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    ours = np.asarray(sn.cast_rays(scene, jnp.asarray(origin, jnp.float32), jnp.asarray(rays, jnp.float32), 8.0))
    ref = reference_ranges(scene, origin, rays, 8.0)
    assert np.all(np.abs(ours - ref) < TOL)
    assert ours[0] > 1.3 and ours[1] < 1.3 and ours[3] < ours[2]


def test_culling_equals_testing_every_object():
    key = jax.random.PRNGKey(7)
    scene = random_scene(key)
    pose, scene = place_robot(jax.random.fold_in(key, 3), scene)
    culled, info = scan_raw(scene, pose, FULL)
    origin, dirs = world_rays(pose)
    dense = jax.jit(sn.cast_rays, static_argnums=3)(scene, jnp.asarray(origin), jnp.asarray(dirs), FULL.max_range)
    assert int(info.inexact_rays) == 0
    np.testing.assert_allclose(np.asarray(culled), np.asarray(dense), atol=1e-4)


def test_too_few_candidates_are_repaired_by_the_fallback():
    """With one candidate per tile many rays are uncertified; the fallback pass makes them exact."""
    cfg = sn.ScannerConfig(noise=0.0, width=96, height=96, tile=8, candidates=1, fallback_rays=96 * 96)
    key = jax.random.PRNGKey(3)
    scene = random_scene(key)
    pose, scene = place_robot(jax.random.fold_in(key, 1), scene)
    ranges, info = scan_raw(scene, pose, cfg)
    assert int(info.uncertified_rays) > 100 and int(info.inexact_rays) == 0
    origin, dirs = world_rays(pose, cfg)
    np.testing.assert_allclose(np.asarray(ranges), reference_ranges(scene, origin, dirs, cfg.max_range), atol=TOL)
    starved = scan_raw(scene, pose, sn.ScannerConfig(noise=0.0, width=96, height=96, tile=8, candidates=1,
                                                         fallback_rays=10))[1]
    # A budget of 10 rays still redoes one whole tile (64 rays), the one with most uncertified rays.
    assert 0 < int(starved.inexact_rays) <= int(starved.uncertified_rays) - 10


def test_noise_statistics_and_no_hit_rays():
    cfg = sn.ScannerConfig(noise=0.01)
    clean = jnp.concatenate([jnp.full((500, 720), 1.5), jnp.full((220, 720), cfg.max_range)])
    noisy = sn.add_noise(jax.random.PRNGKey(0), clean, cfg)
    diff = np.asarray(noisy - clean)[:500]
    assert abs(diff.mean()) < 1e-3 and abs(diff.std() - 0.01) < 5e-4
    assert np.all(np.asarray(noisy)[500:] == cfg.max_range)
    assert np.array_equal(np.asarray(sn.add_noise(jax.random.PRNGKey(0), clean, sn.ScannerConfig(noise=0.0))),
                          np.asarray(clean))


def test_scan_is_down_scaled_block_mean_and_vmaps():
    cfg = sn.ScannerConfig(noise=0.0, width=96, height=96, tile=8)
    keys = jax.random.split(jax.random.PRNGKey(4), 3)
    scenes = jax.jit(jax.vmap(sc.random_scene, in_axes=(0, None)), static_argnums=1)(keys, sc.SceneConfig(n_objects=20))
    poses, scenes = jax.jit(jax.vmap(sc.place_robot))(keys, scenes)
    images = jax.jit(jax.vmap(lambda s, p, k: sn.scan(s, p, k, cfg)))(scenes, poses, keys)
    assert images.shape == (3, 48, 48)
    raw, _ = scan_raw(jax.tree.map(lambda a: a[1], scenes), poses[1], cfg)
    expect = np.asarray(raw).reshape(48, 2, 48, 2).mean(axis=(1, 3))
    np.testing.assert_allclose(np.asarray(images[1]), expect, atol=1e-6)


def test_ray_grid_is_documented_geometry():
    el, az = sn.angles(720, 720, FULL)
    assert math.isclose(float(az[0]), math.radians(90 - 0.125), abs_tol=1e-6)
    assert math.isclose(float(el[-1]), math.radians(-80 + 0.0625), abs_tol=1e-6)
    d = np.asarray(sn.directions(720, 720, FULL))
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-6)
    assert d[0, 0, 1] > 0.99 * math.cos(math.radians(10))  # column 0 looks left (+y)
    origin = np.asarray(sn.sensor_origin(jnp.array([1.0, 2.0, math.pi / 2]), FULL))
    np.testing.assert_allclose(origin, [1.0, 2.225, 0.5], atol=1e-6)


def test_bad_config_names_the_field():
    with pytest.raises(ConfigError, match="tile"):
        sn.ScannerConfig(tile=7)
    with pytest.raises(ConfigError, match="noise"):
        sn.ScannerConfig(noise=-1.0)


def _scan(casting, scene, pose, cfg, monkeypatch=None, levels=None):
    if levels is not None:
        monkeypatch.setattr(sn, "LEVELS", levels)
    # a new function each time: LEVELS is read when it is traced
    return jax.jit(lambda s, p: sn.scan_raw(s, p, cfg, casting))(scene, pose)


@pytest.fixture(scope="module")
def crowded():
    """A room of 100 objects in 3 x 3 m (the paper's density): many tiles meet several objects."""
    key = jax.random.PRNGKey(11)
    scene = random_scene(key, sc.SceneConfig(n_objects=100, room_size=3.0))
    return place_robot(jax.random.fold_in(key, 2), scene)


def test_castings_give_the_same_ranges_bit_for_bit(crowded):
    """The ranked candidates tested in levels are the top_k's candidates tested in every slot."""
    pose, scene = crowded
    assert sn._levels(FULL.candidates, 2025) == [(2, 2025), (4, 1013), (8, 507)]
    prims, origin = sn.primitives(scene), sn.sensor_origin(pose, FULL)
    el, az = sn.angles(FULL.height, FULL.width, FULL)
    near = sn._top_k_candidates(*sn._tile_meets(prims, origin, pose[2], el, az, FULL), FULL.candidates)[1]
    assert int(jnp.max(jnp.sum(jnp.isfinite(near), axis=-1))) > 4  # every level has tiles to test
    levelled, info = _scan("ranked-levels", scene, pose, FULL)
    every, info_every = _scan("top-k", scene, pose, FULL)
    np.testing.assert_array_equal(np.asarray(levelled), np.asarray(every))
    assert int(info.uncertified_rays) == int(info_every.uncertified_rays)
    assert set(sn.PLATFORM_CASTING.values()) <= set(sn.CASTINGS)


def test_tiles_over_a_level_budget_fall_back_exactly(monkeypatch, crowded):
    """Tiles left out of a level are certified against the first candidate they did not test, so their
    rays fall back to every object: the ranges stay exact, with more rays uncertified."""
    pose, scene = crowded
    cfg = sn.ScannerConfig(noise=0.0, fallback_rays=720 * 720)
    base = _scan("ranked-levels", scene, pose, cfg)[1]
    ranges, info = _scan("ranked-levels", scene, pose, cfg, monkeypatch, ((1, 1.0), (None, 0.01)))
    assert int(info.uncertified_rays) > int(base.uncertified_rays) + 1000 and int(info.inexact_rays) == 0
    origin, dirs = world_rays(pose, cfg)
    dense = jax.jit(sn.cast_rays, static_argnums=3)(scene, jnp.asarray(origin), jnp.asarray(dirs), cfg.max_range)
    np.testing.assert_allclose(np.asarray(ranges), np.asarray(dense), atol=1e-4)
