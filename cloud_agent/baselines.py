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

Each algorithm is written once (:func:`best_first`, :func:`arastar_search`,
:class:`LPASearch`) over a :class:`SearchSpace`; :class:`LatticeSpace` and
:class:`GraphSpace` say what the nodes, edges, start, goals and fallback of each graph are.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from cloud_agent.planner import Lattice, Node, PlannerConfig, PlanResult, finish
from common.sitemap import Route

INF = math.inf
DEFAULT_EPSILONS = (3.0, 2.0, 1.5, 1.2, 1.0)  # ARA*: inflation of h, decreasing to 1 (optimal)


def row_heuristic(lat: Lattice, cfg: PlannerConfig) -> list[float]:
    """H[r] (absolute row numbers) = sum over rows r+1..last_row of the row's
    smallest distance term; 0 from the last row on."""
    return _row_heuristic(lat, cfg).tolist()


def _row_heuristic(lat: Lattice, cfg: PlannerConfig) -> np.ndarray:
    dist = np.linalg.norm(lat.route.xy - lat.route.dest_xy, axis=2).min(axis=1) * (cfg.w_dis / lat.d0_m)
    h = np.zeros(lat.route.rows)
    last = lat.last_row
    h[:last] = np.cumsum(dist[last:0:-1])[::-1]  # summed from the last row back, one row at a time
    return h


@dataclass
class SearchStats:
    """What a search did: node expansions, and for ARA* one (epsilon, cost) per
    published solution."""

    expanded: int = 0
    solutions: list[tuple[float, float]] = field(default_factory=list)


# =========================================================================== the searches, once
# Each search runs on a :class:`SearchSpace`: nodes 0..n-1, the edge u -> v costing ``cost[v]``
# (the score of its head, INF when v may not be entered), the start's own cost counted too, and
# ``goals`` a set of nodes. The route lattice (:class:`LatticeSpace`) and the full anchor graph
# (:class:`GraphSpace`, below) each say how their edges, start, goals and fallback are found.


class SearchSpace(Protocol):
    """A search problem: ``n`` nodes, ``start``, ``goals`` (``in`` and iteration), ``cost`` (n,),
    ``h`` (n,) an admissible, consistent heuristic (None: no heuristic, Dijkstra)."""

    n: int
    start: int
    goals: Collection[int]
    cost: Sequence[float]
    h: Sequence[float] | None

    def expand(self, u: int) -> tuple[bool, int, Iterable[int]]:
        """(u is a goal, base, heads): u's edges go to base + k for k in heads (a lattice names
        the columns of the next row, whose first node is base; a graph gives base 0 and the
        node ids). One call per expansion, as the searches' inner loop wants it."""

    def predecessors(self, v: int) -> Iterable[tuple[int, float]]:
        """(tail, cost) of the edges into v."""

    def fallback(self, g: Sequence[float]) -> int:
        """Where the path ends when no goal is reached, given the g-values (INF: not reached)."""

    def label(self, path: list[int]) -> list:
        """A path of node ids as the caller names its nodes."""

    def lpa_key(self) -> tuple:
        """What must stay the same for LPA* to repair its last search instead of starting afresh."""

    def changed(self, old: SearchSpace) -> Iterable[int]:
        """The nodes whose cost or incoming edges differ from those of ``old`` (same lpa_key)."""


def _trace(space: SearchSpace, parent: dict[int, int], end: int) -> list:
    out = [end]
    add, start, u = out.append, space.start, end
    while u != start:
        u = parent[u]
        add(u)
    out.reverse()
    return space.label(out)


def _check_epsilons(epsilons: Sequence[float]) -> None:
    if not epsilons or any(b > a for a, b in itertools.pairwise(epsilons)) or min(epsilons) < 1.0:
        raise ValueError(f"epsilons must decrease to >= 1.0, got {epsilons!r}")


def best_first(space: SearchSpace, eps: float, stats: SearchStats) -> list:
    """A* (``space.h`` given, eps = 1), weighted A* (eps > 1) or Dijkstra (``space.h`` None) to the
    first goal node taken off the open list; ``space.fallback`` when none is reached."""
    expand, cost, h = space.expand, space.cost, space.h
    g = [INF] * space.n
    parent: dict[int, int] = {}
    closed = bytearray(space.n)
    s = space.start
    g[s] = cost[s]
    heap = [(g[s] + (eps * h[s] if h else 0.0), 0, s)]
    tie = 1
    pop, push = heapq.heappop, heapq.heappush
    expanded, end = 0, None
    while heap:
        _, _, u = pop(heap)
        if closed[u]:
            continue
        closed[u] = 1
        expanded += 1
        at_goal, base, heads = expand(u)
        if at_goal:
            end = u
            break
        gu = g[u]
        for k in heads:
            v = base + k
            nv = gu + cost[v]
            if nv < g[v]:
                g[v] = nv
                parent[v] = u
                push(heap, (nv + eps * h[v] if h else nv, tie, v))
                tie += 1
    stats.expanded += expanded
    return _trace(space, parent, space.fallback(g) if end is None else end)


