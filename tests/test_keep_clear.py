"""The junction's conflict zone (common/sitemap.conflict_interval) and the rule that
neither the cloud's planner nor the vehicle's own fallback stops there: the measured
collisions with the oncoming car-1 (a downlink outage at the start, a late start, 30 %
Gilbert-Elliott loss at 100 ms) reproduced in virtual time over seeds and outage
windows, each ending without a collision."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cloud_agent.planner import ConflictZone, Lattice, PlannerConfig, keep_clear, time_to_clear, traffic_arrival
from common import keys
from common.link import resolve_links
from common.scenario import load_scenario
from common.sitemap import arm_point, conflict_interval, lane_paths_in_box
from vehicle_agent.core import VehicleConfig, VehicleCore
from vrc import roster
from vrc.sim import T0_NS, run_virtual
from world_agent.core import script_truth

SC = load_scenario("occluded-pedestrian")
SITE = SC.site
B = SITE.params.box_half_m  # 13 m
DURATION_S = 14.0  # car-1 crosses the ICV's turn at about 10.7 s; the collisions measured were all before 12 s
GE = "delay=100ms loss=ge(0.15,0.35)"  # stationary loss 0.3 in bursts of about 3, as the live test


def lane_line(route_id: str, lane: int = 0) -> np.ndarray:
    r = SITE.routes[route_id]
    return r.xy[:, r.lane_centre_col(lane)]


def arc_length(xy: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])


def point_at(xy: np.ndarray, s: float) -> np.ndarray:
    sa = arc_length(xy)
    return np.array([np.interp(s, sa, xy[:, 0]), np.interp(s, sa, xy[:, 1])])


# --------------------------------------------------------------------------- the helper
def test_left_turn_zone_runs_from_after_the_crosswalk_to_the_box_exit():
    xy = lane_line("W-left")
    iv = conflict_interval(SITE, xy, "W")
    assert iv is not None
    enter, exit_ = point_at(xy, iv[0]), point_at(xy, iv[1])
    # it enters inside the box, past the west crosswalk (x up to -8.5), before the southbound lanes (x > -7)
    assert -B < enter[0] < -7.0 and enter[1] < 0.0
    # and leaves at the north edge, merging with the northbound straight lane it turns into
    assert exit_[1] == pytest.approx(B, abs=0.3) and exit_[0] == pytest.approx(1.75, abs=0.3)
    # the oncoming (southbound) inner lane, car-1's, is crossed inside the interval
    s = arc_length(xy)
    cross = s[np.argmin(np.abs(xy[:, 0] + 1.75) + 100 * (np.abs(xy[:, 1]) > B))]
    assert iv[0] < cross < iv[1]


def test_zone_is_none_off_the_box_and_excludes_the_own_approach():
    on_arm = arm_point("W", np.array([20.0, 40.0]), np.array([1.75, 1.75]))  # the west approach, outside the box
    assert conflict_interval(SITE, on_arm, "W") is None
    assert conflict_interval(SITE, on_arm[:1], "W") is None  # a single point has no length
    # a line straight down the west approach's inner lane: the W routes' own traffic does not count,
    # but with every route counted the W routes themselves conflict from the box edge on
    straight = lane_line("W-straight")
    own = conflict_interval(SITE, straight, "W")
    every = conflict_interval(SITE, straight, None)
    assert own is not None and every is not None and every[0] < own[0]
    assert point_at(straight, every[0])[0] == pytest.approx(-B, abs=0.3)


def test_lane_paths_start_and_end_on_the_box_edge():
    paths = lane_paths_in_box(SITE, "W")
    assert len(paths) == 9 * 1 + 3  # 3 approaches x (left, right: one lane; straight: two)
    for p in paths:
        assert np.max(np.abs(p)) <= B + 1e-6
        for end in (p[0], p[-1]):
            assert max(abs(end[0]), abs(end[1])) == pytest.approx(B)


def test_interval_is_measured_along_the_given_polyline():
    xy = lane_line("W-left")
    iv = conflict_interval(SITE, xy, "W")
    longer = np.concatenate([arm_point("W", np.array([200.0]), np.array([1.75])), xy])  # 100+ m more in front
    iv2 = conflict_interval(SITE, longer, "W")
    extra = float(np.linalg.norm(longer[1] - longer[0]))
    assert iv2[0] == pytest.approx(iv[0] + extra, abs=0.3) and iv2[1] == pytest.approx(iv[1] + extra, abs=0.3)


# --------------------------------------------------------------------------- the planner's rule
ROUTE = SITE.routes["W-left"]
ZONE = ConflictZone.of(SITE, ROUTE)
COL = ROUTE.lane_centre_col(0)
CFG = PlannerConfig()


def lattice_at(front_s: float) -> Lattice:
    """The W-left lattice, no risk, with the vehicle's front at arc length front_s of its lane."""
    centre = point_at(ROUTE.xy[:, COL], front_s - 2.25)
    return Lattice.build(ROUTE, np.zeros(SITE.n_anchors), centre, CFG)


def stopping_at(row: int, start) -> list:
    return [(r, COL) for r in range(start[0], row + 1)]


