"""The msgpack codec: round trips of every schema and a typed, tagged error for
every kind of bad input (common/messages.py, common/errors.py)."""

from __future__ import annotations

import math
import struct

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.errors import DecodeError, FieldError, MalformedError, SchemaError, VrcError
from common.messages import (
    MAX_OBJECTS,
    MAX_PATH_POINTS,
    MAX_PAYLOAD_BYTES,
    QUOTED_CHARS,
    SCHEMAS,
    DetectedObject,
    EtsiPdu,
    Health,
    Intention,
    ObjectList,
    PlannedPath,
    RiskMap,
    RouteInfo,
    SignalInfo,
    SignalState,
    SiteMap,
    StaticInfo,
    TruthActor,
    VehicleState,
    WorldTruth,
    decode,
    encode,
)


# --------------------------------------------------------------------------- samples
def det(i: int = 0, **kw) -> DetectedObject:
    base = dict(obj_id=i, cls="pedestrian", lat_deg=31.2304 + i * 1e-5, lon_deg=121.4737, heading_deg=270.0,
                speed_mps=1.4, length_m=0.6, width_m=0.6, confidence=0.9)
    base.update(kw)
    return DetectedObject(**base)


HDR = dict(source="rsu-1", seq=42, stamp_ns=1_700_000_000_123_456_789, sent_ns=1_700_000_000_223_456_789)


def samples() -> dict[str, object]:
    pts = struct.pack("<6f", 0.0, 0.0, 1.5, 2.25, 3.0, -4.5)  # 3 points, written out by hand
    return {
        "ObjectList": ObjectList(objects=[det(0), det(1, cls="truck", length_m=10.0, width_m=2.5, speed_mps=0.0),
                                          det(2, cls="car", heading_deg=359.5)],
                                 sensor_lat_deg=31.2305, sensor_lon_deg=121.4738, range_m=70.0, **HDR),
        "VehicleState": VehicleState(lat_deg=-33.8688, lon_deg=-151.2093, heading_deg=90.0, speed_mps=8.0,
                                     accel_mps2=-2.5, length_m=4.5, width_m=1.8, mode="degraded", **HDR),
        "Intention": Intention(approach="W", maneuver="left", cruise_speed_mps=7.5, **HDR),
        "RiskMap": RiskMap(layout_id="bfbd38b9d793ca8c", horizon_s=3.0,
                           input_stamps={"rsu-1": 123, "icv-1": 456}, risk=bytes([0, 17, 255, 128]),
                           eta=bytes([255, 3, 0, 30]), **HDR),
        "PlannedPath": PlannedPath(vehicle_id="icv-1", route_id="W-left", layout_id="abcd", points=pts,
                                   speed_limit_mps=struct.pack("<3f", 8.0, 6.0, 0.0), valid_until_ns=99,
                                   reaches_destination=False, **HDR),
        "SiteMap": SiteMap(site="x1", origin_lat_deg=31.2304, origin_lon_deg=121.4737, resolution_m=1.9,
                           layout_id="bfbd38b9d793ca8c", anchors=pts,
                           routes=[RouteInfo(route_id="W-left", rows=2, cols=3,
                                             nodes=struct.pack("<6i", 0, 1, 2, -1, 4, 5),
                                           preset=bytes([1, 0, 0, 1, 1, 1])),
                                   RouteInfo(route_id="W-right", rows=0, cols=3, nodes=b"", preset=b"")],
                           static=[StaticInfo(type="curb", points=pts), StaticInfo(type="roadblock", points=pts[:8])],
                           params={"lanes_per_approach": 2.0, "lane_width_m": 3.5}, **HDR),
        "Health": Health(role="cloud", counters={"rx": 10, "drop_schema": 0, "neg": -3},
                         values={"age_s": 0.25, "plan_ms": 12.5}, **HDR),
        "EtsiPdu": EtsiPdu(pdu=bytes.fromhex("020e123456780266ac43"), **HDR),
        "WorldTruth": WorldTruth(actors=[TruthActor(id="N-S.0", cls="car", x_m=-1.75, y_m=40.5, yaw_rad=-1.5708,
                                                    speed_mps=12.5, length_m=4.5, width_m=1.8),
                                         TruthActor(id="walk-S.3", cls="pedestrian", x_m=8.6, y_m=-12.25, yaw_rad=3.0,
                                                    speed_mps=1.25, length_m=0.5, width_m=0.5)], **HDR),
        "SignalState": SignalState(signals=[SignalInfo(id="s-south", state="red", stop_line=pts[:16], remain_s=4.5),
                                            SignalInfo(id="s-west", state="green", stop_line=pts)], **HDR),
    }


