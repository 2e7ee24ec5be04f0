"""Message schemas and the msgpack codec.

Every message is a frozen dataclass. On the wire it is a msgpack map holding the
header (``schema``, ``v``, ``source``, ``seq``, ``stamp_ns``, ``sent_ns``) and the
message's own fields. :func:`decode` validates everything it reads and raises a
:class:`~common.errors.DecodeError` subclass with a reason tag; it never lets a
library exception or a half-built message through.

Units are in the field names: ``*_deg`` degrees, ``*_m`` metres, ``*_mps`` m/s,
``*_ns`` UTC nanoseconds. Positions on the wire are WGS84; headings are degrees
clockwise from north. Packed arrays (``bytes``) are little-endian float32/uint8.

Encoding and decoding go through the compiled codec (:mod:`common.fastwire`, msgspec)
where it takes the message: the same bytes out, and only payloads this module's checked
decoder accepts taken in; everything else (every defect, with its reason tag) is decided
here.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, ClassVar

import msgpack
import numpy as np

from common import fastwire
from common.config import MAX_KEY_LEN, SCALAR_KINDS, build, fail, field_specs, show, spec_field
from common.config import Spec as Spec  # the field spec, declared here with f()
from common.errors import FieldError, MalformedError, SchemaError

MAX_PAYLOAD_BYTES = 4 * 1024 * 1024
MAX_OBJECTS = 2000
MAX_ANCHORS = 2_000_000
MAX_PATH_POINTS = 10_000
MAX_STR = MAX_KEY_LEN  # 256
INT64_MAX = 2**63 - 1

OBJECT_CLASSES = ("car", "truck", "bus", "pedestrian", "cyclist", "unknown")
MANEUVERS = ("left", "straight", "right")
APPROACHES = ("N", "E", "S", "W")
MODES = ("cooperative", "degraded", "minimal_risk", "onboard")  # onboard: a vehicle that uses no cloud data by design
ROLES = ("rsu", "cloud", "veh", "recorder", "router", "launcher", "referee", "foxglove", "gateway", "world")


# --------------------------------------------------------------------------- specs
# Each field declares its Spec (common.config) with f(): decode checks every field
# against it with common.config's one validator, which names the field's path.
f = spec_field
_fields = field_specs  # (name, spec, required, default) of each field of a message class


class Message:
    """Mixin of every top-level message: header fields and the codec hooks."""

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1
    ITEMS: ClassVar[str | None] = None  # its list field that decode's ``max_items`` (a receiver's limit) bounds

    def encode(self) -> bytes:
        fast = fastwire.encode(self)  # encode(self), a call fewer
        return fast if fast is not None else _encode_plain(self)


# --------------------------------------------------------------------------- schemas
@fastwire.item_struct  # a frozen msgspec Struct of these fields (a receiver gets 200 a message)
@dataclass(frozen=True, kw_only=True)
class DetectedObject:
    """One object as a sensor reports it."""

    obj_id: int = f("int", lo=0, hi=INT64_MAX)
    cls: str = f("enum", choices=OBJECT_CLASSES)
    lat_deg: float = f("float", lo=-90.0, hi=90.0)
    lon_deg: float = f("float", lo=-180.0, hi=180.0)
    heading_deg: float = f("float", lo=0.0, hi=360.0)
    speed_mps: float = f("float", lo=0.0, hi=100.0)
    length_m: float = f("float", lo=0.0, hi=50.0)
    width_m: float = f("float", lo=0.0, hi=10.0)
    confidence: float = f("float", 1.0, lo=0.0, hi=1.0)


_HEADER = dict(
    source=lambda: f("str", "", max_len=MAX_STR),
    seq=lambda: f("int", 0, lo=0, hi=INT64_MAX),
    stamp_ns=lambda: f("int", 0, lo=0, hi=INT64_MAX),
    sent_ns=lambda: f("int", 0, lo=0, hi=INT64_MAX),
)


@dataclass(frozen=True, kw_only=True)
class ObjectList(Message):
    """Detections of one roadside unit at one measurement time (``stamp_ns``)."""

    SCHEMA: ClassVar[str] = "ObjectList"
    ITEMS: ClassVar[str] = "objects"
    objects: list = f("list", [], item=DetectedObject, max_len=MAX_OBJECTS)
    sensor_lat_deg: float = f("float", 0.0, lo=-90.0, hi=90.0)
    sensor_lon_deg: float = f("float", 0.0, lo=-180.0, hi=180.0)
    range_m: float = f("float", 0.0, lo=0.0, hi=10_000.0)
    source: str = _HEADER["source"]()
    seq: int = _HEADER["seq"]()
    stamp_ns: int = _HEADER["stamp_ns"]()
    sent_ns: int = _HEADER["sent_ns"]()


@dataclass(frozen=True, kw_only=True)
class VehicleState(Message):
    """An ICV's own pose, motion and mode at ``stamp_ns``."""

    SCHEMA: ClassVar[str] = "VehicleState"
    lat_deg: float = f("float", lo=-90.0, hi=90.0)
    lon_deg: float = f("float", lo=-180.0, hi=180.0)
    heading_deg: float = f("float", lo=0.0, hi=360.0)
    speed_mps: float = f("float", lo=0.0, hi=100.0)
    accel_mps2: float = f("float", 0.0, lo=-20.0, hi=20.0)
    length_m: float = f("float", 4.5, lo=0.0, hi=50.0)
    width_m: float = f("float", 1.8, lo=0.0, hi=10.0)
    mode: str = f("enum", "cooperative", choices=MODES)
    source: str = _HEADER["source"]()
    seq: int = _HEADER["seq"]()
    stamp_ns: int = _HEADER["stamp_ns"]()
    sent_ns: int = _HEADER["sent_ns"]()


