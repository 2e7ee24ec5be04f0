"""The ETSI gateway (gateway/etsi): golden CPM and CAM encodings read back by an independent
decoder, round-trip fidelity, clipping, segmentation, the compile cache, and 10,000 random
datagrams at a gateway's UDP port."""

from __future__ import annotations

import copy
import fcntl
import functools
import hashlib
import math
import os
import pickle
import random
import re
import socket
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import asn1tools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.geo import LocalFrame
from common.messages import OBJECT_CLASSES, DetectedObject, EtsiPdu, ObjectList, VehicleState, decode
from tests.conftest import REPO, wait_for

GOLDEN = REPO / "tests" / "data" / "etsi"
ASN1 = REPO / "gateway" / "etsi" / "asn1"
# 2026-01-01T00:00:00.250Z: 694,310,400,250 ms after 2004-01-01 UTC, plus the 5 leap seconds since
STAMP_NS = 1_767_225_600_250_000_000
STAMP_ITS = 694_310_405_250
SENSOR = (31.2305, 121.4738)
# (x cm east, y cm north, class, heading deg, speed m/s, length m, width m) of the golden CPM's objects
OBJECTS = [(1250, -340, "car", 90.0, 8.33, 4.5, 1.8), (-2000, 1500, "truck", 180.0, 0.0, 12.0, 2.5),
           (500, 4020, "bus", 0.0, 5.0, 11.9, 2.6), (-730, -1205, "pedestrian", 271.3, 1.42, 0.5, 0.5),
           (3001, 1, "cyclist", 45.5, 4.05, 1.8, 0.6), (-1, -99999, "unknown", 359.9, 0.01, 2.0, 2.0)]
OBJECT_IDS = [7, 70_000, 65_535, 1, 2_147_483_647, 0]


# --------------------------------------------------------------------------- the independent decoder
# asn1tools on the vendored ASN.1, with the file lists and the open-type table written out here:
# nothing of the gateway's code is on this path.
def independent(which: str):
    if which == "cpm":
        names = ["cpm/ETSI-ITS-CDD.patched.asn", "cpm/CPM-PDU-Descriptions.asn",
                 "cpm/CPM-OriginatingStationContainers.asn", "cpm/CPM-SensorInformationContainer.asn",
                 "cpm/CPM-PerceptionRegionContainer.asn", "cpm/CPM-PerceivedObjectContainer.asn"]
    else:
        names = ["cam/ITS-Container.asn", "cam/CAM-PDU-Descriptions.asn"]
    return _compiled(which, tuple(str(ASN1 / n) for n in names))


_SPECS: dict = {}
_SHARED: list[Path] = []  # the folder the runs and their workers share their compiled specs in (set below)


