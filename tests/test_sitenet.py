"""Sites from a SUMO road network (common/sitenet.py).

The built-in junction is written as plain XML, made a net by the real netconvert and
built from the net with sumolib; its anchors, routes, rules and static factors are
compared with the parametric builder's for the same junction, within stated tolerances.
The cloud core and the planner run on the net's site as on the parametric one. Bad
nets and a failing or missing netconvert give one-line errors naming the cause.
"""

from __future__ import annotations

import collections
import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from cloud_agent.core import CloudCore
from common import sitenet
from common.errors import ConfigError
from common.messages import PlannedPath, RiskMap, SiteMap, decode
from common.scenario import load_scenario
from common.sitemap import build_site
from tests import test_cloud_core as tcc
from tests import test_planner as tpl

SC = load_scenario("occluded-pedestrian")
P = SC.site_params

ANCHOR_MATCH_M = 0.5  # an anchor "matches" when the other site has one this close
ANCHOR_SHARE = 0.95  # ... for at least this share of the anchors, both ways
ROUTE_TOL_M = 0.3  # every lattice point of every route within this of the parametric one
OWN_CURVES_TURN_TOL_M = 1.0  # netconvert's own turn curves (no shapes given): the turns' lane centres


@pytest.fixture(scope="module")
def param_site():
    return build_site(P)


@pytest.fixture(scope="module")
def net_site():
    return sitenet.build_site_via_net(P)


# the tests that read the module's sites go to one xdist worker: each worker that runs one of them
# would run netconvert and build both sites again (most of a second of CPU)
SHARES_SITES = pytest.mark.xdist_group("sitenet-sites")


def share_within(a: np.ndarray, b: np.ndarray, tol: float) -> float:
    d, _ = cKDTree(b).query(a)
    return float(np.mean(d <= tol))


