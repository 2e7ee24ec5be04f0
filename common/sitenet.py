"""Sites from a SUMO road network (``.net.xml``), and the parametric junction as a net.

A net is read with sumolib into a :class:`RoadNet` (plain arrays: the lanes' shapes and
widths, the junction's shape, the connections with their turn directions and the shapes
of the internal lanes they drive through, the crossings and walking areas). From it
:func:`build_net_site` (pure) builds the same :class:`~common.sitemap.Site` that the
parametric builder gives, so the SiteMap on the wire, the cloud, the vehicle and the
tools work on either:

* the central junction is the one with the most incoming roads; it has four arms, each
  an inbound and an outbound edge, named N, E, S, W by the compass direction they leave
  the junction in (x east, y north; the frame is moved so the junction's centre is the
  origin);
* arm anchors: a Frenet grid along each arm's centre line (the left border of the
  leftmost lane), rows every resolution from the stop line outwards (the first half a row
  past it), columns at the lane centres and lane lines and between them every
  ``width / 2k`` (k as in the parametric builder), so a grid on the real lane shapes;
* routes: for each approach and maneuver (the connections' directions ``l``/``L``, ``s``,
  ``r``/``R``), the lattice of the parametric builder whose box rows follow the internal
  lanes of the connections (a column of a lane that has no such connection follows the
  nearest one that does, offset sideways); the rule presets per maneuver as there;
* box anchors: the route lattices' points merged as in the parametric builder, then the
  Cartesian fill and the gap fill over the junction's shape less its walking areas;
* static factors: the centre line between the two directions of an arm (solid), lane
  lines between the lanes of one direction (``lane_divider``, solid for the last
  ``solid_before_stop_m`` before the stop line), the outer lane borders and the junction
  outline between the arms (curbs); crosswalks from the crossings.

:func:`write_plain_xml` writes the parametric four-way junction as plain XML (nodes,
edges, connections with the turn paths, crossings) and :func:`run_netconvert` makes the
net of it; :func:`build_site_via_net` does both and builds the site, and
:func:`load_net_site` / :func:`load_site_via_net` keep a built site in the site cache.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from common import errors, messages, sitemap
from common.errors import ConfigError
from common.messages import APPROACHES, MANEUVERS
from common.sitemap import (
    ARM_DIRS,
    GAP_FILL_COVER,
    ZONE_BOX,
    ZONE_ENTRY,
    ZONE_EXIT,
    ZONE_SOLID,
    BoxAnchors,
    Route,
    Site,
    SiteParams,
    StaticFactor,
    _layout_id,
    exit_arm,
    greedy_cover,
    legal_lanes,
    stack_arm_grids,
)

NETCONVERT_TIMEOUT_S = 60.0
DIR_MANEUVER = {"l": "left", "L": "left", "s": "straight", "r": "right", "R": "right"}
_EPS = 1e-6


# --------------------------------------------------------------------------- the net, as arrays
@dataclass(frozen=True)
class NetLane:
    id: str
    width: float
    shape: np.ndarray  # (K, 2) [m], in the direction of travel


@dataclass(frozen=True)
class NetArm:
    """One arm of the junction: its lanes from the centre line outwards (lane 0 first)."""

    name: str
    inbound: tuple[NetLane, ...]
    outbound: tuple[NetLane, ...]


@dataclass(frozen=True)
class NetConnection:
    approach: str
    lane: int  # inbound lane (0 = next to the centre line)
    exit_arm: str
    exit_lane: int
    maneuver: str
    shape: np.ndarray  # (K, 2) through the junction, the internal lanes end to end
    t0: np.ndarray  # (2,) direction of the inbound lane at its end
    t1: np.ndarray  # (2,) direction of the exit lane at its start


@dataclass(frozen=True)
class RoadNet:
    junction_id: str
    junction_shape: np.ndarray  # (K, 2) polygon
    arms: dict[str, NetArm]
    connections: tuple[NetConnection, ...]
    crossings: tuple[tuple[np.ndarray, float], ...] = ()  # (centre line (2+, 2), width)
    walking_areas: tuple[np.ndarray, ...] = ()  # polygons
    centre: tuple[float, float] = (0.0, 0.0)  # the junction's centre in the net's own coordinates


@dataclass
class NetSite(Site):
    """A :class:`Site` built from a net; ``drivable`` follows its lanes and junction shape."""

    junction_shape: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    walking_areas: list[np.ndarray] = field(default_factory=list)
    lane_quads: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 2)))  # carriageway pieces
    net_source: str = ""
    net_centre: tuple[float, float] = (0.0, 0.0)  # the site's origin in the net's coordinates (site = net - this)

    def drivable(self, x: float, y: float) -> bool:
        return bool(self.drivable_points(np.array([[x, y]]))[0])

    def drivable_points(self, pts: np.ndarray) -> np.ndarray:
        """(N,) bool: on a lane of an arm, or in the junction outside its walking areas."""
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        out = _in_quads(self.lane_quads, pts)
        if len(self.junction_shape) >= 3:
            lo, hi = self.junction_shape.min(axis=0) - 1e-6, self.junction_shape.max(axis=0) + 1e-6
            rest = ~out & (pts >= lo).all(axis=1) & (pts <= hi).all(axis=1)  # only those near the junction
            if rest.any():
                out[rest] = _area_mask(self.junction_shape, self.walking_areas, pts[rest])
        return out


# --------------------------------------------------------------------------- geometry helpers
def _cum(poly: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])


def _at(poly: np.ndarray, s) -> np.ndarray:
    """Points at arc lengths ``s`` along a polyline (clamped to its ends)."""
    c = _cum(poly)
    s = np.asarray(s, dtype=np.float64)
    return np.stack([np.interp(s, c, poly[:, 0]), np.interp(s, c, poly[:, 1])], axis=-1)


def _tangent_at(poly: np.ndarray, s) -> np.ndarray:
    c = _cum(poly)
    seg = np.diff(poly, axis=0)
    seg = seg / np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-12)
    i = np.clip(np.searchsorted(c, np.asarray(s, dtype=np.float64), side="right") - 1, 0, len(seg) - 1)
    return seg[i]


def _offset(poly: np.ndarray, right: float, t0=None, t1=None) -> np.ndarray:
    """A polyline moved ``right`` metres to the right of its direction (vertex normals, mitred);
    ``t0``/``t1``: the directions at its ends (else those of its end segments)."""
    seg = np.diff(poly, axis=0)
    seg = seg / np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-12)
    nrm = np.stack([seg[:, 1], -seg[:, 0]], axis=1)  # right normals of the segments
    vn = np.concatenate([nrm[:1], nrm[:-1] + nrm[1:], nrm[-1:]])
    vn = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    cosh = np.concatenate([[1.0], (nrm[:-1] * vn[1:-1]).sum(axis=1), [1.0]]) if len(seg) > 1 else np.ones(2)
    for i, t in ((0, t0), (-1, t1)):
        if t is not None:
            vn[i] = np.array([t[1], -t[0]]) / max(float(np.linalg.norm(t)), 1e-12)
    return poly + vn * (right / np.maximum(cosh, 0.2))[:, None]


def _in_polygon(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Even-odd test, a point within 1e-6 m of the outline counting as inside."""
    if len(poly) < 3:
        return np.zeros(len(pts), dtype=bool)
    a, b = poly, np.roll(poly, -1, axis=0)
    x, y = pts[:, :1], pts[:, 1:]
    cond = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    inside = (cond & (x < xc)).sum(axis=1) % 2 == 1
    d = b - a
    rel = pts[:, None, :] - a[None]
    t = np.clip((rel * d).sum(axis=2) / np.maximum((d * d).sum(axis=1), 1e-12), 0.0, 1.0)
    near = np.linalg.norm(rel - t[..., None] * d, axis=2).min(axis=1) <= _EPS
    return inside | near


