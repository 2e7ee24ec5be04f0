"""The baseline planners (cloud_agent/baselines.py) against a brute-force search
over every path of small lattices, ARA*'s epsilon bound, and LPA* against searches
from scratch after random cost changes."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from cloud_agent.baselines import BASELINES, LPAStar, SearchStats, arastar, astar, plan_with, row_heuristic
from cloud_agent.planner import Lattice, PlannerConfig, plan, riskocc_search, successors
from common.sitemap import ZONE_ENTRY, Route, SiteParams, build_site

CRUISE = 8.0


def grid_route(rows: int, cols: int, preset: np.ndarray | None = None) -> Route:
    """A straight eastbound lattice: row r at x = 2 r, column c at y = -1.75 c."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    xy = np.stack([2.0 * r, -1.75 * c], axis=2).astype(float)
    return Route(
        route_id=f"G{rows}x{cols}", approach="W", maneuver="straight", exit_arm="E",
        s=2.0 * np.arange(rows, dtype=float), zone=np.full(rows, ZONE_ENTRY), q=1.75 * (np.arange(cols) + 1.0),
        xy=xy, nodes=(r * cols + c).astype(np.int64),
        preset=np.ones((rows, cols), dtype=bool) if preset is None else preset,
        legal_lanes=(0,), col_lane=np.array([(k // 2) if k % 2 == 0 else -1 for k in range(cols)]),
    )


def brute_force(lat: Lattice) -> tuple[int, float]:
    """(furthest reachable row, cheapest cost of reaching it) over every path from
    the start under the movement rules, by exhaustive depth-first enumeration."""
    best = (lat.start[0], float(lat.score[lat.start]))

    def walk(node, cost):
        nonlocal best
        if (node[0], -cost) > (best[0], -best[1]):
            best = (node[0], cost)
        if node[0] == lat.last_row:
            return
        for nxt in successors(lat.feasible, node, lat.cut_corners):
            walk(nxt, cost + float(lat.score[nxt]))

    walk(lat.start, float(lat.score[lat.start]))
    return best


def assert_valid(lat: Lattice, nodes):
    assert nodes[0] == lat.start
    for a, b in itertools.pairwise(nodes):
        assert b in successors(lat.feasible, a, lat.cut_corners)


def random_lattice(rng, cut_corners: bool, prune: bool, rows=(6, 10), cols=(2, 5),
                   levels=None) -> tuple[Lattice, PlannerConfig]:
    """Random preset holes, risk either continuous or in a few levels, a start near
    row 0 or 1. ``levels``: risk only from these (all feasible ones make the greedy
    and the inflated searches go wrong more often)."""
    n_rows, n_cols = int(rng.integers(*rows)), int(rng.integers(*cols))
    preset = rng.uniform(size=(n_rows, n_cols)) > 0.12
    route = grid_route(n_rows, n_cols, preset)
    if levels is not None:
        risk = rng.choice(levels, n_rows * n_cols)
    elif rng.random() < 0.5:
        risk = rng.uniform(0.0, 0.8, n_rows * n_cols)
    else:
        risk = rng.choice([0.0, 0.2, 0.45, 0.7], n_rows * n_cols)
    start = route.xy[int(rng.integers(0, 2)), int(rng.integers(0, n_cols))] + rng.normal(0, 0.3, 2)
    cfg = PlannerConfig(cut_corners=cut_corners, prune_dead_ends=prune, w_risk=float(rng.choice([1.0, 3.0])))
    return Lattice.build(route, risk, start, cfg), cfg


SEARCHES = {**BASELINES, "lpastar": lambda lat, cfg: LPAStar()(lat, cfg),
            "riskocc-global": lambda lat, cfg: riskocc_search(lat, PlannerConfig(strategy="global"))}


@pytest.mark.parametrize("name", sorted(SEARCHES))
def test_every_planner_finds_the_brute_force_optimum(name):
    rng = np.random.default_rng(1)
    reached = unreachable = 0
    for k in range(100):
        wide = dict(rows=(8, 11), cols=(3, 6), levels=(0.0, 0.2, 0.45)) if k >= 60 else {}
        lat, cfg = random_lattice(rng, cut_corners=bool(k % 2), prune=bool(k % 3), **wide)
        row, cost = brute_force(lat)
        nodes = SEARCHES[name](lat, cfg)
        assert_valid(lat, nodes)
        assert nodes[-1][0] == row
        assert lat.cost(nodes) == pytest.approx(cost, abs=1e-9)
        reached += row == lat.last_row
        unreachable += row < lat.last_row
    assert reached >= 10 and unreachable >= 5  # both cases exercised


def test_riskocc_local_is_never_cheaper_than_the_optimum():
    rng = np.random.default_rng(2)
    worse = 0
    for _ in range(60):
        lat, cfg = random_lattice(rng, cut_corners=False, prune=True, cols=(3, 6), levels=(0.0, 0.2, 0.45))
        row, cost = brute_force(lat)
        nodes = riskocc_search(lat, PlannerConfig(preview_rows=0))
        assert_valid(lat, nodes)
        if nodes[-1][0] == row:
            assert lat.cost(nodes) >= cost - 1e-9
            worse += lat.cost(nodes) > cost + 1e-9
    assert worse >= 3  # greedy is sometimes suboptimal, as the paper notes


def test_heuristic_is_admissible_and_consistent():
    rng = np.random.default_rng(3)
    for _ in range(30):
        lat, cfg = random_lattice(rng, cut_corners=False, prune=False)
        h = row_heuristic(lat, cfg)
        row, cost = brute_force(lat)
        if row == lat.last_row:
            assert h[lat.start[0]] <= cost - lat.score[lat.start] + 1e-12
        for r in range(lat.start[0], lat.last_row):
            assert h[r] - h[r + 1] <= lat.score[r + 1].min() + 1e-12
        assert h[lat.last_row] == 0.0


def test_arastar_solutions_respect_their_epsilon_bound():
    rng = np.random.default_rng(4)
    inflated = 0
    for _ in range(60):
        lat, cfg = random_lattice(rng, cut_corners=False, prune=True, rows=(8, 11), cols=(3, 6),
                                  levels=(0.0, 0.2, 0.45))
        row, best = brute_force(lat)
        stats = SearchStats()
        nodes = arastar(lat, cfg, stats, epsilons=(4.0, 2.0, 1.3, 1.0))
        if row < lat.last_row:
            assert stats.solutions == []
            continue
        eps = [e for e, _ in stats.solutions]
        assert eps == sorted(eps, reverse=True) and eps[-1] == 1.0
        for e, c in stats.solutions:
            assert best - 1e-9 <= c <= e * best + 1e-9
        assert lat.cost(nodes) == pytest.approx(best, abs=1e-9)
        inflated += stats.solutions[0][1] > best + 1e-9
    assert inflated >= 1  # the first, inflated search was sometimes suboptimal


def test_arastar_rejects_a_bad_schedule():
    lat, cfg = random_lattice(np.random.default_rng(0), False, True)
    for bad in ((), (1.0, 2.0), (2.0, 0.5)):
        with pytest.raises(ValueError, match="epsilons"):
            arastar(lat, cfg, epsilons=bad)


def test_lpastar_repairs_to_the_from_scratch_answer_after_random_cost_changes():
    rng = np.random.default_rng(5)
    route = grid_route(14, 4)
    cfg = PlannerConfig()
    start = route.xy[0, 1]
    risk = rng.uniform(0.0, 0.45, route.nodes.size)
    lpa = LPAStar()
    fresh_expansions = 0
    for _frame in range(40):
        k = int(rng.integers(1, 6))
        idx = rng.choice(route.nodes.size, k, replace=False)
        risk[idx] = rng.choice([0.0, 0.2, 0.45, 0.9], k)  # 0.9: the node becomes infeasible
        lat = Lattice.build(route, risk, start, cfg)
        nodes = lpa(lat, cfg)
        scratch = LPAStar()
        ref = scratch(lat, cfg)
        fresh_expansions += scratch.stats["expanded"]
        row, cost = brute_force(lat)
        assert_valid(lat, nodes)
        assert nodes[-1][0] == row == ref[-1][0]
        assert lat.cost(nodes) == pytest.approx(cost, abs=1e-9)
        assert lat.cost(ref) == pytest.approx(cost, abs=1e-9)
    assert lpa.stats["fresh"] == 1 and lpa.stats["repaired"] == 39
    assert lpa.stats["expanded"] < 0.7 * fresh_expansions  # the repairs reused the search


def test_lpastar_starts_afresh_when_the_start_node_moves():
    route = grid_route(10, 3)
    cfg = PlannerConfig()
    risk = np.zeros(route.nodes.size)
    lpa = LPAStar()
    for r in (0, 0, 1, 2, 2):
        lat = Lattice.build(route, risk, route.xy[r, 0] + [0.1, 0.0], cfg)
        nodes = lpa(lat, cfg)
        assert nodes[0] == (r, 0) and lat.cost(nodes) == pytest.approx(brute_force(lat)[1], abs=1e-9)
    assert lpa.stats["fresh"] == 3 and lpa.stats["repaired"] == 2


def test_plan_with_a_baseline_on_the_site_equals_the_global_strategy():
    site = build_site(SiteParams("x1", 31.23, 121.47))
    left = site.route("W", "left")
    rng = np.random.default_rng(6)
    for _ in range(10):
        risk = (rng.uniform(size=site.n_anchors) > 0.85) * 0.9
        start = left.xy[int(rng.integers(0, 25)), 0]
        glo = plan(left, risk, start, PlannerConfig(strategy="global"), CRUISE)
        for search in (astar, LPAStar()):
            res = plan_with(search, left, risk, start, PlannerConfig(), CRUISE)
            assert res.cost == pytest.approx(glo.cost, abs=1e-9)
            assert res.reaches_destination == glo.reaches_destination
            assert len(res.points) == len(res.speed_limit) >= 1


def test_lpastar_on_the_site_while_the_icv_creeps_forward():
    """The case of the planner benchmark: every cost changes each frame (the ICV moves,
    so |ICV - dest| does), the start node stays, the destination lane is risk-free
    (the heuristic is exact along it, keys tie with the goal's up to rounding)."""
    site = build_site(SiteParams("x1", 31.23, 121.47))
    left = site.route("W", "left")
    rng = np.random.default_rng(7)
    risk = np.zeros(site.n_anchors)
    lpa = LPAStar()
    cfg = PlannerConfig()
    for k in range(40):
        cells = rng.integers(0, left.rows, 4), rng.integers(0, left.cols, 4)
        risk[left.nodes[cells]] = rng.choice([0.0, 0.3, 0.8], 4)
        start = left.xy[10, 0] + [0.02 * k, 0.0]  # eastbound on the west arm: the same start node
        lat = Lattice.build(left, risk, start, cfg)
        nodes = lpa(lat, cfg)
        ref = astar(lat, cfg)
        assert_valid(lat, nodes)
        assert nodes[-1][0] == ref[-1][0]
        assert lat.cost(nodes) == pytest.approx(lat.cost(ref), abs=1e-9)
    assert lpa.stats["repaired"] == 39