def to_polyline(pt: np.ndarray, poly: np.ndarray) -> float:
    a, d = poly[:-1], np.diff(poly, axis=0)
    t = np.clip(((pt - a) * d).sum(axis=1) / np.maximum((d * d).sum(axis=1), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(a + t[:, None] * d - pt, axis=1).min())


# --------------------------------------------------------------------------- same junction, same site
@SHARES_SITES
def test_the_net_gives_the_parametric_site_params(net_site):
    p = net_site.params
    assert (p.lanes_per_approach, p.lane_width_m, p.arm_length_m, p.setback_m) == (2, 3.5, 60.0, 6.0)
    assert p.crosswalk_width_m == 4.0 and p.box_half_m == pytest.approx(P.box_half_m)
    assert (p.site_id, p.origin_lat_deg, p.resolution_m) == (P.site_id, P.origin_lat_deg, P.resolution_m)


@SHARES_SITES
def test_anchors_match_the_parametric_ones(param_site, net_site):
    a, b = param_site.anchors, net_site.anchors
    assert share_within(a, b, ANCHOR_MATCH_M) >= ANCHOR_SHARE
    assert share_within(b, a, ANCHOR_MATCH_M) >= ANCHOR_SHARE
    assert abs(len(a) - len(b)) <= 0.05 * len(a)
    # the arm grids are the same grids: same shape, same points (the lanes are straight)
    for arm, ids in param_site.arm_ids.items():
        assert net_site.arm_ids[arm].shape == ids.shape
        np.testing.assert_allclose(net_site.anchors[net_site.arm_ids[arm]], a[ids], atol=1e-6)
    np.testing.assert_allclose(net_site.arm_lat_m, param_site.arm_lat_m, atol=1e-9)


@SHARES_SITES
def test_no_two_anchors_closer_than_half_the_resolution(net_site):
    d, _ = cKDTree(net_site.anchors).query(net_site.anchors, k=2)
    assert d[:, 1].min() >= P.resolution_m / 2 - 1e-9


@SHARES_SITES
def test_every_drivable_point_is_within_reach_of_an_anchor(net_site):
    g = np.arange(-75.0, 75.0, 0.5)
    pts = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    pts = pts[net_site.drivable_points(pts)]
    d = cKDTree(net_site.anchors).query(pts)[0]
    assert len(pts) > 5_000 and d.max() < 2.0  # the 2 m reach of a moving object (docs/method.md)


@SHARES_SITES
def test_routes_follow_the_connections_as_the_parametric_lattices(param_site, net_site):
    assert list(net_site.routes) == list(param_site.routes)
    for rid, ra in param_site.routes.items():
        rb = net_site.routes[rid]
        assert (rb.exit_arm, rb.legal_lanes) == (ra.exit_arm, ra.legal_lanes), rid
        assert rb.xy.shape == ra.xy.shape, rid
        np.testing.assert_array_equal(rb.zone, ra.zone)
        np.testing.assert_array_equal(rb.preset, ra.preset)  # the rules per maneuver
        assert np.abs(rb.xy - ra.xy).max() <= ROUTE_TOL_M, rid
        np.testing.assert_allclose(rb.s, ra.s, atol=ROUTE_TOL_M)
        # the nodes are anchors of the net's site, near their lattice points
        assert np.linalg.norm(net_site.anchors[rb.nodes] - rb.xy, axis=2).max() < P.resolution_m / 2


@SHARES_SITES
def test_netconverts_own_turn_curves_are_within_a_metre(param_site):
    own = sitenet.build_site_via_net(P, turn_shapes=False)
    for rid, ra in param_site.routes.items():
        rb = own.routes[rid]
        c = ra.lane_centre_col(ra.legal_lanes[0])
        d, _ = cKDTree(rb.centreline(c)).query(ra.centreline(c))
        assert d.max() <= (ROUTE_TOL_M if ra.maneuver == "straight" else OWN_CURVES_TURN_TOL_M), (rid, d.max())


@SHARES_SITES
def test_static_factors_from_edges_and_markings(param_site, net_site):
    kinds = collections.Counter(s.type for s in net_site.static)
    assert kinds == collections.Counter(s.type for s in param_site.static)
    # every marking of the parametric site lies on a marking of the same kind of the net's site
    for s in param_site.static:
        same = [t.points for t in net_site.static if t.type == s.type]
        pts = np.concatenate([np.linspace(s.points[i], s.points[i + 1], 10) for i in range(len(s.points) - 1)])
        assert max(min(to_polyline(pt, q) for q in same) for pt in pts) < 0.05, s.type
    assert len(net_site.crosswalks) == 4 and all(c.shape == (4, 2) for c in net_site.crosswalks)


@SHARES_SITES
def test_drivable_agrees_with_the_parametric_site(param_site, net_site):
    g = np.arange(-75.0, 75.0, 0.7)
    pts = np.array([(x, y) for x in g for y in g])
    want = np.array([param_site.drivable(x, y) for x, y in pts])
    got = net_site.drivable_points(pts)
    assert want.sum() > 0.15 * len(pts) and np.mean(got == want) >= 0.995
    assert [net_site.drivable(x, y) for x, y in pts[::97]] == got[::97].tolist()


@SHARES_SITES
def test_the_sitemap_on_the_wire_is_the_same_structure(param_site, net_site):
    m = net_site.to_message(source="cloud", stamp_ns=1)
    back = decode(m.encode(), expect=SiteMap)
    assert back == m
    a = param_site.to_message(source="cloud", stamp_ns=1)
    assert type(m) is type(a) and set(m.params) == set(a.params) and m.params == a.params
    assert [r.route_id for r in m.routes] == [r.route_id for r in a.routes]
    assert [(r.rows, r.cols) for r in m.routes] == [(r.rows, r.cols) for r in a.routes]
    assert back.layout_id == net_site.layout_id
    np.testing.assert_allclose(back.anchors_array(), net_site.anchors, atol=1e-4)


# --------------------------------------------------------------------------- the cloud and the planner on it
@pytest.mark.parametrize("which", ["parametric", "net"])
@SHARES_SITES
def test_cloud_core_ticks_and_plans_on_either_site(which, param_site, net_site):
    site = param_site if which == "parametric" else net_site
    sc = dataclasses.replace(SC, site_params=site.params, _site=site)
    core = CloudCore(sc)
    tcc.feed(core, tcc.icv_state(), tcc.icv_intent(), tcc.pedestrian_list(), tcc.icv_seen_by_rsu1())
    out = core.tick(tcc.NOW)
    risk = [m for _, m in out if isinstance(m, RiskMap)]
    paths = [m for _, m in out if isinstance(m, PlannedPath)]
    assert len(risk) == 1 and len(paths) == 1
    assert len(risk[0].risk) == site.n_anchors and risk[0].layout_id == site.layout_id
    pts = np.frombuffer(paths[0].points, dtype="<f4").reshape(-1, 2)
    assert np.linalg.norm(pts[0] - np.array(tcc.ICV_XY)) < 1.0
    assert len(pts) > 10


@SHARES_SITES
def test_cloud_paths_agree_between_the_two_sites(param_site, net_site):
    got = []
    for site in (param_site, net_site):
        core = CloudCore(dataclasses.replace(SC, site_params=site.params, _site=site))
        tcc.feed(core, tcc.icv_state(), tcc.icv_intent())
        (m,) = [m for _, m in core.tick(tcc.NOW) if isinstance(m, PlannedPath)]
        got.append(np.frombuffer(m.points, dtype="<f4").reshape(-1, 2))
    d, _ = cKDTree(got[1]).query(got[0])
    assert d.max() < ROUTE_TOL_M


@pytest.mark.parametrize("strategy", tpl.STRATEGIES)
@pytest.mark.parametrize("case", [
    tpl.test_zero_risk_follows_the_legal_lane_to_the_destination,
    tpl.test_outer_lane_start_changes_lanes_before_the_solid_zone,
    tpl.test_blocked_exit_lane_is_passed_in_the_next_lane,
    tpl.test_blocked_legal_lane_in_the_solid_zone_stops_before_it,
], ids=lambda f: getattr(f, "__name__", str(f))[5:40])
@SHARES_SITES
def test_planner_cases_on_the_net_site(net_site, case, strategy):
    case(net_site, net_site.route("W", "left"), strategy)


# --------------------------------------------------------------------------- scenarios and bad input
def net_file(tmp_path: Path, **kw) -> Path:
    files = sitenet.write_plain_xml(dataclasses.replace(P, **kw) if kw else P, tmp_path)
    return sitenet.run_netconvert(*files, tmp_path / "junction.net.xml")


SCENARIO = """
name = "on-a-net"
duration_s = 5.0
[site]
id = "x1"
net = "{net}"
[site.origin]
lat_deg = 31.2
lon_deg = 121.4
[[icvs]]
id = "icv-1"
approach = "W"
maneuver = "left"
"""


def test_a_scenario_names_a_net_relative_to_its_file(tmp_path, monkeypatch):
    monkeypatch.setenv("VRC_CACHE_DIR", str(tmp_path / "cache"))
    net_file(tmp_path, lanes_per_approach=3)
    toml = tmp_path / "case.toml"
    toml.write_text(SCENARIO.format(net="junction.net.xml"), encoding="utf-8")
    monkeypatch.chdir("/")
    sc = load_scenario(str(toml))
    assert isinstance(sc.site, sitenet.NetSite) and sc.site_params.lanes_per_approach == 3
    assert sc.site.route("W", "left").cols == 5
    assert sc.data_files == ["junction.net.xml"]  # a copy of the scenario takes the net along
    again = load_scenario(str(toml))  # from the site cache this time
    assert again.site.layout_id == sc.site.layout_id


def test_a_net_scenario_refuses_the_parametric_geometry_keys(tmp_path):
    net_file(tmp_path)
    toml = tmp_path / "case.toml"
    toml.write_text(SCENARIO.format(net="junction.net.xml").replace('id = "x1"\n', 'id = "x1"\nlane_width_m = 3.0\n'),
                    encoding="utf-8")
    with pytest.raises(ConfigError, match=r"site\.lane_width_m.*the net sets it"):
        load_scenario(str(toml))


@pytest.mark.parametrize("content,needle", [
    ("this is not xml", "not a readable SUMO net"),
    ("<net><edge id='a'", "not a readable SUMO net"),
    ("<net></net>", "lacks the attribute 'version'"),
    ('<net version="1.20"></net>', "has no junction with roads into it"),
])
def test_a_bad_net_file_is_one_line_naming_the_cause(tmp_path, content, needle):
    (tmp_path / "bad.net.xml").write_text(content, encoding="utf-8")
    with pytest.raises(ConfigError) as ei:
        sitenet.read_net(tmp_path / "bad.net.xml")
    assert needle in str(ei.value) and "\n" not in str(ei.value)


def test_a_missing_net_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        sitenet.read_net(tmp_path / "nowhere.net.xml")


def test_a_three_arm_junction_names_the_missing_arm(tmp_path):
    files = sitenet.write_plain_xml(P, tmp_path)
    edg = files[1].read_text().splitlines()
    files[1].write_text("\n".join(ln for ln in edg if '"S_' not in ln) + "\n")
    con = files[2].read_text().splitlines()
    files[2].write_text("\n".join(ln for ln in con if '"S_' not in ln and 'S_in S_out' not in ln) + "\n")
    out = sitenet.run_netconvert(*files, tmp_path / "t.net.xml")
    with pytest.raises(ConfigError, match="lacks a road in and out on arm.s. S"):
        sitenet.read_net(out)


def test_netconvert_failing_or_missing_is_one_line(tmp_path):
    files = sitenet.write_plain_xml(P, tmp_path)
    files[1].write_text(files[1].read_text().replace('to="C"', 'to="NOWHERE"', 1))
    with pytest.raises(ConfigError) as ei:
        sitenet.run_netconvert(*files, tmp_path / "x.net.xml")
    msg = str(ei.value)
    assert msg.startswith("netconvert failed") and "NOWHERE" in msg and "\n" not in msg
    with pytest.raises(ConfigError, match="netconvert not found"):
        sitenet.run_netconvert(*files, tmp_path / "y.net.xml", binary=str(tmp_path / "no-netconvert"))


def test_vrc_sim_on_a_bad_net_prints_one_error_line_and_exits_2(procs, tmp_path):
    (tmp_path / "bad.net.xml").write_text("garbage", encoding="utf-8")
    toml = tmp_path / "case.toml"
    toml.write_text(SCENARIO.format(net="bad.net.xml"), encoding="utf-8")
    r = procs.run("sim", str(toml), timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "site.net" in lines[0]
    assert "not a readable SUMO net" in lines[0]


def test_the_demo_runs_on_its_net_as_on_the_parametric_site(tmp_path, monkeypatch):
    """vrc sim's run of the built-in scenario with its [site] replaced by the net of the same
    junction: the same outcome (no collision, the same gaps to within 5 cm)."""
    from common.link import resolve_links
    from vrc.sim import run_virtual

    monkeypatch.setenv("VRC_CACHE_DIR", str(tmp_path / "cache"))
    net_file(tmp_path)
    text = Path(SC.source).read_text(encoding="utf-8")
    for key in sitenet.GEOMETRY_KEYS:
        text = "\n".join(ln for ln in text.splitlines() if not ln.startswith(f"{key} ="))
    text = text.replace('[site]\nid = "x1"\n', '[site]\nid = "x1"\nnet = "junction.net.xml"\n')
    (tmp_path / "demo.toml").write_text(text + "\n", encoding="utf-8")
    on_net = load_scenario(str(tmp_path / "demo.toml"))
    assert isinstance(on_net.site, sitenet.NetSite)
    out = []
    for sc in (SC, on_net):
        res = run_virtual(sc, links=resolve_links(sc.links, "100ms", 0.0, [], []), duration_s=12.0)
        out.append(res.vehicle("icv-1"))
    param, net = out
    assert not param["collided"] and not net["collided"]
    for obj, gap in param["min_gap_m"].items():
        assert net["min_gap_m"][obj] == pytest.approx(gap, abs=0.05), obj


@SHARES_SITES
def test_a_rotated_junction_gives_the_rotated_arm_grids(tmp_path, param_site):
    """The same junction turned 20 degrees anticlockwise (netconvert's own turn curves): the
    arms keep their compass names, the arm grids are the parametric ones turned, every route is there."""
    import re

    th = np.radians(20.0)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])

    def turn(m: re.Match) -> str:
        x, y = rot @ np.array([float(m.group(1)), float(m.group(2))])
        return f"{x:.4f},{y:.4f}"

    def turn_node(m: re.Match) -> str:
        x, y = rot @ np.array([float(m.group(1)), float(m.group(2))])
        return f'x="{x:.4f}" y="{y:.4f}"'

    files = sitenet.write_plain_xml(P, tmp_path, turn_shapes=False)
    nod = files[0].read_text()
    nod = re.sub(r'x="([-\d.]+)" y="([-\d.]+)"', turn_node, nod)
    nod = re.sub(r"([-\d.]+),([-\d.]+)", turn, nod)
    files[0].write_text(nod)
    site = sitenet.build_net_site(sitenet.read_net(sitenet.run_netconvert(*files, tmp_path / "r.net.xml")), P)
    assert sorted(site.routes) == sorted(param_site.routes)
    for arm, ids in param_site.arm_ids.items():
        np.testing.assert_allclose(site.anchors[site.arm_ids[arm]], param_site.anchors[ids] @ rot.T, atol=0.02)
    # every drivable point of the junction and its arms is within the 2 m reach of an anchor
    g = np.arange(-70.0, 70.0, 0.5)
    pts = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    pts = pts[site.drivable_points(pts)]
    assert len(pts) > 1000 and cKDTree(site.anchors).query(pts)[0].max() < 2.0


