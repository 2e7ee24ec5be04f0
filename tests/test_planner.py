"""The RiskOcc section-5 planner on the real site lattice and on a hand-made one."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from cloud_agent.planner import PlannerConfig, completable, plan
from common.errors import ConfigError
from common.sitemap import ZONE_BOX, ZONE_ENTRY, ZONE_EXIT, ZONE_SOLID, Route, SiteParams, build_site

CRUISE = 8.0
STRATEGIES = ("local", "global")
ROW_M, COL_M = 2.0, 1.75


@pytest.fixture(scope="module")
def site():
    return build_site(SiteParams("x1", 31.23, 121.47))


@pytest.fixture(scope="module")
def left(site):
    return site.route("W", "left")


def small_route(rows: int = 12, solid: tuple[int, int] = (6, 9)) -> Route:
    """A straight eastbound lattice: row r at x = 2 r, column c at y = -1.75 c; only
    column 0 (the legal lane) is preset in rows solid[0]..solid[1]-1."""
    cols = 3
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    xy = np.stack([ROW_M * r, -COL_M * c], axis=2).astype(float)
    zone = np.full(rows, ZONE_ENTRY)
    zone[solid[0]:solid[1]] = ZONE_SOLID
    zone[solid[1]:] = ZONE_EXIT
    preset = np.ones((rows, cols), dtype=bool)
    preset[solid[0]:solid[1], 1:] = False
    return Route(
        route_id="T-straight", approach="W", maneuver="straight", exit_arm="E",
        s=ROW_M * np.arange(rows, dtype=float), zone=zone, q=COL_M * (np.arange(cols) + 1.0),
        xy=xy, nodes=(r * cols + c).astype(np.int64), preset=preset, legal_lanes=(0,),
        col_lane=np.array([0, -1, 1]),
    )


def risk_on(route: Route, n_anchors: int, cells, value=1.0) -> np.ndarray:
    risk = np.zeros(n_anchors)
    for rc in cells:
        risk[route.nodes[rc]] = value
    return risk


def assert_legal(route: Route, risk: np.ndarray, res, threshold=0.5):
    """Every node after the start is preset, feasible and one column from the previous."""
    rows = [n[0] for n in res.nodes]
    assert rows == list(range(rows[0], rows[0] + len(rows)))
    for a, b in itertools.pairwise(res.nodes):
        assert abs(a[1] - b[1]) <= 1
        assert route.preset[b]
        assert risk[route.nodes[b]] < threshold
    assert route.preset[res.nodes[0]]


def assert_speed_sane(res):
    assert np.all(res.speed_limit >= 0.0)
    assert np.all(res.speed_limit <= CRUISE + 1e-12)
    assert len(res.speed_limit) == len(res.points)


# --------------------------------------------------------------------------- free road
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_zero_risk_follows_the_legal_lane_to_the_destination(site, left, strategy):
    start = left.xy[5, 0] + np.array([0.4, 0.1])
    res = plan(left, np.zeros(site.n_anchors), start, PlannerConfig(strategy=strategy), CRUISE)
    assert res.reaches_destination and res.stop_xy is None
    assert [c for _, c in res.nodes] == [0] * len(res.nodes)
    assert res.nodes[-1][0] == left.rows - 1
    np.testing.assert_array_equal(res.points[0], start)
    np.testing.assert_array_equal(res.points[-1], left.dest_xy)
    # the smoothed path stays on the lane-0 centre line (a 90 degree arc in the box)
    lane = left.centreline(0)
    dense = np.concatenate([np.linspace(a, b, 20) for a, b in itertools.pairwise(lane)])
    off = np.min(np.linalg.norm(res.points[:, None] - dense[None], axis=2), axis=1)
    assert off.max() < 0.25
    steps = np.linalg.norm(np.diff(res.points, axis=0), axis=1)
    assert steps.max() < 0.5 * 1.05
    assert res.speed_limit[-1] > 0
    assert_speed_sane(res)
    # on the arc (radius 14.75 m) the lateral-acceleration limit applies
    assert res.speed_limit.min() < math.sqrt(3.0 * 14.75) * 1.15


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_outer_lane_start_changes_lanes_before_the_solid_zone(site, left, strategy):
    start = left.xy[2, 2]
    res = plan(left, np.zeros(site.n_anchors), start, PlannerConfig(strategy=strategy), CRUISE)
    assert res.reaches_destination
    for r, c in res.nodes:
        if left.zone[r] in (ZONE_SOLID, ZONE_BOX):
            assert c == 0
    assert_legal(left, np.zeros(site.n_anchors), res)


# --------------------------------------------------------------------------- blockages
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_blocked_exit_lane_is_passed_in_the_next_lane(site, left, strategy):
    exit_rows = np.flatnonzero(left.zone == ZONE_EXIT)
    block = [(int(r), 0) for r in exit_rows[8:14]]
    risk = risk_on(left, site.n_anchors, block)
    start = left.xy[10, 0]
    res = plan(left, risk, start, PlannerConfig(strategy=strategy), CRUISE)
    assert_legal(left, risk, res)
    assert res.reaches_destination
    assert not set(block) & set(res.nodes)
    blocked_xy = np.array([left.xy[b] for b in block])
    gap = np.linalg.norm(res.points[:, None] - blocked_xy[None], axis=2).min()
    assert gap > COL_M / 2  # the nearest lattice node of every path point is never a blocked one
    assert_speed_sane(res)


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_blocked_legal_lane_in_the_solid_zone_stops_before_it(site, left, strategy):
    """No lane change is allowed in the solid zone: the path must stop, not swerve."""
    solid_rows = np.flatnonzero(left.zone == ZONE_SOLID)
    blocked_row = int(solid_rows[5])
    risk = risk_on(left, site.n_anchors, [(blocked_row, 0)])
    res = plan(left, risk, left.xy[3, 0], PlannerConfig(strategy=strategy), CRUISE)
    assert not res.reaches_destination
    assert res.nodes[-1] == (blocked_row - 1, 0)
    assert_legal(left, risk, res)
    assert res.speed_limit[-1] == 0.0


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_full_blockage_stops_before_the_blocked_row(site, left, strategy):
    exit_rows = np.flatnonzero(left.zone == ZONE_EXIT)
    blocked_row = int(exit_rows[10])
    risk = risk_on(left, site.n_anchors, [(blocked_row, c) for c in range(left.cols)])
    res = plan(left, risk, left.xy[12, 0], PlannerConfig(strategy=strategy), CRUISE)
    assert not res.reaches_destination
    assert res.nodes[-1][0] == blocked_row - 1
    np.testing.assert_array_equal(res.stop_xy, left.xy[res.nodes[-1]])
    np.testing.assert_array_equal(res.points[-1], res.stop_xy)
    # the exit arm runs north: no point lies beyond the stop point
    assert res.points[:, 1].max() <= res.stop_xy[1] + 1e-9
    assert res.speed_limit[-1] == 0.0
    # never faster than a stop at 2.5 m/s^2 allows
    seg = np.linalg.norm(np.diff(res.points, axis=0), axis=1)
    to_end = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
    assert np.all(res.speed_limit <= np.sqrt(2 * 2.5 * to_end) + 1e-9)
    assert_speed_sane(res)


def test_small_route_full_blockage_and_stop_speed():
    route = small_route()
    risk = risk_on(route, route.nodes.size, [(4, c) for c in range(3)], 0.7)
    res = plan(route, risk, np.array([0.0, -3.5]), PlannerConfig(), CRUISE)
    assert not res.reaches_destination and res.nodes[-1][0] == 3
    assert res.points[:, 0].max() <= ROW_M * 3 + 1e-9
    assert res.speed_limit[-1] == 0.0
    assert np.all(np.diff(res.speed_limit[-4:]) < 0)


# --------------------------------------------------------------------------- rules
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_never_uses_a_non_preset_or_risky_node(site, left, strategy):
    rng = np.random.default_rng(11)
    for _ in range(30):
        risk = rng.uniform(0.0, 0.7, site.n_anchors)
        start = left.xy[int(rng.integers(0, 30)), int(rng.integers(0, 3))]
        res = plan(left, risk, start, PlannerConfig(strategy=strategy), CRUISE)
        assert_legal(left, risk, res)
        assert_speed_sane(res)
        for r, c in res.nodes:
            if left.zone[r] in (ZONE_SOLID, ZONE_BOX):
                assert c == 0


def test_paper_mode_without_dead_end_pruning_can_trap_the_greedy_search():
    """Greedy and in the outer lane, with the lane line a little riskier: the paper's
    local search stays in lane 1 until the solid line ends the path; pruning the
    dead ends keeps it completable."""
    route = small_route()
    risk = risk_on(route, route.nodes.size, [(r, 1) for r in range(route.rows)], 0.1)
    start = route.xy[0, 2]
    paper = plan(route, risk, start, PlannerConfig(prune_dead_ends=False, preview_rows=0), CRUISE)
    assert not paper.reaches_destination and paper.nodes[-1] == (5, 2)
    ours = plan(route, risk, start, PlannerConfig(), CRUISE)
    assert ours.reaches_destination
    assert_legal(route, risk, ours)


def test_completable_mask():
    ok = completable(small_route())
    # No corner cutting: (5, 1) -> (6, 0) would need (6, 1), which the solid zone forbids,
    # so a lane change must be finished one row before the solid zone starts.
    assert ok[5].tolist() == [True, False, False]
    assert ok[4].tolist() == [True, True, False]
    assert ok[3].tolist() == [True, True, True]
    assert ok[6:9, 1:].sum() == 0


# --------------------------------------------------------------------------- strategies
def test_global_cost_is_never_above_local(site, left):
    rng = np.random.default_rng(5)
    compared, better = 0, 0
    for _ in range(40):
        risk = rng.uniform(0.0, 0.6, site.n_anchors)
        start = left.xy[int(rng.integers(0, 20)), int(rng.integers(0, 3))]
        loc = plan(left, risk, start, PlannerConfig(strategy="local"), CRUISE)
        glo = plan(left, risk, start, PlannerConfig(strategy="global"), CRUISE)
        assert glo.nodes[-1][0] >= loc.nodes[-1][0]  # global reaches at least as far
        if glo.nodes[-1][0] == loc.nodes[-1][0]:
            compared += 1
            assert glo.cost <= loc.cost + 1e-9
            better += glo.cost < loc.cost - 1e-9
    assert compared >= 10 and better >= 1


def test_global_is_optimal_by_enumeration():
    """All 3^(R-1) column sequences on a small lattice: DP finds the cheapest."""
    route = small_route(rows=8, solid=(8, 8))
    rng = np.random.default_rng(2)
    for _ in range(5):
        risk = rng.uniform(0.0, 0.45, route.nodes.size)
        start_xy = route.xy[0, 1]
        res = plan(route, risk, start_xy, PlannerConfig(strategy="global"), CRUISE)
        dest = route.dest_xy
        d0 = np.linalg.norm(start_xy - dest)
        score = risk[route.nodes] + np.linalg.norm(route.xy - dest, axis=2) / d0
        best = math.inf
        for steps in itertools.product((-1, 0, 1), repeat=route.rows - 1):
            cols = np.cumsum((1,) + steps)
            if cols.min() < 0 or cols.max() > 2:
                continue
            best = min(best, sum(score[r, c] for r, c in enumerate(cols)))
        assert res.reaches_destination
        assert res.cost == pytest.approx(best, abs=1e-12)


# --------------------------------------------------------------------------- start
def test_start_node_behind_the_vehicle_is_not_emitted():
    route = small_route()
    start = np.array([ROW_M * 3 + 0.6, -0.1])  # just past row 3
    res = plan(route, np.zeros(route.nodes.size), start, PlannerConfig(), CRUISE)
    assert res.nodes[0] == (3, 0)
    np.testing.assert_array_equal(res.points[0], start)
    assert np.all(np.diff(res.points[:, 0]) > 0)  # never goes back to the node behind


def test_stop_node_behind_the_vehicle_gives_a_single_stop_point():
    route = small_route()
    risk = risk_on(route, route.nodes.size, [(4, c) for c in range(3)])
    start = np.array([ROW_M * 3 + 0.6, 0.0])
    res = plan(route, risk, start, PlannerConfig(), CRUISE)
    assert not res.reaches_destination and res.nodes == [(3, 0)]
    np.testing.assert_array_equal(res.points, [start])
    np.testing.assert_array_equal(res.speed_limit, [0.0])
    np.testing.assert_array_equal(res.stop_xy, route.xy[3, 0])


def test_start_node_is_taken_even_when_risky():
    route = small_route()
    risk = risk_on(route, route.nodes.size, [(2, 0)], 0.9)
    res = plan(route, risk, route.xy[2, 0], PlannerConfig(), CRUISE)
    assert res.nodes[0] == (2, 0) and res.reaches_destination
    assert res.speed_limit[0] == pytest.approx(CRUISE * (1 - 0.5 * 0.9))


def test_horizon_rows_limits_the_plan():
    route = small_route()
    res = plan(route, np.zeros(route.nodes.size), route.xy[1, 0], PlannerConfig(horizon_rows=4), CRUISE)
    assert [n[0] for n in res.nodes] == [1, 2, 3, 4, 5]
    assert res.reaches_destination and res.speed_limit[-1] > 0


def test_risk_slows_down():
    route = small_route()
    risk = np.full(route.nodes.size, 0.4)
    res = plan(route, risk, route.xy[0, 0], PlannerConfig(), CRUISE)
    np.testing.assert_allclose(res.speed_limit, CRUISE * (1 - 0.5 * 0.4))


# --------------------------------------------------------------------------- config
@pytest.mark.parametrize("kwargs, field", [
    ({"threshold": 0.0}, "threshold"),
    ({"threshold": 1.5}, "threshold"),
    ({"w_risk": -1.0}, "w_risk"),
    ({"strategy": "astar"}, "strategy"),
    ({"step_m": 0.0}, "step_m"),
    ({"smooth_sigma_nodes": -1.0}, "smooth_sigma_nodes"),
    ({"risk_slowdown": 1.2}, "risk_slowdown"),
    ({"horizon_rows": 0}, "horizon_rows"),
    ({"a_lat_max_mps2": float("inf")}, "a_lat_max_mps2"),
])
def test_config_validation_names_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        PlannerConfig(**kwargs)


def test_config_from_dict():
    cfg = PlannerConfig.from_dict({"strategy": "global", "threshold": 0.6, "horizon_rows": 20})
    assert (cfg.strategy, cfg.threshold, cfg.horizon_rows) == ("global", 0.6, 20)
    with pytest.raises(ConfigError, match="treshold"):
        PlannerConfig.from_dict({"treshold": 0.5})


def test_bad_inputs(left):
    with pytest.raises(ValueError, match="anchor_risk"):
        plan(left, np.zeros(3), left.xy[0, 0], PlannerConfig(), CRUISE)
    with pytest.raises(ValueError, match="cruise"):
        plan(left, np.zeros(left.nodes.max() + 1), left.xy[0, 0], PlannerConfig(), -1.0)


def test_a_lane_change_never_cuts_the_corner_of_a_blocked_node(site, left):
    """On random risk maps, every diagonal step has both corner nodes feasible."""
    rng = np.random.default_rng(11)
    changes = 0
    for strategy in ("local", "global"):
        for _ in range(30):
            risk = (rng.uniform(0.0, 1.0, site.n_anchors) > 0.8).astype(float)
            res = plan(left, risk, left.xy[0, 1], PlannerConfig(strategy=strategy), CRUISE)
            for (r0, c0), (r1, c1) in zip(res.nodes, res.nodes[1:]):
                if c1 != c0:
                    changes += 1
                    assert risk[left.nodes[r0, c1]] < 0.5 and risk[left.nodes[r1, c0]] < 0.5
    assert changes > 10  # the property was exercised


# --------------------------------------------------------------------------- strategies by hand
def trap_route_and_risk():
    """4 rows x 3 columns, all preset, start (0, 1). Risk by row (w_dis = 0, so the
    score is the risk): row 1 = [0.1, 0.3, 0.4], row 2 = [0.45, 0.45, 0.0], row 3 =
    [0.1, 0.1, 0.0]. Greedy takes (1, 0), then 0.45 and 0.1: 0.65 in total; the best
    path is (1, 1) -> (2, 2) -> (3, 2): 0.3."""
    route = small_route(rows=4, solid=(4, 4))
    risk = np.zeros(route.nodes.size)
    for (r, c), v in {(1, 0): 0.1, (1, 1): 0.3, (1, 2): 0.4, (2, 0): 0.45, (2, 1): 0.45, (2, 2): 0.0,
                     (3, 0): 0.1, (3, 1): 0.1}.items():
        risk[route.nodes[r, c]] = v
    return route, risk


def test_global_beats_local_on_a_hand_checked_lattice():
    route, risk = trap_route_and_risk()
    start = route.xy[0, 1]
    paper = plan(route, risk, start, PlannerConfig.paper(w_dis=0.0), CRUISE)
    ours = plan(route, risk, start, PlannerConfig(w_dis=0.0), CRUISE)
    glo = plan(route, risk, start, PlannerConfig(strategy="global", w_dis=0.0), CRUISE)
    assert paper.nodes == [(0, 1), (1, 0), (2, 0), (3, 0)] and paper.cost == pytest.approx(0.65)
    # ours ranks by the worst risk of the column over 4 rows: (1, 2) with 0.4 wins over 0.45
    assert ours.nodes == [(0, 1), (1, 2), (2, 2), (3, 2)] and ours.cost == pytest.approx(0.4)
    assert glo.nodes == [(0, 1), (1, 1), (2, 2), (3, 2)] and glo.cost == pytest.approx(0.3)
    for res in (paper, ours, glo):
        assert_legal(route, risk, res)


def test_paper_config_switches_off_our_choices():
    cfg = PlannerConfig.paper()
    assert (cfg.prune_dead_ends, cfg.preview_rows, cfg.cut_corners, cfg.strategy) == (False, 0, True, "local")
    ours = PlannerConfig()
    assert (ours.prune_dead_ends, ours.preview_rows, ours.cut_corners) == (True, 4, False)
    assert PlannerConfig.from_dict({"cut_corners": True}).cut_corners is True
    with pytest.raises(ConfigError, match="cut_corners"):
        PlannerConfig(cut_corners=1)


def test_corner_cutting_only_when_configured():
    """Column 0 blocked from row 3 on: from (2, 0) the diagonal to (3, 1) passes the
    blocked corner (3, 0). The paper's rule takes it; ours does not, so without the
    preview the greedy search stops at (2, 0), and with it leaves column 0 early."""
    route = small_route(rows=8, solid=(8, 8))
    risk = risk_on(route, route.nodes.size, [(r, 0) for r in range(3, 8)])
    start = route.xy[0, 0]
    paper = plan(route, risk, start, PlannerConfig.paper(), CRUISE)
    assert paper.reaches_destination and (2, 0) in paper.nodes and (3, 1) in paper.nodes
    no_preview = plan(route, risk, start, PlannerConfig(preview_rows=0), CRUISE)
    assert not no_preview.reaches_destination and no_preview.nodes[-1] == (2, 0)  # the corner is not cut
    ours = plan(route, risk, start, PlannerConfig(), CRUISE)  # the preview leaves column 0 at once
    assert ours.reaches_destination and ours.nodes[:2] == [(0, 0), (1, 1)]
    for res in (no_preview, ours):
        for (r0, c0), (r1, c1) in itertools.pairwise(res.nodes):
            if c1 != c0:
                assert risk[route.nodes[r0, c1]] < 0.5 and risk[route.nodes[r1, c0]] < 0.5


def test_completable_follows_the_preset_and_the_corner_rule():
    route = small_route()
    assert completable(route)[5].tolist() == [True, False, False]
    assert completable(route, cut_corners=True)[5].tolist() == [True, True, False]
    other = small_route()
    other.preset = other.preset.copy()
    other.preset[6:9, 1] = True  # the lane line open through the solid zone
    assert completable(other)[5].tolist() == [True, True, False]
    assert completable(route)[5].tolist() == [True, False, False]  # no answer carried over


def test_speed_limit_slows_down_ahead_of_risk():
    """Risk 0.4 from row 8 on: 8 * (1 - 0.5 * 0.4) = 6.4 m/s there, and before it at
    most sqrt(6.4^2 + 2 * 2.5 * d) at distance d from the first risky point."""
    route = small_route(rows=14, solid=(14, 14))
    risk = risk_on(route, route.nodes.size, [(r, c) for r in range(8, 14) for c in range(3)], 0.4)
    res = plan(route, risk, route.xy[0, 0], PlannerConfig(), CRUISE)
    assert res.reaches_destination
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(res.points, axis=0), axis=1))])
    risky = res.points[:, 0] > 7 * ROW_M + ROW_M / 2  # nearest node in row 8 or later
    i0 = int(np.argmax(risky))
    np.testing.assert_allclose(res.speed_limit[risky], 6.4, atol=1e-9)
    expected = np.minimum(CRUISE, np.sqrt(6.4**2 + 2 * 2.5 * (s[i0] - s[:i0])))
    np.testing.assert_allclose(res.speed_limit[:i0], expected, atol=1e-9)
    assert res.speed_limit[i0 - 1] < 6.7 and res.speed_limit[0] == CRUISE
