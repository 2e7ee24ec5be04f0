"""The one field validator, and typed configuration from TOML tables.

Every value that comes from outside (a key of a scenario or config table, a field of a
received message, a config dataclass's argument) is checked against a declarative
:class:`Spec`: its kind, its range or choices, its size, its unit. Three entry points:

* :func:`check` checks one value;
* :func:`build` checks a mapping against a dataclass whose fields carry specs
  (:func:`spec_field`) and builds it: what :func:`common.messages.decode` does;
* :func:`check_fields` checks a built dataclass's attributes against a table of specs:
  what a config class's ``__post_init__`` does.

Every failure has one wording, ``<where>.<field>: expected <what>, got <value>``, and
is raised as the caller's error type (:class:`ConfigError` by default, a
:class:`~common.errors.FieldError` for messages) with the field's path in ``field``
and a reason tag in ``reason``: ``wrong_type``, ``not_finite``, ``out_of_range``,
``oversize`` or ``missing_field``. :func:`fail` raises the same for a check no spec
can say (one field against another).

:func:`from_table` adds what every config table shares: it must be a table, and
unknown keys are errors that list the known ones.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, NoReturn, TypeVar

import numpy as np

from common.errors import ConfigError

T = TypeVar("T")

MAX_KEY_LEN = 256  # a map key (the messages' longest string)
_INT64_MAX = 2**63 - 1


# --------------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class Spec:
    """How one value is validated.

    ``kind`` is one of: ``str``, ``enum`` (a str with ``choices``), ``int``, ``float``,
    ``bool``, ``bytes``, ``list`` (of ``item`` dataclasses, or of anything without one),
    ``list_str``, ``map_int``, ``map_float`` (string keys) and ``table`` (any mapping).
    ``lo``/``hi`` bound numbers (inclusive unless ``lo_open``/``hi_open``), ``max_len``
    bounds strings, bytes, lists and maps, ``choices`` lists the accepted values of any
    kind, ``unit`` is said in the error, ``optional`` accepts None too.
    """

    kind: str
    lo: float | None = None
    hi: float | None = None
    max_len: int | None = None
    choices: tuple = ()
    item: type | None = None  # dataclass of list items
    multiple_of: int = 1  # bytes length must be a multiple of this
    f32: bool = False  # bytes are packed float32 that must all be finite
    unit: str = ""
    lo_open: bool = False
    hi_open: bool = False
    optional: bool = False


def spec_field(kind: str, default: Any = dataclasses.MISSING, **spec: Any) -> Any:
    """Declare a dataclass field with its spec (no default: the field is required)."""
    md = {"spec": Spec(kind, **spec)}
    if default is dataclasses.MISSING:
        return field(metadata=md)
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata=md)
    return field(default=default, metadata=md)


def is_number(v: Any) -> bool:
    """A finite int or float, and not a bool (TOML and msgpack both have real booleans)."""
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


# --------------------------------------------------------------------------- wording
def _num(x: float) -> str:
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return str(x)


def describe(spec: Spec) -> str:
    """What a spec accepts, in the words of the errors: ``a number in (0, 1]``."""
    k = spec.kind
    if spec.choices:
        what = f"one of {', '.join(map(str, spec.choices))}"
    elif k == "str":
        what = "a string" + (f" of at most {spec.max_len} chars" if spec.max_len is not None else "")
    elif k == "bool":
        what = "true or false"
    elif k in ("int", "float"):
        lo, hi = spec.lo, spec.hi
        if lo is not None and hi is not None:
            bounds = f" in {'(' if spec.lo_open else '['}{_num(lo)}, {_num(hi)}{')' if spec.hi_open else ']'}"
        elif lo is not None:
            bounds = f" {'>' if spec.lo_open else '>='} {_num(lo)}"
        elif hi is not None:
            bounds = f" {'<' if spec.hi_open else '<='} {_num(hi)}"
        else:
            bounds = ""
        noun = "an integer" if k == "int" else ("a number" if bounds else "a finite number")
        unit = (f" {spec.unit}" if bounds else f" (in {spec.unit})") if spec.unit else ""
        what = noun + bounds + unit
    elif k == "bytes":
        parts = [f"at most {spec.max_len}"] if spec.max_len is not None else []
        if spec.multiple_of > 1:
            parts.append(f"a multiple of {spec.multiple_of}")
        what = ("packed finite float32 bytes" if spec.f32 else "bytes") + (f" ({', '.join(parts)})" if parts else "")
    elif k in ("list", "list_str"):
        what = "a list" + (" of strings" if k == "list_str" else "")
        what += f" of at most {spec.max_len} items" if spec.max_len is not None else ""
    elif k in ("map_int", "map_float"):
        what = f"a map of {'integers' if k == 'map_int' else 'numbers'}"
        what += f" of at most {spec.max_len} entries" if spec.max_len is not None else ""
    elif k == "table":
        what = "a table"
    else:
        raise AssertionError(f"unknown spec kind {k}")  # a programming error, not input
    return f"None or {what}" if spec.optional else what


def show(value: Any) -> str:
    """A value as an error shows it: its repr, or its size when that is long."""
    if isinstance(value, str) and len(value) > 40:
        return f"a string of {len(value)} chars"
    if isinstance(value, bytes | bytearray | memoryview):
        return f"{len(value)} bytes"
    if isinstance(value, list | tuple) and len(value) > 8:
        return f"a list of {len(value)} items"
    if isinstance(value, Mapping) and len(value) > 8:
        return f"a map of {len(value)} entries"
    text = repr(value)
    return text if len(text) <= 60 else f"a {type(value).__name__}"


def fail(where: str, what: str | Spec, value: Any = None, *, reason: str = "out_of_range",
         error: type[Exception] = ConfigError, got: str | None = None) -> NoReturn:
    """Raise ``<where>: expected <what>, got <value>`` as ``error`` (``got`` replaces the shown value)."""
    what = describe(what) if isinstance(what, Spec) else what
    text = f"{where}: expected {what}, got {show(value) if got is None else got}"
    if hasattr(error, "reason"):  # the project's errors carry the path and the reason tag
        raise error(text, field=where, reason=reason)
    raise error(text)


# --------------------------------------------------------------------------- checking
def check(where: str, spec: Spec, value: Any, error: type[Exception] = ConfigError) -> Any:
    """Check one value against ``spec``; returns it (ints of a float spec as floats, list
    items built). ``where`` is its path, e.g. ``cloud.planner.threshold``."""
    if value is None and spec.optional:
        return None
    k = spec.kind
    if k in ("str", "enum"):
        if not isinstance(value, str):
            fail(where, spec, value, reason="wrong_type", error=error)
        if spec.max_len is not None and len(value) > spec.max_len:
            fail(where, spec, value, reason="oversize", error=error, got=f"a string of {len(value)} chars")
    elif k == "bool":
        if not isinstance(value, bool):
            fail(where, spec, value, reason="wrong_type", error=error)
    elif k == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            fail(where, spec, value, reason="wrong_type", error=error)
        _range(where, spec, value, error)
    elif k == "float":
        if isinstance(value, bool) or not isinstance(value, int | float):
            fail(where, spec, value, reason="wrong_type", error=error)
        number = float(value)
        if not math.isfinite(number):
            fail(where, spec, value, reason="not_finite", error=error)
        _range(where, spec, number, error, value)
        value = number
    elif k == "bytes":
        if not isinstance(value, bytes):
            fail(where, spec, value, reason="wrong_type", error=error)
        if spec.max_len is not None and len(value) > spec.max_len:
            fail(where, spec, value, reason="oversize", error=error)
        if len(value) % spec.multiple_of:
            fail(where, spec, value, reason="wrong_type", error=error)
        if spec.f32 and value and not np.isfinite(np.frombuffer(value, dtype="<f4")).all():
            fail(where, spec, value, reason="not_finite", error=error, got=f"{len(value)} bytes holding NaN or inf")
    elif k in ("list", "list_str"):
        if not isinstance(value, list):
            fail(where, spec, value, reason="wrong_type", error=error)
        if spec.max_len is not None and len(value) > spec.max_len:
            fail(where, spec, value, reason="oversize", error=error, got=f"a list of {len(value)} items")
        if k == "list_str":
            return [check(f"{where}[{i}]", _KEY_SPEC, v, error) for i, v in enumerate(value)]
        if spec.item is not None:
            return [build(spec.item, item, f"{where}[{i}]", error) for i, item in enumerate(value)]
    elif k in ("map_int", "map_float"):
        return _map(where, spec, value, error)
    elif k == "table":
        if not isinstance(value, Mapping):
            fail(where, spec, value, reason="wrong_type", error=error)
    else:
        raise AssertionError(f"unknown spec kind {k}")  # a programming error, not input
    if spec.choices and value not in spec.choices:
        fail(where, spec, value, reason="out_of_range", error=error)
    return value


_KEY_SPEC = Spec("str", max_len=MAX_KEY_LEN)  # a list_str item, a map key
_MAP_INT_SPEC = Spec("int", lo=-_INT64_MAX, hi=_INT64_MAX)
_MAP_FLOAT_SPEC = Spec("float")


def _map(where: str, spec: Spec, value: Any, error: type[Exception]) -> dict:
    if not isinstance(value, dict):
        fail(where, spec, value, reason="wrong_type", error=error)
    if spec.max_len is not None and len(value) > spec.max_len:
        fail(where, spec, value, reason="oversize", error=error, got=f"a map of {len(value)} entries")
    ints = spec.kind == "map_int"
    inner = _MAP_INT_SPEC if ints else _MAP_FLOAT_SPEC
    out = {}
    for key, v in value.items():
        if type(key) is not str or len(key) > MAX_KEY_LEN:  # the valid case at once, else checked in full
            check(f"{where} key", _KEY_SPEC, key, error)
        if ints and type(v) is int and -_INT64_MAX <= v <= _INT64_MAX:
            out[key] = v
        else:
            out[key] = check(f"{where}[{key}]", inner, v, error)
    return out


def _range(where: str, spec: Spec, value: float, error: type[Exception], given: Any = None) -> None:
    lo, hi = spec.lo, spec.hi
    if (lo is not None and (value <= lo if spec.lo_open else value < lo)) or \
            (hi is not None and (value >= hi if spec.hi_open else value > hi)):
        fail(where, spec, value if given is None else given, error=error)


def check_fields(obj: Any, where: str, specs: Mapping[str, Spec], error: type[Exception] = ConfigError) -> None:
    """Check attributes of ``obj`` (a config dataclass in its ``__post_init__``) against
    ``specs`` (attribute name -> spec), each named ``<where>.<name>`` in an error."""
    for name, spec in specs.items():
        check(f"{where}.{name}", spec, getattr(obj, name), error)


# --------------------------------------------------------------------------- mappings
SCALAR_KINDS = frozenset({"str", "int", "float", "bool", "enum", "bytes"})  # a field kind holding no container


@functools.cache
def field_specs(cls: type) -> tuple[tuple[str, Spec, bool, Any], ...]:
    """(name, spec, required, default) of every field of a spec'd dataclass, built once."""
    out = []
    for fl in dataclasses.fields(cls):
        required = fl.default is dataclasses.MISSING and fl.default_factory is dataclasses.MISSING
        default = fl.default if fl.default is not dataclasses.MISSING else fl.default_factory
        out.append((fl.name, fl.metadata["spec"], required, default))
    return tuple(out)


