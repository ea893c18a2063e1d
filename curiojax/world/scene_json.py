"""The JSON scene format: a room and its objects as a user writes them, read and checked at the edge.

    {"room": {"size": 3.0},
     "objects": [{"kind": "box", "size": [sx, sy, sz], "xy": [x, y], "yaw": 0.3},
                 {"kind": "sphere", "size": [d], "xy": [x, y]},
                 {"kind": "cylinder", "size": [d, L], "xy": [x, y], "yaw": 1.2, "lying": true}]}

Metres and radians; yaw defaults to 0 and lying to false. `scene_from_dict` checks every field (finite
numbers, real booleans, lists of their length, centres inside the room) and names the bad one by its
path (`objects[3].size[0]`); `check_pose` does the same for a pose given on the command line.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from curiojax.infra.errors import ConfigError, check
from curiojax.infra.io import write_text_atomic
from curiojax.world.scene import (BOX, CYLINDER, LYING_CYLINDER, RobotConfig, SPHERE, Scene, WALL_TOLERANCE,
                                  footprint_clear, through_walls)

_JSON_KINDS = {"box": BOX, "sphere": SPHERE, "cylinder": CYLINDER}
_F32_MAX = float(np.finfo(np.float32).max)
# one compiled check, not dozens of eagerly dispatched ops (seconds on a CPU)
_footprint_clear = jax.jit(footprint_clear, static_argnums=(2, 3))


_OBJECT_KEYS = ("kind", "size", "xy", "yaw", "lying")
_SIZES = {"box": (3, "a list of 3 positive numbers (m): edges along x, y, z"),
          "sphere": (1, "a list of 1 positive number (m): the diameter"),
          "cylinder": (2, "a list of 2 positive numbers (m): diameter, length")}


def _number(v) -> bool:
    """A JSON number that is finite as the float32 it is stored as (NaN and Infinity parse in Python's
    json, true is an int, and an integer literal may have 400 digits)."""
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        return False
    try:
        return math.isfinite(float(v)) and abs(float(v)) <= _F32_MAX
    except OverflowError:
        return False


def _positive(v) -> bool:
    """A number still positive as a float32 (1e-300 is not)."""
    return float(np.float32(v)) > 0


def _numbers(v, n: int, field: str, allowed: str, positive: bool = False) -> list[float]:
    ok = isinstance(v, list) and len(v) == n
    check(ok, field, allowed, v)
    for j, x in enumerate(v):
        check(_number(x) and (not positive or _positive(x)), f"{field}[{j}]",
              "a positive finite number" if positive else "a finite number", x)
    return [float(x) for x in v]


def scene_from_dict(data: dict, n_slots: int | None = None, wall_height: float = 1.0) -> Scene:
    """Builds a Scene from the JSON scene format (see README). `n_slots` pads to a fixed size (default:
    the number of objects, at least 1). Every field is checked: numbers finite, booleans real booleans,
    lists of their length, object centres inside the room; a bad one is a ConfigError naming its path
    (`objects[3].size[0]`)."""
    check(isinstance(data, dict), "scene", "a JSON object with room and objects", data)
    extra = sorted(set(data) - {"room", "objects"})
    if extra:
        raise ConfigError(f"scene has an unknown key {extra[0]!r} (keys: room, objects)")
    room_d = data.get("room")
    check(isinstance(room_d, dict) and "size" in room_d, "room.size", 'given, as {"room": {"size": metres}}', room_d)
    extra = sorted(set(room_d) - {"size"})
    if extra:
        raise ConfigError(f"room has an unknown key {extra[0]!r} (keys: size)")
    room = room_d["size"]
    check(_number(room) and _positive(room), "room.size", "a positive finite number of metres", room)
    room = float(room)
    objects = data.get("objects", [])
    check(isinstance(objects, list), "objects", "a list of objects", objects)
    # At least one (empty) slot: an empty room keeps the object arrays' shapes non-degenerate.
    n = max(len(objects), 1) if n_slots is None else n_slots
    check(n >= max(len(objects), 1), "n_slots", f"at least max(1, {len(objects)}), the objects of the scene", n)
    kind = np.zeros(n, np.int32)
    size = np.full((n, 3), 0.1, np.float32)
    xy = np.zeros((n, 2), np.float32)
    yaw = np.zeros(n, np.float32)
    valid = np.zeros(n, bool)
    half = 0.5 * room
    for i, obj in enumerate(objects):
        where = f"objects[{i}]"
        check(isinstance(obj, dict), where, "an object with kind, size and xy", obj)
        extra = sorted(set(obj) - set(_OBJECT_KEYS))
        if extra:
            raise ConfigError(f"{where} has an unknown key {extra[0]!r} (keys: {', '.join(_OBJECT_KEYS)})")
        name = obj.get("kind")
        check(isinstance(name, str) and name in _JSON_KINDS, f"{where}.kind", "one of box, sphere, cylinder", name)
        want, allowed = _SIZES[name]
        s = _numbers(obj.get("size"), want, f"{where}.size", allowed, positive=True)
        p = _numbers(obj.get("xy"), 2, f"{where}.xy", "a list of 2 finite numbers (m)")
        check(abs(p[0]) < half and abs(p[1]) < half, f"{where}.xy", f"inside the room (|x|, |y| < {half:g} m)", p)
        turn = obj.get("yaw", 0.0)
        check(_number(turn), f"{where}.yaw", "a finite number (rad)", turn)
        lying = obj.get("lying", False)
        check(isinstance(lying, bool), f"{where}.lying", "true or false", lying)
        check(not lying or name == "cylinder", f"{where}.lying", "false or absent for a " + name, lying)
        kind[i] = LYING_CYLINDER if lying else _JSON_KINDS[name]
        size[i] = s if name == "box" else ([s[0]] * 3 if name == "sphere" else [s[0], s[0], s[1]])
        xy[i] = p
        yaw[i] = float(turn)
        valid[i] = True
    return Scene(kind=jnp.asarray(kind), size=jnp.asarray(size), xy=jnp.asarray(xy), yaw=jnp.asarray(yaw),
                 valid=jnp.asarray(valid), room_size=jnp.float32(room), wall_height=jnp.float32(wall_height))


def check_pose(scene: Scene, pose, field: str = "--pose", allow_overlap: bool = False,
               robot: RobotConfig = RobotConfig()) -> bool:
    """Refuse (ConfigError) a pose (x, y, yaw) that is not finite or whose centre is outside the room;
    one whose footprint overlaps an object or a wall too, unless allow_overlap. Returns whether the
    footprint is clear."""
    vals = [] if isinstance(pose, (str, bytes)) else [v.item() if isinstance(v, np.generic) else v for v in pose]
    check(len(vals) == 3 and all(_number(v) for v in vals), field, "3 finite numbers: x, y (m), yaw (rad)", pose)
    p = [float(v) for v in vals]
    half = 0.5 * float(scene.room_size)
    check(abs(p[0]) < half and abs(p[1]) < half, field, f"inside the room (|x|, |y| < {half:g} m)", p)
    clear = bool(_footprint_clear(scene, jnp.asarray(p, jnp.float32), robot, 0.0))
    if not clear and not allow_overlap:
        raise ConfigError(f"{field} {' '.join(f'{v:g}' for v in p)} puts the robot's footprint over an object or "
                          "a wall; move it, or pass --allow-overlap to use it anyway")
    return clear


def objects_through_walls(scene: Scene) -> list[str]:
    """One line per object of a scene file whose footprint reaches through a wall, naming it by its
    path (`objects[i]`: slot i is the file's i-th object); empty when every object is inside."""
    past = np.asarray(through_walls(scene))
    return [f"objects[{i}] reaches {past[i]:.3g} m through a wall" for i in np.flatnonzero(past > WALL_TOLERANCE)]


def through_walls_phrase(scene: Scene) -> str | None:
    """`objects_through_walls` in one phrase: the first, and how many more; None when there is none."""
    bad = objects_through_walls(scene)
    return None if not bad else bad[0] + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else "")


