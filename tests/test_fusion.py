"""Fusion of roadside detections (cloud_agent/fusion.py): latency compensation,
association across roadside units, ego removal and the conversion to hazards.

Every input is a real ObjectList / VehicleState in WGS84, built with the site's
LocalFrame; expected positions are worked out by hand in the local frame.
"""

from __future__ import annotations

import math

import pytest

from cloud_agent import fusion
from cloud_agent.risk import Hazard
from common.geo import LocalFrame
from common.messages import DetectedObject, ObjectList, VehicleState

FRAME = LocalFrame(31.2304, 121.4737)
NOW = 1_700_000_000 * 1_000_000_000
S = 1_000_000_000
TOL = 1e-3  # m; the WGS84 round trip is exact to well under a millimetre


def obj(x, y, *, cls="car", heading=90.0, speed=0.0, length=4.5, width=1.8, obj_id=1) -> DetectedObject:
    lat, lon = FRAME.to_wgs84(x, y)
    return DetectedObject(obj_id=obj_id, cls=cls, lat_deg=float(lat), lon_deg=float(lon), heading_deg=heading,
                          speed_mps=speed, length_m=length, width_m=width)


def olist(source: str, *objects: DetectedObject, stamp_ns: int = NOW) -> ObjectList:
    return ObjectList(objects=list(objects), source=source, stamp_ns=stamp_ns, range_m=70.0)


def vstate(x, y, *, heading=90.0, speed=0.0, stamp_ns=NOW, source="icv-1") -> VehicleState:
    lat, lon = FRAME.to_wgs84(x, y)
    return VehicleState(lat_deg=float(lat), lon_deg=float(lon), heading_deg=heading, speed_mps=speed,
                        length_m=4.5, width_m=1.8, source=source, stamp_ns=stamp_ns)


def tracks_of(*lists: ObjectList, now: int = NOW) -> list[fusion.Track]:
    return [t for m in lists for t in fusion.detections_at(FRAME, m, now)]