def arastar_search(space: SearchSpace, stats: SearchStats, epsilons: Sequence[float] = DEFAULT_EPSILONS) -> list:
    """ARA* (Likhachev, Gordon and Thrun 2003) on ``space``: a weighted A* with inflation
    ``epsilons[0]`` first, then repeated searches with smaller inflations that reuse the g-values
    and re-expand only the inconsistent nodes, down to 1.0 (optimal). Every published solution
    costs at most epsilon times the optimum; the path of the last one is returned (run to the
    end: no time budget here)."""
    _check_epsilons(epsilons)
    expand, cost = space.expand, space.cost
    n = space.n
    goal = n  # a virtual node after every goal node, edges of cost 0
    hh = [*space.h, 0.0]
    g = [INF] * (n + 1)
    parent: dict[int, int] = {}
    s = space.start
    g[s] = cost[s]
    open_: dict[int, None] = {s: None}
    incons: dict[int, None] = {}
    best: list | None = None
    for eps in epsilons:
        open_.update(incons)
        incons = {}
        heap = [(g[u] + eps * hh[u], u) for u in open_]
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
            gu = g[u]
            at_goal, base, heads = expand(u)
            for k in heads:
                v = base + k
                nv = gu + cost[v]
                if nv < g[v]:
                    g[v] = nv
                    parent[v] = u
                    if v in closed:
                        incons[v] = None
                    else:
                        open_[v] = None
                        heapq.heappush(heap, (nv + eps * hh[v], v))
            if at_goal and gu < g[goal]:
                g[goal] = gu
                parent[goal] = u
        if g[goal] < INF:
            best = _trace(space, parent, parent[goal])
            stats.solutions.append((float(eps), g[goal]))
    return best if best is not None else _trace(space, parent, space.fallback(g))


class LPASearch:
    """Lifelong Planning A* (Koenig, Likhachev and Furcy 2004) on a :class:`SearchSpace`, kept
    between frames: while the space's ``lpa_key`` stays the same, a new frame only updates the
    nodes the space reports ``changed`` and repairs the previous search; otherwise it starts
    afresh (LPA* keeps its start fixed; D* Lite is the variant that moves it). ``stats``
    counts frames, fresh starts, updated nodes and expansions. A subclass says how a frame
    becomes a space (:meth:`space`)."""

    def __init__(self):
        self._key: tuple | None = None
        self.stats = {"frames": 0, "fresh": 0, "repaired": 0, "updated_nodes": 0, "expanded": 0}

    def space(self, frame, cfg: PlannerConfig) -> SearchSpace:
        raise NotImplementedError

    # -- the search state: node ids of the space, the goal a virtual node n
    def _calc_key(self, s: int) -> tuple[float, float]:
        m = min(self.g[s], self.rhs[s])
        return (m + self.h[s], m)

    def _push(self, s: int) -> None:
        k = self._calc_key(s)
        self.queued[s] = k
        heapq.heappush(self.heap, (k, s))

    def _bind(self, sp: SearchSpace) -> None:
        self.sp, self.h = sp, [*sp.h, 0.0]
        self._space_preds, self._space_succs, self._goals = sp.predecessors, sp.expand, sp.goals

    def _preds(self, s: int):
        if s == self.goal:
            return [(a, 0.0) for a in self._goals]
        return self._space_preds(s)

    def _succs(self, s: int):
        if s == self.goal:
            return []
        at_goal, base, heads = self._space_succs(s)
        out = [base + k for k in heads]
        if at_goal:
            out.append(self.goal)
        return out

    def _update_vertex(self, s: int) -> None:
        if s != self.start:
            g = self.g
            self.rhs[s] = min((g[p] + cost for p, cost in self._preds(s)), default=INF)
        if self.g[s] != self.rhs[s]:
            self._push(s)
        else:
            self.queued.pop(s, None)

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
            else:
                self.g[u] = INF
                self._update_vertex(u)
            for s in self._succs(u):
                self._update_vertex(s)

    def search(self, frame, cfg: PlannerConfig) -> list:
        sp = self.space(frame, cfg)
        key = sp.lpa_key()
        self.stats["frames"] += 1
        if key != self._key:
            self._key = key
            self.stats["fresh"] += 1
            self._bind(sp)
            n = sp.n
            self.goal, self.start = n, sp.start
            self.g = [INF] * (n + 1)
            self.rhs = [INF] * (n + 1)
            self.heap, self.queued = [], {}
            self.rhs[self.start] = sp.cost[self.start]
            self._push(self.start)
        else:
            self.stats["repaired"] += 1
            old = self.sp
            self._bind(sp)
            changed = sp.changed(old)
            if old.cost[self.start] != sp.cost[self.start]:
                self.rhs[self.start] = sp.cost[self.start]
            self.stats["updated_nodes"] += len(changed)
            for s in changed:
                self._update_vertex(s)
            # h changed with |ICV - dest|: g and rhs do not depend on it, the queue order does
            self.heap = [(self._calc_key(s), s) for s in self.queued]
            self.queued = {s: k for k, s in self.heap}
            heapq.heapify(self.heap)
        self._compute()
        g = self.g
        end = min(sp.goals, key=lambda s: g[s]) if g[self.goal] < INF else sp.fallback(g)
        path = [end]
        while path[-1] != self.start:
            path.append(min(sp.predecessors(path[-1]), key=lambda pc: g[pc[0]] + pc[1])[0])
        path.reverse()
        return sp.label(path)

    __call__ = search


