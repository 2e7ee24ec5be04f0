"""The RiskOcc path planner on one route lattice (docs/method.md, "The planner").

A :class:`~common.sitemap.Route` is a lattice of rows (along the route) by columns
(lateral positions). Its ``preset`` mask holds the traffic rules. Each frame:

1. feasible nodes = preset nodes whose risk is below ``threshold`` (the
   collision-free dynamic node set), without the preset dead ends from which the
   maneuver cannot be finished under the rules (``prune_dead_ends``, ours);
2. from the lattice node nearest to the ICV, step row by row: from (r, c) the
   successors are the feasible (r + 1, c') with |c' - c| <= 1, and (ours,
   ``cut_corners = false``) a lateral step also needs the node beside and the node
   ahead feasible;
3. score of a node = w_risk * risk + w_dis * |node - dest| / |ICV - dest|; the
   ``local`` strategy takes the lowest-score successor of each row (the paper; ours:
   ranked with the worst risk of its column over the next ``preview_rows`` rows), the
   ``global`` one the lowest total score over all paths that reach the furthest
   reachable row (dynamic programming over rows);
4. the path stops at the destination row or at the last node with no feasible
   successor (the stop point: the vehicle's front must not pass it); **[ours]** given
   the route's :class:`ConflictZone`, a stop point whose vehicle would stand in
   other lanes' traffic inside the box moves to the zone's entry, or, once the
   vehicle is committed to the zone, along its lane past the exit; and a vehicle
   that could not be out of the zone before moving traffic reaches it stops at the
   entry (:func:`keep_clear`);
5. Gaussian smoothing over the node sequence, a chord-length spline resampled every
   ``step_m``, and a speed limit per point from the curvature, the risk and the stop
   point ahead.

:class:`Lattice` is steps 1-3 without the search (the part every planner on this
graph shares, see :mod:`cloud_agent.baselines`), :func:`finish` steps 4-5.
``PlannerConfig.paper()`` is the paper's plain planner: no dead-end pruning, corner
cutting allowed, no risk preview.

Pure numpy/scipy, no I/O. Positions are float64 metres in the site frame.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from cloud_agent import kernels
from cloud_agent.risk import HazardColumns
from cloud_agent.smoothing import _kernel, gaussian_filter1d, make_interp_spline
from common.config import Spec, check_fields, from_table, is_number
from common.geometry import Polyline
from common.sitemap import Route, Site, conflict_interval

STRATEGIES = ("local", "global")
MIN_POINT_SEP_M = 0.2  # way points closer than this to the previous one are dropped
ENTERED_TOL_M = 0.3  # a front this far past the conflict zone's entry has entered it
# keep_clear: a node with risk at or above the threshold stops a path that clears the zone only
# when the hazard is about there now (ETA up to the first value) or stands still (no ETA: at or
# beyond the second, the RiskMap's "none"); crossing traffic still on its way does not
CLEAR_BLOCK_ETA_S = 1.0
STATIONARY_ETA_S = 25.5
DEFAULT_VEHICLE_LENGTH_M = 4.5
# keep_clear's give-way: the vehicle yields at the zone's entry when moving traffic (at constant
# velocity, looked at YIELD_HORIZON_S ahead in YIELD_STEP_S steps) reaches the zone before the vehicle,
# speeding up at CLEAR_ACCEL_MPS2 to CLEAR_SPEED_MPS, is out of it, plus YIELD_MARGIN_S
YIELD_MARGIN_S = 1.5
YIELD_HORIZON_S = 10.0
YIELD_STEP_S = 0.25
CLEAR_ACCEL_MPS2 = 1.5
CLEAR_SPEED_MPS = 5.0

Node = tuple[int, int]


_PLANNER_SPECS = {  # PlannerConfig's checks (common.config)
    "threshold": Spec("float", lo=0.0, hi=1.0, lo_open=True),
    "w_risk": Spec("float", lo=0.0),
    "w_dis": Spec("float", lo=0.0),
    "smooth_sigma_nodes": Spec("float", lo=0.0, unit="nodes"),
    "step_m": Spec("float", lo=0.0, lo_open=True, unit="m"),
    "a_lat_max_mps2": Spec("float", lo=0.0, lo_open=True, unit="m/s^2"),
    "stop_decel_mps2": Spec("float", lo=0.0, lo_open=True, unit="m/s^2"),
    "risk_slowdown": Spec("float", lo=0.0, hi=1.0),
    "strategy": Spec("str", choices=STRATEGIES),
    "prune_dead_ends": Spec("bool"),
    "cut_corners": Spec("bool"),
    "preview_rows": Spec("int", lo=0),
    "horizon_rows": Spec("int", lo=1, optional=True),
}


@dataclass(frozen=True)
class PlannerConfig:
    """Parameters of the planner (the ``[cloud.planner]`` table). The defaults marked
    ours are not in the paper; :meth:`paper` switches them off."""

    threshold: float = 0.5  # feasible = preset and risk < threshold (ours: the value)
    w_risk: float = 1.0  # ours: the paper calls the weights empirical
    w_dis: float = 1.0
    strategy: str = "local"
    smooth_sigma_nodes: float = 1.0  # Gaussian sigma over the node sequence [nodes]
    step_m: float = 0.5  # spacing of the output points [m]
    a_lat_max_mps2: float = 3.0
    stop_decel_mps2: float = 2.5  # braking the speed limits allow for: to the stop point and to slower points ahead
    risk_slowdown: float = 0.5  # speed factor 1 - risk_slowdown * risk
    horizon_rows: int | None = None  # rows ahead to plan; None = to the destination
    prune_dead_ends: bool = True  # ours: drop preset nodes from which no preset path reaches the last row
    preview_rows: int = 4  # ours: local strategy ranks a successor by the worst risk of its column this many rows on
    cut_corners: bool = False  # ours (false): a lateral step also needs the node beside and the node ahead feasible

    def __post_init__(self):
        check_fields(self, "cloud.planner", _PLANNER_SPECS)

    @classmethod
    def from_dict(cls, d: Mapping) -> PlannerConfig:
        """Build from the keys of a ``[cloud.planner]`` TOML table; unknown keys are rejected."""
        return from_table(cls, d, "cloud.planner")

    @classmethod
    def paper(cls, **overrides) -> PlannerConfig:
        """The paper's plain planner: greedy per row on the score alone, a lateral step
        needs only its target feasible, no dead-end pruning."""
        return cls(**{"prune_dead_ends": False, "preview_rows": 0, "cut_corners": True, **overrides})


@dataclass
class PlanResult:
    """A planned path.

    ``points`` (P, 2) float64 [m], site frame, first point = the ICV's position, last
    point = the last node; ``speed_limit`` (P,) [m/s]; ``nodes`` the lattice nodes
    (row, col) of the search, start node first; ``cost`` the sum of their scores;
    ``stop_xy`` (2,) the stop point when ``reaches_destination`` is false, else None.
    """

    points: np.ndarray
    speed_limit: np.ndarray
    reaches_destination: bool
    nodes: list[Node] = field(default_factory=list)
    cost: float = 0.0
    stop_xy: np.ndarray | None = None


# --------------------------------------------------------------------------- lattice
def _node_index(nodes) -> tuple[np.ndarray, np.ndarray]:
    """The rows and the columns of ``nodes`` as index arrays, ``tuple(np.array(nodes).T)``
    (numpy takes two flat lists much faster than a list of pairs)."""
    return np.array([n[0] for n in nodes], dtype=np.intp), np.array([n[1] for n in nodes], dtype=np.intp)


def _made_once(cache: dict, of: tuple, make):
    """``make()``, made once per ``of`` (the objects it is made from, told apart by identity;
    the cache holds them, so their ids stay theirs), the 64 newest kept."""
    hit = cache.get(id(of[0]))
    if hit is None or any(a is not b for a, b in zip(hit[0], of)):
        if len(cache) >= 64:
            del cache[next(iter(cache))]
        hit = cache[id(of[0])] = (of, make())
    return hit[1]


_ROUTE_CONST: dict[int, tuple] = {}


def _route_const(route: Route) -> tuple[int, np.ndarray]:
    """What a route lattice's every frame shares: its largest anchor id and (R, C) the
    distance of every node to the destination (:func:`_dest_distance`), made once per
    lattice (read them, never change them)."""
    def make():
        dest = _dest_distance(route)
        dest.setflags(write=False)
        return int(route.nodes.max()), dest

    return _made_once(_ROUTE_CONST, (route, route.xy, route.nodes), make)


def node_risk(route: Route, anchor_risk) -> np.ndarray:
    """(R, C) risk of every lattice node, read from the (N,) anchor risk."""
    anchor_risk = np.asarray(anchor_risk, dtype=np.float64)
    if anchor_risk.ndim != 1 or anchor_risk.size <= _route_const(route)[0]:
        raise ValueError(f"anchor_risk has shape {anchor_risk.shape}; route {route.route_id} needs "
                         f"at least {route.nodes.max() + 1} anchors")
    return anchor_risk[route.nodes]


def node_scores(route: Route, risk: np.ndarray, start_xy: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """(R, C) score = w_risk * risk + w_dis * |node - dest| / |ICV - dest|."""
    return cfg.w_risk * risk + cfg.w_dis * _dest_distance(route) / _start_distance(route, start_xy)


def _dest_distance(route: Route) -> np.ndarray:
    """(R, C) Euclidean distance [m] of every node to the route's destination."""
    v = route.xy - route.dest_xy
    x, y = v[..., 0], v[..., 1]
    return np.sqrt(x * x + y * y)  # np.linalg.norm(v, axis=2): the same sum of squares


