"""Resource limits and plausibility on the receive path (common/limits.py, the runner,
cloud_agent/plausibility.py): each limit bites where it should and is counted by reason."""

from __future__ import annotations

import dataclasses

import pytest

from cloud_agent.core import DEFAULT_LIMITS, CloudConfig, CloudCore
from cloud_agent.plausibility import PlausibilityConfig
from common import keys
from common.clock import VirtualClock
from common.errors import ConfigError
from common.geo import LocalFrame
from common.limits import Limits, RateLimiter
from common.link import LinkSpec, LinkTable
from common.messages import DetectedObject, Health, ObjectList, VehicleState, decode
from common.scenario import load_scenario
from runtime.bus import VirtualBus
from runtime.runner import AgentRunner

SC = load_scenario("occluded-pedestrian")
SITE = SC.site_id
MS = 1_000_000
S = 1_000_000_000
T0 = 1_800_000_000 * S
FRAME = LocalFrame(SC.site_params.origin_lat_deg, SC.site_params.origin_lon_deg)


def latlon(x: float, y: float) -> tuple[float, float]:
    lat, lon = FRAME.to_wgs84(x, y)
    return float(lat), float(lon)


def det(i: int, x: float, y: float, cls: str = "pedestrian", speed: float = 1.0) -> DetectedObject:
    lat, lon = latlon(x, y)
    return DetectedObject(obj_id=i, cls=cls, lat_deg=lat, lon_deg=lon, heading_deg=90.0, speed_mps=speed,
                          length_m=0.6, width_m=0.6)


def vstate(x: float, y: float, stamp_ns: int, speed: float = 5.0) -> VehicleState:
    lat, lon = latlon(x, y)
    return VehicleState(lat_deg=lat, lon_deg=lon, heading_deg=0.0, speed_mps=speed, stamp_ns=stamp_ns)


def cloud(**cfg) -> tuple[CloudCore, AgentRunner, VirtualBus, VirtualClock]:
    core = CloudCore(SC, cfg=dataclasses.replace(CloudConfig.from_dict(SC.cloud), **cfg), t0_ns=T0)
    clock, bus = VirtualClock(T0), VirtualBus()
    runner = AgentRunner(core, bus, clock)
    runner.start()
    return core, runner, bus, clock


def test_frame_helper_round_trips():
    lat, lon = latlon(10.0, -20.0)
    x, y = FRAME.to_local(lat, lon)
    assert abs(x - 10.0) < 1e-6 and abs(y + 20.0) < 1e-6


def test_rate_limiter_token_bucket():
    rl = RateLimiter(rate_hz=10.0, burst=3, max_keys=2)
    assert [rl.allow("a", 0) for _ in range(4)] == [True, True, True, False]
    assert rl.allow("a", 100 * MS) and not rl.allow("a", 100 * MS)  # one token per 100 ms
    assert rl.allow("b", 0) and rl.allow("c", 0) and rl.forgotten == 1  # LRU: "a" forgotten


def test_limits_are_validated_and_read_from_the_cloud_table():
    with pytest.raises(ConfigError, match="limits.rate_hz"):
        Limits(rate_hz=-1)
    with pytest.raises(ConfigError, match="limits.inbox"):
        Limits(inbox=0)
    with pytest.raises(ConfigError, match="unknown key"):
        CloudConfig.from_dict({"limits": {"nope": 1}})
    cfg = CloudConfig.from_dict({"limits": {"max_objects": 5}, "plausibility": {"max_speed_mps": {"pedestrian": 8}}})
    assert cfg.limits.max_objects == 5 and cfg.limits.rate_hz == DEFAULT_LIMITS.rate_hz
    assert cfg.plausibility.max_speed_mps["pedestrian"] == 8 and cfg.plausibility.max_speed_mps["car"] == 70.0
    with pytest.raises(ConfigError, match="max_speed_mps"):
        PlausibilityConfig.from_dict({"max_speed_mps": {"dragon": 3}})


def test_rate_limit_per_publisher_is_counted_exactly():
    core, runner, bus, clock = cloud(limits=Limits(rate_hz=10.0, rate_burst=5))
    k1, k2 = keys.rsu_objects(SITE, "rsu-1"), keys.rsu_objects(SITE, "rsu-2")
    for i in range(30):  # 30 at once on one key: the bucket holds 5
        bus.publish(k1, ObjectList(objects=[], stamp_ns=T0 + i).encode())
    bus.publish(k2, ObjectList(objects=[], stamp_ns=T0).encode())  # another publisher has its own bucket
    runner.step()
    assert runner.rejected["rate_limited"] == 25
    assert runner.received == {k1: 5, k2: 1}


def test_oversize_payload_is_refused_before_queueing_and_too_many_objects_after_decoding():
    core, runner, bus, clock = cloud(limits=Limits(max_payload_bytes=2000, max_objects=3))
    k = keys.rsu_objects(SITE, "rsu-1")
    bus.publish(k, b"\x00" * 2001)
    bus.publish(k, ObjectList(objects=[det(i, 0.0, i) for i in range(4)], stamp_ns=T0).encode())
    bus.publish(k, ObjectList(objects=[det(i, 0.0, i) for i in range(3)], stamp_ns=T0 + 1).encode())
    runner.step()
    assert runner.rejected == {"oversize": 2}
    assert runner.received == {k: 1}


