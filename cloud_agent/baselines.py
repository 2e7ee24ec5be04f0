"""Baseline planners on the RiskOcc route-lattice graph: A*, Dijkstra, ARA* and LPA*.

The paper compares its planner with these four (Table "Comparison of rule-based path
planning methods"). Here each runs on exactly the graph, movement rules and cost of
the RiskOcc planner (:class:`cloud_agent.planner.Lattice`), so the comparison is of
search strategies only:

* vertices: the lattice nodes (row, col) from the ICV's start node to the last
  planned row; edges: (r, c) -> (r + 1, c') for c' in ``Lattice.succ[r][c]`` (the
  feasible set, one column per row, the corner rule);
* cost of a path = the sum of the scores of its nodes, the start node included
  (the RiskOcc ``PlanResult.cost``), i.e. an edge costs the score of its head;
* goal: any node of the last planned row. When none is reachable, every planner
  returns the cheapest path to the furthest reachable row, as the RiskOcc planner
  does, so that each still ends at a stop point.

Heuristic (A*, ARA*, LPA*): h(r, c) = sum over the rows after r of the smallest
distance term ``w_dis * |node - dest| / |ICV - dest|`` of that row. Risk is >= 0, so
it never overestimates, and it is consistent (h(u) - h(v) <= cost of v).

Each planner is a function ``(lattice, cfg) -> nodes`` (a :data:`planner.Search`);
LPA* keeps its search between frames, so it is an object (:class:`LPAStar`).

The second half of the module runs the same four on the **full anchor graph**, as the
paper ran them: every anchor of the site, 8-connected, the same score, no traffic
rules (:class:`AnchorGraph`, :class:`GraphFrame`, :data:`GRAPH_BASELINES` of
functions ``(frame, cfg) -> anchor ids`` and :class:`GraphLPAStar`).
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from cloud_agent.planner import Lattice, Node, PlannerConfig, PlanResult, finish
from common.sitemap import Route

INF = math.inf
DEFAULT_EPSILONS = (3.0, 2.0, 1.5, 1.2, 1.0)  # ARA*: inflation of h, decreasing to 1 (optimal)


def row_heuristic(lat: Lattice, cfg: PlannerConfig) -> list[float]:
    """H[r] (absolute row numbers) = sum over rows r+1..last_row of the row's
    smallest distance term; 0 from the last row on."""
    dist = np.linalg.norm(lat.route.xy - lat.route.dest_xy, axis=2).min(axis=1) * (cfg.w_dis / lat.d0_m)
    h = [0.0] * lat.route.rows
    acc = 0.0
    for r in range(lat.last_row - 1, -1, -1):
        acc += float(dist[r + 1])
        h[r] = acc
    return h


@dataclass
class SearchStats:
    """What a search did: node expansions, and for ARA* one (epsilon, cost) per
    published solution."""

    expanded: int = 0
    solutions: list[tuple[float, float]] = field(default_factory=list)


def _fallback(g: Sequence[float], cols: int, r0: int, last_row: int) -> int:
    """Flat id of the reached node (finite g) furthest along, cheapest among equals."""
    for r in range(last_row, r0 - 1, -1):
        row = g[r * cols:(r + 1) * cols]
        best = min(range(cols), key=lambda c: row[c])
        if row[best] < INF:
            return r * cols + best
    raise AssertionError("the start node is always reached")


def _path(parent: dict[int, int] | Sequence[int], end: int, start: int, cols: int) -> list[Node]:
    out = [end]
    while out[-1] != start:
        out.append(parent[out[-1]])
    return [divmod(n, cols) for n in reversed(out)]


def _best_first(lat: Lattice, h: Sequence[float] | None, eps: float, stats: SearchStats) -> list[Node]:
    """A* (h given, eps = 1), weighted A* (eps > 1) or Dijkstra (h None) to the first
    goal node taken off the open list."""
    cols = lat.score.shape[1]
    sc = lat.score.ravel().tolist()
    succ, last = lat.succ, lat.last_row
    r0, c0 = lat.start
    start = r0 * cols + c0
    g = [INF] * len(sc)
    parent: dict[int, int] = {}
    closed = bytearray(len(sc))
    g[start] = sc[start]
    heap = [(g[start] + (eps * h[r0] if h else 0.0), 0, start)]
    tie = 1
    while heap:
        _, _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        closed[u] = 1
        stats.expanded += 1
        r, c = divmod(u, cols)
        if r == last:
            return _path(parent, u, start, cols)
        gu = g[u]
        base = (r + 1) * cols
        hv = eps * h[r + 1] if h else 0.0
        for cc in succ[r][c]:
            v = base + cc
            nv = gu + sc[v]
            if nv < g[v]:
                g[v] = nv
                parent[v] = u
                heapq.heappush(heap, (nv + hv, tie, v))
                tie += 1
    return _path(parent, _fallback(g, cols, r0, last), start, cols)


def astar(lat: Lattice, cfg: PlannerConfig, stats: SearchStats | None = None) -> list[Node]:
    """A* with the row heuristic: optimal (the heuristic is consistent)."""
    return _best_first(lat, row_heuristic(lat, cfg), 1.0, stats or SearchStats())


def dijkstra(lat: Lattice, cfg: PlannerConfig, stats: SearchStats | None = None) -> list[Node]:
    """Dijkstra: uniform-cost search from the start node, stopped at the first goal."""
    return _best_first(lat, None, 1.0, stats or SearchStats())


def arastar(lat: Lattice, cfg: PlannerConfig, stats: SearchStats | None = None,
            epsilons: Sequence[float] = DEFAULT_EPSILONS) -> list[Node]:
    """ARA* (Likhachev, Gordon and Thrun 2003): a weighted A* with inflation
    ``epsilons[0]`` first, then repeated searches with smaller inflations that reuse
    the g-values and re-expand only the inconsistent nodes, down to 1.0 (optimal).
    Every published solution costs at most epsilon times the optimum; the path of the
    last one is returned (run to the end: no time budget here)."""
    if not epsilons or any(b > a for a, b in itertools.pairwise(epsilons)) or min(epsilons) < 1.0:
        raise ValueError(f"epsilons must decrease to >= 1.0, got {epsilons!r}")
    stats = stats or SearchStats()
    h = row_heuristic(lat, cfg)
    cols = lat.score.shape[1]
    sc = lat.score.ravel().tolist()
    succ, last = lat.succ, lat.last_row
    r0, c0 = lat.start
    start = r0 * cols + c0
    n = len(sc)
    goal = n  # a virtual node after every node of the last row, edges of cost 0
    g = [INF] * (n + 1)
    parent: dict[int, int] = {}
    g[start] = sc[start]
    hh = [h[i // cols] for i in range(n)] + [0.0]
    open_: dict[int, None] = {start: None}
    incons: dict[int, None] = {}
    best: list[Node] | None = None
    for eps in epsilons:
        open_.update(incons)
        incons = {}
        heap = [(g[s] + eps * hh[s], s) for s in open_]
        heapq.heapify(heap)
        closed: set[int] = set()
        while heap:
            f, u = heap[0]
            if u not in open_ or f != g[u] + eps * hh[u]:
                heapq.heappop(heap)  # stale entry
                continue
            if f >= g[goal]:  # fvalue(goal) = g(goal): the path to it is eps-optimal
                break
            heapq.heappop(heap)
            del open_[u]
            closed.add(u)
            stats.expanded += 1
            r, c = divmod(u, cols)
            if r == last:
                heads: Sequence[tuple[int, float]] = ((goal, 0.0),)
            else:
                base = (r + 1) * cols
                heads = [(base + cc, sc[base + cc]) for cc in succ[r][c]]
            for v, cost in heads:
                nv = g[u] + cost
                if nv < g[v]:
                    g[v] = nv
                    parent[v] = u
                    if v == goal:
                        continue
                    if v in closed:
                        incons[v] = None
                    else:
                        open_[v] = None
                        heapq.heappush(heap, (nv + eps * hh[v], v))
        if g[goal] < INF:
            best = _path(parent, parent[goal], start, cols)
            stats.solutions.append((float(eps), g[goal]))
    if best is None:
        best = _path(parent, _fallback(g[:n], cols, r0, last), start, cols)
    return best


class LPAStar:
    """Lifelong Planning A* (Koenig, Likhachev and Furcy 2004), kept between frames.

    While the start node, the planned rows and the lattice shape stay the same, a new
    frame only updates the nodes whose cost or incoming edges changed and repairs
    the previous search; otherwise (the ICV reached the next row) it starts afresh
    (LPA* keeps its start fixed; D* Lite is the variant that moves it). Note that the
    score's distance term is divided by |ICV - dest|, so every cost changes whenever
    the ICV moves: on a moving vehicle most frames touch every node.
    ``stats`` counts frames, fresh starts, updated nodes and expansions.
    """

    def __init__(self):
        self._key: tuple | None = None
        self.stats = {"frames": 0, "fresh": 0, "repaired": 0, "updated_nodes": 0, "expanded": 0}

    # -- the search state: flat node ids, the goal a virtual node n
    def _calc_key(self, s: int) -> tuple[float, float]:
        m = min(self.g[s], self.rhs[s])
        return (m + self.h[s], m)

    def _push(self, s: int) -> None:
        k = self._calc_key(s)
        self.queued[s] = k
        heapq.heappush(self.heap, (k, s))

    def _update_vertex(self, s: int) -> None:
        if s != self.start:
            self.rhs[s] = min((self.g[p] + cost for p, cost in self._preds(s)), default=INF)
        if self.g[s] != self.rhs[s]:
            self._push(s)
        else:
            self.queued.pop(s, None)

    def _preds(self, s: int):
        if s == self.goal:
            base = self.last * self.cols
            return [(base + c, 0.0) for c in range(self.cols)]
        r, c = divmod(s, self.cols)
        if r == 0:
            return []
        base = (r - 1) * self.cols
        return [(base + pc, self.sc[s]) for pc in range(max(c - 1, 0), min(c + 2, self.cols))
                if c in self.succ[r - 1][pc]]

    def _succs(self, s: int) -> list[int]:
        if s == self.goal:
            return []
        r, c = divmod(s, self.cols)
        if r == self.last:
            return [self.goal]
        base = (r + 1) * self.cols
        return [base + cc for cc in self.succ[r][c]]

    def _top(self):
        while self.heap:
            k, s = self.heap[0]
            if self.queued.get(s) == k:
                return k, s
            heapq.heappop(self.heap)  # stale entry
        return (INF, INF), None

    def _compute(self) -> None:
        goal = self.goal
        while True:
            k, u = self._top()
            # Stop once the top key is above the goal's, by a margin: a node whose key
            # equals the goal's in exact arithmetic (the heuristic is exact along a
            # risk-free lane, and the goal sits behind edges of cost 0) must still be
            # processed even when rounding puts its key an ulp above; a stale g of the
            # goal would survive otherwise. Processing a few more nodes is always safe.
            gk = self._calc_key(goal)
            if u is None or (k[0] > gk[0] + 1e-9 * (1.0 + abs(gk[0])) and self.rhs[goal] == self.g[goal]):
                return
            heapq.heappop(self.heap)
            del self.queued[u]
            self.stats["expanded"] += 1
            if self.g[u] > self.rhs[u]:
                self.g[u] = self.rhs[u]
                for s in self._succs(u):
                    self._update_vertex(s)
            else:
                self.g[u] = INF
                self._update_vertex(u)
                for s in self._succs(u):
                    self._update_vertex(s)

    def _load(self, lat: Lattice, cfg: PlannerConfig) -> None:
        self.cols = lat.score.shape[1]
        self.last = lat.last_row
        self.sc = lat.score.ravel().tolist()
        self.succ = lat.succ
        n = len(self.sc)
        hr = row_heuristic(lat, cfg)
        self.h = [hr[i // self.cols] for i in range(n)] + [0.0]

    def search(self, lat: Lattice, cfg: PlannerConfig) -> list[Node]:
        cols = lat.score.shape[1]
        key = (lat.route.route_id, lat.score.shape, lat.start, lat.last_row, lat.cut_corners)
        self.stats["frames"] += 1
        r0, c0 = lat.start
        if key != self._key:
            self._key = key
            self.stats["fresh"] += 1
            self._load(lat, cfg)
            n = len(self.sc)
            self.goal, self.start = n, r0 * cols + c0
            self.g = [INF] * (n + 1)
            self.rhs = [INF] * (n + 1)
            self.heap, self.queued = [], {}
            self.rhs[self.start] = self.sc[self.start]
            self._push(self.start)
        else:
            self.stats["repaired"] += 1
            old_sc, old_succ = self.sc, self.succ
            self._load(lat, cfg)
            changed = set()
            for r in range(r0, self.last):
                base = (r + 1) * cols
                for c in range(cols):
                    if old_succ[r][c] != self.succ[r][c]:  # an edge into row r + 1 came or went
                        changed.update(base + cc for cc in set(old_succ[r][c]) ^ set(self.succ[r][c]))
                for cc in range(cols):
                    if old_sc[base + cc] != self.sc[base + cc]:
                        changed.add(base + cc)
            if old_sc[self.start] != self.sc[self.start]:
                self.rhs[self.start] = self.sc[self.start]
                changed.add(self.start)
            self.stats["updated_nodes"] += len(changed)
            for s in changed:
                self._update_vertex(s)
            # h changed with |ICV - dest|: g and rhs do not depend on it, the queue order does
            self.heap = [(self._calc_key(s), s) for s in self.queued]
            self.queued = {s: k for k, s in self.heap}
            heapq.heapify(self.heap)
        self._compute()
        if self.g[self.goal] < INF:
            end = min(range(self.last * cols, (self.last + 1) * cols), key=lambda s: self.g[s])
        else:
            end = _fallback(self.g[:self.goal], cols, r0, self.last)
        path = [end]
        while path[-1] != self.start:
            s = path[-1]
            path.append(min(self._preds(s), key=lambda pc: self.g[pc[0]] + pc[1])[0])
        return [divmod(s, cols) for s in reversed(path)]

    __call__ = search


BASELINES = {"astar": astar, "dijkstra": dijkstra, "arastar": arastar}


def plan_with(search, route: Route, anchor_risk, start_xy, cfg: PlannerConfig | None = None,
              cruise_speed_mps: float = 8.0) -> PlanResult:
    """A :class:`PlanResult` of ``search`` (a baseline function, an :class:`LPAStar`
    or the RiskOcc search) on the route lattice, with the RiskOcc post-processing."""
    cfg = cfg or PlannerConfig()
    lat = Lattice.build(route, anchor_risk, start_xy, cfg)
    return finish(lat, search(lat, cfg), cfg, cruise_speed_mps)


# =========================================================================== the full anchor graph
# The paper ran its baselines on the anchors without RiskOcc's rules: every anchor of the site a
# vertex, 8-connected, the same risk cost, anchors at or above the threshold infeasible. Here:
#
# * vertices: every anchor of the site; edges: between anchors at most ``GRAPH_REACH`` anchor
#   resolutions apart (on a square grid of the resolution, exactly its 8 neighbours);
# * cost of a path = the sum of the RiskOcc scores of its anchors, the start anchor included (the
#   lattice planners' cost), a score being w_risk * risk + w_dis * |anchor - dest| / |ICV - dest|;
# * start: the anchor of the lattice's start node (the preset node nearest the ICV, so both kinds
#   of planner start at the same anchor); goal: any anchor of the route's destination row
#   (the lattice's goal); no lanes, no direction of travel, no corner rule;
# * when no goal anchor can be reached, the path ends at the reached anchor nearest to the
#   destination (the cheapest among equals), as the lattice planners stop short.
#
# Heuristic (A*, ARA*, LPA*): from anchor n, D = |n - dest|, G = the distance to the nearest goal
# anchor, e = the longest edge. A path on needs at least m = ceil(G / e) more anchors, and its k-th
# is at least D - k e from dest, so h(n) = w_dis / |ICV - dest| * sum_{k=1..m} max(D - k e, 0)
# never overestimates; it is consistent too (h(u) <= score(v) + h(v) for every edge u -> v).
GRAPH_REACH = 1.5


@dataclass(frozen=True)
class AnchorGraph:
    """The site's anchors as a graph: ``xy`` (N, 2) [m], ``nbrs[i]`` the neighbours of anchor
    i (symmetric), ``max_edge_m`` the longest edge, ``resolution_m`` the spacing it assumed.
    Built once per site (the paper's "anchor network construction")."""

    xy: np.ndarray
    nbrs: tuple[tuple[int, ...], ...]
    max_edge_m: float
    resolution_m: float

    @property
    def n(self) -> int:
        return len(self.nbrs)

    @property
    def n_edges(self) -> int:
        return sum(map(len, self.nbrs)) // 2

    @classmethod
    def build(cls, anchors, resolution_m: float | None = None, reach: float = GRAPH_REACH) -> AnchorGraph:
        """Edges between anchors at most ``reach * resolution_m`` apart; without a resolution,
        the median distance of an anchor to its nearest neighbour."""
        xy = np.ascontiguousarray(anchors, dtype=np.float64).reshape(-1, 2)
        if len(xy) == 0 or not np.isfinite(xy).all():
            raise ValueError("anchors must be a non-empty (N, 2) array of finite numbers")
        if resolution_m is None:
            resolution_m = _median_spacing(xy)
        radius = reach * float(resolution_m)
        if not radius > 0:
            raise ValueError(f"reach * resolution must be > 0, got {radius}")
        nbrs: list[list[int]] = [[] for _ in range(len(xy))]
        longest = 0.0
        for i, j, d in _close_pairs(xy, radius):
            nbrs[i].append(j)
            nbrs[j].append(i)
            longest = max(longest, d)
        return cls(xy, tuple(tuple(sorted(a)) for a in nbrs), longest, float(resolution_m))

    @classmethod
    def of_site(cls, site, reach: float = GRAPH_REACH) -> AnchorGraph:
        """The graph of a :class:`common.sitemap.Site` at its anchor resolution."""
        res = getattr(getattr(site, "params", None), "resolution_m", None)
        return cls.build(site.anchors, res, reach)


def _cells(xy: np.ndarray, size: float) -> dict[tuple[int, int], np.ndarray]:
    keys_ = np.floor(xy / size).astype(np.int64)
    order = np.lexsort((keys_[:, 1], keys_[:, 0]))
    cells: dict[tuple[int, int], np.ndarray] = {}
    ks = keys_[order]
    bounds = np.flatnonzero(np.any(np.diff(ks, axis=0) != 0, axis=1)) + 1
    for grp in np.split(order, bounds):
        cells[(int(keys_[grp[0], 0]), int(keys_[grp[0], 1]))] = grp
    return cells


def _close_pairs(xy: np.ndarray, radius: float):
    """(i, j, distance) for i < j at most ``radius`` apart (a grid of cells of that size)."""
    cells = _cells(xy, radius)
    for (cx, cy), here in cells.items():
        for dx, dy in ((0, 0), (1, -1), (1, 0), (1, 1), (0, 1)):  # each pair of cells once
            other = cells.get((cx + dx, cy + dy))
            if other is None:
                continue
            d = np.sqrt(((xy[here][:, None, :] - xy[other][None, :, :]) ** 2).sum(axis=2))
            close = d <= radius
            if dx == dy == 0:
                close &= here[:, None] < other[None, :]
            for a, b in zip(*np.nonzero(close), strict=True):
                i, j = int(here[a]), int(other[b])
                yield min(i, j), max(i, j), float(d[a, b])


def _median_spacing(xy: np.ndarray) -> float:
    """Median distance of an anchor to its nearest neighbour."""
    if len(xy) < 2:
        return 1.0
    span = float(np.ptp(xy, axis=0).max()) or 1.0
    size = max(span / math.sqrt(len(xy)), 1e-6)
    best = np.full(len(xy), math.inf)
    while not np.isfinite(best).all():
        for i, j, d in _close_pairs(xy, size):
            best[i] = min(best[i], d)
            best[j] = min(best[j], d)
        size *= 2.0
    return float(np.median(best))


@dataclass
class GraphFrame:
    """One frame's search problem on the full graph: the anchors' ``risk`` and ``score`` (N,),
    ``feasible`` (a bytearray; the start always), ``start`` and ``goals`` (anchor ids), the
    heuristic ``h`` (N,) and the route and positions it was made from."""

    graph: AnchorGraph
    route: Route
    risk: np.ndarray
    score: list[float]
    feasible: bytearray
    start: int
    goals: frozenset[int]
    h: list[float]
    dest_dist: np.ndarray  # (N,) |anchor - dest| [m]
    start_xy: np.ndarray
    d0_m: float

    @classmethod
    def build(cls, graph: AnchorGraph, route: Route, anchor_risk, start_xy, cfg: PlannerConfig) -> GraphFrame:
        from cloud_agent.planner import start_node

        start_xy = np.asarray(start_xy, dtype=np.float64).reshape(2)
        if not np.isfinite(start_xy).all():
            raise ValueError(f"start_xy must be finite, got {start_xy}")
        risk = np.asarray(anchor_risk, dtype=np.float64)
        if risk.shape != (graph.n,):
            raise ValueError(f"anchor_risk has shape {risk.shape}, the graph has {graph.n} anchors")
        dest = route.dest_xy
        d0 = max(float(np.linalg.norm(start_xy - dest)), 1e-6)
        dd = np.sqrt(((graph.xy - dest) ** 2).sum(axis=1))
        score = cfg.w_risk * risk + cfg.w_dis * dd / d0
        start = int(route.nodes[start_node(route, start_xy)])
        last = route.rows - 1 if cfg.horizon_rows is None else min(route.rows - 1,
                                                                   start_node(route, start_xy)[0] + cfg.horizon_rows)
        goals = frozenset(int(a) for a in route.nodes[last][route.preset[last]])
        feasible = bytearray((risk < cfg.threshold).astype(np.uint8).tobytes())
        feasible[start] = 1
        h = graph_heuristic(graph, dd, goals, cfg.w_dis / d0)
        return cls(graph, route, risk, score.tolist(), feasible, start, goals, h, dd, start_xy, d0)

    def cost(self, path: Sequence[int]) -> float:
        return float(sum(self.score[a] for a in path))


def graph_heuristic(graph: AnchorGraph, dest_dist: np.ndarray, goals, scale: float) -> list[float]:
    """h(n) = scale * sum_{k=1..m} max(D - k e, 0), m = ceil(G / e) (see the section's comment)."""
    e = graph.max_edge_m
    if not goals or e <= 0:
        return [0.0] * graph.n
    gx = graph.xy[sorted(goals)]
    g = np.sqrt(((graph.xy[:, None, :] - gx[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
    m = np.ceil(g / e - 1e-9)
    p = np.minimum(m, np.maximum(np.ceil(dest_dist / e - 1e-9) - 1.0, 0.0))
    return (scale * np.maximum(p * dest_dist - e * p * (p + 1) / 2.0, 0.0)).tolist()


def _graph_fallback(fr: GraphFrame, g: Sequence[float]) -> int:
    """The reached anchor nearest to the destination, the cheapest among equals."""
    dd = fr.dest_dist.tolist()
    return min((i for i in range(fr.graph.n) if g[i] < INF), key=lambda i: (dd[i], g[i]))


def _graph_path(parent: dict[int, int], end: int, start: int) -> list[int]:
    out = [end]
    while out[-1] != start:
        out.append(parent[out[-1]])
    return out[::-1]


def _graph_best_first(fr: GraphFrame, eps: float, use_h: bool, stats: SearchStats) -> list[int]:
    nbrs, sc, ok, goals = fr.graph.nbrs, fr.score, fr.feasible, fr.goals
    h = fr.h if use_h else None
    g = [INF] * fr.graph.n
    parent: dict[int, int] = {}
    closed = bytearray(fr.graph.n)
    s = fr.start
    g[s] = sc[s]
    heap = [(g[s] + (eps * h[s] if h else 0.0), 0, s)]
    tie = 1
    while heap:
        _, _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        closed[u] = 1
        stats.expanded += 1
        if u in goals:
            return _graph_path(parent, u, s)
        gu = g[u]
        for v in nbrs[u]:
            if not ok[v]:
                continue
            nv = gu + sc[v]
            if nv < g[v]:
                g[v] = nv
                parent[v] = u
                heapq.heappush(heap, (nv + (eps * h[v] if h else 0.0), tie, v))
                tie += 1
    return _graph_path(parent, _graph_fallback(fr, g), s)


def graph_astar(fr: GraphFrame, cfg: PlannerConfig, stats: SearchStats | None = None) -> list[int]:
    """A* on the full anchor graph: optimal (the heuristic is consistent)."""
    return _graph_best_first(fr, 1.0, True, stats or SearchStats())


def graph_dijkstra(fr: GraphFrame, cfg: PlannerConfig, stats: SearchStats | None = None) -> list[int]:
    """Dijkstra on the full anchor graph, stopped at the first goal anchor."""
    return _graph_best_first(fr, 1.0, False, stats or SearchStats())


def graph_arastar(fr: GraphFrame, cfg: PlannerConfig, stats: SearchStats | None = None,
                  epsilons: Sequence[float] = DEFAULT_EPSILONS) -> list[int]:
    """ARA* on the full anchor graph (as :func:`arastar`): each published solution costs at
    most epsilon times the optimum, the last (epsilon 1) is optimal."""
    if not epsilons or any(b > a for a, b in itertools.pairwise(epsilons)) or min(epsilons) < 1.0:
        raise ValueError(f"epsilons must decrease to >= 1.0, got {epsilons!r}")
    stats = stats or SearchStats()
    nbrs, sc, ok, goals, hh = fr.graph.nbrs, fr.score, fr.feasible, fr.goals, fr.h + [0.0]
    n = fr.graph.n
    goal = n  # a virtual node after every goal anchor, edges of cost 0
    g = [INF] * (n + 1)
    parent: dict[int, int] = {}
    s = fr.start
    g[s] = sc[s]
    open_: dict[int, None] = {s: None}
    incons: dict[int, None] = {}
    best: list[int] | None = None
    for eps in epsilons:
        open_.update(incons)
        incons = {}
        heap = [(g[u] + eps * hh[u], u) for u in open_]
        heapq.heapify(heap)
        closed: set[int] = set()
        while heap:
            f, u = heap[0]
            if u not in open_ or f != g[u] + eps * hh[u]:
                heapq.heappop(heap)
                continue
            if f >= g[goal]:
                break
            heapq.heappop(heap)
            del open_[u]
            closed.add(u)
            stats.expanded += 1
            heads = [(v, sc[v]) for v in nbrs[u] if ok[v]]
            if u in goals:
                heads.append((goal, 0.0))
            for v, cost in heads:
                nv = g[u] + cost
                if nv < g[v]:
                    g[v] = nv
                    parent[v] = u
                    if v == goal:
                        continue
                    if v in closed:
                        incons[v] = None
                    else:
                        open_[v] = None
                        heapq.heappush(heap, (nv + eps * hh[v], v))
        if g[goal] < INF:
            best = _graph_path(parent, parent[goal], s)
            stats.solutions.append((float(eps), g[goal]))
    return best if best is not None else _graph_path(parent, _graph_fallback(fr, g[:n]), s)


class GraphLPAStar:
    """LPA* on the full anchor graph, kept between frames (as :class:`LPAStar`): while the
    start anchor and the goal set stay the same, a new frame updates the anchors whose score
    or feasibility changed and repairs the previous search; otherwise it starts afresh.
    Every score's distance term is divided by |ICV - dest|, so on a moving vehicle most
    frames change every anchor's score."""

    def __init__(self):
        self._key: tuple | None = None
        self.stats = {"frames": 0, "fresh": 0, "repaired": 0, "updated_nodes": 0, "expanded": 0}

    def _cost(self, v: int) -> float:
        return self.sc[v] if self.ok[v] else INF

    def _calc_key(self, s: int) -> tuple[float, float]:
        m = min(self.g[s], self.rhs[s])
        return (m + self.h[s], m)

    def _push(self, s: int) -> None:
        k = self._calc_key(s)
        self.queued[s] = k
        heapq.heappush(self.heap, (k, s))

    def _preds(self, s: int):
        if s == self.goal:
            return [(a, 0.0) for a in self.goals]
        c = self._cost(s)
        return [(p, c) for p in self.nbrs[s]]

    def _succs(self, s: int):
        if s == self.goal:
            return []
        out = list(self.nbrs[s])
        if s in self.goals:
            out.append(self.goal)
        return out

    def _update_vertex(self, s: int) -> None:
        if s != self.start:
            self.rhs[s] = min((self.g[p] + c for p, c in self._preds(s)), default=INF)
        if self.g[s] != self.rhs[s]:
            self._push(s)
        else:
            self.queued.pop(s, None)

    def _top(self):
        while self.heap:
            k, s = self.heap[0]
            if self.queued.get(s) == k:
                return k, s
            heapq.heappop(self.heap)
        return (INF, INF), None

    def _compute(self) -> None:
        goal = self.goal
        while True:
            k, u = self._top()
            gk = self._calc_key(goal)  # the margin: see LPAStar._compute
            if u is None or (k[0] > gk[0] + 1e-9 * (1.0 + abs(gk[0])) and self.rhs[goal] == self.g[goal]):
                return
            heapq.heappop(self.heap)
            del self.queued[u]
            self.stats["expanded"] += 1
            if self.g[u] > self.rhs[u]:
                self.g[u] = self.rhs[u]
            else:
                self.g[u] = INF
                self._update_vertex(u)
            for s in self._succs(u):
                self._update_vertex(s)

    def search(self, fr: GraphFrame, cfg: PlannerConfig) -> list[int]:
        key = (id(fr.graph), fr.graph.n, fr.start, fr.goals)
        self.stats["frames"] += 1
        n = fr.graph.n
        if key != self._key:
            self._key = key
            self.stats["fresh"] += 1
            self.nbrs, self.goals, self.start, self.goal = fr.graph.nbrs, fr.goals, fr.start, n
            self.sc, self.ok, self.h = list(fr.score), bytearray(fr.feasible), fr.h + [0.0]
            self.g = [INF] * (n + 1)
            self.rhs = [INF] * (n + 1)
            self.heap, self.queued = [], {}
            self.rhs[self.start] = self.sc[self.start]
            self._push(self.start)
        else:
            self.stats["repaired"] += 1
            old_sc, old_ok = self.sc, self.ok
            self.sc, self.ok, self.h = list(fr.score), bytearray(fr.feasible), fr.h + [0.0]
            changed = [v for v in range(n) if old_sc[v] != self.sc[v] or old_ok[v] != self.ok[v]]
            if old_sc[self.start] != self.sc[self.start]:
                self.rhs[self.start] = self.sc[self.start]
            self.stats["updated_nodes"] += len(changed)
            for s in changed:
                self._update_vertex(s)
            self.heap = [(self._calc_key(s), s) for s in self.queued]
            self.queued = {s: k for k, s in self.heap}
            heapq.heapify(self.heap)
        self._compute()
        if self.g[self.goal] < INF:
            end = min(self.goals, key=lambda s: self.g[s])
        else:
            end = _graph_fallback(fr, self.g[:n])
        path = [end]
        while path[-1] != self.start:
            s = path[-1]
            c = self._cost(s)
            path.append(min(self.nbrs[s], key=lambda p: self.g[p] + c))
        return path[::-1]

    __call__ = search


GRAPH_BASELINES = {"astar-graph": graph_astar, "dijkstra-graph": graph_dijkstra, "arastar-graph": graph_arastar}


@dataclass
class GraphPlan:
    """A full-graph path: ``anchors`` (ids, start first), ``points`` (P, 2) [m] smoothed as the
    RiskOcc path is (the ICV's position first), ``reaches_destination``, ``cost``."""

    anchors: list[int]
    points: np.ndarray
    reaches_destination: bool
    cost: float


def finish_graph(fr: GraphFrame, path: Sequence[int], cfg: PlannerConfig) -> GraphPlan:
    """The RiskOcc smoothing of a full-graph path: leading anchors behind the ICV dropped, the
    ICV's position first, the Gaussian filter and the spline (no speed limits: only the path's
    geometry is compared)."""
    from cloud_agent.planner import MIN_POINT_SEP_M, smooth_path

    xy, start = fr.graph.xy, fr.start_xy
    ahead = list(path)
    while len(ahead) > 1 and float((xy[ahead[0]] - start) @ (xy[ahead[1]] - start)) <= 0.0:
        ahead.pop(0)
    way = [start]
    for a in ahead:
        if float(np.hypot(*(xy[a] - way[-1]))) >= MIN_POINT_SEP_M:
            way.append(xy[a])
    points, _ = smooth_path(np.array(way, dtype=np.float64), cfg.smooth_sigma_nodes, cfg.step_m)
    return GraphPlan(list(path), points, path[-1] in fr.goals, fr.cost(path))