def test_planner_moves_a_stop_inside_the_zone_back_to_its_entry_before_the_vehicle_has_entered():
    a, b = ZONE.enter[COL], ZONE.exit[COL]
    s = ZONE.s[:, COL]
    lat = lattice_at(a - 15.0)
    inside = int(np.argmax(s > (a + b) / 2))
    out = keep_clear(lat, stopping_at(inside, lat.start), ZONE, CFG, speed_mps=4.0)
    assert s[out[-1][0]] <= a and s[out[-1][0]] > a - 2.5  # the last node at or before the entry


def test_planner_carries_a_stop_inside_the_zone_past_its_exit_once_the_vehicle_is_in():
    a, b = ZONE.enter[COL], ZONE.exit[COL]
    s = ZONE.s[:, COL]
    lat = lattice_at(a + 3.0)
    inside = int(np.argmax(s > a + 8.0))
    out = keep_clear(lat, stopping_at(inside, lat.start), ZONE, CFG, speed_mps=2.0)
    assert s[out[-1][0]] - 4.5 >= b  # stopped at its end, the rear is past the exit
    # too fast to stop before the entry counts as in
    lat = lattice_at(a - 2.0)
    out = keep_clear(lat, stopping_at(inside, lat.start), ZONE, CFG, speed_mps=8.0)
    assert s[out[-1][0]] - 4.5 >= b


def test_planner_yields_at_the_entry_when_oncoming_traffic_arrives_before_the_turn_is_out():
    a = ZONE.enter[COL]
    s = ZONE.s[:, COL]
    lat = lattice_at(a - 15.0)
    through = stopping_at(ROUTE.rows - 1, lat.start)  # a path to the destination
    far = np.array([[-1.75, 80.0, 0.0, -6.0, 3.8]])  # a southbound car 67 m beyond the box: 11 s away
    near = np.array([[-1.75, 30.0, 0.0, -6.0, 3.8]])  # 17 m beyond the box: there in 3 s
    assert keep_clear(lat, through, ZONE, CFG, speed_mps=5.0, movers=far) == through
    out = keep_clear(lat, through, ZONE, CFG, speed_mps=5.0, movers=near)
    assert s[out[-1][0]] <= a
    assert traffic_arrival(ROUTE.xy[(s >= a) & (s <= ZONE.exit[COL]), COL], near) < 3.5
    assert time_to_clear(5.0, 0.0) == pytest.approx(math.sqrt(2 * 5.0 / 1.5))  # still speeding up
    assert time_to_clear(20.0, 5.0) == pytest.approx(4.0)


# --------------------------------------------------------------------------- in virtual time
class LateVehicle(VehicleCore):
    """A vehicle whose process came up ``LATE_S`` after t0: nothing before that."""

    LATE_S = 0.0

    def _up(self, now_ns: int) -> bool:
        return now_ns >= T0_NS + int(self.LATE_S * 1e9)

    def tick(self, now_ns):
        return super().tick(now_ns) if self._up(now_ns) else []

    def on_message(self, key, msg, now_ns):
        if self._up(now_ns):
            super().on_message(key, msg, now_ns)


def run(seed: int, links: list[str] = (), outages: list[str] = (), late_s: float = 0.0, monkeypatch=None) -> dict:
    if late_s:
        monkeypatch.setattr(LateVehicle, "LATE_S", late_s)
        def make_late(sc, agent_id, t0_ns, seed, vehicle=None, **_options):  # the roster's vehicle, late
            cfg = VehicleConfig.from_dict({**sc.vehicle, **(vehicle or {})})
            return LateVehicle(sc, agent_id, t0_ns, cfg, seed=seed)

        late = dataclasses.replace(roster.get("veh"), core=LateVehicle, make=make_late)
        monkeypatch.setitem(roster.ROLES, "veh", late)
    res = run_virtual(SC, links=resolve_links(SC.links, "100ms", 0.0, list(links), list(outages)), seed=seed,
                      duration_s=DURATION_S)
    return res.vehicle("icv-1")


def assert_no_collision(v: dict) -> None:
    assert not v["collided"], (v["collisions"], v["mode_timeline"], v["final_xy_m"])


@pytest.mark.parametrize("x", [1, 2, 3, 4, 5, 6])
def test_downlink_outage_from_the_start(x):
    # 0-3 s and 0-4 s hit car-1 at 10.745 s and 11.345 s: back from minimal_risk, stopped in its lane
    assert_no_collision(run(7, outages=[f"cloud->veh: 0s-{x}s"]))


@pytest.mark.parametrize("seed,window", [(1, "1s-4s"), (2, "2s-5s"), (3, "3s-7s"), (4, "4s-8s"),
                                         (5, "5s-8s"), (6, "6s-9s"), (7, "1s-4s"), (8, "0s-4s")])
def test_downlink_outage_in_the_run(seed, window):
    assert_no_collision(run(seed, outages=[f"cloud->veh: {window}"]))


