"""The cloud agent's core (cloud_agent/core.py) on the built-in scenario: one RiskMap
and one PlannedPath per ICV each tick, stale and future inputs ignored and counted,
the config table and the SiteMap answer.

The expected pedestrian risk is computed here from the RiskOcc formula (probe of 3 s,
2 m radius, the paper's polynomial), not with cloud_agent.risk.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cloud_agent.core import CloudConfig, CloudCore
from common import keys
from common.errors import ConfigError
from common.geo import LocalFrame
from common.messages import DetectedObject, Intention, ObjectList, PlannedPath, RiskMap, SiteMap, VehicleState, decode
from common.scenario import load_scenario, parse_scenario

S = 1_000_000_000
NOW = 1_700_000_000 * S + 5 * S
SC = load_scenario("occluded-pedestrian")
SITE = SC.site_id
FRAME = LocalFrame(SC.site_params.origin_lat_deg, SC.site_params.origin_lon_deg)
ANCHORS = SC.site.anchors
ICV_XY = (-43.0, -1.75)  # icv-1's start: 30 m before the box in the inner west lane
PED_SPEED = 1.4
PED_NOW = np.array([0.0, 32.95])  # an anchor of the north arm: where the pedestrian is at NOW
PED_AGE_S = 0.2  # the ObjectList was measured 0.2 s before the tick


def det(x, y, cls, heading, speed, length, width, obj_id=1) -> DetectedObject:
    lat, lon = FRAME.to_wgs84(x, y)
    return DetectedObject(obj_id=obj_id, cls=cls, lat_deg=float(lat), lon_deg=float(lon), heading_deg=heading,
                          speed_mps=speed, length_m=length, width_m=width)


def pedestrian_list(stamp_ns: int = NOW - int(PED_AGE_S * S), source: str = "rsu-2") -> ObjectList:
    # walking west (heading 270) at 1.4 m/s; measured PED_AGE_S before NOW, so 0.28 m further east
    x0 = PED_NOW[0] + PED_SPEED * (NOW - stamp_ns) / S
    return ObjectList(objects=[det(x0, PED_NOW[1], "pedestrian", 270.0, PED_SPEED, 0.6, 0.6)],
                      source=source, stamp_ns=stamp_ns, range_m=70.0)


def icv_seen_by_rsu1(stamp_ns: int = NOW) -> ObjectList:
    return ObjectList(objects=[det(ICV_XY[0] + 0.3, ICV_XY[1] + 0.2, "car", 90.0, 8.0, 4.5, 1.8, obj_id=9)],
                      source="rsu-1", stamp_ns=stamp_ns, range_m=70.0)


def icv_state(stamp_ns: int = NOW) -> VehicleState:
    lat, lon = FRAME.to_wgs84(*ICV_XY)
    return VehicleState(lat_deg=float(lat), lon_deg=float(lon), heading_deg=90.0, speed_mps=8.0,
                        source="icv-1", stamp_ns=stamp_ns)


def icv_intent(stamp_ns: int = NOW) -> Intention:
    return Intention(approach="W", maneuver="left", cruise_speed_mps=8.0, source="icv-1", stamp_ns=stamp_ns)


def feed(core: CloudCore, *msgs, now: int = NOW) -> None:
    for m in msgs:
        if isinstance(m, ObjectList):
            key = keys.rsu_objects(SITE, m.source)
        elif isinstance(m, VehicleState):
            key = keys.veh_state(SITE, m.source)
        else:
            key = keys.veh_intent(SITE, m.source)
        core.on_message(key, m, now)


def by_type(out):
    risk = [(k, m) for k, m in out if isinstance(m, RiskMap)]
    paths = [(k, m) for k, m in out if isinstance(m, PlannedPath)]
    assert len(risk) + len(paths) == len(out)
    return risk, paths


def risk_u8(m: RiskMap) -> np.ndarray:
    return np.frombuffer(m.risk, dtype=np.uint8).astype(int)


def eta_u8(m: RiskMap) -> np.ndarray:
    return np.frombuffer(m.eta, dtype=np.uint8).astype(int)


@pytest.fixture(scope="module")
def baseline() -> np.ndarray:
    """The map with no detections at all: the static layer only (uint8)."""
    core = CloudCore(SC)
    (_, m), = by_type(core.tick(NOW))[0]
    assert (eta_u8(m) == 255).all()
    return risk_u8(m)


def expected_pedestrian_risk(base_u8: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Risk (uint8) and ETA [s] per anchor of one pedestrian at PED_NOW walking west,
    on top of the static baseline: the paper's formula written out."""
    p0 = PED_NOW
    p1 = p0 + np.array([-PED_SPEED * 3.0, 0.0])
    d = p1 - p0
    t = np.clip(((ANCHORS - p0) @ d) / (d @ d), 0.0, 1.0)
    dist_probe = np.linalg.norm(ANCHORS - (p0 + t[:, None] * d), axis=1)
    reached = dist_probe <= 2.0
    eta = np.linalg.norm(ANCHORS - p0, axis=1) / (PED_SPEED + 0.01)
    poly = 0.0667 * eta**3 - 0.3 * eta**2 + 0.0333 * eta + 1.0
    dyn = np.where(reached, np.where(eta <= 3.0, poly, 0.5), 0.0)
    total = np.minimum(base_u8 / 255.0 + dyn, 1.0)
    return np.round(total * 255).astype(int), np.where(reached, eta, np.inf)


