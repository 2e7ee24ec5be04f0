"""Typed configuration from TOML tables: one validated frozen dataclass per table.

Each config class validates its values in ``__post_init__`` and names the field in
its ``ConfigError``; :func:`from_table` adds what every table shares: it must be a
table, and unknown keys are errors that list the known ones.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import fields
from typing import Any, TypeVar

from common.errors import ConfigError

T = TypeVar("T")


def is_number(v: Any) -> bool:
    """A finite int or float, and not a bool (TOML and msgpack both have real booleans)."""
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def from_table(cls: type[T], d: Any, where: str, **overrides: Any) -> T:
    """Build ``cls`` from the keys of the TOML table ``where`` (e.g. ``cloud.planner``)."""
    if not isinstance(d, Mapping):
        raise ConfigError(f"{where} must be a table, got {type(d).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))} (known: {', '.join(sorted(known))})")
    return cls(**{**d, **overrides})
