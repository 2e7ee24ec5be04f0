"""Hostile input, fuzzed: every decoder, every subscriber callback path and every
config/scenario loader.

Each decoder (one per schema, ``decode(payload, expect=cls)`` as the runner calls it)
gets at least ``CASES`` cases: hypothesis draws a mutation plan per example (which
fields, which kind of damage, a seed) and every example runs a batch of mutations
from that plan, so 10,000 cases cost seconds, not minutes. Mutations are structured
(wrong types, missing and extra fields, NaN/inf, huge and negative values, absurd
array and string lengths, damaged nested objects, wrong schema and version) and raw
(random bytes, bit flips, truncation, splices). The property: a message of the
expected class that survives a re-encode, or a ``DecodeError`` with a known reason;
nothing else, ever.

The callback paths run the real cores behind the real runner on the in-process bus:
whatever arrives, ``step()`` (decode, ``on_message``, ``tick``) never raises, and
every delivered payload is either received or rejected by reason, in the runner's
counts and in its Health.
"""

from __future__ import annotations

import dataclasses
import math
import random
import struct

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.errors import ConfigError, DecodeError
from common.messages import (
    MAX_PAYLOAD_BYTES,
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

CASES = 10_000  # per decoder
BATCH = 50  # mutations per hypothesis example
EXAMPLES = CASES // BATCH
REASONS = {"malformed", "schema", "missing_field", "wrong_type", "not_finite", "out_of_range", "oversize"}

FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

HDR = dict(source="rsu-1", seq=7, stamp_ns=1_700_000_000_000_000_000, sent_ns=1_700_000_000_010_000_000)


def _det(i: int, **kw) -> DetectedObject:
    base = dict(obj_id=i, cls="pedestrian", lat_deg=31.2304, lon_deg=121.4737, heading_deg=270.0, speed_mps=1.4,
                length_m=0.6, width_m=0.6, confidence=0.9)
    return DetectedObject(**{**base, **kw})


def samples() -> dict[str, object]:
    pts = struct.pack("<6f", 0.0, 0.0, 1.5, 2.25, 3.0, -4.5)
    return {
        "ObjectList": ObjectList(objects=[_det(0), _det(1, cls="truck", length_m=10.0, width_m=2.5)],
                                 sensor_lat_deg=31.2305, sensor_lon_deg=121.4738, range_m=70.0, **HDR),
        "VehicleState": VehicleState(lat_deg=31.2303, lon_deg=121.4736, heading_deg=90.0, speed_mps=8.0, **HDR),
        "Intention": Intention(approach="W", maneuver="left", cruise_speed_mps=7.5, **HDR),
        "RiskMap": RiskMap(layout_id="abcd", input_stamps={"rsu/rsu-1": 1}, risk=bytes([0, 17, 255]),
                           eta=bytes([255, 3, 0]), coverage_missing=["rsu-2"], **HDR),
        "PlannedPath": PlannedPath(vehicle_id="icv-1", route_id="W-left", layout_id="abcd", points=pts,
                                   speed_limit_mps=struct.pack("<3f", 8.0, 6.0, 0.0), valid_until_ns=99, **HDR),
        "SiteMap": SiteMap(site="x1", origin_lat_deg=31.2304, origin_lon_deg=121.4737, resolution_m=1.9,
                           layout_id="abcd", anchors=pts,
                           routes=[RouteInfo(route_id="W-left", rows=1, cols=3, nodes=struct.pack("<3i", 0, 1, 2),
                                             preset=bytes([1, 1, 1]))],
                           static=[StaticInfo(type="curb", points=pts)], params={"lane_width_m": 3.5}, **HDR),
        "Health": Health(role="cloud", counters={"sent:x": 1}, values={"tick_ms_p50": 1.5}, **HDR),
        "EtsiPdu": EtsiPdu(pdu=bytes.fromhex("020e123456780266ac43"), **HDR),
        "WorldTruth": WorldTruth(actors=[TruthActor(id="N-S.0", cls="car", x_m=-1.75, y_m=40.5, yaw_rad=-1.5708,
                                                    speed_mps=12.5, length_m=4.5, width_m=1.8)], **HDR),
        "SignalState": SignalState(signals=[SignalInfo(id="s-south", state="red", stop_line=pts[:16], remain_s=4.5)],
                                   **HDR),
    }


SAMPLES = samples()
WIRE = {name: msgpack.unpackb(encode(m), raw=False) for name, m in SAMPLES.items()}
PAYLOADS = {name: encode(m) for name, m in SAMPLES.items()}


# --------------------------------------------------------------------------- the mutator
_NASTY_NUMBERS = [math.nan, math.inf, -math.inf, -0.0, 1e308, -1e308, 5e-324, 2**63, 2**64 - 1, -(2**63), -1,
                  10**6, 1e19, 361.0, -91.0, 181.0]
_NASTY_OTHER = [None, True, False, "", "x" * 300,
                "\x00\udc80".encode("utf-8", "surrogatepass").decode("utf-8", "replace"),
                b"", b"\xff" * 7, [], [None], {}, {"a": 1}, {1: 2}.get(1)]


def _randbytes(rng: random.Random, n: int) -> bytes:
    """``bytes(rng.getrandbits(8) for _ in range(n))`` without the loop: the top byte of each of
    the next ``n`` 32-bit words of the generator, so a seed gives the same bytes and leaves the
    generator where the loop would."""
    return rng.getrandbits(32 * n).to_bytes(4 * n, "little")[3::4]


def _junk(rng: random.Random, depth: int = 0):
    r = rng.random()
    if r < 0.35:
        return rng.choice(_NASTY_NUMBERS)
    if r < 0.6:
        return rng.choice(_NASTY_OTHER)
    if r < 0.7:
        return rng.uniform(-1e6, 1e6)
    if r < 0.8:
        return rng.randint(-(2**63), 2**64 - 1)
    if r < 0.9 or depth > 2:
        return _randbytes(rng, rng.randint(0, 17))
    if rng.random() < 0.5:
        return [_junk(rng, depth + 1) for _ in range(rng.randint(0, 4))]
    return {str(_junk(rng, depth + 1))[:8]: _junk(rng, depth + 1) for _ in range(rng.randint(0, 4))}


class _Repeated(list):
    """A list of one item many times (an absurd length): :func:`_pack` packs the item once."""


# the absurd maps, built and packed once: the mutator puts them in a message as they are and
# never changes a value in place (it copies a map or list before it damages it)
_BIG_MAPS = {n: {f"k{i}": 1 for i in range(n)} for n in (3, 4097, 5000)}
_PACKED = {id(m): msgpack.packb(m, use_bin_type=True) for m in _BIG_MAPS.values()}
_HEADERS = msgpack.Packer(use_bin_type=True)
# A list repeated 10,001 times whose item an earlier mutation made absurd (a 300,000-byte
# field) would be a payload of gigabytes: seconds of CPU and gigabytes of memory to make,
# for the verdict any payload beyond MAX_PAYLOAD_BYTES gets from its size alone. Such a
# list is packed with just enough copies to pass this, still four times that limit.
_REPEATED_MAX_BYTES = 4 * MAX_PAYLOAD_BYTES


def _absurd_length(rng: random.Random, value):
    """The same kind of value, but far too long (or one byte off a packed multiple)."""
    n = rng.choice([3, 4097, 5000, 70_000, 300_000])
    if isinstance(value, bytes):
        return value + b"\x00" * rng.choice([1, 3, 5, n])
    if isinstance(value, str):
        return value + "y" * n
    if isinstance(value, list):
        items = _Repeated([value[0] if value else {}])
        items *= rng.choice([1025, 2001, 10_001])  # beyond every list limit (1000 routes, 2000 objects)
        return items
    if isinstance(value, dict):
        return _BIG_MAPS[min(n, 5000)]
    return value


def _pack(d: dict) -> bytes:
    """``msgpack.packb(d, use_bin_type=True)``, byte for byte, with less work where ``d`` holds
    an absurd value: a big map packed once for all, a repeated list's item packed once. A
    repeated list beyond ``_REPEATED_MAX_BYTES`` holds fewer copies: just past that size."""
    if not any(type(v) is _Repeated or id(v) in _PACKED for v in d.values()):
        return msgpack.packb(d, use_bin_type=True)
    parts = [_HEADERS.pack_map_header(len(d))]
    for k, v in d.items():
        parts.append(msgpack.packb(k, use_bin_type=True))
        if type(v) is _Repeated:
            item = msgpack.packb(v[0], use_bin_type=True)
            n = min(len(v), _REPEATED_MAX_BYTES // len(item) + 1)
            parts.append(_HEADERS.pack_array_header(n))
            parts += [item] * n  # joined once, below
        else:
            parts.append(_PACKED.get(id(v)) or msgpack.packb(v, use_bin_type=True))
    return b"".join(parts)


def _mutate_map(rng: random.Random, d: dict, n_ops: int) -> dict:
    for _ in range(n_ops):
        keys_ = list(d)
        op = rng.randrange(9)
        if op == 0 and keys_:  # missing field
            d.pop(rng.choice(keys_))
        elif op == 1:  # extra field
            d[rng.choice(["extra", "x" * 40, "objects2", "__class__", ""])] = _junk(rng)
        elif op == 2 and keys_:  # wrong type / nasty value
            d[rng.choice(keys_)] = _junk(rng)
        elif op == 3 and keys_:  # absurd length
            k = rng.choice(keys_)
            d[k] = _absurd_length(rng, d[k])
        elif op == 4 and keys_:  # a numeric field off the scale
            k = rng.choice(keys_)
            if isinstance(d[k], int | float) and not isinstance(d[k], bool):
                d[k] = d[k] * rng.choice([-1, 1e6, -1e6, 1e300]) + rng.choice([0, 1, -1])
        elif op == 5:  # header: seq and stamps anywhere
            d[rng.choice(["seq", "stamp_ns", "sent_ns"])] = rng.choice(
                [0, -1, 2**63 - 1, 2**63, rng.randint(0, 2**63 - 1), 1.5])
        elif op == 6:  # schema / version
            if rng.random() < 0.5:
                d["schema"] = rng.choice(list(SCHEMAS) + ["", "ObjectLis", 1, None])
            else:
                d["v"] = rng.choice([0, 2, -1, True, 1.0, "1", None])
        elif op == 7:  # damage a nested map (objects, routes, static)
            lists = [k for k in keys_ if isinstance(d[k], list) and d[k] and isinstance(d[k][0], dict)]
            if lists:
                k = rng.choice(lists)
                items = list(d[k])
                i = rng.randrange(len(items))
                item = items[i]
                items[i] = _mutate_map(rng, dict(item), 1) if isinstance(item, dict) and rng.random() < 0.8 \
                    else _junk(rng)
                d[k] = items
        elif op == 8 and keys_:  # map with a non-string key, or the value as a map
            d[rng.choice(keys_)] = {rng.choice([1, b"b", "k"]): _junk(rng)}
    return d


def _raw(rng: random.Random, payload: bytes) -> bytes:
    op = rng.randrange(5)
    b = bytearray(payload)
    if op == 0:  # random bytes
        return _randbytes(rng, rng.randint(0, 200))
    if op == 1:  # bit flips
        for _ in range(rng.randint(1, 8)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        return bytes(b)
    if op == 2:  # truncated
        return bytes(b[:rng.randrange(len(b))])
    if op == 3:  # trailing or spliced garbage
        i = rng.randrange(len(b) + 1)
        return bytes(b[:i] + _randbytes(rng, rng.randint(1, 30)) + b[i:])
    other = PAYLOADS[rng.choice(list(PAYLOADS))]  # halves of two different messages
    return bytes(b[: len(b) // 2] + other[len(other) // 2:])


def hostile(rng: random.Random, name: str) -> bytes:
    """One hostile payload derived from the valid sample of ``name``."""
    if rng.random() < 0.25:
        return _raw(rng, PAYLOADS[name])
    # a shallow copy is enough: _mutate_map replaces values, it never changes one in place
    d = _mutate_map(rng, dict(WIRE[name]), rng.randint(1, 4))
    try:
        return _pack(d)
    except (OverflowError, ValueError, TypeError):  # a value msgpack cannot even carry
        return msgpack.packb({**WIRE[name], "seq": -1}, use_bin_type=True)


def check_one(payload: bytes, cls: type) -> str:
    """The property of every decoder: a message of ``cls`` that round-trips, or a DecodeError with a known reason."""
    try:
        out = decode(payload, expect=cls)
    except DecodeError as exc:
        assert exc.reason in REASONS, (exc.reason, str(exc))
        return exc.reason
    assert type(out) is cls
    assert decode(encode(out), expect=cls) == out
    return "ok"


# hypothesis draws the plan of each batch: a seed, and how much raw vs structured damage
_plan = st.tuples(st.integers(0, 2**32 - 1), st.floats(0.0, 1.0))
_scalars = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats(allow_nan=True)
            | st.text(max_size=8) | st.binary(max_size=16))
_values = st.recursive(_scalars,
                       lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4),
                       max_leaves=8)


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_decoder_fuzz(name):
    cls = SCHEMAS[name]
    field_names = [fl.name for fl in dataclasses.fields(cls)]
    seen: dict[str, int] = {}

    @FUZZ
    @given(plan=_plan, field=st.sampled_from(field_names), value=_values)
    def run(plan, field, value):
        seed, raw_share = plan
        rng = random.Random(seed)
        # one hypothesis-built value in a named field (shrinks to a minimal failing value) ...
        d = dict(WIRE[name])
        d[field] = value
        try:
            first = msgpack.packb(d, use_bin_type=True)
        except (OverflowError, ValueError, TypeError):
            first = PAYLOADS[name]
        r = check_one(first, cls)
        seen[r] = seen.get(r, 0) + 1
        # ... then a batch of seeded structured and raw mutations, each checked as it is made
        for _ in range(BATCH - 1):
            payload = _raw(rng, PAYLOADS[name]) if rng.random() < raw_share * 0.5 else hostile(rng, name)
            r = check_one(payload, cls)
            seen[r] = seen.get(r, 0) + 1

    run()
    total = sum(seen.values())
    assert total >= CASES, seen
    # the mutations reach every kind of rejection and still let valid messages through
    must = {"malformed", "schema", "missing_field", "wrong_type", "out_of_range", "oversize", "ok"}
    assert must <= set(seen), seen
    # the shallow copies and the shared absurd maps hold only while the mutator changes nothing in place
    assert WIRE[name] == msgpack.unpackb(PAYLOADS[name], raw=False), name
    assert all(m == {f"k{i}": 1 for i in range(n)} for n, m in _BIG_MAPS.items())


def test_the_mutators_packer_writes_what_msgpack_writes():
    """:func:`_pack` (a big map packed once, a repeated list's item packed once) gives the bytes
    msgpack gives for the same document, with every absurd value in every field of every sample;
    a repeated list of an absurd item, bytes past ``_REPEATED_MAX_BYTES`` of its copies."""
    rng = random.Random(3)
    n = 0
    for name, wire in sorted(WIRE.items()):
        for i, key in enumerate([*wire] * 3):
            d = dict(wire)
            d[key] = _absurd_length(rng, d[key])
            if i < 3:
                d["extra"] = _BIG_MAPS[sorted(_BIG_MAPS)[i]]
            assert _pack(d) == msgpack.packb(d, use_bin_type=True), (name, key)
            n += type(d[key]) is _Repeated
    assert n > 0
    item = {**WIRE["SignalState"]["signals"][0], "id": "y" * 300_000}
    d = {**WIRE["SignalState"], "signals": _Repeated([item])}
    d["signals"] *= 10_001
    packed = _pack(d)
    assert MAX_PAYLOAD_BYTES < _REPEATED_MAX_BYTES < len(packed) < _REPEATED_MAX_BYTES + 2 * 300_000
    assert msgpack.unpackb(packed, raw=False) == {**d, "signals": [item] * (_REPEATED_MAX_BYTES // len(
        msgpack.packb(item, use_bin_type=True)) + 1)}
    assert check_one(packed, SignalState) == "oversize"


# --------------------------------------------------------------------------- callback paths
from cloud_agent.core import CloudCore  # noqa: E402
from common import keys  # noqa: E402
from common.clock import VirtualClock  # noqa: E402
from common.messages import _fields  # noqa: E402
from common.scenario import load_scenario  # noqa: E402
from roadside_agent.core import RoadsideCore  # noqa: E402
from runtime.bus import VirtualBus  # noqa: E402
from runtime.runner import AgentRunner  # noqa: E402
from vehicle_agent.core import VehicleCore  # noqa: E402

SC = load_scenario("occluded-pedestrian")
SITE = SC.site_id
T0 = 1_800_000_000 * 10**9
N_ANCHORS = SC.site.n_anchors
LAYOUT = SC.site.layout_id
ORIGIN = (SC.site_params.origin_lat_deg, SC.site_params.origin_lon_deg)


def _f32(rng: random.Random, n: int) -> bytes:
    vals = [rng.choice([math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0]) if rng.random() < 0.1
            else rng.uniform(-200.0, 200.0) for _ in range(n)]
    return struct.pack(f"<{n}f", *vals)


def _valid_value(rng: random.Random, name: str, spec, now_ns: int):
    """A value the decoder accepts, anywhere in its range (near the site most of the time)."""
    if name in ("stamp_ns", "sent_ns", "valid_until_ns", "cycle_start_ns"):
        return rng.choice([0, 1, now_ns, now_ns - 10**9, now_ns + 10**8, now_ns + 10**12, 2**63 - 1,
                           now_ns - rng.randint(0, 10**10)])
    if name == "seq":
        return rng.choice([0, 1, 7, 7, 2**63 - 1, rng.randint(0, 100)])  # repeated and out of order
    if spec.kind == "float":
        if name.startswith("lat") or name.startswith("sensor_lat"):
            return ORIGIN[0] + rng.gauss(0, 3e-4) if rng.random() < 0.8 else rng.uniform(spec.lo, spec.hi)
        if name.startswith("lon") or name.startswith("sensor_lon"):
            return ORIGIN[1] + rng.gauss(0, 3e-4) if rng.random() < 0.8 else rng.uniform(spec.lo, spec.hi)
        return rng.choice([spec.lo, spec.hi, rng.uniform(spec.lo, spec.hi)])
    if spec.kind == "int":
        return rng.choice([spec.lo, spec.hi, rng.randint(int(spec.lo), int(min(spec.hi, 10**12)))])
    if spec.kind == "bool":
        return rng.random() < 0.5
    if spec.kind == "enum":
        return rng.choice(spec.choices)
    if spec.kind == "str":
        return rng.choice(["", "icv-1", "rsu-1", LAYOUT, "W-left", "zz", "icv-2"])
    if spec.kind == "bytes":
        if name == "points":
            return _f32(rng, 2 * rng.choice([0, 1, 2, 5, 40]))
        if name == "speed_limit_mps":
            return _f32(rng, rng.choice([0, 1, 2, 5, 40]))
        if name in ("risk", "eta"):
            n = rng.choice([N_ANCHORS, N_ANCHORS, 0, 3, N_ANCHORS + 1])
            return _randbytes(rng, n)
        return b""
    if spec.kind == "list":
        return [_valid_obj(rng, spec.item, now_ns) for _ in range(rng.choice([0, 1, 3, 20]))]
    if spec.kind == "list_str":
        return rng.choice([[], ["rsu-1"], ["x"] * 3])
    if spec.kind in ("map_int", "map_float"):
        return rng.choice([{}, {"rsu/rsu-1": 5}, {"veh/icv-1": -3}])
    raise AssertionError(spec.kind)


def _valid_obj(rng: random.Random, cls: type, now_ns: int):
    return cls(**{name: _valid_value(rng, name, spec, now_ns) for name, spec, _, _ in _fields(cls)})


def _stream(rng: random.Random, key: str, cls: type, now_ns: int) -> bytes:
    r = rng.random()
    if r < 0.4:
        return encode(_valid_obj(rng, cls, now_ns))  # valid on the wire, hostile in content
    if r < 0.5:
        return PAYLOADS[rng.choice(list(PAYLOADS))]  # a valid message of any schema, maybe the wrong one
    return hostile(rng, cls.SCHEMA)


CORES = {
    "cloud": lambda: CloudCore(SC, t0_ns=T0),
    "cloud-event": lambda: CloudCore(SC, cfg=dataclasses.replace(CloudCore(SC).cfg, cycle="event"), t0_ns=T0),
    "roadside": lambda: RoadsideCore(SC, SC.rsus[0].id, T0),
    "vehicle": lambda: VehicleCore(SC, SC.icvs[0].id, T0),
}
# concrete keys per subscription pattern: the core's own, another agent's, and an odd one
_KEYS = {
    keys.all_rsu_objects(SITE): [keys.rsu_objects(SITE, "rsu-1"), keys.rsu_objects(SITE, "rsu-2"),
                                 keys.rsu_objects(SITE, "evil")],
    keys.all_veh_states(SITE): [keys.veh_state(SITE, "icv-1"), keys.veh_state(SITE, "ghost")],
    keys.all_veh_intents(SITE): [keys.veh_intent(SITE, "icv-1"), keys.veh_intent(SITE, "ghost")],
    keys.cloud_risk(SITE): [keys.cloud_risk(SITE)],
    keys.veh_path(SITE, "icv-1"): [keys.veh_path(SITE, "icv-1")],
    keys.build("signal", SITE): [keys.rsu_signal(SITE, "rsu-1"), keys.rsu_signal(SITE, "evil")],
    keys.world_truth(SITE): [keys.world_truth(SITE)],
}
CALLBACK_EXAMPLES = 40
CALLBACK_BATCH = 60


@pytest.mark.parametrize("core_name", sorted(CORES))
def test_callback_paths_survive_anything(core_name):
    """The runner's whole receive path (callback, inbox, decode, on_message) and the
    core's tick, with valid, hostile-in-content and broken payloads on every key the
    core subscribes to. Nothing raises; every payload is received or rejected by reason."""
    core = CORES[core_name]()
    clock = VirtualClock(T0 - 2 * 10**9)
    bus = VirtualBus()
    runner = AgentRunner(core, bus, clock)
    runner.start()
    subscribed = [k for s in core.subscriptions() for k in _KEYS[s]]
    assert subscribed, core.subscriptions()
    offered = [0]

    @settings(max_examples=CALLBACK_EXAMPLES, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(seed=st.integers(0, 2**32 - 1), step_ms=st.sampled_from([1, 37, 100, 250]))
    def run(seed, step_ms):
        rng = random.Random(seed)
        for i in range(CALLBACK_BATCH):
            key = rng.choice(subscribed)
            cls = keys.schema_for_key(key)
            bus.publish(key, _stream(rng, key, cls, clock.now_ns()))
            offered[0] += 1
            if i % 10 == 9:
                clock.advance_to(clock.now_ns() + step_ms * 10**6)
                runner.step()  # decode + on_message + tick: must never raise
        runner.step()

    try:
        run()
        runner.step()
    finally:
        runner.stop()
    counts = runner.counts()
    assert counts["inbox_overflow"] == 0
    assert counts["received_total"] + counts["rejected_total"] == offered[0] >= CALLBACK_EXAMPLES * CALLBACK_BATCH
    assert "handler_error" not in counts["rejected"], counts["rejected"]
    assert counts["received_total"] > 0 and counts["rejected_total"] > 0
    health = decode(runner.health(clock.now_ns()).encode(), expect=Health)
    got = {k.split(":", 1)[1]: v for k, v in health.counters.items() if k.startswith("rejected:")}
    assert got == counts["rejected"]


def test_recorder_callback_takes_anything():
    from vrc.tools.record import Recorder

    class NullLog:
        counts: dict = {}

        def write(self, *a, **kw):
            pass

        def close(self):
            pass

    rec = Recorder(VirtualBus(), NullLog(), ["vrc/**"], max_queue=10)
    rng = random.Random(1)
    for i in range(2000):
        payload = hostile(rng, rng.choice(list(SCHEMAS)))
        rec._on_sample(f"vrc/x1/rsu/r{i}/objects", payload)  # never raises; beyond the queue, counted
    assert rec.dropped == 2000 - 10


# --------------------------------------------------------------------------- loaders
import tomllib  # noqa: E402

from cloud_agent.core import CloudConfig  # noqa: E402
from common.link import resolve_links  # noqa: E402
from common.scenario import parse_scenario, resolve  # noqa: E402
from vehicle_agent.core import VehicleConfig  # noqa: E402

SCENARIO_DATA = tomllib.loads(resolve("occluded-pedestrian").read_text())


def _paths(d, prefix=()):
    """Every (path, value) of a nested TOML document (tables and arrays of tables)."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield prefix + (k,), v
            yield from _paths(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            if isinstance(v, dict | list):
                yield prefix + (i,), v
                yield from _paths(v, prefix + (i,))


PATHS = [p for p, _ in _paths(SCENARIO_DATA)]
_toml_values = (st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats(allow_nan=True)
                | st.text(max_size=6) | st.lists(st.integers(-3, 3) | st.floats(-1e3, 1e3), max_size=3)
                | st.dictionaries(st.text(max_size=4), st.integers(), max_size=2) | st.just([[0.0, 0.0]] * 3))


def _set(doc, path, value):
    for p in path[:-1]:
        doc = doc[p]
    if value is _DELETE:
        del doc[path[-1]]
    else:
        doc[path[-1]] = value


_DELETE = object()


def _tree_copy(doc):
    """A copy of a TOML document (tables, arrays, immutable scalars): copy.deepcopy's result
    without its memo and dispatch, several times faster."""
    if isinstance(doc, dict):
        return {k: _tree_copy(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_tree_copy(v) for v in doc]
    return doc


@settings(max_examples=500, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(PATHS), _toml_values | st.just(_DELETE)), min_size=1, max_size=3))
def test_scenario_loader_fuzz(edits):
    """Damaged scenario documents (any value anywhere, deleted keys): a Scenario or a ConfigError."""
    doc = _tree_copy(SCENARIO_DATA)
    for path, value in edits:
        try:
            _set(doc, path, value)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier edit removed or replaced the parent
    try:
        sc = parse_scenario(doc, where="fuzz")
    except ConfigError:
        return
    CloudConfig.from_dict(sc.cloud) if isinstance(sc.cloud, dict) else None


@settings(max_examples=800, deadline=None, database=None)
@given(st.dictionaries(st.sampled_from([f.name for f in dataclasses.fields(CloudConfig)]
                                       + [f.name for f in dataclasses.fields(VehicleConfig)] + ["nope"]),
                       _toml_values, max_size=3), st.booleans())
def test_cloud_and_vehicle_config_fuzz(table, vehicle):
    try:
        (VehicleConfig if vehicle else CloudConfig).from_dict(table)
    except ConfigError:
        pass


@settings(max_examples=1000, deadline=None, database=None)
@given(st.text(alphabet="-> :=()0123456789.,msceginopuloadrfxtyvwhbkq%", max_size=40) | st.text(max_size=20))
def test_link_spec_fuzz(text):
    try:
        resolve_links(None, None, 0.0, [text], [])
    except ConfigError:
        pass
    try:
        resolve_links(None, text, 0.0, [], [])
    except ConfigError:
        pass


def test_launcher_callbacks_take_anything(tmp_path):
    """The launcher's own subscribers (presence of every agent, the recorder's Health)."""
    from vrc.launch import Launch, build_parser

    launch = Launch(build_parser().parse_args(["--out", str(tmp_path / "run"), "--no-record"]))
    rng = random.Random(5)
    for i in range(3000):
        key = rng.choice(["vrc", "vrc/x1", "vrc/x1/alive", "vrc/x1/alive/rsu", "vrc/x1/alive/rsu/rsu-1/extra", "",
                          "vrc/x1/alive/veh/" + "x" * 300, f"vrc/x1/alive/rsu/r{i}"])
        launch._on_alive(key, rng.random() < 0.5)
        launch._on_rec_health(keys.health(SITE, "recorder", "recorder"), hostile(rng, "Health"))
    h = Health(role="recorder", counters={"recorded:vrc/x1/cloud/risk": 3, "recorded:": 1, "recorded": 2})
    launch._on_rec_health(keys.health(SITE, "recorder", "recorder"), h.encode())
    assert launch.recorded == {"vrc/x1/cloud/risk": 3, "": 1}