# --------------------------------------------------------------------------- latency compensation
def test_detection_half_a_second_old_at_10_mps_east_is_5_m_further_east():
    m = olist("rsu-1", obj(10.0, 20.0, heading=90.0, speed=10.0), stamp_ns=NOW - S // 2)
    (t,) = fusion.detections_at(FRAME, m, NOW)
    assert t.x == pytest.approx(15.0, abs=TOL)
    assert t.y == pytest.approx(20.0, abs=TOL)
    assert t.speed == pytest.approx(10.0)
    assert t.yaw == pytest.approx(0.0, abs=1e-9)  # east
    assert t.sources == ("rsu-1",)


@pytest.mark.parametrize("heading, dx, dy", [
    (0.0, 0.0, 5.0),                                   # north
    (180.0, 0.0, -5.0),                                # south
    (270.0, -5.0, 0.0),                                # west
    (45.0, 5 / math.sqrt(2), 5 / math.sqrt(2)),        # north-east
])
def test_prediction_follows_the_compass_heading(heading, dx, dy):
    m = olist("rsu-1", obj(-3.0, 7.0, heading=heading, speed=10.0), stamp_ns=NOW - S // 2)
    (t,) = fusion.detections_at(FRAME, m, NOW)
    assert (t.x, t.y) == (pytest.approx(-3.0 + dx, abs=TOL), pytest.approx(7.0 + dy, abs=TOL))


def test_fresh_or_stationary_detections_stay_put():
    fresh = olist("rsu-1", obj(1.0, 2.0, speed=10.0), stamp_ns=NOW)
    still = olist("rsu-1", obj(1.0, 2.0, speed=0.0), stamp_ns=NOW - 2 * S)
    for m in (fresh, still):
        (t,) = fusion.detections_at(FRAME, m, NOW)
        assert (t.x, t.y) == (pytest.approx(1.0, abs=TOL), pytest.approx(2.0, abs=TOL))


def test_detection_keeps_class_size_and_source():
    m = olist("rsu-2", obj(0.0, 30.0, cls="pedestrian", heading=270.0, speed=1.4, length=0.6, width=0.5))
    (t,) = fusion.detections_at(FRAME, m, NOW)
    assert (t.cls, t.length, t.width, t.sources) == ("pedestrian", 0.6, 0.5, ("rsu-2",))
    assert t.yaw == pytest.approx(math.pi, abs=1e-9) or t.yaw == pytest.approx(-math.pi, abs=1e-9)


# --------------------------------------------------------------------------- association
def test_same_object_from_two_units_is_one_averaged_track():
    a = olist("rsu-1", obj(10.0, 0.0, speed=4.0))
    b = olist("rsu-2", obj(11.0, 0.5, speed=6.0))
    (t,) = fusion.associate(tracks_of(a, b))
    assert t.x == pytest.approx(10.5, abs=TOL)
    assert t.y == pytest.approx(0.25, abs=TOL)
    assert t.speed == pytest.approx(5.0)
    assert sorted(t.sources) == ["rsu-1", "rsu-2"]


def test_association_after_latency_compensation():
    # rsu-1 saw the car 0.2 s ago at x=8, rsu-2 just now at x=10: both are x=10 now.
    a = olist("rsu-1", obj(8.0, 0.0, speed=10.0), stamp_ns=NOW - S // 5)
    b = olist("rsu-2", obj(10.0, 0.0, speed=10.0), stamp_ns=NOW)
    (t,) = fusion.associate(tracks_of(a, b))
    assert t.x == pytest.approx(10.0, abs=TOL)


def test_three_units_average_over_all_three():
    ms = [olist(f"rsu-{i}", obj(x, y, cls="pedestrian", length=0.6, width=0.6))
          for i, (x, y) in enumerate([(0.0, 0.0), (0.6, 0.0), (0.0, 0.9)])]
    (t,) = fusion.associate(tracks_of(*ms))
    assert (t.x, t.y) == (pytest.approx(0.2, abs=TOL), pytest.approx(0.3, abs=TOL))
    assert len(t.sources) == 3


def test_merged_track_keeps_the_larger_footprint():
    a = olist("rsu-1", obj(0.0, 0.0, cls="car", length=4.5, width=1.8))
    b = olist("rsu-2", obj(1.0, 0.0, cls="truck", length=10.0, width=2.5))
    (t,) = fusion.associate(tracks_of(a, b))
    assert (t.length, t.width, t.cls) == (10.0, 2.5, "truck")


def test_headings_are_averaged_on_the_circle():
    # 350 deg and 10 deg average to north (0 deg), not to south (180 deg)
    a = olist("rsu-1", obj(0.0, 0.0, heading=350.0, speed=5.0))
    b = olist("rsu-2", obj(0.5, 0.0, heading=10.0, speed=5.0))
    (t,) = fusion.associate(tracks_of(a, b))
    assert t.yaw == pytest.approx(math.pi / 2, abs=1e-6)


def test_pedestrian_and_car_one_metre_apart_are_not_merged():
    a = olist("rsu-1", obj(0.0, 0.0, cls="pedestrian", length=0.6, width=0.6))
    b = olist("rsu-2", obj(1.0, 0.0, cls="car"))
    out = fusion.associate(tracks_of(a, b))
    assert sorted(t.cls for t in out) == ["car", "pedestrian"]
    ped = next(t for t in out if t.cls == "pedestrian")
    assert (ped.x, ped.y) == (pytest.approx(0.0, abs=TOL), pytest.approx(0.0, abs=TOL))


def test_two_detections_of_the_same_source_are_not_merged():
    m = olist("rsu-1", obj(0.0, 0.0, obj_id=1), obj(1.0, 0.0, obj_id=2))
    out = fusion.associate(tracks_of(m))
    assert sorted(round(t.x, 3) for t in out) == [0.0, 1.0]


def test_detections_beyond_the_gate_are_not_merged():
    a = olist("rsu-1", obj(0.0, 0.0))
    b = olist("rsu-2", obj(2.5, 0.0))
    assert len(fusion.associate(tracks_of(a, b), gate_m=2.0)) == 2
    assert len(fusion.associate(tracks_of(a, b), gate_m=3.0)) == 1


def test_a_second_unit_joins_the_nearest_of_two_close_objects():
    # rsu-1 sees two cars 1.5 m apart; rsu-2 sees one of them, 0.1 m off the second
    a = olist("rsu-1", obj(0.0, 0.0, obj_id=1), obj(1.5, 0.0, obj_id=2))
    b = olist("rsu-2", obj(1.4, 0.0))
    out = sorted(fusion.associate(tracks_of(a, b)), key=lambda t: t.x)
    assert len(out) == 2
    assert out[0].x == pytest.approx(0.0, abs=TOL) and out[0].sources == ("rsu-1",)
    assert out[1].x == pytest.approx(1.45, abs=TOL) and sorted(out[1].sources) == ["rsu-1", "rsu-2"]


def test_no_detections_no_tracks():
    assert fusion.associate([]) == []


# --------------------------------------------------------------------------- ego removal
def test_car_detection_within_ego_gate_of_a_vehicle_state_is_removed_pedestrian_kept():
    ego = fusion.vehicle_at(FRAME, vstate(-20.0, -1.75), NOW)
    dets = fusion.associate(tracks_of(
        olist("rsu-1", obj(-18.0, -1.0, cls="car"),  # 2.14 m from the ego: the ego itself
              obj(-20.0, -1.75, cls="pedestrian", length=0.6, width=0.6, obj_id=2),
              obj(-10.0, -1.75, cls="car", obj_id=3)),  # another car, 10 m ahead
    ))
    hazards, removed = fusion.remove_egos(dets, [ego])
    assert removed == 1
    assert sorted((t.cls, round(t.x, 2)) for t in hazards) == [("car", -10.0), ("pedestrian", -20.0)]


def test_vehicle_classes_other_than_car_are_removed_too_but_not_cyclists():
    ego = fusion.vehicle_at(FRAME, vstate(0.0, 0.0), NOW)
    dets = tracks_of(olist("rsu-1", obj(1.0, 0.0, cls="unknown"), obj(0.0, 1.0, cls="cyclist", obj_id=2)))
    hazards, removed = fusion.remove_egos(dets, [ego])
    assert removed == 1
    assert [t.cls for t in hazards] == ["cyclist"]


def test_car_just_outside_the_ego_gate_is_kept():
    ego = fusion.vehicle_at(FRAME, vstate(0.0, 0.0), NOW)
    dets = tracks_of(olist("rsu-1", obj(2.6, 0.0)))
    hazards, removed = fusion.remove_egos(dets, [ego], gate_m=2.5)
    assert removed == 0 and len(hazards) == 1


def test_ego_is_matched_at_its_predicted_position():
    # the VehicleState is 0.5 s old at 10 m/s east: the ICV is at x=5 now
    ego = fusion.vehicle_at(FRAME, vstate(0.0, 0.0, speed=10.0, stamp_ns=NOW - S // 2), NOW)
    assert (ego.x, ego.y) == (pytest.approx(5.0, abs=TOL), pytest.approx(0.0, abs=TOL))
    assert ego.sources == ("icv-1",)
    at_now = tracks_of(olist("rsu-1", obj(5.0, 0.0, speed=10.0)))
    at_old = tracks_of(olist("rsu-1", obj(0.0, 0.0, speed=0.0)))
    assert fusion.remove_egos(at_now, [ego])[1] == 1
    assert fusion.remove_egos(at_old, [ego])[1] == 0


def test_no_egos_removes_nothing():
    dets = tracks_of(olist("rsu-1", obj(0.0, 0.0)))
    assert fusion.remove_egos(dets, []) == (dets, 0)


# --------------------------------------------------------------------------- hazards
def test_to_hazards_copies_every_field():
    m = olist("rsu-2", obj(3.0, 4.0, cls="pedestrian", heading=270.0, speed=1.4, length=0.6, width=0.5),
              obj(-7.0, 1.0, cls="truck", heading=0.0, speed=0.0, length=10.0, width=2.5, obj_id=2))
    hz = fusion.to_hazards(tracks_of(m))
    assert all(isinstance(h, Hazard) for h in hz)
    ped, truck = hz
    assert (ped.x_m, ped.y_m) == (pytest.approx(3.0, abs=TOL), pytest.approx(4.0, abs=TOL))
    assert abs(abs(ped.yaw_rad) - math.pi) < 1e-9
    assert (ped.speed_mps, ped.length_m, ped.width_m, ped.cls) == (1.4, 0.6, 0.5, "pedestrian")
    assert (truck.x_m, truck.y_m) == (pytest.approx(-7.0, abs=TOL), pytest.approx(1.0, abs=TOL))
    assert truck.yaw_rad == pytest.approx(math.pi / 2)
    assert (truck.speed_mps, truck.length_m, truck.width_m, truck.cls) == (0.0, 10.0, 2.5, "truck")
    assert fusion.to_hazards([]) == []


def _car(x: float, y: float, speed: float = 0.0, src: str = "rsu-1") -> fusion.Track:
    return fusion.Track(x, y, 0.0, speed, 4.5, 1.8, "car", (src,))


def test_ego_gate_grows_with_the_age_of_its_state():
    """A state 0.5 s old at 8 m/s may be 2 m off: its own detection 4 m away still goes,
    but only the nearest one; with a fresh state nothing beyond 2.5 m goes."""
    ego = _car(0.0, 0.0, speed=8.0, src="icv-1")
    own, other = _car(4.0, 0.0, speed=8.0), _car(-4.2, 0.0, speed=8.0)  # cars in its lane, at its speed
    kept, removed = fusion.remove_egos([own, other], [ego], 2.5, [0.5])  # gate 2.5 + 0.5 * 8 * 0.5 = 4.5 m
    assert removed == 1 and kept == [other]
    kept, removed = fusion.remove_egos([own, other], [ego], 2.5, [0.0])
    assert removed == 0 and kept == [own, other]
    kept, removed = fusion.remove_egos([_car(4.6, 0.0, speed=8.0)], [ego], 2.5, [0.5])  # beyond 4.5 m: a hazard
    assert removed == 0


def _truck(x: float, y: float) -> fusion.Track:
    return fusion.Track(x, y, 0.0, 0.0, 10.0, 2.5, "truck", ("rsu-1",))


def test_a_stale_ego_state_never_takes_the_parked_truck_beside_its_lane():
    """Two cloud frames of a run at 500 ms (the ICV's state 0.525 s old, the ICV braking past
    a truck parked beside its lane, 3.5 m from the lane's middle). In the first roadside unit
    rsu-1 did not report the ICV; in the second it did, and it went in the fixed gate. The
    grown gate (2.5 + 0.5 * v * 0.525 m, 4.6 m) reached the truck's centre both times, and it
    went too: the RiskMap lost the truck and the path was planned through it."""
    truck = _truck(-90.93, -5.26)
    ego = fusion.Track(-93.54, -1.75, 0.0, 7.89, 4.5, 1.8, "car", ("icv-1",))
    assert math.hypot(truck.x - ego.x, truck.y - ego.y) < 2.5 + 0.5 * 7.89 * 0.525  # within the grown gate
    assert fusion.remove_egos([truck], [ego], 2.5, [0.525]) == ([truck], 0)
    truck = _truck(-91.00, -5.44)
    ego = fusion.Track(-92.98, -1.75, 0.0, 7.49, 4.5, 1.8, "car", ("icv-1",))
    own = fusion.Track(-93.38, -1.66, 0.0, 5.49, 4.5, 1.8, "car", ("rsu-1",))  # slower: it has braked since
    assert fusion.remove_egos([truck, own], [ego], 2.5, [0.525]) == ([truck], 1)


def test_a_detection_unlike_the_ego_in_size_or_speed_is_not_the_ego():
    ego = fusion.Track(0.0, 0.0, 0.0, 8.0, 4.5, 1.8, "car", ("icv-1",))
    assert fusion.could_be_ego(_car(1.0, 0.0, speed=7.0), ego)
    assert not fusion.could_be_ego(fusion.Track(1.0, 0.0, 0.0, 8.0, 10.0, 2.5, "truck", ("rsu-1",)), ego)  # size
    assert not fusion.could_be_ego(_car(1.0, 0.0, speed=0.0), ego)  # standing while the ICV drives at 8 m/s
    assert fusion.could_be_ego(_car(1.0, 0.0, speed=0.0), ego, age_s=1.0)  # ... unless it may have stopped since
    assert fusion.could_be_ego(fusion.Track(1.0, 0.0, 0.0, 8.0, 0.0, 0.0, "unknown", ("rsu-1",)), ego)  # no size
    ped = fusion.Track(0.5, 0.0, 0.0, 8.0, 0.6, 0.6, "pedestrian", ("rsu-1",))
    assert not fusion.could_be_ego(ped, ego)
    assert fusion.remove_egos([_truck(1.0, 0.0)], [ego]) == ([_truck(1.0, 0.0)], 0)  # in the fixed gate too
    oncoming = fusion.Track(1.0, 3.5, math.pi, 8.0, 4.5, 1.8, "car", ("rsu-1",))
    assert not fusion.could_be_ego(oncoming, ego, age_s=0.5)  # its size and speed, the other way
    assert fusion.could_be_ego(fusion.Track(1.0, 0.0, 0.6, 8.0, 4.5, 1.8, "car", ("rsu-1",)), ego)  # turning
    assert fusion.remove_egos([oncoming], [ego], 2.5, [0.5]) == ([oncoming], 0)  # in the grown gate, 3.6 m


# --------------------------------------------------------------------------- against the full scans
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from reference_fusion import remove_egos_scan  # noqa: E402

_cls = st.sampled_from(["car", "truck", "bus", "unknown", "pedestrian", "cyclist"])
_xy = st.floats(-8, 8).map(lambda v: round(v * 4) / 4)  # a 0.25 m lattice: gates and ties are hit exactly
_near_track = st.builds(lambda x, y, yaw, v, size, cls, src: fusion.Track(x, y, yaw, v, *size, cls, (src,)),
                        _xy, _xy, st.sampled_from([0.0, 0.5, math.pi, -2.0]), st.sampled_from([0.0, 0.5, 3.0, 8.0]),
                        st.sampled_from([(4.5, 1.8), (10.0, 2.5), (0.0, 0.0), (0.6, 0.6)]), _cls,
                        st.sampled_from(["rsu-1", "rsu-2"]))
_ego = st.builds(lambda x, y, yaw, v: fusion.Track(x, y, yaw, v, 4.5, 1.8, "car", ("icv",)),
                 _xy, _xy, st.sampled_from([0.0, 0.5, math.pi]), st.sampled_from([0.0, 3.0, 8.0]))


@settings(max_examples=400, deadline=None, database=None)
@given(st.lists(_near_track, max_size=30), st.lists(_ego, max_size=5), st.sampled_from([1.0, 2.5]),
       st.lists(st.sampled_from([0.0, 0.1, 0.5, 2.0]), min_size=5, max_size=5) | st.none())
def test_ego_removal_equals_the_full_scan(tracks, egos, gate, ages):
    """Ego removal over the near pairs only takes exactly what the scan of every track for
    every ICV takes, and in the same order: the fixed gate, the grown one, ties, several ICVs."""
    ages = None if ages is None else ages[:len(egos)]
    assert fusion.remove_egos(tracks, egos, gate, ages) == remove_egos_scan(tracks, egos, gate, ages)


@settings(max_examples=300, deadline=None, database=None)
@given(st.lists(_near_track, max_size=80), st.lists(_ego, max_size=5), st.sampled_from([1.0, 2.0, 2.5]))
def test_columns_give_what_lists_give(tracks, egos, gate):
    """Association and ego removal on columns (fusion.Tracks, as the cloud runs them at load)
    give the tracks the lists give, to the last bit, and so do the hazards made of them."""
    cols = fusion.associate(fusion.Tracks.of(tracks), gate)
    merged = fusion.associate(tracks, gate)
    assert isinstance(cols, fusion.Tracks) and cols.tracks() == merged
    kept, n = fusion.remove_egos(cols, egos, gate, [0.5] * len(egos))
    kept_list, n_list = fusion.remove_egos(merged, egos, gate, [0.5] * len(egos))
    assert isinstance(kept, fusion.Tracks) and (kept.tracks(), n) == (kept_list, n_list)
    assert list(fusion.to_hazards(kept)) == fusion.to_hazards(kept_list)


def test_detections_of_several_units_in_columns_are_each_units_tracks():
    a = olist("rsu-1", obj(1.0, 2.0, speed=3.0, heading=30.0), obj(-5.0, 4.0, cls="pedestrian"), stamp_ns=NOW - S // 2)
    b = olist("rsu-2", obj(7.0, -1.0, heading=200.0, speed=1.0))
    cols = fusion.detections(FRAME, [a, olist("rsu-3"), b], NOW)
    assert cols.tracks() == tracks_of(a, b) and len(cols) == 3
    assert fusion.detections(FRAME, [], NOW).tracks() == []
