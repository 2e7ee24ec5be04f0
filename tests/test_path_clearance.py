"""The vehicle's own check of the cloud's path (vehicle_agent/clearance.py, (d) in
vehicle_agent/core.py): the memory of standing objects, the clearance to their boxes, and a
variant of the collision-probability experiment that scheme 3 lost at 500 ms before the
check: its stale path swerved into the parked truck, which onboard sensing alone passes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cloud_agent import fusion
from common.geometry import Polyline
from common.scenario import ActorState, parse_scenario
from vehicle_agent.clearance import StandingObjects, path_stretch
from vrc import experiment as E
from vrc.sim import run_virtual

BASE = E.load_base()
TRUCK = ActorState("truck-1", "truck", -91.0, -5.25, 0.0, 0.0, 10.0, 2.5)


def test_clearance_is_the_distance_to_the_box_not_to_its_corners():
    m = StandingObjects(forget_m=50.0)
    m.update([TRUCK], -100.0, -1.75)
    # beside the middle of its long side, 5 m from every corner: 2.25 m from the side
    assert m.clearance(np.array([[-91.0, -1.75]])) == pytest.approx(2.25)
    assert m.clearance(np.array([[-91.0, -5.0]])) == 0.0  # inside
    assert m.clearance(np.array([[-84.0, -4.0]])) == pytest.approx(2.0)  # off its front end
    assert m.clearance(np.zeros((0, 2))) == math.inf


def test_memory_keeps_standing_objects_only_and_forgets_far_or_moving_ones():
    m = StandingObjects(forget_m=50.0)
    ped = ActorState("ped-1", "pedestrian", -85.0, -5.0, 0.0, 0.0, 0.6, 0.6)
    car = ActorState("car-1", "car", -60.0, 1.75, math.pi, 8.0, 4.5, 1.8)
    m.update([TRUCK, ped, car], -100.0, -1.75)
    assert set(m.boxes) == {"truck-1"}  # not the pedestrian (they walk off unseen), not a moving car
    m.update([], -80.0, -1.75)
    assert set(m.boxes) == {"truck-1"}  # out of view now, still remembered
    m.update([ActorState("truck-1", "truck", -91.0, -5.25, 0.0, 2.0, 10.0, 2.5)], -80.0, -1.75)
    assert m.boxes == {}  # seen moving
    m.update([TRUCK], -100.0, -1.75)
    m.update([], -30.0, -1.75)
    assert m.boxes == {}  # farther than forget_m


def test_path_stretch_samples_between_sparse_vertices():
    line = Polyline(np.array([[0.0, 0.0], [10.0, 0.0]]))
    pts = path_stretch(line, 2.0, 4.0)
    assert pts[:, 0].tolist() == [2.0, 2.5, 3.0, 3.5, 4.0] and not pts[:, 1].any()
    assert len(path_stretch(line, 12.0, 14.0)) == 0


def test_a_variant_lost_at_500_ms_ends_without_a_collision_with_scheme_3(monkeypatch):
    """Variant 5 of the shipped draw (200 variants, the scenario's seed): onboard sensing alone
    passes the truck; scheme 3 at 500 ms received a path planned from where it was 0.5 s before,
    swerving through the truck into the outer lane, drifted 0.8 m towards it and clipped its
    corner. The cloud had lost the truck: its ego removal, its gate grown for the stale state,
    took the truck for the ICV (tests/test_cloud_core.py). It keeps the truck now and no path is
    refused; against a cloud that loses it still, the vehicle refuses that path, keeps its lane
    and ends without a collision."""
    v = E.draw_variants(200, int(BASE.get("seed", 0)))[5]
    assert (v.icv_speed_mps, v.ped_shift_s) == (9.4942, -0.6905)  # the draw this test is about
    assert not E.run_variant(BASE, 1, v).collided
    sc = parse_scenario(E.variant_table(BASE, 3, v))
    res = run_virtual(sc, links=E.links_for(500.0, 0.0), seed=v.seed, lead_s=E.LEAD_S)
    veh = res.vehicle(sc.icvs[0].id)
    assert not veh["collided"], veh["collisions"]
    assert veh["refused_paths"] == 0  # the cloud's paths keep clear of the truck
    assert veh["min_gap_m"]["truck-1"] > 0.5

    keep = fusion.remove_egos

    def loses_the_truck(tracks, egos, *args):  # the cloud as it was: the truck gone while the ICV passes it
        out, n = keep(tracks, egos, *args)
        gone = [t for t in out if t.cls == "truck" and any(math.hypot(t.x - e.x, t.y - e.y) < 6.0 for e in egos)]
        return [t for t in out if t not in gone], n + len(gone)

    monkeypatch.setattr(fusion, "remove_egos", loses_the_truck)
    res = run_virtual(sc, links=E.links_for(500.0, 0.0), seed=v.seed, lead_s=E.LEAD_S)
    veh = res.vehicle(sc.icvs[0].id)
    assert not veh["collided"], veh["collisions"]
    assert veh["refused_paths"] >= 1  # the check is what saved it
    assert veh["min_gap_m"]["truck-1"] > 0.5