@dataclass(frozen=True, kw_only=True)
class Intention(Message):
    """What an ICV means to do: the approach it comes from and its maneuver (at the site
    of the key it is sent on). On a corridor it also names the ``site`` it is in and the
    ``next_site`` it is about to enter ("" for none: a single site, or the last one): it
    sends it to both, and the next site's cloud plans for it before it arrives."""

    SCHEMA: ClassVar[str] = "Intention"
    approach: str = f("enum", choices=APPROACHES)
    maneuver: str = f("enum", choices=MANEUVERS)
    cruise_speed_mps: float = f("float", 8.0, lo=0.0, hi=60.0)
    site: str = f("str", "", max_len=64)
    next_site: str = f("str", "", max_len=64)
    source: str = _HEADER["source"]()
    seq: int = _HEADER["seq"]()
    stamp_ns: int = _HEADER["stamp_ns"]()
    sent_ns: int = _HEADER["sent_ns"]()


@dataclass(frozen=True, kw_only=True)
class RiskMap(Message):
    """One RiskOcc frame: one uint8 per anchor (risk * 255) of layout ``layout_id``.

    ``eta`` holds, per anchor, the smallest ETA that reached it in 0.1 s units
    (255 = none), so a receiver knows when each risk materialises.
    ``coverage_missing`` names the roadside units of the site whose detections this
    frame lacks (silent, gone, or stale): what they cover is not in the map.
    """

    SCHEMA: ClassVar[str] = "RiskMap"
    layout_id: str = f("str", max_len=64)
    horizon_s: float = f("float", 3.0, lo=0.0, hi=60.0)
    input_stamps: dict = f("map_int", {}, max_len=4096)
    risk: bytes = f("bytes", max_len=MAX_ANCHORS)
    eta: bytes = f("bytes", b"", max_len=MAX_ANCHORS)
    coverage_missing: list = f("list_str", [], max_len=1024)
    input_recv_ns: dict = f("map_int", {}, max_len=4096)
    cycle_start_ns: int = f("int", 0, lo=0, hi=INT64_MAX)
    source: str = _HEADER["source"]()
    seq: int = _HEADER["seq"]()
    stamp_ns: int = _HEADER["stamp_ns"]()
    sent_ns: int = _HEADER["sent_ns"]()

    def risk_array(self) -> np.ndarray:
        """(N,) float64 in [0, 1], one value per anchor."""
        return np.frombuffer(self.risk, dtype=np.uint8).astype(np.float64) / 255.0


