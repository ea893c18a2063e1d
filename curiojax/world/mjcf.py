"""The same room as a MuJoCo model, for the C reference (`mj_ray`, `mj_step`) and for MJX.

`scene_to_mjcf` writes MJCF XML: a floor plane, four wall boxes whose inner faces sit at
+-room_size/2, and one static geom per valid object (MuJoCo's native box, sphere and cylinder, or
cylinders as convex meshes where MJX needs them).
"""
from __future__ import annotations

import mujoco
import numpy as np

from curiojax.world.scene import BOX, SPHERE, Scene, centre, rotation

WALL_THICKNESS = 0.1


def _quat(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(rot, np.float64).reshape(9))
    return q


def cylinder_mesh_vertices(segments: int = 32) -> np.ndarray:
    """(2 segments, 3) vertices of a unit prism (radius 1, half-length 1) approximating a cylinder."""
    a = 2 * np.pi * np.arange(segments) / segments
    ring = np.stack([np.cos(a), np.sin(a)], -1)
    return np.concatenate([np.c_[ring, -np.ones(segments)], np.c_[ring, np.ones(segments)]])


def scene_to_mjcf(scene: Scene, cylinders_as_mesh: bool = False, mesh_segments: int = 32) -> str:
    """MJCF XML of one (unbatched) scene; objects are static geoms named obj<i> (i = slot index)."""
    kind = np.asarray(scene.kind)
    size = np.asarray(scene.size, np.float64)
    valid = np.asarray(scene.valid)
    cen = np.asarray(centre(scene), np.float64)
    rot = np.asarray(rotation(scene), np.float64)
    room, wall_h = float(scene.room_size), float(scene.wall_height)
    half, th = room / 2, WALL_THICKNESS
    assets = ['<material name="plain" rgba=".7 .7 .7 1"/>']
    geoms = [f'<geom name="floor" type="plane" size="{half + th} {half + th} 0.1" material="plain"/>']
    for name, x, y, sx, sy in (("wall_px", half + th / 2, 0, th / 2, half + th), ("wall_nx", -half - th / 2, 0, th / 2, half + th),
                               ("wall_py", 0, half + th / 2, half + th, th / 2), ("wall_ny", 0, -half - th / 2, half + th, th / 2)):
        geoms.append(f'<geom name="{name}" type="box" pos="{x} {y} {wall_h / 2}" size="{sx} {sy} {wall_h / 2}"/>')
    for i in np.flatnonzero(valid):
        pos = " ".join(f"{v:.9g}" for v in cen[i])
        quat = " ".join(f"{v:.9g}" for v in _quat(rot[i]))
        h = size[i] / 2
        if kind[i] == BOX:
            spec = f'type="box" size="{h[0]:.9g} {h[1]:.9g} {h[2]:.9g}"'
        elif kind[i] == SPHERE:
            spec = f'type="sphere" size="{h[0]:.9g}"'
        elif cylinders_as_mesh:
            verts = cylinder_mesh_vertices(mesh_segments) * np.array([h[0], h[0], h[2]])
            assets.append(f'<mesh name="cyl{i}" vertex="{" ".join(f"{v:.9g}" for v in verts.ravel())}"/>')
            spec = f'type="mesh" mesh="cyl{i}"'
        else:
            spec = f'type="cylinder" size="{h[0]:.9g} {h[2]:.9g}"'
        geoms.append(f'<geom name="obj{i}" {spec} pos="{pos}" quat="{quat}"/>')
    return ("<mujoco>\n<asset>\n" + "\n".join(assets) + "\n</asset>\n<worldbody>\n"
            + "\n".join(geoms) + "\n</worldbody>\n</mujoco>\n")


def reference_ranges(scene: Scene, origin: np.ndarray, dirs: np.ndarray, max_range: float) -> np.ndarray:
    """Ranges (...) from MuJoCo's C `mj_multiRay` for unit directions dirs (..., 3) from origin (3,)."""
    model = mujoco.MjModel.from_xml_string(scene_to_mjcf(scene))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    flat = np.ascontiguousarray(np.asarray(dirs, np.float64).reshape(-1, 3))
    n = flat.shape[0]
    dist = np.zeros(n)
    geomid = np.zeros(n, np.int32)
    mujoco.mj_multiRay(model, data, np.asarray(origin, np.float64), flat.ravel(), None, 1, -1,
                       geomid, dist, None, n, 1e6)
    dist = np.where(dist < 0, max_range, np.minimum(dist, max_range))
    return dist.reshape(np.shape(dirs)[:-1])