def wire(msg) -> dict:
    """The message as the plain map that goes on the wire (unpacked independently)."""
    return msgpack.unpackb(encode(msg), raw=False)


def pack(d) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def reject(payload: bytes, cls=FieldError, reason: str | None = None, field: str | None = None, expect=None):
    with pytest.raises(cls) as ei:
        decode(payload, expect=expect)
    if reason is not None:
        assert ei.value.reason == reason, str(ei.value)
    if field is not None:
        assert ei.value.field == field, str(ei.value)
        if issubclass(cls, FieldError):  # field errors also name the path in their text
            assert field in str(ei.value)
    return ei.value


# --------------------------------------------------------------------------- round trips
def test_every_schema_has_a_sample():
    assert set(samples()) == set(SCHEMAS)


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_round_trip(name):
    msg = samples()[name]
    out = decode(encode(msg))
    assert type(out) is type(msg)
    assert out == msg
    # with the matching expectation too
    assert decode(msg.encode(), expect=type(msg)) == msg


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_wire_header(name):
    d = wire(samples()[name])
    assert d["schema"] == name and d["v"] == 1
    assert d["seq"] == 42 and d["source"] == "rsu-1" and d["stamp_ns"] == HDR["stamp_ns"]


def test_round_trip_keeps_nested_values():
    ol = decode(encode(samples()["ObjectList"]))
    assert [o.obj_id for o in ol.objects] == [0, 1, 2]
    assert ol.objects[1].cls == "truck" and ol.objects[1].length_m == 10.0
    pp = decode(encode(samples()["PlannedPath"]))
    np.testing.assert_array_equal(pp.points_array(), [[0.0, 0.0], [1.5, 2.25], [3.0, -4.5]])
    np.testing.assert_array_equal(pp.speed_array(), [8.0, 6.0, 0.0])
    rm = decode(encode(samples()["RiskMap"]))
    np.testing.assert_allclose(rm.risk_array(), [0.0, 17 / 255, 1.0, 128 / 255])
    sm = decode(encode(samples()["SiteMap"]))
    assert [r.route_id for r in sm.routes] == ["W-left", "W-right"]
    assert np.frombuffer(sm.routes[0].nodes, "<i4").tolist() == [0, 1, 2, -1, 4, 5]


def test_defaults_fill_optional_fields():
    d = {"schema": "Intention", "v": 1, "approach": "N", "maneuver": "right"}
    m = decode(pack(d))
    assert m == Intention(approach="N", maneuver="right")
    assert m.cruise_speed_mps == 8.0 and m.seq == 0 and m.source == ""


def test_int_accepted_for_float():
    d = wire(samples()["VehicleState"])
    d["speed_mps"] = 8
    m = decode(pack(d))
    assert m.speed_mps == 8.0 and isinstance(m.speed_mps, float)


# --------------------------------------------------------------------------- malformed
@pytest.mark.parametrize("payload", [b"", b"\xc1", b"\x81", b"garbage \xff\xfe bytes", b"\x92\x01"])
def test_garbage_is_malformed(payload):
    reject(payload, MalformedError, "malformed")


def test_trailing_bytes_are_malformed():
    reject(encode(samples()["Intention"]) + b"\x00", MalformedError, "malformed")


def test_list_instead_of_map_is_malformed():
    reject(pack(["Intention", 1, "W", "left"]), MalformedError, "malformed")
    reject(pack(3.5), MalformedError, "malformed")