_FAST_FLOAT, _FAST_INT, _FAST_STR, _FAST_ENUM = 1, 2, 3, 4


@functools.cache
def _plan(cls: type) -> tuple[tuple[str, Spec, bool, int, Any, Any], ...]:
    """(name, spec, required, fast, a, b) of every field of a class: ``fast`` says which
    fast path takes a valid value at once (0: none) and ``a``, ``b`` are its bounds
    (lo and hi; the longest string; the choices)."""
    out = []
    for name, spec, required, _ in field_specs(cls):
        fast, a, b = 0, None, None
        closed = not (spec.lo_open or spec.hi_open or spec.choices)
        if spec.kind == "float" and spec.lo is not None and spec.hi is not None and closed:
            fast, a, b = _FAST_FLOAT, spec.lo, spec.hi  # finite bounds: NaN and inf fail the comparison
        elif spec.kind == "int" and spec.lo is not None and spec.hi is not None and closed:
            fast, a, b = _FAST_INT, spec.lo, spec.hi
        elif spec.kind == "str" and not spec.choices:
            fast, a = _FAST_STR, spec.max_len
        elif spec.kind == "enum" and spec.max_len is None:
            fast, b = _FAST_ENUM, frozenset(spec.choices)
        out.append((name, spec, required, fast, a, b))
    return tuple(out)


