"""Progress of long work, on stderr: a bar with an ETA (tqdm) on a terminal, plain log lines otherwise
(CI, pipes, files), so that a log stays readable.

    with task("data: train", total=3000, unit="pose") as t:
        t.update(500, note="4 rejected")

Inside jitted code, `tick(name)` (a `jax.debug.callback`) advances the open task of that name, if any
(the wander's steps, inside its `lax.scan`); with no task open it does nothing.
"""
from __future__ import annotations

import contextlib
import os
import sys
import time

import numpy as np

_OPEN: dict[str, "Task"] = {}


def _terminal_columns(stream) -> int:
    """The width of the terminal behind `stream`, 0 when it is none (a pipe, a file, a pty of no size)."""
    try:
        return os.get_terminal_size(stream.fileno()).columns if stream.isatty() else 0
    except (AttributeError, OSError, ValueError):
        return 0


class Task:
    """One unit of long work: `total` steps of `unit`. bar: tqdm's bar (default: when the stream is a
    terminal), else a plain line per update, at most one per `interval` seconds but the last; show
    False: nothing is shown (the counts are kept)."""

    def __init__(self, name: str, total: int, unit: str = "", stream=None, bar: bool | None = None,
                 interval: float = 0.0, show: bool = True):
        self.name, self.total, self.unit, self.interval, self.show = name, int(total), unit, interval, show
        self.stream = sys.stderr if stream is None else stream
        self.done, self.t0, self._last = 0, time.perf_counter(), -float("inf")
        if bar is None:
            bar = _terminal_columns(self.stream) > 0
        self._bar = None
        if bar and show:
            from tqdm import tqdm
            self._bar = tqdm(total=self.total, desc=name, unit=f" {unit}" if unit else "it", file=self.stream,
                             dynamic_ncols=True, leave=True)

    def eta(self) -> float | None:
        """Seconds left at the mean pace so far (None before the first step)."""
        if self.done <= 0:
            return None
        return (time.perf_counter() - self.t0) / self.done * max(self.total - self.done, 0)

    def line(self, note: str = "") -> str:
        elapsed, eta = time.perf_counter() - self.t0, self.eta()
        pct = f" ({100 * self.done / self.total:.0f}%)" if self.total else ""
        unit = f" {self.unit}{'s' if self.unit and self.total != 1 else ''}"
        left = "" if eta is None else f", ETA {eta:.0f} s"
        return f"{self.name}: {self.done}/{self.total}{unit}{pct}{', ' + note if note else ''}, {elapsed:.1f} s{left}"

    def update(self, n: int = 1, note: str = "") -> None:
        self.done += int(n)
        if self._bar is not None:
            if note:
                self._bar.set_postfix_str(note, refresh=False)
            self._bar.update(int(n))
            return
        now = time.perf_counter()
        if self.show and (self.done >= self.total or now - self._last >= self.interval):
            self._last = now
            print(self.line(note), file=self.stream, flush=True)

    def skip(self, n: int = 1) -> None:
        """n steps that need no work after all (found done): they leave the total, not the pace."""
        self.total -= int(n)
        if self._bar is not None:
            self._bar.total = self.total
            self._bar.refresh()
        elif self.show and n > 0 and self.done >= self.total > 0:
            print(self.line("the rest found done"), file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


@contextlib.contextmanager
def task(name: str, total: int, unit: str = "", stream=None, bar: bool | None = None, interval: float = 0.0,
         show: bool = True):
    """A `Task` that `tick(name)` can reach while it is open."""
    t = Task(name, total, unit, stream, bar, interval, show)
    outer = _OPEN.get(name)
    _OPEN[name] = t
    try:
        yield t
    finally:
        if outer is None:
            _OPEN.pop(name, None)
        else:
            _OPEN[name] = outer
        t.close()


def advance(name: str, n: int = 1) -> None:
    """Advance the open task `name` by n steps (nothing when none is open)."""
    t = _OPEN.get(name)
    if t is not None:
        t.update(n)


def tick(name: str, step) -> None:
    """From traced code: advance the open task `name` by one step per element of `step` (a vmapped
    caller reports every element)."""
    import jax
    jax.debug.callback(lambda s: advance(name, int(np.size(s))), step)