@pytest.fixture(autouse=True, scope="module")
def _shared_spec_folder(tmp_path_factory):
    """The user's cache directory, as the gateway's own compiled specifications (``asn1-independent``
    beside its ``asn1``); with the cache off (``VRC_CACHE_DIR=off``) the run's temporary root, which
    the workers of pytest-xdist share (a worker's base folder is a child of it; alone, the base
    folder is the run's)."""
    from common.sitecache import user_cache_dir

    base = tmp_path_factory.getbasetemp()
    _SHARED[:] = [user_cache_dir("asn1-independent")
                  or (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "etsi-independent-specs"]


def _compiled(which, paths):
    """asn1tools' own compile of the files, once a machine: the first worker compiles and pickles
    it (whole or not at all: a rename), the others wait on the lock and load the pickle (10 ms
    against 0.5-1 s). The key is the files' bytes and the versions, so a stale pickle is never read;
    one that does not load is compiled again."""
    if which not in _SPECS:
        _SPECS[which] = _load_or_compile(which, paths) if _SHARED else _compile_files(paths)
    return _SPECS[which]


@functools.cache
def _parsed(path: str) -> dict:
    return asn1tools.parse_files([path])


def _compile_files(paths) -> object:
    """``asn1tools.compile_files(paths, "uper")``, with each file parsed once a process: the
    dictionary of a set of files is the union of its files' modules (what parse_files makes of
    their text joined), and the two CPM sets share all but one file, the 282 kB CDD among them."""
    modules: dict = {}
    for p in paths:
        for name, module in _parsed(p).items():
            assert name not in modules, f"{p}: module {name} twice in one set"
            modules[name] = copy.deepcopy(module)  # compile_dict's, not the next set's
    return asn1tools.compile_dict(modules, "uper")


def _load_or_compile(which, paths):
    h = hashlib.sha256(f"{which}\n{sys.version}\n{asn1tools.__version__}\n".encode())
    for p in paths:
        h.update(Path(p).read_bytes())
    folder = _SHARED[0]
    folder.mkdir(parents=True, exist_ok=True)
    entry = folder / f"{which}-{h.hexdigest()[:24]}.pickle"
    with open(folder / f"{which}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            return pickle.loads(entry.read_bytes())
        except Exception:  # missing, or damaged since: compiled again
            pass
        spec = _compile_files(paths)
        tmp = entry.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(pickle.dumps(spec))
        os.replace(tmp, entry)
        for old in folder.glob(f"{which}-*.pickle"):  # another version's (not cpm-asn1c's for cpm)
            if old != entry and re.fullmatch(rf"{re.escape(which)}-[0-9a-f]{{24}}\.pickle", old.name):
                old.unlink(missing_ok=True)
        return spec


INNER = {1: "OriginatingVehicleContainer", 2: "OriginatingRsuContainer", 3: "SensorInformationContainer",
         4: "PerceptionRegionContainer", 5: "PerceivedObjectContainer"}


def independent_cpm(data: bytes) -> dict:
    spec = independent("cpm")
    msg = spec.decode("CollectivePerceptionMessage", data, check_constraints=True)
    msg["payload"]["cpmContainers"] = [
        {"containerId": c["containerId"],
         "containerData": spec.decode(INNER[c["containerId"]], c["containerData"], check_constraints=True)}
        for c in msg["payload"]["cpmContainers"]]
    return msg


# --------------------------------------------------------------------------- fixtures
def golden_object_list() -> ObjectList:
    frame = LocalFrame(round(SENSOR[0] * 1e7) / 1e7, round(SENSOR[1] * 1e7) / 1e7)
    objs = []
    for oid, (x, y, cls, hdg, v, length, width) in zip(OBJECT_IDS, OBJECTS):
        lat, lon = frame.to_wgs84(x / 100.0, y / 100.0)
        objs.append(DetectedObject(obj_id=oid, cls=cls, lat_deg=float(lat), lon_deg=float(lon), heading_deg=hdg,
                                   speed_mps=v, length_m=length, width_m=width, confidence=0.87))
    return ObjectList(objects=objs, sensor_lat_deg=SENSOR[0], sensor_lon_deg=SENSOR[1], range_m=80.0,
                      stamp_ns=STAMP_NS, source="rsu-1")


def golden_state() -> VehicleState:
    return VehicleState(lat_deg=31.2301234, lon_deg=121.4745678, heading_deg=123.4, speed_mps=13.89,
                        accel_mps2=-1.5, length_m=4.6, width_m=1.9, stamp_ns=STAMP_NS, source="icv-1")


def golden(name: str, produced: bytes) -> bytes:
    """The committed file; ``VRC_WRITE_GOLDEN=1`` writes it from what the code produced."""
    path = GOLDEN / name
    if os.environ.get("VRC_WRITE_GOLDEN") == "1":
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(produced)
    return path.read_bytes()


CLASS_CHOICES = {"car": ("vehicleSubClass", 5), "truck": ("vehicleSubClass", 8), "bus": ("vehicleSubClass", 6),
                 "pedestrian": ("vruSubClass", ("pedestrian", "ordinary-pedestrian")),
                 "cyclist": ("vruSubClass", ("bicyclistAndLightVruVehicle", "bicyclist")),
                 "unknown": ("otherSubClass", 0)}


# --------------------------------------------------------------------------- golden encodings
def test_golden_cpm_reads_back_independently_as_written_by_hand():
    from gateway.etsi import convert

    station = convert.station_id("rsu", "rsu-1")
    produced = convert.encode_cpm(golden_object_list(), station)
    assert len(produced) == 1
    data = golden("cpm-rsu-6-objects.uper", produced[0])
    assert produced[0] == data, "the encoder no longer produces the committed CPM"
    msg = independent_cpm(data)
    assert msg["header"] == {"protocolVersion": 2, "messageId": 14, "stationId": station}
    mc = msg["payload"]["managementContainer"]
    assert mc["referenceTime"] == STAMP_ITS
    assert (mc["referencePosition"]["latitude"], mc["referencePosition"]["longitude"]) == (312_305_000, 1_214_738_000)
    assert mc["referencePosition"]["altitude"]["altitudeValue"] == 800001  # unavailable
    assert "segmentationInfo" not in mc
    ids = [c["containerId"] for c in msg["payload"]["cpmContainers"]]
    assert ids == [2, 5]  # OriginatingRsuContainer, PerceivedObjectContainer
    assert msg["payload"]["cpmContainers"][0]["containerData"] == {}
    poc = msg["payload"]["cpmContainers"][1]["containerData"]
    assert poc["numberOfPerceivedObjects"] == 6
    for p, oid, (x, y, cls, hdg, v, length, width) in zip(poc["perceivedObjects"], OBJECT_IDS, OBJECTS):
        assert p["objectId"] == oid % 65536
        assert p["measurementDeltaTime"] == 0
        assert (p["position"]["xCoordinate"]["value"], p["position"]["yCoordinate"]["value"]) == (x, y)
        zangle = round((90.0 - hdg) % 360.0 * 10) % 3600  # Cartesian: 0.1 deg counter-clockwise from east
        assert p["angles"]["zAngle"]["value"] == zangle
        kind, polar = p["velocity"]
        assert kind == "polarVelocity"
        assert polar["velocityMagnitude"]["speedValue"] == round(v * 100)
        assert polar["velocityDirection"]["value"] == zangle
        assert p["objectDimensionX"]["value"] == round(length * 10)
        assert p["objectDimensionY"]["value"] == round(width * 10)
        assert p["classification"] == [{"objectClass": CLASS_CHOICES[cls], "confidence": 87}]


def test_golden_empty_cpm_says_nothing_is_seen():
    from gateway.etsi import convert

    ol = ObjectList(objects=[], sensor_lat_deg=SENSOR[0], sensor_lon_deg=SENSOR[1], stamp_ns=STAMP_NS)
    data = golden("cpm-rsu-empty.uper", convert.encode_cpm(ol, 1234)[0])
    assert convert.encode_cpm(ol, 1234) == [data]
    msg = independent_cpm(data)
    assert msg["header"]["stationId"] == 1234
    assert msg["payload"]["cpmContainers"][1]["containerData"] == {"numberOfPerceivedObjects": 0,
                                                                   "perceivedObjects": []}


def test_golden_cam_reads_back_independently_as_written_by_hand():
    from gateway.etsi import convert

    station = convert.station_id("veh", "icv-1")
    produced = convert.encode_cam(golden_state(), station)
    data = golden("cam-icv.uper", produced)
    assert produced == data, "the encoder no longer produces the committed CAM"
    msg = independent("cam").decode("CAM", data, check_constraints=True)
    assert msg["header"] == {"protocolVersion": 2, "messageID": 2, "stationID": station}
    assert msg["cam"]["generationDeltaTime"] == STAMP_ITS % 65536
    basic = msg["cam"]["camParameters"]["basicContainer"]
    assert basic["stationType"] == 5  # passengerCar
    assert (basic["referencePosition"]["latitude"], basic["referencePosition"]["longitude"]) == \
        (312_301_234, 1_214_745_678)
    kind, hf = msg["cam"]["camParameters"]["highFrequencyContainer"]
    assert kind == "basicVehicleContainerHighFrequency"
    assert hf["heading"]["headingValue"] == 1234  # 0.1 deg clockwise from north
    assert hf["speed"]["speedValue"] == 1389
    assert hf["driveDirection"] == "forward"
    assert hf["vehicleLength"]["vehicleLengthValue"] == 46
    assert hf["vehicleWidth"] == 19
    assert hf["longitudinalAcceleration"]["longitudinalAccelerationValue"] == -15
    assert hf["curvature"]["curvatureValue"] == 1023 and hf["yawRate"]["yawRateValue"] == 32767  # unavailable


def test_reference_cpm_of_another_toolkit_decodes_in_the_gateway():
    """A 61-byte CPM whose bytes a second ASN.1 toolkit (pycrate) produced identically: the
    independent decoder and the gateway read the value it was made from."""
    data = (GOLDEN / "cpm-reference.uper").read_bytes()
    msg = independent_cpm(data)
    assert msg["header"] == {"protocolVersion": 2, "messageId": 14, "stationId": 0x12345678}
    assert msg["payload"]["managementContainer"]["referenceTime"] == 660_000_000_000
    p = msg["payload"]["cpmContainers"][1]["containerData"]["perceivedObjects"][0]
    assert (p["position"]["xCoordinate"]["value"], p["position"]["yCoordinate"]["value"]) == (1250, -340)
    assert p["velocity"][0] == "cartesianVelocity"
    from gateway.etsi import convert

    ol, station, seg = convert.cpm_to_objects(convert.decode_cpm_value(data))
    assert station == 0x12345678 and seg is None
    (o,) = ol.objects
    assert o.obj_id == 1 and o.cls == "pedestrian"
    assert o.speed_mps == pytest.approx(math.hypot(1.20, 0.30), abs=1e-9)
    assert o.heading_deg == pytest.approx(math.degrees(math.atan2(1.20, -0.30)) % 360, abs=1e-9)
    frame = LocalFrame(50.7757, 6.0773)
    x, y = frame.to_local(o.lat_deg, o.lon_deg)
    assert (x, y) == (pytest.approx(12.50, abs=1e-4), pytest.approx(-3.40, abs=1e-4))
    assert ol.stamp_ns == (660_000_000_000 + 1_072_915_200_000 - 5_000) * 1_000_000  # 5 leap seconds by 2024


def test_golden_cpm_decodes_in_the_gateway_to_the_object_list():
    from gateway.etsi import convert

    ol = golden_object_list()
    back, station, seg = convert.cpm_to_objects(convert.decode_cpm_value((GOLDEN / "cpm-rsu-6-objects.uper")
                                                                         .read_bytes()))
    assert station == convert.station_id("rsu", "rsu-1") and seg is None
    assert back.stamp_ns == STAMP_NS
    assert_faithful(ol, back)


# --------------------------------------------------------------------------- fidelity
def angle_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def assert_faithful(ol: ObjectList, back: ObjectList) -> None:
    frame = LocalFrame(ol.sensor_lat_deg, ol.sensor_lon_deg)
    assert len(back.objects) == len(ol.objects)
    for a, b in zip(ol.objects, back.objects):
        ax, ay = frame.to_local(a.lat_deg, a.lon_deg)
        bx, by = frame.to_local(b.lat_deg, b.lon_deg)
        assert math.hypot(ax - bx, ay - by) <= 0.01, (a, b)
        assert abs(a.speed_mps - b.speed_mps) <= 0.01
        assert angle_diff(a.heading_deg, b.heading_deg) <= 0.1
        assert a.cls == b.cls
        assert b.obj_id == a.obj_id % 65536
        assert abs(a.length_m - b.length_m) <= 0.05 + 1e-9 and abs(a.width_m - b.width_m) <= 0.05 + 1e-9
        assert abs(a.confidence - b.confidence) <= 0.005 + 1e-9
    assert abs(back.sensor_lat_deg - ol.sensor_lat_deg) <= 0.5e-7 and abs(back.sensor_lon_deg - ol.sensor_lon_deg) \
        <= 0.5e-7
    assert abs(back.stamp_ns - ol.stamp_ns) <= 500_000


SITES = [(31.2305, 121.4738), (50.7757, 6.0773), (-33.8688, 151.2093), (64.1466, -21.9426), (0.0001, -0.0001)]


@st.composite
def object_lists(draw):
    lat0, lon0 = draw(st.sampled_from(SITES))
    frame = LocalFrame(lat0, lon0)
    n = draw(st.integers(0, 12))
    objs = []
    for _ in range(n):
        x = draw(st.floats(-1300.0, 1300.0))
        y = draw(st.floats(-1300.0, 1300.0))
        lat, lon = frame.to_wgs84(x, y)
        objs.append(DetectedObject(
            obj_id=draw(st.integers(0, 2**63 - 1)), cls=draw(st.sampled_from(OBJECT_CLASSES)), lat_deg=float(lat),
            lon_deg=float(lon), heading_deg=draw(st.floats(0.0, 360.0)), speed_mps=draw(st.floats(0.0, 100.0)),
            length_m=draw(st.floats(0.1, 25.4)), width_m=draw(st.floats(0.1, 10.0)),
            confidence=draw(st.floats(0.01, 1.0))))
    stamp = draw(st.integers(1_100_000_000_000_000_000, 4_000_000_000_000_000_000))
    return ObjectList(objects=objs, sensor_lat_deg=lat0, sensor_lon_deg=lon0, stamp_ns=stamp)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(object_lists())
def test_round_trip_keeps_positions_speeds_headings_and_classes(ol):
    from gateway.etsi import convert

    stats = Counter()
    (data,) = convert.encode_cpm(ol, 99, stats)
    assert not stats, f"nothing of this list is out of range: {stats}"
    back, station, _ = convert.cpm_to_objects(convert.decode_cpm_value(data), stats)
    assert station == 99
    assert_faithful(ol, back)


@settings(max_examples=100, deadline=None)
@given(lat=st.floats(-80.0, 80.0), lon=st.floats(-180.0, 180.0), heading=st.floats(0.0, 360.0),
       speed=st.floats(0.0, 100.0), length=st.floats(0.1, 50.0), width=st.floats(0.1, 6.1),
       accel=st.floats(-16.0, 16.0), stamp=st.integers(1_100_000_000_000_000_000, 4_000_000_000_000_000_000),
       late_ms=st.integers(0, 60_000))
def test_cam_round_trip(lat, lon, heading, speed, length, width, accel, stamp, late_ms):
    from gateway.etsi import convert

    vs = VehicleState(lat_deg=lat, lon_deg=lon, heading_deg=heading, speed_mps=speed, accel_mps2=accel,
                      length_m=length, width_m=width, stamp_ns=stamp)
    stats = Counter()
    data = convert.encode_cam(vs, 5, stats)
    back, station = convert.cam_to_state(convert.decode_cam_value(data), stamp + late_ms * 1_000_000, stats)
    assert station == 5
    assert abs(back.lat_deg - lat) <= 0.5e-7 and abs(back.lon_deg - lon) <= 0.5e-7
    assert angle_diff(back.heading_deg, heading) <= 0.05 + 1e-9
    assert abs(back.speed_mps - speed) <= 0.005 + 1e-9
    assert abs(back.accel_mps2 - accel) <= 0.05 + 1e-9
    assert abs(back.width_m - width) <= 0.05 + 1e-9
    assert abs(back.length_m - min(length, 102.2)) <= 0.05 + 1e-9
    assert abs(back.stamp_ns - stamp) <= 500_000  # generationDeltaTime put back in time by the receiver's clock


def test_out_of_range_values_are_clipped_to_the_standards_values_and_counted():
    from gateway.etsi import convert

    frame = LocalFrame(*SENSOR)
    far_lat, far_lon = frame.to_wgs84(2000.0, 5.0)  # beyond the 1,310.71 m of a CartesianCoordinateLarge
    near_lat, near_lon = frame.to_wgs84(3.0, 4.0)
    objs = [DetectedObject(obj_id=1, cls="car", lat_deg=float(far_lat), lon_deg=float(far_lon), heading_deg=0.0,
                           speed_mps=1.0, length_m=4.0, width_m=2.0),
            DetectedObject(obj_id=2, cls="truck", lat_deg=float(near_lat), lon_deg=float(near_lon), heading_deg=360.0,
                           speed_mps=100.0, length_m=30.0, width_m=0.0, confidence=0.0)]
    ol = ObjectList(objects=objs, sensor_lat_deg=SENSOR[0], sensor_lon_deg=SENSOR[1], stamp_ns=1000)
    stats = Counter()
    (data,) = convert.encode_cpm(ol, 1, stats)
    assert stats == {"clipped:position": 1, "clipped:length": 1, "clipped:width": 1, "clipped:confidence": 1,
                     "clipped:time": 1}
    p1, p2 = independent_cpm(data)["payload"]["cpmContainers"][1]["containerData"]["perceivedObjects"]
    assert p1["position"]["xCoordinate"]["value"] == 131071  # positiveOutOfRange
    assert p2["objectDimensionX"]["value"] == 255  # outOfRange
    assert p2["objectDimensionY"]["value"] == 256  # unavailable
    assert p2["angles"]["zAngle"]["value"] == 900  # heading 360 = north = 90 deg from east
    back, _, _ = convert.cpm_to_objects(convert.decode_cpm_value(data), stats)
    assert [o.obj_id for o in back.objects] == [2]  # the object beyond the range has no position to give
    assert stats["dropped:out_of_range"] == 1
    assert back.objects[0].length_m == 25.5 and back.objects[0].width_m == 0.0
    # a reference position we cannot map: the objects are dropped, counted, nothing raises
    stats = Counter()
    nowhere = ObjectList(objects=objs, sensor_lat_deg=95.0, sensor_lon_deg=0.0, stamp_ns=STAMP_NS)  # never decoded
    (data,) = convert.encode_cpm(nowhere, 1, stats)
    assert stats == {"dropped:objects": 2, "clipped:latitude": 1}
    assert independent_cpm(data)["payload"]["managementContainer"]["referencePosition"]["latitude"] == 900_000_001
    # a CAM of a state far out of every range
    stats = Counter()
    vs = VehicleState(lat_deg=0.0, lon_deg=0.0, heading_deg=360.0, speed_mps=100.0, accel_mps2=-20.0,
                      length_m=0.0, width_m=10.0, stamp_ns=0)
    hf = independent("cam").decode("CAM", convert.encode_cam(vs, 1, stats))["cam"]["camParameters"][
        "highFrequencyContainer"][1]
    assert stats == {"clipped:time": 1, "clipped:length": 1, "clipped:width": 1, "clipped:accel": 1}
    assert hf["vehicleLength"]["vehicleLengthValue"] == 1023 and hf["vehicleWidth"] == 61
    assert hf["heading"]["headingValue"] == 0 and hf["speed"]["speedValue"] == 10000


# --------------------------------------------------------------------------- segmentation
def crowd(n: int, seed: int = 1) -> ObjectList:
    rng = random.Random(seed)
    frame = LocalFrame(*SENSOR)
    objs = []
    for i in range(n):
        lat, lon = frame.to_wgs84(rng.uniform(-200, 200), rng.uniform(-200, 200))
        objs.append(DetectedObject(obj_id=i, cls=OBJECT_CLASSES[i % 6], lat_deg=float(lat), lon_deg=float(lon),
                                   heading_deg=rng.uniform(0, 360), speed_mps=rng.uniform(0, 30),
                                   length_m=rng.uniform(0.3, 20), width_m=rng.uniform(0.3, 3)))
    return ObjectList(objects=objs, sensor_lat_deg=SENSOR[0], sensor_lon_deg=SENSOR[1], stamp_ns=STAMP_NS)


@pytest.mark.parametrize("n", [0, 1, 40, 49, 50, 51, 120, 255, 256, 399])
def test_every_cpm_fits_the_payload_limit_and_the_segments_reassemble(n):
    from gateway.etsi import convert
    from gateway.etsi.core import EtsiGateway

    ol = crowd(n)
    stats = Counter()
    datagrams = convert.encode_cpm(ol, 77, stats)
    assert all(len(d) <= convert.GN_MAX_PAYLOAD for d in datagrams)
    assert stats["dropped:objects"] == 0
    segs = [independent_cpm(d)["payload"]["managementContainer"].get("segmentationInfo") for d in datagrams]
    if len(datagrams) == 1:
        assert segs == [None] and "segmented" not in stats
    else:
        assert segs == [{"totalMsgNo": len(datagrams), "thisMsgNo": i + 1} for i in range(len(datagrams))]
        assert stats["segmented"] == 1 and stats["segments"] == len(datagrams)
        # a CPM that held one object more would not have fitted (the segments are full, not merely split)
        first = independent_cpm(datagrams[0])["payload"]["cpmContainers"][1]["containerData"]
        assert first["numberOfPerceivedObjects"] >= 40
    gw = EtsiGateway("x1", {77: ("rsu", "rsu-1")})
    order = list(range(len(datagrams)))
    random.Random(n).shuffle(order)  # the segments may arrive in any order
    out = [m for i in order for m in gw.from_udp(datagrams[i], 0)]
    assert len(out) == 1
    key, back = out[0]
    assert key == "vrc/x1/rsu/rsu-1/objects"
    assert back.source == "etsi:77"
    assert_faithful(ol, back)
    assert gw.stats["udp:cpm"] == len(datagrams)


def test_objects_beyond_eight_segments_are_dropped_and_counted():
    from gateway.etsi import convert

    stats = Counter()
    datagrams = convert.encode_cpm(crowd(600), 77, stats)
    assert len(datagrams) == 8 and all(len(d) <= convert.GN_MAX_PAYLOAD for d in datagrams)
    carried = sum(independent_cpm(d)["payload"]["cpmContainers"][1]["containerData"]["numberOfPerceivedObjects"]
                  for d in datagrams)
    assert stats["dropped:objects"] == 600 - carried > 0


def test_a_missing_segment_publishes_what_came_after_the_wait_or_with_the_next_cpm():
    from dataclasses import replace

    from gateway.etsi import convert
    from gateway.etsi.core import SEGMENT_WAIT_NS, EtsiGateway

    ol = crowd(120)
    datagrams = convert.encode_cpm(ol, 77)
    assert len(datagrams) == 3
    gw = EtsiGateway("x1", {77: ("rsu", "rsu-1")})
    assert gw.from_udp(datagrams[0], 0) == [] and gw.from_udp(datagrams[2], 10) == []
    assert gw.expire(SEGMENT_WAIT_NS - 1) == []
    ((_, partial),) = gw.expire(SEGMENT_WAIT_NS)
    assert len(partial.objects) < 120 and gw.stats["incomplete_segments"] == 1
    # the unit's next frame begins: the older incomplete set goes out at once
    later = convert.encode_cpm(replace(ol, stamp_ns=STAMP_NS + 100_000_000), 77)
    gw.from_udp(datagrams[0], 0)
    out = gw.from_udp(later[0], 20)
    assert len(out) == 1 and out[0][1].stamp_ns == STAMP_NS and gw.stats["incomplete_segments"] == 2
    assert gw.from_udp(later[0], 21) == [] and gw.stats["duplicate_segments"] == 1


# --------------------------------------------------------------------------- the gateway's core
def test_bus_payloads_become_datagrams_and_gateway_output_is_never_sent_back():
    from gateway.etsi import convert
    from gateway.etsi.core import EtsiGateway

    gw = EtsiGateway("x1", {convert.station_id("rsu", "rsu-1"): ("rsu", "rsu-1")})
    ol = golden_object_list()
    (d,) = gw.from_bus("vrc/x1/rsu/rsu-1/objects", ol.encode(), 0)
    assert d == (GOLDEN / "cpm-rsu-6-objects.uper").read_bytes()
    (c,) = gw.from_bus("vrc/x1/veh/icv-1/state", golden_state().encode(), 0)
    assert c == (GOLDEN / "cam-icv.uper").read_bytes()
    pdu = EtsiPdu(pdu=d, source="rsu-1")
    assert gw.from_bus("vrc/x1/rsu/rsu-1/cpm", pdu.encode(), 0) == [d]
    ((key, back),) = gw.from_udp(d, 0)
    assert key == "vrc/x1/rsu/rsu-1/objects"
    assert gw.from_bus(key, back.encode(), 0) == []  # what came in over ETSI does not go out again
    assert gw.from_bus("vrc/x1/rsu/rsu-1/objects", b"\x00garbage", 0) == []
    assert gw.from_bus("vrc/x1/rsu/rsu-1/cpm", EtsiPdu(pdu=c).encode(), 0) == []  # a CAM on a CPM key
    ((vkey, vs),) = gw.from_udp(c, STAMP_NS + 5_000_000)
    assert vkey == "vrc/x1/veh/etsi-%d/state" % convert.station_id("veh", "icv-1")  # not one of the scenario's
    assert vs.source.startswith("etsi:")
    assert {k: gw.stats[k] for k in ("bus:objects", "bus:state", "bus:cpm", "udp_out", "udp:cpm", "udp:cam",
                                     "bus_skipped:from_etsi", "bus_rejected:not_cpm")} == \
        {"bus:objects": 1, "bus:state": 1, "bus:cpm": 1, "udp_out": 3, "udp:cpm": 1, "udp:cam": 1,
         "bus_skipped:from_etsi": 1, "bus_rejected:not_cpm": 1}
    assert sum(v for k, v in gw.stats.items() if k.startswith("bus_rejected:")) == 2


def test_wire_etsi_roadside_unit_sends_cpms_only():
    from common.scenario import load_scenario
    from roadside_agent.main import make_core

    sc = load_scenario("occluded-pedestrian")
    plain = make_core(sc, "rsu-1", 0, 7)
    etsi = make_core(sc, "rsu-1", 0, 7, wire="etsi")
    from gateway.etsi import convert

    for t in range(0, 2_000_000_000, 100_000_000):
        (key, ol), = plain.tick(t)
        out = etsi.tick(t)
        assert out and all(k == "vrc/x1/rsu/rsu-1/cpm" and isinstance(m, EtsiPdu) for k, m in out)
        back, station, _ = convert.cpm_to_objects(convert.decode_cpm_value(out[0][1].pdu))
        assert station == convert.station_id("rsu", "rsu-1")
        assert [o.cls for o in back.objects] == [o.cls for o in ol.objects]
        assert decode(out[0][1].encode()).pdu == out[0][1].pdu
    assert etsi.summary()["etsi"]["cpm"] == 20


# --------------------------------------------------------------------------- compile and cache
def test_compile_once_then_load_from_the_cache(tmp_path, monkeypatch):
    from gateway.etsi import asn1spec

    # the first compile is asn1tools' own; the later ones the cache asks for (a damaged entry, the cache
    # off) are counted and hand back that same specification: what they test is which way the cache
    # went, not asn1tools again (most of a second of CPU each)
    compiled, real = [], asn1spec.compile_set

    def compile_set(name):
        compiled.append(name)
        return real(name) if len(compiled) == 1 else first

    monkeypatch.setattr(asn1spec, "compile_set", compile_set)
    monkeypatch.setenv("VRC_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(asn1spec, "_compiled", {})
    monkeypatch.setattr(asn1spec, "timings", {})
    first = asn1spec.spec("cam")
    assert asn1spec.timings["cam"]["source"] == "compiled" and compiled == ["cam"]
    (entry,) = (tmp_path / "asn1").glob("cam-*.pickle")
    monkeypatch.setattr(asn1spec, "_compiled", {})
    again = asn1spec.spec("cam")
    assert asn1spec.timings["cam"]["source"] == "cache" and len(compiled) == 1
    assert again is not first and again.encode("CAM", {**_cam_value()}) == first.encode("CAM", _cam_value())
    entry.write_bytes(b"not a pickle")  # a damaged entry is compiled anew, and written anew
    monkeypatch.setattr(asn1spec, "_compiled", {})
    asn1spec.spec("cam")
    assert asn1spec.timings["cam"]["source"] == "compiled" and len(compiled) == 2
    monkeypatch.setattr(asn1spec, "_compiled", {})
    assert asn1spec.spec("cam").encode("CAM", _cam_value()) == first.encode("CAM", _cam_value())
    assert asn1spec.timings["cam"]["source"] == "cache" and len(compiled) == 2
    monkeypatch.setenv("VRC_CACHE_DIR", "off")
    monkeypatch.setattr(asn1spec, "_compiled", {})
    asn1spec.spec("cam")
    assert asn1spec.timings["cam"]["source"] == "compiled" and len(compiled) == 3


def _cam_value():
    from gateway.etsi import convert

    return convert.cam_value(golden_state(), 1)


# --------------------------------------------------------------------------- fuzz at the UDP port
class _Bus:
    def __init__(self):
        self.published: list[tuple[str, bytes]] = []

    def publish(self, key, payload):
        self.published.append((key, payload))


def fuzz_datagrams(n: int, seed: int = 16) -> list[bytes]:
    """Random bytes, and valid CPMs and CAMs cut short, bit-flipped, spliced or with a byte changed."""
    from gateway.etsi import convert

    rng = random.Random(seed)
    seeds = [*convert.encode_cpm(crowd(3, seed=2), 5), *convert.encode_cpm(crowd(12, seed=3), 6, max_bytes=200),
             convert.encode_cam(golden_state(), 7), (GOLDEN / "cpm-reference.uper").read_bytes()]
    out = []
    for i in range(n):
        kind = i % 4
        if kind == 0:
            d = rng.randbytes(rng.randint(0, 1500))
        else:
            d = bytearray(rng.choice(seeds))
            for _ in range(rng.randint(1, 4)):
                op = rng.randrange(4)
                if op == 0 and d:
                    del d[rng.randrange(len(d)):]
                elif op == 1 and d:
                    j = rng.randrange(len(d))
                    d[j] ^= 1 << rng.randrange(8)
                elif op == 2 and d:
                    d[rng.randrange(len(d))] = rng.randrange(256)
                else:
                    d += rng.randbytes(rng.randint(1, 16))
            d = bytes(d)
        out.append(d)
    return out


def test_ten_thousand_random_datagrams_at_the_gateways_udp_port_each_counted():
    from gateway.etsi.core import EtsiGateway
    from gateway.etsi.main import GatewayShell

    core = EtsiGateway("x1", {5: ("rsu", "rsu-1")})
    bus = _Bus()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    shell = GatewayShell(core, bus, sock, [], "gw")
    rx = threading.Thread(target=shell.receive_loop, daemon=True)
    rx.start()
    datagrams = fuzz_datagrams(10_000)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    window = 64  # datagrams in flight: loopback drops what overflows the receive buffer
    try:
        for i, d in enumerate(datagrams):
            if i - shell.io["datagrams_received"] >= window:  # a full window: on once half of it is taken
                deadline = time.monotonic() + 30  # (a wait per half window, not a poll per datagram)
                while i - shell.io["datagrams_received"] > window // 2:
                    assert time.monotonic() < deadline, "the gateway stopped taking datagrams"
                    time.sleep(0.001)
            tx.sendto(d, sock.getsockname())
        wait_for(lambda: shell.io["datagrams_received"] == len(datagrams), 30, "every datagram to arrive")
        assert rx.is_alive()
        c = shell.counters()
        judged = c.get("udp:cpm", 0) + c.get("udp:cam", 0) + sum(v for k, v in c.items()
                                                                 if k.startswith("udp_rejected:"))
        assert judged == len(datagrams) == c["datagrams_received"]
        assert c["udp_rejected:unsupported"] > 2000 and c["udp_rejected:malformed"] > 1000
        assert c.get("udp:cpm", 0) > 0  # some mutations still decode: they were published, checked
        for key, payload in bus.published:
            msg = decode(payload)
            assert key.startswith("vrc/x1/") and msg.source.startswith("etsi:")
        # the socket still answers a good datagram after all that
        before = len(bus.published)
        tx.sendto((GOLDEN / "cpm-rsu-empty.uper").read_bytes(), sock.getsockname())
        wait_for(lambda: len(bus.published) > before, 10, "a good CPM after the fuzz")
    finally:
        shell.stop.set()
        rx.join(5)
        sock.close()
        tx.close()


def test_gateway_command_refuses_bad_flags_with_one_line():
    from gateway.main import main as gateway_main

    assert gateway_main(["etsi", "--peer", "nowhere"]) == 2
    assert gateway_main(["etsi", "--peer", "127.0.0.1:9", "--send", "risk"]) == 2
    assert gateway_main(["bogus"]) == 2
    assert gateway_main([]) == 2


def test_vendored_asn1_travels_with_its_licenses_and_notice():
    for folder in ("cpm", "cam"):
        assert "Copyright 2019 ETSI" in (ASN1 / folder / "LICENSE").read_text()
    notice = (ASN1 / "NOTICE").read_text()
    assert "BSD-3-Clause" in notice and "PATCHED" not in notice
    patched = (ASN1 / "cpm" / "ETSI-ITS-CDD.patched.asn").read_text()
    assert patched.count("-- PATCHED for asn1tools") == 2


# --------------------------------------------------------------------------- the demo through CPMs
def test_demo_stays_cooperative_with_its_roadside_units_on_wire_etsi(monkeypatch):
    """The demo in virtual time with both roadside units on --wire etsi and two gateways back to
    back between them and the cloud (the UDP hop is the datagram handed from one to the other):
    the cloud sees the units only through CPMs, and the vehicle drives as it does without them."""
    import dataclasses

    from common.scenario import load_scenario
    from gateway.etsi.core import EtsiGateway
    from roadside_agent.main import make_core
    from runtime.bus import VirtualBus
    from vrc import roster
    from vrc import sim as sim_mod

    sc = load_scenario("occluded-pedestrian")
    plain = sim_mod.run_virtual(sc).vehicle("icv-1")
    gw_a = EtsiGateway.for_scenario(sc, send=("cpm",))
    gw_b = EtsiGateway.for_scenario(sc, send=())
    seq: Counter = Counter()
    keys_seen: Counter = Counter()

    class Bridged(VirtualBus):
        def publish(self, key, payload):
            keys_seen[key.rsplit("/", 1)[-1] if "/rsu/" in key else "other"] += 1
            super().publish(key, payload)
            if key.endswith("/cpm"):
                for datagram in gw_a.from_bus(key, payload, 0):
                    for k, m in gw_b.from_udp(datagram, 0):
                        m = dataclasses.replace(m, seq=seq[k], sent_ns=m.stamp_ns)
                        seq[k] += 1
                        keys_seen["objects"] += 1
                        super().publish(k, m.encode())

    rsu = roster.get("rsu")
    monkeypatch.setitem(roster.ROLES, "rsu", dataclasses.replace(
        rsu, make=lambda sc_, aid, t0, seed, **o: make_core(sc_, aid, t0, seed, wire="etsi")))
    monkeypatch.setattr(sim_mod, "VirtualBus", Bridged)
    res = sim_mod.run_virtual(sc)
    v = res.vehicle("icv-1")
    assert keys_seen["cpm"] > 300 and keys_seen["objects"] == keys_seen["cpm"]  # every list came back from a CPM
    assert gw_b.stats["udp:cpm"] == keys_seen["cpm"] and not any(k.startswith("udp_rejected") for k in gw_b.stats)
    cloud = res.runners[roster.unit("cloud", "cloud")]
    assert sum(n for k, n in cloud.received.items() if k.endswith("/objects")) >= keys_seen["objects"] - 2
    assert v["final_mode"] == "cooperative" and [m["mode"] for m in v["mode_timeline"]] == ["cooperative"]
    assert not v["collided"]
    assert abs(v["min_gap_pedestrians_m"]["ped-1"] - plain["min_gap_pedestrians_m"]["ped-1"]) <= 0.2
    assert abs(v["final_xy_m"][1] - plain["final_xy_m"][1]) <= 1.0


def test_asn1c_variant_drops_the_extension_bit_of_cpm_containers():
    """--asn1c: cpmContainers without its extension bit, as asn1c-based stacks encode it; read back
    by the independent decoder compiled from the compat module, and by the gateway in that mode."""
    from gateway.etsi import convert
    from gateway.etsi.core import EtsiGateway

    ol = golden_object_list()
    (plain,) = convert.encode_cpm(ol, 9)
    (compat,) = convert.encode_cpm(ol, 9, variant="cpm-asn1c")
    assert compat != plain and abs(len(compat) - len(plain)) <= 1
    names = ["cpm/ETSI-ITS-CDD.patched.asn", "cpm/CPM-PDU-Descriptions.asn1c-compat.patched.asn",
             "cpm/CPM-OriginatingStationContainers.asn", "cpm/CPM-SensorInformationContainer.asn",
             "cpm/CPM-PerceptionRegionContainer.asn", "cpm/CPM-PerceivedObjectContainer.asn"]
    spec = _compiled("cpm-asn1c", tuple(str(ASN1 / n) for n in names))
    msg = spec.decode("CollectivePerceptionMessage", compat, check_constraints=True)
    assert [c["containerId"] for c in msg["payload"]["cpmContainers"]] == [2, 5]
    poc = spec.decode("PerceivedObjectContainer", msg["payload"]["cpmContainers"][1]["containerData"])
    assert poc["numberOfPerceivedObjects"] == 6
    ((_, back),) = EtsiGateway("x1", {}, variant="cpm-asn1c").from_udp(compat, 0)
    assert_faithful(ol, back)