def build(cls: type[T], data: Any, where: str = "", error: type[Exception] = ConfigError) -> T:
    """Check the mapping ``data`` against the field specs of the dataclass ``cls`` and
    build it. Keys ``cls`` does not have are ignored; a missing required field is an
    error. ``where`` is the path of ``data`` ("" at the top of a message)."""
    if not isinstance(data, dict):
        fail(where, "a map", data, reason="wrong_type", error=error)
    kwargs = {}
    for name, spec, required, fast, a, b in _plan(cls):
        if name not in data:
            if required:
                fail(name if where == "" else f"{where}.{name}", spec, reason="missing_field", error=error,
                     got="nothing (missing)")
            continue
        value = data[name]
        # fast paths for the common, valid cases; everything else is checked in full
        if fast == _FAST_FLOAT:
            if type(value) is float and a <= value <= b:
                kwargs[name] = value
                continue
        elif fast == _FAST_INT:
            if type(value) is int and a <= value <= b:
                kwargs[name] = value
                continue
        elif fast == _FAST_STR:
            if type(value) is str and (a is None or len(value) <= a):
                kwargs[name] = value
                continue
        elif fast == _FAST_ENUM:
            if type(value) is str and value in b:
                kwargs[name] = value
                continue
        kwargs[name] = check(name if where == "" else f"{where}.{name}", spec, value, error)
    return cls(**kwargs)


def check_keys(where: str, data: Mapping, known) -> None:
    """Unknown keys of a table are an error that lists the known ones."""
    unknown = sorted(set(data) - set(known), key=str)
    if unknown:
        fail(where, f"keys among {', '.join(sorted(known))}", reason="unknown_key",
             got=f"unknown key(s) {', '.join(map(repr, unknown))}")


def from_table(cls: type[T], d: Any, where: str, **overrides: Any) -> T:
    """Build ``cls`` from the keys of the TOML table ``where`` (e.g. ``cloud.planner``)."""
    if not isinstance(d, Mapping):
        fail(where, "a table", d, reason="wrong_type")
    check_keys(where, d, {f.name for f in fields(cls)})
    return cls(**{**d, **overrides})