def _start_distance(route: Route, start_xy: np.ndarray) -> float:
    d = start_xy - route.dest_xy
    return max(math.sqrt(float(d.dot(d))), 1e-6)  # np.linalg.norm of a vector: the root of its dot product


_PRESET_XY: dict[int, tuple] = {}


def _preset_xy(route: Route) -> tuple[np.ndarray, np.ndarray, list[Node]]:
    """The x and the y (K,) of a route lattice's preset nodes and the nodes, in row-major
    order, made once per lattice (read them, never change them)."""
    def make():
        flat = np.flatnonzero(np.asarray(route.preset, dtype=bool).ravel())
        xy = route.xy.reshape(-1, 2)[flat]
        rows, cols = np.unravel_index(flat, route.preset.shape)
        return np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1]), list(zip(rows.tolist(), cols.tolist()))

    return _made_once(_PRESET_XY, (route, route.xy, route.preset), make)


def start_node(route: Route, start_xy: np.ndarray) -> Node:
    """The preset lattice node nearest to the vehicle."""
    px, py, preset_nodes = _preset_xy(route)
    if preset_nodes:  # over the preset nodes alone, in the same order: the first nearest is the same node
        x = px - start_xy[0]
        y = py - start_xy[1]
        x *= x
        y *= y
        x += y
        return preset_nodes[int(np.sqrt(x, out=x).argmin())]
    v = route.xy - start_xy
    x, y = v[..., 0], v[..., 1]
    d = np.sqrt(x * x + y * y)  # np.linalg.norm(v, axis=2): the same sum of squares
    d[~route.preset] = np.inf
    r, c = np.unravel_index(int(np.argmin(d)), d.shape)
    return int(r), int(c)


def completable(route: Route, cut_corners: bool = False) -> np.ndarray:
    """(R, C) bool: preset nodes from which a preset path (under the movement rules of
    :func:`successors`) reaches the last row. Without it a greedy search can enter a
    lane from which the maneuver cannot legally be finished (e.g. the outer lane at a
    solid line). Depends only on the preset mask, so it is computed once per mask."""
    preset = np.ascontiguousarray(route.preset, dtype=bool)
    return _completable(preset.tobytes(), preset.shape, bool(cut_corners)).copy()


@functools.lru_cache(maxsize=64)
def _completable(preset_bytes: bytes, shape: tuple[int, int], cut_corners: bool) -> np.ndarray:
    preset = np.frombuffer(preset_bytes, dtype=bool).reshape(shape)
    rows, cols = shape
    ok = preset.copy()
    for r in range(rows - 2, -1, -1):
        for c in np.flatnonzero(preset[r]):
            ok[r, c] = any(ok[r + 1, cc] and (cc == c or cut_corners or (preset[r, cc] and preset[r + 1, c]))
                           for cc in range(max(c - 1, 0), min(c + 2, cols)))
    ok.setflags(write=False)
    return ok


def successors(feasible: np.ndarray, node: Node, cut_corners: bool = False) -> list[Node]:
    """Feasible nodes of the next row at most one column away. **[ours]** unless
    ``cut_corners``: a lateral step must not cut a corner, moving from (r, c) to
    (r+1, c') with c' != c also needs (r, c') and (r+1, c) feasible, so the swept path
    of a lane change stays clear of the risk it goes around (one column per row is a
    steep 40-odd degrees)."""
    r, c = node
    if r + 1 >= feasible.shape[0]:
        return []
    out = []
    for cc in range(max(c - 1, 0), min(c + 2, feasible.shape[1])):
        if not feasible[r + 1, cc]:
            continue
        if cc != c and not cut_corners and not (feasible[r, cc] and feasible[r + 1, c]):
            continue
        out.append((r + 1, cc))
    return out


