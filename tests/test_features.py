"""Features on hand-built scenes, against values worked out from the documented geometry in float64."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from curiojax.perception import featurize as ft, scanner as sn
from curiojax.world import scene as sc, scene_json

CFG = sn.ScannerConfig(noise=0.0)
SCAN = jax.jit(sn.scan, static_argnums=3)   # eager, op by op, a full scan took tens of seconds on 2 cores
MOUNT_Z = 0.5
G = 12


def grid_angles_deg():
    """Per down-scaled pixel, the elevations and azimuths (deg) of its 2 x 2 full-resolution rays, written
    out from the documented ray grid: (360, 360, 4) each."""
    el = 10.0 - (np.arange(720) + 0.5) * 90.0 / 720
    az = 90.0 - (np.arange(720) + 0.5) * 180.0 / 720
    e = np.broadcast_to(el[:, None], (720, 720)).reshape(360, 2, 360, 2).transpose(0, 2, 1, 3).reshape(360, 360, 4)
    a = np.broadcast_to(az[None, :], (720, 720)).reshape(360, 2, 360, 2).transpose(0, 2, 1, 3).reshape(360, 360, 4)
    return e, a


def unit(e_deg, a_deg):
    e, a = np.radians(e_deg), np.radians(a_deg)
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1)


def features_of(objects, room, pose=(0.0, 0.0, 0.0)):
    scene = scene_json.scene_from_dict({"room": {"size": room}, "objects": objects})
    image = jax.jit(sn.scan, static_argnums=3)(scene, jnp.asarray(pose, jnp.float32), jax.random.PRNGKey(0), CFG)
    return np.asarray(jax.jit(ft.features, static_argnums=(1, 2))(image, CFG, ft.FeatureConfig())).reshape(30, 30, 39)


def expected_distances(ranges_4):
    """min, max, mean of one grid from the (12, 12, 4) ranges of its rays (downscale = mean of 4)."""
    px = ranges_4.mean(-1)
    return px.min(), px.max(), px.mean()


def test_feature_vector_is_35100_float32_in_documented_order():
    assert ft.n_features() == 35100
    image = jnp.arange(360 * 360, dtype=jnp.float32).reshape(360, 360) / 1e4
    f = np.asarray(ft.features(image, CFG))
    assert f.shape == (35100,) and f.dtype == np.float32
    gr, gc = 4, 7
    block = np.asarray(image)[12 * gr:12 * gr + 12, 12 * gc:12 * gc + 12]
    base = (gr * 30 + gc) * 39
    np.testing.assert_allclose(f[base:base + 3], [block.min(), block.max(), block.mean()], rtol=1e-6)


def test_bare_floor():
    """Room so large that, below -20 deg, every ray meets the floor: range = h / sin(-e), normals straight up."""
    f = features_of([], room=40.0)
    e, _ = grid_angles_deg()
    ranges = MOUNT_Z / np.sin(np.radians(-e))
    checked = 0
    for gr in range(30):
        for gc in (0, 9, 15, 29):
            els = e[G * gr:G * gr + G, G * gc:G * gc + G]
            if els.max() > -20.0:
                continue
            want = expected_distances(ranges[G * gr:G * gr + G, G * gc:G * gc + G])
            np.testing.assert_allclose(f[gr, gc, :3], want, rtol=1e-4)
            phi = f[gr, gc, 3:21]
            assert phi[17] == pytest.approx(1.0) and phi[:17].sum() == 0  # floor: phi = +90 deg, last bin
            assert f[gr, gc, 21:].sum() == 0  # a horizontal surface has no longitude
            checked += 1
    assert checked >= 40


def test_wall_straight_ahead():
    """Robot at the centre of a 3 m room facing +x: the wall 1.5 - 0.225 = 1.275 m ahead of the scanner."""
    f = features_of([], room=3.0)
    e, a = grid_angles_deg()
    dist = 1.275 / (np.cos(np.radians(e)) * np.cos(np.radians(a)))
    checked = 0
    for gr in range(30):
        for gc in range(30):
            els = e[G * gr:G * gr + G, G * gc:G * gc + G]
            azs = a[G * gr:G * gr + G, G * gc:G * gc + G]
            # Rows that meet the wall above the floor and below its 1 m top, well inside the side walls.
            if els.min() < -18.0 or els.max() > 8.0 or np.abs(azs).max() > 35.0:
                continue
            want = expected_distances(dist[G * gr:G * gr + G, G * gc:G * gc + G])
            np.testing.assert_allclose(f[gr, gc, :3], want, rtol=1e-4)
            assert f[gr, gc, 3 + 8] == pytest.approx(1.0)   # vertical face: phi = 0, bin 8
            assert f[gr, gc, 21 + 0] == pytest.approx(1.0)  # facing the robot: theta = 180 deg, bin 0
            checked += 1
    assert checked >= 20


@pytest.mark.parametrize("yaw_deg, theta_bin", [(20.0, 1), (-40.0, 16)])
def test_box_face_at_a_known_angle(yaw_deg, theta_bin):
    """A wide box turned by yaw: its near face has normal -(cos yaw, sin yaw, 0), so phi = 0 and
    theta = yaw - 180 deg (-160 deg -> bin 1; yaw -40 deg: +140 deg -> bin 16)."""
    yaw = math.radians(yaw_deg)
    n = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    centre = np.array([1.2, 0.0])
    box = {"kind": "box", "size": [0.3, 2.0, 0.4], "xy": centre.tolist(), "yaw": yaw}
    f = features_of([box], room=6.0)
    e, a = grid_angles_deg()
    d = unit(e, a)
    origin = np.array([0.225, 0.0, MOUNT_Z])
    face_point = np.array([*(centre - 0.15 * n[:2]), 0.2])
    t = ((face_point - origin) @ n) / (d @ n)
    hit = origin + t[..., None] * d
    along = hit[..., :2] @ np.array([-math.sin(yaw), math.cos(yaw)])
    on_face = (t > 0) & (hit[..., 2] > 0.0) & (hit[..., 2] < 0.4) & (np.abs(along - centre @ [-math.sin(yaw), math.cos(yaw)]) < 1.0)
    checked = 0
    for gr in range(1, 29):
        for gc in range(1, 29):
            # The grid and its neighbours lie wholly on the face, so every normal is the face's.
            if not on_face[G * gr - G:G * gr + 2 * G, G * gc - G:G * gc + 2 * G].all():
                continue
            want = expected_distances(t[G * gr:G * gr + G, G * gc:G * gc + G])
            np.testing.assert_allclose(f[gr, gc, :3], want, rtol=1e-4)
            assert f[gr, gc, 3 + 8] == pytest.approx(1.0)
            assert f[gr, gc, 21 + theta_bin] == pytest.approx(1.0)
            checked += 1
    assert checked >= 4


def test_normals_at_a_depth_edge_come_from_the_pixels_surface():
    """Where the view jumps from the far wall onto the top of a near box, one-sided tangents keep each
    pixel's own surface: wall normals (-x) above the jump, the box top's (+z) below it."""
    box = {"kind": "box", "size": [0.3, 2.0, 0.4], "xy": [1.0, 0.0], "yaw": 0.0}
    scene = scene_json.scene_from_dict({"room": {"size": 3.0}, "objects": [box]})
    image = SCAN(scene, jnp.zeros(3), jax.random.PRNGKey(0), CFG)
    n, valid = jax.jit(ft.normals, static_argnums=1)(image, CFG)
    col = 180
    r = np.asarray(image)[:, col]
    edge = int(np.flatnonzero(r > 1.25).max())  # last row on the wall (1.275 m ahead) above the box
    assert np.all(np.asarray(valid)[edge - 2:edge + 5, col])
    above = np.asarray(n)[edge - 2:edge + 1, col]
    below = np.asarray(n)[edge + 2:edge + 5, col]  # edge + 1 mixes both surfaces in the 2 x 2 down-scaling
    np.testing.assert_allclose(above, np.tile([-1.0, 0.0, 0.0], (3, 1)), atol=1e-3)
    np.testing.assert_allclose(below, np.tile([0.0, 0.0, 1.0], (3, 1)), atol=1e-3)


def test_noisy_scan_features_stay_finite_and_normalised():
    scene = jax.jit(sc.random_scene, static_argnums=1)(jax.random.PRNGKey(0), sc.SceneConfig(n_objects=30))
    pose, scene = jax.jit(sc.place_robot)(jax.random.PRNGKey(1), scene)
    image = SCAN(scene, pose, jax.random.PRNGKey(2), sn.ScannerConfig())
    f = np.asarray(jax.jit(ft.features)(image)).reshape(900, 39)
    assert np.isfinite(f).all()
    assert np.all(f[:, 3:21].sum(1) <= 1 + 1e-5) and np.all(f[:, 21:].sum(1) <= f[:, 3:21].sum(1) + 1e-5)
    assert np.all((f[:, 0] <= f[:, 2]) & (f[:, 2] <= f[:, 1]))