@dataclass(frozen=True, kw_only=True)
class PlannedPath(Message):
    """A path for one ICV in the site's local frame (east/north metres).

    ``points`` is packed float32 (P, 2); ``speed_limit_mps`` packed float32 (P,).
    When ``reaches_destination`` is false the last point is a stop point: the
    vehicle's front must not pass it. ``input_stamps`` / ``input_recv_ns`` (source ->
    ns) say which inputs it used and when the cloud received them, ``cycle_start_ns``
    when the cloud's cycle began: together, the end-to-end timing.
    """

    SCHEMA: ClassVar[str] = "PlannedPath"
    vehicle_id: str = f("str", max_len=MAX_STR)
    route_id: str = f("str", "", max_len=MAX_STR)
    layout_id: str = f("str", "", max_len=64)
    points: bytes = f("bytes", max_len=MAX_PATH_POINTS * 8, multiple_of=8, f32=True)
    speed_limit_mps: bytes = f("bytes", max_len=MAX_PATH_POINTS * 4, multiple_of=4, f32=True)
    valid_until_ns: int = f("int", 0, lo=0, hi=INT64_MAX)
    reaches_destination: bool = f("bool", True)
    input_stamps: dict = f("map_int", {}, max_len=4096)
    input_recv_ns: dict = f("map_int", {}, max_len=4096)
    cycle_start_ns: int = f("int", 0, lo=0, hi=INT64_MAX)
    source: str = _HEADER["source"]()
    seq: int = _HEADER["seq"]()
    stamp_ns: int = _HEADER["stamp_ns"]()
    sent_ns: int = _HEADER["sent_ns"]()

    def points_array(self) -> np.ndarray:
        """(P, 2) float64 [m], site frame."""
        return np.frombuffer(self.points, dtype="<f4").reshape(-1, 2).astype(np.float64)

    def speed_array(self) -> np.ndarray:
        """(P,) float64 [m/s]."""
        return np.frombuffer(self.speed_limit_mps, dtype="<f4").astype(np.float64)


@dataclass(frozen=True, kw_only=True)
class RouteInfo:
    """A route's lattice: ``nodes`` is packed int32 (rows, cols) of anchor ids (-1 = none),
    ``preset`` packed uint8 (rows, cols), 1 where traffic rules allow the node."""

    route_id: str = f("str", max_len=MAX_STR)
    rows: int = f("int", lo=0, hi=100_000)
    cols: int = f("int", lo=0, hi=1000)
    nodes: bytes = f("bytes", max_len=MAX_ANCHORS * 4, multiple_of=4)
    preset: bytes = f("bytes", max_len=MAX_ANCHORS)


@dataclass(frozen=True, kw_only=True)
class StaticInfo:
    """A static factor: ``points`` packed float32 (K, 2) in the site frame."""

    type: str = f("str", max_len=64)
    points: bytes = f("bytes", max_len=MAX_ANCHORS * 8, multiple_of=8, f32=True)


@dataclass(frozen=True, kw_only=True)
class SiteMap(Message):
    """Answer of the map queryable: geo origin, anchor layout, routes, static factors."""

    SCHEMA: ClassVar[str] = "SiteMap"
    site: str = f("str", max_len=MAX_STR)
    origin_lat_deg: float = f("float", lo=-90.0, hi=90.0)
    origin_lon_deg: float = f("float", lo=-180.0, hi=180.0)
    resolution_m: float = f("float", lo=0.01, hi=100.0)
    layout_id: str = f("str", max_len=64)
    anchors: bytes = f("bytes", max_len=MAX_ANCHORS * 8, multiple_of=8, f32=True)
    routes: list = f("list", [], item=RouteInfo, max_len=1000)
    static: list = f("list", [], item=StaticInfo, max_len=10_000)
    params: dict = f("map_float", {}, max_len=64)
    source: str = _HEADER["source"]()
    seq: int = _HEADER["seq"]()
    stamp_ns: int = _HEADER["stamp_ns"]()
    sent_ns: int = _HEADER["sent_ns"]()

    def anchors_array(self) -> np.ndarray:
        return np.frombuffer(self.anchors, dtype="<f4").reshape(-1, 2).astype(np.float64)


@dataclass(frozen=True, kw_only=True)
class Health(Message):
    """An agent's counters, ages [s] and timings [ms], published about once a second.

    ``stage_ms``: the time per stage of the core's tick over the last second [ms],
    ``<stage>:p50`` and ``<stage>:p99`` per stage the core times (optional: empty from an
    agent that times none, and from older agents, whose Health lacks the key)."""

    SCHEMA: ClassVar[str] = "Health"
    role: str = f("enum", choices=ROLES)
    counters: dict = f("map_int", {}, max_len=4096)
    values: dict = f("map_float", {}, max_len=4096)
    stage_ms: dict = f("map_float", {}, max_len=256)
    source: str = _HEADER["source"]()
    seq: int = _HEADER["seq"]()
    stamp_ns: int = _HEADER["stamp_ns"]()
    sent_ns: int = _HEADER["sent_ns"]()