def successor_table(feasible: np.ndarray, cut_corners: bool = False) -> list[list[tuple[int, ...]]]:
    """succ[r][c] = the columns of row r + 1 reachable from (r, c), as
    :func:`successors` gives them (an empty tuple in the last row). Plain lists: the
    searches walk them faster than numpy. A mask seen a moment ago gets the table it
    got then (the feasible set of a route changes only where a hazard comes or goes):
    read it, never change it."""
    f = np.ascontiguousarray(feasible, dtype=bool)
    key = (f.tobytes(), f.shape, bool(cut_corners))
    hit = _SUCC_MEMO.get(key)
    if hit is None:
        if len(_SUCC_MEMO) >= _SUCC_MEMO_SIZE:
            del _SUCC_MEMO[next(iter(_SUCC_MEMO))]
        hit = _SUCC_MEMO[key] = _successor_table(f, bool(cut_corners))
    return hit


_SUCC_MEMO: dict[tuple, list[list[tuple[int, ...]]]] = {}
_SUCC_MEMO_SIZE = 16


def _successor_table(f: np.ndarray, cut_corners: bool) -> list[list[tuple[int, ...]]]:
    n_cols = f.shape[1]
    if 0 < n_cols <= _ROW_COLS_MAX:  # a row of the table depends on that row's and the next row's masks alone
        bits = f.astype(np.intp) @ (1 << np.arange(n_cols, dtype=np.intp))
        rows = _ROWS.setdefault((n_cols, cut_corners), {})
        if len(rows) > 4096:
            rows.clear()
        out = []
        for p in ((bits[:-1] << n_cols) | bits[1:]).tolist():
            row = rows.get(p)
            if row is None:
                row = rows[p] = _successor_table_rows(np.array([[(p >> (n_cols + c)) & 1 for c in range(n_cols)],
                                                                [(p >> c) & 1 for c in range(n_cols)]], dtype=bool),
                                                      cut_corners)[0]
            out.append(row)
        out.append([()] * n_cols)
        return out
    return _successor_table_rows(f, cut_corners)


_ROWS: dict[tuple[int, bool], dict[int, list[tuple[int, ...]]]] = {}  # (columns, cut_corners) -> row masks -> row
_ROW_COLS_MAX = 16


def _successor_table_rows(f: np.ndarray, cut_corners: bool) -> list[list[tuple[int, ...]]]:
    """:func:`successor_table` of the mask ``f``, every row computed."""
    n_cols = f.shape[1]
    here, ahead = f[:-1], f[1:]
    code = ahead.astype(np.intp) * 2  # bits of (r, c): 4 to c - 1, 2 to c, 1 to c + 1 in row r + 1
    if cut_corners:
        code[:, 1:] += ahead[:, :-1] * 4
        code[:, :-1] += ahead[:, 1:]
    else:  # a lateral step also needs (r, c') and (r + 1, c) feasible
        code[:, 1:] += (ahead[:, :-1] & here[:, :-1] & ahead[:, 1:]) * 4
        code[:, :-1] += ahead[:, 1:] & here[:, 1:] & ahead[:, :-1]
    code += np.arange(0, 8 * n_cols, 8)
    picks = list(map(_successor_choices(n_cols).__getitem__, code.ravel().tolist()))
    out = [picks[k:k + n_cols] for k in range(0, len(picks), n_cols)]
    out.append([()] * n_cols)
    return out


@functools.lru_cache(maxsize=64)
def _successor_choices(n_cols: int) -> tuple[tuple[int, ...], ...]:
    """[8 * c + k]: the columns reachable from column c with the bits k (left, same,
    right) of :func:`successor_table`."""
    return tuple(tuple(c + dc for dc, bit in ((-1, 4), (0, 2), (1, 1)) if k & bit)
                 for c in range(n_cols) for k in range(8))


def preview_risk(risk: np.ndarray, feasible: np.ndarray, rows: int) -> np.ndarray:
    """(R, C) worst risk of each column over the node and the ``rows`` rows after it,
    an infeasible node counting as 1. **[ours]** The local strategy ranks successors
    with it, so that it leaves a lane a few rows before a block instead of at the
    block itself."""
    jit = kernels.get()
    if jit is not None and risk.dtype == np.float64 and feasible.dtype == np.bool_ and risk.ndim == 2:
        return jit.preview_risk(risk, feasible, int(rows))  # compiled: the same values
    worst = np.where(feasible, risk, 1.0)
    out = worst.copy()
    for k in range(1, rows + 1):
        np.maximum(out[:-k], worst[k:], out=out[:-k])  # in place: each value from its own and the one k rows on
    return out


@dataclass
class Lattice:
    """One frame's search problem on a route: what every planner on this graph
    shares. ``risk``, ``score`` (R, C) float64; ``feasible`` (R, C) bool; the search
    runs from ``start`` (row, col) to ``last_row``; ``succ`` the successor table."""

    route: Route
    risk: np.ndarray
    feasible: np.ndarray
    score: np.ndarray
    start: Node
    last_row: int
    cut_corners: bool
    start_xy: np.ndarray
    d0_m: float  # |ICV - dest| [m]
    succ: list[list[tuple[int, ...]]]

    @classmethod
    def build(cls, route: Route, anchor_risk, start_xy, cfg: PlannerConfig) -> Lattice:
        start_xy = np.asarray(start_xy, dtype=np.float64).reshape(2)
        if not all(map(math.isfinite, start_xy.tolist())):  # np.isfinite(start_xy).all()
            raise ValueError(f"start_xy must be finite, got {start_xy}")
        risk = node_risk(route, anchor_risk)
        legal = completable(route, cfg.cut_corners) if cfg.prune_dead_ends else route.preset
        feasible = legal & (risk < cfg.threshold)
        d0 = _start_distance(route, start_xy)
        score = cfg.w_risk * risk + cfg.w_dis * _route_const(route)[1] / d0
        start = start_node(route, start_xy)
        last_row = route.rows - 1 if cfg.horizon_rows is None else min(route.rows - 1, start[0] + cfg.horizon_rows)
        return cls(route, risk, feasible, score, start, last_row, cfg.cut_corners, start_xy, d0,
                   successor_table(feasible, cfg.cut_corners))

    def cost(self, nodes: list[Node]) -> float:
        return float(sum(self.score[n] for n in nodes))


# --------------------------------------------------------------------------- search
def search_local(feasible: np.ndarray, score: np.ndarray, start: Node, last_row: int,
                 cut_corners: bool = False, succ=None) -> list[Node]:
    """Greedy: from ``start``, take the lowest-score successor of each row (ties: the
    one in the same column, then the left one) until ``last_row`` or no successor
    remains."""
    succ = succ if succ is not None else successor_table(feasible, cut_corners)
    sc = score.tolist()
    r, c = start
    path = [start]
    while r < last_row:
        nxt = succ[r][c]
        if not nxt:
            break
        best = nxt[0]
        if len(nxt) > 1:  # min(nxt, key=(row[cc], abs(cc - c))): the first of the lowest keys
            row = sc[r + 1]
            low, low_d = row[best], abs(best - c)
            for cc in nxt[1:]:
                v = row[cc]
                if v < low or (v == low and abs(cc - c) < low_d):  # the key tuples' order
                    best, low, low_d = cc, v, abs(cc - c)
        c = best
        r += 1
        path.append((r, c))
    return path


