"""How much memory a job may take on this process's device (`memory_budget`): the grid's chunks and the
data step's batch are sized from it."""
from __future__ import annotations

import os

import jax


def memory_budget() -> int:
    """Bytes a grid may use: 70% of the device's memory where it says, else a quarter of the host RAM.
    The device is this process's first (another process's cannot be asked: `curiojax --distributed`)."""
    stats = _stats()
    if "bytes_limit" in stats:
        return int(0.7 * stats["bytes_limit"])
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 4


def device_memory() -> dict:
    """The first device's bytes_limit and peak_bytes_in_use (GiB) where it tells them (a GPU), else {}."""
    stats = _stats()
    return {k: stats[k] / 2**30 for k in ("bytes_limit", "peak_bytes_in_use") if k in stats}


def _stats() -> dict:
    """The first local device's memory_stats ({} where it keeps none, a CPU)."""
    return jax.local_devices()[0].memory_stats() or {}
