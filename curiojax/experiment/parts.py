"""Finished parts of a sweep (`parts/<hash>-<name>.npz`) that prove themselves before they are reused.

A part records what it is: the run hash, the actions it covers, and a sha256 checksum of all its arrays;
each array must have its field's shape, dtype kind and range (`PartSpec`, e.g. an accuracy in [0, 1]).
`load(path, spec)` returns (arrays, None) for a part that passes every check, (None, None) when there is
none, and (None, why) when it fails one: such a part is never used, the runner recomputes it.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path

import numpy as np

from curiojax.infra.io import savez_atomic

_RECORD = ("hash", "actions", "checksum")


@dataclasses.dataclass(frozen=True)
class Field:
    """An array of a part: its shape, the numpy dtype kinds allowed ("f" float, "b" bool, "i" int), and
    its range [low, high] (values finite); nan: NaN is allowed too (an undefined score)."""

    shape: tuple[int, ...]
    kinds: str
    low: float = -math.inf
    high: float = math.inf
    nan: bool = False


@dataclasses.dataclass(frozen=True)
class PartSpec:
    """What one part must hold: the run's hash, its actions and its fields {name: Field}."""

    run_hash: str
    actions: tuple[int, ...]
    fields: dict[str, Field]


def grid_spec(run_hash: str, actions: tuple[int, ...], orderings: int, cells: int, scored: int, sizes: int, m: int,
              n: int, d: int) -> PartSpec:
    """A grid part (`grid_config.GridResult`'s fields and its seconds) of `actions` (A), O orderings, S cells,
    Q scored counts, U bootstrap sizes, m features, on n candidates of d features."""
    a = len(actions)
    q, s = (a, orderings, cells, scored), (a, orderings, cells)
    score = dict(kinds="f", low=0.0, high=1.0)
    return PartSpec(run_hash, tuple(actions), dict(
        accuracy=Field(q, **score), balanced_accuracy=Field(q, **score, nan=True), auc=Field(q, **score, nan=True),
        violation=Field(q, "f", 0.0), reached=Field(q, "b"), consumed=Field(q, "i", 0, n), interactions=Field(s, "i", 0, n),
        candidates=Field(s, "i", 0, n), selected=Field((a, orderings, sizes, m), "i", 0, d - 1),
        seconds=Field((), "f", 0.0)))


def ceiling_spec(run_hash: str, actions: tuple[int, ...], m: int, n_test: int) -> PartSpec:
    """The batch ceiling's part (`ceiling.batch_ceiling`'s arrays and its seconds) of `actions`."""
    a = len(actions)
    score = dict(kinds="f", low=0.0, high=1.0)
    return PartSpec(run_hash, tuple(actions), dict(
        accuracy=Field((a,), **score), balanced_accuracy=Field((a,), **score, nan=True),
        auc=Field((a,), **score, nan=True), train_accuracy=Field((a,), **score), converged=Field((a,), "b"),
        gap=Field((a,), "f", 0.0), passes=Field((a,), "i", 0),
        features=Field((), "i", m, m), decision=Field((a, n_test), "f"), seconds=Field((), "f", 0.0)))


def checksum(arrays: dict[str, np.ndarray]) -> str:
    """sha256 over the arrays' names, dtypes, shapes and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape}:".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def problem(arrays: dict[str, np.ndarray], spec: PartSpec) -> str | None:
    """Why `arrays` (a part's, record included) is not a part of `spec`, or None when it is."""
    if str(arrays.get("hash", "")) != spec.run_hash:
        return "of another run"
    if "actions" not in arrays or np.asarray(arrays["actions"]).tolist() != list(spec.actions):
        return f"not the part of actions {list(spec.actions)}"
    missing = [f for f in spec.fields if f not in arrays]
    if missing or "checksum" not in arrays:
        return f"no {(missing or ['checksum'])[0]} (written by an older version?)"
    body = {k: v for k, v in arrays.items() if k != "checksum"}
    if str(arrays["checksum"]) != checksum(body):
        return "its checksum does not match its arrays"
    for name, f in spec.fields.items():
        a = arrays[name]
        if a.shape != f.shape or a.dtype.kind not in f.kinds:
            return f"{name} is {a.dtype}{a.shape}, not of kind {f.kinds} and shape {f.shape}"
        v = a.astype(np.float64)
        checked = ~np.isnan(v) if f.nan else np.ones(v.shape, bool)
        if np.any(checked & ~(np.isfinite(v) & (v >= f.low) & (v <= f.high))):
            return f"{name} holds values that are not finite numbers in [{f.low:g}, {f.high:g}]"
    return None


def save(path: str | Path, spec: PartSpec, arrays: dict[str, np.ndarray]) -> Path:
    """Write a part (atomically) with its record: hash, actions, checksum. The arrays are held to `spec`
    first, so that a part written is a part that loads."""
    body = dict(arrays, hash=np.str_(spec.run_hash), actions=np.asarray(spec.actions, np.int64))
    body["checksum"] = np.str_(checksum(body))
    why = problem(body, spec)
    if why is not None:
        raise RuntimeError(f"refusing to write {path}: {why}")
    return savez_atomic(path, **body)


def load(path: str | Path, spec: PartSpec) -> tuple[dict | None, str | None]:
    """(arrays of the fields, None), (None, None) when there is no part, or (None, why it is damaged)."""
    path = Path(path)
    if not path.exists():
        return None, None
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as e:   # truncated, bad CRC, not an npz, a pickle: never used, whatever it is
        return None, f"unreadable: {type(e).__name__}: {' '.join(str(e).split())[:80]}"
    why = problem(arrays, spec)
    if why is not None:
        return None, why
    return {k: v for k, v in arrays.items() if k not in _RECORD}, None
