"""Typed configuration keys: each field's type, range and meaning written once, on the dataclass.

A config dataclass declares a key with `key(default, doc, kind, lo=..., hi=...)`; its `__post_init__`
calls `validate(self)`, the TOML parser (`curiojax.experiment.config`) reads a file's values through the same
`Spec.parse`, and the key table of `sweeps/README.md` is generated from the specs (`table_rows`), so the
three cannot drift apart. Every refusal is a `ConfigError` of one line naming the key and what is allowed.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

from curiojax.infra.errors import check


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and not (isinstance(v, float) and math.isnan(v))


def is_int(v) -> bool:
    import numpy as np
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _num(x: float) -> str:
    """A bound for a table: 10⁷ rather than 10000000."""
    if isinstance(x, int) and x >= 100_000 and math.log10(x).is_integer():
        return "10" + str(int(math.log10(x))).translate(str.maketrans("0123456789", "⁰¹²³⁴⁵⁶⁷⁸⁹"))
    if x == 2**31 - 1:
        return "2³¹−1"
    return f"{x:g}"


@dataclasses.dataclass(frozen=True)
class Spec:
    """One key. kind: int, float, bool or str; lo, hi: inclusive bounds (open_lo: lo excluded); choices:
    the allowed strings; doc: its meaning (a table cell); allowed: the table's "allowed" text where it is
    not a plain range (lists, "auto"); parsed: False for keys that `curiojax.experiment.config` parses itself."""

    kind: type
    doc: str
    lo: float | None = None
    hi: float | None = None
    open_lo: bool = False
    choices: tuple[str, ...] | None = None
    allowed: str | None = None
    shown: str | None = None
    parsed: bool = True
    optional: bool = False

    def describe(self) -> str:
        """What is allowed, as an error message says it."""
        if self.choices is not None:
            return f"one of {', '.join(self.choices)}"
        if self.kind is bool:
            return "true or false"
        if self.kind is int:
            return f"an integer in {self.lo}..{self.hi}"
        if self.open_lo and math.isinf(self.hi):
            return f"a finite number > {self.lo:g}"
        return f"a number in [{self.lo:g}, {self.hi:g}]"

    def parse(self, value, key: str):
        """value checked against the spec and normalised (3 -> 3.0 for a float key); ConfigError naming key."""
        if value is None and self.optional:
            return None
        if self.choices is not None:
            ok = isinstance(value, str) and value in self.choices
        elif self.kind is bool:
            ok = isinstance(value, bool)
        elif self.kind is int:
            ok = is_int(value) and self.lo <= value <= self.hi
        else:
            ok = (is_number(value) and (value > self.lo if self.open_lo else value >= self.lo)
                  and value <= self.hi and math.isfinite(value))
        check(ok, key, self.describe(), value)
        return {int: int, float: float}.get(self.kind, lambda v: v)(value)

    def table_allowed(self, default) -> str:
        """The key table's "allowed (default)" cell."""
        if self.allowed is not None:
            text = self.allowed
        elif self.choices is not None:
            text = ", ".join(f'`"{c}"`' for c in self.choices)
        elif self.kind is bool:
            text = "true / false"
        elif self.kind is int:
            text = f"integer {_num(self.lo)}..{_num(self.hi)}"
        elif self.open_lo and math.isinf(self.hi):
            text = f"number > {_num(self.lo)}"
        else:
            text = f"number in [{_num(self.lo)}, {_num(self.hi)}]"
        if self.shown is not None:
            shown = self.shown
        elif isinstance(default, str):
            shown = f'`"{default}"`'
        elif isinstance(default, bool):
            shown = str(default).lower()
        else:
            shown = str(default)
        return f"{text} ({shown})"


def key(default, doc: str, kind: type | None = None, **spec) -> Any:
    """A dataclass field with its Spec in the field's metadata (kind defaults to the default's type)."""
    kind = kind or type(default)
    return dataclasses.field(default=default, metadata={"spec": Spec(kind=kind, doc=doc, **spec)})


def specs(cls) -> dict[str, tuple[Spec, Any]]:
    """{name: (Spec, default)} of the keyed fields of a config dataclass, in field order."""
    return {f.name: (f.metadata["spec"], f.default) for f in dataclasses.fields(cls) if "spec" in f.metadata}


def validate(obj, prefix: str = "") -> None:
    """Checks every parsed key of a frozen config dataclass and writes back its normalised value."""
    for name, (spec, _) in specs(type(obj)).items():
        if spec.parsed:
            object.__setattr__(obj, name, spec.parse(getattr(obj, name), prefix + name))


def table_rows(cls, aliases: dict[str, str] | None = None) -> list[str]:
    """Markdown rows `| key | meaning | allowed (default) |` of a config dataclass (aliases: old -> new)."""
    old = {new: o for o, new in (aliases or {}).items()}
    rows = []
    for name, (spec, default) in specs(cls).items():
        shown = f"`{name}`" + (f" (or `{old[name]}`)" if name in old else "")
        rows.append(f"| {shown} | {spec.doc} | {spec.table_allowed(default)} |")
    return rows
