"""Rooms of random objects and robot poses, as fixed-shape pytrees.

A `Scene` holds up to N objects in padded arrays with a validity mask, so that a batch of rooms stacks
into one pytree with a leading batch axis added by `jax.vmap`. All lengths are metres, all angles
radians. The room is centred on the origin with walls at x, y = +-room_size/2 and the floor at z = 0.

Object kinds (`Scene.kind`):

====  ===============  ==========================================================
code  kind             `Scene.size` = full extents along the object's local x, y, z
====  ===============  ==========================================================
0     box              (sx, sy, sz): box edges; local axes = world axes turned by yaw
1     sphere           (d, d, d): diameter
2     upright cylinder (d, d, L): diameter, length; the axis (local z) is vertical
3     lying cylinder   (d, d, L): the axis (local z) is horizontal along the yaw direction
====  ===============  ==========================================================

Every object rests on the floor. A pose is (x, y, yaw) with yaw 0 facing +x.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from curiojax.infra.errors import check

BOX, SPHERE, CYLINDER, LYING_CYLINDER = 0, 1, 2, 3
KIND_NAMES = ("box", "sphere", "upright cylinder", "lying cylinder")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Scene:
    """One room. Arrays are (N, ...) for N object slots; `valid` marks the slots in use.

    kind: (N,) int32 kind code (see module docstring).
    size: (N, 3) float32 full extents in the object's local frame, metres.
    xy: (N, 2) float32 centre on the floor plane, metres.
    yaw: (N,) float32 heading of the local x axis (lying cylinder: of its axis), radians.
    valid: (N,) bool slot in use.
    room_size: () float32 side of the square room, metres.
    wall_height: () float32 height of the walls, metres.
    """

    kind: jax.Array
    size: jax.Array
    xy: jax.Array
    yaw: jax.Array
    valid: jax.Array
    room_size: jax.Array
    wall_height: jax.Array

    @property
    def n_slots(self) -> int:
        return self.kind.shape[-1]


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """How random rooms are drawn.

    room_size: side of the square room (m). n_objects: object slots (a room may place fewer when it
    runs out of space; see `Scene.valid`). min_size/max_size: range of every size parameter (m).
    kind_weights: relative frequency of box, sphere, upright cylinder, lying cylinder.
    placement_tries: random positions tried per object before its slot is left empty.
    gap: minimum free distance between the bounding circles of two objects (m).
    """

    room_size: float = 3.0
    n_objects: int = 100
    min_size: float = 0.10
    max_size: float = 0.40
    kind_weights: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    wall_height: float = 1.0
    placement_tries: int = 32
    gap: float = 0.02

    def __post_init__(self):
        check(1.0 <= self.room_size <= 100.0, "room_size", "in [1, 100] m", self.room_size)
        check(isinstance(self.n_objects, int) and 0 <= self.n_objects <= 10_000,
               "objects", "an integer in [0, 10000]", self.n_objects)
        check(0.01 <= self.min_size <= self.max_size, "min_size", "in [0.01, max_size] m", self.min_size)
        check(self.max_size <= self.room_size / 4, "max_size", "at most room_size/4", self.max_size)
        check(len(self.kind_weights) == 4 and min(self.kind_weights) >= 0 and sum(self.kind_weights) > 0,
               "kind_weights", "4 non-negative numbers with a positive sum", self.kind_weights)
        check(0.1 <= self.wall_height <= 10.0, "wall_height", "in [0.1, 10] m", self.wall_height)
        check(1 <= self.placement_tries <= 1024, "placement_tries", "in [1, 1024]", self.placement_tries)
        check(0.0 <= self.gap <= 1.0, "gap", "in [0, 1] m", self.gap)


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """The Kurt3D body (m): length along x, width along y, height; and how it is set down in a room.

    pose_tries: uniform poses tried for a free spot. clearance: the gap its footprint keeps from objects
    and walls. wall_margin: a further gap from the walls (poses near a wall are partly decided by it).
    turn_clearance: the radius (m) of a circle around the pose centre also cleared of objects when the
    robot is set down (0: only the footprint), e.g. the circle its corners sweep turning in place
    (0.28 m), which the scanner, looking ahead, mostly cannot see."""

    length: float = 0.45
    width: float = 0.33
    height: float = 0.47
    pose_tries: int = 64
    clearance: float = 0.02
    wall_margin: float = 0.0
    turn_clearance: float = 0.0

    def __post_init__(self):
        for name in ("length", "width", "height"):
            v = getattr(self, name)
            check(0.05 <= v <= 2.0, name, "in [0.05, 2] m", v)
        check(1 <= self.pose_tries <= 4096, "pose_tries", "in [1, 4096]", self.pose_tries)
        check(0.0 <= self.clearance <= 1.0, "clearance", "in [0, 1] m", self.clearance)
        check(0.0 <= self.wall_margin <= 5.0, "wall_margin", "in [0, 5] m", self.wall_margin)
        check(0.0 <= self.turn_clearance <= 5.0, "turn_clearance", "in [0, 5] m", self.turn_clearance)


# ----------------------------------------------------------------------------------------------
# Derived geometry

def height(scene: Scene) -> jax.Array:
    """(N,) vertical extent of each object (m)."""
    lying = scene.kind == LYING_CYLINDER
    return jnp.where(lying, scene.size[..., 0], scene.size[..., 2])


def centre(scene: Scene) -> jax.Array:
    """(N, 3) world centre of each object (m); objects rest on the floor."""
    return jnp.concatenate([scene.xy, 0.5 * height(scene)[..., None]], axis=-1)


def rotation(scene: Scene) -> jax.Array:
    """(N, 3, 3) local-to-world rotation; column k is the object's local axis k in world coordinates.

    A lying cylinder's local z (its axis) is horizontal along the yaw direction, its local x is up.
    """
    c, s = jnp.cos(scene.yaw), jnp.sin(scene.yaw)
    z0, o1 = jnp.zeros_like(c), jnp.ones_like(c)
    upright = jnp.stack([jnp.stack([c, -s, z0], -1),
                         jnp.stack([s, c, z0], -1),
                         jnp.stack([z0, z0, o1], -1)], -2)
    lying = jnp.stack([jnp.stack([z0, s, c], -1),
                       jnp.stack([z0, -c, s], -1),
                       jnp.stack([o1, z0, z0], -1)], -2)
    is_lying = (scene.kind == LYING_CYLINDER)[..., None, None]
    return jnp.where(is_lying, lying, upright)


def bounding_radius(scene: Scene) -> jax.Array:
    """(N,) radius of a sphere around the centre that contains the object (m)."""
    half = 0.5 * scene.size
    box_r = jnp.linalg.norm(half, axis=-1)
    cyl_r = jnp.sqrt(half[..., 0] ** 2 + half[..., 2] ** 2)
    return jnp.where(scene.kind == BOX, box_r, jnp.where(scene.kind == SPHERE, half[..., 0], cyl_r))


def footprint_radius(scene: Scene) -> jax.Array:
    """(N,) radius of a circle on the floor around the centre that contains the object's footprint (m)."""
    hx, hy, rho = footprint(scene)[1:]
    return jnp.sqrt(hx ** 2 + hy ** 2) + rho


