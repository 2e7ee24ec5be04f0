"""The receive path's columns: a list message a receiver decodes on the compiled path is
taken in one decode (into msgspec's strict Structs, converted to the dataclasses), and its
items' values are read from those Structs for the cloud's columns. They must be the values
of the message's own items, of the same types, whatever the payload's layout; a message
that was not just decoded (built here, replaced, decoded on the checked path) is read
from its items."""

from __future__ import annotations

import dataclasses
import gc
import random

import msgpack
import numpy as np
import pytest

from cloud_agent import fusion
from common import fastwire
from common.geo import LocalFrame
from common.messages import DetectedObject, ObjectList, SignalState, WorldTruth, decode, item_values

pytestmark = pytest.mark.skipif(not fastwire.AVAILABLE, reason="msgspec is not installed")

NAMES = ("obj_id", "cls", "lat_deg", "lon_deg", "heading_deg", "speed_mps", "length_m", "width_m", "confidence")


def _objects(rng: random.Random, n: int) -> list[DetectedObject]:
    return [DetectedObject(obj_id=i, cls=rng.choice(["car", "pedestrian", "cyclist", "truck"]),
                           lat_deg=rng.uniform(-89, 89), lon_deg=rng.uniform(-179, 179),
                           heading_deg=rng.uniform(0, 359), speed_mps=rng.uniform(0, 30),
                           length_m=rng.uniform(0.3, 12), width_m=rng.uniform(0.3, 3),
                           confidence=rng.uniform(0, 1)) for i in range(n)]


def _layouts(rng: random.Random, msg: ObjectList) -> list[bytes]:
    """The message's payload as our encoder writes it, and in other layouts a receiver takes:
    keys shuffled, defaults left out, floats as float32, whole floats as ints."""
    canonical = msg.encode()
    d = msgpack.unpackb(canonical)
    out = [canonical]
    shuffled = list(d.items())
    rng.shuffle(shuffled)
    out.append(msgpack.packb(dict(shuffled), use_bin_type=True))
    sparse = {k: v for k, v in d.items() if k not in ("sensor_lat_deg", "sensor_lon_deg", "range_m")}
    sparse["objects"] = [{k: v for k, v in o.items() if k != "confidence" or v != 1.0} for o in d["objects"]]
    out.append(msgpack.packb(sparse, use_bin_type=True))
    out.append(msgpack.packb(d, use_bin_type=True, use_single_float=True))
    whole = dict(d, objects=[dict(o, length_m=float(round(o["length_m"])), speed_mps=float(round(o["speed_mps"])))
                             for o in d["objects"]])
    packed = msgpack.packb(whole, use_bin_type=True)
    ints = dict(whole, objects=[dict(o, length_m=int(o["length_m"]), speed_mps=int(o["speed_mps"]))
                                for o in whole["objects"]])
    out.append(packed)
    out.append(msgpack.packb(ints, use_bin_type=True))
    return out


def _from_items(msg, names):
    return [[getattr(o, n) for o in getattr(msg, msg.ITEMS)] for n in names]


def _typed(values):
    return [[(type(v), v) for v in col] for col in values]


@pytest.mark.parametrize("seed", range(4))
def test_the_values_read_at_decode_are_the_items_values_in_every_layout(seed):
    rng = random.Random(seed)
    msg = ObjectList(objects=_objects(rng, rng.choice([1, 7, 200])), source="rsu-1", seq=3, stamp_ns=10**18)
    for payload in _layouts(rng, msg):
        got = decode(payload, expect=ObjectList, max_items=2000)
        fast = fastwire.item_values(got, NAMES)
        assert fast is not None  # taken on the compiled path, its Structs kept
        assert _typed(fast) == _typed(_from_items(got, NAMES))
        assert _typed(item_values(got, NAMES)) == _typed(_from_items(got, NAMES))


def test_a_message_not_just_decoded_is_read_from_its_items():
    rng = random.Random(7)
    msg = ObjectList(objects=_objects(rng, 30), source="rsu-1", stamp_ns=5)
    assert fastwire.item_values(msg, NAMES) is None  # built here
    got = decode(msg.encode(), expect=ObjectList)
    changed = dataclasses.replace(got, objects=[dataclasses.replace(o, lat_deg=1.5) for o in got.objects])
    assert fastwire.item_values(changed, NAMES) is None
    assert item_values(changed, ("lat_deg",)) == [[1.5] * 30]
    assert item_values(got, ("lat_deg",)) == [[o.lat_deg for o in msg.objects]]
    assert decode(msg.encode()) == msg  # without an expected class: the other compiled way, no Structs kept
    assert fastwire.item_values(decode(msg.encode()), NAMES) is None


def test_the_structs_go_with_their_message():
    rng = random.Random(8)
    got = decode(ObjectList(objects=_objects(rng, 5), stamp_ns=5).encode(), expect=ObjectList)
    key = id(got)
    assert key in fastwire._recent_items
    del got
    gc.collect()
    assert key not in fastwire._recent_items
    for _ in range(3 * fastwire._RECENT_ITEMS):  # held ones: never more than a few kept
        held = [decode(ObjectList(objects=_objects(rng, 2), stamp_ns=5).encode(), expect=ObjectList)
                for _ in range(4)]
    assert len(fastwire._recent_items) <= fastwire._RECENT_ITEMS and held


def test_columns_from_a_fresh_decode_are_those_from_the_items_to_the_bit():
    rng = random.Random(9)
    frame = LocalFrame(48.1, 11.5)
    objs = [dataclasses.replace(o, lat_deg=48.1 + rng.uniform(-1e-3, 1e-3), lon_deg=11.5 + rng.uniform(-1e-3, 1e-3))
            for o in _objects(rng, 120)]
    msg = ObjectList(objects=objs, source="rsu-2", stamp_ns=5)
    got = decode(msg.encode(), expect=ObjectList, max_items=2000)
    assert fastwire.item_values(got, NAMES) is not None
    a, b = fusion.Detected.of(frame, got), fusion.Detected.of(frame, msg)  # from the Structs, from the items
    for k in ("x", "y", "yaw", "speed", "length", "width"):
        assert np.array_equal(getattr(a, k), getattr(b, k)) and getattr(a, k).dtype == np.float64, k
    assert a.cls == b.cls


@pytest.mark.parametrize("cls", [WorldTruth, SignalState])
def test_other_list_messages_decode_the_same_one_way_or_the_other(cls):
    from tests.test_fuzz import PAYLOADS

    payload = PAYLOADS[cls.SCHEMA]
    d = msgpack.unpackb(payload)
    d[cls.ITEMS] = d[cls.ITEMS] * 5
    many = msgpack.packb(d, use_bin_type=True)
    for p in (payload, many):
        got = fastwire.decode(p, cls, {cls.SCHEMA: cls}, any_layout=True)
        want = decode(p)  # no class expected: the dataclass decode, or the checked path
        assert got == want and type(got) is cls