def search_global(feasible: np.ndarray, score: np.ndarray, start: Node, last_row: int,
                  cut_corners: bool = False, succ=None) -> list[Node]:
    """Dynamic programming over rows: among the paths from ``start`` that reach the
    furthest reachable row (at most ``last_row``), the one of lowest total score."""
    succ = succ if succ is not None else successor_table(feasible, cut_corners)
    sc = score.tolist()
    n_cols = score.shape[1]
    inf = math.inf
    r0, c0 = start
    total = [inf] * n_cols
    total[c0] = sc[r0][c0]
    back: list[list[int]] = []
    end_row = r0
    for r in range(r0, last_row):
        nxt, bk, row = [inf] * n_cols, [-1] * n_cols, sc[r + 1]
        for c in range(n_cols):
            if total[c] < inf:
                for cc in succ[r][c]:
                    cand = total[c] + row[cc]
                    if cand < nxt[cc]:
                        nxt[cc], bk[cc] = cand, c
        if min(nxt) == inf:
            break
        total = nxt
        back.append(bk)
        end_row = r + 1
    c = min(range(n_cols), key=lambda cc: total[cc])
    path = [(end_row, c)]
    for r in range(end_row, r0, -1):
        c = back[r - r0 - 1][c]
        path.append((r - 1, c))
    return path[::-1]


# --------------------------------------------------------------------------- geometry
def _norms(d: np.ndarray) -> np.ndarray:
    """(K,) lengths of (K, 2) vectors: ``np.linalg.norm(d, axis=1)`` (the same sum of
    squares, so the same values), without its overhead."""
    x, y = d[:, 0], d[:, 1]
    return np.sqrt(x * x + y * y)


def _gaussian(way: np.ndarray, sigma_nodes: float) -> np.ndarray:
    """Gaussian-weighted average over the way points, both ends held fixed; interior
    points that collapse onto a neighbour are dropped (no zero-length chords)."""
    if sigma_nodes <= 0 or len(way) <= 2:
        return way
    sm = gaussian_filter1d(way, sigma_nodes, axis=0, mode="nearest")
    sm[0], sm[-1] = way[0], way[-1]
    inner = sm[1:-1]
    apart = (_norms(inner - sm[:-2]) > 1e-9) & (_norms(inner - sm[-1]) > 1e-9)
    return np.concatenate([sm[:1], inner[apart], sm[-1:]])


