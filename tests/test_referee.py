"""The referee (vrc/referee.py): every vehicle's collisions and smallest gaps against
the scenario's truth, from its states; driven directly with poses and with the
VehicleState messages a vehicle publishes.

In the built-in scenario truck-1 is parked at x 4-6.5, y 20-30 (heading north)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from common import keys
from common.geo import LocalFrame, yaw_to_heading
from common.geometry import box_corners, polygon_distance
from common.messages import RiskMap, VehicleState
from common.scenario import load_scenario
from tests.conftest import REPO
from vrc.referee import MAX_BETWEEN_S, RefereeCore

S = 1_000_000_000
T0 = 1_700_000_000 * S
DT = 0.05
SC = load_scenario("occluded-pedestrian")
FRAME = LocalFrame(SC.site_params.origin_lat_deg, SC.site_params.origin_lon_deg)
NORTH = math.pi / 2


def state(t: float, x: float, y: float, yaw: float = NORTH, length: float = 4.5, width: float = 1.8) -> VehicleState:
    lat, lon = FRAME.to_wgs84(x, y)
    return VehicleState(lat_deg=float(lat), lon_deg=float(lon), heading_deg=yaw_to_heading(yaw), speed_mps=8.0,
                        accel_mps2=0.0, length_m=length, width_m=width, mode="cooperative",
                        stamp_ns=T0 + round(t * S))


def feed(ref: RefereeCore, vid: str, *states: VehicleState):
    key = keys.veh_state(SC.site_id, vid)
    return [ref.on_message(key, st, st.stamp_ns) for st in states]


def passing(x: float, dt: float = DT) -> RefereeCore:
    """A vehicle heading north at x, from 5.75 m before truck-1 to 5.75 m past it
    within one tick: both of its states are clear of the truck."""
    ref = RefereeCore(SC, T0)
    assert feed(ref, "icv-1", state(1.0, x, 12.0), state(1.0 + dt, x, 38.0)) == [None, None]
    return ref


def test_contact_between_two_states_is_a_collision():
    v = passing(5.25).verdict("icv-1")
    assert v["collided"] is True and set(v["collisions"]) == {"truck-1"}
    # the front reaches y 20 after 5.75 of 26 m (11 ms): contact at the first sub-step (< 5 ms) past it
    assert 1.011 < v["collisions"]["truck-1"] <= 1.016
    assert v["min_gap_m"]["truck-1"] == 0.0


def test_passing_alongside_between_two_states_is_not():
    v = passing(0.0).verdict("icv-1")  # 4 m to the truck's side: 3.1 m between the footprints
    assert v["collided"] is False and v["collisions"] == {}
    assert v["min_gap_m"]["truck-1"] == pytest.approx(3.1, abs=1e-3)
    assert v["min_gap_pedestrians_m"] == {"ped-1": v["min_gap_m"]["ped-1"]}


def test_states_too_far_apart_are_not_interpolated():
    """A vehicle killed and restarted: its last state before and first after are not
    one drive, and the truck between them is not a collision."""
    ref = passing(5.25, dt=MAX_BETWEEN_S + 0.05)
    v = ref.verdict("icv-1")
    assert v["collided"] is False
    assert v["min_gap_m"]["truck-1"] == pytest.approx(20.0 - 12.0 - 2.25, abs=1e-3)
    assert ref.summary()["not_interpolated"] == {"icv-1": 1}
    assert passing(5.25, dt=MAX_BETWEEN_S - 0.05).verdict("icv-1")["collided"] is True  # just within: checked


def test_contact_at_a_state_is_a_collision_at_its_time():
    ref = RefereeCore(SC, T0)
    feed(ref, "icv-1", state(2.0, 5.25, 10.0), state(2.05, 5.25, 18.0))  # front at 20.25: inside
    assert ref.verdict("icv-1")["collisions"] == {"truck-1": 2.05}


def test_gaps_are_polygon_distances_to_every_actor_over_random_poses():
    rng = np.random.default_rng(8)
    ref = RefereeCore(SC, T0)
    for k in range(300):
        t = float(rng.uniform(0, 20))
        x, y, yaw = rng.uniform(-30, 30), rng.uniform(-30, 60), rng.uniform(-math.pi, math.pi)
        length, width = rng.uniform(2, 12), rng.uniform(1, 3)
        ref.measure(f"v{k}", t, x, y, yaw, length, width)
        gaps = ref.tracks[f"v{k}"].last[3]
        mine = box_corners(x, y, yaw, length, width)
        want = [polygon_distance(mine, box_corners(a.x, a.y, a.yaw, a.length, a.width)) for a in SC.truth(t)]
        assert np.abs(gaps - want).max() < 1e-9
        assert np.array_equal(gaps == 0.0, np.array(want) == 0.0)


def test_each_vehicle_is_scored_on_its_own():
    ref = RefereeCore(SC, T0)
    feed(ref, "icv-1", state(1.0, 5.25, 12.0))
    feed(ref, "icv-2", state(1.0, 0.0, 12.0))
    feed(ref, "icv-1", state(1.05, 5.25, 38.0))  # icv-1's previous state is its own, not icv-2's
    feed(ref, "icv-2", state(1.05, 0.0, 38.0))
    s = ref.summary()["vehicles"]
    assert s["icv-1"]["collided"] is True and s["icv-2"]["collided"] is False
    assert list(s) == ["icv-1", "icv-2"]


def test_states_before_t0_out_of_order_and_not_states_are_not_measured():
    ref = RefereeCore(SC, T0)
    assert feed(ref, "icv-1", state(-0.5, 5.25, 25.0)) == [None]  # inside the truck, but before the scene starts
    assert ref.verdict("icv-1") == {"min_gap_m": {}, "min_gap_pedestrians_m": {}, "collided": False, "collisions": {}}
    feed(ref, "icv-1", state(1.0, 0.0, 12.0))
    assert feed(ref, "icv-1", state(1.0, 5.25, 25.0), state(0.9, 5.25, 25.0)) == ["out_of_order"] * 2
    assert ref.verdict("icv-1")["collided"] is False and ref.summary()["states"] == {"icv-1": 1}
    assert ref.on_message(keys.cloud_risk(SC.site_id), RiskMap(layout_id="x", risk=b""), T0) == "not_a_state"


def test_a_vehicle_never_heard_of_is_reported_without_a_collision():
    assert RefereeCore(SC, T0).summary()["vehicles"] == {
        "icv-1": {"min_gap_m": {}, "min_gap_pedestrians_m": {}, "collided": False, "collisions": {}}}


def test_vrc_referee_has_the_agent_flags():
    res = subprocess.run([sys.executable, "-m", "vrc.cli", "referee", "--help"], cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    for flag in ("--scenario", "--connect", "--t0-ns", "--duration", "--summary"):
        assert flag in res.stdout
    bad = subprocess.run([sys.executable, "-m", "vrc.cli", "referee", "--t0-ns", "soon"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.startswith("Error: ")
