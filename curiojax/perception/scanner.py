"""The 3D laser range scanner: analytic ray casting against walls, floor and every object kind.

Geometry (all defaults of `ScannerConfig`):

* The scanner sits on top of the robot at its front edge, `mount` = (0.225, 0, 0.50) m in the robot
  frame (x forward, y left, z up from the floor). Every ray points into the robot's front half-space,
  so the robot's own body never shows in a scan and is not modelled.
* Rays form a regular grid of `height` x `width` = 720 x 720 directions. Column j has azimuth
  a_j = +fov/2 - (j + 1/2) fov / width (fov = 180 deg: column 0 looks left, +y); row i has elevation
  e_i = el_max - (i + 1/2) (el_max - el_min) / height with el_max = +10 deg and el_min = -80 deg
  (row 0 looks up). The sensor-frame direction is (cos e cos a, cos e sin a, sin e). From 0.50 m up,
  the lowest row meets the floor 0.09 m in front of the scanner; the paper's "+-32.8 deg" would
  leave the first metre of floor unseen (docs/design.md), so the sweep is configurable.
* A ray's range is the distance to the first surface along it: objects, the floor (z = 0) or the
  walls (inner faces at +-room_size/2, `Scene.wall_height` high). A ray that hits nothing (over the
  walls) reads `max_range` = 8.0 m. Gaussian noise of std `noise` m is added to every hit, clipped
  to [0, max_range].
* The image is down-scaled by `downscale` = 2 with a block mean of ranges: 720 x 720 -> 360 x 360.

Every object is an intersection of three slabs and one axis-aligned quadric in its local frame
(box: three finite slabs; sphere: x^2+y^2+z^2 <= r^2; cylinder: x^2+y^2 <= r^2 and a slab in z),
so one branch-free formula handles every kind and orientation.

Culling (exact): rays are grouped in tiles of `tile` x `tile` rays. Each object's bounding sphere
subtends an angular box as seen from the scanner; for each tile the `candidates` nearest objects
whose angular box meets the tile are tested, in `LEVELS`: every tile its first two, the tiles that meet
most objects the rest. A ray is certified when its hit is nearer than the nearest object left out of
its tile's tests (candidate K+1, or the first a level's budget left out); the tiles holding the few
uncertified rays (as many tiles as `fallback_rays` rays fill, those with most uncertified rays first)
are cast again against every object. `ScanInfo.inexact_rays` counts rays
beyond that budget, which is 0 unless the budget is set too small.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp

from curiojax.infra.errors import check
from curiojax.world.scene import BOX, SPHERE, Scene, bounding_radius, centre, rotation

_BIG = 1e6  # half-width of an unbounded slab (m)


@dataclasses.dataclass(frozen=True)
class ScannerConfig:
    """Scanner geometry, noise and culling. Angles in degrees here (user-facing), metres elsewhere."""

    width: int = 720
    height: int = 720
    fov_deg: float = 180.0
    el_min_deg: float = -80.0
    el_max_deg: float = 10.0
    mount: tuple[float, float, float] = (0.225, 0.0, 0.50)
    max_range: float = 8.0
    noise: float = 0.005
    downscale: int = 2
    tile: int = 16
    candidates: int = 8
    fallback_rays: int = 4096

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            check(isinstance(v, int) and 2 <= v <= 8192, name, "an integer in [2, 8192]", v)
        check(0 < self.fov_deg <= 180.0, "fov_deg", "in (0, 180]", self.fov_deg)
        check(-90.0 < self.el_min_deg < self.el_max_deg < 90.0, "el_min_deg/el_max_deg",
               "-90 < el_min_deg < el_max_deg < 90", (self.el_min_deg, self.el_max_deg))
        check(len(self.mount) == 3 and self.mount[2] > 0, "mount", "(x, y, z) with z > 0 m", self.mount)
        check(0.5 <= self.max_range <= 1000.0, "max_range", "in [0.5, 1000] m", self.max_range)
        check(0.0 <= self.noise <= 1.0, "noise", "in [0, 1] m", self.noise)
        check(self.downscale >= 1 and self.width % self.downscale == 0 and self.height % self.downscale == 0,
               "downscale", "a positive divisor of width and height", self.downscale)
        check(self.tile >= 1 and self.width % self.tile == 0 and self.height % self.tile == 0,
               "tile", "a positive divisor of width and height", self.tile)
        check(self.candidates >= 1, "candidates", "at least 1", self.candidates)
        check(self.fallback_rays >= 0, "fallback_rays", "at least 0", self.fallback_rays)

    @property
    def image_shape(self) -> tuple[int, int]:
        """(rows, columns) of the down-scaled range image."""
        return self.height // self.downscale, self.width // self.downscale


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ScanInfo:
    """Diagnostics of one scan: rays the tile culling could not certify, and how many of those were
    left inexact because the fallback budget ran out (0 means every ray is exact)."""

    uncertified_rays: jax.Array
    inexact_rays: jax.Array


def angles(rows: int, cols: int, config: ScannerConfig) -> tuple[jax.Array, jax.Array]:
    """Elevations (rows,) and azimuths (cols,) in radians of a rows x cols grid over the field of view."""
    fov = math.radians(config.fov_deg)
    lo, hi = math.radians(config.el_min_deg), math.radians(config.el_max_deg)
    az = 0.5 * fov - (jnp.arange(cols) + 0.5) * fov / cols
    el = hi - (jnp.arange(rows) + 0.5) * (hi - lo) / rows
    return el, az


def directions(rows: int, cols: int, config: ScannerConfig) -> jax.Array:
    """(rows, cols, 3) unit ray directions in the sensor frame (x forward, y left, z up)."""
    el, az = angles(rows, cols, config)
    ce = jnp.cos(el)[:, None]
    return jnp.stack([ce * jnp.cos(az)[None], ce * jnp.sin(az)[None],
                      jnp.broadcast_to(jnp.sin(el)[:, None], (rows, cols))], -1)


def grid_world_directions(pose: jax.Array, rows: int, cols: int, config: ScannerConfig) -> jax.Array:
    """(rows, cols, 3) unit world directions of the scanner's ray grid at a robot pose (x, y, yaw)."""
    el, az = angles(rows, cols, config)
    return jnp.moveaxis(_grid_dirs(el[:, None], az[None, :] + pose[2]), 0, -1)