WALL_TOLERANCE = 1e-6  # m: an object touching a wall is inside (float32 rounding of its numbers)


def through_walls(scene: Scene) -> jax.Array:
    """(N,) how far (m) each object's footprint reaches past the nearest wall; <= 0 inside the room,
    -inf for an empty slot. Physics would start such an object in penetration with the wall."""
    yaw, hx, hy, rho = footprint(scene)
    c, s = jnp.abs(jnp.cos(yaw)), jnp.abs(jnp.sin(yaw))
    reach = jnp.stack([c * hx + s * hy, s * hx + c * hy], axis=-1) + rho[..., None]   # (N, 2) m along x, y
    past = jnp.max(jnp.abs(scene.xy) + reach, axis=-1) - 0.5 * jnp.asarray(scene.room_size)[..., None]
    return jnp.where(scene.valid, past, -jnp.inf)


def footprint(scene: Scene) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Each object's footprint on the floor as a rounded rectangle: heading (N,) rad of its x side,
    half-sides hx, hy (N,) m and rounding radius (N,) m (a disc is a rectangle of zero sides)."""
    half = 0.5 * scene.size
    is_box = scene.kind == BOX
    round_ = (scene.kind == SPHERE) | (scene.kind == CYLINDER)
    hx = jnp.where(is_box, half[..., 0], jnp.where(round_, 0.0, half[..., 2]))
    hy = jnp.where(is_box, half[..., 1], jnp.where(round_, 0.0, half[..., 0]))
    return scene.yaw, hx, hy, jnp.where(round_, half[..., 0], 0.0)


def footprints_gap(xy_a, yaw_a, hx_a, hy_a, rho_a, xy_b, yaw_b, hx_b, hy_b, rho_b) -> jax.Array:
    """Separating-axis gap (m, > 0 when apart) between rounded rectangles; broadcasts over leading axes.

    Axes tested: both rectangles' sides and the line of centres. Exact for rectangle pairs and disc
    pairs; for a disc near a rectangle's corner it errs on the side of overlap.
    """
    delta = xy_b - xy_a
    dist = jnp.linalg.norm(delta, axis=-1, keepdims=True)
    centre_axis = jnp.where(dist > 1e-9, delta / jnp.maximum(dist, 1e-9), jnp.array([1.0, 0.0]))
    axes = [jnp.stack([jnp.cos(yaw_a), jnp.sin(yaw_a)], -1), jnp.stack([-jnp.sin(yaw_a), jnp.cos(yaw_a)], -1),
            jnp.stack([jnp.cos(yaw_b), jnp.sin(yaw_b)], -1), jnp.stack([-jnp.sin(yaw_b), jnp.cos(yaw_b)], -1)]
    ax_a, ay_a, ax_b, ay_b = axes
    gaps = []
    for u in axes + [centre_axis]:
        dot = lambda p, q: jnp.sum(p * q, axis=-1)
        ext_a = hx_a * jnp.abs(dot(ax_a, u)) + hy_a * jnp.abs(dot(ay_a, u)) + rho_a
        ext_b = hx_b * jnp.abs(dot(ax_b, u)) + hy_b * jnp.abs(dot(ay_b, u)) + rho_b
        gaps.append(jnp.abs(dot(delta, u)) - ext_a - ext_b)
    return jnp.max(jnp.stack(gaps), axis=0)


# ----------------------------------------------------------------------------------------------
# Random rooms and poses

def random_scene(key: jax.Array, config: SceneConfig = SceneConfig()) -> Scene:
    """Draws one room: `config.n_objects` slots, each a random kind, size, yaw and free position.

    Objects are placed one after another, each at the first of `placement_tries` uniform positions
    whose footprint circle keeps `gap` from the walls and from every object placed before; a slot with
    no free position stays invalid. Pure and jit/vmap-able: the shapes depend on `config` only.
    """
    n = config.n_objects
    k_kind, k_size, k_yaw, k_pos = jax.random.split(key, 4)
    weights = jnp.asarray(config.kind_weights, jnp.float32)
    kind = jax.random.choice(k_kind, 4, (n,), p=weights / weights.sum()).astype(jnp.int32)
    raw = jax.random.uniform(k_size, (n, 3), minval=config.min_size, maxval=config.max_size)
    # Spheres and cylinders are round: their local x and y extents are the one diameter.
    round_ = (kind != BOX)[:, None]
    size = jnp.where(round_, jnp.stack([raw[:, 0], raw[:, 0], raw[:, 2]], -1), raw)
    size = jnp.where((kind == SPHERE)[:, None], raw[:, :1].repeat(3, axis=1), size)
    yaw = jax.random.uniform(k_yaw, (n,), minval=-math.pi, maxval=math.pi)
    yaw = jnp.where(kind == SPHERE, 0.0, yaw)
    proto = Scene(kind=kind, size=size, xy=jnp.zeros((n, 2)), yaw=yaw, valid=jnp.ones(n, bool),
                  room_size=jnp.float32(config.room_size), wall_height=jnp.float32(config.wall_height))
    fyaw, fhx, fhy, frho = footprint(proto)
    reach = footprint_radius(proto)
    half_room = 0.5 * config.room_size

    def place(carry, inputs):
        xy_all, placed = carry
        i, key_i = inputs
        lim = half_room - reach[i] - config.gap
        cand = jax.random.uniform(key_i, (config.placement_tries, 2), minval=-1.0, maxval=1.0) * lim
        gap = footprints_gap(cand[:, None], fyaw[i], fhx[i], fhy[i], frho[i],
                             xy_all[None], fyaw[None], fhx[None], fhy[None], frho[None])
        ok = jnp.all((gap >= config.gap) | ~placed[None], axis=1) & (lim > 0)
        first = jnp.argmax(ok)
        found = ok[first]
        xy_all = xy_all.at[i].set(jnp.where(found, cand[first], xy_all[i]))
        placed = placed.at[i].set(found)
        return (xy_all, placed), None

    keys = jax.random.split(k_pos, n)
    (xy, valid), _ = jax.lax.scan(place, (jnp.zeros((n, 2)), jnp.zeros(n, bool)), (jnp.arange(n), keys))
    return dataclasses.replace(proto, xy=xy, valid=valid)


def robot_corners(pose: jax.Array, robot: RobotConfig = RobotConfig()) -> jax.Array:
    """(4, 2) world (x, y) of the corners of the robot's rectangle at `pose` (m)."""
    hx, hy = 0.5 * robot.length, 0.5 * robot.width
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    corners = jnp.array([[hx, hy], [hx, -hy], [-hx, hy], [-hx, -hy]])
    return pose[:2] + corners @ jnp.array([[c, s], [-s, c]])