@pytest.mark.parametrize("seed,window", [(7, "2s-5s"), (1, "3s-6s")])
def test_uplink_outage_in_the_run(seed, window):
    # 7, 2-5 s: the cloud, without the ICV's state, left its own detection in the RiskMap; the ICV,
    # too fast to stop before the entry, braked for it and stood at the zone's edge until car-1 came
    assert_no_collision(run(seed, outages=[f"veh->cloud: {window}"]))


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5, 6, 7, 8])
def test_thirty_percent_gilbert_elliott_loss_both_ways(seed):
    assert_no_collision(run(seed, links=[f"cloud->veh: {GE}", f"veh->cloud: {GE}"]))


@pytest.mark.parametrize("late_s", [0.9, 1.5])
def test_vehicle_started_after_t0(late_s, monkeypatch):
    v = run(7, late_s=late_s, monkeypatch=monkeypatch)
    assert v["mode_timeline"][0]["t_s"] >= late_s - 0.05  # it really did start late
    assert_no_collision(v)


def test_demo_unchanged():
    v = run_virtual(SC, links=resolve_links(SC.links, "100ms", 0.0, [], [])).vehicle("icv-1")
    assert_no_collision(v)
    assert v["min_gap_pedestrians_m"]["ped-1"] == pytest.approx(3.9, abs=0.1)


# --------------------------------------------------------------------------- the vehicle's rule
def keep_clear_at(front_s: float):
    """The ICV's KeepClear and its centre (x, y) with the front at arc length front_s of its route."""
    from vehicle_agent.conflict import KeepClear

    kc = KeepClear(SITE, lane_line("W-left"), "W", 4.5, 5.0, 4.0, 2.0)
    x, y = point_at(lane_line("W-left"), front_s - 2.25)
    return kc, float(x), float(y)


def test_vehicle_before_the_zone_stops_at_its_entry_instead_of_inside():
    a, b = conflict_interval(SITE, lane_line("W-left"), "W")
    kc, x, y = keep_clear_at(a - 20.0)
    zp = kc.apply(x, y, 4.0, 8.0, sensed=[30.0], zone_stops=[25.0], soft=[22.0])
    assert zp.state == "before"
    assert zp.soft == [pytest.approx(20.0, abs=0.3)] and zp.hazards == [30.0, pytest.approx(20.0, abs=0.3)]
    assert kc.apply(x, y, 4.0, 8.0, [], [], [b + 30.0 - (a - 20.0)]).soft == [pytest.approx(b + 30.0 - a + 20.0)]
    # minimal_risk's comfortable stop (v 8: 16 m at 2 m/s2) would end inside: a stop line at the entry
    kc, x, y = keep_clear_at(a - 12.0)
    zp = kc.apply(x, y, 8.0, 0.0, [], [], [])
    assert zp.v_target == 0.0 and zp.soft == [pytest.approx(12.0, abs=0.3)]


def test_vehicle_in_the_zone_drives_out_unless_its_own_sensor_sees_a_hazard():
    a, b = conflict_interval(SITE, lane_line("W-left"), "W")
    kc, x, y = keep_clear_at(a + 4.0)
    zp = kc.apply(x, y, 2.0, 0.0, sensed=[6.0], zone_stops=[1.0], soft=[3.0])  # minimal_risk
    assert zp.state == "committed" and zp.v_target == 5.0
    assert zp.hazards == [6.0] and zp.soft == []  # the cloud's stops inside go, the sensed hazard stays
    assert not kc.predict_vehicles(x, y, 2.0)
    # a stop far beyond waits while it can be made from the exit at 60 % of the braking limit
    far = b + 40.0 - (a + 4.0)
    assert kc.apply(x, y, 5.0, 0.0, [], [far], []).hazards == []
    # rear past the exit: everything as it was
    kc, x, y = keep_clear_at(b + 5.0)
    zp = kc.apply(x, y, 2.0, 0.0, sensed=[6.0], zone_stops=[1.0], soft=[3.0])
    assert zp.state == "cleared" and zp.v_target == 0.0 and zp.hazards == [6.0, 1.0] and zp.soft == [3.0]
    assert kc.predict_vehicles(x, y, 2.0)


def test_committed_vehicle_sees_crossing_traffic_where_it_is_now():
    a, _ = conflict_interval(SITE, lane_line("W-left"), "W")
    core = VehicleCore(SC, "icv-1", T0_NS)
    x, y = point_at(lane_line("W-left"), a + 3.0 - 2.25)
    core.state = dataclasses.replace(core.state, x=float(x), y=float(y), yaw=math.radians(30.0), v=3.0)
    line = core.own_line
    s_here, _ = line.project((core.state.x, core.state.y))
    t = 9.0  # car-1 is about 15 m up the north arm, heading for the ICV's path
    now = T0_NS + int(t * 1e9)
    core.on_message(keys.world_truth(SC.site_id), script_truth(SC.actors, T0_NS, now), now)  # what it senses
    # predicted, car-1 would stop the ICV in its lane; where it is now, only the roadblock far ahead counts
    assert min(core._sensed_obstacles(line, s_here, t, True)) < 15.0
    assert min(core._sensed_obstacles(line, s_here, t, False)) > 30.0
