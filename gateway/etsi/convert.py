"""Our messages <-> ETSI ITS messages, without I/O: ObjectList <-> CPM, VehicleState <-> CAM.

Two steps each way, so each can be checked on its own: a message becomes the ASN.1 value
(plain dicts, tuples for CHOICEs, as asn1tools takes them), and that value becomes UPER bytes
(:func:`encode_cpm`, :func:`encode_cam`); back, bytes become the value and the value our message.

CPM (TS 103 324 Release 2), from a roadside unit:

* header: protocol version 2, message id 14, the unit's station id;
* management container: ``referenceTime`` = the ObjectList's ``stamp_ns`` (its measurement
  time) as TimestampIts (milliseconds since 2004-01-01 UTC, counting leap seconds);
  ``referencePosition`` = the sensor's position, in units of 0.1 micro-degree, altitude
  unavailable; ``segmentationInfo`` when one ObjectList needs several CPMs;
* an OriginatingRsuContainer (empty) and a PerceivedObjectContainer: per object its id
  (``obj_id`` modulo 2^16: an Identifier2B), ``measurementDeltaTime`` 0, its position in cm
  east (x) and north (y) of the reference position, a polar velocity (speed in cm/s, direction
  = heading), ``angles.zAngle`` = heading, dimensions X (length) and Y (width) in dm, and one
  classification with its confidence in percent.

Angles in a CPM are Cartesian: tenths of a degree counter-clockwise from east (x); our
headings are degrees clockwise from north, so zAngle = 90 - heading. Offsets east and north are
the geodesic's (WGS84, azimuthal equidistant about the reference position: within 1.3 km it
differs from a transverse Mercator frame such as the site's by well under a millimetre), taken
from the *encoded* (rounded) reference position, so a receiver that decodes the same reference
position puts every object back within the 0.5 cm rounding of its coordinates. No projection
is built per reference position: a datagram costs the same wherever it claims to be.

CAM (EN 302 637-2 V1.4.1): stationType passengerCar, the reference position, heading (0.1 deg
from north), speed (cm/s), drive direction, length and width (dm), longitudinal acceleration
(0.1 m/s^2); curvature and yaw rate unavailable. ``generationDeltaTime`` is TimestampIts modulo
65536; a receiver puts it back in time as the latest such instant not after its own clock.

What does not fit the standard's range is clipped to the value the standard reserves for it
(``unavailable``, ``outOfRange``), counted in the ``stats`` counter under ``clipped:<field>``,
and never raises. A datagram that is not a CPM or CAM raises :class:`EtsiError` with a reason.
"""

from __future__ import annotations

import math
import zlib
from collections import Counter

import numpy as np
from pyproj import Geod

from common.messages import OBJECT_CLASSES, DetectedObject, ObjectList, VehicleState
from gateway.etsi import asn1spec

GN_MAX_PAYLOAD = 1398  # bytes: the GeoNetworking payload limit a CPM must fit
PROTOCOL_VERSION = 2
MSG_CAM = 2
MSG_CPM = 14
MAX_SEGMENTS = 8  # MessageSegmentationInfo.totalMsgNo is 1..8
MAX_OBJECTS_PER_CPM = 255  # PerceivedObjects SIZE(0..255, ...)
CPM_CONTAINER_TYPES = {1: "OriginatingVehicleContainer", 2: "OriginatingRsuContainer",
                       3: "SensorInformationContainer", 4: "PerceptionRegionContainer",
                       5: "PerceivedObjectContainer"}
RSU_CONTAINER, OBJECTS_CONTAINER = 2, 5

# TimestampIts: ms since 2004-01-01T00:00:00 UTC with the leap seconds since then counted
ITS_EPOCH_UNIX_MS = 1_072_915_200_000
LEAP_SECONDS_UNIX_S = (1_136_073_600, 1_230_768_000, 1_341_100_800, 1_435_708_800, 1_483_228_800)
TIMESTAMP_ITS_MAX = 4_398_046_511_103

# the standard's reserved values
UNAVAILABLE = {"speed": 16383, "angle": 3601, "dimension": 256, "coordinate_conf": 4096, "speed_conf": 127,
               "angle_conf": 127, "dimension_conf": 32, "confidence": 101, "heading": 3601, "vehicle_length": 1023,
               "vehicle_width": 62, "accel": 161, "accel_conf": 102, "latitude": 900_000_001,
               "longitude": 1_800_000_001}
