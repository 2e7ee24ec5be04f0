"""Scenario files (common/scenario.py): the built-in one, its ground truth against
hand-integrated speed profiles, and ConfigErrors that name the wrong field."""

from __future__ import annotations

import math

import pytest

from common.errors import ConfigError
from common.scenario import load_scenario

TRUCK = (5.25, 25.0)
PED_START = (8.5, 33.0)


@pytest.fixture(scope="module")
def sc():
    return load_scenario("occluded-pedestrian")


def state(sc, t, oid):
    return next(a for a in sc.truth(t) if a.id == oid)


def ped_distance(t: float) -> float:
    """The pedestrian's profile (0,0) (6,0) (6.5,1.4), integrated by hand:
    standing until 6 s, a linear ramp to 1.4 m/s over 0.5 s (0.5 * 0.5 * 1.4 = 0.35 m),
    then 1.4 m/s until the path (17 m) ends."""
    if t <= 6.0:
        return 0.0
    if t <= 6.5:
        return 0.5 * (t - 6.0) ** 2 * (1.4 / 0.5)
    return min(0.35 + 1.4 * (t - 6.5), 17.0)


# --------------------------------------------------------------------------- built-in
def test_builtin_loads(sc):
    assert sc.name == "occluded-pedestrian"
    assert sc.duration_s == 20.0 and sc.seed == 7
    assert sc.site_id == "x1"
    assert sc.site_params.lanes_per_approach == 2 and sc.site_params.lane_width_m == 3.5
    assert (sc.site_params.origin_lat_deg, sc.site_params.origin_lon_deg) == (31.2304, 121.4737)
    assert [r.id for r in sc.rsus] == ["rsu-1", "rsu-2"]
    assert {a.id for a in sc.actors} == {"truck-1", "crash-1", "crash-2", "ped-1", "car-1"}
    assert [v.id for v in sc.icvs] == ["icv-1"]
    icv = sc.icv("icv-1")
    assert (icv.approach, icv.maneuver, icv.lane) == ("W", "left", 0)
    r2 = sc.rsu("rsu-2")
    assert (r2.x_m, r2.y_m, r2.heading_deg, r2.range_m, r2.fov_deg) == (10.5, 60.0, 200.0, 70.0, 110.0)
    assert r2.miss_prob == 0.02  # a default
    assert sc.source.endswith("occluded-pedestrian.toml")


def test_unknown_lookups(sc):
    with pytest.raises(ConfigError, match="icv-9"):
        sc.icv("icv-9")
    with pytest.raises(ConfigError, match="rsu-9"):
        sc.rsu("rsu-9")
    with pytest.raises(ConfigError, match="nope"):
        load_scenario("nope")
    with pytest.raises(ConfigError, match="does not exist"):
        load_scenario("/nonexistent/dir/x.toml")


@pytest.mark.parametrize("t", [0.0, 2.0, 5.0, 5.99, 6.0])
def test_pedestrian_stands_still_before_6s(sc, t):
    p = state(sc, t, "ped-1")
    assert (p.x, p.y) == pytest.approx(PED_START, abs=1e-12)
    assert p.speed == 0.0


@pytest.mark.parametrize("t", [6.25, 6.5, 7.0, 8.0, 10.0, 15.0])
def test_pedestrian_walks_west(sc, t):
    p = state(sc, t, "ped-1")
    assert p.x == pytest.approx(8.5 - ped_distance(t), abs=1e-9)
    assert p.y == pytest.approx(33.0, abs=1e-12)
    assert math.cos(p.yaw) == pytest.approx(-1.0)  # facing west
    assert p.speed == pytest.approx(min(1.4, (t - 6.0) * 1.4 / 0.5))


def test_pedestrian_x_at_10s(sc):
    # by hand: 0.35 m during the ramp + 1.4 m/s * 3.5 s = 5.25 m -> x = 8.5 - 5.25
    assert state(sc, 10.0, "ped-1").x == pytest.approx(3.25, abs=1e-9)


def test_pedestrian_stops_at_path_end(sc):
    t_end = 6.5 + (17.0 - 0.35) / 1.4  # 18.39 s
    p = state(sc, 19.0, "ped-1")
    assert t_end < 19.0
    assert (p.x, p.y) == pytest.approx((-8.5, 33.0))
    assert p.speed == 0.0