def footprint_clear(scene: Scene, pose: jax.Array, robot: RobotConfig = RobotConfig(),
                    clearance: float | None = None, wall_clearance: float | None = None) -> jax.Array:
    """() bool: the robot's rectangle at `pose` (x, y, yaw) keeps `clearance` (m; default
    `robot.clearance`) from every valid object's footprint and `wall_clearance` (default: clearance)
    from the walls. A negative clearance tolerates that much overlap (a robot in contact after a stall)."""
    clearance = robot.clearance if clearance is None else clearance
    wall_clearance = clearance if wall_clearance is None else wall_clearance
    inside = jnp.all(jnp.abs(robot_corners(pose, robot)) <= 0.5 * scene.room_size - wall_clearance)
    fyaw, fhx, fhy, frho = footprint(scene)
    gap = footprints_gap(pose[:2], pose[2], 0.5 * robot.length, 0.5 * robot.width, 0.0,
                         scene.xy, fyaw, fhx, fhy, frho)
    return inside & jnp.all((gap >= clearance) | ~scene.valid)


def walls_gap(scene: Scene, pose: jax.Array, robot: RobotConfig = RobotConfig()) -> jax.Array:
    """() the smallest gap (m) between the robot's rectangle at `pose` and the walls (< 0: through one)."""
    return 0.5 * scene.room_size - jnp.max(jnp.abs(robot_corners(pose, robot)))


