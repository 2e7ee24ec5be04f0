"""The compiled codec on payloads laid out otherwise than our encoder writes them
(``fastwire.decode(..., any_layout=True)``, what the receivers use): keys in another order,
fields at their defaults left out, floats packed as float32 or as ints, a key twice, keys
the class lacks (with good, bad or undecodable values), bytes packed as strings. It takes
every such payload of known keys the checked decoder accepts, as the same message, and
answers None (the checked path decides) for all else, the hostile corpus included."""

from __future__ import annotations

import copy
import random

import msgpack
import pytest

from common import fastwire
from common.config import field_specs
from common.messages import SCHEMAS
from tests.test_fastwire import checked, same
from tests.test_fuzz import WIRE, hostile

pytestmark = pytest.mark.skipif(not fastwire.AVAILABLE, reason="msgspec is not installed")
VARIANTS = 300


def _pack(d: dict, rng: random.Random) -> bytes:
    return msgpack.packb(d, use_bin_type=rng.random() > 0.1, use_single_float=rng.random() < 0.2)


def _shuffled(d: dict, rng: random.Random) -> dict:
    items = list(d.items())
    rng.shuffle(items)
    return dict(items)


def _layout(rng: random.Random, name: str) -> tuple[bytes, bool]:
    """A payload of the sample ``name`` in another layout, and whether all its keys are fields."""
    cls = SCHEMAS[name]
    d = copy.deepcopy(WIRE[name])
    for k in list(d):
        if k in _defaulted(cls) and rng.random() < 0.3:
            del d[k]  # left out: the default
    for k, v in list(d.items()):
        if type(v) is float and v == int(v) and abs(v) < 2**53 and rng.random() < 0.3:
            d[k] = int(v)  # an integral float as an int
        elif isinstance(v, list) and v and isinstance(v[0], dict) and rng.random() < 0.5:
            d[k] = [_shuffled(item, rng) for item in v]
    known = True
    if rng.random() < 0.3:  # a key the class lacks, with any value (a map of int keys, bad UTF-8 bytes, ...)
        d[rng.choice(["extra", "objects2", ""])] = rng.choice([1, "x", {1: 2}, [b"\xff"], None])
        known = False
    payload = _pack(_shuffled(d, rng), rng)
    fixmap = 0x80 <= payload[0] < 0x8F  # one more key keeps the header a byte (a map16 one is left alone)
    if fixmap and rng.random() < 0.1:  # a key twice: msgpack's last one wins, as in the checked decoder
        payload = bytes([payload[0] + 1]) + payload[1:] + msgpack.packb("seq") + msgpack.packb(rng.randint(0, 9))
    elif fixmap and rng.random() < 0.05:  # a key of invalid UTF-8
        payload = bytes([payload[0] + 1]) + payload[1:] + b"\xa2\xff\xfe\x01"
        known = False
    return payload, known


def _defaulted(cls: type) -> set[str]:
    return {n for n, _, required, _ in field_specs(cls) if not required}


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_any_layout_takes_what_the_checked_decoder_takes(name):
    cls = SCHEMAS[name]
    rng = random.Random(f"layout:{name}")
    taken = 0
    for _ in range(VARIANTS):
        payload, known = _layout(rng, name)
        want = checked(payload, cls)
        fast = fastwire.decode(payload, cls, SCHEMAS, any_layout=True)
        if fast is not None:
            taken += 1
            assert same(fast, want), (payload, fast, want)
        elif known and not isinstance(want, tuple):
            raise AssertionError(f"valid payload of known keys not taken: {payload!r}")
    assert taken > 0


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_any_layout_answers_nothing_the_checked_decoder_refuses(name):
    cls = SCHEMAS[name]
    rng = random.Random(f"layout-hostile:{name}")
    for _ in range(1000):
        payload = hostile(rng, name)
        for expect in (cls, None):
            fast = fastwire.decode(payload, expect, SCHEMAS, any_layout=True)
            if fast is not None:
                assert same(fast, checked(payload, expect)), payload
