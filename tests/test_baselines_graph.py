"""The full-graph baselines (cloud_agent/baselines.py, "the full anchor graph"): the graph
itself, the heuristic, and A*, Dijkstra, ARA* and LPA* against an independent Bellman-Ford
on small random graphs and on the built-in site."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from cloud_agent.baselines import (
    GRAPH_BASELINES,
    AnchorGraph,
    GraphFrame,
    GraphLPAStar,
    SearchStats,
    finish_graph,
    graph_arastar,
    graph_astar,
    graph_dijkstra,
)
from cloud_agent.planner import PlannerConfig, start_node
from common.scenario import load_scenario
from common.sitemap import ZONE_ENTRY, Route

INF = math.inf


def random_problem(rng, rows=(5, 9), cols=(2, 5), extra=(0, 25)):
    """A jittered lattice of ``rows x cols`` anchors (2 m apart) as the route, plus anchors
    scattered beside it that only the full graph can use; risk continuous or in levels."""
    n_rows, n_cols = int(rng.integers(*rows)), int(rng.integers(*cols))
    r, c = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
    xy = np.stack([2.0 * r, -2.0 * c], axis=2) + rng.uniform(-0.3, 0.3, (n_rows, n_cols, 2))
    n_extra = int(rng.integers(*extra))
    scatter = np.stack([rng.uniform(-2, 2 * n_rows, n_extra), rng.uniform(-2 * n_cols - 4, 4, n_extra)], axis=1)
    anchors = np.concatenate([xy.reshape(-1, 2), scatter])
    route = Route(route_id=f"R{n_rows}x{n_cols}", approach="W", maneuver="straight", exit_arm="E",
                  s=2.0 * np.arange(n_rows, dtype=float), zone=np.full(n_rows, ZONE_ENTRY),
                  q=2.0 * (np.arange(n_cols) + 1.0), xy=xy, nodes=(r * n_cols + c).astype(np.int64),
                  preset=rng.uniform(size=(n_rows, n_cols)) > 0.1, legal_lanes=(0,),
                  col_lane=np.array([(k // 2) if k % 2 == 0 else -1 for k in range(n_cols)]))
    route.preset[-1, 0] = True  # the destination's node (dest_xy) is preset
    if rng.random() < 0.5:
        risk = rng.uniform(0.0, 0.8, len(anchors))
    else:
        risk = rng.choice([0.0, 0.2, 0.45, 0.7], len(anchors))
    graph = AnchorGraph.build(anchors, 2.0)
    start = xy[int(rng.integers(0, 2)), int(rng.integers(0, n_cols))] + rng.normal(0, 0.3, 2)
    cfg = PlannerConfig(w_risk=float(rng.choice([1.0, 3.0])))
    return graph, route, risk, start, cfg


def bellman_ford(fr: GraphFrame) -> list[float]:
    """Cheapest cost from the start to every anchor (node scores summed, the start's included),
    by relaxing every edge until nothing changes."""
    g = [INF] * fr.graph.n
    g[fr.start] = fr.score[fr.start]
    for _ in range(fr.graph.n):
        changed = False
        for u in range(fr.graph.n):
            if g[u] == INF:
                continue
            for v in fr.graph.nbrs[u]:
                if fr.feasible[v] and g[u] + fr.score[v] < g[v] - 1e-12:
                    g[v] = g[u] + fr.score[v]
                    changed = True
        if not changed:
            break
    return g


def assert_valid(fr: GraphFrame, path):
    assert path[0] == fr.start
    for a, b in itertools.pairwise(path):
        assert b in fr.graph.nbrs[a] and fr.feasible[b]


SEARCHES = {**GRAPH_BASELINES, "lpastar-graph": lambda fr, cfg: GraphLPAStar()(fr, cfg)}


# ----------------------------------------------------------------------------- the graph
def test_graph_is_8_connected_on_a_square_grid_and_symmetric():
    xy = np.stack(np.meshgrid(np.arange(6.0), np.arange(5.0), indexing="ij"), axis=2).reshape(-1, 2) * 1.9
    g = AnchorGraph.build(xy, 1.9)
    deg = [len(a) for a in g.nbrs]
    inner = [i for i, (x, y) in enumerate(xy) if 0 < x < 5 * 1.9 and 0 < y < 4 * 1.9]
    assert all(deg[i] == 8 for i in inner)
    assert deg[0] == 3  # a corner
    assert all(i in g.nbrs[j] for i in range(g.n) for j in g.nbrs[i])
    assert g.max_edge_m == pytest.approx(1.9 * math.sqrt(2))
    assert g.n_edges == sum(deg) // 2
    # without a resolution it takes the median nearest-neighbour spacing: the same graph
    assert AnchorGraph.build(xy).nbrs == g.nbrs


def test_graph_of_the_builtin_site():
    site = load_scenario("occluded-pedestrian").site
    g = AnchorGraph.of_site(site)
    assert g.n == site.n_anchors and g.resolution_m == site.params.resolution_m
    assert g.max_edge_m <= 1.5 * 1.9 + 1e-9
    d = np.linalg.norm(site.anchors[:, None] - site.anchors[None], axis=2)  # brute force: every pair
    want = {(i, j) for i, j in zip(*np.nonzero(d <= 1.5 * 1.9), strict=True) if i < j}
    assert {(i, j) for i in range(g.n) for j in g.nbrs[i] if i < j} == want
    # the arms' Frenet grid (rows 1.9 m, columns 1.75 m apart): its inner anchors have 8 neighbours
    ids = site.arm_ids["W"]
    assert all(len(g.nbrs[int(a)]) == 8 for a in ids[1:-1, 1:-1].ravel())


def test_graph_rejects_bad_anchors():
    with pytest.raises(ValueError):
        AnchorGraph.build(np.zeros((0, 2)))
    with pytest.raises(ValueError):
        AnchorGraph.build([[0.0, 0.0], [math.nan, 1.0]])


# ----------------------------------------------------------------------------- the searches
def test_heuristic_is_consistent_and_zero_at_the_goals():
    rng = np.random.default_rng(3)
    for _ in range(40):
        fr = GraphFrame.build(*random_problem(rng)[:4], PlannerConfig())
        assert all(fr.h[a] == 0.0 for a in fr.goals)
        for u in range(fr.graph.n):
            for v in fr.graph.nbrs[u]:
                assert fr.h[u] <= fr.score[v] + fr.h[v] + 1e-12, (u, v)


@pytest.mark.parametrize("name", sorted(SEARCHES))
def test_every_full_graph_search_finds_the_bellman_ford_optimum(name):
    rng = np.random.default_rng(11)
    reached = unreached = 0
    for _ in range(60):
        graph, route, risk, start, cfg = random_problem(rng)
        fr = GraphFrame.build(graph, route, risk, start, cfg)
        best = bellman_ford(fr)
        path = SEARCHES[name](fr, cfg)
        assert_valid(fr, path)
        goal_cost = min(best[a] for a in fr.goals)
        if goal_cost < INF:
            reached += 1
            assert path[-1] in fr.goals
            assert fr.cost(path) == pytest.approx(goal_cost, rel=1e-9, abs=1e-12)
        else:  # no goal reachable: the reached anchor nearest the destination, the cheapest among equals
            unreached += 1
            end = min((a for a in range(graph.n) if best[a] < INF), key=lambda a: (fr.dest_dist[a], best[a]))
            assert path[-1] == end and fr.cost(path) == pytest.approx(best[end])
    assert reached > 20 and unreached > 3  # both cases were exercised


def test_dijkstra_equals_astar_and_astar_expands_no_more():
    rng = np.random.default_rng(5)
    fewer = 0
    for _ in range(60):
        graph, route, risk, start, cfg = random_problem(rng, rows=(8, 14), extra=(10, 40))
        fr = GraphFrame.build(graph, route, risk, start, cfg)
        sa, sd = SearchStats(), SearchStats()
        a, d = graph_astar(fr, cfg, sa), graph_dijkstra(fr, cfg, sd)
        assert fr.cost(a) == pytest.approx(fr.cost(d), rel=1e-12)
        assert sa.expanded <= sd.expanded
        fewer += sa.expanded < sd.expanded
    assert fewer > 10  # the heuristic prunes


def test_arastar_solutions_respect_their_epsilon_bound():
    rng = np.random.default_rng(7)
    inflated = 0
    for _ in range(60):
        graph, route, risk, start, cfg = random_problem(rng, rows=(8, 14), extra=(10, 40))
        fr = GraphFrame.build(graph, route, risk, start, cfg)
        opt = fr.cost(graph_dijkstra(fr, cfg))
        st = SearchStats()
        path = graph_arastar(fr, cfg, st, epsilons=(3.0, 1.5, 1.0))
        if path[-1] not in fr.goals:
            assert not st.solutions
            continue
        assert [e for e, _ in st.solutions][-1] == 1.0
        for eps, cost in st.solutions:
            assert opt - 1e-9 <= cost <= eps * opt + 1e-9
        inflated += st.solutions[0][1] > opt + 1e-9
        assert fr.cost(path) == pytest.approx(opt)
    with pytest.raises(ValueError):
        graph_arastar(fr, cfg, epsilons=(1.0, 2.0))
    assert inflated >= 0  # (an inflated first solution is allowed, not required)


def test_lpastar_repairs_to_the_astar_answer_after_random_changes():
    rng = np.random.default_rng(13)
    for _ in range(15):
        graph, route, risk, start, cfg = random_problem(rng, rows=(8, 12), extra=(10, 30))
        lpa = GraphLPAStar()
        for k in range(6):
            fr = GraphFrame.build(graph, route, risk, start, cfg)
            path = lpa(fr, cfg)
            assert_valid(fr, path)
            ref = graph_astar(fr, cfg)
            assert fr.cost(path) == pytest.approx(fr.cost(ref), rel=1e-9, abs=1e-12)
            assert (path[-1] in fr.goals) == (ref[-1] in fr.goals)
            risk = risk.copy()  # some anchors change risk (a few cross the threshold); every other frame
            hit = rng.choice(graph.n, size=max(1, graph.n // 8), replace=False)  # the ICV creeps on, which
            risk[hit] = rng.uniform(0.0, 0.8, len(hit))  # changes every score, between them only these change
            start = start + np.array([0.05, 0.0]) * (k % 2)
        assert lpa.stats["repaired"] >= 1 and lpa.stats["frames"] == 6


def test_lpastar_starts_afresh_when_the_start_anchor_moves():
    rng = np.random.default_rng(17)
    graph, route, risk, start, cfg = random_problem(rng, rows=(8, 9), cols=(3, 4))
    lpa = GraphLPAStar()
    lpa(GraphFrame.build(graph, route, risk, route.xy[0, 1], cfg), cfg)
    fr = GraphFrame.build(graph, route, risk, route.xy[3, 1], cfg)
    assert fr.cost(lpa(fr, cfg)) == pytest.approx(fr.cost(graph_astar(fr, cfg)))
    assert lpa.stats["fresh"] == 2


# ----------------------------------------------------------------------------- on a site
def site_frames():
    """The built-in site's left turn, with a hazard map of random blocks, from three starts."""
    sc = load_scenario("occluded-pedestrian")
    site, rng = sc.site, np.random.default_rng(2)
    route = site.route("W", "left")
    graph = AnchorGraph.of_site(site)
    for row in (0, 10, 25):
        risk = np.where(rng.random(site.n_anchors) < 0.15, 0.9, rng.uniform(0.0, 0.4, site.n_anchors))
        yield graph, route, risk, route.xy[row, 0], PlannerConfig()


def test_full_graph_searches_agree_on_the_site():
    for graph, route, risk, start, cfg in site_frames():
        fr = GraphFrame.build(graph, route, risk, start, cfg)
        assert fr.start == int(route.nodes[start_node(route, start)])  # the lattice's start anchor
        costs = {name: fr.cost(search(fr, cfg)) for name, search in SEARCHES.items()}
        assert max(costs.values()) - min(costs.values()) <= 1e-9 * costs["dijkstra-graph"], costs
        best = bellman_ford(fr)
        assert costs["astar-graph"] == pytest.approx(min(best[a] for a in fr.goals), rel=1e-9)


def test_full_graph_path_is_smoothed_from_the_icv():
    graph, route, risk, start, cfg = next(site_frames())
    fr = GraphFrame.build(graph, route, np.zeros(graph.n), start, cfg)
    gp = finish_graph(fr, graph_astar(fr, cfg), cfg)
    assert gp.reaches_destination and np.allclose(gp.points[0], start)
    assert np.allclose(gp.points[-1], graph.xy[gp.anchors[-1]])
    steps = np.linalg.norm(np.diff(gp.points, axis=0), axis=1)
    assert steps.max() <= 1.05 * cfg.step_m  # resampled every step_m of chord length
    # free of risk, the rule-free path is no longer than the lattice's route and cuts the turn
    assert steps.sum() < 1.05 * float(np.linalg.norm(np.diff(route.centreline(0), axis=0), axis=1).sum())