# =========================================================================== the route lattice


class LatticeSpace:
    """The route lattice as a :class:`SearchSpace`: node (r, c) is id r * cols + c, its
    successors the columns ``lat.succ[r][c]`` of row r + 1 (none from the last planned row;
    the nodes after it are never reached),
    the goals the nodes of the last planned row; ``h`` the row heuristic (``heuristic=False``:
    none)."""

    def __init__(self, lat: Lattice, cfg: PlannerConfig, heuristic: bool = True):
        self.lat = lat
        cols = self.cols = lat.score.shape[1]
        last = self.last = lat.last_row
        succ = self.succ = lat.succ
        self.cost = lat.score.ravel().tolist()
        self.n = len(self.cost)
        r0, c0 = lat.start
        self.start = r0 * cols + c0
        self.goals = range(last * cols, (last + 1) * cols)
        self.h = np.repeat(_row_heuristic(lat, cfg), cols).tolist() if heuristic else None

        def expand(u: int, cols=cols, last=last, succ=succ) -> tuple[bool, int, tuple[int, ...]]:
            r, c = divmod(u, cols)  # a closure over locals: the searches' hottest call
            return (False, (r + 1) * cols, succ[r][c]) if r < last else (True, 0, ())

        self.expand = expand

    def predecessors(self, v: int) -> list[tuple[int, float]]:
        cols = self.cols
        r, c = divmod(v, cols)
        if r == 0:
            return []
        base = (r - 1) * cols
        up = self.succ[r - 1]
        return [(base + pc, self.cost[v]) for pc in range(max(c - 1, 0), min(c + 2, cols)) if c in up[pc]]

    def fallback(self, g: Sequence[float]) -> int:
        """The reached node (finite g) furthest along, cheapest among equals."""
        cols = self.cols
        for r in range(self.last, self.lat.start[0] - 1, -1):
            row = g[r * cols:(r + 1) * cols]
            best = min(range(cols), key=lambda c: row[c])
            if row[best] < INF:
                return r * cols + best
        raise AssertionError("the start node is always reached")

    def label(self, path: list[int]) -> list[Node]:
        return list(map(divmod, path, itertools.repeat(self.cols, len(path))))

    def lpa_key(self) -> tuple:
        lat = self.lat
        return (lat.route.route_id, lat.score.shape, lat.start, lat.last_row, lat.cut_corners)

    def changed(self, old: LatticeSpace) -> set[int]:
        cols, cost, old_cost, succ, old_succ = self.cols, self.cost, old.cost, self.succ, old.succ
        out: set[int] = set()
        for r in range(self.lat.start[0], self.last):
            base = (r + 1) * cols
            for c in range(cols):
                if old_succ[r][c] != succ[r][c]:  # an edge into row r + 1 came or went
                    out.update(base + cc for cc in set(old_succ[r][c]) ^ set(succ[r][c]))
            for cc in range(cols):
                if old_cost[base + cc] != cost[base + cc]:
                    out.add(base + cc)
        if old_cost[self.start] != cost[self.start]:
            out.add(self.start)
        return out


def astar(lat: Lattice, cfg: PlannerConfig, stats: SearchStats | None = None) -> list[Node]:
    """A* with the row heuristic: optimal (the heuristic is consistent)."""
    return best_first(LatticeSpace(lat, cfg), 1.0, stats or SearchStats())


def dijkstra(lat: Lattice, cfg: PlannerConfig, stats: SearchStats | None = None) -> list[Node]:
    """Dijkstra: uniform-cost search from the start node, stopped at the first goal."""
    return best_first(LatticeSpace(lat, cfg, heuristic=False), 1.0, stats or SearchStats())