def test_not_bytes_is_malformed():
    with pytest.raises(MalformedError):
        decode("a string")  # type: ignore[arg-type]


def test_bytearray_and_memoryview_accepted():
    b = encode(samples()["Intention"])
    assert decode(bytearray(b)) == samples()["Intention"]
    assert decode(memoryview(b)) == samples()["Intention"]


def test_oversize_payload():
    big = pack({"schema": "RiskMap", "v": 1, "layout_id": "x", "risk": b"\0" * (MAX_PAYLOAD_BYTES + 1)})
    reject(big, MalformedError, "oversize")


# --------------------------------------------------------------------------- schema
@pytest.mark.parametrize("schema", ["Bogus", "objectlist", "", 7, None])
def test_unknown_schema(schema):
    d = wire(samples()["Intention"])
    d["schema"] = schema
    reject(pack(d), SchemaError, "schema", field="schema")


def test_an_unknown_schema_is_named_short():
    """A 300,000-character schema name makes no 300 kB error (nor log line): its first
    ``QUOTED_CHARS`` characters and its length; a long bytes or list value by its size."""
    d = wire(samples()["Intention"])
    for expect in (Intention, None):
        d["schema"] = "N" * 300_000
        reject(pack(d), SchemaError, "schema", field="schema", expect=expect)
        with pytest.raises(SchemaError) as ei:
            decode(pack(d), expect=expect)
        text = str(ei.value)
        assert len(text) < 120 and "N" * QUOTED_CHARS in text and "N" * (QUOTED_CHARS + 1) not in text, text
        assert "300000 chars" in text, text
    for value, size in ((b"\x01" * 100_000, "100000 bytes"), (list(range(100_000)), "100000 items"),
                        ({f"k{i}": i for i in range(1000)}, "1000 entries")):
        d["schema"] = value
        with pytest.raises(SchemaError) as ei:
            decode(pack(d))
        assert len(str(ei.value)) < 4 * QUOTED_CHARS + 60 and size in str(ei.value), str(ei.value)
    d["schema"] = "Intent"
    with pytest.raises(SchemaError, match=r"^unknown schema 'Intent'$"):
        decode(pack(d))


def test_a_long_version_is_named_short():
    d = wire(samples()["Intention"])
    d["v"] = "9" * 300_000
    reject(pack(d), SchemaError, "schema", field="v")
    with pytest.raises(SchemaError) as ei:
        decode(pack(d))
    assert len(str(ei.value)) < 200 and "300000 chars" in str(ei.value), str(ei.value)


def test_missing_schema():
    d = wire(samples()["Intention"])
    del d["schema"]
    reject(pack(d), SchemaError, "schema", field="schema")


@pytest.mark.parametrize("v", [0, 2, -1, "1", True, None])
def test_wrong_version(v):
    d = wire(samples()["Intention"])
    d["v"] = v
    reject(pack(d), SchemaError, "schema", field="v")


def test_missing_version():
    d = wire(samples()["Intention"])
    del d["v"]
    reject(pack(d), SchemaError, "schema", field="v")


@pytest.mark.parametrize("name,expect", [("Intention", VehicleState), ("RiskMap", PlannedPath),
                                         ("SiteMap", Health), ("ObjectList", RiskMap)])
def test_schema_key_mismatch(name, expect):
    payload = encode(samples()[name])
    e = reject(payload, SchemaError, "schema", field="schema", expect=expect)
    assert name in str(e) and expect.SCHEMA in str(e)
    assert type(decode(payload, expect=type(samples()[name]))) is type(samples()[name])


# --------------------------------------------------------------------------- fields
@pytest.mark.parametrize("name,fieldname", [("VehicleState", "lat_deg"), ("VehicleState", "speed_mps"),
                                            ("Intention", "approach"), ("PlannedPath", "vehicle_id"),
                                            ("RiskMap", "risk"), ("SiteMap", "anchors"), ("Health", "role")])
