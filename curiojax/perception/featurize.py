"""Grid features of a range image: distance statistics and surface-normal histograms.

The (360, 360) range image is cut into 30 x 30 grids of 12 x 12 pixels. Grid (gr, gc) covers image
rows 12 gr ... 12 gr + 11 and columns 12 gc ... 12 gc + 11 (row 0 = top of the sweep, column 0 =
left). Each grid gives 39 numbers, at feature index (gr * 30 + gc) * 39 + channel:

* channel 0, 1, 2: min, max and mean range over the grid's 144 pixels (m; a ray that hit nothing
  counts as the scanner's max_range);
* channels 3 ... 20: histogram of the normals' latitude phi, bin k = 0 ... 17 centred on
  (k - 8) * 10 deg (bins 10 deg wide; phi below -85 deg falls in bin 0). phi = asin(n_z) in the
  sensor frame: +90 deg for the floor, 0 for a vertical face;
* channels 21 ... 38: histogram of the normals' longitude theta = atan2(n_y, n_x) in the sensor frame,
  bin k = 0 ... 17 centred on (k - 9) * 20 deg (20 deg wide, wrapping: bin 0 holds +-180 deg, i.e. a
  face turned straight back at the robot). Only normals with |phi| < 85 deg are counted here, since
  the longitude of a horizontal surface is undefined.

Histogram entries are fractions of the grid's 144 pixels, so a grid of floor reads 1.0 in phi bin
17 and zeros for theta. Points are p = range * direction (the scanner's down-scaled ray grid, in the
sensor frame). A pixel's normal is the cross product of its horizontal and vertical tangents; each
tangent is the one-sided difference over `normal_step` pixels (forward or backward) whose range
changes least, so normals at depth edges come from the surface the pixel lies on. A pixel whose
ray, or both neighbours in one direction, hit nothing has no normal and counts in no bin.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from curiojax.infra.errors import check
from curiojax.perception.scanner import ScannerConfig, directions

N_DIST = 3


@dataclasses.dataclass(frozen=True)
class FeatureConfig:
    """grid: pixels per grid side; phi_bins/theta_bins: histogram bins; normal_step: tangent baseline (px)."""

    grid: int = 12
    phi_bins: int = 18
    theta_bins: int = 18
    normal_step: int = 2

    def __post_init__(self):
        check(self.grid >= 2, "grid", "at least 2 pixels", self.grid)
        check(self.phi_bins >= 2 and self.theta_bins >= 2, "phi_bins/theta_bins", "at least 2",
               (self.phi_bins, self.theta_bins))
        check(self.normal_step >= 1, "normal_step", "at least 1 pixel", self.normal_step)

    @property
    def channels(self) -> int:
        return N_DIST + self.phi_bins + self.theta_bins


def n_features(scanner: ScannerConfig = ScannerConfig(), config: FeatureConfig = FeatureConfig()) -> int:
    """Length of the feature vector: grids x channels (35,100 with the defaults)."""
    rows, cols = scanner.image_shape
    return (rows // config.grid) * (cols // config.grid) * config.channels


def points(ranges: jax.Array, scanner: ScannerConfig) -> jax.Array:
    """(H, W, 3) sensor-frame points (m) of a down-scaled (H, W) range image."""
    rows, cols = ranges.shape
    return ranges[..., None] * directions(rows, cols, scanner)


def _tangent(p, r, hit, step, axis):
    """One-sided difference along `axis` over `step` pixels, choosing the side where the range changes
    least; returns the tangent (H, W, 3) and whether one exists (H, W)."""
    n = r.shape[axis]
    idx = jnp.arange(n)
    shift = lambda a, k: jnp.roll(a, -k, axis=axis)
    in_f = (idx + step < n)
    in_b = (idx - step >= 0)
    shape = [1, 1]
    shape[axis] = n
    in_f, in_b = in_f.reshape(shape), in_b.reshape(shape)
    ok_f = hit & shift(hit, step) & in_f
    ok_b = hit & shift(hit, -step) & in_b
    dr_f = jnp.where(ok_f, jnp.abs(shift(r, step) - r), jnp.inf)
    dr_b = jnp.where(ok_b, jnp.abs(r - shift(r, -step)), jnp.inf)
    use_f = dr_f <= dr_b
    tangent = jnp.where(use_f[..., None], shift(p, step) - p, p - shift(p, -step))
    return tangent, ok_f | ok_b


def normals(ranges: jax.Array, scanner: ScannerConfig = ScannerConfig(),
            config: FeatureConfig = FeatureConfig()) -> tuple[jax.Array, jax.Array]:
    """Unit surface normals (H, W, 3) in the sensor frame, turned towards the scanner, and their
    validity mask (H, W), for a down-scaled range image (H, W) in metres."""
    p = points(ranges, scanner)
    hit = ranges < scanner.max_range - 1e-4
    t_h, ok_h = _tangent(p, ranges, hit, config.normal_step, axis=1)
    t_v, ok_v = _tangent(p, ranges, hit, config.normal_step, axis=0)
    n = jnp.cross(t_h, t_v)
    norm = jnp.linalg.norm(n, axis=-1, keepdims=True)
    valid = ok_h & ok_v & (norm[..., 0] > 1e-12)
    n = n / jnp.maximum(norm, 1e-12)
    n = jnp.where(jnp.sum(n * p, axis=-1, keepdims=True) > 0, -n, n)
    return n, valid


def normal_angles(n: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Latitude phi = asin(n_z) and longitude theta = atan2(n_y, n_x), radians, of unit normals (..., 3)."""
    return jnp.arcsin(jnp.clip(n[..., 2], -1.0, 1.0)), jnp.arctan2(n[..., 1], n[..., 0])


