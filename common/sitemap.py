"""The site map: a parametric signal-free four-way intersection, its anchor layout
and the rule-constrained route lattices RiskOcc plans on.

Frame: origin at the intersection centre, x east, y north [m]. Right-hand traffic.
Each arm (N, E, S, W) has ``n`` inbound and ``n`` outbound lanes of width ``w``.
The junction box is the square of half-size ``B = n*w + setback``; its corners are
cut by curb arcs of radius ``setback``.

Arm coordinates: distance ``d`` from the centre along the arm's outward unit vector
``u``, and ``lat`` along the inbound lanes' right normal, so inbound lane ``i`` has its
centre at ``lat = (i + 0.5) * w`` and outbound lane ``i`` at ``lat = -(i + 0.5) * w``.

Anchors (**ours**, docs/method.md "Anchors"):
* on the arms, a Frenet grid: rows every ``resolution`` in ``d`` (the first half a
  row past the box edge), columns every ``w / (2k)`` across the carriageway with the
  smallest k that keeps them at most ``resolution`` apart (k = 1, 1.75 m, for 3.5 m
  lanes at 1.9 m), so a column runs down every lane centre and every lane line;
* in the box, the lattice points of every route, merged into an existing anchor
  closer than half the resolution, then a Cartesian fill (a ``resolution`` grid) where
  the box is still uncovered (no anchor within 0.75 resolution); with
  ``box_gap_fill``, then anchors where a point of the box is still further than 0.75
  resolution from every anchor (near the corner curbs: without it the worst point of
  the built-in box is 2.3 m from an anchor, beyond the 2 m dynamic radius).

Anchor ids are stable: the same parameters give the same anchors in the same order
(the layout hash ``layout_id`` changes with any of them, not with the geo origin).
The arms come first, in the order N, E, S, W, each row by row from the box outwards
and column by column from ``lat = -n*w`` to ``+n*w`` (``Site.arm_ids[arm][row, col]``),
then the box anchors in the order the route lattices (N, E, S, W x left, straight,
right, row by row), the fill and the gap fill created them.

A route (approach, maneuver) is a lattice of rows (along its reference line) by
``2n-1`` columns (lateral position ``q`` from the road centre line, lane centres and
lane lines of the travel direction). Its *preset* mask applies the traffic rules:
any column in the dashed part of the approach; only the centres of the lanes from
which the maneuver is legal in the solid part before the stop line and inside the
box; any column on the exit arm.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

from common.config import Spec, check_fields, fail
from common.errors import ConfigError
from common.messages import (
    APPROACHES,
    MANEUVERS,
    RouteInfo,
    SiteMap,
    StaticInfo,
    pack_f32,
    pack_i32,
    pack_u8,
)

ARM_DIRS = {"N": (0.0, 1.0), "E": (1.0, 0.0), "S": (0.0, -1.0), "W": (-1.0, 0.0)}

DEFAULT_LANES = 2
DEFAULT_LANE_WIDTH_M = 3.5
DEFAULT_ARM_LENGTH_M = 60.0
DEFAULT_SETBACK_M = 6.0
DEFAULT_CROSSWALK_WIDTH_M = 4.0
DEFAULT_SOLID_BEFORE_STOP_M = 20.0
DEFAULT_RESOLUTION_M = 1.9

ZONE_ENTRY, ZONE_SOLID, ZONE_BOX, ZONE_EXIT = 0, 1, 2, 3
MAX_BUILD_COST = 200_000  # about 20 s of building on one core; larger sites are refused
GAP_FILL_COVER = 0.75  # box: anchors added until every point is within this many resolutions of one


_SITE_SPECS = {  # SiteParams' checks, in order (the build cost is checked after them)
    "lanes_per_approach": Spec("int", lo=1, hi=6),
    "lane_width_m": Spec("float", lo=2.0, hi=6.0, unit="m"),
    "arm_length_m": Spec("float", lo=0.0, hi=500.0, lo_open=True, unit="m"),
    "resolution_m": Spec("float", lo=0.3, hi=10.0, unit="m"),
    "setback_m": Spec("float", lo=1.0, hi=30.0, unit="m"),
    "crosswalk_width_m": Spec("float", lo=0.0, unit="m"),
    "solid_before_stop_m": Spec("float", lo=0.0, unit="m"),
    "lane_divider": Spec("str", choices=("dashed", "solid")),
    "box_gap_fill": Spec("bool"),
}


@dataclass(frozen=True)
class SiteParams:
    """Parameters of the intersection builder (validated on construction)."""

    site_id: str
    origin_lat_deg: float
    origin_lon_deg: float
    lanes_per_approach: int = DEFAULT_LANES
    lane_width_m: float = DEFAULT_LANE_WIDTH_M
    arm_length_m: float = DEFAULT_ARM_LENGTH_M
    setback_m: float = DEFAULT_SETBACK_M
    crosswalk_width_m: float = DEFAULT_CROSSWALK_WIDTH_M
    solid_before_stop_m: float = DEFAULT_SOLID_BEFORE_STOP_M
    lane_divider: str = "dashed"
    resolution_m: float = DEFAULT_RESOLUTION_M
    # ours: anchors where the box is still uncovered (see _gap_fill). Off by default for
    # now: it adds 23 anchors to the built-in site, whose count other tests still hard-code.
    box_gap_fill: bool = True

    def __post_init__(self):
        check_fields(self, "site", _SITE_SPECS)
        if self.arm_length_m < self.resolution_m / 2:  # the first row of an arm lies half a row past the stop line
            fail("site.arm_length_m", "at least half of anchor_resolution_m (one row of anchors on each arm)",
                 self.arm_length_m)
        cost = self.build_cost_estimate()
        if cost > MAX_BUILD_COST:  # longer arms or finer anchors build millions of anchors (minutes)
            fail("site", f"at most {MAX_BUILD_COST:,} anchors' worth of work to build (raise anchor_resolution_m "
                 f"or shorten arm_length_m)", got=f"about {cost:,.0f}")

    def build_cost_estimate(self) -> float:
        """Arm anchors plus the box's candidate points, the box weighted for its pairwise
        merging (a rough count that bounds how long :func:`build_site` takes)."""
        res = self.resolution_m
        arm = 4 * (self.arm_length_m / res) * (2 * self.lanes_per_approach * self.lane_width_m / res + 1)
        box = (2 * (self.lanes_per_approach * self.lane_width_m + self.setback_m) / res) ** 2
        return arm + 20 * box

    @property
    def box_half_m(self) -> float:
        return self.lanes_per_approach * self.lane_width_m + self.setback_m


@dataclass(frozen=True)
class StaticFactor:
    """A static risk factor: ``type`` (solid_line, dashed_line, curb, guardrail,
    roadblock, cone, debris, pothole) and its points (K, 2) [m]; K > 1 is a polyline."""

    type: str
    points: np.ndarray


@dataclass
class Route:
    """A route lattice. ``xy`` (R, C, 2) [m]; ``nodes`` (R, C) anchor ids; ``preset``
    (R, C) bool; ``zone`` (R,) one of ZONE_*; ``s`` (R,) arc length of the reference
    line [m]; ``q`` (C,) lateral position from the road centre line [m]."""

    route_id: str
    approach: str
    maneuver: str
    exit_arm: str
    s: np.ndarray
    zone: np.ndarray
    q: np.ndarray
    xy: np.ndarray
    nodes: np.ndarray
    preset: np.ndarray
    legal_lanes: tuple[int, ...]
    col_lane: np.ndarray  # (C,) lane index of a centre column, -1 on a lane line

    @property
    def rows(self) -> int:
        return self.xy.shape[0]

    @property
    def cols(self) -> int:
        return self.xy.shape[1]

    def lane_centre_col(self, lane: int) -> int:
        return 2 * lane

    def centreline(self, col: int) -> np.ndarray:
        """(R, 2) lattice points of one column: the lane's nominal route."""
        return self.xy[:, col, :]

    @property
    def dest_xy(self) -> np.ndarray:
        return self.xy[-1, self.lane_centre_col(self.legal_lanes[0])]