def test_missing_field(name, fieldname):
    d = wire(samples()[name])
    del d[fieldname]
    reject(pack(d), FieldError, "missing_field", field=fieldname)


@pytest.mark.parametrize("name,fieldname,value", [
    ("VehicleState", "speed_mps", "8.0"),       # str for float
    ("VehicleState", "lat_deg", True),           # bool for float
    ("VehicleState", "lat_deg", None),
    ("VehicleState", "seq", True),               # bool for int
    ("VehicleState", "seq", 1.0),                # float for int
    ("VehicleState", "stamp_ns", "12"),
    ("VehicleState", "mode", 1),                 # int for enum
    ("PlannedPath", "reaches_destination", 1),   # int for bool
    ("PlannedPath", "points", [0.0, 1.0]),       # list for bytes
    ("PlannedPath", "vehicle_id", b"icv-1"),     # bytes for str
    ("ObjectList", "objects", {"a": 1}),         # map for list
    ("Health", "counters", [1, 2]),              # list for map
    ("SiteMap", "params", "lanes=2"),
])
def test_wrong_type(name, fieldname, value):
    d = wire(samples()[name])
    d[fieldname] = value
    reject(pack(d), FieldError, "wrong_type", field=fieldname)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("fieldname", ["lat_deg", "speed_mps", "accel_mps2"])
def test_not_finite(fieldname, value):
    d = wire(samples()["VehicleState"])
    d[fieldname] = value
    reject(pack(d), FieldError, "not_finite", field=fieldname)


def test_not_finite_in_float_map():
    d = wire(samples()["Health"])
    d["values"]["age_s"] = math.nan
    e = reject(pack(d), FieldError, "not_finite")
    assert "values" in e.field and "age_s" in e.field


@pytest.mark.parametrize("name,fieldname,value", [
    ("VehicleState", "lat_deg", 91.0),
    ("VehicleState", "lat_deg", -90.5),
    ("VehicleState", "lon_deg", 180.01),
    ("VehicleState", "speed_mps", -0.1),
    ("VehicleState", "heading_deg", 360.5),
    ("VehicleState", "mode", "panic"),           # unknown enum value
    ("Intention", "approach", "NE"),
    ("Intention", "maneuver", "u-turn"),
    ("Health", "role", "admin"),
    ("VehicleState", "seq", -1),
    ("VehicleState", "stamp_ns", 2**64 - 1),
    ("SiteMap", "resolution_m", 0.0),
])
def test_out_of_range(name, fieldname, value):
    d = wire(samples()[name])
    d[fieldname] = value
    reject(pack(d), FieldError, "out_of_range", field=fieldname)


def test_range_bounds_are_inclusive():
    d = wire(samples()["VehicleState"])
    d.update(lat_deg=90.0, lon_deg=-180.0, heading_deg=0.0, speed_mps=0.0)
    m = decode(pack(d))
    assert (m.lat_deg, m.lon_deg, m.heading_deg, m.speed_mps) == (90.0, -180.0, 0.0, 0.0)


def test_too_many_objects():
    d = wire(samples()["ObjectList"])
    one = d["objects"][0]
    d["objects"] = [dict(one, obj_id=i) for i in range(MAX_OBJECTS + 1)]
    reject(pack(d), FieldError, "oversize", field="objects")
    d["objects"] = d["objects"][:MAX_OBJECTS]
    assert len(decode(pack(d)).objects) == MAX_OBJECTS


def test_bytes_too_long():
    d = wire(samples()["PlannedPath"])
    d["points"] = b"\0" * (MAX_PATH_POINTS * 8 + 8)
    reject(pack(d), FieldError, "oversize", field="points")
    d["points"] = b"\0" * (MAX_PATH_POINTS * 8)
    assert len(decode(pack(d)).points_array()) == MAX_PATH_POINTS


def test_string_too_long():
    d = wire(samples()["Intention"])
    d["source"] = "x" * 257
    reject(pack(d), FieldError, "oversize", field="source")
    d["source"] = "x" * 256
    assert decode(pack(d)).source == "x" * 256