def smooth_path(way: np.ndarray, sigma_nodes: float, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian filter over the way points (ends held fixed), then a spline in chord
    length resampled every ``step_m``. Returns points (P, 2) [m] and the signed
    curvature (P,) [1/m]. The first and last points are exactly the way points'."""
    if len(way) < 2:
        return way.copy(), np.zeros(len(way))
    sm = _gaussian(way, sigma_nodes)
    t = np.concatenate([[0.0], _norms(sm[1:] - sm[:-1]).cumsum()])  # np.diff, np.cumsum
    k = min(3, len(sm) - 1)
    s = np.arange(0.0, t[-1], step_m)
    s = np.concatenate([s[t[-1] - s > 1e-6 * step_m], t[-1:]])  # np.append
    if k == 1 and t[1] > 0.0:  # a line: the degree-1 spline's values, without its machinery; no curvature
        a = ((t[1] - s) / t[1])[:, None]
        pts = a * sm[0] + (1.0 - a) * sm[1]
        pts[0], pts[-1] = way[0], way[-1]
        return pts, np.zeros(len(s))
    spline = make_interp_spline(t, sm, k=k, bc_type="natural" if k == 3 else None)
    if k == 3:
        pts, d1, d2 = spline.values_and_derivatives(s)
    else:
        pts, d1 = spline(s), spline(s, nu=1)
        d2 = spline(s, nu=2) if k > 1 else np.zeros_like(d1)
    pts[0], pts[-1] = way[0], way[-1]
    speed = np.maximum(_norms(d1), 1e-9)
    curvature = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3
    return pts, curvature


def speed_limits(points: np.ndarray, curvature: np.ndarray, point_risk: np.ndarray, stops: bool,
                 cruise_mps: float, cfg: PlannerConfig) -> np.ndarray:
    """(P,) speed limit [m/s] from the risk and the curvature ahead.

    Pointwise: v = min(cruise, sqrt(a_lat / |curvature|), cruise * (1 - risk_slowdown
    * risk)), and 0 at the last point if the path stops. Then **[ours]** the limit
    looks ahead: a point's limit is at most sqrt(v_q^2 + 2 * stop_decel * d) for every
    point q ahead at distance d along the path, so the vehicle can slow down for a
    risky node, a bend or the stop point in time at ``stop_decel_mps2``.
    """
    k = np.abs(curvature)
    bend = np.full(len(k), np.inf)  # sqrt(a_lat / |curvature|): inf on a straight, without numpy's warning
    np.divide(cfg.a_lat_max_mps2, k, out=bend, where=k != 0.0)
    v = np.minimum(np.sqrt(bend), float(cruise_mps))
    v = np.minimum(v, cruise_mps * (1.0 - cfg.risk_slowdown * np.minimum(np.maximum(point_risk, 0.0), 1.0)))  # np.clip
    if stops and len(v):
        v[-1] = 0.0
    if len(v) > 1:
        seg = _norms(points[1:] - points[:-1]).tolist()  # np.diff
        out = v.tolist()
        a2 = 2.0 * cfg.stop_decel_mps2
        sqrt, nxt = math.sqrt, out[-1]  # nxt: the limit of the point after
        back = [nxt]  # the limits from the last point back
        for own, d in zip(out[-2::-1], seg[::-1]):
            reach = sqrt(nxt * nxt + a2 * d)
            nxt = reach if reach < own else own
            back.append(nxt)
        v = np.array(back[::-1])
    return np.maximum(v, 0.0)


_XY_ROWS: dict[int, tuple] = {}


def _xy_rows(route: Route) -> tuple[list, list]:
    """The x and the y of the route lattice's nodes as lists of rows, made once per lattice
    (read them, never change them)."""
    xy = route.xy
    return _made_once(_XY_ROWS, (xy,), lambda: (xy[..., 0].tolist(), xy[..., 1].tolist()))


def _way_list(sx: float, sy: float, xs: list[float], ys: list[float]) -> tuple[list[float], list[float]]:
    """The way points from the start (``sx``, ``sy``) through the node positions (their x
    and y), dropping points closer than MIN_POINT_SEP_M to their predecessor; the last
    node is always kept (unless it coincides with the start): their x and their y."""
    kx, ky = [sx], [sy]
    px, py = sx, sy  # the last point kept
    for x, y in zip(xs[:-1], ys[:-1]):
        if math.hypot(x - px, y - py) >= MIN_POINT_SEP_M:
            kx.append(x)
            ky.append(y)
            px, py = x, y
    lx, ly = xs[-1], ys[-1]
    while len(kx) > 1 and math.hypot(lx - kx[-1], ly - ky[-1]) < MIN_POINT_SEP_M:
        kx.pop()
        ky.pop()
    if math.hypot(lx - sx, ly - sy) > 1e-9:
        kx.append(lx)
        ky.append(ly)
    return kx, ky


def _smooth_common(wx: list[float], wy: list[float], sigma_nodes: float, step_m: float):
    """:func:`smooth_path` of the way points (their x and y) in the common case, a Gaussian
    that drops no point and a natural cubic spline through at least 4, with fewer numpy
    calls: the same operations on every value, so the same results. None in any other
    case (the caller takes :func:`smooth_path`)."""
    n = len(wx)
    if sigma_nodes <= 0 or n < 4:
        return None
    # rows x and y, (2, n): numpy runs along a row at once (an (n, 2) array would go by pairs)
    radius, w = _kernel(float(sigma_nodes), 4.0)
    pad = np.array([[wx[0]] * radius + wx + [wx[-1]] * radius,
                    [wy[0]] * radius + wy + [wy[-1]] * radius])  # the ends repeated, as mode "nearest"
    first, last = (wx[0], wy[0]), (wx[-1], wy[-1])
    sm = pad[:, radius:radius + n] * w[radius]  # gaussian_filter1d, the same sums in the same order
    tmp = np.empty_like(sm)
    for j in range(radius, 0, -1):
        np.add(pad[:, radius + j:radius + j + n], pad[:, radius - j:radius - j + n], out=tmp)
        tmp *= w[radius + j]
        sm += tmp
    sm[:, 0], sm[:, -1] = first, last
    d = sm[:, 1:] - sm[:, :-1]
    nd = np.sqrt(d[0] * d[0] + d[1] * d[1])  # _norms
    ex, ey = sm[:, 1:-1] - sm[:, -1:]
    if not (nd[:-1].min() > 1e-9 and np.sqrt(ex * ex + ey * ey).min() > 1e-9):
        return None  # _gaussian drops a point
    t = np.empty(n)
    t[0] = 0.0
    nd.cumsum(out=t[1:])
    hh = t[1:] - t[:-1]
    if not hh.min() > 0.0:
        return None
    end = float(t[-1])
    s = np.arange(0.0, end, step_m)
    k = len(s)
    lim = 1e-6 * step_m
    while k and not end - float(s[k - 1]) > lim:  # the points too near the end: a tail, s rises
        k -= 1
    s = np.concatenate([s[:k], t[-1:]])
    slope = d / hh  # make_interp_spline: (y[1:] - y[:-1]) / h
    m = np.zeros((2, n))
    m[0, 1:-1], m[1, 1:-1] = _natural_system2(hh, 6.0 * (slope[:, 1:] - slope[:, :-1]))
    j = np.minimum(np.maximum(t.searchsorted(s, side="right") - 1, 0), n - 2)  # values_and_derivatives
    j1 = j + 1
    t1 = t[j1]
    h = hh[j]  # t[j + 1] - t[j]
    A = (t1 - s) / h
    B = 1.0 - A
    m0, m1 = m.take(j, axis=1), m.take(j1, axis=1)  # m[:, j], m[:, j1]: take is much faster
    q = (A**3 - A) * m0
    q += (B**3 - B) * m1
    q *= h
    q *= h
    q /= 6.0
    pts = A * sm.take(j, axis=1)
    pts += B * sm.take(j1, axis=1)
    pts += q
    d1 = slope.take(j, axis=1)  # (y1 - y0) / h
    d1 -= (3.0 * A * A - 1.0) * h * m0 / 6.0
    d1 += (3.0 * B * B - 1.0) * h * m1 / 6.0
    d2 = A * m0
    d2 += B * m1
    pts[:, 0], pts[:, -1] = first, last
    (d1x, d1y), (d2x, d2y) = d1, d2
    speed = np.maximum(np.sqrt(d1x * d1x + d1y * d1y), 1e-9)
    curvature = (d1x * d2y - d1y * d2x) / speed**3
    return np.ascontiguousarray(pts.T), curvature


def _natural_system2(hh: np.ndarray, rhs: np.ndarray) -> tuple[list[float], list[float]]:
    """:func:`cloud_agent.smoothing._natural_system` with knot spacings ``hh`` for a
    right-hand side of two columns (x and y, given as two rows), both in one pass: the
    same operations on each, so the same values; the two columns."""
    off = hh[1:-1].tolist()  # beside the diagonal
    diag = (2.0 * (hh[:-1] + hh[1:])).tolist()  # 2 (h[i] + h[i + 1]), each as the loop would add it
    bx, by = rhs.tolist()
    p = diag[0]
    piv = [p]  # the diagonal after elimination
    vx, vy = bx[0], by[0]
    ex, ey = [vx], [vy]  # the right-hand side after elimination
    for o, dg, b1, b2 in zip(off, diag[1:], bx[1:], by[1:]):
        f = o / p
        p = dg - f * o
        piv.append(p)
        vx = b1 - f * vx
        vy = b2 - f * vy
        ex.append(vx)
        ey.append(vy)
    vx, vy = vx / p, vy / p
    rx, ry = [vx], [vy]  # substitution back up, from the last row
    for o, pv, b1, b2 in zip(off[::-1], piv[-2::-1], ex[-2::-1], ey[-2::-1]):
        vx = (b1 - o * vx) / pv
        vy = (b2 - o * vy) / pv
        rx.append(vx)
        ry.append(vy)
    return rx[::-1], ry[::-1]


# --------------------------------------------------------------------------- plan
def finish(lat: Lattice, nodes: list[Node], cfg: PlannerConfig, cruise_speed_mps: float) -> PlanResult:
    """Turn a node sequence of a search on ``lat`` into a path: leading nodes behind
    the vehicle dropped, smoothing and spline, speed limits, the stop point."""
    route, start_xy = lat.route, lat.start_xy
    reaches = nodes[-1][0] == lat.last_row
    jit = kernels.get()
    if jit is not None and cfg.smooth_sigma_nodes > 0:  # compiled, in the common case: the same values
        done = _finish_compiled(jit, lat, nodes, reaches, cfg, cruise_speed_mps)
        if done is not None:
            return done
    xs, ys = _xy_rows(route)
    sx, sy = start_xy.tolist()
    first, last_row = 0, route.rows - 1
    while first < len(nodes):  # leading nodes behind the vehicle: projected on the route direction there
        r, c = nodes[first]
        ra, rb = min(r + 1, last_row), max(r - 1, 0)
        if not (xs[r][c] - sx) * (xs[ra][c] - xs[rb][c]) + (ys[r][c] - sy) * (ys[ra][c] - ys[rb][c]) < 0.0:
            break
        first += 1
    ahead = nodes[first:]
    smoothed = None
    if ahead:  # the common case on plain lists and fewer numpy calls (the same values)
        way = _way_list(sx, sy, [xs[r][c] for r, c in ahead], [ys[r][c] for r, c in ahead])
        smoothed = _smooth_common(*way, cfg.smooth_sigma_nodes, cfg.step_m)
    if smoothed is None and not ahead:  # at or past the stop point: smooth_path of the start alone
        smoothed = start_xy[None, :].copy(), np.zeros(1)
    if smoothed is None:  # the general case, from the same way points
        smoothed = smooth_path(np.array(list(zip(*way)), dtype=np.float64), cfg.smooth_sigma_nodes, cfg.step_m)
    points, curvature = smoothed
    idx = _node_index(nodes)
    if len(points) == 1 and not reaches:  # one point, the stop: its limit is 0 whatever the risk and the bend
        return PlanResult(points=points, speed_limit=np.zeros(1), reaches_destination=False, nodes=list(nodes),
                          cost=float(lat.score[idx].sum()), stop_xy=route.xy[nodes[-1]].copy())
    path_risk = lat.risk[idx]
    if (path_risk == path_risk[0]).all():  # one risk on the whole path (a clear road): every point's
        point_risk = np.full(len(points), path_risk[0])
    else:  # the risk of each point's nearest node
        all_xy = route.xy[idx]
        dx = points[:, 0, None] - all_xy[None, :, 0]  # (P, nodes)
        dy = points[:, 1, None] - all_xy[None, :, 1]
        np.multiply(dx, dx, out=dx)  # dx * dx + dy * dy in place: the same values without three more
        np.multiply(dy, dy, out=dy)  # (P, nodes) arrays, whose allocation cost more than the arithmetic
        nearest = np.add(dx, dy, out=dx).argmin(axis=1)
        point_risk = path_risk[nearest]
    speed = speed_limits(points, curvature, point_risk, not reaches, cruise_speed_mps, cfg)
    return PlanResult(
        points=points,
        speed_limit=speed,
        reaches_destination=bool(reaches),
        nodes=list(nodes),
        cost=float(lat.score[idx].sum()),
        stop_xy=None if reaches else route.xy[nodes[-1]].copy(),
    )


def _finish_compiled(jit, lat: Lattice, nodes: list[Node], reaches: bool, cfg: PlannerConfig,
                     cruise_speed_mps: float) -> PlanResult | None:
    """:func:`finish` in the compiled kernels (:mod:`cloud_agent.kernels`) in the common cases: a
    node ahead, and at least 4 way points and a Gaussian that drops none (:func:`_smooth_common`'s
    spline) or two (a line); the same values. None in the others (the caller goes on in numpy)."""
    radius, w = _kernel_array(float(cfg.smooth_sigma_nodes))
    rows, cols = _node_index(nodes)
    sx, sy = lat.start_xy.tolist()
    limits = (not reaches, float(cruise_speed_mps), cfg.a_lat_max_mps2, cfg.risk_slowdown, cfg.stop_decel_mps2)
    found, sm, _, hh, _, slope, m, _, j, buf = jit.spline_a(lat.route.xy, rows, cols, sx, sy, lat.route.rows - 1,
                                                            MIN_POINT_SEP_M, w, radius, cfg.step_m)
    if found == jit.SPLINE:
        points, speed = jit.spline_b(sm, hh, slope, m, j, buf, buf**3, lat.route.xy, lat.risk, rows, cols, *limits)
    elif found == jit.LINE:  # the start and one node (a stop just ahead): a line
        ok, points, speed = jit.line_path(lat.route.xy, rows, cols, sx, sy, lat.route.rows - 1, MIN_POINT_SEP_M,
                                          cfg.step_m, lat.risk, *limits)
        if not ok:
            return None
    else:
        return None
    return PlanResult(points=points, speed_limit=speed, reaches_destination=bool(reaches), nodes=list(nodes),
                      cost=float(lat.score[rows, cols].sum()),
                      stop_xy=None if reaches else lat.route.xy[nodes[-1]].copy())


@functools.lru_cache(maxsize=16)
def _kernel_array(sigma: float) -> tuple[int, np.ndarray]:
    """The Gaussian kernel of :func:`cloud_agent.smoothing._kernel` (truncated at 4 sigma) as an array."""
    radius, w = _kernel(sigma, 4.0)
    return radius, np.array(w, dtype=np.float64)


@dataclass(frozen=True)
class ConflictZone:
    """Where on a route a vehicle would stand in other lanes' traffic inside the box:
    per lattice column ``enter`` and ``exit`` (C,) [m] along that column's own
    polyline (NaN: no zone), ``s`` (R, C) the arc length of every node along its
    column's polyline. Built once per route with :meth:`of`."""

    s: np.ndarray
    enter: np.ndarray
    exit: np.ndarray
    _lines: dict = field(default_factory=dict, compare=False, repr=False)  # column -> (route.xy, its Polyline)

    def line(self, route: Route, c: int) -> Polyline:
        """Column ``c`` of ``route`` as a Polyline, built once per column."""
        hit = self._lines.get(c)
        if hit is None or hit[0] is not route.xy:
            hit = self._lines[c] = (route.xy, Polyline(route.xy[:, c]))
        return hit[1]

    @classmethod
    def of(cls, site: Site, route: Route) -> ConflictZone:
        """The zone of ``route`` on ``site``, made once per route and site (about 10 ms: a
        conflict interval per column), shared by every core that plans on them (read it,
        never change it)."""
        return _made_once(_ZONES, (route, site, route.xy), lambda: cls._of(site, route))

    @classmethod
    def _of(cls, site: Site, route: Route) -> ConflictZone:
        cols = route.cols
        s = np.zeros((route.rows, cols))
        enter, exit_ = np.full(cols, np.nan), np.full(cols, np.nan)
        for c in range(cols):
            line = route.xy[:, c]
            s[1:, c] = np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))
            iv = conflict_interval(site, line, route.approach)
            if iv is not None:
                enter[c], exit_[c] = iv
        for a in (s, enter, exit_):
            a.setflags(write=False)
        return cls(s, enter, exit_)