def check_inside_walls(scene: Scene, field: str = "--scene") -> None:
    """Refuse (ConfigError) a scene with an object through a wall: physics would start it in penetration."""
    bad = through_walls_phrase(scene)
    if bad:
        raise ConfigError(f"{field}: {bad}; physics would start it in penetration: move it inside the room")


def scene_to_dict(scene: Scene) -> dict:
    """The JSON scene format of one (unbatched) Scene; invalid slots are left out."""
    s = jax.tree.map(np.asarray, scene)
    objects = []
    for i in np.flatnonzero(s.valid):
        k, size = int(s.kind[i]), [round(float(v), 6) for v in s.size[i]]
        xy = [round(float(v), 6) for v in s.xy[i]]
        if k == BOX:
            objects.append({"kind": "box", "size": size, "xy": xy, "yaw": round(float(s.yaw[i]), 6)})
        elif k == SPHERE:
            objects.append({"kind": "sphere", "size": size[:1], "xy": xy})
        else:
            objects.append({"kind": "cylinder", "size": [size[0], size[2]], "xy": xy,
                            "yaw": round(float(s.yaw[i]), 6), "lying": k == LYING_CYLINDER})
    return {"room": {"size": round(float(s.room_size), 6)}, "objects": objects}


def _no_duplicates(pairs: list) -> dict:
    """json's object hook: a key given twice is an error, not the last one silently winning."""
    keys = [k for k, _ in pairs]
    dup = next((k for k in keys if keys.count(k) > 1), None)
    if dup is not None:
        raise ValueError(f"the key {dup!r} is given twice in one object")
    return dict(pairs)


def load_scene(path: str | Path, n_slots: int | None = None) -> Scene:
    """Reads a JSON scene file (see `scene_from_dict`)."""
    try:
        data = json.loads(Path(path).read_text(), object_pairs_hook=_no_duplicates)
    except (OSError, ValueError, RecursionError) as e:   # ValueError: bad JSON, bad UTF-8, a repeated key
        raise ConfigError(f"scene file {path} could not be read as JSON: {e}") from None
    try:
        return scene_from_dict(data, n_slots)
    except ConfigError as e:
        raise ConfigError(f"scene file {path}: {e}") from None


def save_scene(scene: Scene, path: str | Path) -> None:
    """Writes one Scene as a JSON scene file, atomically."""
    write_text_atomic(path, json.dumps(scene_to_dict(scene), indent=1))