@dataclass
class Site:
    params: SiteParams
    anchors: np.ndarray  # (N, 2) [m]
    routes: dict[str, Route]
    static: list[StaticFactor]
    crosswalks: list[np.ndarray] = field(default_factory=list)  # polygons (4, 2)
    layout_id: str = ""
    arm_ids: dict[str, np.ndarray] = field(default_factory=dict)  # arm -> (rows, cols) anchor ids
    arm_lat_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (cols,) lateral offset of the arm columns

    @property
    def n_anchors(self) -> int:
        return len(self.anchors)

    def route(self, approach: str, maneuver: str) -> Route:
        key = f"{approach}-{maneuver}"
        if key not in self.routes:
            raise ConfigError(f"no route {key!r} at site {self.params.site_id}")
        return self.routes[key]

    def drivable(self, x: float, y: float) -> bool:
        """True on a carriageway (arm or box), false on a sidewalk."""
        p = self.params
        B, hw, L = p.box_half_m, p.lanes_per_approach * p.lane_width_m, p.box_half_m + p.arm_length_m
        ax, ay = abs(x), abs(y)
        if ax <= B and ay <= B:
            return math.hypot(B - ax, B - ay) >= p.setback_m or (ax <= hw or ay <= hw)
        return (ax <= hw and ay <= L) or (ay <= hw and ax <= L)

    def to_message(self, *, source: str = "", stamp_ns: int = 0) -> SiteMap:
        p = self.params
        return SiteMap(
            site=p.site_id,
            origin_lat_deg=p.origin_lat_deg,
            origin_lon_deg=p.origin_lon_deg,
            resolution_m=p.resolution_m,
            layout_id=self.layout_id,
            anchors=pack_f32(self.anchors),
            routes=[
                RouteInfo(route_id=r.route_id, rows=r.rows, cols=r.cols, nodes=pack_i32(r.nodes),
                          preset=pack_u8(r.preset))
                for r in self.routes.values()
            ],
            static=[StaticInfo(type=s.type, points=pack_f32(s.points)) for s in self.static],
            params={
                "lanes_per_approach": float(p.lanes_per_approach),
                "lane_width_m": p.lane_width_m,
                "arm_length_m": p.arm_length_m,
                "setback_m": p.setback_m,
                "solid_before_stop_m": p.solid_before_stop_m,
            },
            source=source,
            stamp_ns=stamp_ns,
        )