@pytest.mark.parametrize("name,fieldname,n", [("PlannedPath", "points", 12), ("PlannedPath", "points", 1),
                                              ("PlannedPath", "speed_limit_mps", 6), ("SiteMap", "anchors", 20)])
def test_packed_bytes_wrong_multiple(name, fieldname, n):
    d = wire(samples()[name])
    d[fieldname] = b"\0" * n
    reject(pack(d), FieldError, "wrong_type", field=fieldname)


# --------------------------------------------------------------------------- nested paths
def test_nested_error_names_field_path():
    d = wire(samples()["ObjectList"])
    d["objects"][0]["lat_deg"] = 91.0
    reject(pack(d), FieldError, "out_of_range", field="objects[0].lat_deg")


def test_nested_errors_name_index_and_field():
    d = wire(samples()["ObjectList"])
    d["objects"][2]["cls"] = "tank"
    reject(pack(d), FieldError, "out_of_range", field="objects[2].cls")
    d = wire(samples()["ObjectList"])
    del d["objects"][1]["speed_mps"]
    reject(pack(d), FieldError, "missing_field", field="objects[1].speed_mps")
    d = wire(samples()["ObjectList"])
    d["objects"][1]["obj_id"] = "7"
    reject(pack(d), FieldError, "wrong_type", field="objects[1].obj_id")
    d = wire(samples()["ObjectList"])
    d["objects"][0]["speed_mps"] = math.inf
    reject(pack(d), FieldError, "not_finite", field="objects[0].speed_mps")
    d = wire(samples()["ObjectList"])
    d["objects"][1] = [1, 2, 3]
    reject(pack(d), FieldError, "wrong_type", field="objects[1]")


def test_nested_sitemap_paths():
    d = wire(samples()["SiteMap"])
    d["routes"][1]["nodes"] = b"\0\0\0"
    reject(pack(d), FieldError, "wrong_type", field="routes[1].nodes")
    d = wire(samples()["SiteMap"])
    d["static"][0]["type"] = 5
    reject(pack(d), FieldError, "wrong_type", field="static[0].type")
    d = wire(samples()["SiteMap"])
    d["routes"][0]["cols"] = -1
    reject(pack(d), FieldError, "out_of_range", field="routes[0].cols")


def test_every_decode_error_is_a_vrc_error():
    assert issubclass(DecodeError, VrcError)
    for c in (MalformedError, SchemaError, FieldError):
        assert issubclass(c, DecodeError)


# --------------------------------------------------------------------------- fuzz
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=600))
def test_random_bytes_only_raise_decode_error(data):
    try:
        out = decode(data)
    except DecodeError as e:
        assert isinstance(e.reason, str) and e.reason
    else:
        assert type(out) in SCHEMAS.values()


_PAYLOADS = [encode(m) for m in samples().values()]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(_PAYLOADS),
       st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=6))
def test_corrupted_payloads_only_raise_decode_error(payload, flips):
    b = bytearray(payload)
    for pos, val in flips:
        b[pos % len(b)] = val
    try:
        out = decode(bytes(b))
    except DecodeError:
        return
    assert type(out) in SCHEMAS.values()


_scalars = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats(allow_nan=True)
            | st.text(max_size=8) | st.binary(max_size=16))
_values = st.recursive(_scalars,
                       lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4),
                       max_leaves=12)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(SCHEMAS)), st.data())
def test_structured_garbage_only_raises_decode_error(name, data):
    """Right schema and version, random field values: a message or a DecodeError."""
    import dataclasses

    base = wire(samples()[name])
    names = [f.name for f in dataclasses.fields(SCHEMAS[name])]
    for fn in data.draw(st.lists(st.sampled_from(names), max_size=4, unique=True)):
        if data.draw(st.booleans()):
            base[fn] = data.draw(_values)
        else:
            base.pop(fn)
    try:
        out = decode(pack(base))
    except DecodeError:
        return
    assert type(out) is SCHEMAS[name]
    assert decode(encode(out)) == out