MAX_PDU_BYTES = 1398  # the GeoNetworking payload limit an ETSI ITS message must fit


@dataclass(frozen=True, kw_only=True)
class EtsiPdu(Message):
    """One ETSI ITS message as it goes on the air: its UPER bytes (a roadside unit on
    ``--wire etsi`` sends its detections as CPMs so, for a gateway to put on UDP)."""

    SCHEMA: ClassVar[str] = "EtsiPdu"
    pdu: bytes = f("bytes", max_len=MAX_PDU_BYTES)
    source: str = _HEADER["source"]()
    seq: int = _HEADER["seq"]()
    stamp_ns: int = _HEADER["stamp_ns"]()
    sent_ns: int = _HEADER["sent_ns"]()


SIGNAL_STATES = ("red", "yellow", "green", "unknown")


@dataclass(frozen=True, kw_only=True)
class SignalInfo:
    """One traffic signal: its ``state`` and the stop line of the lanes it controls
    (``stop_line`` packed float32 (K, 2) in the site frame, K >= 2); ``remain_s`` how
    long the state lasts on (-1: not known)."""

    id: str = f("str", max_len=MAX_STR)
    state: str = f("enum", choices=SIGNAL_STATES)
    stop_line: bytes = f("bytes", max_len=1024 * 8, multiple_of=8, f32=True)
    remain_s: float = f("float", -1.0, lo=-1.0, hi=86400.0)

    def stop_line_array(self) -> np.ndarray:
        return np.frombuffer(self.stop_line, dtype="<f4").reshape(-1, 2).astype(np.float64)


@dataclass(frozen=True, kw_only=True)
class TruthActor:
    """One actor of the world's ground truth, in the site's local frame (a simulation's own
    knowledge: no sensor reports this)."""

    id: str = f("str", max_len=MAX_STR)
    cls: str = f("enum", choices=OBJECT_CLASSES)
    x_m: float = f("float", lo=-100_000.0, hi=100_000.0)
    y_m: float = f("float", lo=-100_000.0, hi=100_000.0)
    yaw_rad: float = f("float", lo=-7.0, hi=7.0)  # counter-clockwise from the site's x axis (east)
    speed_mps: float = f("float", lo=0.0, hi=100.0)
    length_m: float = f("float", lo=0.0, hi=50.0)
    width_m: float = f("float", lo=0.0, hi=10.0)


@dataclass(frozen=True, kw_only=True)
class WorldTruth(Message):
    """The world agent's ground truth at ``stamp_ns``: every actor of its simulation but the
    ICVs (whose truth is their own VehicleState), and the state of every traffic light of its
    simulation (``signals``: the signal controller's own word, which a roadside unit relays to
    the cloud as SignalState). Simulation only: no field system has it."""

    SCHEMA: ClassVar[str] = "WorldTruth"
    ITEMS: ClassVar[str] = "actors"
    actors: list = f("list", [], item=TruthActor, max_len=MAX_OBJECTS)
    signals: list = f("list", [], item=SignalInfo, max_len=256)  # its traffic lights (a roadside unit relays them)
    source: str = _HEADER["source"]()
    seq: int = _HEADER["seq"]()
    stamp_ns: int = _HEADER["stamp_ns"]()
    sent_ns: int = _HEADER["sent_ns"]()


@dataclass(frozen=True, kw_only=True)
class SignalState(Message):
    """The states of the signals a roadside unit serves at ``stamp_ns`` (sent with every
    sample, so a lost one is made good by the next): the cloud makes a red one's stop line
    a static factor and drops it again when it is not red."""

    SCHEMA: ClassVar[str] = "SignalState"
    ITEMS: ClassVar[str] = "signals"
    signals: list = f("list", [], item=SignalInfo, max_len=256)
    source: str = _HEADER["source"]()
    seq: int = _HEADER["seq"]()
    stamp_ns: int = _HEADER["stamp_ns"]()
    sent_ns: int = _HEADER["sent_ns"]()


SCHEMAS: dict[str, type] = {
    c.SCHEMA: c for c in (ObjectList, VehicleState, Intention, RiskMap, PlannedPath, SiteMap, Health, EtsiPdu,
                          WorldTruth, SignalState)
}