def test_link_delay_queue_is_bounded_and_counted():
    core = CloudCore(SC, cfg=dataclasses.replace(CloudConfig.from_dict(SC.cloud), limits=Limits(max_pending=10)))
    clock, bus = VirtualClock(T0), VirtualBus()
    links = LinkTable("cloud", {"veh->cloud": LinkSpec(delay="fixed", lo_ns=S, hi_ns=S)})
    runner = AgentRunner(core, bus, clock, links)
    runner.start()
    for i in range(25):
        bus.publish(keys.veh_state(SITE, f"v{i}"), vstate(0.0, -30.0, T0).encode())
    runner.step()
    assert runner.rejected == {"link_queue_full": 15} and len(runner._pending) == 10


def test_plausibility_refuses_and_marks_by_reason_and_health_shows_it():
    core, runner, bus, clock = cloud()
    kr = keys.rsu_objects(SITE, "rsu-1")
    kv = keys.veh_state(SITE, "icv-1")
    objs = [det(0, 1.0, 1.0), det(1, 5000.0, 0.0), det(2, 2.0, 2.0, speed=40.0),  # far away; a 40 m/s pedestrian
            det(3, 3.0, 3.0, cls="car", speed=40.0)]  # a car at 40 m/s is fine
    bus.publish(kr, ObjectList(objects=objs, stamp_ns=T0).encode())
    bus.publish(kr, ObjectList(objects=[], stamp_ns=T0).encode())  # repeated stamp
    bus.publish(kv, vstate(0.0, -30.0, T0).encode())
    bus.publish(kv, vstate(0.0, -80.0, T0 + 100 * MS).encode())  # 50 m in 0.1 s
    bus.publish(kv, vstate(0.0, -30.5, T0 + 200 * MS).encode())  # back on track
    bus.publish(kv, vstate(0.0, -31.0, T0 + 150 * MS).encode())  # older than what is held
    bus.publish(keys.veh_state(SITE, "icv-2"), vstate(9000.0, 0.0, T0).encode())  # far outside the site
    runner.step()
    assert runner.rejected == {"out_of_order": 2, "implausible_jump": 1, "implausible_position": 1}
    assert [o.obj_id for o in core.rsu["rsu-1"].objects] == [0, 3]
    assert core.states["icv-1"].stamp_ns == T0 + 200 * MS
    h = decode(runner.health(clock.now_ns()).encode(), expect=Health)
    assert h.counters["implausible:implausible_position"] == 1 and h.counters["implausible:implausible_speed"] == 1
    assert h.counters["rejected:implausible_jump"] == 1


def test_a_vehicle_that_insists_on_its_new_place_is_believed():
    core, runner, bus, clock = cloud()
    kv = keys.veh_state(SITE, "icv-1")
    bus.publish(kv, vstate(0.0, -30.0, T0).encode())
    for i in range(1, 6):  # restarted 60 m away: 4 refusals, then believed
        bus.publish(kv, vstate(0.0, 30.0, T0 + i * 100 * MS).encode())
    runner.step()
    assert runner.rejected == {"implausible_jump": 4}
    assert core.plaus.jump_resets == 1 and core.states["icv-1"].stamp_ns == T0 + 500 * MS


def test_too_many_sources_are_refused():
    core, runner, bus, clock = cloud(limits=dataclasses.replace(DEFAULT_LIMITS, max_sources=3))
    for i in range(5):
        bus.publish(keys.veh_intent(SITE, f"v{i}"), b"")  # malformed: counted, never a source
    from common.messages import Intention
    for i in range(5):
        bus.publish(keys.veh_intent(SITE, f"v{i}"), Intention(approach="W", maneuver="left", stamp_ns=T0).encode())
    runner.step()
    assert runner.rejected == {"malformed": 5, "too_many_sources": 2} and len(core.intents) == 3


# --------------------------------------------------------------------------- association under load
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from reference_fusion import associate_bruteforce  # noqa: E402

from cloud_agent.fusion import Track, associate  # noqa: E402

_track = st.builds(lambda x, y, cls, src: Track(x, y, 0.0, 1.0, 1.0, 1.0, cls, (src,)),
                   st.floats(-10, 10), st.floats(-10, 10), st.sampled_from(["car", "pedestrian", "truck"]),
                   st.sampled_from(["rsu-1", "rsu-2", "rsu-3"]))


@settings(max_examples=400, deadline=None, database=None)
@given(st.lists(_track, max_size=40), st.sampled_from([0.5, 2.0, 3.0]))
def test_grid_association_equals_the_full_scan(tracks, gate):
    """The grid-indexed association (O(n), for 8 x 200 detections a frame) gives exactly the scan's result,
    also on cell borders and ties (positions on a 0.5 m lattice make both common)."""
    snapped = [Track(round(t.x * 2) / 2, round(t.y * 2) / 2, *list(t.__dict__.values())[2:]) for t in tracks[::2]]
    tracks = tracks[1::2] + snapped
    assert associate(tracks, gate) == associate_bruteforce(tracks, gate)


def test_grid_association_at_the_gate_across_a_cell_border():
    """Two detections exactly one gate apart, one a hair below zero: the grid must still pair them."""
    a = Track(-1e-17, 0.0, 0.0, 1.0, 1.0, 1.0, "car", ("rsu-1",))
    b = Track(2.0, 0.0, 0.0, 1.0, 1.0, 1.0, "car", ("rsu-2",))
    assert len(associate([a, b], 2.0)) == 1 == len(associate_bruteforce([a, b], 2.0))