@pytest.mark.parametrize("t", [0.0, 3.3, 8.0, 20.0])
def test_static_actors_stay_put(sc, t):
    tr = state(sc, t, "truck-1")
    assert (tr.x, tr.y) == TRUCK and tr.speed == 0.0
    assert (tr.length, tr.width) == (10.0, 2.5)
    assert tr.yaw == pytest.approx(math.pi / 2)  # pose heading 0 = north
    c1 = state(sc, t, "crash-1")
    assert (c1.x, c1.y) == (1.6, 50.0)
    assert c1.yaw == pytest.approx(math.radians(70.0))  # heading 20 deg


def test_car_on_route_drives_south(sc):
    # N-straight lane 0: x = -lane_width/2 on the north arm's inbound lane, heading south at 6 m/s.
    # Its start is the first lattice row: d = B + res/2 + res * (k - 1) with B = 13, k = 32 rows.
    d_max = 13.0 + 0.95 + 1.9 * 31
    for t in (0.0, 1.0, 4.5, 10.0):
        c = state(sc, t, "car-1")
        assert c.x == pytest.approx(-1.75, abs=1e-9)
        assert c.y == pytest.approx(d_max - 6.0 * t, abs=1e-9)
        assert c.speed == 6.0
        assert math.sin(c.yaw) == pytest.approx(-1.0)


def test_icv_start(sc):
    x, y, yaw = sc.icv_start(sc.icv("icv-1"))
    # west approach, inbound lane 0 (right of the centre line: south), 30 m before the box edge (B = 13)
    assert (x, y) == pytest.approx((-43.0, -1.75))
    assert math.cos(yaw) == pytest.approx(1.0)


# --------------------------------------------------------------------------- errors
BASE = """\
name = "tiny"
duration_s = 10.0
seed = 1

[site]
id = "t1"
lanes_per_approach = 2

[site.origin]
lat_deg = -33.0
lon_deg = -70.0

[[rsus]]
id = "rsu-1"
x_m = 10.0
y_m = 10.0
heading_deg = 200.0

[[actors]]
id = "walker"
class = "pedestrian"
length_m = 0.6
width_m = 0.6
path = [[0.0, 20.0], [0.0, 30.0]]
speed = [[0.0, 1.0], [4.0, 2.0]]

[[actors]]
id = "bus-1"
class = "bus"
length_m = 12.0
width_m = 2.5
route = "S-straight"
speed = 5

[[icvs]]
id = "icv-1"
approach = "W"
maneuver = "straight"
"""


