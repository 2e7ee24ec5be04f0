"""The ICV's core (vehicle_agent/core.py), driven directly: on_message/tick with our
own 20 Hz now_ns sequence and cloud messages we build ourselves.

Most tests use the built-in scenario without its scripted actors, so the onboard
sensor sees nothing and what the vehicle does is only what the cloud data (or its
absence) asks for. The ICV starts at (-43, -1.75), heading east at 8 m/s, 4.5 m long.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pytest

from common import keys
from common.clock import VirtualClock
from common.errors import ConfigError
from common.geo import LocalFrame
from common.messages import (
    Intention,
    PlannedPath,
    RiskMap,
    VehicleState,
    decode,
    pack_f32,
)
from common.scenario import load_scenario
from runtime.bus import VirtualBus
from runtime.runner import AgentRunner, Simulator
from vehicle_agent.core import VehicleConfig, VehicleCore
from vrc.referee import RefereeCore
from world_agent.core import script_truth

S = 1_000_000_000
T0 = 1_700_000_000 * S
TICK_NS = 50_000_000  # 20 Hz
DT = TICK_NS / S
SC = load_scenario("occluded-pedestrian")
SITE = SC.site_id
LAYOUT = SC.site.layout_id
N_ANCHORS = SC.site.n_anchors
EMPTY = dataclasses.replace(SC, actors=[])  # the same site, nothing for the onboard sensor to see
FRAME = LocalFrame(SC.site_params.origin_lat_deg, SC.site_params.origin_lon_deg)
START = (-43.0, -1.75)
HALF_LEN = 2.25
MAX_BRAKE = 4.0


def ns(t: float) -> int:
    return T0 + int(round(t * S))


@dataclass
class Rec:
    t: float
    mode: str
    x: float
    y: float
    yaw: float
    v: float
    out: list

    @property
    def front_x(self) -> float:
        return self.x + HALF_LEN * math.cos(self.yaw)


def drive(core: VehicleCore, t_from: float, t_to: float, cloud=None) -> list[Rec]:
    """Tick at 20 Hz from t_from to t_to (scenario seconds, inclusive); before each tick
    ``cloud(t, now_ns)`` may return (key, msg) pairs to hand to on_message. The world's truth
    of each tick's instant (the scenario's actors played back) is handed to it first, as a
    scripted world does."""
    recs = []
    for k in range(round(t_from / DT), round(t_to / DT) + 1):
        now = T0 + k * TICK_NS
        core.on_message(keys.world_truth(SITE), script_truth(core.scenario.actors, T0, now), now)
        for key, msg in (cloud(k * DT, now) if cloud else []):
            core.on_message(key, msg, now)
        out = core.tick(now)
        s = core.state
        recs.append(Rec(k * DT, core.modes.mode, s.x, s.y, s.yaw, s.v, out))
    return recs


def assert_braking_within_limit(recs: list[Rec], limit: float = MAX_BRAKE) -> None:
    dv = np.diff([r.v for r in recs]) / DT
    assert dv.min() >= -limit - 1e-9, f"braked at {-dv.min():.3f} m/s2 at t={recs[int(np.argmin(dv)) + 1].t:.2f}"


def straight_path(length_m: float, stamp_ns: int, *, reaches: bool, x0: float = START[0], limit: float = 8.0,
                  vehicle_id: str = "icv-1") -> PlannedPath:
    xs = np.linspace(x0, x0 + length_m, int(round(length_m / 0.5)) + 1)
    pts = np.stack([xs, np.full_like(xs, START[1])], axis=1)
    return PlannedPath(vehicle_id=vehicle_id, route_id="W-left", layout_id=LAYOUT, points=pack_f32(pts),
                       speed_limit_mps=pack_f32(np.full(len(pts), limit)), valid_until_ns=stamp_ns + S,
                       reaches_destination=reaches, source="cloud", stamp_ns=stamp_ns)


def risk_map(stamp_ns: int, hot: dict[int, int] | None = None, *, layout: str = LAYOUT, n: int = N_ANCHORS) -> RiskMap:
    r = np.zeros(n, dtype=np.uint8)
    for i, v in (hot or {}).items():
        r[i] = v
    return RiskMap(layout_id=layout, risk=r.tobytes(), eta=bytes([255]) * n, source="cloud", stamp_ns=stamp_ns)


def cloud_feed(path_fn, hot: dict[int, int] | None = None, until_s: float = math.inf):
    """A 10 Hz cloud: a fresh PlannedPath (``path_fn(stamp)``) and RiskMap every 100 ms."""
    def feed(t: float, now: int):
        if round(t / DT) % 2 or t > until_s + 1e-9:
            return []
        return [(keys.veh_path(SITE, "icv-1"), path_fn(now)), (keys.cloud_risk(SITE), risk_map(now, hot))]
    return feed


def anchor_near(x: float, y: float) -> int:
    return int(np.argmin(np.linalg.norm(SC.site.anchors - [x, y], axis=1)))


# --------------------------------------------------------------------------- outputs
def test_publishes_a_state_every_tick_and_an_intention_about_once_a_second():
    core = VehicleCore(SC, "icv-1", T0)
    recs = drive(core, -1.0, 9.0 - DT)  # 10 s, 200 ticks
    states = [(r, m) for r in recs for k, m in r.out if isinstance(m, VehicleState)]
    intents = [(r, k, m) for r in recs for k, m in r.out if isinstance(m, Intention)]
    assert len(states) == len(recs) == 200
    assert all(k == keys.veh_state(SITE, "icv-1") for r in recs for k, m in r.out if isinstance(m, VehicleState))
    assert 9 <= len(intents) <= 11
    gaps = np.diff([r.t for r, _, _ in intents])
    assert np.allclose(gaps, 1.0, atol=DT + 1e-9)
    _, key, it = intents[0]
    assert key == keys.veh_intent(SITE, "icv-1")
    assert (it.approach, it.maneuver, it.cruise_speed_mps) == ("W", "left", 8.0)
    for r, st in states:
        assert st.stamp_ns == ns(r.t)
        x, y = FRAME.to_local(st.lat_deg, st.lon_deg)
        assert math.hypot(x - r.x, y - r.y) < 1e-3
        assert st.speed_mps == pytest.approx(max(r.v, 0.0))
        assert st.mode == r.mode
        assert st.heading_deg == pytest.approx((90.0 - math.degrees(r.yaw)) % 360.0, abs=1e-6)
        assert (st.length_m, st.width_m) == (4.5, 1.8)


def test_does_not_move_before_t0():
    core = VehicleCore(SC, "icv-1", T0)
    recs = drive(core, -2.0, -DT)
    assert all((r.x, r.y, r.v) == (START[0], START[1], 8.0) for r in recs)


def test_at_t0_it_is_still_at_its_start_and_then_moves_at_its_speed():
    core = VehicleCore(EMPTY, "icv-1", T0)
    recs = drive(core, -1.0, 1.0, cloud_feed(lambda st: straight_path(80.0, st, reaches=True)))
    at = {round(r.t, 2): r for r in recs}
    assert at[0.0].x == pytest.approx(START[0], abs=1e-6)
    assert at[1.0].x == pytest.approx(START[0] + 8.0, abs=0.05)


# --------------------------------------------------------------------------- without the cloud
def test_without_cloud_data_it_is_never_cooperative():
    core = VehicleCore(EMPTY, "icv-1", T0)
    recs = drive(core, -1.0, 8.0)
    assert all(r.mode != "cooperative" for r in recs)
    assert_braking_within_limit(recs)


def test_without_any_cloud_data_it_comes_to_a_full_stop_after_minimal_risk_after_s():
    core = VehicleCore(EMPTY, "icv-1", T0)
    recs = drive(core, -1.0, 12.0)
    late = [r for r in recs if r.t >= core.cfg.minimal_risk_after_s]
    assert late[0].mode == "minimal_risk"
    assert recs[-1].v == 0.0
    assert_braking_within_limit(recs)


def test_after_losing_cloud_data_it_stops_in_minimal_risk():
    core = VehicleCore(EMPTY, "icv-1", T0)
    last_data = 2.0
    recs = drive(core, -1.0, 12.0, cloud_feed(lambda st: straight_path(120.0, st, reaches=True), until_s=last_data))
    modes = {round(r.t, 2): r.mode for r in recs}
    assert modes[0.0] == modes[last_data] == modes[last_data + 1.0] == "cooperative"  # age 1.0 s is still fresh
    assert modes[round(last_data + 1.0 + DT, 2)] == "degraded"
    assert modes[3.0 + last_data] == "degraded"
    assert modes[round(last_data + 3.0 + DT, 2)] == "minimal_risk"
    mr = [r for r in recs if r.mode == "minimal_risk"]
    assert mr[-1].v == 0.0
    assert recs[-1].v == 0.0 and recs[-1].x == mr[-1].x
    # a comfortable stop: 2 m/s2, not harder
    assert_braking_within_limit(mr, limit=core.cfg.comfort_brake_mps2)
    assert_braking_within_limit(recs)
    stopped = next(r for r in mr if r.v == 0.0)
    # minimal_risk began inside the junction's conflict zone (a comfortable stop would have
    # left it in the oncoming lanes): it drives out, at no more than the clearing speed, and
    # stops once its rear is past the zone's exit
    assert core.keep_clear.locate(mr[0].x, mr[0].y, mr[0].v)[0] == "committed"
    assert core.keep_clear.locate(stopped.x, stopped.y, 0.0)[0] == "cleared"
    assert max(r.v for r in mr) <= mr[0].v + 0.05
    assert stopped.t <= mr[0].t + 12.0


def test_degraded_speed_stays_under_the_cap():
    # starting below the cap, without data: degraded from the start, never above 5 m/s
    # (minimal_risk_after_s raised so that the missing data does not stop it first)
    sc = dataclasses.replace(EMPTY, icvs=[dataclasses.replace(SC.icvs[0], speed_mps=3.0)])
    core = VehicleCore(sc, "icv-1", T0, VehicleConfig(minimal_risk_after_s=100.0))
    recs = drive(core, -0.5, 15.0)
    assert all(r.mode == "degraded" for r in recs)
    assert max(r.v for r in recs) <= core.cfg.degraded_speed_cap_mps + 0.05
    assert max(r.v for r in recs) >= core.cfg.degraded_speed_cap_mps - 0.2  # it does drive at the cap


def test_degraded_speed_cap_comes_from_the_config():
    sc = dataclasses.replace(EMPTY, icvs=[dataclasses.replace(SC.icvs[0], speed_mps=2.0)])
    core = VehicleCore(sc, "icv-1", T0, cfg=VehicleConfig.from_dict({"degraded_speed_cap_mps": 3.0}))
    recs = drive(core, -0.5, 10.0)
    assert max(r.v for r in recs) <= 3.05


def test_entering_degraded_above_the_cap_it_slows_to_the_cap_promptly():
    cfg = VehicleConfig.from_dict({"minimal_risk_after_s": 20.0})
    core = VehicleCore(EMPTY, "icv-1", T0, cfg=cfg)
    recs = drive(core, -1.0, 10.0, cloud_feed(lambda st: straight_path(120.0, st, reaches=True), until_s=0.0))
    deg = [r for r in recs if r.mode == "degraded" and r.t > 0]
    v0 = deg[0].v
    assert v0 > 7.5
    deadline = deg[0].t + (v0 - cfg.degraded_speed_cap_mps) / cfg.comfort_brake_mps2 + 0.5
    assert all(r.v <= cfg.degraded_speed_cap_mps + 0.1 for r in deg if r.t >= deadline)
    assert_braking_within_limit(recs)


# --------------------------------------------------------------------------- with the cloud
def test_fresh_cloud_data_makes_it_cooperative_at_cruise_speed():
    core = VehicleCore(EMPTY, "icv-1", T0)
    recs = drive(core, -1.0, 3.0, cloud_feed(lambda st: straight_path(120.0, st, reaches=True)))
    coop = [r for r in recs if r.mode == "cooperative"]
    assert coop and coop[0].t == pytest.approx(-1.0 + core.cfg.recover_after_s)
    assert all(r.mode == "cooperative" for r in recs if r.t >= coop[0].t)
    assert all(abs(r.v - 8.0) < 1e-9 for r in recs)
    assert all(abs(r.y - START[1]) < 1e-6 for r in recs)  # follows the straight path


def test_stops_with_its_front_before_the_end_of_a_path_that_stops_short():
    core = VehicleCore(EMPTY, "icv-1", T0)
    end_x = START[0] + 15.0
    recs = drive(core, -1.0, 10.0, cloud_feed(lambda st: straight_path(15.0, st, reaches=False)))
    assert all(r.mode == "cooperative" for r in recs if r.t >= 0)
    assert max(r.front_x for r in recs) <= end_x
    assert recs[-1].v == 0.0
    assert recs[-1].front_x > end_x - 1.5  # it does go most of the way
    assert_braking_within_limit(recs)


def test_stop_point_within_max_braking_distance_is_not_passed():
    core = VehicleCore(EMPTY, "icv-1", T0)
    end_x = START[0] + 12.0  # the front is 9.75 m from it; 8 m/s needs 8 m at 4 m/s2
    recs = drive(core, -1.0, 8.0, cloud_feed(lambda st: straight_path(12.0, st, reaches=False)))
    assert max(r.front_x for r in recs) <= end_x
    assert_braking_within_limit(recs)


def test_a_high_risk_anchor_on_its_path_makes_it_stop_before_that_anchor():
    core = VehicleCore(EMPTY, "icv-1", T0)
    hot = anchor_near(-25.35, -1.75)
    hot_x = SC.site.anchors[hot][0]
    assert hot_x == pytest.approx(-25.35)
    recs = drive(core, -1.0, 10.0, cloud_feed(lambda st: straight_path(120.0, st, reaches=True), {hot: 255}))
    assert max(r.front_x for r in recs) < hot_x
    assert recs[-1].v == 0.0
    assert recs[-1].front_x > hot_x - 3.0
    assert_braking_within_limit(recs)


def test_anchors_below_the_threshold_or_off_the_path_do_not_stop_it():
    core = VehicleCore(EMPTY, "icv-1", T0)
    below = anchor_near(-25.35, -1.75)
    aside = anchor_near(-25.35, 1.75)  # the next lane, 3.5 m to the left
    hot = {below: int(0.6 * 255), aside: 255}
    recs = drive(core, -1.0, 4.0, cloud_feed(lambda st: straight_path(120.0, st, reaches=True), hot))
    assert all(abs(r.v - 8.0) < 1e-9 for r in recs)
    assert recs[-1].front_x > -20.0


def test_never_brakes_harder_than_4_mps2_even_when_a_risk_appears_too_close():
    core = VehicleCore(EMPTY, "icv-1", T0)
    hot = anchor_near(-34.85, -1.75)  # 5.9 m ahead of the front at t=0: 8 m/s needs 8 m
    recs = drive(core, -1.0, 5.0, cloud_feed(lambda st: straight_path(120.0, st, reaches=True), {hot: 255}))
    dv = np.diff([r.v for r in recs]) / DT
    assert dv.min() == pytest.approx(-MAX_BRAKE, abs=1e-6)  # it does brake as hard as allowed
    assert_braking_within_limit(recs)
    assert core.summary()["max_decel_mps2"] <= MAX_BRAKE + 1e-9


def test_never_brakes_harder_than_4_mps2_in_the_full_scene_without_cloud():
    core = VehicleCore(SC, "icv-1", T0)
    recs = drive(core, -0.5, 20.0)
    assert_braking_within_limit(recs)
    referee = RefereeCore(SC, T0)  # the vehicle does not judge itself
    for r in recs:
        for key, msg in r.out:
            if isinstance(msg, VehicleState):
                assert referee.on_message(key, msg, msg.stamp_ns) is None
    assert referee.summary()["states"]["icv-1"] == 401
    assert not referee.verdict("icv-1")["collided"]
    assert "collided" not in core.summary() and "min_gap_m" not in core.summary()


# --------------------------------------------------------------------------- inputs rejected
def test_messages_from_the_future_beyond_clock_skew_are_ignored():
    core = VehicleCore(EMPTY, "icv-1", T0)
    now = ns(0.0)
    later = now + int(0.6 * S)
    core.on_message(keys.cloud_risk(SITE), risk_map(later), now)
    core.on_message(keys.veh_path(SITE, "icv-1"), straight_path(30.0, later, reaches=True), now)
    assert core.summary()["rejected_stale"] == 2
    assert core.risk_msg is None and core.path_msg is None and core.data_age_s(now) is None


def test_messages_slightly_in_the_future_are_accepted():
    core = VehicleCore(EMPTY, "icv-1", T0)
    now = ns(0.0)
    soon = now + int(0.4 * S)
    core.on_message(keys.cloud_risk(SITE), risk_map(soon), now)
    core.on_message(keys.veh_path(SITE, "icv-1"), straight_path(30.0, soon, reaches=True), now)
    assert core.summary()["rejected_stale"] == 0
    assert core.data_age_s(now) == pytest.approx(-0.4)


def test_future_cloud_data_does_not_make_it_cooperative():
    core = VehicleCore(EMPTY, "icv-1", T0)

    def future(t, now):
        later = now + int(0.6 * S)
        return [(keys.veh_path(SITE, "icv-1"), straight_path(120.0, later, reaches=True)),
                (keys.cloud_risk(SITE), risk_map(later))]

    recs = drive(core, -1.0, 2.0, future)
    assert all(r.mode == "degraded" for r in recs)
    assert core.summary()["rejected_stale"] == 2 * len(recs)


@pytest.mark.parametrize("layout, n", [("0000000000000000", N_ANCHORS), (LAYOUT, N_ANCHORS - 1)])
def test_riskmap_of_another_layout_is_counted_and_ignored(layout, n):
    core = VehicleCore(EMPTY, "icv-1", T0)
    now = ns(0.0)
    core.on_message(keys.cloud_risk(SITE), risk_map(now, layout=layout, n=n), now)
    assert core.summary()["rejected_layout"] == 1
    assert core.risk_msg is None and core.risk is None


def test_riskmap_of_another_layout_does_not_stop_it():
    core = VehicleCore(EMPTY, "icv-1", T0)
    bad = RiskMap(layout_id="0000000000000000", risk=bytes([255]) * N_ANCHORS, eta=bytes([0]) * N_ANCHORS,
                  source="cloud", stamp_ns=0)
    good = cloud_feed(lambda st: straight_path(120.0, st, reaches=True))

    def feed(t, now):
        return good(t, now) + [(keys.cloud_risk(SITE), dataclasses.replace(bad, stamp_ns=now + 1))]

    recs = drive(core, -1.0, 3.0, feed)
    assert core.summary()["rejected_layout"] == len(recs)
    assert all(r.mode == "cooperative" for r in recs if r.t >= 0)
    assert all(abs(r.v - 8.0) < 1e-9 for r in recs)


def test_path_for_another_vehicle_or_older_than_the_current_one_is_ignored():
    core = VehicleCore(EMPTY, "icv-1", T0)
    now = ns(0.0)
    core.on_message(keys.veh_path(SITE, "icv-1"), straight_path(30.0, now, reaches=True, vehicle_id="icv-2"), now)
    assert core.path_msg is None
    mine = straight_path(30.0, now, reaches=True)
    core.on_message(keys.veh_path(SITE, "icv-1"), mine, now)
    core.on_message(keys.veh_path(SITE, "icv-1"), straight_path(10.0, now - S // 10, reaches=False), now)
    assert core.path_msg is mine


# --------------------------------------------------------------------------- config
def test_vehicle_config_from_dict_takes_known_keys():
    cfg = VehicleConfig.from_dict({"max_brake_mps2": 3, "degrade_after_s": 0.5, "rate_hz": 10})
    assert cfg.max_brake_mps2 == 3.0 and cfg.degrade_after_s == 0.5 and cfg.rate_hz == 10.0
    assert VehicleCore(EMPTY, "icv-1", T0, cfg=cfg).tick_period_ns == 100_000_000
    assert VehicleConfig.from_dict({}) == VehicleConfig()


def test_vehicle_config_from_dict_rejects_unknown_keys():
    with pytest.raises(ConfigError, match="bogus"):
        VehicleConfig.from_dict({"bogus": 1.0})


@pytest.mark.parametrize("key, value", [
    ("max_brake_mps2", -1.0), ("degraded_speed_cap_mps", -0.1), ("stop_gap_m", -2), ("rate_hz", float("nan")),
    ("clock_skew_s", float("inf")), ("sensor_range_m", True), ("risk_stop_threshold", "0.7"),
])
def test_vehicle_config_from_dict_rejects_negative_and_non_numbers(key, value):
    with pytest.raises(ConfigError, match=key):
        VehicleConfig.from_dict({key: value})


@pytest.mark.parametrize("d", [
    {"rate_hz": 0}, {"max_brake_mps2": 0},
    {"degrade_after_s": 3.0, "minimal_risk_after_s": 3.0}, {"degrade_after_s": 0},
])
def test_vehicle_config_from_dict_rejects_inconsistent_values(d):
    with pytest.raises(ConfigError):
        VehicleConfig.from_dict(d)


def test_the_control_loop_ticks_on_the_grid_from_t0_whenever_it_starts():
    clock = VirtualClock(T0 - 4 * S + 17_000_000)  # a process up 17 ms past a roadside sampling instant
    bus = VirtualBus()
    stamps: list[int] = []
    bus.subscribe(keys.veh_state(SITE, "icv-1"), lambda _k, p: stamps.append(decode(p).stamp_ns))
    Simulator(clock, [AgentRunner(VehicleCore(EMPTY, "icv-1", T0), bus, clock)]).run_until(T0 - 3 * S)
    offset = round(VehicleConfig().tick_offset_s * S)
    assert offset == 45_000_000  # 45 ms after the roadside units' instants
    assert stamps[0] == T0 - 4 * S + offset
    assert len(stamps) == 20 and all((t - T0 - offset) % TICK_NS == 0 for t in stamps)


def test_a_tick_offset_of_a_whole_tick_is_refused():
    with pytest.raises(ConfigError, match="tick_offset_s"):
        VehicleConfig(tick_offset_s=0.05)