# --------------------------------------------------------------------------- codec
def _to_wire(obj: Any) -> dict:
    """A message (or list item) as a plain dict; nested items recursively."""
    out = {}
    for name, spec, _, _ in _fields(type(obj)):
        value = getattr(obj, name)
        out[name] = [_to_wire(v) for v in value] if spec.kind == "list" else value
    return out


def _np_scalar(value: Any) -> Any:
    """msgpack ``default`` hook: numpy scalars become Python numbers."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot encode {type(value).__name__}")


def encode(msg: Message) -> bytes:
    """Serialise a message (header included) to msgpack bytes: by the compiled codec
    (:mod:`common.fastwire`), else here, to the same bytes."""
    fast = fastwire.encode(msg)
    return fast if fast is not None else _encode_plain(msg)


def _encode_plain(msg: Message) -> bytes:
    """The encoder without the compiled codec (what it must match byte for byte)."""
    body = {"schema": msg.SCHEMA, "v": msg.VERSION}
    body.update(_to_wire(msg))
    return msgpack.packb(body, use_bin_type=True, default=_np_scalar)


def _build(cls: type, data: Any, where: str) -> Any:
    """Check ``data`` against the field specs of ``cls`` and build it (common.config.build):
    a defect raises FieldError with its reason tag and the field's path."""
    return build(cls, data, where, FieldError)


SHARED_MAX_BYTES = 512  # payloads up to this size may be answered from the recent decodes
_SHARED_SIZE = 64
_shared: dict[bytes, Message] = {}  # payload -> its message, for messages of scalar fields only


@functools.cache
def _immutable(cls: type) -> bool:
    """True if a message of ``cls`` holds nothing mutable (a frozen dataclass of scalars)."""
    return all(spec.kind in SCALAR_KINDS for _, spec, _, _ in _fields(cls))


def decode(payload: bytes, expect: type | None = None, max_items: int | None = None) -> Message:
    """Parse and validate one payload. Raises a :class:`DecodeError` on any defect.

    A small payload of a message that holds nothing mutable (a VehicleState, an
    Intention) decoded a moment ago is answered with the same message object: every
    subscriber of a process that receives it gets one decode, not one each.

    ``max_items`` is a receiver's bound on the items of the message's list field (the
    field its class names in ``ITEMS``, an ObjectList's ``objects``): more is refused as
    ``oversize``. For an ``expect`` class, a payload long enough to hold more is counted
    by walking the msgpack structure before any item is built (a few hundred
    microseconds for a thousand items, where building them takes milliseconds)."""
    if type(payload) is not bytes and not isinstance(payload, (bytearray, memoryview)):  # no union built per call
        raise MalformedError("payload is not bytes")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise MalformedError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}", reason="oversize")
    if max_items is not None and expect is not None and expect.ITEMS is not None \
            and len(payload) > max_items * _min_item_bytes(expect):
        _refuse_too_many_items(payload, expect, max_items)
    small = type(payload) is bytes and len(payload) <= SHARED_MAX_BYTES
    if small:
        hit = _shared.get(payload)
        if hit is not None and (expect is None or type(hit) is expect):
            return hit
    msg = _decode(payload, expect)
    if max_items is not None and msg.ITEMS is not None and len(getattr(msg, msg.ITEMS)) > max_items:
        _too_many_items(len(getattr(msg, msg.ITEMS)), msg.ITEMS, max_items)
    if small and _immutable(type(msg)):
        if len(_shared) >= _SHARED_SIZE:
            _shared.pop(next(iter(_shared), None), None)
        _shared[payload] = msg
    return msg


def _too_many_items(count: int, name: str, max_items: int) -> None:
    fail(name, f"a list of at most {max_items} items (this receiver's limit)", reason="oversize", error=FieldError,
         got=f"a list of {count} items")


@functools.cache
def _min_item_bytes(cls: type) -> int:
    """The fewest msgpack bytes one item of ``cls``'s ``ITEMS`` list can take: a map of
    the item's required keys, each with a one-byte value."""
    item = next(spec.item for name, spec, _, _ in _fields(cls) if name == cls.ITEMS)
    return 1 + sum(2 + len(name.encode()) for name, _, required, _ in _fields(item) if required)


