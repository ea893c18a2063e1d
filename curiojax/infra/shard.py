"""Spreading the batch axes over every visible device: one `Mesh` axis, `jax.shard_map` over it.

The data step (`curiojax.data`) splits its poses and the sweep (`curiojax.learning.grid`) its orderings over
the devices: each device runs the same per-pose (per-ordering) function on its share, with the room (the
data) replicated; nothing is communicated until the results are gathered. Every pose and ordering keys its
own randomness by its index (`fold_in`), so the results do not depend on how many devices share the work
(tests/test_shard.py checks it on 4 CPU devices: the same tables, byte for byte). With one device the
callers skip `shard_map` altogether and run exactly as before.

Multi-host (several machines, one process each): every process calls `initialize_distributed()` before
any other JAX call; the CLI does it with `curiojax --distributed ...`, passing `jax.distributed.initialize`
the coordinator, the process count and the process id, or, left out, letting it find them (SLURM,
Open MPI, Cloud TPU):

    curiojax --distributed --coordinator host0:1234 --num-processes 2 --process-id 0 run sweeps/dense.toml
    curiojax --distributed --coordinator host0:1234 --num-processes 2 --process-id 1 run sweeps/dense.toml
    srun -N 2 curiojax --distributed run sweeps/dense.toml          # SLURM: found by itself

`jax.devices()` then lists the devices of every host, the mesh spans them all, and `to_host` gathers the
sharded results onto every process. Each process must run the same command on the same inputs. On CPUs
(gloo collectives, nothing to install) the datasets of engine "c" spread their C labels too: each
process labels its share of every batch and `gather_rows` hands all of them to every process
(`tests/test_shard.py` builds one with two processes on one host, equal to the one-process build). The
GPU multi-host path is untested.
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


def gather_rows(a: np.ndarray) -> np.ndarray:
    """Every process's numpy rows (n, ...) stacked in process order (P n, ...), bit for bit: the bytes
    travel, not the values, so float64 survives JAX's 32-bit default. One process: `a` itself."""
    if jax.process_count() == 1:
        return a
    from jax.experimental import multihost_utils
    raw = np.ascontiguousarray(a).reshape(a.shape[0], -1).view(np.uint8)
    out = np.asarray(multihost_utils.process_allgather(raw, tiled=True))
    return np.ascontiguousarray(out).view(a.dtype).reshape((-1,) + a.shape[1:])


def initialize_distributed(**kwargs) -> None:
    """`jax.distributed.initialize(**kwargs)` (see the module docstring for the environment it reads)."""
    jax.distributed.initialize(**kwargs)