# --------------------------------------------------------------------------- the main output
def test_one_riskmap_and_one_path_for_the_icv(baseline):
    core = CloudCore(SC)
    feed(core, pedestrian_list(), icv_seen_by_rsu1(), icv_state(), icv_intent())
    out = core.tick(NOW)
    risk, paths = by_type(out)
    assert len(risk) == 1 and len(paths) == 1
    key, rm = risk[0]
    assert key == f"vrc/{SITE}/cloud/risk"
    assert rm.layout_id == SC.site.layout_id
    assert len(rm.risk) == len(ANCHORS) == SC.site.n_anchors and len(rm.eta) == len(ANCHORS)
    assert rm.stamp_ns == NOW
    assert rm.horizon_s == pytest.approx(3.0)
    assert rm.input_stamps == {"rsu/rsu-2": NOW - int(PED_AGE_S * S), "rsu/rsu-1": NOW, "veh/icv-1": NOW}

    r, e = risk_u8(rm), eta_u8(rm)
    dist = np.linalg.norm(ANCHORS - PED_NOW, axis=1)
    near = dist <= 2.0  # the anchor under the pedestrian and its neighbours 1.75-1.9 m away
    assert near.sum() >= 4
    assert (r[near] >= 0.6 * 255).all()
    assert r[np.argmin(dist)] == 255  # the pedestrian stands on this anchor: ETA 0, risk 1
    far = dist > 10.0
    assert (r[far] == baseline[far]).all()  # nothing but the static layer far away
    assert (e[far] == 255).all()
    # ego removed: nothing dynamic around the ICV although rsu-1 detected it
    assert core.counters["egos_removed"] == 1
    around_icv = np.linalg.norm(ANCHORS - ICV_XY, axis=1) < 8.0
    assert around_icv.any() and (e[around_icv] == 255).all()


def test_riskmap_matches_the_formula_written_out(baseline):
    core = CloudCore(SC)
    feed(core, pedestrian_list())
    (_, rm), = by_type(core.tick(NOW))[0]
    want_r, want_eta = expected_pedestrian_risk(baseline)
    got_r = risk_u8(rm)
    assert np.abs(got_r - want_r).max() <= 1
    got_e = eta_u8(rm)
    reached = np.isfinite(want_eta)
    assert (got_e[~reached] == 255).all()
    want_e = np.minimum(np.round(want_eta[reached] * 10), 254)
    assert np.abs(got_e[reached] - want_e).max() <= 1
    assert reached.sum() > 5


