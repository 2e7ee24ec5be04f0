"""common/config.py: the one field validator. Every refusal reads
``<where>: expected <what>, got <value>``, carries the path in ``field`` and a reason tag,
and is raised as the caller's error type."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from common.config import Spec, build, check, check_fields, check_keys, describe, fail, from_table, spec_field
from common.errors import ConfigError, FieldError


@pytest.mark.parametrize("spec, what", [
    (Spec("float"), "a finite number"),
    (Spec("float", unit="m"), "a finite number (in m)"),
    (Spec("float", lo=0.0), "a number >= 0"),
    (Spec("float", lo=0.0, lo_open=True, unit="Hz"), "a number > 0 Hz"),
    (Spec("float", lo=0.0, hi=1.0, lo_open=True), "a number in (0, 1]"),
    (Spec("float", lo=0.0, hi=1.0, hi_open=True), "a number in [0, 1)"),
    (Spec("float", hi=2.5), "a number <= 2.5"),
    (Spec("int", lo=1, optional=True), "None or an integer >= 1"),
    (Spec("str", max_len=8), "a string of at most 8 chars"),
    (Spec("enum", choices=("a", "b")), "one of a, b"),
    (Spec("int", choices=(1, 2, 3)), "one of 1, 2, 3"),
    (Spec("bool"), "true or false"),
    (Spec("bytes", max_len=16, multiple_of=8, f32=True), "packed finite float32 bytes (at most 16, a multiple of 8)"),
    (Spec("list_str", max_len=4), "a list of strings of at most 4 items"),
    (Spec("map_int"), "a map of integers"),
    (Spec("table"), "a table"),
])
def test_describe_says_what_a_spec_accepts(spec, what):
    assert describe(spec) == what


@pytest.mark.parametrize("spec, value, reason, text", [
    (Spec("float", lo=0.0, hi=1.0), 1.5, "out_of_range", "t.x: expected a number in [0, 1], got 1.5"),
    (Spec("float", lo=0.0, hi=1.0), 2, "out_of_range", "t.x: expected a number in [0, 1], got 2"),
    (Spec("float", lo=0.0, lo_open=True), 0.0, "out_of_range", "t.x: expected a number > 0, got 0.0"),
    (Spec("float"), float("inf"), "not_finite", "t.x: expected a finite number, got inf"),
    (Spec("float"), True, "wrong_type", "t.x: expected a finite number, got True"),
    (Spec("int", lo=0), 1.0, "wrong_type", "t.x: expected an integer >= 0, got 1.0"),
    (Spec("str", max_len=3), "abcd", "oversize", "t.x: expected a string of at most 3 chars, got a string of 4 chars"),
    (Spec("enum", choices=("a", "b")), "c", "out_of_range", "t.x: expected one of a, b, got 'c'"),
    (Spec("bool"), "yes", "wrong_type", "t.x: expected true or false, got 'yes'"),
    (Spec("table"), [1], "wrong_type", "t.x: expected a table, got [1]"),
    (Spec("list", max_len=2), list(range(20)), "oversize",
     "t.x: expected a list of at most 2 items, got a list of 20 items"),
])
def test_one_wording_for_every_refusal(spec, value, reason, text):
    for error in (ConfigError, FieldError):
        with pytest.raises(error) as err:
            check("t.x", spec, value, error)
        assert (str(err.value), err.value.field, err.value.reason) == (text, "t.x", reason)


def test_what_passes_is_returned_normalised():
    assert check("x", Spec("float", lo=0.0), 3) == 3.0 and type(check("x", Spec("float"), 3)) is float
    assert check("x", Spec("int", lo=1, optional=True), None) is None
    assert check("x", Spec("map_int"), {"a": 1}) == {"a": 1}
    assert check("x", Spec("bytes", multiple_of=4, f32=True), b"\x00" * 8) == b"\x00" * 8


def test_other_error_types_get_the_same_text():
    with pytest.raises(ValueError, match=r"^Thing\.v: expected a finite number, got nan$"):
        check("Thing.v", Spec("float"), float("nan"), ValueError)
    with pytest.raises(ConfigError, match=r"^a\.b: expected less than c \(2 s\), got 3$"):
        fail("a.b", "less than c (2 s)", 3)


@dataclass(frozen=True)
class Item:
    n: int = spec_field("int", lo=0, hi=9)
    name: str = spec_field("str", "", max_len=4)


def test_build_checks_a_mapping_and_names_nested_paths():
    assert build(Item, {"n": 3, "extra": "ignored"}) == Item(n=3)
    with pytest.raises(ConfigError) as err:
        build(Item, {"name": "ab"}, "t.items[2]")
    assert (str(err.value), err.value.reason) == ("t.items[2].n: expected an integer in [0, 9], got nothing (missing)",
                                                  "missing_field")
    with pytest.raises(FieldError) as err:
        check("items", Spec("list", item=Item), [{"n": 1}, {"n": 10}], FieldError)
    assert err.value.field == "items[1].n" and err.value.reason == "out_of_range"


@dataclass(frozen=True)
class Cfg:
    rate_hz: float = 10.0
    mode: str = "a"

    def __post_init__(self):
        check_fields(self, "demo", {"rate_hz": Spec("float", lo=0.0, lo_open=True, unit="Hz"),
                                    "mode": Spec("str", choices=("a", "b"))})


def test_config_tables_unknown_keys_and_not_tables():
    assert from_table(Cfg, {"rate_hz": 5}, "demo") == Cfg(rate_hz=5)
    with pytest.raises(ConfigError, match=r"^demo\.rate_hz: expected a number > 0 Hz, got -1$"):
        from_table(Cfg, {"rate_hz": -1}, "demo")
    with pytest.raises(ConfigError, match=r"^demo: expected keys among mode, rate_hz, got unknown key\(s\) 'rte_hz'$"):
        from_table(Cfg, {"rte_hz": 5}, "demo")
    with pytest.raises(ConfigError, match=r"^demo: expected a table, got 3$"):
        from_table(Cfg, 3, "demo")
    check_keys("demo", {"mode": "a"}, ("mode", "rate_hz"))
