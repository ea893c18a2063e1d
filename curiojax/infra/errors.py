"""User-facing errors: one line naming the field and what is allowed.

`ConfigError` is what every module raises for a bad input; the command layer prints it as one line and
exits with code 2. `check` is the one helper that raises it.
"""
from __future__ import annotations


class ConfigError(ValueError):
    """A user-facing configuration error; the message names the field and its allowed range."""


def check(cond: bool, field: str, allowed: str, value) -> None:
    """Raise `ConfigError("<field> must be <allowed> (got <value>)")` unless cond holds."""
    if not cond:
        raise ConfigError(f"{field} must be {allowed} (got {short_repr(value)})")


def short_repr(value, limit: int = 60) -> str:
    """repr(value), cut to `limit` characters so that an error stays one readable line."""
    s = repr(value)
    return s if len(s) <= limit else s[:limit - 3] + "..."