def _grid_dirs(el, az_world):
    """Unit world directions (3, ...), components first, from broadcastable elevations and world azimuths
    (rad). Components first because XLA:CPU does not vectorise loops over a minor axis of 3: the floor and
    walls took 10x longer on (..., 3) directions, the same arithmetic."""
    ce = jnp.cos(el)
    return jnp.stack(jnp.broadcast_arrays(ce * jnp.cos(az_world), ce * jnp.sin(az_world), jnp.sin(el)), 0)


def sensor_origin(pose: jax.Array, config: ScannerConfig) -> jax.Array:
    """(3,) world position of the scanner (m) for a robot pose (x, y, yaw)."""
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    mx, my, mz = config.mount
    return jnp.stack([pose[0] + c * mx - s * my, pose[1] + s * mx + c * my, jnp.asarray(mz, pose.dtype)])


# ----------------------------------------------------------------------------------------------
# Primitive intersections

@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Primitives:
    """Objects as slab-and-quadric solids in their local frames. Arrays are (N, ...).

    centre (N, 3) m, rot (N, 3, 3) local-to-world, half (N, 3) slab half-widths (m, _BIG when
    unbounded), quad (N, 3) quadric weights, r2 (N,) quadric radius squared (m^2), radius (N,)
    bounding sphere (m), valid (N,) bool.
    """

    centre: jax.Array
    rot: jax.Array
    half: jax.Array
    quad: jax.Array
    r2: jax.Array
    radius: jax.Array
    valid: jax.Array


def primitives(scene: Scene) -> Primitives:
    """Slab-and-quadric description of every object of a scene."""
    half_size = 0.5 * scene.size
    is_box = (scene.kind == BOX)[:, None]
    is_sphere = (scene.kind == SPHERE)[:, None]
    half = jnp.where(is_box, half_size,
                     jnp.where(is_sphere, _BIG, jnp.concatenate(
                         [jnp.full_like(half_size[:, :2], _BIG), half_size[:, 2:]], axis=1)))
    quad = jnp.where(is_box, 0.0, jnp.where(is_sphere, 1.0, jnp.array([1.0, 1.0, 0.0])))
    r2 = jnp.where(scene.kind == BOX, 1.0, half_size[:, 0] ** 2)
    return Primitives(centre=centre(scene), rot=rotation(scene), half=half, quad=quad, r2=r2,
                      radius=bounding_radius(scene), valid=scene.valid)


