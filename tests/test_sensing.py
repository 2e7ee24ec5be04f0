"""The range/FOV/occlusion sensor (common/sensing.py) on the built-in scenario and
on hand-placed objects."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import pytest

from common.geo import heading_to_yaw
from common.scenario import ActorState, load_scenario
from common.sensing import SensorSpec, in_fov, occluded, sense

T = 8.0
ICV_SENSOR = SensorSpec(x=1.75, y=15.0, yaw=math.pi / 2, range_m=50.0, fov_deg=120.0)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("occluded-pedestrian")


@pytest.fixture(scope="module")
def truth(scenario):
    return scenario.truth(T)


def by_id(objs, oid):
    return next(o for o in objs if o.id == oid)


def ids(objs):
    return {o.id for o in objs}


def rsu_sensor(scenario, rsu_id: str, **kw) -> SensorSpec:
    r = scenario.rsu(rsu_id)
    spec = dict(x=r.x_m, y=r.y_m, yaw=heading_to_yaw(r.heading_deg), range_m=r.range_m, fov_deg=r.fov_deg,
                noise_sd_m=r.noise_sd_m, miss_prob=r.miss_prob)
    spec.update(kw)
    return SensorSpec(**spec)


def segment_hits_aabb(p, q, xmin, xmax, ymin, ymax) -> bool:
    """Liang-Barsky clip of segment p-q against an axis-aligned box (written for the test)."""
    t0, t1 = 0.0, 1.0
    dx, dy = q[0] - p[0], q[1] - p[1]
    for pk, qk in ((-dx, p[0] - xmin), (dx, xmax - p[0]), (-dy, p[1] - ymin), (dy, ymax - p[1])):
        if pk == 0:
            if qk < 0:
                return False
            continue
        r = qk / pk
        if pk < 0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
        if t0 > t1:
            return False
    return True


# --------------------------------------------------------------------------- the scenario
def test_scene_is_as_described(truth):
    ped = by_id(truth, "ped-1")
    # 0.5 s ramp 0 -> 1.4 m/s from 6.0 s (0.35 m), then 1.5 s at 1.4 m/s (2.1 m)
    assert ped.x == pytest.approx(8.5 - 0.35 - 2.1, abs=1e-9)
    assert ped.y == pytest.approx(33.0)
    truck = by_id(truth, "truck-1")
    assert (truck.x, truck.y) == (5.25, 25.0)
    assert math.cos(truck.yaw) == pytest.approx(0.0, abs=1e-12)  # heading 0: the truck's length runs north


def test_truck_blocks_every_sight_line_independently(truth):
    """Hand check that the geometry really is an occlusion: all five sight lines from
    the ICV sensor to the pedestrian's centre and corners cross the truck's footprint."""
    ped, truck = by_id(truth, "ped-1"), by_id(truth, "truck-1")
    box = (truck.x - truck.width / 2, truck.x + truck.width / 2, truck.y - truck.length / 2, truck.y + truck.length / 2)
    h = ped.width / 2
    targets = [(ped.x, ped.y)] + [(ped.x + sx * h, ped.y + sy * h) for sx in (-1, 1) for sy in (-1, 1)]
    eye = (ICV_SENSOR.x, ICV_SENSOR.y)
    assert all(segment_hits_aabb(eye, t, *box) for t in targets)
    # and the rsu-2 sight line to the pedestrian's centre misses it
    assert not segment_hits_aabb((10.5, 60.0), (ped.x, ped.y), *box)


def test_pedestrian_hidden_from_icv_by_truck(truth):
    ped = by_id(truth, "ped-1")
    assert in_fov(ICV_SENSOR, ped.x, ped.y)  # in range and field of view ...
    assert occluded(ICV_SENSOR, ped, truth)  # ... but behind the truck
    seen = ids(sense(ICV_SENSOR, truth))
    assert "ped-1" not in seen
    assert "truck-1" in seen


def test_pedestrian_visible_to_rsu2(scenario, truth):
    s = rsu_sensor(scenario, "rsu-2", noise_sd_m=0.0, miss_prob=0.0)
    ped = by_id(truth, "ped-1")
    assert in_fov(s, ped.x, ped.y)
    assert not occluded(s, ped, truth)
    assert "ped-1" in ids(sense(s, truth))


def test_pedestrian_visible_to_icv_without_truck(truth):
    scene = [o for o in truth if o.id != "truck-1"]
    assert "ped-1" in ids(sense(ICV_SENSOR, scene))


def test_icv_does_not_see_itself():
    me = ActorState("icv-1", "car", 1.75, 20.0, math.pi / 2, 8.0, 4.5, 1.8)
    other = ActorState("car-9", "car", 1.75, 30.0, math.pi / 2, 8.0, 4.5, 1.8)
    assert ids(sense(ICV_SENSOR, [me, other], exclude="icv-1")) == {"car-9"}


# --------------------------------------------------------------------------- limits
def obj(oid, x, y, size=0.6):
    return ActorState(oid, "pedestrian", x, y, 0.0, 0.0, size, size)


def test_range_limit():
    s = SensorSpec(0.0, 0.0, 0.0, range_m=30.0, fov_deg=360.0)
    objs = [obj("in", 29.9, 0.0), obj("edge", 0.0, -30.0), obj("out", 30.1, 0.0), obj("diag", 21.3, 21.3)]
    # 21.3 * sqrt(2) = 30.12 > 30
    assert ids(sense(s, objs)) == {"in", "edge"}


def test_field_of_view_limit():
    s = SensorSpec(0.0, 0.0, yaw=math.pi / 2, range_m=100.0, fov_deg=90.0)  # looks north, +-45 deg

    def at(bearing_from_north_deg, r=20.0):
        b = math.radians(bearing_from_north_deg)
        return r * math.sin(b), r * math.cos(b)

    objs = [obj(f"b{b}", *at(b)) for b in (-60, -46, -44, 0, 30, 44, 46, 90, 180)]
    assert ids(sense(s, objs)) == {"b-44", "b0", "b30", "b44"}


def test_field_of_view_across_the_wrap():
    s = SensorSpec(0.0, 0.0, yaw=math.pi, range_m=100.0, fov_deg=60.0)  # looks west
    objs = [obj("nw", -10.0, 5.0), obj("sw", -10.0, -5.0), obj("n", 0.0, 10.0), obj("e", 10.0, 0.0)]
    assert ids(sense(s, objs)) == {"nw", "sw"}


def test_full_circle_fov_sees_behind():
    s = SensorSpec(0.0, 0.0, yaw=0.0, range_m=50.0, fov_deg=360.0)
    assert ids(sense(s, [obj("behind", -10.0, 0.0)])) == {"behind"}


def test_partly_hidden_object_is_visible():
    """A corner in view is enough; a blocker that covers everything hides it."""
    s = SensorSpec(0.0, 0.0, yaw=0.0, range_m=100.0, fov_deg=360.0)
    target = ActorState("t", "car", 20.0, 0.0, 0.0, 0.0, 4.0, 4.0)  # spans y in [-2, 2]
    small = ActorState("w", "car", 10.0, 0.5, 0.0, 0.0, 1.0, 1.0)   # blocks only the centre region
    big = ActorState("wall", "truck", 10.0, 0.0, 0.0, 0.0, 1.0, 6.0)
    assert ids(sense(s, [target, small])) == {"t", "w"}
    assert ids(sense(s, [target, big])) == {"wall"}


def test_miss_prob_one_reports_nothing(truth, scenario):
    s = rsu_sensor(scenario, "rsu-2", miss_prob=1.0)
    assert sense(s, truth, random.Random(1)) == []
    assert sense(replace(ICV_SENSOR, miss_prob=1.0), truth) == []


def test_miss_prob_rate():
    s = SensorSpec(0.0, 0.0, 0.0, range_m=1000.0, fov_deg=360.0, miss_prob=0.25)
    objs = [obj("o", 5.0, 0.0)]
    rng = random.Random(5)
    n = 20000
    seen = sum(len(sense(s, objs, rng)) for _ in range(n))
    se = math.sqrt(0.75 * 0.25 / n)
    assert abs(seen / n - 0.75) < 4 * se


# --------------------------------------------------------------------------- noise
def test_no_noise_reports_truth(truth, scenario):
    s = rsu_sensor(scenario, "rsu-2", noise_sd_m=0.0, miss_prob=0.0)
    out = {o.id: o for o in sense(s, truth)}
    for o in truth:
        if o.id in out:
            assert out[o.id] == o


def test_noise_is_seeded(truth, scenario):
    s = rsu_sensor(scenario, "rsu-2", noise_sd_m=0.3, miss_prob=0.1)
    a = sense(s, truth, random.Random(123))
    b = sense(s, truth, random.Random(123))
    c = sense(s, truth, random.Random(124))
    assert a == b
    assert a != c
    tr = {o.id: o for o in truth}
    assert any((o.x, o.y) != (tr[o.id].x, tr[o.id].y) for o in a)


def test_noise_spread():
    sd = 0.5
    s = SensorSpec(0.0, 0.0, 0.0, range_m=1000.0, fov_deg=360.0, noise_sd_m=sd)
    o = obj("p", 20.0, 0.0)
    rng = random.Random(9)
    n = 4000
    dx = [sense(s, [o], rng)[0].x - 20.0 for _ in range(n)]
    mean = sum(dx) / n
    var = sum((d - mean) ** 2 for d in dx) / (n - 1)
    assert abs(mean) < 4 * sd / math.sqrt(n)
    # standard error of the sample variance of a normal: sd^2 * sqrt(2/(n-1))
    assert abs(var - sd**2) < 4 * sd**2 * math.sqrt(2 / (n - 1))


def test_occlusion_of_every_object_at_once_is_the_one_by_one_test():
    """occluded_all against a plain loop over sight lines and footprint edges."""
    import numpy as np

    from common.geometry import box_corners, segment_hits_polygon
    from common.sensing import occluded_all

    def one(sensor, target, scene):
        eye = np.array([sensor.x, sensor.y])
        polys = [box_corners(o.x, o.y, o.yaw, o.length, o.width) for o in scene if o.id != target.id]
        corners = box_corners(target.x, target.y, target.yaw, target.length, target.width)
        ends = [np.array([target.x, target.y]), *corners]
        return bool(polys) and all(any(segment_hits_polygon(eye, p, q) for q in polys) for p in ends)

    r = random.Random(3)
    hidden = total = 0
    for _ in range(300):
        scene = [ActorState(f"o{i}", "car", r.uniform(-15, 15), r.uniform(-15, 15), r.uniform(-3, 3), 0.0,
                            r.uniform(0.5, 8), r.uniform(0.5, 3)) for i in range(r.randint(0, 8))]
        s = SensorSpec(r.uniform(-3, 3), r.uniform(-3, 3), 0.0, 50.0, 360.0)
        want = [one(s, o, scene) for o in scene]
        assert list(occluded_all(s, scene)) == want
        assert [occluded(s, o, scene) for o in scene] == want
        hidden, total = hidden + sum(want), total + len(want)
    assert 0.05 * total < hidden < 0.5 * total  # both outcomes well represented


def _occluded_all_3d(sensor, scene, targets=None):
    """occluded_all as it was written before its plain 2-D arrays: (T * 5, N * 4, 2) sight-line
    ends against edges, the edges' far ends gathered by index. The same floats, by another way."""
    import numpy as np

    n = len(scene)
    idx = list(range(n)) if targets is None else list(targets)
    if n < 2 or not idx:
        return np.zeros(len(idx), dtype=bool)
    x, y, yaw, length, width = np.array([(o.x, o.y, o.yaw, o.length, o.width) for o in scene], dtype=np.float64).T
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    lx = (length / 2.0)[:, None] * np.array([0.0, 1.0, -1.0, -1.0, 1.0])
    ly = (width / 2.0)[:, None] * np.array([0.0, 1.0, 1.0, -1.0, -1.0])
    pts = np.empty((n, 5, 2))
    pts[:, :, 0] = lx * c - ly * s + x[:, None]
    pts[:, :, 1] = lx * s + ly * c + y[:, None]
    p = pts[idx].reshape(-1, 1, 2)
    a = pts[:, 1:].reshape(-1, 2)
    nxt = (4 * np.arange(n)[:, None] + [1, 2, 3, 0]).reshape(-1)
    u = a[nxt] - a
    r = a - (sensor.x, sensor.y)
    d1 = u[:, 1] * r[:, 0] - u[:, 0] * r[:, 1]
    w = p - a
    d2 = u[:, 0] * w[:, :, 1] - u[:, 1] * w[:, :, 0]
    v = p[:, 0] - (sensor.x, sensor.y)
    d3 = v[:, 0:1] * r[:, 1] - v[:, 1:2] * r[:, 0]
    hit = (d1 * d2 < 0) & (d3 * d3[:, nxt] < 0)
    ids = np.array([o.id for o in scene], dtype=object)
    hit &= np.repeat(np.repeat(ids[idx, None] != ids[None, :], 5, axis=0), 4, axis=1)
    return hit.reshape(len(idx), 5, -1).any(axis=2).all(axis=1)


