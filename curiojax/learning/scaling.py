"""Feature scaling, as `GridConfig.scaling` names it: per-feature (offset, scale) from the bootstrap set
(`scale_stats`) or from the whole candidate pool (`pool_stats`); the SVM sees (x - offset) / scale."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def scale_stats(Z, scaling: str, boot_weights=None, axis: int = 0, xp=jnp):
    """Per-feature offset and scale of a `GridConfig.scaling`: the SVM sees a feature x as
    (x - offset) / scale. Z: the pool's features, samples along `axis` and features along the other.
    boot_weights: (n,) weights of the bootstrap samples, summing to 1 (for "bootstrap"; None: every
    sample alike, as for "pool"). Returns (offset, scale), each (m,); a scale below 1e-6 counts as 1."""
    m = Z.shape[1 - axis]
    if scaling == "none":
        return xp.zeros(m, Z.dtype), xp.ones(m, Z.dtype)
    if scaling == "minmax":
        offset, scale = Z.min(axis), Z.max(axis) - Z.min(axis)
    elif scaling == "center":
        offset, scale = Z.mean(axis), xp.ones(m, Z.dtype)
    else:  # "pool", or "bootstrap" with its samples' weights
        n = Z.shape[axis]
        w = boot_weights if scaling == "bootstrap" and boot_weights is not None else xp.full(n, 1.0 / n, Z.dtype)
        offset = xp.tensordot(w, Z, axes=([0], [axis]))
        dev = Z - (offset[None, :] if axis == 0 else offset[:, None])
        scale = xp.sqrt(xp.tensordot(w, dev ** 2, axes=([0], [axis])))
    return offset, xp.where(scale > 1e-6, scale, 1.0)


def pool_stats(X: jax.Array, scaling: str) -> tuple[jax.Array, jax.Array]:
    """`scale_stats` of every feature over the whole pool X (n, d), for the scalings that use the pool
    ("pool", "minmax", "center"; else offset 0, scale 1): (d,) each, as reductions that XLA fuses, so
    that no (n, d) temporary is made."""
    d = X.shape[1]
    if scaling == "minmax":
        offset, scale = X.min(0), X.max(0) - X.min(0)
    elif scaling == "center":
        offset, scale = X.mean(0), jnp.ones(d, X.dtype)
    elif scaling == "pool":
        offset = X.mean(0)
        scale = jnp.sqrt(jnp.mean(jnp.square(X - offset), 0))
    else:
        return jnp.zeros(d, X.dtype), jnp.ones(d, X.dtype)
    return offset, jnp.where(scale > 1e-6, scale, 1.0)