# --------------------------------------------------------------------------- builder
def _rot_cw(v):
    return np.array([v[1], -v[0]])


def _rot_ccw(v):
    return np.array([-v[1], v[0]])


def arm_point(arm: str, d, lat) -> np.ndarray:
    """Position of arm coordinates (d, lat) [m]; broadcasts over arrays."""
    u = np.array(ARM_DIRS[arm])
    r_in = _rot_cw(-u)
    d = np.asarray(d, dtype=np.float64)[..., None]
    lat = np.asarray(lat, dtype=np.float64)[..., None]
    return u * d + r_in * lat


def exit_arm(approach: str, maneuver: str) -> str:
    t = -np.array(ARM_DIRS[approach])  # travel direction into the box
    v = {"left": _rot_ccw(t), "right": _rot_cw(t), "straight": t}[maneuver]
    for name, u in ARM_DIRS.items():
        if np.allclose(u, v):
            return name
    raise AssertionError("unreachable")


def legal_lanes(maneuver: str, n: int) -> tuple[int, ...]:
    """Lanes of an approach from which a maneuver is legal (0 = next to the centre line)."""
    if maneuver == "left":
        return (0,)
    if maneuver == "right":
        return (n - 1,)
    return tuple(range(n)) if n <= 2 else tuple(range(1, n - 1))


def _arm_rows(p: SiteParams) -> np.ndarray:
    B, res = p.box_half_m, p.resolution_m
    k = int(math.floor((p.arm_length_m - res / 2) / res)) + 1
    return B + res / 2 + res * np.arange(k)