def test_occlusion_matches_the_three_dimensional_formulation_on_edge_cases():
    """occluded_all, and each of its two ways (the plain loop of small scenes, numpy's of larger
    ones), gives what the former formulation gives, over random scenes and over degenerate ones:
    boxes on a grid with the sensor on it (sight lines through corners and along edges), touching
    and overlapping boxes, a shared id, a subset of targets."""
    import numpy as np

    from common.sensing import _occluded_arrays, _occluded_loop, occluded_all

    r = random.Random(11)
    hidden = 0
    for k in range(600):
        n = r.randint(0, 9)
        if k % 3 == 0:  # on a grid: exact alignments and shared corners
            scene = [ActorState(f"o{i}", "car", float(r.randint(-6, 6)), float(r.randint(-6, 6)),
                                r.choice([0.0, math.pi / 2, math.pi, -math.pi / 2]), 0.0,
                                float(r.choice([1, 2, 4])), float(r.choice([1, 2]))) for i in range(n)]
            s = SensorSpec(float(r.randint(-8, 8)), float(r.randint(-8, 8)), 0.0, 50.0, 360.0)
        else:
            scene = [ActorState(f"o{r.randint(0, 12) if k % 5 == 1 else i}", "car", r.uniform(-15, 15),
                                r.uniform(-15, 15), r.uniform(-4, 4), 0.0, r.uniform(0.3, 9), r.uniform(0.3, 3))
                     for i in range(n)]
            s = SensorSpec(r.uniform(-3, 3), r.uniform(-3, 3), r.uniform(-3, 3), 50.0, 360.0)
        targets = None if k % 2 else sorted(r.sample(range(n), r.randint(0, n)))
        want = _occluded_all_3d(s, scene, targets)
        got = occluded_all(s, scene, targets)
        assert got.dtype == bool and list(got) == list(want), (k, scene, targets)
        idx = list(range(n)) if targets is None else targets
        if n >= 2 and idx:
            box = np.array([(o.x, o.y, o.yaw, o.length, o.width) for o in scene], dtype=np.float64)
            assert list(_occluded_loop(s, scene, idx, box)) == list(want), (k, scene, targets)
            assert list(_occluded_arrays(s, scene, idx, targets is None, box)) == list(want), (k, scene, targets)
        hidden += int(want.sum())
    assert hidden > 100  # hidden objects well represented