def convex_hit(o: jax.Array, d: jax.Array, half: jax.Array, quad: jax.Array, r2: jax.Array) -> jax.Array:
    """Distance along a ray to a slab-and-quadric solid, in its local frame; inf when missed.

    o, d: (..., 3) ray origin (m) and unit direction; half, quad: (..., 3); r2: (...). Broadcasts.
    A ray starting inside the solid reads 0. Written per component, without reductions over the
    size-3 axis, so that XLA fuses the whole test into the caller's min over objects.
    """
    tiny = 1e-12
    t_in, t_out = -jnp.inf, jnp.inf
    a = b = c = 0.0
    for k in range(3):
        ok, dk, hk, qk = o[..., k], d[..., k], half[..., k], quad[..., k]
        inv = 1.0 / jnp.where(jnp.abs(dk) < tiny, tiny, dk)
        t1, t2 = (-hk - ok) * inv, (hk - ok) * inv
        t_in = jnp.maximum(t_in, jnp.minimum(t1, t2))
        t_out = jnp.minimum(t_out, jnp.maximum(t1, t2))
        a, b, c = a + qk * dk * dk, b + qk * ok * dk, c + qk * ok * ok
    c = c - r2
    # b^2 - a c by Lagrange's identity, a r^2 - sum_{i<j} q_i q_j (o_i d_j - o_j d_i)^2: no cancellation
    # of large terms, so rays grazing a sphere or cylinder resolve to within float32 rounding of the rim.
    cross = sum(quad[..., i] * quad[..., j] * (o[..., i] * d[..., j] - o[..., j] * d[..., i]) ** 2
                for i, j in ((0, 1), (0, 2), (1, 2)))
    disc = a * r2 - cross
    has_a = a > 1e-9
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    # Stable roots of a t^2 + 2 b t + c: q = -(b + sign(b) root), t = q / a and c / q.
    qv = -(b + jnp.where(b >= 0, root, -root))
    qv = jnp.where(jnp.abs(qv) < tiny, -tiny, qv)
    ra, rb = qv / jnp.where(has_a, a, 1.0), c / qv
    t_in = jnp.maximum(t_in, jnp.where(has_a, jnp.minimum(ra, rb), -jnp.inf))
    t_out = jnp.minimum(t_out, jnp.where(has_a, jnp.maximum(ra, rb), jnp.inf))
    # Without a quadratic term the quadric constraint is c <= 0 for every t (or never).
    q_miss = jnp.where(has_a, disc < 0, c > 0)
    hit = (~q_miss) & (t_in <= t_out) & (t_out > 0)
    return jnp.where(hit, jnp.maximum(t_in, 0.0), jnp.inf)


def _local_origin(prims_rot, prims_centre, origin):
    """Ray origin in each object's frame: rot (..., 3, 3), centre (..., 3), origin (3,) -> (..., 3)."""
    o = origin - prims_centre
    return jnp.sum(prims_rot * o[..., :, None], axis=-2)


def _local_origin_xla(prims_rot, prims_centre, origin):
    """`_local_origin` without its reduction, which XLA:CPU hands to YNNPACK (a fifteenth of a scan for
    48,600 sums of 3). In `_levelled_hits`' fusion XLA (jax 0.10.2) contracts this order of the terms
    into YNNPACK's chain fma(r2, o2, fma(r1, o1, r0 o0)), so the ranges stay bit for bit those of the
    top-k casting (tests/test_scan.py checks the scans); elsewhere its rounding may differ by an ulp."""
    o = origin - prims_centre
    term = lambda j: prims_rot[..., j, :] * o[..., j, None]   # noqa: E731
    return (term(0) + term(2)) + term(1)