COORD_MIN, COORD_MAX = -131_072, 131_071  # CartesianCoordinateLarge, cm: the ends mean out of range
SPEED_OUT_OF_RANGE = 16382
DIMENSION_OUT_OF_RANGE = 255

# our classes -> ObjectClass (a CHOICE); back, every ETSI class -> the nearest of ours
CLASS_TO_ETSI = {
    "car": ("vehicleSubClass", 5),  # passengerCar
    "truck": ("vehicleSubClass", 8),  # heavyTruck
    "bus": ("vehicleSubClass", 6),
    "pedestrian": ("vruSubClass", ("pedestrian", "ordinary-pedestrian")),
    "cyclist": ("vruSubClass", ("bicyclistAndLightVruVehicle", "bicyclist")),
    "unknown": ("otherSubClass", 0),
}
_VEHICLE_CLASS = {0: "unknown", 1: "pedestrian", 2: "cyclist", 3: "cyclist", 4: "cyclist", 5: "car", 6: "bus",
                  7: "truck", 8: "truck", 9: "truck", 10: "truck", 11: "bus", 12: "cyclist", 13: "unknown",
                  14: "truck"}
_VRU_CLASS = {"pedestrian": "pedestrian", "bicyclistAndLightVruVehicle": "cyclist", "motorcyclist": "cyclist",
              "animal": "unknown"}
assert set(CLASS_TO_ETSI) == set(OBJECT_CLASSES)


class EtsiError(ValueError):
    """A datagram or value that is not a message we take; ``reason`` is its counter's tag."""

    def __init__(self, text: str, reason: str = "malformed"):
        super().__init__(text)
        self.reason = reason


_GEOD = Geod(ellps="WGS84")


