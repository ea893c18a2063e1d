"""Spreading the batch axes over every visible device: one `Mesh` axis, `jax.shard_map` over it.

The data step (`curiojax.dataset`) splits its poses and the sweep (`curiojax.grid`) its orderings over
the devices: each device runs the same per-pose (per-ordering) function on its share, with the room (the
data) replicated; nothing is communicated until the results are gathered. Every pose and ordering keys its
own randomness by its index (`fold_in`), so the results do not depend on how many devices share the work
(tests/test_shard.py checks it on 4 CPU devices: the same tables, byte for byte). With one device the
callers skip `shard_map` altogether and run exactly as before.

Multi-host (several machines, one process each): call `initialize_distributed()` in every process before
any other JAX call (the CLI: `curiojax --distributed run ...`). It calls `jax.distributed.initialize()`,
which reads the coordinator from the environment or from its arguments:

    JAX_COORDINATOR_ADDRESS=host0:1234 JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=0 curiojax --distributed run paper.toml
    JAX_COORDINATOR_ADDRESS=host0:1234 JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=1 curiojax --distributed run paper.toml

(on SLURM or Open MPI clusters `jax.distributed.initialize()` finds them by itself). `jax.devices()` then
lists the devices of every host, the mesh spans them all, and `to_host` gathers the sharded results
onto every process. Each process must run the same command on the same inputs. Only the single-host
path has been run (1 GPU, and 4 CPU devices in the tests); the multi-host one is untested.
"""
from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh

AXIS = "devices"


def device_list(devices=None) -> tuple:
    """The devices to spread over: all of `jax.devices()` (every host's), or the given ones."""
    return tuple(jax.devices() if devices is None else devices)


def make_mesh(devices) -> Mesh:
    """A one-axis mesh (named AXIS) over the devices."""
    return Mesh(np.asarray(devices, dtype=object), (AXIS,))


def shares(n: int, n_devices: int, multiple: int = 1) -> int:
    """Items per device so that n_devices equal shares, each a multiple of `multiple`, cover n."""
    per = -(-n // n_devices)
    return -(-per // multiple) * multiple


def to_host(tree):
    """numpy copies of a pytree of (possibly sharded) arrays, gathered from every process when several."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        return jax.tree.map(lambda x: np.asarray(multihost_utils.process_allgather(x, tiled=True)), tree)
    return jax.tree.map(np.asarray, tree)


def initialize_distributed(**kwargs) -> None:
    """`jax.distributed.initialize(**kwargs)` (see the module docstring for the environment it reads)."""
    jax.distributed.initialize(**kwargs)