def _refuse_too_many_items(payload: bytes, cls: type, max_items: int) -> None:
    """Raise the ``oversize`` FieldError of a ``cls`` payload whose ``ITEMS`` list holds
    more than ``max_items``, found by walking the msgpack structure without building it;
    anything else wrong with the payload is left to the decoder to name."""
    name = cls.ITEMS
    try:
        u = msgpack.Unpacker(raw=False, strict_map_key=True, max_buffer_size=max(len(payload), 1))
        u.feed(payload)
        head: dict = {}
        count = -1
        for _ in range(u.read_map_header()):
            key = u.unpack()
            if key == name and count < 0:
                try:
                    count = u.read_array_header()
                except msgpack.UnpackValueError:
                    return  # not a list: the decoder's wrong_type
                for _ in range(count):
                    u.skip()
            elif key in ("schema", "v"):
                head[key] = u.unpack()
            else:
                u.skip()
    except Exception:  # not msgpack, not a map, cut short: the decoder says what
        return
    if head.get("schema") == cls.SCHEMA and head.get("v") == cls.VERSION and count > max_items:
        _too_many_items(count, name, max_items)


def _decode(payload: bytes, expect: type | None) -> Message:
    fast = fastwire.decode(payload, expect, SCHEMAS, any_layout=True)  # a valid payload, checked in C; else None
    if fast is not None:
        return fast
    return _decode_checked(payload, expect)


def item_values(msg: Message, names: tuple[str, ...]) -> list[list]:
    """The values of the fields ``names`` of the items of ``msg``'s list field (its
    ``ITEMS``: an ObjectList's detections), a list per name in the items' order. For a
    message decoded a moment ago on the compiled path they are read from what msgspec
    decoded (:func:`common.fastwire.item_values`: the same values, faster), else from the
    items themselves."""
    fast = fastwire.item_values(msg, names)
    if fast is not None:
        return fast
    items = getattr(msg, msg.ITEMS)
    return [[getattr(o, name) for o in items] for name in names]


def _decode_checked(payload: bytes, expect: type | None) -> Message:
    """The checked path: every defect raises the DecodeError that names it. A payload of
    ``EARLY_MIN_BYTES`` or more that holds a list or map beyond its field's limit is read by
    :func:`_read_map`, which does not build such a container (:class:`_Unbuilt` stands in
    for it); any other, or one that :func:`_read_map` cannot vouch for, is unpacked whole
    (:func:`_unpack`). Either way :func:`_check` decides on the same map: the same
    verdict, the same message."""
    data = _read_map(payload, expect) if len(payload) >= EARLY_MIN_BYTES else None
    return _check(_unpack(payload) if data is None else data, expect)


def _unpack(payload: bytes) -> Any:
    """The payload as msgpack unpacks it, every container built."""
    try:
        return msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise MalformedError(f"not a msgpack document: {type(exc).__name__}") from exc


def _check(data: Any, expect: type | None) -> Message:
    """The message of an unpacked payload, or the DecodeError of its first defect: the top
    level, the schema and version, then each field in its class's order."""
    if not isinstance(data, dict):
        raise MalformedError(f"top level is {type(data).__name__}, not a map")
    name = data.get("schema")
    cls = SCHEMAS.get(name) if isinstance(name, str) else None
    if cls is None:
        raise SchemaError(f"unknown schema {_quoted(name)}", field="schema")
    if expect is not None and cls is not expect:
        raise SchemaError(f"got {name}, expected {expect.SCHEMA} on this key", field="schema")
    version = data.get("v")
    if isinstance(version, bool) or version != cls.VERSION:
        raise SchemaError(f"{name}: unsupported version {_quoted(version)} (this build speaks v{cls.VERSION})",
                          field="v")
    return _build(cls, data, "")


QUOTED_CHARS = 64  # how much of a string or bytes value a schema error quotes


def _quoted(value: Any) -> str:
    """``value`` as a schema error names it: its repr, a long string or bytes value cut to
    its first ``QUOTED_CHARS`` characters and its length (a 300,000-character schema name
    makes no 300 kB log line), any other long value by its size (common.config.show)."""
    if isinstance(value, str | bytes):
        if len(value) <= QUOTED_CHARS:
            return repr(value)
        return f"{value[:QUOTED_CHARS]!r}... ({len(value)} {'chars' if isinstance(value, str) else 'bytes'})"
    return show(value)