def _local_direction(prims_rot, d):
    """rot (..., 3, 3), d (3, ...) world directions, components first -> (..., 3) in each object's frame."""
    return jnp.stack([prims_rot[..., 0, i] * d[0] + prims_rot[..., 1, i] * d[1]
                      + prims_rot[..., 2, i] * d[2] for i in range(3)], -1)


def environment_hit(origin: jax.Array, d: jax.Array, room_size: jax.Array, wall_height: jax.Array) -> jax.Array:
    """Distance (...) from `origin` (3,) along directions d (..., 3) to the floor or a wall; inf over the walls."""
    return _environment_hit(origin, jnp.moveaxis(d, -1, 0), room_size, wall_height)


def _environment_hit(origin, d, room_size, wall_height):
    """`environment_hit` of directions d (3, ...), components first."""
    t_floor = jnp.where(d[2] < 0, -origin[2] / jnp.minimum(d[2], -1e-12), jnp.inf)
    half = 0.5 * room_size

    def wall(k):
        dk = jnp.where(jnp.abs(d[k]) < 1e-12, 1e-12, d[k])
        return (jnp.sign(dk) * half - origin[k]) / dk

    t_walls = jnp.minimum(wall(0), wall(1))
    z_at_wall = origin[2] + t_walls * d[2]
    t_wall = jnp.where((z_at_wall <= wall_height) & (t_walls >= 0), t_walls, jnp.inf)
    return jnp.minimum(t_floor, t_wall)


def cast_dense(prims: Primitives, origin: jax.Array, d: jax.Array) -> jax.Array:
    """Distance (R,) from `origin` (3,) along R directions d (R, 3) to the nearest valid object, testing
    every object (no culling); inf when none is hit."""
    return _cast_dense(prims, origin, jnp.moveaxis(d, -1, 0))


def _cast_dense(prims: Primitives, origin, d):
    """`cast_dense` of directions d (3, R), components first."""
    o_loc = _local_origin(prims.rot[None], prims.centre[None], origin)
    d_loc = _local_direction(prims.rot[None], d[:, :, None])
    t = convex_hit(o_loc, d_loc, prims.half[None], prims.quad[None], prims.r2[None])
    return jnp.min(jnp.where(prims.valid[None], t, jnp.inf), axis=-1)


def cast_rays(scene: Scene, origin: jax.Array, dirs: jax.Array, max_range: float) -> jax.Array:
    """Ranges (...) in metres along unit world directions dirs (..., 3) from a world point origin (3,):
    nearest hit among the objects, floor and walls, every object tested; `max_range` when nothing is hit.
    The exact reference for `scan_raw`'s culling, and a caster for arbitrary rays."""
    flat = dirs.reshape(-1, 3)
    t = jnp.minimum(environment_hit(origin, flat, scene.room_size, scene.wall_height),
                    cast_dense(primitives(scene), origin, flat))
    return jnp.minimum(t, max_range).reshape(dirs.shape[:-1])


# ----------------------------------------------------------------------------------------------
# The scan

def _tile_meets(prims: Primitives, origin, yaw, el, az, config: ScannerConfig):
    """Each object's near distance gap (N,) (its bounding sphere's, 0 from inside) and whether its
    angular bounding box meets each tile, meets (Tr, Tc, N)."""
    v = prims.centre - origin
    dist = jnp.linalg.norm(v, axis=-1)
    radius = prims.radius + 1e-4
    inside = dist <= radius
    beta = jnp.arcsin(jnp.clip(radius / jnp.maximum(dist, 1e-9), 0.0, 1.0))
    el_c = jnp.arcsin(jnp.clip(v[:, 2] / jnp.maximum(dist, 1e-9), -1.0, 1.0))
    az_c = jnp.arctan2(v[:, 1], v[:, 0]) - yaw
    # A cone of half-angle beta around elevation el_c spans azimuths within asin(sin beta / cos el_c).
    pole = inside | (jnp.abs(el_c) + beta >= 0.5 * math.pi - 1e-6)
    daz = jnp.where(pole, jnp.pi, jnp.arcsin(jnp.clip(jnp.sin(beta) / jnp.maximum(jnp.cos(el_c), 1e-9), 0.0, 1.0)))
    t = config.tile
    el_t = el.reshape(-1, t)
    az_t = az.reshape(-1, t)
    el_mid, el_half = 0.5 * (el_t[:, 0] + el_t[:, -1]), 0.5 * jnp.abs(el_t[:, 0] - el_t[:, -1])
    az_mid, az_half = 0.5 * (az_t[:, 0] + az_t[:, -1]), 0.5 * jnp.abs(az_t[:, 0] - az_t[:, -1])
    eps = 1e-5
    el_ok = jnp.abs(el_mid[:, None] - el_c[None]) <= el_half[:, None] + beta[None] + eps      # (Tr, N)
    az_diff = jnp.abs(jnp.angle(jnp.exp(1j * (az_mid[:, None] - az_c[None]))))
    az_ok = az_diff <= az_half[:, None] + daz[None] + eps                                       # (Tc, N)
    meets = (el_ok[:, None, :] & az_ok[None, :, :]) | inside[None, None]
    meets = meets & prims.valid[None, None]
    gap = jnp.maximum(dist - radius, 0.0)
    return gap, meets


