"""One folder for everything compiled: JAX's persistent compilation cache (`<folder>/jax`) and Warp's
kernel cache (`<folder>/warp`), so that a second run on the same machine compiles nothing it compiled
before. The folder is `--compile-cache DIR`, else $CURIOJAX_COMPILE_CACHE, else
$XDG_CACHE_HOME/curiojax (~/.cache/curiojax); "none" turns caching off. It is safe to delete at any
time: entries are keyed by the program, the shapes, the device and the library versions, and a missing
one is compiled again. Not cached: programs that call back into Python (the progress ticks of `wander`,
`jax.debug.callback`), which JAX always compiles anew.

The command line calls `enable` before any computation; the Python API leaves JAX's own defaults
alone unless a program calls `enable` itself. `stats` counts the process's compilations and what the
cache served.
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import jax
from jax import monitoring

from curiojax.infra.errors import ConfigError
from curiojax.infra.io import check_folder_destination

ENV = "CURIOJAX_COMPILE_CACHE"
OFF = "none"

_HIT = "/jax/compilation_cache/cache_hits"
_MISS = "/jax/compilation_cache/cache_misses"
_ASKED = "/jax/compilation_cache/compile_requests_use_cache"
_SECONDS = {"/jax/core/compile/backend_compile_duration": "compile_s",
            "/jax/core/compile/jaxpr_trace_duration": "trace_s",
            "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s"}


@dataclass
class Stats:
    """In this process: programs to compile (`requests`), served from the folder (`hits`), compiled and
    written to it (`misses`), compiled without it (`uncached`: caching off, or host callbacks); seconds
    in XLA's compile step (`compile_s`, loading the hits included) and, never cached, in tracing Python
    to jaxprs (`trace_s`) and lowering them to MLIR (`lower_s`)."""

    folder: str | None = None
    requests: int = 0
    hits: int = 0
    misses: int = 0
    compile_s: float = 0.0
    trace_s: float = 0.0
    lower_s: float = 0.0

    @property
    def uncached(self) -> int:
        return self.requests - self.hits - self.misses

    def as_dict(self) -> dict:
        return dict(asdict(self), uncached=self.uncached,
                    **{k: round(getattr(self, k), 3) for k in ("compile_s", "trace_s", "lower_s")})


_stats = Stats()


def default_folder() -> Path:
    """$XDG_CACHE_HOME/curiojax, or ~/.cache/curiojax."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "curiojax"


def _resolve(folder: str | os.PathLike | None) -> tuple[Path | None, str | None]:
    """`resolve`'s folder and the field that named it (None: nobody did, it is the default)."""
    chosen, field = ((folder, "--compile-cache") if folder is not None else
                     (os.environ[ENV], f"${ENV}") if os.environ.get(ENV) else (default_folder(), None))
    return (None if str(chosen).strip().lower() == OFF else Path(chosen).expanduser()), field


def resolve(folder: str | os.PathLike | None = None) -> Path | None:
    """The cache folder a run uses: `folder`, else $CURIOJAX_COMPILE_CACHE, else `default_folder()`;
    None when the one given is "none"."""
    return _resolve(folder)[0]


def _count(event: str, **_) -> None:
    if event == _ASKED:
        _stats.requests += 1
    elif event == _HIT:
        _stats.hits += 1
    elif event == _MISS:
        _stats.misses += 1


def _seconds(event: str, seconds: float, **_) -> None:
    if event in _SECONDS:
        setattr(_stats, _SECONDS[event], getattr(_stats, _SECONDS[event]) + seconds)


def enable(folder: str | os.PathLike | None = None) -> Path | None:
    """Points JAX's persistent cache and Warp's kernel cache at `resolve(folder)` (every program, however
    short its compilation); returns the folder, or None when caching is off. Call it
    before the first compilation: JAX reads the setting once. Warp reads $WARP_CACHE_PATH when it
    initialises, so Warp need not be imported here."""
    path, field = _resolve(folder)
    if path is not None:
        try:
            check_folder_destination(path, field or "compile cache")
        except ConfigError:
            if field:   # a folder the user named must be usable; the default one quietly turns caching off
                raise
            path = None
    _stats.folder = None if path is None else str(path)
    if path is None:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path / "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    os.environ["WARP_CACHE_PATH"] = str(path / "warp")
    return path


def stats() -> Stats:
    """The process's compilations so far (a copy)."""
    return Stats(**asdict(_stats))


monitoring.register_event_listener(_count)
monitoring.register_event_duration_secs_listener(_seconds)