_ZONES: dict[int, tuple] = {}


def time_to_clear(dist_m: float, v0_mps: float, accel_mps2: float = CLEAR_ACCEL_MPS2,
                  v_max_mps: float = CLEAR_SPEED_MPS) -> float:
    """Seconds to cover ``dist_m`` from ``v0_mps``, speeding up at ``accel_mps2`` to at
    most ``max(v0, v_max)``."""
    d, v0 = max(float(dist_m), 0.0), max(float(v0_mps), 0.0)
    vmax = max(v0, v_max_mps)
    d_acc = (vmax * vmax - v0 * v0) / (2 * accel_mps2)
    if d <= d_acc:
        return (math.sqrt(v0 * v0 + 2 * accel_mps2 * d) - v0) / accel_mps2
    return (vmax - v0) / accel_mps2 + (d - d_acc) / vmax


def traffic_arrival(zone_xy: np.ndarray, movers: np.ndarray, horizon_s: float = YIELD_HORIZON_S) -> float:
    """Earliest time [s] within ``horizon_s`` at which a mover, at constant velocity,
    comes within its reach of a point of ``zone_xy`` (K, 2); inf if none does.
    ``movers`` (M, 5): x, y, vx, vy [m, m/s] and reach [m]."""
    if len(movers) == 0 or len(zone_xy) == 0:
        return math.inf
    t = np.arange(0.0, horizon_s + 1e-9, YIELD_STEP_S)  # (T,)
    px = movers[:, 0:1] + movers[:, 2:3] * t  # (M, T)
    py = movers[:, 1:2] + movers[:, 3:4] * t
    d2 = (px[..., None] - zone_xy[:, 0]) ** 2 + (py[..., None] - zone_xy[:, 1]) ** 2  # (M, T, K)
    near = (d2.min(axis=2) <= movers[:, 4:5] ** 2).any(axis=0)  # (T,)
    return float(t[np.argmax(near)]) if near.any() else math.inf