def test_path_starts_at_the_icv_and_is_for_it():
    core = CloudCore(SC)
    feed(core, pedestrian_list(), icv_state(), icv_intent())
    (key, pp), = by_type(core.tick(NOW))[1]
    assert key == f"vrc/{SITE}/veh/icv-1/path"
    assert pp.vehicle_id == "icv-1" and pp.route_id == "W-left" and pp.layout_id == SC.site.layout_id
    pts = pp.points_array()
    assert len(pts) >= 2 and len(pp.speed_array()) == len(pts)
    assert np.linalg.norm(pts[0] - ICV_XY) < 0.5
    assert pts[1][0] > pts[0][0]  # heads east, into the box
    assert pp.stamp_ns == NOW and pp.valid_until_ns == NOW + S
    assert (pp.speed_array() >= 0).all() and pp.speed_array().max() <= 8.0 + 1e-3


def test_path_follows_a_stale_state_no_more():
    core = CloudCore(SC)
    feed(core, icv_state(stamp_ns=NOW - 2 * S), icv_intent())
    risk, paths = by_type(core.tick(NOW))
    assert len(risk) == 1 and paths == []


def test_no_path_without_an_intention():
    core = CloudCore(SC)
    feed(core, pedestrian_list(), icv_state())
    risk, paths = by_type(core.tick(NOW))
    assert len(risk) == 1 and paths == []
    assert core.counters["plans"] == 0


def test_no_input_at_all_still_gives_a_riskmap(baseline):
    core = CloudCore(SC)
    out = core.tick(NOW)
    assert len(out) == 1 and isinstance(out[0][1], RiskMap)
    assert out[0][1].input_stamps == {}


# --------------------------------------------------------------------------- input age
def test_detections_older_than_max_input_age_are_ignored_and_counted(baseline):
    core = CloudCore(SC)
    assert core.cfg.max_input_age_s == pytest.approx(1.0)
    feed(core, pedestrian_list(stamp_ns=NOW - int(1.2 * S)))
    (_, rm), = by_type(core.tick(NOW))[0]
    assert (risk_u8(rm) == baseline).all() and (eta_u8(rm) == 255).all()
    assert core.counters["stale_inputs"] == 1
    assert rm.input_stamps == {}


def test_detections_just_within_max_input_age_are_used(baseline):
    core = CloudCore(SC)
    feed(core, pedestrian_list(stamp_ns=NOW - int(0.9 * S)))
    (_, rm), = by_type(core.tick(NOW))[0]
    assert core.counters["stale_inputs"] == 0
    assert risk_u8(rm)[np.argmin(np.linalg.norm(ANCHORS - PED_NOW, axis=1))] == 255


def test_max_input_age_comes_from_the_config(baseline):
    core = CloudCore(SC, cfg=CloudConfig.from_dict({"max_input_age_s": 0.1}))
    feed(core, pedestrian_list(stamp_ns=NOW - int(0.2 * S)))
    (_, rm), = by_type(core.tick(NOW))[0]
    assert (risk_u8(rm) == baseline).all()
    assert core.counters["stale_inputs"] == 1


def test_stamps_from_the_future_beyond_clock_skew_are_ignored_and_counted(baseline):
    core = CloudCore(SC)
    future = NOW + int(0.6 * S)
    feed(core, pedestrian_list(stamp_ns=future), icv_state(stamp_ns=future), icv_intent(stamp_ns=future))
    assert core.counters["future_inputs"] == 3
    risk, paths = by_type(core.tick(NOW))
    (_, rm), = risk
    assert (risk_u8(rm) == baseline).all() and (eta_u8(rm) == 255).all()
    assert paths == []
    assert rm.input_stamps == {}


def test_stamps_slightly_in_the_future_are_accepted():
    core = CloudCore(SC)
    soon = NOW + int(0.4 * S)
    feed(core, icv_state(stamp_ns=soon), icv_intent(stamp_ns=soon))
    assert core.counters["future_inputs"] == 0
    assert len(by_type(core.tick(NOW))[1]) == 1


# --------------------------------------------------------------------------- config
def test_cloud_config_from_dict_rejects_unknown_keys():
    with pytest.raises(ConfigError, match="bogus"):
        CloudConfig.from_dict({"bogus": 1.0})
    with pytest.raises(ConfigError):
        CloudConfig.from_dict({"risk": {"nope": 1.0}})
    with pytest.raises(ConfigError):
        CloudConfig.from_dict({"planner": {"nope": 1.0}})