def _grid_sum(x: jax.Array, g: int) -> jax.Array:
    """Sums (H, W, C) over g x g blocks -> (H/g, W/g, C)."""
    h, w, c = x.shape
    return x.reshape(h // g, g, w // g, g, c).sum(axis=(1, 3))


def features(ranges: jax.Array, scanner: ScannerConfig = ScannerConfig(),
             config: FeatureConfig = FeatureConfig()) -> jax.Array:
    """Feature vector (n_features,) float32 of one down-scaled range image (H, W) in metres.

    Order and definitions in the module docstring; (360, 360) -> (35100,) with the defaults.
    """
    g = config.grid
    h, w = ranges.shape
    check(h % g == 0 and w % g == 0, "grid", f"a divisor of the image shape {ranges.shape}", g)
    blocks = ranges.reshape(h // g, g, w // g, g).transpose(0, 2, 1, 3).reshape(h // g, w // g, g * g)
    dist = jnp.stack([blocks.min(-1), blocks.max(-1), blocks.mean(-1)], -1)

    n, valid = normals(ranges, scanner, config)
    phi, theta = normal_angles(n)
    # Bins are centred on round angles so that floors and faces never straddle a bin edge.
    phi_w = math.pi / config.phi_bins
    phi_bin = jnp.clip(jnp.round((phi + 0.5 * math.pi) / phi_w).astype(jnp.int32) - 1, 0, config.phi_bins - 1)
    theta_w = 2 * math.pi / config.theta_bins
    theta_bin = jnp.mod(jnp.round((theta + math.pi) / theta_w).astype(jnp.int32), config.theta_bins)
    steep = jnp.abs(phi) < 0.5 * (math.pi - phi_w)
    phi_hot = jax.nn.one_hot(phi_bin, config.phi_bins) * valid[..., None]
    theta_hot = jax.nn.one_hot(theta_bin, config.theta_bins) * (valid & steep)[..., None]
    hist = _grid_sum(jnp.concatenate([phi_hot, theta_hot], -1), g) / (g * g)
    return jnp.concatenate([dist, hist], -1).reshape(-1).astype(jnp.float32)