def offsets_m(lat0_deg: float, lon0_deg: float, lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
    """Positions -> metres east and north of (lat0, lon0), along the geodesic."""
    lat = np.atleast_1d(np.asarray(lat_deg, dtype=np.float64))
    lon = np.atleast_1d(np.asarray(lon_deg, dtype=np.float64))
    az, _, d = _GEOD.inv(np.full_like(lon, lon0_deg), np.full_like(lat, lat0_deg), lon, lat)
    az = np.radians(np.asarray(az))
    return np.asarray(d) * np.sin(az), np.asarray(d) * np.cos(az)


def positions_deg(lat0_deg: float, lon0_deg: float, x_m, y_m) -> tuple[np.ndarray, np.ndarray]:
    """Metres east and north of (lat0, lon0) -> (lat, lon) degrees: the inverse of :func:`offsets_m`."""
    x = np.atleast_1d(np.asarray(x_m, dtype=np.float64))
    y = np.atleast_1d(np.asarray(y_m, dtype=np.float64))
    lon, lat, _ = _GEOD.fwd(np.full_like(x, lon0_deg), np.full_like(y, lat0_deg), np.degrees(np.arctan2(x, y)),
                            np.hypot(x, y))
    return np.asarray(lat), np.asarray(lon)


# --------------------------------------------------------------------------- identities
def station_id(role: str, agent_id: str) -> int:
    """The ETSI station id of one of our agents: a stable 32-bit hash of ``role/id``."""
    return zlib.crc32(f"{role}/{agent_id}".encode()) & 0xFFFF_FFFF


def unknown_station_name(station: int) -> str:
    """The id under which a station we do not know is published (a valid key chunk)."""
    return f"etsi-{station}"


# --------------------------------------------------------------------------- time
def _leaps_at_unix_ms(unix_ms: int) -> int:
    """The leap seconds inserted between 2004 and ``unix_ms``, in ms."""
    return 1000 * sum(1 for t in LEAP_SECONDS_UNIX_S if unix_ms >= t * 1000)


def its_ms_from_ns(unix_ns: int) -> int:
    """UTC ns -> TimestampIts (ms, rounded); may fall outside the type's range (the caller clips)."""
    unix_ms = (unix_ns + 500_000) // 1_000_000
    return unix_ms - ITS_EPOCH_UNIX_MS + _leaps_at_unix_ms(unix_ms)


def ns_from_its_ms(its_ms: int) -> int:
    """TimestampIts -> UTC ns (the inverse of :func:`its_ms_from_ns` to the ms)."""
    unix_ms = its_ms + ITS_EPOCH_UNIX_MS
    for _ in range(2):  # the leap count depends on the answer: settle it
        unix_ms = its_ms + ITS_EPOCH_UNIX_MS - _leaps_at_unix_ms(unix_ms)
    return unix_ms * 1_000_000


def _clip(value: int, lo: int, hi: int, field: str, stats: Counter, above=None, below=None) -> int:
    """``value`` in [lo, hi]; outside, ``above``/``below`` (default the bound), counted."""
    if value > hi:
        stats[f"clipped:{field}"] += 1
        return hi if above is None else above
    if value < lo:
        stats[f"clipped:{field}"] += 1
        return lo if below is None else below
    return value


def _deg_to_e7(deg: float, lim: int, field: str, stats: Counter) -> int:
    if not math.isfinite(deg):
        stats[f"clipped:{field}"] += 1
        return UNAVAILABLE[field]
    return _clip(round(deg * 1e7), -lim, lim, field, stats, above=UNAVAILABLE[field], below=UNAVAILABLE[field])


def _cartesian_angle(heading_deg: float) -> int:
    """Heading (deg clockwise from north) -> CartesianAngleValue (0.1 deg CCW from east, 0..3599)."""
    return round(((90.0 - heading_deg) % 360.0) * 10) % 3600


def _heading_from_cartesian(value: int) -> float:
    h = (90.0 - value / 10.0) % 360.0
    return 0.0 if h >= 360.0 else round(h, 1)


# --------------------------------------------------------------------------- CPM
def _perceived_object(o: DetectedObject, x: float, y: float, stats: Counter) -> dict:
    x_cm = _clip(round(float(x) * 100), COORD_MIN, COORD_MAX, "position", stats) if math.isfinite(x) else COORD_MAX
    y_cm = _clip(round(float(y) * 100), COORD_MIN, COORD_MAX, "position", stats) if math.isfinite(y) else COORD_MAX
    speed = _clip(round(o.speed_mps * 100), 0, SPEED_OUT_OF_RANGE - 1, "speed", stats,
                  above=UNAVAILABLE["speed"])
    angle = _cartesian_angle(o.heading_deg)
    obj = {
        "objectId": o.obj_id & 0xFFFF,
        "measurementDeltaTime": 0,
        "position": {"xCoordinate": {"value": x_cm, "confidence": UNAVAILABLE["coordinate_conf"]},
                     "yCoordinate": {"value": y_cm, "confidence": UNAVAILABLE["coordinate_conf"]}},
        "velocity": ("polarVelocity", {
            "velocityMagnitude": {"speedValue": speed, "speedConfidence": UNAVAILABLE["speed_conf"]},
            "velocityDirection": {"value": angle, "confidence": UNAVAILABLE["angle_conf"]}}),
        "angles": {"zAngle": {"value": angle, "confidence": UNAVAILABLE["angle_conf"]}},
        "objectDimensionX": _dimension(o.length_m, "length", stats),
        "objectDimensionY": _dimension(o.width_m, "width", stats),
        "classification": [{"objectClass": CLASS_TO_ETSI.get(o.cls, CLASS_TO_ETSI["unknown"]),
                            "confidence": _clip(round(o.confidence * 100), 1, 100, "confidence", stats)}],
    }
    return obj


def _dimension(metres: float, field: str, stats: Counter) -> dict:
    dm = round(metres * 10)
    if dm < 1:  # no size known (0): the standard's unavailable
        value = UNAVAILABLE["dimension"]
        stats[f"clipped:{field}"] += 1
    else:
        value = _clip(dm, 1, DIMENSION_OUT_OF_RANGE - 1, field, stats, above=DIMENSION_OUT_OF_RANGE)
    return {"value": value, "confidence": UNAVAILABLE["dimension_conf"]}


def reference_position(lat_deg: float, lon_deg: float, stats: Counter) -> dict:
    """A ReferencePosition (the same shape in both dictionaries): 0.1 micro-degree, the rest unavailable."""
    lat = _deg_to_e7(lat_deg, 900_000_000, "latitude", stats)
    lon = _deg_to_e7(lon_deg, 1_800_000_000, "longitude", stats)
    conf = {"semiMajorConfidence": 4095, "semiMinorConfidence": 4095, "semiMajorOrientation": 3601}
    return {"latitude": lat, "longitude": lon, "positionConfidenceEllipse": conf,
            "altitude": {"altitudeValue": 800001, "altitudeConfidence": "unavailable"}}


def _origin(ref: dict) -> tuple[float, float] | None:
    """(lat, lon) degrees of an encoded reference position (None: it is unavailable)."""
    lat, lon = ref["latitude"], ref["longitude"]
    if abs(lat) > 900_000_000 or abs(lon) > 1_800_000_000:
        return None
    return lat / 1e7, lon / 1e7


_SIZES: dict[tuple[str, str], int] = {}


def cpm_values(ol: ObjectList, station: int, stats: Counter | None = None, *,
               max_bytes: int = GN_MAX_PAYLOAD, variant: str = "cpm") -> list[dict]:
    """One ObjectList -> the CPM values (dicts) that carry it: one, or several segments when one
    would exceed ``max_bytes``; objects beyond what eight segments hold are dropped (counted
    ``dropped:objects``, ``segmented`` counts the ObjectLists that needed segments)."""
    stats = Counter() if stats is None else stats
    ref = reference_position(ol.sensor_lat_deg, ol.sensor_lon_deg, stats)
    origin = _origin(ref)
    its = _clip(its_ms_from_ns(ol.stamp_ns), 0, TIMESTAMP_ITS_MAX, "time", stats)
    objs = []
    if origin is None:  # no place to put objects relative to: the objects cannot be said
        stats["dropped:objects"] += len(ol.objects)
    elif ol.objects:
        xs, ys = offsets_m(*origin, [o.lat_deg for o in ol.objects], [o.lon_deg for o in ol.objects])
        objs = [_perceived_object(o, x, y, stats) for o, x, y in zip(ol.objects, xs.tolist(), ys.tolist())]
    spec = asn1spec.spec(variant)
    header = {"protocolVersion": PROTOCOL_VERSION, "messageId": MSG_CPM, "stationId": station & 0xFFFF_FFFF}

    def message(chunk: list[dict], seg: tuple[int, int] | None) -> dict:
        mc = {"referenceTime": its, "referencePosition": ref}
        if seg is not None:
            mc["segmentationInfo"] = {"totalMsgNo": seg[0], "thisMsgNo": seg[1]}
        poc = {"numberOfPerceivedObjects": len(chunk), "perceivedObjects": chunk}
        return {"header": header, "payload": {"managementContainer": mc, "cpmContainers": [
            {"containerId": RSU_CONTAINER, "containerData": {}},
            {"containerId": OBJECTS_CONTAINER, "containerData": poc}]}}

    # the bytes one object adds: its own encoding, padded to whole octets (a little more than it takes).
    # Every field we fill has a fixed width in UPER, so that depends on the object's class alone.
    sizes = []
    for o in objs:
        key = (variant, repr(o["classification"][0]["objectClass"]))
        if key not in _SIZES:
            _SIZES[key] = len(spec.encode("PerceivedObject", o, check_constraints=True))
        sizes.append(_SIZES[key])
    if (variant, "base") not in _SIZES:  # the message around them (also of fixed width)
        _SIZES[(variant, "base")] = len(encode_cpm_value(message([], (8, 8)), variant))
    base = _SIZES[(variant, "base")] + 4  # length determinants may grow by a byte each
    chunks: list[list[dict]] = [[]]
    used = base
    for o, n in zip(objs, sizes):
        if chunks[-1] and (used + n > max_bytes or len(chunks[-1]) >= MAX_OBJECTS_PER_CPM):
            chunks.append([])
            used = base
        chunks[-1].append(o)
        used += n
    if len(chunks) > MAX_SEGMENTS:
        stats["dropped:objects"] += sum(len(c) for c in chunks[MAX_SEGMENTS:])
        chunks = chunks[:MAX_SEGMENTS]
    if len(chunks) > 1:
        stats["segmented"] += 1
        stats["segments"] += len(chunks)
        return [message(c, (len(chunks), i + 1)) for i, c in enumerate(chunks)]
    return [message(chunks[0], None)]


def encode_cpm_value(value: dict, variant: str = "cpm") -> bytes:
    """A CPM value (containers holding their values) -> UPER bytes. The open type of each
    container is encoded first, as its containerId says."""
    spec = asn1spec.spec(variant)
    payload = value["payload"]
    wrapped = [{"containerId": c["containerId"],
                "containerData": spec.encode(CPM_CONTAINER_TYPES[c["containerId"]], c["containerData"],
                                             check_constraints=True)}
               for c in payload["cpmContainers"]]
    msg = {"header": value["header"], "payload": {**payload, "cpmContainers": wrapped}}
    return spec.encode("CollectivePerceptionMessage", msg, check_constraints=True)


def encode_cpm(ol: ObjectList, station: int, stats: Counter | None = None, **kw) -> list[bytes]:
    """One ObjectList -> its CPM datagrams (each within the size limit)."""
    variant = kw.get("variant", "cpm")
    return [encode_cpm_value(v, variant) for v in cpm_values(ol, station, stats, **kw)]


def decode_cpm_value(data: bytes, variant: str = "cpm") -> dict:
    """UPER bytes -> the CPM value with each container decoded; EtsiError if they are not a CPM."""
    spec = asn1spec.spec(variant)
    try:
        msg = spec.decode("CollectivePerceptionMessage", bytes(data), check_constraints=True)
        containers = []
        for c in msg["payload"]["cpmContainers"]:
            kind = CPM_CONTAINER_TYPES.get(c["containerId"])
            if kind is None:
                raise EtsiError(f"CPM container id {c['containerId']} is not defined", reason="malformed")
            containers.append({"containerId": c["containerId"],
                               "containerData": spec.decode(kind, c["containerData"], check_constraints=True)})
    except EtsiError:
        raise
    except Exception as exc:  # asn1tools raises several types on bytes that are not a CPM
        raise EtsiError(f"not a CPM: {type(exc).__name__}", reason="malformed") from exc
    msg["payload"]["cpmContainers"] = containers
    h = msg["header"]
    if h["protocolVersion"] != PROTOCOL_VERSION or h["messageId"] != MSG_CPM:
        raise EtsiError(f"CPM header says protocol {h['protocolVersion']}, message {h['messageId']}",
                        reason="not_cpm")
    return msg


def _etsi_class(classification: list[dict]) -> tuple[str, float]:
    if not classification:
        return "unknown", 1.0
    best = max(classification, key=lambda c: c["confidence"] if c["confidence"] <= 100 else 0)
    kind, sub = best["objectClass"]
    conf = best["confidence"] / 100.0 if best["confidence"] <= 100 else 1.0
    if kind == "vehicleSubClass":
        return _VEHICLE_CLASS.get(sub, "unknown"), conf
    if kind == "vruSubClass":
        return _VRU_CLASS.get(sub[0], "unknown"), conf
    if kind == "groupSubClass":
        return "pedestrian", conf  # a cluster of vulnerable road users
    return "unknown", conf


def cpm_to_objects(value: dict, stats: Counter | None = None) -> tuple[ObjectList, int, tuple[int, int] | None]:
    """A decoded CPM value -> (ObjectList, station id, (total, this) segment numbers or None).
    An object whose position the CPM says is out of range is left out (``dropped:out_of_range``)."""
    stats = Counter() if stats is None else stats
    mc = value["payload"]["managementContainer"]
    ref = mc["referencePosition"]
    origin = _origin(ref)
    objs: list[DetectedObject] = []
    containers = {c["containerId"]: c["containerData"] for c in value["payload"]["cpmContainers"]}
    perceived = containers.get(OBJECTS_CONTAINER, {}).get("perceivedObjects", [])
    if perceived and origin is None:
        stats["dropped:no_reference"] += len(perceived)
        perceived = []
    xs, ys, kept = [], [], []
    for p in perceived:
        x = p["position"]["xCoordinate"]["value"]
        y = p["position"]["yCoordinate"]["value"]
        if "objectId" not in p or x in (COORD_MIN, COORD_MAX) or y in (COORD_MIN, COORD_MAX):
            stats["dropped:out_of_range"] += 1
            continue
        xs.append(x / 100.0)
        ys.append(y / 100.0)
        kept.append(p)
    if kept:
        lats, lons = positions_deg(*origin, xs, ys)
        for p, lat, lon in zip(kept, lats.tolist(), lons.tolist()):
            objs.append(_detected(p, lat, lon, stats))
    seg = mc.get("segmentationInfo")
    segment = None if seg is None else (seg["totalMsgNo"], seg["thisMsgNo"])
    lat0 = ref["latitude"] / 1e7 if abs(ref["latitude"]) <= 900_000_000 else 0.0
    lon0 = ref["longitude"] / 1e7 if abs(ref["longitude"]) <= 1_800_000_000 else 0.0
    ol = ObjectList(objects=objs, sensor_lat_deg=lat0, sensor_lon_deg=lon0, range_m=0.0,
                    stamp_ns=max(0, ns_from_its_ms(mc["referenceTime"])))
    return ol, value["header"]["stationId"], segment


def _detected(p: dict, lat: float, lon: float, stats: Counter) -> DetectedObject:
    heading, speed = 0.0, 0.0
    vel = p.get("velocity")
    if vel is not None and vel[0] == "polarVelocity":
        sv = vel[1]["velocityMagnitude"]["speedValue"]
        if sv < SPEED_OUT_OF_RANGE:
            speed = sv / 100.0
        else:
            stats["unavailable:speed"] += 1
        if vel[1]["velocityDirection"]["value"] < 3600:
            heading = _heading_from_cartesian(vel[1]["velocityDirection"]["value"])
    elif vel is not None:  # cartesian: cm/s east and north
        vx, vy = vel[1]["xVelocity"]["value"], vel[1]["yVelocity"]["value"]
        if abs(vx) < 16383 and abs(vy) < 16383:
            speed = math.hypot(vx, vy) / 100.0
            heading = (math.degrees(math.atan2(vx, vy)) % 360.0) if speed > 0 else 0.0
    angles = p.get("angles")
    if angles is not None and angles["zAngle"]["value"] < 3600:  # the box's own orientation wins
        heading = _heading_from_cartesian(angles["zAngle"]["value"])
    cls, conf = _etsi_class(p.get("classification", []))
    return DetectedObject(obj_id=p["objectId"], cls=cls, lat_deg=lat, lon_deg=lon, heading_deg=heading,
                          speed_mps=min(speed, 100.0), length_m=_dimension_back(p.get("objectDimensionX")),
                          width_m=min(_dimension_back(p.get("objectDimensionY")), 10.0),
                          confidence=min(max(conf, 0.0), 1.0))


def _dimension_back(d: dict | None) -> float:
    if d is None or d["value"] == UNAVAILABLE["dimension"]:
        return 0.0
    return d["value"] / 10.0


# --------------------------------------------------------------------------- CAM
def cam_value(st: VehicleState, station: int, stats: Counter | None = None) -> dict:
    """A VehicleState -> the CAM value (a passenger car's basic and high-frequency containers)."""
    stats = Counter() if stats is None else stats
    its = _clip(its_ms_from_ns(st.stamp_ns), 0, TIMESTAMP_ITS_MAX, "time", stats)
    heading = round(st.heading_deg * 10) % 3600
    speed = _clip(round(st.speed_mps * 100), 0, 16382, "speed", stats, above=UNAVAILABLE["speed"])
    # 1022 and 61 mean out of range, 1023 and 62 unavailable
    length = _clip(round(st.length_m * 10), 1, 1021, "length", stats, above=1022, below=UNAVAILABLE["vehicle_length"])
    width = _clip(round(st.width_m * 10), 1, 60, "width", stats, above=61, below=UNAVAILABLE["vehicle_width"])
    accel = _clip(round(st.accel_mps2 * 10), -160, 160, "accel", stats, above=160, below=-160)
    hf = {"heading": {"headingValue": heading, "headingConfidence": 127},
          "speed": {"speedValue": speed, "speedConfidence": 127},
          "driveDirection": "forward",
          "vehicleLength": {"vehicleLengthValue": length, "vehicleLengthConfidenceIndication": "unavailable"},
          "vehicleWidth": width,
          "longitudinalAcceleration": {"longitudinalAccelerationValue": accel,
                                       "longitudinalAccelerationConfidence": UNAVAILABLE["accel_conf"]},
          "curvature": {"curvatureValue": 1023, "curvatureConfidence": "unavailable"},
          "curvatureCalculationMode": "unavailable",
          "yawRate": {"yawRateValue": 32767, "yawRateConfidence": "unavailable"}}
    return {"header": {"protocolVersion": PROTOCOL_VERSION, "messageID": MSG_CAM, "stationID": station & 0xFFFF_FFFF},
            "cam": {"generationDeltaTime": its % 65536, "camParameters": {
                "basicContainer": {"stationType": 5,
                                   "referencePosition": reference_position(st.lat_deg, st.lon_deg, stats)},
                "highFrequencyContainer": ("basicVehicleContainerHighFrequency", hf)}}}


def encode_cam(st: VehicleState, station: int, stats: Counter | None = None) -> bytes:
    return asn1spec.spec("cam").encode("CAM", cam_value(st, station, stats), check_constraints=True)


def decode_cam_value(data: bytes) -> dict:
    try:
        msg = asn1spec.spec("cam").decode("CAM", bytes(data), check_constraints=True)
    except Exception as exc:
        raise EtsiError(f"not a CAM: {type(exc).__name__}", reason="malformed") from exc
    h = msg["header"]
    if h["protocolVersion"] != PROTOCOL_VERSION or h["messageID"] != MSG_CAM:
        raise EtsiError(f"CAM header says protocol {h['protocolVersion']}, message {h['messageID']}",
                        reason="not_cam")
    return msg


def cam_to_state(value: dict, now_ns: int, stats: Counter | None = None) -> tuple[VehicleState, int]:
    """A decoded CAM value -> (VehicleState, station id). The state's time is the latest instant
    not after ``now_ns`` whose TimestampIts modulo 65536 is the CAM's generationDeltaTime."""
    stats = Counter() if stats is None else stats
    params = value["cam"]["camParameters"]
    ref = params["basicContainer"]["referencePosition"]
    if abs(ref["latitude"]) > 900_000_000 or abs(ref["longitude"]) > 1_800_000_000:
        raise EtsiError("CAM reference position unavailable", reason="no_position")
    kind, hf = params["highFrequencyContainer"]
    if kind != "basicVehicleContainerHighFrequency":
        raise EtsiError(f"CAM of a {kind}, not of a vehicle", reason="not_vehicle")
    now_its = max(0, its_ms_from_ns(now_ns))
    gdt = value["cam"]["generationDeltaTime"]
    its = now_its - ((now_its - gdt) % 65536)
    hv = hf["heading"]["headingValue"]
    sv = hf["speed"]["speedValue"]
    lv = hf["vehicleLength"]["vehicleLengthValue"]
    wv = hf["vehicleWidth"]
    av = hf["longitudinalAcceleration"]["longitudinalAccelerationValue"]
    for name, unavailable in (("heading", hv == 3601), ("speed", sv >= 16382), ("accel", av == 161)):
        if unavailable:
            stats[f"unavailable:{name}"] += 1
    st = VehicleState(
        lat_deg=ref["latitude"] / 1e7, lon_deg=ref["longitude"] / 1e7,
        heading_deg=(hv % 3600) / 10.0 if hv <= 3600 else 0.0,
        speed_mps=min(sv / 100.0, 100.0) if sv < 16382 else 0.0,
        accel_mps2=av / 10.0 if av != 161 else 0.0,
        length_m=min(lv / 10.0, 50.0) if lv < 1023 else 4.5,
        width_m=wv / 10.0 if wv < 62 else 1.8,  # out of range (61): at least 6.1 m
        stamp_ns=max(0, ns_from_its_ms(its)),
    )
    return st, value["header"]["stationID"]


def message_id(data: bytes) -> int | None:
    """The message id of an ITS PDU's header (its second octet), or None for a datagram too short."""
    return data[1] if len(data) >= 6 else None