@SHARES_SITES
def test_a_curved_arm_has_its_grid_on_the_lanes(tmp_path, net_site):
    """The north arm bends on its way out: its lane-centre columns lie on the lanes' own shapes
    (as netconvert drew them) and its centre column on the border between the two directions."""
    files = sitenet.write_plain_xml(P, tmp_path, turn_shapes=False)
    far = P.box_half_m + P.arm_length_m
    bend = f"0.0000,{far:.4f} 9.0000,{far - 25:.4f} 0.0000,{P.box_half_m + 12:.4f} 0.0000,0.0000"
    back = " ".join(reversed(bend.split()))
    edg = files[1].read_text().replace('<edge id="N_in" ', f'<edge id="N_in" shape="{bend}" ')
    files[1].write_text(edg.replace('<edge id="N_out" ', f'<edge id="N_out" shape="{back}" '))
    net = sitenet.read_net(sitenet.run_netconvert(*files, tmp_path / "c.net.xml"))
    site = sitenet.build_net_site(net, P)
    ids, lat = site.arm_ids["N"], site.arm_lat_m
    inbound = {ln.id: ln.shape for ln in net.arms["N"].inbound}
    for lane, shape in enumerate(inbound.values()):
        col = int(np.argmin(np.abs(lat - (lane + 0.5) * P.lane_width_m)))
        pts = site.anchors[ids[:, col]]
        assert max(to_polyline(pt, shape) for pt in pts) < 0.1, lane
    bent = site.anchors[ids[:, int(np.argmin(np.abs(lat)))]]
    assert bent[:, 0].max() > 5.0  # the grid follows the bend
    assert sorted(site.routes) == sorted(net_site.routes)  # the straight junction's, every one