def write(tmp_path, text, name="case.toml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def fails(tmp_path, text, *needles):
    with pytest.raises(ConfigError) as ei:
        load_scenario(str(write(tmp_path, text)))
    msg = str(ei.value)
    for n in needles:
        assert n in msg, msg
    return msg


def test_base_is_valid(tmp_path):
    sc = load_scenario(str(write(tmp_path, BASE)))
    assert sc.name == "tiny" and [a.id for a in sc.actors] == ["walker", "bus-1"]
    w = sc.actors[0]
    # v(t) = 1 + t/4 on [0, 4], then 2: distance at 6 s = 4*(1+2)/2 + 2*2 = 10 m (the path's end)
    assert state(sc, 2.0, "walker").y == pytest.approx(20.0 + 2.0 * (1.0 + 1.5) / 2)
    assert state(sc, 6.0, "walker").y == pytest.approx(30.0)
    assert w.profile.distance(3.0) == pytest.approx(3.0 * (1.0 + 1.75) / 2)
    assert sc.icvs[0].lane == 0 and sc.icvs[0].start_distance_m == 30.0


def test_missing_name(tmp_path):
    fails(tmp_path, BASE.replace('name = "tiny"\n', ""), "case.toml.name", "missing")


def test_missing_actor_field(tmp_path):
    fails(tmp_path, BASE.replace("length_m = 12.0\n", ""), "actors[1].length_m", "missing")


def test_unknown_key(tmp_path):
    fails(tmp_path, BASE.replace("seed = 1\n", "seed = 1\ncolour = 'red'\n"), "colour", "unknown key")


def test_unknown_key_in_table(tmp_path):
    fails(tmp_path, BASE.replace('class = "bus"\n', 'class = "bus"\nwheels = 6\n'), "actors[1]", "wheels")
    fails(tmp_path, BASE.replace('lanes_per_approach = 2\n', 'lanes_per_approach = 2\nlanes = 3\n'), "site", "lanes")


@pytest.mark.parametrize("old,new,field", [
    ("duration_s = 10.0", 'duration_s = "long"', "duration_s"),
    ("seed = 1", "seed = 1.5", "seed"),
    ("seed = 1", "seed = true", "seed"),
    ("x_m = 10.0", 'x_m = "ten"', "rsus[0].x_m"),
    ('id = "walker"', "id = 5", "actors[0].id"),
    ("lanes_per_approach = 2", 'lanes_per_approach = "two"', "site.lanes_per_approach"),
    ('approach = "W"', "approach = 1", "icvs[0].approach"),
])
def test_wrong_type(tmp_path, old, new, field):
    assert old in BASE
    fails(tmp_path, BASE.replace(old, new, 1), field, "expected")


def test_unknown_actor_class(tmp_path):
    fails(tmp_path, BASE.replace('class = "bus"', 'class = "tank"'), "actors[1].class", "tank")


@pytest.mark.parametrize("route", ["W-uturn", "X-left", ""])
def test_bad_route(tmp_path, route):
    fails(tmp_path, BASE.replace('route = "S-straight"', f'route = "{route}"'), "actors[1].route")


def test_bad_route_lane(tmp_path):
    fails(tmp_path, BASE.replace('route = "S-straight"', 'route = "S-straight"\nlane = 2'), "actors[1].lane")


def test_duplicate_ids(tmp_path):
    fails(tmp_path, BASE.replace('id = "bus-1"', 'id = "walker"'), "duplicate", "walker")
    fails(tmp_path, BASE.replace('id = "icv-1"', 'id = "rsu-1"'), "duplicate", "rsu-1")


def test_negative_speed_in_profile(tmp_path):
    fails(tmp_path, BASE.replace("[4.0, 2.0]", "[4.0, -2.0]"), "actors[0].speed")


def test_profile_times_must_increase(tmp_path):
    fails(tmp_path, BASE.replace("[4.0, 2.0]", "[0.0, 2.0]"), "actors[0].speed")


def test_bad_path(tmp_path):
    fails(tmp_path, BASE.replace("path = [[0.0, 20.0], [0.0, 30.0]]", "path = [[0.0, 20.0, 1.0]]"), "actors[0].path")
    fails(tmp_path, BASE.replace("path = [[0.0, 20.0], [0.0, 30.0]]", "path = []"), "actors[0].path")


def test_actor_needs_a_path(tmp_path):
    fails(tmp_path, BASE.replace("path = [[0.0, 20.0], [0.0, 30.0]]\n", ""), "actors[0]", "pose, path or route")


def test_bad_pose(tmp_path):
    fails(tmp_path, BASE.replace("path = [[0.0, 20.0], [0.0, 30.0]]", "pose = [1.0, 2.0]"), "actors[0].pose")


@pytest.mark.parametrize("old,new,field", [
    ("lat_deg = -33.0", "lat_deg = 89.0", "site.origin.lat_deg"),
    ("heading_deg = 200.0", "heading_deg = 400.0", "rsus[0].heading_deg"),
    ("lanes_per_approach = 2", "lanes_per_approach = 0", "lanes_per_approach"),
    ('id = "t1"', 'id = "a/b"', "site.id"),
    ('maneuver = "straight"', 'maneuver = "u-turn"', "icvs[0].maneuver"),
    ("duration_s = 10.0", "duration_s = nan", "duration_s"),
])
def test_out_of_range(tmp_path, old, new, field):
    assert old in BASE
    fails(tmp_path, BASE.replace(old, new, 1), field)


def test_invalid_toml(tmp_path):
    fails(tmp_path, BASE + "\n[[actors]\nid = \n", "invalid TOML", "case.toml")


def test_negative_constant_speed(tmp_path):
    fails(tmp_path, BASE.replace("speed = 5", "speed = -5.0"), "actors[1].speed")


def test_pose_rejects_booleans(tmp_path):
    fails(tmp_path, BASE.replace("path = [[0.0, 20.0], [0.0, 30.0]]", "pose = [true, 2.0, 0.0]"), "actors[0].pose")
