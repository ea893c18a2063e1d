"""PRNG keys as the public functions take them: typed (`jax.random.key(seed)`) or raw uint32
(`jax.random.PRNGKey(seed)`), the two giving the same draws (a raw key is the data of a typed one)."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def typed_key(key, name: str = "key") -> jax.Array:
    """`key` as a typed key of the default implementation; a raw key (..., 2) uint32 is wrapped.
    Anything else: TypeError in one line naming `name`."""
    dtype = getattr(key, "dtype", None)
    if dtype is not None and jnp.issubdtype(dtype, jax.dtypes.prng_key):
        return key
    if dtype == jnp.uint32 and key.ndim >= 1 and key.shape[-1] == 2:
        return jax.random.wrap_key_data(key)
    raise TypeError(f"{name} must be a PRNG key, jax.random.key(seed) or jax.random.PRNGKey(seed) "
                    f"(got {type(key).__name__} of dtype {dtype} and shape {getattr(key, 'shape', None)})")