def _box_point(p: SiteParams, approach: str, maneuver: str, frac: float, q: np.ndarray) -> np.ndarray:
    """Lattice points inside the box at fraction ``frac`` of the crossing, for lateral q."""
    B = p.box_half_m
    ex = exit_arm(approach, maneuver)
    start = arm_point(approach, B, q)  # (C, 2)
    if maneuver == "straight":
        end = arm_point(ex, B, -q)
        return start + frac * (end - start)
    corner = np.array(ARM_DIRS[approach]) * B + np.array(ARM_DIRS[ex]) * B
    v0 = start - corner
    radius = np.linalg.norm(v0, axis=1)
    th0 = np.arctan2(v0[:, 1], v0[:, 0])
    sign = 1.0 if maneuver == "left" else -1.0
    th = th0 + sign * frac * math.pi / 2
    return corner + radius[:, None] * np.stack([np.cos(th), np.sin(th)], axis=1)


def _box_length(p: SiteParams, maneuver: str, q_ref: float) -> float:
    B = p.box_half_m
    if maneuver == "straight":
        return 2 * B
    radius = B + q_ref if maneuver == "left" else B - q_ref
    return math.pi / 2 * radius


def arm_columns(p: SiteParams) -> tuple[np.ndarray, int]:
    """Lateral offsets [m] of the arm anchor columns, and k: the columns are every
    ``w / (2k)``, k the smallest that keeps them at most ``resolution_m`` apart."""
    n, w = p.lanes_per_approach, p.lane_width_m
    k = max(1, math.ceil(w / (2 * p.resolution_m) - 1e-9))
    return (np.arange(-(2 * n * k - 1), 2 * n * k) * (w / (2 * k))).astype(np.float64), k




def stack_arm_grids(grids: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The arms' anchor grids (each ``(rows, cols, 2)``, in the dict's order) as one array of
    anchors, arm after arm, and each arm's grid of the ids those anchors got."""
    anchors: list[np.ndarray] = []
    arm_index: dict[str, np.ndarray] = {}
    for arm, pts in grids.items():
        base = sum(len(a) for a in anchors)
        arm_index[arm] = base + np.arange(pts.shape[0] * pts.shape[1]).reshape(pts.shape[:2])
        anchors.append(pts.reshape(-1, 2))
    return np.concatenate(anchors), arm_index


class BoxAnchors:
    """The anchors a site adds over its junction box, numbered after the arms' anchors ``arm_xy``:
    route lattices through the box share an anchor where they pass within half the resolution,
    and the Cartesian fill adds a point only where no anchor lies within 0.75 of it."""

    def __init__(self, arm_xy: np.ndarray, res: float):
        self.arm_xy, self.res = arm_xy, res
        self.points: list[np.ndarray] = []

    def id_at(self, pt: np.ndarray) -> int:
        """Id of the anchor at pt: an existing one closer than half the resolution, else a new box anchor."""
        if self.points:
            d = np.linalg.norm(np.asarray(self.points) - pt, axis=1)
            i = int(np.argmin(d))
            if d[i] < self.res / 2:
                return len(self.arm_xy) + i
        d = np.linalg.norm(self.arm_xy - pt, axis=1)
        i = int(np.argmin(d))
        if d[i] < self.res / 2:
            return i
        self.points.append(pt)
        return len(self.arm_xy) + len(self.points) - 1

    def fill(self, pt: np.ndarray) -> None:
        """Add pt as a box anchor unless an anchor lies within 0.75 of the resolution."""
        near = 0.75 * self.res
        if self.points and np.min(np.linalg.norm(np.asarray(self.points) - pt, axis=1)) < near:
            return
        if np.min(np.linalg.norm(self.arm_xy - pt, axis=1)) < near:
            return
        self.points.append(pt)

    def all(self) -> np.ndarray:
        """Every anchor: the arms' first, then the box's."""
        return np.concatenate([self.arm_xy, np.asarray(self.points).reshape(-1, 2)])


