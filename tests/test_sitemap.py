"""The intersection builder (common/sitemap.py): anchor spacing, route lattices and
their traffic-rule presets, layout ids, the SiteMap message and parameter checks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from common.errors import ConfigError
from common.messages import SiteMap, decode, encode
from common.sitemap import (
    ZONE_BOX,
    ZONE_ENTRY,
    ZONE_EXIT,
    ZONE_SOLID,
    SiteParams,
    build_site,
    exit_arm,
    legal_lanes,
)

ORIGIN = (31.2304, 121.4737)
RES = 1.9
W = 3.5
N_LANES = 2
B = N_LANES * W + 6.0  # box half-size: 13 m


@pytest.fixture(scope="module")
def site():
    return build_site(SiteParams("x1", *ORIGIN))


ROUTE_IDS = [f"{a}-{m}" for a in "NESW" for m in ("left", "straight", "right")]


# --------------------------------------------------------------------------- anchors
def test_anchor_count_and_shape(site):
    assert site.anchors.ndim == 2 and site.anchors.shape[1] == 2
    # 4 arms x 32 rows x (4n-1 = 7) columns, plus box anchors
    assert site.n_anchors > 4 * 32 * 7
    assert np.isfinite(site.anchors).all()


@pytest.mark.parametrize("res", [1.9, 1.0, 3.0])
def test_no_two_anchors_closer_than_half_resolution(res):
    s = build_site(SiteParams("x1", *ORIGIN, resolution_m=res))
    tree = cKDTree(s.anchors)
    pairs = tree.query_pairs(res / 2 - 1e-9)
    assert not pairs, f"{len(pairs)} anchor pairs closer than {res / 2} m"


def test_anchors_cover_the_carriageway(site):
    """Every drivable point has an anchor near it: on the arms at most half a column
    spacing (w/2) across and half a row (res/2) along, i.e. hypot(1.75, 0.95) = 1.99 m."""
    tree = cKDTree(site.anchors)
    L = B + 60.0
    g = np.arange(-L + 1.0, L, 0.7)
    pts = np.array([(x, y) for x in g for y in g if site.drivable(x, y) and max(abs(x), abs(y)) < L - RES])
    d, _ = tree.query(pts)
    assert d.max() <= np.hypot(W / 2, RES / 2) + 1e-9


@pytest.mark.parametrize("rid", ROUTE_IDS)
def test_lattice_nodes_map_to_nearby_anchors(site, rid):
    r = site.routes[rid]
    assert r.nodes.shape == r.xy.shape[:2]
    assert (r.nodes >= 0).all() and (r.nodes < site.n_anchors).all()
    d = np.linalg.norm(site.anchors[r.nodes] - r.xy, axis=2)
    assert d.max() < RES / 2


def test_layout_id_stable_and_resolution_dependent(site):
    again = build_site(SiteParams("x1", *ORIGIN))
    assert again.layout_id == site.layout_id
    assert len(site.layout_id) == 16
    other = build_site(SiteParams("x1", *ORIGIN, resolution_m=2.0))
    assert other.layout_id != site.layout_id
    three = build_site(SiteParams("x1", *ORIGIN, lanes_per_approach=3))
    assert three.layout_id != site.layout_id
    # the origin is not part of the layout: same anchors in a different place
    moved = build_site(SiteParams("x1", -33.0, -70.0))
    assert moved.layout_id == site.layout_id


# --------------------------------------------------------------------------- routes
@pytest.mark.parametrize("rid,exit_", [("W-left", "N"), ("W-right", "S"), ("W-straight", "E"),
                                       ("N-left", "E"), ("N-right", "W"), ("S-left", "W"), ("E-right", "N"),
                                       ("E-straight", "W")])
def test_exit_arms(site, rid, exit_):
    a, m = rid.split("-")
    assert exit_arm(a, m) == exit_
    r = site.routes[rid]
    assert r.exit_arm == exit_
    # the first row is far out on the approach arm, the last far out on the exit arm
    unit = {"N": (0, 1), "E": (1, 0), "S": (0, -1), "W": (-1, 0)}
    assert np.dot(r.xy[0].mean(axis=0), unit[a]) > B + 50
    assert np.dot(r.xy[-1].mean(axis=0), unit[exit_]) > B + 50


def test_all_twelve_routes(site):
    assert sorted(site.routes) == sorted(ROUTE_IDS)
    for _rid, r in site.routes.items():
        assert r.cols == 2 * N_LANES - 1
        np.testing.assert_allclose(r.q, [1.75, 3.5, 5.25])


def test_legal_lanes():
    assert legal_lanes("left", 2) == (0,)
    assert legal_lanes("right", 2) == (1,)
    assert legal_lanes("straight", 2) == (0, 1)
    assert legal_lanes("straight", 3) == (1,)
    assert legal_lanes("right", 3) == (2,)


def _zone_rows(r, zone):
    rows = np.flatnonzero(r.zone == zone)
    assert len(rows) > 0
    return rows


@pytest.mark.parametrize("rid,lane", [("W-left", 0), ("W-right", 1), ("N-left", 0), ("E-right", 1)])
def test_preset_turns_use_one_lane(site, rid, lane):
    r = site.routes[rid]
    expected = np.zeros(r.cols, dtype=bool)
    expected[2 * lane] = True  # the lane's centre column only
    for z in (ZONE_SOLID, ZONE_BOX):
        for row in _zone_rows(r, z):
            np.testing.assert_array_equal(r.preset[row], expected, err_msg=f"{rid} zone {z} row {row}")
    assert r.preset[_zone_rows(r, ZONE_EXIT)].all()  # every column on the exit arm
    assert r.preset[_zone_rows(r, ZONE_ENTRY)].all()  # dashed divider: any column far out


def test_preset_straight_uses_both_lane_centres(site):
    r = site.routes["W-straight"]
    for row in np.flatnonzero((r.zone == ZONE_SOLID) | (r.zone == ZONE_BOX)):
        np.testing.assert_array_equal(r.preset[row], [True, False, True])
    assert r.preset[r.zone == ZONE_EXIT].all()


def test_solid_divider_restricts_entry_too():
    s = build_site(SiteParams("x1", *ORIGIN, lane_divider="solid"))
    r = s.routes["W-left"]
    assert not r.preset[r.zone == ZONE_ENTRY][:, 1:].any()
    assert r.preset[r.zone == ZONE_EXIT].all()


def test_zones_in_order(site):
    """entry (far) -> solid (the last 20 m before the box) -> box -> exit, contiguous."""
    r = site.routes["W-left"]
    z = r.zone
    assert list(dict.fromkeys(z.tolist())) == [ZONE_ENTRY, ZONE_SOLID, ZONE_BOX, ZONE_EXIT]
    assert np.all(np.diff(z) >= 0)
    # solid rows: approach rows with d - B <= 20 -> d = 13.95 + 1.9 k <= 33 -> k = 0..10, 11 rows
    assert (z == ZONE_SOLID).sum() == 11
    assert np.all(np.diff(r.s) > 0)


def test_lane_centre_lattice_positions(site):
    """W-left, lane 0 centre: y = -1.75 on the approach, x = +1.75 on the north arm (exit lane 0, northbound)."""
    r = site.routes["W-left"]
    c = r.lane_centre_col(0)
    app = r.xy[r.zone <= ZONE_SOLID, c]
    np.testing.assert_allclose(app[:, 1], -1.75)
    assert np.all(app[:, 0] < -B)
    ex = r.xy[r.zone == ZONE_EXIT, c]
    np.testing.assert_allclose(ex[:, 0], 1.75)
    assert np.all(ex[:, 1] > B)
    # box rows lie on a quarter circle about the NW corner (-B, B) of radius B + 1.75
    box = r.xy[r.zone == ZONE_BOX, c]
    np.testing.assert_allclose(np.linalg.norm(box - [-B, B], axis=1), B + 1.75)


def _steps(r):
    return np.linalg.norm(np.diff(r.xy, axis=0), axis=2)  # (R-1, C)


@pytest.mark.parametrize("rid", ROUTE_IDS)
def test_route_lattices_are_continuous(site, rid):
    d = _steps(site.routes[rid])
    assert d.min() >= 0.5 and d.max() <= 2.5, (d.min(), d.max())


@pytest.mark.parametrize("rid", ROUTE_IDS)
def test_route_lattices_continuous_on_preset_columns(site, rid):
    r = site.routes[rid]
    d = _steps(r)
    for c in range(r.cols):
        if r.preset[:, c].all():
            assert 0.5 <= d[:, c].min() and d[:, c].max() <= 2.5, (rid, c, d[:, c].max())


def test_centreline(site):
    r = site.routes["N-straight"]
    cl = r.centreline(0)
    assert cl.shape == (r.rows, 2)
    np.testing.assert_allclose(cl[:, 0], -1.75)
    assert np.all(np.diff(cl[:, 1]) < 0)  # southbound


# --------------------------------------------------------------------------- message
def test_sitemap_message_round_trip(site):
    msg = site.to_message(source="cloud-1", stamp_ns=123)
    out = decode(encode(msg), expect=SiteMap)
    assert out == msg
    assert out.layout_id == site.layout_id and out.site == "x1"
    assert (out.origin_lat_deg, out.origin_lon_deg, out.resolution_m) == (*ORIGIN, RES)
    np.testing.assert_allclose(out.anchors_array(), site.anchors, atol=1e-5)
    assert len(out.routes) == 12
    for ri in out.routes:
        r = site.routes[ri.route_id]
        assert (ri.rows, ri.cols) == (r.rows, r.cols)
        np.testing.assert_array_equal(np.frombuffer(ri.nodes, "<i4").reshape(ri.rows, ri.cols), r.nodes)
        np.testing.assert_array_equal(np.frombuffer(ri.preset, np.uint8).reshape(ri.rows, ri.cols), r.preset)
    assert {s.type for s in out.static} >= {"solid_line", "dashed_line", "curb"}
    assert out.params["lanes_per_approach"] == 2.0


# --------------------------------------------------------------------------- params
@pytest.mark.parametrize("kw,field", [
    (dict(lanes_per_approach=0), "lanes_per_approach"),
    (dict(lanes_per_approach=7), "lanes_per_approach"),
    (dict(lane_width_m=1.0), "lane_width_m"),
    (dict(lane_width_m=float("nan")), "lane_width_m"),
    (dict(lane_divider="dotted"), "lane_divider"),
    (dict(resolution_m=0.0), "resolution_m"),
    (dict(resolution_m=20.0), "resolution_m"),
    (dict(arm_length_m=-5.0), "arm_length_m"),
    (dict(setback_m=0.5), "setback_m"),
    (dict(crosswalk_width_m=-1.0), "crosswalk_width_m"),
])
def test_site_params_validation(kw, field):
    with pytest.raises(ConfigError, match=field):
        SiteParams("x1", *ORIGIN, **kw)


@pytest.mark.parametrize("n", [1, 3])
def test_other_lane_counts_build(n):
    s = build_site(SiteParams("x1", *ORIGIN, lanes_per_approach=n))
    r = s.routes["W-left"]
    assert r.cols == 2 * n - 1
    d = np.linalg.norm(s.anchors[r.nodes] - r.xy, axis=2)
    assert d.max() < RES / 2
    assert not cKDTree(s.anchors).query_pairs(RES / 2 - 1e-9)


# --------------------------------------------------------------------------- ids and columns
@pytest.mark.parametrize("res", [1.9, 1.0, 3.0])
def test_arm_anchor_ids_follow_the_documented_order(res):
    """Arms N, E, S, W one after the other, row by row from the box outwards, columns
    from lat -n*w to +n*w; positions from the arm coordinates, computed here."""
    s = build_site(SiteParams("x1", *ORIGIN, resolution_m=res))
    expected_next = 0
    for arm in "NESW":
        ids = s.arm_ids[arm]
        assert ids.ravel().tolist() == list(range(expected_next, expected_next + ids.size))
        expected_next += ids.size
        for row in (0, ids.shape[0] - 1):
            for col in range(ids.shape[1]):
                d = B + res / 2 + res * row
                np.testing.assert_allclose(s.anchors[ids[row, col]], arm_point_ref(arm, d, s.arm_lat_m[col]), atol=1e-9)
    assert s.n_anchors > expected_next  # then the box anchors


def arm_point_ref(arm: str, d: float, lat: float) -> np.ndarray:
    """The module docstring's arm coordinates: inbound lanes on the positive lat side,
    right-hand traffic (west arm: inbound eastbound lanes south of the centre line)."""
    return {"N": np.array([-lat, d]), "E": np.array([d, lat]), "S": np.array([lat, -d]),
            "W": np.array([-d, -lat])}[arm]


@pytest.mark.parametrize("res", [1.9, 1.0, 3.0])
def test_arm_columns_at_most_the_resolution_apart_and_on_every_lane_centre(res):
    s = build_site(SiteParams("x1", *ORIGIN, resolution_m=res, box_gap_fill=True))
    lat = s.arm_lat_m
    gaps = np.diff(lat)
    assert gaps.max() <= res + 1e-9 and np.allclose(gaps, gaps[0])
    for k in range(-N_LANES, N_LANES):
        assert np.isclose(lat, (k + 0.5) * W).any()  # lane centres
    for k in range(-N_LANES + 1, N_LANES):
        assert np.isclose(lat, k * W).any()  # lane lines
    tree = cKDTree(s.anchors)
    L = B + 60.0
    g = np.arange(-L + 0.5, L, 0.45)
    pts = np.array([(x, y) for x in g for y in g if s.drivable(x, y) and max(abs(x), abs(y)) < L - res])
    d, _ = tree.query(pts)
    box = (np.abs(pts) <= B).all(axis=1)
    # arms, worst case: at the curb, half a row along and the outer column's distance across
    assert d[~box].max() <= np.hypot(N_LANES * W - lat.max(), res / 2) + 1e-9
    # box: 0.75 resolution, plus the gap fill's sampling step (res / 4) half a diagonal
    assert d[box].max() <= (0.75 + 0.25 / np.sqrt(2)) * res + 1e-9


def test_with_the_gap_fill_no_point_is_beyond_the_dynamic_radius():
    """At 1.9 m every drivable point lies within 2.0 m of an anchor (no voids); the
    gap-fill anchors come after all others, so every other id stays as it was."""
    site = build_site(SiteParams("x1", *ORIGIN, box_gap_fill=True))
    plain = build_site(SiteParams("x1", *ORIGIN, box_gap_fill=False))
    np.testing.assert_array_equal(site.anchors[:plain.n_anchors], plain.anchors)
    assert site.n_anchors > plain.n_anchors and site.layout_id != plain.layout_id
    assert not cKDTree(site.anchors).query_pairs(RES / 2 - 1e-9)
    L = B + 60.0
    g = np.arange(-L + 0.5, L, 0.3)
    pts = np.array([(x, y) for x in g for y in g if site.drivable(x, y) and max(abs(x), abs(y)) < L - RES])
    d, _ = cKDTree(site.anchors).query(pts)
    assert d.max() < 2.0


@pytest.mark.parametrize("rid", ROUTE_IDS)
def test_no_preset_step_crosses_a_solid_line(site, rid):
    """Any step between preset nodes of consecutive rows (at most one column apart)
    against every solid line of the static map: none crosses one."""
    from common.geometry import segments_intersect

    r = site.routes[rid]
    solid = [sf.points for sf in site.static if sf.type == "solid_line"]
    crossings = 0
    for row in range(r.rows - 1):
        for c in np.flatnonzero(r.preset[row]):
            for cc in range(max(c - 1, 0), min(c + 2, r.cols)):
                if not r.preset[row + 1, cc]:
                    continue
                a, b = r.xy[row, c], r.xy[row + 1, cc]
                for line in solid:
                    crossings += any(segments_intersect(a, b, line[i], line[i + 1]) for i in range(len(line) - 1))
    assert crossings == 0


def test_a_lane_change_across_the_lines_is_seen_by_the_crossing_check(site):
    """The check above can fail: the step (solid zone, lane 0) -> (next row, lane 1)
    that the preset forbids does cross the solid lane divider."""
    from common.geometry import segments_intersect

    r = site.routes["W-left"]
    row = int(np.flatnonzero(r.zone == ZONE_SOLID)[3])
    a, b = r.xy[row, 0], r.xy[row + 1, 2]
    solid = [sf.points for sf in site.static if sf.type == "solid_line"]
    assert any(segments_intersect(a, b, ln[i], ln[i + 1]) for ln in solid for i in range(len(ln) - 1))
    assert not r.preset[row + 1, 2]


@pytest.mark.parametrize("n", [1, 2, 3])
def test_box_rows_only_the_maneuver_corridor(n):
    s = build_site(SiteParams("x1", *ORIGIN, lanes_per_approach=n))
    for rid, r in s.routes.items():
        box = r.preset[r.zone == ZONE_BOX]
        legal = np.zeros(r.cols, dtype=bool)
        legal[[2 * lane for lane in legal_lanes(r.maneuver, n)]] = True
        assert (box == legal).all(), rid
        assert r.preset[r.zone == ZONE_EXIT].all()


def test_a_site_too_costly_to_build_is_refused_with_a_clear_error():
    with pytest.raises(ConfigError, match="anchor_resolution_m"):
        SiteParams("x1", *ORIGIN, arm_length_m=500.0, resolution_m=0.3, lanes_per_approach=6)
    assert SiteParams("x1", *ORIGIN).build_cost_estimate() < 10_000  # the built-in site is far below the limit


def test_an_arm_too_short_for_one_row_of_anchors_is_refused():
    """Found by the scenario fuzz: an arm shorter than half a row had no anchors and the
    build failed with an IndexError instead of naming the key."""
    with pytest.raises(ConfigError, match="site.arm_length_m: expected at least half of anchor_resolution_m"):
        SiteParams("x1", *ORIGIN, arm_length_m=0.5)
    build_site(SiteParams("x1", *ORIGIN, arm_length_m=0.95))  # half a row and more: one row, and it builds