def _top_k_candidates(gap, meets, k: int):
    """The tile's K nearest meeting objects by a top_k per tile: (idx, near) (Tr, Tc, K), and the near
    distance (Tr, Tc) of the nearest one left out (inf when none is)."""
    near = jnp.where(meets, gap, jnp.inf)
    n = gap.shape[0]
    if k < n:
        neg, idx = jax.lax.top_k(-near, k + 1)
        return idx[..., :k], -neg[..., :k], -neg[..., k]
    order = jnp.argsort(near, axis=-1)
    return order, jnp.take_along_axis(near, order, -1), jnp.full(near.shape[:2], jnp.inf)


def _ranked_candidates(gap, meets, k: int):
    """As `_top_k_candidates`, the same objects in the same order: the objects ranked once by distance
    (ties: lower index first, as top_k), then per tile the first k + 1 that meet it by a cumulative
    count. XLA:CPU sorts all N for a top_k (a fifth of the data step's time there)."""
    n = gap.shape[0]
    order = jnp.argsort(gap, stable=True)
    seen = jnp.cumsum(meets[..., order], axis=-1, dtype=jnp.int32)                    # (Tr, Tc, N)
    slot = jnp.sum(seen[..., None] <= jnp.arange(k + 1), axis=-2)                     # (Tr, Tc, k + 1)
    found = slot < n
    slot = jnp.minimum(slot, n - 1)
    idx = order[slot]
    near = jnp.where(found, gap[idx], jnp.inf)
    return idx[..., :k], near[..., :k], near[..., k]  # slot k: the nearest left out (inf when none is)


# (candidate slots tested up to, share of the tiles); the last level's None is K.
LEVELS = ((2, 1.0), (4, 0.5), (None, 0.25))


def _levels(k: int, n_tiles: int) -> list[tuple[int, int]]:
    """LEVELS for K candidates and T tiles: [(slots up to, tiles)], the slots rising to K, the first
    level over all tiles."""
    out = []
    for hi, share in LEVELS:
        hi = k if hi is None else min(hi, k)
        if not out or hi > out[-1][0]:
            out.append((hi, n_tiles if not out else max(1, min(n_tiles, math.ceil(share * n_tiles)))))
    return out


def _every_slot_hits(prims: Primitives, origin, d, idx, near, cert):
    """The nearest hit (Tr, Tc, t, t) among all K candidates of every tile, and the tiles' certifying
    distance (Tr, Tc). d (3, Tr, Tc, t, t, 1) ray directions; idx, near (Tr, Tc, K); cert (Tr, Tc)."""
    take = lambda a: a[idx][:, :, None, None]                                       # (Tr, Tc, 1, 1, K, ...)
    rot = take(prims.rot)
    o_loc, d_loc = _local_origin(rot, take(prims.centre), origin), _local_direction(rot, d)
    t_obj = convex_hit(o_loc, d_loc, take(prims.half), take(prims.quad), take(prims.r2))
    return jnp.where(jnp.isfinite(near)[:, :, None, None], t_obj, jnp.inf).min(axis=-1), cert