def keep_clear(lat: Lattice, nodes: list[Node], zone: ConflictZone, cfg: PlannerConfig, *, speed_mps: float = 0.0,
               vehicle_length_m: float = DEFAULT_VEHICLE_LENGTH_M, node_eta: np.ndarray | None = None,
               movers: np.ndarray | None = None) -> list[Node]:
    """**[ours]** The node sequence with the conflict zone kept clear. The zone is that
    of the column in which the path first runs into one. While the vehicle can still
    stop before it (front not past the entry, and the entry at least its braking
    distance at ``stop_decel_mps2`` away), the path ends at the last node at or before
    the entry (a stop line) if it would stop inside the zone (a vehicle stopped at its
    end would overlap it), or if moving traffic (``movers``, see
    :func:`traffic_arrival`) reaches the zone before the vehicle could be out of it
    (:func:`time_to_clear`) plus ``YIELD_MARGIN_S``: a left turn that cannot complete
    yields before it enters the oncoming lanes. Once committed, a path that would stop
    inside goes on down the same column until a vehicle stopped at its end has its
    rear past the exit, and from there on while the nodes are feasible (or to the
    last row). Nodes on the way on count as free unless their risk is at or above the
    threshold from a hazard that is there now (ETA up to ``CLEAR_BLOCK_ETA_S``,
    ``node_eta`` (R, C) [s]) or stands still: a hazard in its own lane stops it,
    traffic still on its way to the zone does not."""
    rows, cols = _node_index(nodes)
    inside = zone.s[rows, cols] > zone.enter[cols]  # never where the column has no zone (NaN)
    if not inside.any():
        return nodes  # the path does not run into a zone
    first = int(inside.argmax())
    c = nodes[first][1]
    a, b, L = float(zone.enter[c]), float(zone.exit[c]), float(vehicle_length_m)
    s_col = zone.s[:, c]
    r_last = nodes[-1][0]
    reaches = r_last >= lat.last_row
    stops_inside = not reaches and nodes[-1][1] == c and s_col[r_last] > a and s_col[r_last] - L < b
    front = zone.line(lat.route, c).project(lat.start_xy)[0] + L / 2
    v = max(float(speed_mps), 0.0)
    if front <= a + ENTERED_TOL_M and a - front >= v * v / (2 * cfg.stop_decel_mps2) - 0.05:
        give_way = stops_inside
        if not give_way and movers is not None and len(movers):
            in_zone = (s_col >= a) & (s_col <= b)
            arrival = traffic_arrival(lat.route.xy[in_zone, c], movers)
            give_way = arrival < time_to_clear(b + L - front, v) + YIELD_MARGIN_S
        if not give_way:
            return nodes
        keep = [n for n in nodes if zone.s[n] <= a]
        return keep or nodes[:1]  # a stop line at the entry (the start node alone: stop where it is)
    if not stops_inside:
        return nodes
    out = list(nodes)
    for r in range(r_last + 1, lat.last_row + 1):
        if not lat.route.preset[r, c]:
            break
        if lat.risk[r, c] >= cfg.threshold and node_eta is not None:
            e = float(node_eta[r, c])
            if e <= CLEAR_BLOCK_ETA_S or not (e < STATIONARY_ETA_S):
                break
        if s_col[r] - L >= b and not lat.feasible[r, c]:
            break  # past the exit: on while the nodes are free, so that it need not crawl out
        out.append((r, c))
    return out


def movers_array(hazards, ego_half_width_m: float = 0.9, margin_m: float = 0.35,
                 min_speed_mps: float = 0.5) -> np.ndarray:
    """(M, 5) x, y, vx, vy, reach of the moving hazards (objects with ``x_m, y_m,
    yaw_rad, speed_mps, length_m, width_m``) for :func:`traffic_arrival`: reach = the
    ego's half width + margin + the hazard's half diagonal."""
    if isinstance(hazards, HazardColumns):  # the same rows, from the columns
        cols = (hazards.x_m, hazards.y_m, hazards.yaw_rad, hazards.speed_mps, hazards.length_m, hazards.width_m)
        rows = [(x, y, v * math.cos(yaw), v * math.sin(yaw), ego_half_width_m + margin_m + math.hypot(ln / 2, w / 2))
                for x, y, yaw, v, ln, w in zip(*(c.tolist() for c in cols)) if v >= min_speed_mps]
        return np.array(rows, dtype=np.float64).reshape(-1, 5)
    rows = [(h.x_m, h.y_m, h.speed_mps * math.cos(h.yaw_rad), h.speed_mps * math.sin(h.yaw_rad),
             ego_half_width_m + margin_m + math.hypot(h.length_m / 2, h.width_m / 2))
            for h in hazards if h.speed_mps >= min_speed_mps]
    return np.array(rows, dtype=np.float64).reshape(-1, 5)


Search = Callable[[Lattice, PlannerConfig], list[Node]]


def riskocc_search(lat: Lattice, cfg: PlannerConfig) -> list[Node]:
    """The RiskOcc search of ``cfg.strategy`` on a prepared lattice (the paper's
    "anchor connection" phase)."""
    if cfg.strategy == "global":
        return search_global(lat.feasible, lat.score, lat.start, lat.last_row, lat.cut_corners, lat.succ)
    rank = lat.score
    if cfg.preview_rows > 0:
        rank = lat.score + _preview_excess(lat.risk, lat.feasible, cfg)
    return search_local(lat.feasible, rank, lat.start, lat.last_row, lat.cut_corners, lat.succ)


