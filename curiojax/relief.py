"""ReliefF feature weights (Kononenko 1994) for a binary-labelled set, in the form of skrebate's ReliefF.

For every sample i of the set, its k nearest hits (same label) and k nearest misses (other label) are
found under the Manhattan distance on features scaled by their range over the set. A feature's weight
is the mean over samples of (mean scaled difference to the misses) - (mean scaled difference to the
hits), so it lies in [-1, 1]: large where the feature separates the classes locally.

Fixed shapes for `jax.vmap`: a set is padded to a common number of rows and `mask` marks the real ones,
so one call maps over many bootstrap sets of different sizes.

Neighbour counts: k is clipped per sample to the neighbours that exist (a sample in a class of c
samples has at most c - 1 hits; it has at most as many misses as the other class has samples). When a
sample has no hits at all (the only one of its class) or no misses (the other class is absent from the
set), that term is dropped and the other one kept, as skrebate does. So with one class absent every
weight is <= 0 and the ranking prefers features that are constant within the set. A feature constant
over the set (range 0) has weight 0 and, like a sample in a set of one, adds nothing to distances.
Distance ties are broken by index. One difference from skrebate 0.8.4: there, a sample of a class
with 2..k samples also counts itself as one of its hits (at distance 0), dividing its hit term by c
instead of c - 1; here a sample is never its own neighbour.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

# Elements of one block of sample-to-set differences (float32: 64 MB).
_BLOCK_ELEMENTS = 1 << 24


def relieff_weights(X: jax.Array, y: jax.Array, mask: jax.Array | None = None, k: int = 10) -> jax.Array:
    """ReliefF weight of every feature.

    X: (n, d) float features of the set (padded rows allowed). y: (n,) labels, any two values.
    mask: (n,) bool, the real rows (default: all). k: nearest hits and misses per sample (static).
    Returns (d,) float32 weights in [-1, 1].
    """
    X = jnp.asarray(X, jnp.float32)
    y = jnp.asarray(y)
    n = X.shape[0]
    mask = jnp.ones(n, bool) if mask is None else jnp.asarray(mask, bool)
    k = max(1, min(int(k), n - 1))
    lo = jnp.min(jnp.where(mask[:, None], X, jnp.inf), axis=0)
    hi = jnp.max(jnp.where(mask[:, None], X, -jnp.inf), axis=0)
    span = hi - lo
    # A constant feature (or an empty set) gets scale 0: it never moves a distance or a weight.
    inv_span = jnp.where(span > 0, 1.0 / jnp.where(span > 0, span, 1.0), 0.0)
    Xs = jnp.where(mask[:, None], (X - jnp.where(jnp.isfinite(lo), lo, 0.0)) * inv_span, 0.0)
    n_valid = jnp.maximum(jnp.sum(mask), 1)
    # Samples go in blocks of B: the (B, n, d) differences stay under ~64 MB and the weight update is
    # one (B n)-deep contraction, a matmul (with the action axis when y is vmapped), not B matvecs.
    block = max(1, min(n, _BLOCK_ELEMENTS // (n * X.shape[1])))
    n_blocks = -(-n // block)
    rows = jnp.arange(n_blocks * block).reshape(n_blocks, block)
    idx = jnp.arange(n)

    def coef_of(i, dist):
        """(n,) signed neighbour weights of sample i; 0 for a padded block row or a masked sample."""
        ic = jnp.minimum(i, n - 1)
        other = mask & (idx != ic)
        coef = (_neighbour_coef(dist, other & (y == y[ic]), k, -1.0)
                + _neighbour_coef(dist, other & (y != y[ic]), k, 1.0))
        return jnp.where((i < n) & mask[ic], coef, 0.0)

    def per_block(w, rows):
        diff = jnp.abs(Xs[jnp.minimum(rows, n - 1)][:, None, :] - Xs[None])   # (B, n, d); independent of y
        coef = jax.vmap(coef_of)(rows, diff.sum(axis=2))                         # (B, n)
        return w + jnp.tensordot(coef, diff, 2, precision=jax.lax.Precision.HIGHEST), None

    w, _ = jax.lax.scan(per_block, jnp.zeros(X.shape[1], jnp.float32), rows)
    return w / n_valid


def _neighbour_coef(dist: jax.Array, candidates: jax.Array, k: int, sign: float) -> jax.Array:
    """(n,) weights sign/count on the (up to) k nearest candidates, 0 elsewhere; all 0 if there are none."""
    neg, nearest = jax.lax.top_k(jnp.where(candidates, -dist, -jnp.inf), k)
    found = jnp.isfinite(neg)
    count = jnp.maximum(found.sum(), 1)
    return jnp.zeros(dist.shape[0], jnp.float32).at[nearest].add(jnp.where(found, sign / count, 0.0))


def top_features(weights: jax.Array, m: int) -> jax.Array:
    """(m,) int32 indices of the m largest weights, best first (ties: lower index first)."""
    return jax.lax.top_k(weights, m)[1].astype(jnp.int32)


def relieff(X: jax.Array, y: jax.Array, mask: jax.Array | None = None, k: int = 10,
            m: int = 2500) -> tuple[jax.Array, jax.Array]:
    """ReliefF weights (d,) and the indices (m,) of the top-m features; see `relieff_weights`."""
    w = relieff_weights(X, y, mask, k)
    return w, top_features(w, m)
