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

# The weight update's samples per block: their (B, 2k, d) differences stay under ~64 MB (float32).
_BLOCK_ELEMENTS = 1 << 24
_ROWS, _CHUNK = 128, 512   # the distances' rows and features per step (measured on a 2-core AVX2 CPU)


def relieff_weights(X: jax.Array, y: jax.Array, mask: jax.Array | None = None, k: int = 10) -> jax.Array:
    """ReliefF weight of every feature.

    X: (n, d) float features of the set (padded rows allowed). y: (n,) labels, any two values.
    mask: (n,) bool, the real rows (default: all). k: nearest hits and misses per sample (static).
    Returns (d,) float32 weights in [-1, 1].

    Cost: the n x n distances (n^2 d absolute differences, blocked), then only each sample's k hits and
    k misses (n 2k d). The distances do not depend on y: vmapped over label vectors (the actions), they
    are computed once.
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
    dist = manhattan(Xs)
    idx = jnp.arange(n)

    def neighbours(i):
        """(2k,) the indices of sample i's nearest hits then misses, and their signed weights (0: none)."""
        other = mask & (idx != i)
        hits, h_coef = _nearest(dist[i], other & (y == y[i]), k, -1.0)
        misses, m_coef = _nearest(dist[i], other & (y != y[i]), k, 1.0)
        return jnp.concatenate([hits, misses]), jnp.where(mask[i], jnp.concatenate([h_coef, m_coef]), 0.0)

    near, coef = jax.vmap(neighbours)(idx)                                            # (n, 2k)
    block = max(1, min(n, _BLOCK_ELEMENTS // (2 * k * X.shape[1])))
    rows = jnp.minimum(jnp.arange(-(-n // block) * block), n).reshape(-1, block)  # n: a padded row

    def per_block(w, rows):
        r = jnp.minimum(rows, n - 1)
        c = jnp.where((rows < n)[:, None], coef[r], 0.0)
        diff = jnp.abs(Xs[r][:, None, :] - Xs[near[r]])                              # (B, 2k, d)
        return w + jnp.tensordot(c, diff, 2, precision=jax.lax.Precision.HIGHEST), None

    w, _ = jax.lax.scan(per_block, jnp.zeros(X.shape[1], jnp.float32), rows)
    return w / n_valid


def manhattan(Xs: jax.Array) -> jax.Array:
    """(n, n) Manhattan distances between the rows of Xs (n, d): _ROWS rows against all at a time, the
    features _CHUNK at a time, so that each chunk's differences are reduced as they are made (n^2 d
    absolute differences, O(n^2) memory; 30x faster on a CPU than one row's whole differences at once)."""
    n, d = Xs.shape
    block, chunks = min(n, _ROWS), -(-d // _CHUNK)
    Xc = jnp.pad(Xs, ((0, 0), (0, chunks * _CHUNK - d))).reshape(n, chunks, _CHUNK).transpose(1, 0, 2)

    def rows(start):
        r = jnp.minimum(start + jnp.arange(block), n - 1)

        def chunk(acc, Xk):   # zero padding adds |0 - 0| = 0
            return acc + jnp.sum(jnp.abs(Xk[r][:, None, :] - Xk[None]), axis=2), None

        return jax.lax.scan(chunk, jnp.zeros((block, n), jnp.float32), Xc)[0]

    return jax.lax.map(rows, jnp.arange(0, -(-n // block) * block, block)).reshape(-1, n)[:n]


def _nearest(dist: jax.Array, candidates: jax.Array, k: int, sign: float) -> tuple[jax.Array, jax.Array]:
    """The (up to) k nearest candidates: indices (k,) and weights sign/count (k,), 0 where there is none
    (ties: lower index first)."""
    neg, nearest = jax.lax.top_k(jnp.where(candidates, -dist, -jnp.inf), k)
    found = jnp.isfinite(neg)
    count = jnp.maximum(found.sum(), 1)
    return nearest, jnp.where(found, sign / count, 0.0).astype(jnp.float32)


def top_features(weights: jax.Array, m: int) -> jax.Array:
    """(m,) int32 indices of the m largest weights, best first (ties: lower index first)."""
    return jax.lax.top_k(weights, m)[1].astype(jnp.int32)


def relieff(X: jax.Array, y: jax.Array, mask: jax.Array | None = None, k: int = 10,
            m: int = 2500) -> tuple[jax.Array, jax.Array]:
    """ReliefF weights (d,) and the indices (m,) of the top-m features; see `relieff_weights`."""
    w = relieff_weights(X, y, mask, k)
    return w, top_features(w, m)
