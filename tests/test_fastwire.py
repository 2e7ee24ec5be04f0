"""The compiled codec (common.fastwire) against the checked one it stands in for: on the
fuzz corpus it accepts only what the checked decoder accepts, as the same message, so
every rejection (and its reason tag) stays the checked path's, and it takes every
canonical payload (what our encoder writes) the checked one accepts; it encodes every message
to the same bytes; the golden recordings decode the same on both."""

from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import msgpack
import pytest

from common import fastwire
from common.errors import DecodeError
from common.messages import SCHEMAS, Message, _decode_checked, _encode_plain, decode, encode, f
from runtime.recording import read_messages
from tests.test_fuzz import PAYLOADS, SAMPLES, _raw, hostile

DATA = Path(__file__).parent / "data"
PER_SCHEMA = 1500

pytestmark = pytest.mark.skipif(not fastwire.AVAILABLE, reason="msgspec is not installed")


def checked(payload: bytes, cls: type | None):
    """The checked decoder's word: the message, or (error class, reason, text)."""
    try:
        return _decode_checked(payload, cls)
    except DecodeError as exc:
        return type(exc), exc.reason, str(exc)


def public(payload: bytes, cls: type | None):
    try:
        return decode(payload, expect=cls)
    except DecodeError as exc:
        return type(exc), exc.reason, str(exc)


def same(a, b) -> bool:
    """Equal messages with fields of equal types (a float stays a float, bytes stay bytes)."""
    if a != b or type(a) is not type(b):
        return False
    return all(type(getattr(a, k)) is type(getattr(b, k)) for k in vars(a)) if hasattr(a, "__dict__") else True


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_compiled_decoder_accepts_only_what_the_checked_one_accepts(name):
    cls = SCHEMAS[name]
    rng = random.Random(f"fastwire:{name}")
    fast_ok = checked_ok = 0
    for i in range(PER_SCHEMA):
        payload = PAYLOADS[name] if i == 0 else (_raw(rng, PAYLOADS[name]) if i % 4 == 0 else hostile(rng, name))
        for expect in (cls, None):
            want = checked(payload, expect)
            fast = fastwire.decode(payload, expect, SCHEMAS)
            if fast is not None:
                fast_ok += 1
                assert same(fast, want), (payload, fast, want)
            if not isinstance(want, tuple):
                checked_ok += 1
                if _encode_plain(want) == payload:  # what our agents send: it takes the compiled path
                    assert fast is not None, payload
            got = public(payload, expect)  # what a receiver sees: the checked path's exact error
            assert got == want if isinstance(want, tuple) else same(got, want), (payload, got, want)
    assert fast_ok > 0 and checked_ok > 0


def test_compiled_encoder_writes_the_same_bytes():
    for name, msg in SAMPLES.items():
        assert fastwire.encode(msg) == _encode_plain(msg) == encode(msg), name


def test_golden_recordings_decode_and_encode_the_same():
    n = 0
    for name in ("golden-traffic.mcap", "golden-cloud-io.mcap"):
        for m in read_messages(DATA / name):
            cls = SCHEMAS.get(m.schema_name)
            if cls is None:
                continue
            want = checked(m.payload, cls)
            assert not isinstance(want, tuple), (m.topic, want)
            fast = fastwire.decode(m.payload, cls, SCHEMAS)
            assert fast is None or same(fast, want), m.topic
            assert fastwire.encode(want) == _encode_plain(want), m.topic
            # all but a Health of before its stage_ms and an Intention of before its site and next_site
            canonical = _encode_plain(want) == m.payload
            assert canonical == (fast is not None) and (canonical or cls.SCHEMA in ("Health", "Intention")), m.topic
            n += 1
    assert n > 100


@dataclass(frozen=True, kw_only=True)
class Unlisted(Message):
    SCHEMA: ClassVar[str] = "Unlisted"
    x: int = f("int", 0, lo=0, hi=10)


def test_a_class_the_checked_path_does_not_know_is_not_taken():
    """A payload of a schema missing from SCHEMAS, even when a receiver expects that class,
    and a payload of one schema where another is expected: the checked path's SchemaError."""
    payload = _encode_plain(Unlisted(x=3))
    assert fastwire.decode(payload, Unlisted, SCHEMAS) is None and fastwire.decode(payload, None, SCHEMAS) is None
    assert public(payload, Unlisted)[1] == "schema"
    state = PAYLOADS["VehicleState"]
    assert fastwire.decode(state, SCHEMAS["Intention"], SCHEMAS) is None
    assert public(state, SCHEMAS["Intention"]) == checked(state, SCHEMAS["Intention"])


def test_a_payload_nested_beyond_pythons_recursion_limit_is_left_to_the_checked_path():
    """msgspec raises RecursionError (not its own error) where it skips a value nested deeper
    than Python's recursion limit allows; msgpack takes up to 1024 levels. The compiled path
    answers None, and the checked path gives its verdict (here: no version)."""
    deep = b"\x82" + msgpack.packb({"schema": "ObjectList"})[1:] + msgpack.packb("deep") + b"\x91" * 1022 + b"\xc0"
    for cls in (None, SCHEMAS["ObjectList"]):
        assert fastwire.decode(deep, cls, SCHEMAS, any_layout=True) is None
        assert fastwire.decode(deep, cls, SCHEMAS) is None
        assert public(deep, cls) == checked(deep, cls) and public(deep, cls)[1:] == (
            "schema", "ObjectList: unsupported version None (this build speaks v1)")
