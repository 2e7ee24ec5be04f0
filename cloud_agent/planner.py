"""The RiskOcc path planner on one route lattice (METHOD.md section 5).

A :class:`~common.sitemap.Route` is a lattice of rows (along the route) by columns
(lateral positions). Its ``preset`` mask holds the traffic rules. Each frame:

1. feasible nodes = preset nodes whose risk is below ``threshold`` (the
   collision-free dynamic node set), without the preset dead ends from which the
   maneuver cannot be finished under the rules (``prune_dead_ends``, ours);
2. from the lattice node nearest to the ICV, step row by row: from (r, c) the
   successors are the feasible (r + 1, c') with |c' - c| <= 1;
3. score of a node = w_risk * risk + w_dis * |node - dest| / |ICV - dest|; the
   ``local`` strategy takes the lowest-score successor of each row (the paper), the
   ``global`` one the lowest total score over all paths that reach the furthest
   reachable row (dynamic programming over rows);
4. the path stops at the destination row or at the last node with no feasible
   successor (the stop point: the vehicle's front must not pass it);
5. Gaussian smoothing over the node sequence, a chord-length spline resampled every
   ``step_m``, and a speed limit per point.

Pure numpy/scipy, no I/O. Positions are float64 metres in the site frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.ndimage import gaussian_filter1d

from common.config import from_table
from common.errors import ConfigError
from common.sitemap import Route

STRATEGIES = ("local", "global")
MIN_POINT_SEP_M = 0.2  # way points closer than this to the previous one are dropped

Node = tuple[int, int]


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class PlannerConfig:
    """Parameters of the planner (the ``[cloud.planner]`` table)."""

    threshold: float = 0.5  # feasible = preset and risk < threshold
    w_risk: float = 1.0
    w_dis: float = 1.0
    strategy: str = "local"
    smooth_sigma_nodes: float = 1.0  # Gaussian sigma over the node sequence [nodes]
    step_m: float = 0.5  # spacing of the output points [m]
    a_lat_max_mps2: float = 3.0
    stop_decel_mps2: float = 2.5
    risk_slowdown: float = 0.5  # speed factor 1 - risk_slowdown * risk
    horizon_rows: int | None = None  # rows ahead to plan; None = to the destination
    prune_dead_ends: bool = True  # drop preset nodes from which no preset path reaches the last row
    preview_rows: int = 4  # local strategy: rank a successor by the worst risk of its column this many rows on

    def __post_init__(self):
        def need(name: str, ok: bool, what: str):
            if not ok:
                raise ConfigError(f"cloud.planner.{name} must be {what}, got {getattr(self, name)!r}")

        num = {n: _is_number(getattr(self, n)) for n in (
            "threshold", "w_risk", "w_dis", "smooth_sigma_nodes", "step_m",
            "a_lat_max_mps2", "stop_decel_mps2", "risk_slowdown")}
        need("threshold", num["threshold"] and 0.0 < self.threshold <= 1.0, "a number in (0, 1]")
        for name in ("w_risk", "w_dis", "smooth_sigma_nodes"):
            need(name, num[name] and getattr(self, name) >= 0.0, "a number >= 0")
        for name in ("step_m", "a_lat_max_mps2", "stop_decel_mps2"):
            need(name, num[name] and getattr(self, name) > 0.0, "a number > 0")
        need("risk_slowdown", num["risk_slowdown"] and 0.0 <= self.risk_slowdown <= 1.0, "a number in [0, 1]")
        need("strategy", self.strategy in STRATEGIES, f"one of {', '.join(STRATEGIES)}")
        need("prune_dead_ends", isinstance(self.prune_dead_ends, bool), "true or false")
        pr = self.preview_rows
        need("preview_rows", isinstance(pr, int) and not isinstance(pr, bool) and pr >= 0, "an integer >= 0")
        h = self.horizon_rows
        need("horizon_rows", h is None or (isinstance(h, int) and not isinstance(h, bool) and h >= 1),
             "None or an integer >= 1")

    @classmethod
    def from_dict(cls, d: Mapping) -> PlannerConfig:
        """Build from the keys of a ``[cloud.planner]`` TOML table; unknown keys are rejected."""
        return from_table(cls, d, "cloud.planner")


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
def node_risk(route: Route, anchor_risk) -> np.ndarray:
    """(R, C) risk of every lattice node, read from the (N,) anchor risk."""
    anchor_risk = np.asarray(anchor_risk, dtype=np.float64)
    if anchor_risk.ndim != 1 or anchor_risk.size <= route.nodes.max():
        raise ValueError(f"anchor_risk has shape {anchor_risk.shape}; route {route.route_id} needs "
                         f"at least {route.nodes.max() + 1} anchors")
    return anchor_risk[route.nodes]


def node_scores(route: Route, risk: np.ndarray, start_xy: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """(R, C) score = w_risk * risk + w_dis * |node - dest| / |ICV - dest|."""
    dest = route.dest_xy
    d0 = max(float(np.linalg.norm(start_xy - dest)), 1e-6)
    return cfg.w_risk * risk + cfg.w_dis * np.linalg.norm(route.xy - dest, axis=2) / d0


def start_node(route: Route, start_xy: np.ndarray) -> Node:
    """The preset lattice node nearest to the vehicle."""
    d = np.linalg.norm(route.xy - start_xy, axis=2)
    d[~route.preset] = np.inf
    r, c = np.unravel_index(int(np.argmin(d)), d.shape)
    return int(r), int(c)


def completable(route: Route) -> np.ndarray:
    """(R, C) bool: preset nodes from which a preset path (under the movement rules of
    :func:`successors`) reaches the last row. Without it a greedy search can enter a
    lane from which the maneuver cannot legally be finished (e.g. the outer lane at a
    solid line)."""
    preset = route.preset
    ok = preset.copy()
    for r in range(route.rows - 2, -1, -1):
        for c in np.flatnonzero(preset[r]):
            ok[r, c] = any(ok[r + 1, cc] and (cc == c or (preset[r, cc] and preset[r + 1, c]))
                           for cc in range(max(c - 1, 0), min(c + 2, route.cols)))
    return ok


def successors(feasible: np.ndarray, node: Node) -> list[Node]:
    """Feasible nodes of the next row at most one column away. **[ours]** A lateral
    step must not cut a corner: moving from (r, c) to (r+1, c') with c' != c also needs
    (r, c') and (r+1, c) feasible, so the swept path of a lane change stays clear of
    the risk it goes around (one column per row is a steep 40-odd degrees)."""
    r, c = node
    if r + 1 >= feasible.shape[0]:
        return []
    out = []
    for cc in range(max(c - 1, 0), min(c + 2, feasible.shape[1])):
        if not feasible[r + 1, cc]:
            continue
        if cc != c and not (feasible[r, cc] and feasible[r + 1, c]):
            continue
        out.append((r + 1, cc))
    return out


def preview_risk(risk: np.ndarray, feasible: np.ndarray, rows: int) -> np.ndarray:
    """(R, C) worst risk of each column over the node and the ``rows`` rows after it,
    an infeasible node counting as 1. **[ours]** The local strategy ranks successors
    with it, so that it leaves a lane a few rows before a block instead of at the
    block itself."""
    worst = np.where(feasible, risk, 1.0)
    out = worst.copy()
    for k in range(1, rows + 1):
        out[:-k] = np.maximum(out[:-k], worst[k:])
    return out


# --------------------------------------------------------------------------- search
def search_local(feasible: np.ndarray, score: np.ndarray, start: Node, last_row: int) -> list[Node]:
    """Greedy: from ``start``, take the lowest-score successor of each row (ties: the
    one in the same column) until ``last_row`` or no successor remains."""
    path = [start]
    while path[-1][0] < last_row:
        nxt = successors(feasible, path[-1])
        if not nxt:
            break
        c = path[-1][1]
        path.append(min(nxt, key=lambda n: (score[n], abs(n[1] - c))))
    return path


def search_global(feasible: np.ndarray, score: np.ndarray, start: Node, last_row: int) -> list[Node]:
    """Dynamic programming over rows: among the paths from ``start`` that reach the
    furthest reachable row (at most ``last_row``), the one of lowest total score."""
    n_rows, n_cols = score.shape
    total = np.full((n_rows, n_cols), np.inf)  # best cost-to-come
    back = np.full((n_rows, n_cols), -1, dtype=np.intp)  # column in the previous row
    r0, c0 = start
    total[r0, c0] = score[r0, c0]
    end_row = r0
    for r in range(r0, last_row):
        for c in np.flatnonzero(np.isfinite(total[r])):
            for _, cc in successors(feasible, (r, int(c))):
                cand = total[r, c] + score[r + 1, cc]
                if cand < total[r + 1, cc]:
                    total[r + 1, cc], back[r + 1, cc] = cand, c
        if not np.isfinite(total[r + 1]).any():
            break
        end_row = r + 1
    path = [(end_row, int(np.argmin(total[end_row])))]
    while path[-1][0] > r0:
        r, c = path[-1]
        path.append((r - 1, int(back[r, c])))
    return path[::-1]


# --------------------------------------------------------------------------- geometry
def _is_behind(route: Route, node: Node, start_xy: np.ndarray) -> bool:
    """True if the node projects behind the vehicle on the route direction there."""
    r, c = node
    tangent = route.xy[min(r + 1, route.rows - 1), c] - route.xy[max(r - 1, 0), c]
    return float((route.xy[r, c] - start_xy) @ tangent) < 0.0


def _way_points(start_xy: np.ndarray, node_xy: np.ndarray) -> np.ndarray:
    """start_xy followed by the node positions, dropping points closer than
    MIN_POINT_SEP_M to their predecessor; the last node is always kept (unless it
    coincides with start_xy)."""
    if len(node_xy) == 0:
        return start_xy[None, :].copy()
    kept = [start_xy]
    for p in node_xy[:-1]:
        if np.linalg.norm(p - kept[-1]) >= MIN_POINT_SEP_M:
            kept.append(p)
    while len(kept) > 1 and np.linalg.norm(node_xy[-1] - kept[-1]) < MIN_POINT_SEP_M:
        kept.pop()
    if np.linalg.norm(node_xy[-1] - start_xy) > 1e-9:
        kept.append(node_xy[-1])
    return np.array(kept, dtype=np.float64)


def _gaussian(way: np.ndarray, sigma_nodes: float) -> np.ndarray:
    """Gaussian-weighted average over the way points, both ends held fixed; interior
    points that collapse onto a neighbour are dropped (no zero-length chords)."""
    if sigma_nodes <= 0 or len(way) <= 2:
        return way
    sm = gaussian_filter1d(way, sigma_nodes, axis=0, mode="nearest")
    sm[0], sm[-1] = way[0], way[-1]
    inner = sm[1:-1]
    apart = (np.linalg.norm(inner - sm[:-2], axis=1) > 1e-9) & (np.linalg.norm(inner - sm[-1], axis=1) > 1e-9)
    return np.concatenate([sm[:1], inner[apart], sm[-1:]])


def smooth_path(way: np.ndarray, sigma_nodes: float, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian filter over the way points (ends held fixed), then a spline in chord
    length resampled every ``step_m``. Returns points (P, 2) [m] and the signed
    curvature (P,) [1/m]. The first and last points are exactly the way points'."""
    if len(way) < 2:
        return way.copy(), np.zeros(len(way))
    sm = _gaussian(way, sigma_nodes)
    t = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(sm, axis=0), axis=1))])
    k = min(3, len(sm) - 1)
    spline = make_interp_spline(t, sm, k=k, bc_type="natural" if k == 3 else None)
    s = np.arange(0.0, t[-1], step_m)
    s = np.append(s[t[-1] - s > 1e-6 * step_m], t[-1])
    pts = spline(s)
    pts[0], pts[-1] = way[0], way[-1]
    d1 = spline.derivative(1)(s)
    d2 = spline.derivative(2)(s) if k > 1 else np.zeros_like(d1)
    speed = np.maximum(np.linalg.norm(d1, axis=1), 1e-9)
    curvature = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3
    return pts, curvature


