"""Files and the machine: atomic writes (a result file is either absent or complete, never half-written),
figures saved as PNG through them, and the package versions and device a result was made with."""
from __future__ import annotations

import io
import os
import platform
import resource
import sys
import tempfile
from importlib import metadata
from pathlib import Path

import numpy as np

from curiojax.infra.errors import ConfigError

# The packages whose versions a results folder records (meta.json).
PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "optax", "matplotlib", "curiojax")


def _umask() -> int:
    mask = os.umask(0o022)   # reading the umask means setting it; put it back at once
    os.umask(mask)
    return mask


def _atomic(path: str | Path, write) -> Path:
    """Write through a temporary file in the same folder, then rename it over path. The file gets the
    mode a plain open() would (0666 less the umask), not mkstemp's private 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def check_file_destination(path: str | Path, field: str) -> Path:
    """Refuse (ConfigError), before any work, a file destination that cannot be written: a folder, a
    path under a regular file, or one in a folder this user cannot write."""
    path = Path(path)
    try:
        if path.is_dir():
            raise ConfigError(f"{field} {path} is a folder; give a file name")
        _check_folder_reachable(path.parent, path, field)
    except OSError as e:   # a name too long, a folder we may not look into
        raise ConfigError(f"{field} {path}: {e.strerror or e}") from None
    return path


def check_folder_destination(path: str | Path, field: str) -> Path:
    """Refuse (ConfigError), before any work, an output folder that is a regular file, lies under one or
    cannot be written by this user."""
    path = Path(path)
    try:
        if os.path.lexists(path) and not path.is_dir():
            raise ConfigError(f"{field} {path} is a file (or a broken link), not a folder")
        _check_folder_reachable(path, path, field)
    except OSError as e:
        raise ConfigError(f"{field} {path}: {e.strerror or e}") from None
    return path


def _check_folder_reachable(folder: Path, path: Path, field: str) -> None:
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise ConfigError(f"{field} {path} lies under {base}, which is a file (or a broken link), not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError(f"{field} {path}: the folder {base} is not writable")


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


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """A matplotlib figure as a PNG file, written atomically (no pyplot state is touched)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return write_bytes_atomic(path, buf.getvalue())


def package_versions(names: tuple[str, ...] = PACKAGES, python: bool = True) -> dict[str, str | None]:
    """{package: installed version or None}, and the Python version unless python is False."""
    out = {}
    for p in names:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = None
    if python:
        out["python"] = sys.version.split()[0]
    return out


def device_info() -> dict:
    """The default JAX device and the host: platform, device_kind, device_count, host_cpus, jax, python."""
    import jax
    dev = jax.devices()[0]
    return {"platform": dev.platform, "device_kind": dev.device_kind, "device_count": jax.device_count(),
            "host_cpus": os.cpu_count(), "jax": jax.__version__, "python": platform.python_version()}


def peak_rss_gib(children: bool = False) -> float:
    """This process's peak resident memory so far (GiB; `ru_maxrss`), or its waited-for children's."""
    return resource.getrusage(resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF).ru_maxrss / 2**20


def device_label() -> str:
    """"<platform>: <device kind>" of the default JAX device, e.g. "cpu: cpu"."""
    import jax
    dev = jax.devices()[0]
    return f"{dev.platform}: {dev.device_kind}"
