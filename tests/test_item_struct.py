"""A list item made a frozen msgspec Struct (common.fastwire.item_struct: DetectedObject)
behaves as the frozen dataclass it was made from: its specs are read where they always
were, it is equal, hashable and immutable by its fields, ``dataclasses`` takes it, and a
receiver's strict decode hands the items out as they are, with the same values and checks
as the checked path; a message built from its strict Struct is the one ``msgspec.convert``
builds (in field order, as its ``__init__`` fills it); the encoder that writes the header
before msgspec's map of a message's fields writes the checked encoder's bytes."""

from __future__ import annotations

import dataclasses
import pickle
import random
from dataclasses import dataclass

import msgspec
import pytest

from common import fastwire
from common.config import field_specs
from common.messages import SCHEMAS, DetectedObject, ObjectList, _decode_checked, _encode_plain, decode, f
from tests.test_fuzz import SAMPLES

pytestmark = pytest.mark.skipif(not fastwire.AVAILABLE, reason="msgspec is not installed")

NAMES = ("obj_id", "cls", "lat_deg", "lon_deg", "heading_deg", "speed_mps", "length_m", "width_m", "confidence")


def det(**kw) -> DetectedObject:
    base = dict(obj_id=3, cls="car", lat_deg=31.2, lon_deg=121.4, heading_deg=90.0, speed_mps=5.0, length_m=4.5,
                width_m=1.8)
    return DetectedObject(**{**base, **kw})


def test_its_fields_and_specs_are_the_declared_ones():
    assert isinstance(DetectedObject, msgspec.StructMeta)
    assert DetectedObject.__struct_fields__ == NAMES
    specs = field_specs(DetectedObject)
    assert tuple(name for name, _, _, _ in specs) == NAMES
    assert [required for _, _, required, _ in specs] == [True] * 8 + [False]
    assert specs[-1][3] == 1.0 and det().confidence == 1.0  # the declared default, on both sides
    assert specs[2][1].kind == "float" and (specs[2][1].lo, specs[2][1].hi) == (-90.0, 90.0)
    assert specs[1][1].choices == ("car", "truck", "bus", "pedestrian", "cyclist", "unknown")
    assert DetectedObject.__doc__ == "One object as a sensor reports it."
    assert DetectedObject.__module__ == "common.messages" and DetectedObject.__qualname__ == "DetectedObject"


def test_equal_hashable_immutable_keyword_only():
    a, b = det(), det()
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert a != det(obj_id=4) and a != det(confidence=0.5)
    assert repr(a).startswith("DetectedObject(obj_id=3, cls='car', lat_deg=31.2")
    with pytest.raises(AttributeError):
        a.lat_deg = 0.0
    with pytest.raises(TypeError):
        DetectedObject(3, "car", 31.2, 121.4, 90.0, 5.0, 4.5, 1.8)
    with pytest.raises(TypeError):
        DetectedObject(obj_id=1)  # required fields missing


def test_dataclasses_functions_take_it():
    a = det()
    assert dataclasses.is_dataclass(a)
    assert tuple(fl.name for fl in dataclasses.fields(a)) == NAMES
    moved = dataclasses.replace(a, lat_deg=1.5)
    assert type(moved) is DetectedObject and moved.lat_deg == 1.5 and moved.obj_id == 3 and a.lat_deg == 31.2
    assert dataclasses.asdict(a) == dict(zip(NAMES, (3, "car", 31.2, 121.4, 90.0, 5.0, 4.5, 1.8, 1.0)))
    assert pickle.loads(pickle.dumps(a)) == a
    ol = ObjectList(objects=[a, moved], stamp_ns=5)
    assert dataclasses.asdict(ol)["objects"][1]["lat_deg"] == 1.5


def test_the_strict_decode_hands_out_the_items_with_the_checked_values():
    rng = random.Random(3)
    objs = [det(obj_id=i, lat_deg=rng.uniform(-90, 90), cls=rng.choice(["car", "bus"])) for i in range(30)]
    payload = ObjectList(objects=objs, source="rsu-1", stamp_ns=5).encode()
    got = fastwire.decode(payload, ObjectList, SCHEMAS, any_layout=True)
    assert got is not None and all(type(o) is DetectedObject for o in got.objects)
    assert got == _decode_checked(payload, ObjectList) and got.objects == objs
    assert list(vars(got)) == [name for name, _, _, _ in field_specs(ObjectList)]  # field order, as __init__ fills


@pytest.mark.parametrize("bad", [dict(lat_deg=90.5), dict(cls="tank"), dict(obj_id=-1), dict(speed_mps=float("nan")),
                                 dict(heading_deg="east"), dict(extra=1)])
def test_the_item_struct_refuses_what_its_specs_refuse(bad):
    good = dataclasses.asdict(det())
    assert msgspec.msgpack.decode(msgspec.msgpack.encode(good), type=DetectedObject) == det()
    assert msgspec.msgpack.decode(msgspec.msgpack.encode({**good, "speed_mps": 5}), type=DetectedObject) == det()
    with pytest.raises(msgspec.ValidationError):
        msgspec.msgpack.decode(msgspec.msgpack.encode({**good, **bad}), type=DetectedObject)


def test_an_item_struct_takes_its_types_from_its_specs():
    @fastwire.item_struct
    @dataclass(frozen=True, kw_only=True)
    class Probe:
        """A probe."""

        n: int = f("int", lo=0, hi=9)
        tags: list = f("list_str", [], max_len=2)

        def twice(self) -> int:
            return 2 * self.n

    assert Probe(n=4).twice() == 8 and Probe(n=1).tags == [] and Probe.__doc__ == "A probe."
    assert Probe(n=1).tags is not Probe(n=1).tags  # a default list of its own per item
    assert msgspec.msgpack.decode(b"\x81\xa1n\x09", type=Probe) == Probe(n=9)
    for payload in (b"\x81\xa1n\x0a", msgspec.msgpack.encode({"n": 1, "tags": ["a", "b", "c"]})):
        with pytest.raises(msgspec.ValidationError):
            msgspec.msgpack.decode(payload, type=Probe)


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_a_message_built_from_its_structs_is_the_converted_one(name):
    cls = SCHEMAS[name]
    payload = SAMPLES[name].encode()
    s = fastwire._strict(cls).decode(payload)
    got = fastwire._decode_via_structs(payload, cls, SCHEMAS)
    want = msgspec.convert(s, cls, from_attributes=True)
    assert got == want == _decode_checked(payload, cls)
    built = cls(**{name: getattr(want, name) for name, _, _, _ in field_specs(cls)})
    assert list(vars(got).items()) == list(vars(built).items())  # in field order, as __init__ fills it
    assert {k: type(v) for k, v in vars(got).items()} == {k: type(v) for k, v in vars(want).items()}
    if cls is ObjectList:
        assert fastwire._direct(cls) is not None  # its items are Structs: nothing to convert


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_the_encoder_writes_the_plain_bytes_also_for_an_instance_lacking_a_field(name):
    msg = SAMPLES[name]
    assert fastwire.encode(msg) == _encode_plain(msg)
    cls = type(msg)
    # as a decode into the dataclass leaves a field at its class default: not in the instance's __dict__
    part = cls.__new__(cls)
    part.__dict__.update({k: v for k, v in vars(msg).items() if k != "seq"})
    assert "seq" not in vars(part) and part.seq == 0
    assert fastwire.encode(part) == _encode_plain(part)
    assert decode(fastwire.encode(part)) == dataclasses.replace(msg, seq=0)