# --------------------------------------------------------------------------- over-long containers
class _Unbuilt(list):
    """Stands in for a list the payload holds beyond its field's limit: as long as it, with
    none of its items (they were read, not built). :func:`_check` refuses it by its length
    before it looks at an item, as it refuses the list itself."""

    def __init__(self, count: int):
        super().__init__()
        self.count = count

    def __len__(self) -> int:
        return self.count


class _UnbuiltMap(dict):
    """Stands in for a map beyond its field's limit, as :class:`_Unbuilt` for a list (its
    length: its distinct keys, as many as the built map would hold)."""

    def __init__(self, count: int):
        super().__init__()
        self.count = count

    def __len__(self) -> int:
        return self.count


_CONTAINERS = {"list": _Unbuilt, "list_str": _Unbuilt, "map_int": _UnbuiltMap, "map_float": _UnbuiltMap}


@functools.cache
def _limited(cls: type) -> dict[str, Spec]:
    """The list and map fields of ``cls`` with a length limit, by name."""
    return {name: spec for name, spec, _, _ in _fields(cls) if spec.kind in _CONTAINERS and spec.max_len is not None}


# below this a payload is unpacked whole, which costs less than reading it so (here: a RiskMap
# of 1,025 station names, 8 kB, 85 us whole, 137 us so; a WorldTruth of 257 signals, 17 kB, 291 vs 148 us)
EARLY_MIN_BYTES = 16 * 1024


def _read_map(payload: bytes, expect: type | None) -> dict | None:
    """The top-level map of ``payload`` as :func:`_unpack` builds it, but with an
    :class:`_Unbuilt` of its length for each list or map of a field of the payload's class
    (``expect``, else the one its ``schema`` names) that holds more than the field's limit:
    its items read by msgspec as the field's type (:func:`common.fastwire.entries`), not
    built. None if it holds none, or where msgspec does not read the top map as a map of
    distinct string keys (:func:`common.fastwire.raw_map`) or msgpack does not unpack one of
    its values: :func:`_unpack` then builds the map, or names the defect as it names it."""
    raw = fastwire.raw_map(payload)
    if raw is None or len(raw) != _header_count(payload, "map"):  # a key given twice: unpacked whole
        return None
    try:
        cls = expect if expect is not None else _named(raw.get("schema"))
        over = {}
        for key, spec in _limited(cls).items() if cls is not None else ():
            count = _over_long(raw[key], spec) if key in raw else None
            if count is not None:
                over[key] = _CONTAINERS[spec.kind](count)
        if not over:
            return None
        return {key: over[key] if key in over else _unpacked(value) for key, value in raw.items()}
    except Exception:  # a bad string or key inside, nested too deep: _unpack says what
        return None


def _named(schema: memoryview | None) -> type | None:
    """The class a raw ``schema`` value names, if any."""
    name = None if schema is None else _unpacked(schema)
    return SCHEMAS.get(name) if isinstance(name, str) else None


def _unpacked(value: memoryview) -> Any:
    """One value of the top map as :func:`_unpack` builds it: unpacked in a list of one, at
    its depth in the document (msgpack counts the top map against its depth limit)."""
    return msgpack.unpackb(b"\x91" + value, raw=False, strict_map_key=True)[0]


def _over_long(value: bytes, spec: Spec) -> int | None:
    """The length of the list or map ``value`` if it is beyond ``spec``'s limit and msgspec
    reads it as the field's type (so it needs no building to be known valid), else None."""
    if _header_count(value, spec.kind) <= spec.max_len:  # a map's duplicate keys count once: see entries
        return None
    count = fastwire.entries(value, spec)
    return count if count is not None and count > spec.max_len else None


def _header_count(value: bytes, kind: str) -> int:
    """How many items (entries) the msgpack list (map, for a map ``kind``) ``value`` says it
    holds, -1 for another type."""
    head = msgpack.Unpacker()
    head.feed(value[:5])  # the longest header: a type byte and a 32-bit count
    try:
        return head.read_map_header() if kind.startswith("map") else head.read_array_header()
    except Exception:
        return -1


def pack_f32(arr: np.ndarray) -> bytes:
    return np.ascontiguousarray(arr, dtype="<f4").tobytes()


def pack_u8(arr: np.ndarray) -> bytes:
    return np.ascontiguousarray(arr, dtype=np.uint8).tobytes()


def pack_i32(arr: np.ndarray) -> bytes:
    return np.ascontiguousarray(arr, dtype="<i4").tobytes()