def _area_mask(shape: np.ndarray, walking: list[np.ndarray], pts: np.ndarray) -> np.ndarray:
    """Points in the junction's shape and in none of its walking areas (their outline counts as road)."""
    m = _in_polygon(shape, pts)
    for w in walking:
        if m.any():
            m &= ~_strictly_in(w, pts)
    return m


def _strictly_in(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    if len(poly) < 3:
        return np.zeros(len(pts), dtype=bool)
    inner = _in_polygon(poly, pts)
    a, b = poly, np.roll(poly, -1, axis=0)
    d = b - a
    rel = pts[:, None, :] - a[None]
    t = np.clip((rel * d).sum(axis=2) / np.maximum((d * d).sum(axis=1), 1e-12), 0.0, 1.0)
    return inner & (np.linalg.norm(rel - t[..., None] * d, axis=2).min(axis=1) > 1e-3)


def _in_quads(quads: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points inside any convex quad (Q, 4, 2), edges included."""
    out = np.zeros(len(pts), dtype=bool)
    for q in quads:
        e = np.roll(q, -1, axis=0) - q
        rel = pts[:, None, :] - q[None]
        cross = e[None, :, 0] * rel[:, :, 1] - e[None, :, 1] * rel[:, :, 0]
        out |= (cross >= -_EPS).all(axis=1) | (cross <= _EPS).all(axis=1)
    return out


def _lane_quads(lane: NetLane) -> list[np.ndarray]:
    left, right = _offset(lane.shape, -lane.width / 2), _offset(lane.shape, lane.width / 2)
    return [np.array([right[i], right[i + 1], left[i + 1], left[i]]) for i in range(len(lane.shape) - 1)]


# --------------------------------------------------------------------------- reading a net
def read_net(path: str | Path) -> RoadNet:
    """The central junction of a ``.net.xml`` and its four arms (ConfigError naming what is wrong)."""
    import sumolib  # the net reader: only needed here

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"net {str(path)!r} does not exist", field="site.net", reason="missing_field")
    try:
        net = sumolib.net.readNet(str(path), withInternal=True, withPedestrianConnections=True)
    except Exception as exc:  # the sax parser's and sumolib's errors: not a net
        msg = " ".join(str(exc).split()) or type(exc).__name__
        if isinstance(exc, KeyError):  # sumolib reads attributes by name
            msg = f"an element lacks the attribute {msg}"
        raise ConfigError(f"net {path.name}: not a readable SUMO net: {msg}", field="site.net",
                          reason="wrong_type") from exc
    return _from_sumolib(net, path.name)


def _vehicle_lanes(edge) -> list:
    lanes = [ln for ln in edge.getLanes() if ln.allows("passenger")]
    return sorted(lanes, key=lambda ln: -ln.getIndex())  # leftmost (next to the centre line) first


def _from_sumolib(net, name: str) -> RoadNet:
    nodes = [n for n in net.getNodes() if n.getType() != "internal"]
    road_in = {n.getID(): [e for e in n.getIncoming() if e.getFunction() == "" and _vehicle_lanes(e)] for n in nodes}
    if not nodes or not any(road_in.values()):
        raise ConfigError(f"net {name}: has no junction with roads into it", field="site.net")
    centre_node = max(nodes, key=lambda n: (len(road_in[n.getID()]), -nodes.index(n)))
    cx, cy = centre_node.getCoord()[:2]
    c = np.array([cx, cy])

    def shape(obj) -> np.ndarray:
        return np.asarray([p[:2] for p in obj.getShape()], dtype=np.float64) - c

    def arm_of(vec: np.ndarray) -> str:
        ang = math.degrees(math.atan2(vec[1], vec[0]))
        for arm, (ux, uy) in ARM_DIRS.items():
            a = math.degrees(math.atan2(uy, ux))
            if abs((ang - a + 180.0) % 360.0 - 180.0) < 45.0:
                return arm
        return "N" if vec[1] > 0 else "S"

    ins, outs = {}, {}
    for e in road_in[centre_node.getID()]:
        sh = shape(_vehicle_lanes(e)[0])
        arm = arm_of(sh[-2] - sh[-1])  # outwards from the junction
        if arm in ins:
            raise ConfigError(f"net {name}: junction {centre_node.getID()!r} has two roads in from the {arm} "
                              f"({ins[arm].getID()}, {e.getID()}); the site needs one per arm N, E, S, W",
                              field="site.net")
        ins[arm] = e
    for e in centre_node.getOutgoing():
        if e.getFunction() != "" or not _vehicle_lanes(e):
            continue
        sh = shape(_vehicle_lanes(e)[0])
        arm = arm_of(sh[1] - sh[0])
        if arm in outs:
            raise ConfigError(f"net {name}: junction {centre_node.getID()!r} has two roads out to the {arm} "
                              f"({outs[arm].getID()}, {e.getID()})", field="site.net")
        outs[arm] = e
    missing = [a for a in APPROACHES if a not in ins or a not in outs]
    if missing:
        raise ConfigError(f"net {name}: junction {centre_node.getID()!r} lacks a road in and out on arm(s) "
                          f"{', '.join(missing)}; the site needs four arms N, E, S, W", field="site.net")
    arms = {}
    for a in APPROACHES:
        mk = [tuple(NetLane(ln.getID(), float(ln.getWidth()), shape(ln)) for ln in _vehicle_lanes(e))
              for e in (ins[a], outs[a])]
        arms[a] = NetArm(a, mk[0], mk[1])
    lane_pos = {}
    for a in APPROACHES:
        for i, ln in enumerate(arms[a].inbound):
            lane_pos[ln.id] = (a, i)
        for i, ln in enumerate(arms[a].outbound):
            lane_pos[ln.id] = (a, i)
    conns = []
    for a in APPROACHES:
        for i, ln in enumerate(_vehicle_lanes(ins[a])):
            for k in ln.getOutgoing():
                man = DIR_MANEUVER.get(k.getDirection())
                to = k.getToLane().getID()
                if man is None or to not in lane_pos or lane_pos[to][0] == a:
                    continue
                pts, via, seen = [shape(ln)[-1]], k.getViaLaneID(), set()
                while via and via not in seen:  # internal lanes end to end
                    seen.add(via)
                    vl = net.getLane(via)
                    pts.extend(shape(vl))
                    nxt = vl.getOutgoing()
                    via = nxt[0].getViaLaneID() if nxt else ""
                out_shape, in_shape = shape(k.getToLane()), shape(ln)
                pts.append(out_shape[0])
                arr = np.asarray(pts)
                keep = np.concatenate([[True], np.linalg.norm(np.diff(arr, axis=0), axis=1) > 1e-6])
                conns.append(NetConnection(a, i, lane_pos[to][0], lane_pos[to][1], man, arr[keep],
                                           in_shape[-1] - in_shape[-2], out_shape[1] - out_shape[0]))
    crossings, walking = [], []
    for e in net.getEdges(withInternal=True):
        if not e.getID().startswith(f":{centre_node.getID()}_"):
            continue
        if e.getFunction() == "crossing":
            ln = e.getLanes()[0]
            crossings.append((shape(ln), float(ln.getWidth())))
        elif e.getFunction() == "walkingarea":
            walking.append(shape(e.getLanes()[0]))
    jshape = shape(centre_node) if centre_node.getShape() else np.zeros((0, 2))
    return RoadNet(centre_node.getID(), jshape, arms, tuple(conns), tuple(crossings), tuple(walking),
                   (float(cx), float(cy)))


# --------------------------------------------------------------------------- the site of a net
@dataclass
class _ArmGrid:
    ref_in: np.ndarray  # centre line, outwards, from the inbound side (K, 2)
    ref_out: np.ndarray  # centre line, outwards, from the outbound side
    rows_t: np.ndarray  # distance of each row from the stop line [m]
    lat: np.ndarray  # (cols,) lateral offset of the columns [m] (> 0: inbound side)
    in_cols: list[int]  # route columns (lane centres and lines of the inbound side) -> arm column
    out_cols: list[int]


def _side_columns(widths: list[float], k: int) -> tuple[np.ndarray, list[int]]:
    """Offsets from the centre line of one side's columns (excluding 0 and the curb), and which
    of them are lane centres and lane lines (the route columns, from the centre outwards)."""
    out, route = [], []
    b = 0.0
    for i, w in enumerate(widths):
        for j in range(1, 2 * k + 1):
            if i == len(widths) - 1 and j == 2 * k:
                break
            out.append(b + j * w / (2 * k))
            if j % k == 0:
                route.append(len(out) - 1)
        b += w
    return np.array(out), route


def _arm_grid(arm: NetArm, res: float, k: int, length: float) -> _ArmGrid:
    ref_in = _offset(arm.inbound[0].shape, -arm.inbound[0].width / 2)[::-1]  # left border, reversed: outwards
    ref_out = _offset(arm.outbound[0].shape, -arm.outbound[0].width / 2)
    rows = int(math.floor((length - res / 2) / res)) + 1
    t = res / 2 + res * np.arange(rows)
    lat_in, rin = _side_columns([ln.width for ln in arm.inbound], k)
    lat_out, rout = _side_columns([ln.width for ln in arm.outbound], k)
    lat = np.concatenate([-lat_out[::-1], [0.0], lat_in])
    n_out = len(lat_out)
    return _ArmGrid(ref_in, ref_out, t, lat, [n_out + 1 + c for c in rin], [n_out - 1 - c for c in rout])


def _grid_points(g: _ArmGrid, t: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(len(t), len(cols), 2) positions of arm columns at distances t from the stop line: on
    the centre line moved sideways as a lane is (mitred at its bends), at the same fraction of
    the same segment as the centre line's point, so a column lies on its lane line or centre."""
    out = np.empty((len(t), len(cols), 2))
    for side, ref in ((1, g.ref_in), (-1, g.ref_out)):
        c = _cum(ref)
        i = np.clip(np.searchsorted(c, t, side="right") - 1, 0, len(ref) - 2)
        f = np.clip((t - c[i]) / np.maximum(c[i + 1] - c[i], 1e-12), 0.0, 1.0)[:, None]
        for j, col in enumerate(cols):
            lat = g.lat[col]
            if (lat >= 0) == (side == 1):
                off = _offset(ref, -lat)  # the inbound side is left of the outward direction
                out[:, j] = off[i] + f * (off[i + 1] - off[i])
    return out


def net_params(net: RoadNet, base: SiteParams) -> SiteParams:
    """The site parameters that describe a net's junction (lanes, width, arm length and box size
    from the net; id, origin, resolution and the rules from ``base``)."""
    ns = {len(a.inbound) for a in net.arms.values()} | {len(a.outbound) for a in net.arms.values()}
    if len(ns) != 1:
        counts = ", ".join(f"{a.name} {len(a.inbound)} in/{len(a.outbound)} out" for a in net.arms.values())
        raise ConfigError(f"net: every arm needs the same number of lanes in and out (has {counts})",
                          field="site.net")
    n = ns.pop()
    widths = [ln.width for a in net.arms.values() for ln in a.inbound + a.outbound]
    w = float(np.mean(widths))
    lengths = [min(_cum(a.inbound[0].shape)[-1], _cum(a.outbound[0].shape)[-1]) for a in net.arms.values()]
    box = float(np.mean([np.linalg.norm(a.inbound[0].shape[-1]) for a in net.arms.values()]))
    box = math.sqrt(max(box ** 2 - (w / 2) ** 2, 0.0))  # the stop line's distance from the centre
    cw = float(np.mean([c[1] for c in net.crossings])) if net.crossings else 0.0
    try:
        return dataclasses.replace(base, lanes_per_approach=n, lane_width_m=round(w, 6),
                                   arm_length_m=round(float(min(lengths)), 6),
                                   setback_m=round(float(min(30.0, max(1.0, box - n * w))), 6), crosswalk_width_m=cw)
    except ConfigError as exc:
        raise ConfigError(f"net: {exc}", field="site.net", reason=exc.reason) from exc


def build_net_site(net: RoadNet, base: SiteParams, source: str = "") -> NetSite:
    """The site of a net (pure): anchors, route lattices and static factors as :func:`build_site` makes them."""
    p = net_params(net, base)
    res = p.resolution_m
    k_sub = max(1, math.ceil(max(ln.width for a in net.arms.values() for ln in a.inbound + a.outbound)
                             / (2 * res) - 1e-9))
    grids = {a: _arm_grid(net.arms[a], res, k_sub, p.arm_length_m) for a in APPROACHES}
    arm_xy, arm_index = stack_arm_grids({a: _grid_points(grids[a], grids[a].rows_t, np.arange(len(grids[a].lat)))
                                         for a in APPROACHES})
    box = BoxAnchors(arm_xy, res)
    box_anchor = box.id_at

    n = p.lanes_per_approach
    routes: dict[str, Route] = {}
    for a in APPROACHES:
        g = grids[a]
        widths = [ln.width for ln in net.arms[a].inbound]
        edges = np.concatenate([[0.0], np.cumsum(widths)])
        q = np.array([(edges[c // 2] + edges[c // 2 + 1]) / 2 if c % 2 == 0 else edges[c // 2 + 1]
                      for c in range(2 * n - 1)])
        col_lane = np.array([c // 2 if c % 2 == 0 else -1 for c in range(2 * n - 1)])
        for man in MANEUVERS:
            cons = [c for c in net.connections if c.approach == a and c.maneuver == man]
            if not cons:
                continue
            ex = max({c.exit_arm for c in cons}, key=lambda e: sum(c.exit_arm == e for c in cons))
            cons = [c for c in cons if c.exit_arm == ex]
            by_lane = {}
            for c in sorted(cons, key=lambda c: c.exit_lane):
                by_lane.setdefault(c.lane, c)
            lanes = tuple(sorted(by_lane))
            paths = []
            for col in range(2 * n - 1):
                lane = col_lane[col] if col_lane[col] >= 0 else col // 2
                if lane in by_lane:
                    src = by_lane[lane]
                else:
                    src = by_lane[min(lanes, key=lambda ln: abs(ln - lane))]
                qc = q[2 * src.lane]
                paths.append(src.shape if abs(q[col] - qc) < 1e-9 else _offset(src.shape, q[col] - qc, src.t0, src.t1))
            lens = np.array([_cum(pp)[-1] for pp in paths])
            m = max(1, int(math.ceil(lens.max() / res)))
            lb = float(lens[2 * lanes[0]])
            t_rows = g.rows_t
            gex = grids[ex]
            t_max = float(t_rows[-1])
            s_list, zone, xy, nodes = [], [], [], []
            for r in range(len(t_rows) - 1, -1, -1):
                s_list.append(t_max - t_rows[r])
                zone.append(ZONE_SOLID if t_rows[r] <= p.solid_before_stop_m else ZONE_ENTRY)
                nodes.append(arm_index[a][r, g.in_cols])
                xy.append(arm_xy[nodes[-1]])
            for j in range(m):
                frac = (j + 0.5) / m
                pts = np.array([_at(pp, frac * ln) for pp, ln in zip(paths, lens, strict=True)])
                s_list.append(t_max + frac * lb)
                zone.append(ZONE_BOX)
                xy.append(pts)
                nodes.append(np.array([box_anchor(pt) for pt in pts]))
            for r in range(len(gex.rows_t)):
                s_list.append(t_max + lb + gex.rows_t[r])
                zone.append(ZONE_EXIT)
                nodes.append(arm_index[ex][r, gex.out_cols])
                xy.append(arm_xy[nodes[-1]])
            zone_a = np.array(zone)
            legal_cols = np.isin(col_lane, lanes)
            preset = np.ones((len(zone), len(q)), dtype=bool)
            preset[(zone_a == ZONE_SOLID) | (zone_a == ZONE_BOX)] = legal_cols
            if p.lane_divider == "solid":
                preset[zone_a == ZONE_ENTRY] = legal_cols
            rid = f"{a}-{man}"
            routes[rid] = Route(route_id=rid, approach=a, maneuver=man, exit_arm=ex, s=np.array(s_list),
                                zone=zone_a, q=q, xy=np.array(xy), nodes=np.array(nodes, dtype=np.int64),
                                preset=preset, legal_lanes=lanes, col_lane=col_lane)

    walking = list(net.walking_areas)
    shape = net.junction_shape
    if len(shape) >= 3:
        lo, hi = shape.min(axis=0), shape.max(axis=0)
        fx, fy = np.arange(lo[0] + res / 2, hi[0], res), np.arange(lo[1] + res / 2, hi[1], res)
        cand = np.stack(np.meshgrid(fx, fy, indexing="ij"), axis=-1).reshape(-1, 2)
        cand = cand[_area_mask(shape, walking, cand)]
        for pt in cand:
            box.fill(pt)
        if p.box_gap_fill:
            box.points += _gap_fill(shape, walking, res, box.all())
    quads = [qd for arm in net.arms.values() for ln in arm.inbound + arm.outbound for qd in _lane_quads(ln)]
    site = NetSite(params=p, anchors=box.all(), routes=routes,
                   static=_static(net, grids, p), crosswalks=[_crosswalk(sh, w) for sh, w in net.crossings],
                   arm_ids=arm_index, arm_lat_m=grids["N"].lat, junction_shape=shape, walking_areas=walking,
                   lane_quads=np.asarray(quads).reshape(-1, 4, 2), net_source=source, net_centre=net.centre)
    site.layout_id = _layout_id(site)
    return site


def _gap_fill(shape: np.ndarray, walking: list[np.ndarray], res: float, anchors: np.ndarray) -> list[np.ndarray]:
    """As the parametric builder's gap fill, over the junction's shape less its walking areas."""
    lo, hi = shape.min(axis=0), shape.max(axis=0)
    gx, gy = np.arange(lo[0], hi[0] + 1e-9, res / 4), np.arange(lo[1], hi[1] + 1e-9, res / 4)
    cand = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
    cand = cand[_area_mask(shape, walking, cand)]
    if len(cand) == 0:
        return []
    return greedy_cover(cand, cKDTree(anchors).query(cand)[0] ** 2, GAP_FILL_COVER * res)


def _static(net: RoadNet, grids: dict[str, _ArmGrid], p: SiteParams) -> list[StaticFactor]:
    out: list[StaticFactor] = []

    def cut(poly: np.ndarray, s0: float, s1: float) -> np.ndarray | None:
        c = _cum(poly)
        s1 = min(s1, c[-1])
        if s1 - s0 <= 1e-6:
            return None
        inner = poly[(c > s0) & (c < s1)]
        return np.concatenate([_at(poly, [s0]), inner, _at(poly, [s1])])

    def add(kind: str, poly: np.ndarray | None) -> None:
        if poly is not None and len(poly) > 1:
            out.append(StaticFactor(kind, poly))

    for a in APPROACHES:
        arm, g = net.arms[a], grids[a]
        add("solid_line", g.ref_in)  # between the two directions
        lines_in = np.cumsum([ln.width for ln in arm.inbound])
        lines_out = np.cumsum([ln.width for ln in arm.outbound])
        for k in range(1, len(arm.inbound)):
            border = _offset(g.ref_in, -lines_in[k - 1])  # outwards: the inbound side is on its left
            add("solid_line", cut(border, 0.0, p.solid_before_stop_m))
            add(f"{p.lane_divider}_line", cut(border, p.solid_before_stop_m, math.inf))
        for k in range(1, len(arm.outbound)):
            add(f"{p.lane_divider}_line", _offset(g.ref_out, lines_out[k - 1]))
        add("curb", _offset(g.ref_in, -lines_in[-1]))
        add("curb", _offset(g.ref_out, lines_out[-1]))
    out += [StaticFactor("curb", c) for c in _junction_curbs(net, grids)]
    return out


def _junction_curbs(net: RoadNet, grids: dict[str, _ArmGrid]) -> list[np.ndarray]:
    """The junction's outline less the stretches across the arms' carriageways: its curbs."""
    shape = net.junction_shape
    if len(shape) < 3:
        return []
    ends = []  # the stop lines and exit lines, each a segment across an arm's lanes
    for a, g in grids.items():
        arm = net.arms[a]
        wi, wo = sum(ln.width for ln in arm.inbound), sum(ln.width for ln in arm.outbound)
        p0, u0 = g.ref_in[0], _tangent_at(g.ref_in, [0.0])[0]
        q0, v0 = g.ref_out[0], _tangent_at(g.ref_out, [0.0])[0]
        ends.append((p0, p0 + wi * np.array([-u0[1], u0[0]])))
        ends.append((q0, q0 + wo * np.array([v0[1], -v0[0]])))
    closed = np.concatenate([shape, shape[:1]])
    keep = []
    for i in range(len(shape)):
        mid = (closed[i] + closed[i + 1]) / 2
        d = min(_seg_dist(mid, e0, e1) for e0, e1 in ends)
        keep.append(d > 0.05)
    if all(keep):
        return [closed]
    start = keep.index(False)
    runs, cur = [], []
    for j in range(1, len(shape) + 1):
        i = (start + j) % len(shape)
        if keep[i]:
            cur = cur or [closed[i]]
            cur.append(closed[i + 1])
        elif cur:
            runs.append(np.array(cur))
            cur = []
    if cur:
        runs.append(np.array(cur))
    return runs


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    d = b - a
    t = float(np.clip(np.dot(p - a, d) / max(np.dot(d, d), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * d)))


def _crosswalk(shape: np.ndarray, width: float) -> np.ndarray:
    a, b = shape[0], shape[-1]
    u = (b - a) / max(float(np.linalg.norm(b - a)), 1e-12)
    h = np.array([-u[1], u[0]]) * width / 2
    return np.array([a - h, b - h, b + h, a + h])


# --------------------------------------------------------------------------- the parametric junction as a net
def write_plain_xml(p: SiteParams, directory: str | Path, *, turn_shapes: bool = True,
                    sidewalk_m: float = 2.0) -> tuple[Path, Path, Path]:
    """Plain XML (``.nod.xml``, ``.edg.xml``, ``.con.xml``) of the parametric four-way junction:
    one priority node whose shape is the box (corners cut by the curb arcs), four arms of
    ``lanes_per_approach`` lanes each way plus a sidewalk, the connections of the rule
    (left from lane 0, right from the outermost lane, straight as :func:`legal_lanes`),
    each lane to the exit lane at the same offset from the centre line, and a crossing
    over every arm. With ``turn_shapes`` the connections carry the parametric turn paths
    (so the net's junction is the parametric one); without, netconvert draws its own."""
    d = Path(directory)
    n, w, B = p.lanes_per_approach, p.lane_width_m, p.box_half_m
    far = B + p.arm_length_m
    outline = []
    for approach in ("N", "W", "S", "E"):  # the box anticlockwise, corner by corner: the curb arcs
        ex = exit_arm(approach, "right")
        corner = np.array(ARM_DIRS[approach]) * B + np.array(ARM_DIRS[ex]) * B
        a = sitemap.arm_point(approach, B, n * w) - corner
        th = math.atan2(a[1], a[0]) - np.linspace(0.0, math.pi / 2, 9)
        outline.extend(corner + p.setback_m * np.stack([np.cos(th), np.sin(th)], axis=1))

    def pts(arr) -> str:
        return " ".join(f"{x:.4f},{y:.4f}" for x, y in np.asarray(arr).reshape(-1, 2))

    nod = ['<nodes>', f'    <node id="C" x="0" y="0" type="priority" shape="{pts(outline)}"/>']
    for arm, (ux, uy) in ARM_DIRS.items():
        nod.append(f'    <node id="{arm}" x="{ux * far:.4f}" y="{uy * far:.4f}" type="dead_end"/>')
    nod.append('</nodes>')
    edg = ['<edges>']
    for arm in APPROACHES:
        for eid, fr, to in ((f"{arm}_in", arm, "C"), (f"{arm}_out", "C", arm)):
            edg.append(f'    <edge id="{eid}" from="{fr}" to="{to}" numLanes="{n}" width="{w:.4f}" speed="13.89" '
                       f'priority="1" sidewalkWidth="{sidewalk_m:.4f}"/>')
    edg.append('</edges>')
    side = 1 if sidewalk_m > 0 else 0
    con = ['<connections>']
    for approach in APPROACHES:
        for man in MANEUVERS:
            ex = exit_arm(approach, man)
            for lane in legal_lanes(man, n):
                idx = side + n - 1 - lane  # SUMO counts lanes from the right
                shape = ""
                if turn_shapes:
                    shape = f' shape="{pts(_turn_path(p, approach, man, (lane + 0.5) * w))}"'
                con.append(f'    <connection from="{approach}_in" to="{ex}_out" fromLane="{idx}" toLane="{idx}"'
                           f'{shape}/>')
    if p.crosswalk_width_m > 0:
        for arm in APPROACHES:
            con.append(f'    <crossing node="C" edges="{arm}_in {arm}_out" width="{p.crosswalk_width_m:.4f}"/>')
    con.append('</connections>')
    files = (d / "site.nod.xml", d / "site.edg.xml", d / "site.con.xml")
    for f, lines in zip(files, (nod, edg, con), strict=True):
        f.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return files


def _turn_path(p: SiteParams, approach: str, maneuver: str, q: float, m: int = 32) -> np.ndarray:
    """(m+1, 2) points of the parametric path through the box of the lane at offset q
    (as :func:`common.sitemap._box_point`: a line, or an arc around the box corner)."""
    B, ex = p.box_half_m, exit_arm(approach, maneuver)
    frac = np.linspace(0.0, 1.0, m + 1)
    start, end = sitemap.arm_point(approach, B, q), sitemap.arm_point(ex, B, -q)
    if maneuver == "straight":
        return start + frac[:, None] * (end - start)
    corner = np.array(ARM_DIRS[approach]) * B + np.array(ARM_DIRS[ex]) * B
    v0 = start - corner
    th = math.atan2(v0[1], v0[0]) + (1.0 if maneuver == "left" else -1.0) * frac * math.pi / 2
    return corner + float(np.linalg.norm(v0)) * np.stack([np.cos(th), np.sin(th)], axis=1)


def sumo_tool(name: str) -> str | None:
    """A SUMO program (``netconvert``, ``sumo``): the installed ``eclipse-sumo`` package's,
    else ``$SUMO_HOME/bin``'s, else PATH's; None if none has it."""
    try:
        import sumo  # eclipse-sumo: the binaries under its SUMO_HOME

        cand = Path(sumo.SUMO_HOME) / "bin" / name
        if cand.is_file():
            return str(cand)
    except ImportError:
        pass
    home = os.environ.get("SUMO_HOME")
    if home and (Path(home) / "bin" / name).is_file():
        return str(Path(home) / "bin" / name)
    return shutil.which(name)


def netconvert_binary() -> str:
    """The netconvert of the installed ``eclipse-sumo`` package (else ``$SUMO_HOME/bin`` or PATH)."""
    found = sumo_tool("netconvert")
    if found:
        return found
    raise ConfigError("netconvert not found: install eclipse-sumo (pip install 'eclipse-sumo>=1.28')",
                      field="site.net", reason="missing_field")


def run_netconvert(nod: Path, edg: Path, con: Path, out: Path, *, binary: str | None = None,
                   timeout_s: float = NETCONVERT_TIMEOUT_S) -> Path:
    """netconvert on plain XML; ConfigError with its first error line when it fails. The process
    is waited for (killed on a timeout or an interrupt), never left behind."""
    exe = binary or netconvert_binary()
    cmd = [exe, "--node-files", str(nod), "--edge-files", str(edg), "--connection-files", str(con),
           "--output-file", str(out), "--offset.disable-normalization", "true", "--no-turnarounds", "true",
           "--xml-validation", "never", "--no-warnings", "true"]
    env = dict(os.environ)
    env.setdefault("SUMO_HOME", str(Path(exe).resolve().parent.parent))
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env, stdin=subprocess.DEVNULL)
    except FileNotFoundError as exc:
        raise ConfigError(f"netconvert not found at {exe}", field="site.net", reason="missing_field") from exc
    except subprocess.TimeoutExpired as exc:
        raise ConfigError(f"netconvert took longer than {timeout_s:g} s", field="site.net") from exc
    if res.returncode != 0 or not out.is_file():
        lines = [ln.strip() for ln in (res.stderr + res.stdout).splitlines() if ln.strip()]
        first = next((ln for ln in lines if ln.lower().startswith("error")), lines[0] if lines else "no output")
        raise ConfigError(f"netconvert failed (exit {res.returncode}): {first}", field="site.net")
    return out


def build_site_via_net(p: SiteParams, *, turn_shapes: bool = True) -> NetSite:
    """The parametric junction written as plain XML, made a net by netconvert and built from it."""
    with tempfile.TemporaryDirectory(prefix="vrc-net-") as tmp:
        files = write_plain_xml(p, tmp, turn_shapes=turn_shapes)
        out = run_netconvert(*files, Path(tmp) / "site.net.xml")
        return build_net_site(read_net(out), p, source="parametric")


# --------------------------------------------------------------------------- cache
_SOURCES = (sitemap, messages, errors)


def _key(*parts: bytes) -> str:
    h = hashlib.sha256()
    h.update(f"net-1\n{sys.version}\n{np.__version__}\n".encode())
    for mod in _SOURCES:
        h.update(Path(mod.__file__).read_bytes())
    h.update(Path(__file__).read_bytes())
    for part in parts:
        h.update(hashlib.sha256(part).digest())
    return h.hexdigest()[:32]


def _cached(key: str, build) -> NetSite:
    from common import sitecache

    site, _ = sitecache.load_or_build(sitecache.cache_dir(), key, key, build, lambda s: isinstance(s, NetSite))
    return site


def load_net_site(path: str | Path, base: SiteParams) -> NetSite:
    """The site of a net file, from the site cache when it holds it (keyed on the file's bytes)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"net {str(path)!r} does not exist", field="site.net", reason="missing_field")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"net {str(path)!r}: cannot read: {exc.strerror}", field="site.net",
                          reason="missing_field") from exc
    return _cached(_key(data, repr(base).encode()), lambda: build_net_site(read_net(path), base, source=path.name))


def load_site_via_net(p: SiteParams, *, turn_shapes: bool = True) -> NetSite:
    """:func:`build_site_via_net`, kept in the site cache."""
    try:
        from importlib.metadata import version

        sumo_version = version("eclipse-sumo")  # netconvert's output may change with it
    except Exception:  # not installed as a package: netconvert from SUMO_HOME or PATH
        sumo_version = "?"
    return _cached(_key(repr(p).encode(), f"shapes={turn_shapes} sumo={sumo_version}".encode()),
                   lambda: build_site_via_net(p, turn_shapes=turn_shapes))


PLAIN_PARTS = ("nod", "edg", "con")  # a plain XML stem's files: <stem>.nod.xml, <stem>.edg.xml, <stem>.con.xml


def plain_net(stem: Path) -> Path:
    """The net netconvert makes of the plain XML ``<stem>.nod.xml``, ``.edg.xml``, ``.con.xml``:
    made at first use into the cache (``nets``, keyed on the files' bytes and the SUMO
    version), atomically, so agents that start at once share one; with the cache off, into a
    temporary folder of this process."""
    files = [Path(f"{stem}.{part}.xml") for part in PLAIN_PARTS]
    data = []
    for f in files:
        try:
            data.append(f.read_bytes())
        except OSError as exc:
            raise ConfigError(f"plain XML {f.name!r}: cannot read: {exc.strerror}", field="site.plain",
                              reason="missing_field") from exc
    try:
        from importlib.metadata import version

        sumo_version = version("eclipse-sumo")
    except Exception:  # netconvert from SUMO_HOME or PATH
        sumo_version = "?"
    key = _key(*data, f"plain sumo={sumo_version}".encode())
    from common import sitecache

    d = sitecache.user_cache_dir("nets")
    if d is None:
        d = Path(tempfile.mkdtemp(prefix="vrc-net-"))
        import atexit

        atexit.register(shutil.rmtree, d, True)
    out = d / f"{key}.net.xml"
    if out.is_file():
        return out
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / f".{key}.{os.getpid()}.net.xml"
    try:
        run_netconvert(*files, tmp)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def scenario_plain_net(stem: str, base_dir: Path | None, where: str) -> tuple[str, list[str]]:
    """A scenario's ``[site] plain = "STEM"`` (relative to the scenario file): the path of its
    net (:func:`plain_net`) and the names of the plain files (the scenario's data files)."""
    path = Path(stem) if base_dir is None or Path(stem).is_absolute() else Path(base_dir) / stem
    try:
        net = plain_net(path)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}", field=where, reason=exc.reason) from exc
    names = [] if Path(stem).is_absolute() else [f"{stem}.{part}.xml" for part in PLAIN_PARTS]
    return str(net), names


# the [site] keys that describe the parametric junction: a net gives them itself
GEOMETRY_KEYS = ("lanes_per_approach", "lane_width_m", "arm_length_m", "setback_m", "crosswalk_width_m")


def scenario_net_site(name: str, base_dir: Path | None, params: SiteParams, table: dict, where: str) -> NetSite:
    """A scenario's ``[site] net = "FILE.net.xml"`` (relative to the scenario file): its site,
    ``params`` giving the id, origin, resolution and rules. ConfigError names ``<where>.net``."""
    from common.config import fail

    given = [k for k in GEOMETRY_KEYS if k in table]
    if given:
        fail(f"{where}.{given[0]}", "absent when site.net is given (the net sets it)", table[given[0]])
    path = Path(name) if base_dir is None or Path(name).is_absolute() else Path(base_dir) / name
    try:
        return load_net_site(path, params)
    except ConfigError as exc:
        raise ConfigError(f"{where}.net: {exc}", field=f"{where}.net", reason=exc.reason) from exc
