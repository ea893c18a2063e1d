"""Atomic file writes: a result file is either absent or complete, never half-written."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np


def _atomic(path: str | Path, write) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    return _atomic(path, lambda f: f.write(text.encode()))


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    return _atomic(path, lambda f: f.write(data))


def savez_atomic(path: str | Path, **arrays) -> Path:
    """np.savez (no pickles: object arrays are refused) written atomically."""
    for name, a in arrays.items():
        if np.asarray(a).dtype == object:
            raise TypeError(f"array {name} has dtype object, which would need a pickle")
    return _atomic(path, lambda f: np.savez(f, **arrays))