@pytest.mark.parametrize("value", [0, -1.0, float("nan"), float("inf"), True, "10"])
def test_cloud_config_from_dict_rejects_bad_values(value):
    with pytest.raises(ConfigError, match="rate_hz"):
        CloudConfig.from_dict({"rate_hz": value})


def test_cloud_config_from_dict_takes_known_keys():
    cfg = CloudConfig.from_dict({"rate_hz": 5, "gate_m": 1.5, "risk": {"horizon_s": 2.0}})
    assert cfg.rate_hz == 5.0 and cfg.gate_m == 1.5 and cfg.risk.horizon_s == 2.0
    assert cfg.max_input_age_s == 1.0 and cfg.clock_skew_s == 0.5
    assert CloudCore(SC, cfg=cfg).tick_period_ns == 200_000_000


# --------------------------------------------------------------------------- SiteMap
def test_site_map_round_trips_through_the_codec():
    core = CloudCore(SC)
    msg = core.site_map(NOW)
    back = decode(msg.encode(), expect=SiteMap)
    assert isinstance(back, SiteMap)
    assert back.site == SITE and back.layout_id == SC.site.layout_id and back.stamp_ns == NOW
    assert back.origin_lat_deg == pytest.approx(31.2304) and back.origin_lon_deg == pytest.approx(121.4737)
    assert back.resolution_m == pytest.approx(1.9)
    assert np.allclose(back.anchors_array(), ANCHORS, atol=1e-4)
    assert {r.route_id for r in back.routes} == set(SC.site.routes)
    w_left = next(r for r in back.routes if r.route_id == "W-left")
    route = SC.site.route("W", "left")
    nodes = np.frombuffer(w_left.nodes, dtype="<i4").reshape(w_left.rows, w_left.cols)
    assert (nodes == route.nodes).all()
    assert np.frombuffer(w_left.preset, dtype=np.uint8).reshape(w_left.rows, w_left.cols).astype(bool).tolist() \
        == route.preset.tolist()
    assert len(back.static) == len(SC.site.static)
    assert back.params["lane_width_m"] == 3.5 and back.params["lanes_per_approach"] == 2.0
    assert back == msg


def test_subscriptions_cover_the_four_inputs():
    subs = CloudCore(SC).subscriptions()
    assert sorted(subs) == sorted([f"vrc/{SITE}/rsu/*/objects", f"vrc/{SITE}/veh/*/state", f"vrc/{SITE}/veh/*/intent",
                                   f"vrc/{SITE}/rsu/*/signal"])


def test_rate_gives_the_tick_period():
    assert CloudCore(SC).tick_period_ns == 100_000_000


def test_pedestrian_heading_west_risk_is_ahead_not_behind(baseline):
    """The probe runs 3 s ahead (west): an anchor 3.5 m west is reached, 3.5 m east is not."""
    core = CloudCore(SC)
    feed(core, pedestrian_list())
    (_, rm), = by_type(core.tick(NOW))[0]
    e = eta_u8(rm)
    west = int(np.argmin(np.linalg.norm(ANCHORS - (PED_NOW + [-3.5, 0.0]), axis=1)))
    east = int(np.argmin(np.linalg.norm(ANCHORS - (PED_NOW + [3.5, 0.0]), axis=1)))
    assert math.isclose(ANCHORS[west][0], -3.5) and math.isclose(ANCHORS[east][0], 3.5)
    assert e[west] == round(3.5 / (PED_SPEED + 0.01) * 10)
    assert e[east] == 255