def _levelled_hits(prims: Primitives, origin, d, idx, near, cert):
    """As `_every_slot_hits` (the same arguments and results), the candidates tested in `LEVELS`: every
    tile its first few, the tiles with most candidates the rest (half the tiles of a paper scan meet no
    object and a quarter one, yet all K slots were tested everywhere). A tile's rays are certified against the nearest
    candidate it did not test, so a tile over a level's budget falls back like any other; within the
    budgets the hits are those of testing all K, bit for bit."""
    tr, tc, t = d.shape[1:4]
    n_tiles = tr * tc
    idx, near, cert = (a.reshape((n_tiles,) + a.shape[2:]) for a in (idx, near, cert))
    # (3, T, 1, t, t): the candidate axis ahead of the rays', so that the intersection's loops run
    # along a tile's row of rays (XLA:CPU vectorises the minor axis; K slots there ran 3x slower)
    d = d.reshape((3, n_tiles, 1, t, t))
    take = lambda a: a[idx].reshape(idx.shape + (1, 1) + a.shape[1:])               # (T, K, 1, 1, ...)
    rot, half, quad, r2 = (take(a) for a in (prims.rot, prims.half, prims.quad, prims.r2))
    o_loc = _local_origin_xla(rot, take(prims.centre), origin)

    def slots(lo: int, hi: int, tiles=None):
        """(T or M, t, t): the nearest hit among candidate slots lo ... hi - 1 of every tile (or of `tiles`)."""
        sel = (lambda a: a) if tiles is None else (lambda a: a[tiles])             # noqa: E731
        cut = lambda a: jax.lax.slice_in_dim(sel(a), lo, hi, axis=1)                # noqa: E731
        d_s = d if tiles is None else d[:, tiles]
        t_s = convex_hit(cut(o_loc), _local_direction(cut(rot), d_s), cut(half), cut(quad), cut(r2))
        return jnp.where(jnp.isfinite(cut(near))[:, :, None, None], t_s, jnp.inf).min(axis=1)

    bounds = _levels(idx.shape[-1], n_tiles)
    t_obj = slots(0, bounds[0][0])
    tested = jnp.full(n_tiles, bounds[0][0])
    if len(bounds) > 1:
        _, most = jax.lax.top_k(jnp.sum(jnp.isfinite(near), axis=-1), bounds[1][1])
        for (lo, _), (hi, m) in zip(bounds, bounds[1:]):
            t_obj = t_obj.at[most[:m]].set(jnp.minimum(t_obj[most[:m]], slots(lo, hi, most[:m])))
            tested = tested.at[most[:m]].set(hi)
    left_out = jnp.concatenate([near, cert[:, None]], axis=1)                        # (T, K + 1)
    cert = jnp.take_along_axis(left_out, tested[:, None], axis=1)[:, 0]
    return t_obj.reshape(tr, tc, t, t), cert.reshape(tr, tc)


@dataclasses.dataclass(frozen=True)
class _Casting:
    """How `scan_raw` picks each tile's candidates and tests them; every casting gives the same ranges."""

    candidates: Callable
    hits: Callable


CASTINGS = {"top-k": _Casting(_top_k_candidates, _every_slot_hits),
            "ranked-levels": _Casting(_ranked_candidates, _levelled_hits)}
# On a CPU ranked-levels, in its layout, takes about a third less of the scan's CPU time than top-k; on an
# H200 (jax 0.11.2) the paper's data step with it did not compile in 200 s, with top-k in 5 s (docs/design.md,
# "The scanner").
PLATFORM_CASTING = {"cpu": "ranked-levels"}