def arastar(lat: Lattice, cfg: PlannerConfig, stats: SearchStats | None = None,
            epsilons: Sequence[float] = DEFAULT_EPSILONS) -> list[Node]:
    """ARA* with the row heuristic (:func:`arastar_search`)."""
    _check_epsilons(epsilons)
    return arastar_search(LatticeSpace(lat, cfg), stats or SearchStats(), epsilons)


class LPAStar(LPASearch):
    """LPA* on the route lattice (:class:`LPASearch`): while the start node, the planned rows
    and the lattice shape stay the same, a new frame only updates the nodes whose cost or
    incoming edges changed; otherwise (the ICV reached the next row) it starts afresh. Note
    that the score's distance term is divided by |ICV - dest|, so every cost changes whenever
    the ICV moves: on a moving vehicle most frames touch every node."""

    def space(self, lat: Lattice, cfg: PlannerConfig) -> LatticeSpace:
        return LatticeSpace(lat, cfg)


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
    entry_cost: list[float] = field(default_factory=list)  # the score, INF where infeasible: an edge's cost

    def __post_init__(self):
        if not self.entry_cost:
            self.entry_cost = [s if ok else INF for s, ok in zip(self.score, self.feasible, strict=True)]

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
        cost = np.where(risk < cfg.threshold, score, INF)
        cost[start] = score[start]
        return cls(graph, route, risk, score.tolist(), feasible, start, goals, h, dd, start_xy, d0, cost.tolist())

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


class GraphSpace:
    """A :class:`GraphFrame` as a :class:`SearchSpace`: the anchors, their neighbours the
    successors and predecessors, an infeasible anchor's cost INF, the goals the frame's goal
    anchors (edges go on from them), ``h`` the frame's heuristic (``heuristic=False``: none)."""

    def __init__(self, fr: GraphFrame, heuristic: bool = True):
        self.fr = fr
        self.n, self.start, self.goals = fr.graph.n, fr.start, fr.goals
        nbrs = self.nbrs = fr.graph.nbrs
        goals = self.goals

        def expand(u: int) -> tuple[bool, int, tuple[int, ...]]:
            return u in goals, 0, nbrs[u]

        self.expand = expand
        self.cost = fr.entry_cost
        self.h = fr.h if heuristic else None

    def predecessors(self, v: int) -> list[tuple[int, float]]:
        c = self.cost[v]
        return [(p, c) for p in self.nbrs[v]]

    def fallback(self, g: Sequence[float]) -> int:
        """The reached anchor nearest to the destination, the cheapest among equals."""
        dd = self.fr.dest_dist.tolist()
        return min((i for i in range(self.n) if g[i] < INF), key=lambda i: (dd[i], g[i]))

    def label(self, path: list[int]) -> list[int]:
        return path

    def lpa_key(self) -> tuple:
        fr = self.fr
        return (id(fr.graph), fr.graph.n, fr.start, fr.goals)

    def changed(self, old: GraphSpace) -> list[int]:
        sc, ok, old_sc, old_ok = self.fr.score, self.fr.feasible, old.fr.score, old.fr.feasible
        return [v for v in range(self.n) if old_sc[v] != sc[v] or old_ok[v] != ok[v]]


def graph_astar(fr: GraphFrame, cfg: PlannerConfig, stats: SearchStats | None = None) -> list[int]:
    """A* on the full anchor graph: optimal (the heuristic is consistent)."""
    return best_first(GraphSpace(fr), 1.0, stats or SearchStats())


def graph_dijkstra(fr: GraphFrame, cfg: PlannerConfig, stats: SearchStats | None = None) -> list[int]:
    """Dijkstra on the full anchor graph, stopped at the first goal anchor."""
    return best_first(GraphSpace(fr, heuristic=False), 1.0, stats or SearchStats())


def graph_arastar(fr: GraphFrame, cfg: PlannerConfig, stats: SearchStats | None = None,
                  epsilons: Sequence[float] = DEFAULT_EPSILONS) -> list[int]:
    """ARA* on the full anchor graph (:func:`arastar_search`): each published solution costs at
    most epsilon times the optimum, the last (epsilon 1) is optimal."""
    _check_epsilons(epsilons)
    return arastar_search(GraphSpace(fr), stats or SearchStats(), epsilons)


class GraphLPAStar(LPASearch):
    """LPA* on the full anchor graph (:class:`LPASearch`): while the start anchor and the goal
    set stay the same, a new frame updates the anchors whose score or feasibility changed and
    repairs the previous search; otherwise it starts afresh. Every score's distance term is
    divided by |ICV - dest|, so on a moving vehicle most frames change every anchor's score."""

    def space(self, fr: GraphFrame, cfg: PlannerConfig) -> GraphSpace:
        return GraphSpace(fr)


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
