"""A user's or a stored npz, read safely: every array read inside one guarded block (a truncated file or
a bad CRC is a one-line error naming the file, not a traceback), no pickles, and a user's learning arrays
checked before any work.

`read_npz(path, what) -> {name: array}`; `check_learn_arrays(arrays, path) -> LearnData`: X_train (n, d)
and X_test (n_test, d) finite real numbers that fit float32, y_train (n,) or (A, n) and y_test (n_test,)
or (A, n_test) labels in {0, 1}, A >= 1, n >= 2, n_test >= 1, d >= 1.
"""
from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

import numpy as np

from curiojax.errors import ConfigError
from curiojax.grid import LearnData

LEARN_ARRAYS = ("X_train", "y_train", "X_test", "y_test")
_F32_MAX = float(np.finfo(np.float32).max)


def read_npz(path: str | Path, what: str = "file") -> dict[str, np.ndarray]:
    """Every array of an npz file, read at once (what: how the message names the file, e.g. "dataset")."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{what} {path}: no such file")
    try:
        # opened here, so that it is closed even when numpy gives up half-way
        with open(path, "rb") as fh:
            if fh.read(4) != b"PK\x03\x04":   # numpy calls anything it does not know a pickle
                raise ConfigError(f"{what} {path} is not an npz file (an npz is a zip of .npy arrays)")
            fh.seek(0)
            z = np.load(fh, allow_pickle=False)
            if not hasattr(z, "files"):
                raise ConfigError(f"{what} {path} is a single .npy array, not an npz of named arrays")
            with z:
                return {k: z[k] for k in z.files}
    except ConfigError:
        raise
    except ValueError as e:
        msg = " ".join(str(e).split())
        if "pickle" in msg.lower():
            raise ConfigError(f"{what} {path} holds an array that is not plain numbers ({msg})") from None
        raise ConfigError(f"{what} {path} is not a readable npz file ({msg})") from None
    except (OSError, EOFError, RuntimeError, NotImplementedError, zipfile.BadZipFile, zlib.error) as e:
        # a truncated file, a bad CRC, a zip member cut short
        raise ConfigError(f"{what} {path} is damaged or not an npz file ({' '.join(str(e).split())})") from None


def _check(cond: bool, path, name: str, allowed: str, value) -> None:
    if not cond:
        raise ConfigError(f"{path}: {name} must be {allowed} (got {value})")


def check_learn_arrays(arrays: dict[str, np.ndarray], path: str | Path) -> LearnData:
    """The four learning arrays of a user's npz, checked (see the module docstring), as LearnData."""
    missing = [k for k in LEARN_ARRAYS if k not in arrays]
    if missing:
        raise ConfigError(f"{path} has no array {missing[0]} (needs {', '.join(LEARN_ARRAYS)}; it has "
                          f"{', '.join(arrays) or 'none'})")
    X, y, Xt, yt = (arrays[k] for k in LEARN_ARRAYS)
    for name, a in (("X_train", X), ("X_test", Xt)):
        _check(a.dtype.kind in "fiu", path, name, "real numbers", a.dtype)
    _check(X.ndim == 2 and X.shape[0] >= 2 and X.shape[1] >= 1, path, "X_train", "of shape (n >= 2, d >= 1)", X.shape)
    _check(Xt.ndim == 2 and Xt.shape[0] >= 1 and Xt.shape[1] == X.shape[1], path, "X_test",
           f"of shape (n_test >= 1, {X.shape[1]})", Xt.shape)
    _check(y.ndim in (1, 2) and y.shape[-1:] == (X.shape[0],) and (y.ndim == 1 or y.shape[0] >= 1), path, "y_train",
           f"of shape ({X.shape[0]},) or (A >= 1, {X.shape[0]})", y.shape)
    _check(yt.shape[-1:] == (Xt.shape[0],) and yt.shape[:-1] == y.shape[:-1], path, "y_test",
           f"of shape {y.shape[:-1] + (Xt.shape[0],)}", yt.shape)
    for name, a in (("y_train", y), ("y_test", yt)):
        ok = a.dtype.kind in "biuf" and bool(np.isin(a, (0, 1)).all())
        _check(ok, path, name, "labels in {0, 1}", np.unique(a)[:5].tolist() if a.dtype.kind in "biuf" else a.dtype)
    for name, a in (("X_train", X), ("X_test", Xt)):
        if a.dtype.kind == "f":
            _check(bool(np.isfinite(a).all()), path, name, "finite", "NaN or inf values")
        # checked before the cast to float32, which would overflow to inf with a numpy warning
        big = float(np.abs(a).max(initial=0))
        _check(big <= _F32_MAX, path, name, f"within float32's range (|x| <= {_F32_MAX:.3g})", f"|x| up to {big:.3g}")
    return LearnData.create(X, y.astype(np.int32), Xt, yt.astype(np.int32))


def load_learn_npz(path: str | Path) -> LearnData:
    """A user's dataset npz (the module docstring), read and checked; every problem is one line."""
    return check_learn_arrays(read_npz(path, "dataset"), path)