def speed_limits(points: np.ndarray, curvature: np.ndarray, point_risk: np.ndarray, stops: bool,
                 cruise_mps: float, cfg: PlannerConfig) -> np.ndarray:
    """(P,) speed limit [m/s]: min(cruise, sqrt(a_lat / |curvature|),
    cruise * (1 - risk_slowdown * risk)) and, if the path stops, sqrt(2 * decel * d)
    with d the distance left to the stop point along the path."""
    v = np.full(len(points), float(cruise_mps))
    with np.errstate(divide="ignore"):
        v = np.minimum(v, np.sqrt(cfg.a_lat_max_mps2 / np.abs(curvature)))
    v = np.minimum(v, cruise_mps * (1.0 - cfg.risk_slowdown * np.clip(point_risk, 0.0, 1.0)))
    if stops:
        seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
        to_end = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
        v = np.minimum(v, np.sqrt(2.0 * cfg.stop_decel_mps2 * to_end))
    return np.maximum(v, 0.0)


# --------------------------------------------------------------------------- plan
def plan(route: Route, anchor_risk, start_xy, cfg: PlannerConfig | None = None,
         cruise_speed_mps: float = 8.0) -> PlanResult:
    """Plan on ``route`` with the (N,) anchor risk from the ICV at ``start_xy`` (2,) [m].

    The search starts at the preset node nearest to the ICV (taken even if its risk is
    at or above the threshold: the vehicle is already there). Leading nodes behind the
    vehicle are not emitted. ``reaches_destination`` is true when the last planned row
    (the destination row, or the horizon's end) is reached; otherwise the last node is
    the stop point and the speed limit falls to 0 there. If every node of the path
    lies behind the vehicle (it is already at or past the stop point), ``points`` is
    just ``start_xy`` with speed limit 0.
    """
    cfg = cfg or PlannerConfig()
    start_xy = np.asarray(start_xy, dtype=np.float64).reshape(2)
    if not np.isfinite(start_xy).all():
        raise ValueError(f"start_xy must be finite, got {start_xy}")
    if not (_is_number(cruise_speed_mps) and cruise_speed_mps >= 0):
        raise ValueError(f"cruise_speed_mps must be a finite number >= 0, got {cruise_speed_mps!r}")
    risk = node_risk(route, anchor_risk)
    legal = completable(route) if cfg.prune_dead_ends else route.preset
    feasible = legal & (risk < cfg.threshold)
    score = node_scores(route, risk, start_xy, cfg)
    rank = score
    if cfg.strategy == "local" and cfg.preview_rows > 0:
        rank = node_scores(route, preview_risk(risk, feasible, cfg.preview_rows), start_xy, cfg)
    start = start_node(route, start_xy)
    last_row = route.rows - 1 if cfg.horizon_rows is None else min(route.rows - 1, start[0] + cfg.horizon_rows)
    search = search_global if cfg.strategy == "global" else search_local
    nodes = search(feasible, rank, start, last_row)
    reaches = nodes[-1][0] == last_row

    ahead = list(nodes)
    while ahead and _is_behind(route, ahead[0], start_xy):
        ahead.pop(0)
    node_xy = np.array([route.xy[n] for n in ahead]).reshape(-1, 2)
    points, curvature = smooth_path(_way_points(start_xy, node_xy), cfg.smooth_sigma_nodes, cfg.step_m)

    all_xy = np.array([route.xy[n] for n in nodes])
    nearest = np.argmin(np.linalg.norm(points[:, None, :] - all_xy[None, :, :], axis=2), axis=1)
    point_risk = np.array([risk[n] for n in nodes])[nearest]
    speed = speed_limits(points, curvature, point_risk, not reaches, cruise_speed_mps, cfg)
    return PlanResult(
        points=points,
        speed_limit=speed,
        reaches_destination=bool(reaches),
        nodes=nodes,
        cost=float(sum(score[n] for n in nodes)),
        stop_xy=None if reaches else route.xy[nodes[-1]].copy(),
    )