def build_site(p: SiteParams) -> Site:
    """Build anchors, route lattices and static factors from the parameters."""
    n, w, res, B = p.lanes_per_approach, p.lane_width_m, p.resolution_m, p.box_half_m
    d_rows = _arm_rows(p)
    d_max = float(d_rows[-1])
    lat_cols, k_sub = arm_columns(p)
    centre = 2 * n * k_sub - 1  # index of the arm column on the road centre line

    arm_xy, arm_index = stack_arm_grids({arm: arm_point(arm, d_rows[:, None], lat_cols[None, :])
                                         for arm in APPROACHES})  # each (K, cols, 2)
    box = BoxAnchors(arm_xy, res)
    box_anchor = box.id_at

    q = (np.arange(1, 2 * n) * (w / 2)).astype(np.float64)  # 2n-1 columns
    q_cols = centre + np.arange(1, 2 * n) * k_sub  # their arm columns (inbound side, lat = +q)
    col_lane = np.array([c // 2 if c % 2 == 0 else -1 for c in range(len(q))])
    routes: dict[str, Route] = {}
    for approach in APPROACHES:
        for maneuver in MANEUVERS:
            ex = exit_arm(approach, maneuver)
            lanes = legal_lanes(maneuver, n)
            legal_cols = np.isin(col_lane, lanes)
            q_ref = (lanes[0] + 0.5) * w
            lb = _box_length(p, maneuver, q_ref)
            # rows as many as the longest column's arc needs, so no column steps > res
            longest = max(_box_length(p, maneuver, float(qq)) for qq in q)
            m = max(1, int(math.ceil(longest / res)))
            s_list, zone, xy, nodes = [], [], [], []
            for k in range(len(d_rows) - 1, -1, -1):  # approach, far to near
                d = d_rows[k]
                s_list.append(d_max - d)
                zone.append(ZONE_SOLID if d - B <= p.solid_before_stop_m else ZONE_ENTRY)
                xy.append(arm_point(approach, np.full_like(q, d), q))
                nodes.append(arm_index[approach][k, q_cols])
            for j in range(m):
                frac = (j + 0.5) / m
                s_list.append(d_max - B + frac * lb)
                zone.append(ZONE_BOX)
                pts = _box_point(p, approach, maneuver, frac, q)
                xy.append(pts)
                nodes.append(np.array([box_anchor(pt) for pt in pts]))
            for k in range(len(d_rows)):
                d = d_rows[k]
                s_list.append(d_max - B + lb + (d - B))
                zone.append(ZONE_EXIT)
                xy.append(arm_point(ex, np.full_like(q, d), -q))
                nodes.append(arm_index[ex][k, 2 * centre - q_cols])  # lat = -q
            zone_a = np.array(zone)
            preset = np.ones((len(zone), len(q)), dtype=bool)
            restricted = (zone_a == ZONE_SOLID) | (zone_a == ZONE_BOX)
            preset[restricted] = legal_cols
            if p.lane_divider == "solid":
                preset[zone_a == ZONE_ENTRY] = legal_cols
            rid = f"{approach}-{maneuver}"
            routes[rid] = Route(
                route_id=rid, approach=approach, maneuver=maneuver, exit_arm=ex,
                s=np.array(s_list), zone=zone_a, q=q, xy=np.array(xy), nodes=np.array(nodes, dtype=np.int64),
                preset=preset, legal_lanes=lanes, col_lane=col_lane,
            )

    # Cartesian fill of what the route lattices leave uncovered in the box.
    fill = np.arange(-B + res / 2, B, res)
    for x in fill:
        for y in fill:
            if _in_box_drivable(p, x, y):
                box.fill(np.array([x, y]))
    if p.box_gap_fill:
        box.points += _gap_fill(p, box.all())
    all_anchors = box.all()
    site = Site(params=p, anchors=all_anchors, routes=routes, static=_static_factors(p), crosswalks=_crosswalks(p),
                arm_ids=arm_index, arm_lat_m=lat_cols)
    site.layout_id = _layout_id(site)
    return site


def _gap_fill(p: SiteParams, anchors: np.ndarray) -> list[np.ndarray]:
    """Anchors for what the box still leaves uncovered (near the corner curbs, where
    the Cartesian fill points fall off the carriageway): on a grid of resolution / 4
    over the drivable box, the point furthest from every anchor becomes an anchor
    while that distance exceeds ``GAP_FILL_COVER`` resolutions (a Cartesian grid
    covers 0.71). Each new anchor is then more than half the resolution from every
    other."""
    res, B = p.resolution_m, p.box_half_m
    g = np.arange(-B, B + 1e-9, res / 4)
    cand = np.array([(x, y) for x in g for y in g if _in_box_drivable(p, x, y)])
    if len(cand) == 0:
        return []
    step, ax, ay = max(1, (1 << 20) // len(anchors)), anchors[:, 0], anchors[:, 1]  # nearest anchor, numpy
    d2 = np.concatenate([np.sqrt(((c[:, :1] - ax) ** 2 + (c[:, 1:] - ay) ** 2).min(axis=1)) ** 2  # in blocks
                         for c in (cand[i:i + step] for i in range(0, len(cand), step))])
    return greedy_cover(cand, d2, GAP_FILL_COVER * res)


def greedy_cover(cand: np.ndarray, d2: np.ndarray, cover_m: float) -> list[np.ndarray]:
    """Farthest-point fill: of the candidate points ``cand``, whose squared distances to the
    nearest anchor are ``d2``, take the farthest one as a new anchor, again and again, until
    every candidate lies within ``cover_m`` of an anchor; the points taken, in order."""
    out = []
    target2 = cover_m ** 2
    while True:
        i = int(np.argmax(d2))
        if d2[i] <= target2:
            return out
        out.append(cand[i].copy())
        d2 = np.minimum(d2, ((cand - cand[i]) ** 2).sum(axis=1))


def _in_box_drivable(p: SiteParams, x: float, y: float) -> bool:
    B, hw = p.box_half_m, p.lanes_per_approach * p.lane_width_m
    ax, ay = abs(x), abs(y)
    if ax > B or ay > B:
        return False
    if ax <= hw or ay <= hw:
        return True
    return math.hypot(B - ax, B - ay) >= p.setback_m


def _static_factors(p: SiteParams) -> list[StaticFactor]:
    n, w, B = p.lanes_per_approach, p.lane_width_m, p.box_half_m
    far = B + p.arm_length_m
    out: list[StaticFactor] = []

    def line(kind, arm, lat, d0, d1):
        if d1 - d0 > 1e-6:
            out.append(StaticFactor(kind, arm_point(arm, np.array([d0, d1]), np.array([lat, lat]))))

    for arm in APPROACHES:
        line("solid_line", arm, 0.0, B, far)  # centre line between the directions
        for k in range(1, n):
            split = min(B + p.solid_before_stop_m, far)
            line("solid_line", arm, k * w, B, split)
            line(f"{p.lane_divider}_line", arm, k * w, split, far)
            line(f"{p.lane_divider}_line", arm, -k * w, B, far)
        line("curb", arm, n * w, B, far)
        line("curb", arm, -n * w, B, far)
    for approach in APPROACHES:  # corner curb arcs, one per corner
        ex = exit_arm(approach, "right")
        corner = np.array(ARM_DIRS[approach]) * B + np.array(ARM_DIRS[ex]) * B
        a = arm_point(approach, B, n * w) - corner
        th0 = math.atan2(a[1], a[0])
        th = th0 - np.linspace(0.0, math.pi / 2, 9)
        out.append(StaticFactor("curb", corner + p.setback_m * np.stack([np.cos(th), np.sin(th)], axis=1)))
    return out


def _crosswalks(p: SiteParams) -> list[np.ndarray]:
    n, w, B = p.lanes_per_approach, p.lane_width_m, p.box_half_m
    if p.crosswalk_width_m <= 0:
        return []
    d0, d1 = B - p.crosswalk_width_m - 0.5, B - 0.5
    out = []
    for arm in APPROACHES:
        out.append(arm_point(arm, np.array([d0, d1, d1, d0]), np.array([-n * w, -n * w, n * w, n * w])))
    return out


def _layout_id(site: Site) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(site.anchors, dtype="<f4").tobytes())
    for r in site.routes.values():
        h.update(r.route_id.encode())
        h.update(np.ascontiguousarray(r.nodes, dtype="<i4").tobytes())
        h.update(np.ascontiguousarray(r.preset, dtype=np.uint8).tobytes())
    return h.hexdigest()[:16]


# --------------------------------------------------------------------------- conflict zone
# two lane paths closer than this (centre to centre) share road: two 1.8 m cars and 0.35 m each side
CONFLICT_CLEARANCE_M = 2.5
CONFLICT_SAMPLE_M = 0.25  # the polyline is tested every this many metres


def lane_paths_in_box(site: Site, exclude_approach: str | None = None) -> list[np.ndarray]:
    """The paths of other traffic through the junction box: for every route (from
    every approach but ``exclude_approach``) and every lane it may legally be driven
    from, the lane-centre polyline (K, 2) [m] from the box edge it enters at to the
    box edge it leaves at."""
    p = site.params
    B = p.box_half_m
    out = []
    for r in site.routes.values():
        if r.approach == exclude_approach:
            continue
        box = r.zone == ZONE_BOX
        for lane in r.legal_lanes:
            c = r.lane_centre_col(lane)
            q = float(r.q[c])
            edges = arm_point(r.approach, B, q)[None], arm_point(r.exit_arm, B, -q)[None]
            out.append(np.concatenate([edges[0], r.xy[box, c], edges[1]]))
    return out


def conflict_interval(site: Site, path_xy, approach: str | None = None,
                      clearance_m: float = CONFLICT_CLEARANCE_M) -> tuple[float, float] | None:
    """The conflict zone of a path: the interval ``(s_enter, s_exit)`` of arc length
    [m] along the polyline ``path_xy`` (K, 2) in which, inside the junction box, it
    comes closer than ``clearance_m`` to the path of a lane of another approach
    (:func:`lane_paths_in_box`: crossing, merging and oncoming traffic), or None
    when it has no such stretch. ``approach`` is the path's own approach (its traffic
    follows it and does not count); None counts every route. Pure geometry on the site
    parameters; a vehicle whose front is before ``s_enter`` is outside the zone, one
    whose rear is past ``s_exit`` has cleared it."""
    xy = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    if len(xy) < 2:
        return None
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s_pts = np.concatenate([[0.0], np.cumsum(seg)])
    if s_pts[-1] <= 0.0:
        return None
    s = np.append(np.arange(0.0, s_pts[-1], CONFLICT_SAMPLE_M), s_pts[-1])
    pts = np.stack([np.interp(s, s_pts, xy[:, 0]), np.interp(s, s_pts, xy[:, 1])], axis=1)
    B = site.params.box_half_m
    inside = (np.abs(pts[:, 0]) <= B + 1e-9) & (np.abs(pts[:, 1]) <= B + 1e-9)
    if not inside.any():
        return None
    lanes = lane_paths_in_box(site, approach)
    if not lanes:  # no other traffic's lanes (an observed site has the ego's route alone)
        return None
    a = np.concatenate([ln[:-1] for ln in lanes])  # (M, 2) segment starts
    d = np.concatenate([np.diff(ln, axis=0) for ln in lanes])  # (M, 2)
    q = pts[inside]
    rel = q[:, None, :] - a[None, :, :]  # (S, M, 2)
    t = np.clip((rel * d).sum(axis=2) / np.maximum((d * d).sum(axis=1), 1e-12), 0.0, 1.0)
    gap = np.linalg.norm(rel - t[..., None] * d, axis=2).min(axis=1)
    hit = s[inside][gap < clearance_m]
    if len(hit) == 0:
        return None
    return float(hit.min()), float(hit.max())