def scan_raw(scene: Scene, pose: jax.Array, config: ScannerConfig = ScannerConfig(),
             casting: str | None = None) -> tuple[jax.Array, ScanInfo]:
    """Noise-free ranges (height, width) in metres of one full-resolution scan, and its diagnostics.

    Rays that hit nothing read `config.max_range`. Pure; jit- and vmap-able over scenes and poses.
    casting: a key of CASTINGS (default: the platform's, PLATFORM_CASTING, else "top-k").
    """
    rows, cols, t = config.height, config.width, config.tile
    tr, tc = rows // t, cols // t
    origin = sensor_origin(pose, config)
    prims = primitives(scene)
    el, az = angles(rows, cols, config)
    # Rays in tile layout (3, Tr, Tc, t, t, 1): component, row-tile, column-tile, row in tile, column in
    # tile, candidate axis. Materialised (the barrier): fused into the intersection kernels, the
    # directions' sines and cosines were evaluated again for every (ray, candidate) in each of them.
    d_tiles = jax.lax.optimization_barrier(_grid_dirs(el.reshape(tr, 1, t, 1, 1),
                                                      az.reshape(1, tc, 1, t, 1) + pose[2]))
    casting = CASTINGS[PLATFORM_CASTING.get(jax.default_backend(), "top-k") if casting is None else casting]
    idx, cand_near, cert = casting.candidates(*_tile_meets(prims, origin, pose[2], el, az, config),
                                              min(config.candidates, prims.valid.shape[0]))
    t_obj, cert = casting.hits(prims, origin, d_tiles, idx, cand_near, cert)
    t_env = _environment_hit(origin, d_tiles[..., 0], scene.room_size, scene.wall_height)
    hit = jnp.minimum(t_env, t_obj)                                                 # (Tr, Tc, t, t)
    uncertified = ~(hit <= cert[:, :, None, None])

    # Fallback, tile by tile: a top_k over tile flags and a gather/scatter of whole tiles stay cheap on
    # a GPU, where compacting single rays out of the image (a cumsum over every ray) cost 8x the scan.
    n_tiles = tr * tc
    budget = min(-(-config.fallback_rays // (t * t)), n_tiles)
    bad_rays = jnp.sum(uncertified, axis=(2, 3)).reshape(n_tiles)
    hit = hit.reshape(n_tiles, t, t)
    n_unc = jnp.sum(bad_rays)
    if budget > 0:
        _, redo = jax.lax.top_k(bad_rays, budget)
        rows_of, cols_of = jnp.divmod(redo, tc)
        el_r = el.reshape(tr, t)[rows_of][:, :, None]                               # (B, t, 1)
        az_r = az.reshape(tc, t)[cols_of][:, None, :] + pose[2]                     # (B, 1, t)
        d_redo = jax.lax.optimization_barrier(_grid_dirs(el_r, az_r).reshape(3, -1))  # as d_tiles
        exact = jnp.minimum(_environment_hit(origin, d_redo, scene.room_size, scene.wall_height),
                            _cast_dense(prims, origin, d_redo)).reshape(budget, t, t)
        hit = hit.at[redo].set(jnp.where((bad_rays[redo] > 0)[:, None, None], exact, hit[redo]))
        n_left = n_unc - jnp.sum(bad_rays[redo])
    else:
        n_left = n_unc
    hit = hit.reshape(tr, tc, t, t).transpose(0, 2, 1, 3).reshape(rows, cols)
    ranges = jnp.minimum(hit, config.max_range)
    info = ScanInfo(uncertified_rays=n_unc, inexact_rays=n_left)
    return ranges, info


def add_noise(key: jax.Array, ranges: jax.Array, config: ScannerConfig) -> jax.Array:
    """Gaussian range noise of std `config.noise` m on every hit; no-hit rays stay at max_range."""
    if config.noise == 0:
        return ranges
    noisy = ranges + config.noise * jax.random.normal(key, ranges.shape, ranges.dtype)
    return jnp.where(ranges >= config.max_range, ranges, jnp.clip(noisy, 0.0, config.max_range))


def downscale(ranges: jax.Array, factor: int) -> jax.Array:
    """Block mean of a (H, W) image over factor x factor blocks -> (H/factor, W/factor)."""
    h, w = ranges.shape
    return ranges.reshape(h // factor, factor, w // factor, factor).mean(axis=(1, 3))


def scan(scene: Scene, pose: jax.Array, key: jax.Array, config: ScannerConfig = ScannerConfig()) -> jax.Array:
    """The robot's range image: (height/downscale, width/downscale) float32 metres, noisy and down-scaled.

    Row 0 is the top of the sweep (el_max), column 0 the left edge (+fov/2). Pure; jit/vmap-able.
    """
    ranges, _ = scan_raw(scene, pose, config)
    return downscale(add_noise(key, ranges, config), config.downscale)