def random_pose(key: jax.Array, scene: Scene, robot: RobotConfig = RobotConfig()) -> tuple[jax.Array, jax.Array]:
    """Draws a robot pose (3,) = (x, y, yaw) whose footprint is free (see `footprint_clear`) and, with
    `robot.wall_margin`, keeps that much more from the walls.

    Tries `robot.pose_tries` uniform poses and returns the first free one with ok=True; when none is
    free it returns the last try with ok=False, so callers can drop or redraw it.
    """
    k_xy, k_yaw = jax.random.split(key)
    t = robot.pose_tries
    xy = jax.random.uniform(k_xy, (t, 2), minval=-0.5, maxval=0.5) * scene.room_size
    yaw = jax.random.uniform(k_yaw, (t, 1), minval=-math.pi, maxval=math.pi)
    cands = jnp.concatenate([xy, yaw], axis=1)
    walls = robot.clearance + robot.wall_margin
    ok = jax.vmap(lambda p: footprint_clear(scene, p, robot, wall_clearance=walls))(cands)
    first = jnp.where(jnp.any(ok), jnp.argmax(ok), t - 1)
    return cands[first], ok[first]


def clear_footprint(scene: Scene, pose: jax.Array, robot: RobotConfig = RobotConfig()) -> Scene:
    """The scene with every object that the robot's footprint at `pose` (plus clearance) would overlap
    taken away, as an experimenter clears the spot before setting the robot down, and with
    `robot.turn_clearance` every object within that radius of the pose centre too."""
    fyaw, fhx, fhy, frho = footprint(scene)
    gap = footprints_gap(pose[:2], pose[2], 0.5 * robot.length, 0.5 * robot.width, 0.0,
                         scene.xy, fyaw, fhx, fhy, frho)
    keep = gap >= robot.clearance
    if robot.turn_clearance > 0:
        keep &= footprints_gap(pose[:2], 0.0, 0.0, 0.0, robot.turn_clearance, scene.xy, fyaw, fhx, fhy, frho) >= 0
    return dataclasses.replace(scene, valid=scene.valid & keep)


def place_robot(key: jax.Array, scene: Scene, robot: RobotConfig = RobotConfig()) -> tuple[jax.Array, Scene]:
    """A robot pose (3,) and the scene it stands in.

    A free pose (`random_pose`) when one is found; otherwise a uniform pose inside the walls, with the
    objects under the robot cleared away (`clear_footprint`). A 100-object 3 x 3 m room is packed so
    densely that the second case is the common one. Pure; jit/vmap-able.
    """
    k_free, k_xy, k_yaw = jax.random.split(key, 3)
    pose, ok = random_pose(k_free, scene, robot)
    margin = 0.5 * math.hypot(robot.length, robot.width) + robot.clearance + robot.wall_margin
    xy = jax.random.uniform(k_xy, (2,), minval=-1.0, maxval=1.0) * (0.5 * scene.room_size - margin)
    fallback = jnp.concatenate([xy, jax.random.uniform(k_yaw, (1,), minval=-math.pi, maxval=math.pi)])
    pose = jnp.where(ok, pose, fallback)
    return pose, clear_footprint(scene, pose, robot)