def _preview_excess(risk: np.ndarray, feasible: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """What the local strategy adds to a node's score to rank it: w_risk times the risk
    still to come in its column (:func:`preview_risk`) beyond its own."""
    return cfg.w_risk * (preview_risk(risk, feasible, cfg.preview_rows) - risk)


def plan(route: Route, anchor_risk, start_xy, cfg: PlannerConfig | None = None,
         cruise_speed_mps: float = 8.0, search: Search | None = None, *, zone: ConflictZone | None = None,
         anchor_eta=None, speed_mps: float = 0.0, vehicle_length_m: float = DEFAULT_VEHICLE_LENGTH_M,
         movers: np.ndarray | None = None) -> PlanResult:
    """Plan on ``route`` with the (N,) anchor risk from the ICV at ``start_xy`` (2,) [m].

    The search starts at the preset node nearest to the ICV (taken even if its risk is
    at or above the threshold: the vehicle is already there). Leading nodes behind the
    vehicle are not emitted. ``reaches_destination`` is true when the last planned row
    (the destination row, or the horizon's end) is reached; otherwise the last node is
    the stop point and the speed limit falls to 0 there. If every node of the path
    lies behind the vehicle (it is already at or past the stop point), ``points`` is
    just ``start_xy`` with speed limit 0. ``search`` replaces the RiskOcc search on
    the same lattice (the baselines do this); ``cost`` is always the sum of scores.
    With ``zone`` (the route's :class:`ConflictZone`) the path keeps it clear
    (:func:`keep_clear`, with the vehicle's ``speed_mps`` and ``vehicle_length_m``,
    the (N,) ``anchor_eta`` [s] of the risk and the moving traffic ``movers``).
    """
    cfg = cfg or PlannerConfig()
    if not (is_number(cruise_speed_mps) and cruise_speed_mps >= 0):
        raise ValueError(f"cruise_speed_mps must be a finite number >= 0, got {cruise_speed_mps!r}")
    lat = Lattice.build(route, anchor_risk, start_xy, cfg)
    nodes = (search or riskocc_search)(lat, cfg)
    if zone is not None:
        node_eta = None if anchor_eta is None else np.asarray(anchor_eta, dtype=np.float64)[route.nodes]
        nodes = keep_clear(lat, nodes, zone, cfg, speed_mps=speed_mps, vehicle_length_m=vehicle_length_m,
                           node_eta=node_eta, movers=movers)
    return finish(lat, nodes, cfg, cruise_speed_mps)


@dataclass(frozen=True)
class Vehicle:
    """One vehicle to plan for with :func:`plan_many`: the arguments :func:`plan` takes
    for it (``zone`` the route's :class:`ConflictZone`, or None)."""

    route: Route
    start_xy: np.ndarray
    cruise_speed_mps: float = 8.0
    speed_mps: float = 0.0
    vehicle_length_m: float = DEFAULT_VEHICLE_LENGTH_M
    zone: ConflictZone | None = None


def plan_many(vehicles: list[Vehicle], anchor_risk, cfg: PlannerConfig | None = None, *, anchor_eta=None,
              movers: np.ndarray | None = None) -> list[PlanResult]:
    """:func:`plan` for every vehicle on one frame's (N,) anchor risk: the same results,
    with what depends only on the route (its nodes' risk and ETA, the feasible set, the
    successor table, the distances to the destination, the local strategy's preview) done
    once per route, and the start nodes and scores of the vehicles of a route in one
    numpy pass (a vehicle alone on its route: :func:`plan`)."""
    cfg = cfg or PlannerConfig()
    out: list[PlanResult | None] = [None] * len(vehicles)
    by_route: dict[str, list[int]] = {}
    for k, v in enumerate(vehicles):
        if not (is_number(v.cruise_speed_mps) and v.cruise_speed_mps >= 0):
            raise ValueError(f"cruise_speed_mps must be a finite number >= 0, got {v.cruise_speed_mps!r}")
        by_route.setdefault(v.route.route_id, []).append(k)
    eta = None if anchor_eta is None else np.asarray(anchor_eta, dtype=np.float64)
    for ks in by_route.values():
        route = vehicles[ks[0]].route
        if len(ks) == 1:  # nothing to share: plan() itself
            v = vehicles[ks[0]]
            out[ks[0]] = plan(route, anchor_risk, v.start_xy, cfg, v.cruise_speed_mps, zone=v.zone, anchor_eta=eta,
                              speed_mps=v.speed_mps, vehicle_length_m=v.vehicle_length_m, movers=movers)
            continue
        starts = np.array([np.asarray(vehicles[k].start_xy, dtype=np.float64).reshape(2) for k in ks])
        if not np.isfinite(starts).all():
            raise ValueError(f"start_xy must be finite, got {starts[~np.isfinite(starts).all(axis=1)][0]}")
        risk = node_risk(route, anchor_risk)
        legal = completable(route, cfg.cut_corners) if cfg.prune_dead_ends else route.preset
        feasible = legal & (risk < cfg.threshold)
        succ = successor_table(feasible, cfg.cut_corners)
        d0 = [_start_distance(route, xy) for xy in starts]
        score = cfg.w_risk * risk + cfg.w_dis * _dest_distance(route) / np.array(d0)[:, None, None]  # (V, R, C)
        excess = _preview_excess(risk, feasible, cfg) if cfg.strategy == "local" and cfg.preview_rows > 0 else None
        node_eta = None if eta is None else eta[route.nodes]
        for n, (k, (r, c)) in enumerate(zip(ks, _start_nodes(route, starts), strict=True)):
            v = vehicles[k]
            last_row = route.rows - 1 if cfg.horizon_rows is None else min(route.rows - 1, r + cfg.horizon_rows)
            lat = Lattice(route, risk, feasible, score[n], (r, c), last_row, cfg.cut_corners, starts[n], d0[n], succ)
            if excess is None:
                nodes = riskocc_search(lat, cfg)
            else:
                nodes = search_local(feasible, score[n] + excess, lat.start, last_row, cfg.cut_corners, succ)
            if v.zone is not None:
                nodes = keep_clear(lat, nodes, v.zone, cfg, speed_mps=v.speed_mps,
                                   vehicle_length_m=v.vehicle_length_m, node_eta=node_eta, movers=movers)
            out[k] = finish(lat, nodes, cfg, v.cruise_speed_mps)
    return out


def _start_nodes(route: Route, starts: np.ndarray) -> list[Node]:
    """:func:`start_node` of each of the (V, 2) positions, in one pass."""
    px, py, preset_nodes = _preset_xy(route)
    if preset_nodes:  # (V, K) over the preset nodes alone, as start_node
        x = px - starts[:, 0:1]
        y = py - starts[:, 1:2]
        x *= x
        y *= y
        x += y
        return [preset_nodes[k] for k in np.sqrt(x, out=x).argmin(axis=1).tolist()]
    v = route.xy[None] - starts[:, None, None, :]
    x, y = v[..., 0], v[..., 1]
    d = np.sqrt(x * x + y * y)
    d[:, ~route.preset] = np.inf
    flat = d.reshape(len(starts), -1).argmin(axis=1)
    return [(int(r), int(c)) for r, c in zip(*np.unravel_index(flat, route.preset.shape), strict=True)]
