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