# --------------------------------------------------------------------------- the ICV's own detection
def test_the_parked_truck_stays_in_the_riskmap_while_a_late_icv_passes_it():
    """Variant 5 of the collision-probability draw, scheme 3, 500 ms vehicle-cloud latency: the
    ICV's state reaches the cloud 0.5 s late while it brakes past the truck parked beside its lane
    (centre 3.5 m from the lane's middle). Ego removal's gate, grown for the stale state, once
    reached the truck and removed it: every RiskMap from 2.6 s to 3.5 s had risk 0 on the truck's
    anchors although rsu-1 reported it in every frame. Every RiskMap built on an rsu-1 frame that
    holds the truck must show it."""
    from vrc import experiment as E
    from vrc.sim import T0_NS, run_virtual

    base = E.load_base()
    v = E.draw_variants(200, int(base.get("seed", 0)))[5]
    sc = parse_scenario(E.variant_table(base, 3, v))
    truck = next(a for a in sc.actors if a.cls == "truck").state_at(0.0)
    res = run_virtual(sc, links=E.links_for(500.0, 0.0), seed=v.seed, lead_s=E.LEAD_S, duration_s=4.0,
                      record=True)
    seen = {m.stamp_ns for _, k, p in res.published if k == keys.rsu_objects(sc.site_id, "rsu-1")
            for m in [decode(p)] if any(o.cls == "truck" for o in m.objects)}
    rel = sc.site.anchors - (truck.x, truck.y)
    c, s_ = math.cos(truck.yaw), math.sin(truck.yaw)
    on_truck = ((np.abs(rel[:, 0] * c + rel[:, 1] * s_) <= truck.length / 2)
                & (np.abs(-rel[:, 0] * s_ + rel[:, 1] * c) <= truck.width / 2))
    assert on_truck.any()
    maps = [decode(p) for _, k, p in res.published if k == keys.cloud_risk(sc.site_id)]
    checked = [m for m in maps if m.input_stamps.get("rsu/rsu-1") in seen and m.stamp_ns >= T0_NS + 2 * S]
    assert len(checked) >= 10  # the frames of the pass (2 s to 4 s), rsu-1 seeing the truck in them
    lost = [round((m.stamp_ns - T0_NS) / S, 2) for m in checked if risk_u8(m)[on_truck].max() == 0]
    assert lost == []


def _event_cloud_cycles(vehicle_phase_ms: float) -> list[float]:
    """The phases [ms after each 100 ms frame instant] of an event-driven cloud's cycles under
    its runner, in virtual time, over 2 s: both units' frames arrive 4 ms after each instant,
    icv-1's state ``vehicle_phase_ms`` after it, and the first cycle runs 58 ms after an instant
    (as after a stalled host), so the next frames come 46 ms after it, within the 50 ms minimum
    interval between cycles."""
    from common.clock import VirtualClock
    from common.link import LinkTable
    from runtime.bus import VirtualBus
    from runtime.runner import AgentRunner

    ms = 1_000_000
    core = CloudCore(SC, cfg=CloudConfig.from_dict({"cycle": "event"}))
    cycles: list[int] = []
    tick = core.tick
    core.tick = lambda now: (cycles.append(now), tick(now))[1]
    clock = VirtualClock(NOW)
    r = AgentRunner(core, VirtualBus(), clock, LinkTable("cloud", {}), declare_alive=False)
    r.start()
    arrivals = []
    for k in range(1, 21):
        t = NOW + k * 100 * ms
        arrivals += [(t + 4 * ms, keys.rsu_objects(SITE, "rsu-1"), icv_seen_by_rsu1(t)),
                     (t + 4 * ms, keys.rsu_objects(SITE, "rsu-2"), pedestrian_list(t)),
                     (t + int(vehicle_phase_ms * ms), keys.veh_state(SITE, "icv-1"), icv_state(t))]
    arrivals.sort(key=lambda a: a[0])
    clock.advance_to(NOW + 58 * ms)
    r.step()  # the first cycle, 58 ms after the instant
    for at, key, msg in arrivals:
        while r.next_event_ns() < at:  # what falls due before the next arrival (a cycle the core asked for)
            clock.advance_to(max(r.next_event_ns(), clock.now_ns()))
            r.step()
        clock.advance_to(at)
        r._on_sample(key, msg.encode())
        r.step()
    return [((c - NOW) % (100 * ms)) / ms for c in cycles[1:]]


def test_an_event_cycle_held_back_by_the_minimum_interval_runs_when_it_ends():
    """The frames that came within the minimum interval after a late cycle are cycled on when
    the interval ends, not when the next message (the vehicle's state) arrives: the cycles
    come back to the frames' phase at once, and do not lock onto the vehicle's."""
    phases = _event_cloud_cycles(vehicle_phase_ms=60)
    assert phases[0] == pytest.approx(8.0)  # 58 + 50 ms: the end of the interval
    assert all(p == pytest.approx(4.0) for p in phases[1:]), phases  # then as each set of frames comes in
