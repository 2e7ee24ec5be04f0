"""The RiskOcc risk model (docs/method.md, "Objects as probes" and
"The risk of one frame"; the paper's Algorithm 1).

Pure numpy, no I/O. One frame is one risk value in [0, 1] per anchor:

* every dynamic object becomes one or more points, each with a *probe*, the segment
  p0 -> p0 + horizon_s * v * (cos yaw, sin yaw) it covers in the next ``horizon_s``;
* an anchor within ``dyn_radius_m`` (inclusive) of a probe gets
  ``w_class * dyn_risk(ETA)`` with ``ETA = |anchor - p0| / (v + 0.01)`` [s];
* the static layer (lane lines, curbs, roadblocks, ...) is computed once per site by
  :func:`static_layer` and added; the sum is clipped at 1.0.

All positions are float64 metres in the site frame (x east, y north); yaw is radians
counter-clockwise from east; speeds m/s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from cloud_agent import kernels
from common.config import Spec, check, check_fields, check_keys, fail, from_table, is_number
from common.sitemap import StaticFactor

DEFAULT_CLASS_WEIGHTS = {"pedestrian": 1.0, "cyclist": 1.0, "truck": 0.9, "bus": 0.9, "car": 0.8, "unknown": 0.9}
# Each value is the combined w_type * c_type contribution of one static factor.
DEFAULT_STATIC_WEIGHTS = {
    "curb": 0.6, "guardrail": 0.6, "roadblock": 0.8, "cone": 0.8, "debris": 0.8,
    "solid_line": 0.3, "dashed_line": 0.1, "pothole": 0.2,
}
PROFILES = ("paper", "monotone")

DEFAULT_DYN_RADIUS_M = 2.0  # Algorithm 1: distance <= 2.0
DEFAULT_STATIC_RADIUS_M = 1.0  # Algorithm 1: distance < 1.0
DEFAULT_HORIZON_S = 3.0
DEFAULT_POINT_SPACING_M = 1.9
SPEED_EPS_MPS = 0.01  # the paper's "+ 0.01" in the ETA denominator
ETA_KNEE_S = 3.0  # beyond it the paper's polynomial is replaced by 0.5
STATIONARY_RISK = 0.5
MONOTONE_STATIONARY_MPS = 0.5  # monotone profile: slower than this counts as stationary


def _check_weights(name: str, given, defaults: Mapping[str, float]) -> dict[str, float]:
    """The defaults overridden by ``given``; every key known, every value in [0, 1]."""
    where = f"cloud.risk.{name}"
    check(where, _TABLE, given)
    check_keys(where, given, defaults)
    return {**defaults, **{key: float(check(f"{where}.{key}", _WEIGHT, w)) for key, w in given.items()}}


_TABLE = Spec("table")
_WEIGHT = Spec("float", lo=0.0, hi=1.0)
_RISK_SPECS = {  # RiskConfig's checks (common.config); the weight tables are checked by _check_weights
    "profile": Spec("str", choices=PROFILES),
    "dyn_radius_m": Spec("float", lo=0.0, unit="m"),
    "static_radius_m": Spec("float", lo=0.0, unit="m"),
    "horizon_s": Spec("float", lo=0.0, unit="s"),
    "point_spacing_m": Spec("float", lo=0.0, lo_open=True, unit="m"),
}


@dataclass(frozen=True)
class RiskConfig:
    """Parameters of the risk model (the ``[cloud.risk]`` table).

    ``class_weights`` / ``static_weights`` given here override the defaults entry by
    entry; the stored dicts are always complete copies.
    """

    profile: str = "paper"
    dyn_radius_m: float = DEFAULT_DYN_RADIUS_M
    static_radius_m: float = DEFAULT_STATIC_RADIUS_M
    horizon_s: float = DEFAULT_HORIZON_S
    point_spacing_m: float = DEFAULT_POINT_SPACING_M
    class_weights: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_CLASS_WEIGHTS))
    static_weights: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_STATIC_WEIGHTS))

    def __post_init__(self):
        check_fields(self, "cloud.risk", _RISK_SPECS)
        for name, defaults in (("class_weights", DEFAULT_CLASS_WEIGHTS), ("static_weights", DEFAULT_STATIC_WEIGHTS)):
            object.__setattr__(self, name, _check_weights(name, getattr(self, name), defaults))

    @classmethod
    def from_dict(cls, d: Mapping) -> RiskConfig:
        """Build from the keys of a ``[cloud.risk]`` TOML table; unknown keys are rejected."""
        return from_table(cls, d, "cloud.risk")


@dataclass(frozen=True)
class Hazard:
    """A fused object in the site frame: centre (x_m, y_m) [m], yaw_rad (CCW from
    east), speed_mps >= 0, footprint length_m x width_m [m], cls one of the class names."""

    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    length_m: float
    width_m: float
    cls: str = "unknown"

    def __post_init__(self):
        # plain finite floats in range and a known class pass at once (fusion makes hundreds a frame);
        # anything else goes through the checks, which name what is wrong (a programming error, not input)
        v = (self.x_m, self.y_m, self.yaw_rad, self.speed_mps, self.length_m, self.width_m)
        if not (type(self.cls) is str and self.cls in DEFAULT_CLASS_WEIGHTS
                and type(v[0]) is type(v[1]) is type(v[2]) is type(v[3]) is type(v[4]) is type(v[5]) is float
                and math.isfinite(v[0] + v[1] + v[2] + v[3] + v[4] + v[5]) and min(v[3:]) >= 0.0):
            check_fields(self, "Hazard", _HAZARD_SPECS, ValueError)


@dataclass(frozen=True, eq=False)
class HazardColumns(Sequence[Hazard]):
    """Many hazards as columns (what fusion hands the risk model at load): the fields of
    :class:`Hazard`, each (M,) float64, and ``cls`` a list; checked as each Hazard is. A
    sequence of Hazard too (an item is made when asked for)."""

    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    speed_mps: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    cls: list[str]

    def __post_init__(self):
        for f in _COLUMNS:
            object.__setattr__(self, f, np.asarray(getattr(self, f), dtype=np.float64))
        cols = [getattr(self, f) for f in _COLUMNS]
        if any(c.shape != (len(self.cls),) for c in cols):
            raise ValueError(f"HazardColumns: every column needs {len(self.cls)} values, one per class")
        if not (np.isfinite(np.concatenate(cols)).all() and min(c.min(initial=0.0) for c in cols[3:]) >= 0.0
                and set(self.cls) <= DEFAULT_CLASS_WEIGHTS.keys()):
            for k in range(len(self)):
                self[k]  # the first bad one raises, saying what is wrong, as a Hazard does

    def __len__(self) -> int:
        return len(self.cls)

    def __getitem__(self, k) -> Hazard:
        if isinstance(k, slice):
            return [self[i] for i in range(len(self))[k]]
        return Hazard(*(float(getattr(self, f)[k]) for f in _COLUMNS), self.cls[k])


_COLUMNS = ("x_m", "y_m", "yaw_rad", "speed_mps", "length_m", "width_m")


_HAZARD_SPECS = {  # Hazard's checks (common.config), raised as ValueError
    "cls": Spec("str", choices=tuple(DEFAULT_CLASS_WEIGHTS)),
    "x_m": Spec("float", unit="m"), "y_m": Spec("float", unit="m"), "yaw_rad": Spec("float", unit="rad"),
    "speed_mps": Spec("float", lo=0.0, unit="m/s"), "length_m": Spec("float", lo=0.0, unit="m"),
    "width_m": Spec("float", lo=0.0, unit="m"),
}


# --------------------------------------------------------------------------- dynamic
def _paper_poly(eta: np.ndarray) -> np.ndarray:
    """The paper's fitted Risk-ETA curve: 1.0 at ETA 0, ~0.20 at ETA 3 s."""
    return 0.0667 * eta * eta * eta - 0.3 * eta * eta + 0.0333 * eta + 1.0


def dyn_risk(eta, speed, profile: str = "paper") -> np.ndarray:
    """Risk of one dynamic point reaching an anchor, before the class weight.

    ``eta`` [s] and ``speed`` [m/s] broadcast together. ``paper``: the polynomial when
    ETA <= 3.0 s, else 0.5 (Eq. 2). ``monotone``: 0.5 when speed < 0.5 m/s, else the
    polynomial at min(ETA, 3) (no jump just past the end of a moving probe).
    """
    eta = np.asarray(eta, dtype=np.float64)
    speed = np.asarray(speed, dtype=np.float64)
    if profile == "paper":
        return np.where(eta <= ETA_KNEE_S, _paper_poly(np.minimum(eta, ETA_KNEE_S)), STATIONARY_RISK)
    if profile == "monotone":
        moving = _paper_poly(np.minimum(eta, ETA_KNEE_S))
        return np.where(speed < MONOTONE_STATIONARY_MPS, STATIONARY_RISK, moving)
    fail("cloud.risk.profile", _RISK_SPECS["profile"], profile)


def _points_along(length: float, spacing: float) -> np.ndarray:
    """Offsets [m] along a footprint of ``length``: the centres of ceil(length/spacing)
    equal pieces, so neighbours are <= spacing apart (one centre point if short)."""
    k = max(1, math.ceil(length / spacing - 1e-9))
    return (np.arange(k) + 0.5) * (length / k) - length / 2


def _expand(hazards: Sequence[Hazard], cfg: RiskConfig):
    """Probe points of all hazards, vectorised over hazards.

    Returns x, y, speed, cos(yaw), sin(yaw), weight, each (M,) float64, and the
    hazard index of every point (M,). The offsets
    and positions are computed with the same operations as :func:`_points_along`
    and the reference (centre + (a * forward + b * left)), so they are bit-identical.
    """
    if not len(hazards):
        z = np.zeros(0)
        return z, z, z, z, z, z, np.zeros(0, dtype=np.intp)
    weights = cfg.class_weights
    # math.cos and math.sin, as the reference; the columns as float64, each value as given
    if isinstance(hazards, HazardColumns):
        hx, hy, hv, hl, hw = hazards.x_m, hazards.y_m, hazards.speed_mps, hazards.length_m, hazards.width_m
        yaw = hazards.yaw_rad.tolist()
        fx, fy = np.array(list(map(math.cos, yaw))), np.array(list(map(math.sin, yaw)))
        hwt = np.array([weights[c] for c in hazards.cls], dtype=np.float64)
    else:
        hx, hy, hv, hl, hw, fx, fy, hwt = np.array(
            [(h.x_m, h.y_m, h.speed_mps, h.length_m, h.width_m, math.cos(h.yaw_rad), math.sin(h.yaw_rad),
              weights[h.cls]) for h in hazards], dtype=np.float64).T
    s = cfg.point_spacing_m
    if len(hx) <= _FEW_HAZARDS:  # each footprint's points from the shapes seen before: fewer numpy calls
        pa, pb, owner = [], [], []
        for k, key in enumerate(zip(hl.tolist(), hw.tolist())):
            shape = _SHAPES.get((*key, s))
            if shape is None:
                if len(_SHAPES) >= 1024:
                    _SHAPES.clear()
                shape = _SHAPES[(*key, s)] = _shape_points(hl[k:k + 1], hw[k:k + 1], s)
            pa += shape[0]
            pb += shape[1]
            owner += [k] * len(shape[0])
        a, b, owner = np.array(pa), np.array(pb), np.array(owner, dtype=np.intp)
    else:
        a, b, owner = _shape_points(hl, hw, s)
    ofx, ofy = fx[owner], fy[owner]
    x = hx[owner] + (a * ofx + b * -ofy)
    y = hy[owner] + (a * ofy + b * ofx)
    return x, y, hv[owner], ofx, ofy, hwt[owner], owner


def _hazard_columns(hazards: Sequence[Hazard], cfg: RiskConfig) -> tuple[np.ndarray, ...]:
    """What :func:`_expand` takes of every hazard, as columns: x, y, speed, length, width,
    cos and sin of the yaw (math's, as the reference), class weight."""
    weights = cfg.class_weights
    if isinstance(hazards, HazardColumns):
        yaw = hazards.yaw_rad.tolist()
        return (hazards.x_m, hazards.y_m, hazards.speed_mps, hazards.length_m, hazards.width_m,
                np.array(list(map(math.cos, yaw))), np.array(list(map(math.sin, yaw))),
                np.array([weights[c] for c in hazards.cls], dtype=np.float64))
    cols = np.array([(h.x_m, h.y_m, h.speed_mps, h.length_m, h.width_m, math.cos(h.yaw_rad), math.sin(h.yaw_rad),
                      weights[h.cls]) for h in hazards], dtype=np.float64).T
    return tuple(np.ascontiguousarray(c) for c in cols)


_FEW_HAZARDS = 64  # up to this many, _expand takes each footprint's points from _SHAPES
_SHAPES: dict[tuple[float, float, float], tuple[list[float], list[float]]] = {}  # (length, width, spacing) -> a, b


def _shape_points(hl: np.ndarray, hw: np.ndarray, s: float):
    """The offsets along (a) and across (b) of every probe point of footprints ``hl`` x
    ``hw`` at spacing ``s``, along-major, and the footprint of each (:func:`_expand`); of
    one footprint, a and b as lists."""
    ka = np.maximum(1, np.ceil(hl / s - 1e-9)).astype(np.intp)
    kw = np.maximum(1, np.ceil(hw / s - 1e-9)).astype(np.intp)
    n = ka * kw
    owner = np.repeat(np.arange(len(hl)), n)
    j = np.arange(len(owner)) - np.repeat(np.cumsum(n) - n, n)  # point number within its hazard
    ia, ib = j // kw[owner], j % kw[owner]  # along-major order, as object_points documents
    a = (ia + 0.5) * (hl[owner] / ka[owner]) - hl[owner] / 2
    b = (ib + 0.5) * (hw[owner] / kw[owner]) - hw[owner] / 2
    if len(hl) == 1:
        return a.tolist(), b.tolist()
    return a, b, owner


def object_points(hazards: Sequence[Hazard], cfg: RiskConfig | None = None):
    """Expand hazards into probe points.

    Returns ``xy`` (M, 2) float64 [m], ``speed`` (M,) [m/s], ``yaw`` (M,) [rad] and
    ``weight`` (M,) (the class weight). **[ours]** A footprint becomes a grid of points
    at the centres of equal pieces no longer than ``point_spacing_m``, along its
    heading and across it: a car (4.5 x 1.8 m) is a row of 3, a truck (10 x 2.5 m)
    two rows of 6, so the 2 m sensing radius reaches the same distance beyond a wide
    object's sides as beyond a narrow one's. Each point has the object's own speed
    and heading, so its own probe.
    """
    cfg = cfg or RiskConfig()
    x, y, v, _, _, w, owner = _expand(hazards, cfg)
    yaw = np.array([h.yaw_rad for h in hazards], dtype=np.float64)[owner] if len(hazards) else np.zeros(0)
    return np.stack([x, y], axis=1).reshape(-1, 2), v, yaw, w


DEFAULT_CELL_M = 4.0  # grid cell of the anchor index: twice the dynamic radius measured fastest


class AnchorIndex:
    """The anchors of a site, (N, 2) float64 [m], bucketed into square cells of
    ``cell_m``: built once per site (the paper's "anchor network construction"), then
    shared by every frame. ``xy`` is a private read-only copy, so the index can
    never go stale. Anchor ids are the row numbers of ``xy``."""

    __slots__ = ("xy", "cell_m", "origin", "nx", "ny", "order", "keys", "start", "count", "raw", "table", "ax", "ay")

    def __init__(self, anchors, cell_m: float = DEFAULT_CELL_M):
        xy = np.array(anchors, dtype=np.float64).reshape(-1, 2)
        if not np.isfinite(xy).all():
            raise ValueError("anchors must be finite")
        if not (is_number(cell_m) and cell_m > 0):
            raise ValueError(f"cell_m must be a number > 0, got {cell_m!r}")
        xy.setflags(write=False)
        self.xy, self.cell_m = xy, float(cell_m)
        self.ax, self.ay = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])  # gathered faster
        self.ax.setflags(write=False)
        self.ay.setflags(write=False)
        self.raw: bytes | None = None  # the values it was built from, as bytes (set by anchor_index)
        self.origin = xy.min(axis=0) if len(xy) else np.zeros(2)
        ij = np.floor((xy - self.origin) / self.cell_m).astype(np.int64)
        self.nx = int(ij[:, 0].max()) + 1 if len(xy) else 0
        self.ny = int(ij[:, 1].max()) + 1 if len(xy) else 0
        key = ij[:, 0] * self.ny + ij[:, 1]
        self.order = np.argsort(key, kind="stable")  # anchor ids, cell by cell
        self.keys, self.start, self.count = np.unique(key[self.order], return_index=True, return_counts=True)
        self.table = None  # every cell's (start, count), where the grid is not much larger than the anchors
        if self.nx * self.ny <= 4 * len(xy) + 4096:
            self.table = np.zeros((2, self.nx * self.ny), dtype=np.intp)
            self.table[:, self.keys] = self.start, self.count

    def __len__(self) -> int:
        return len(self.xy)


_MEMO: dict[tuple[int, tuple[int, ...]], AnchorIndex] = {}
_MEMO_SIZE = 4


def anchor_index(anchors) -> AnchorIndex:
    """``anchors`` itself if it is an :class:`AnchorIndex`, else the index of that
    array: reused from the last few calls when the array holds exactly the same
    values (compared on every call, so never stale), else built."""
    if isinstance(anchors, AnchorIndex):
        return anchors
    arr = np.asarray(anchors, dtype=np.float64).reshape(-1, 2)
    key = (id(anchors), arr.shape)
    idx = _MEMO.get(key)
    raw = arr.tobytes()  # compared as bytes: an index holds finite values only, so no NaN is ever equal
    if idx is not None and idx.raw == raw:
        return idx
    idx = AnchorIndex(arr)
    idx.raw = raw
    if len(_MEMO) >= _MEMO_SIZE:
        _MEMO.pop(next(iter(_MEMO)))
    _MEMO[key] = idx
    return idx


def _ragged(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For groups of ``counts`` items: the group of every item and its number in it."""
    group = np.arange(len(counts)).repeat(counts)  # the methods of np.repeat and np.cumsum, without their wrappers
    return group, np.arange(len(group)) - (counts.cumsum() - counts).repeat(counts)


def _nearest_on_segment(rx, ry, dx, dy):
    """Offset (ex, ey) from the nearest point of the segment t*(dx, dy), t in [0, 1],
    to the point (rx, ry) relative to the segment start; the reference's operations."""
    l2 = dx * dx + dy * dy
    long_ = l2 > 1e-12
    t = np.where(long_, (rx * dx + ry * dy) / np.where(long_, l2, 1.0), 0.0)
    t = np.minimum(np.maximum(t, 0.0), 1.0)
    return rx - t * dx, ry - t * dy


_PAIRS_PER_SEGMENT_FROM = 2048  # pairs: from here on, what a segment alone decides is computed once per segment


def _nearest_on_segments(rx, ry, dx, dy, si):
    """:func:`_nearest_on_segment` of the offsets (rx, ry) from segments ``si`` of (dx, dy):
    what depends on the segment alone computed once per segment, then gathered (the same
    operations on every value)."""
    if len(si) < _PAIRS_PER_SEGMENT_FROM:  # a few pairs: fewer numpy calls matter more
        return _nearest_on_segment(rx, ry, dx.take(si), dy.take(si))
    l2 = dx * dx + dy * dy
    long_ = l2 > 1e-12
    sdx, sdy = dx.take(si), dy.take(si)
    if long_.all():  # moving probes only: np.where would keep every value
        t = rx * sdx
        t += ry * sdy
        t /= l2.take(si)
    else:
        t = np.where(long_.take(si), (rx * sdx + ry * sdy) / np.where(long_, l2, 1.0).take(si), 0.0)
    np.maximum(t, 0.0, out=t)
    np.minimum(t, 1.0, out=t)
    sdx *= t
    sdy *= t
    return np.subtract(rx, sdx, out=sdx), np.subtract(ry, sdy, out=sdy)


def _segment_pairs(index: AnchorIndex, x0, y0, dx, dy, radius: float):
    """Anchor-segment pairs that may lie within ``radius`` of each other, with their
    exact distance.

    Segments are (x0, y0) + t (dx, dy), t in [0, 1] (dx = dy = 0: a point). For each,
    the index cells of its bounding box grown by ``radius`` whose centre lies within
    ``radius`` + half a cell diagonal of the segment (so no anchor within ``radius``
    is missed), then every anchor of those cells. Each pair appears once. Returns
    anchor ids, segment ids, the distance and the anchor's offset (rx, ry) from
    (x0, y0), computed in the reference's order of operations; callers compare the
    distance with <= or <.
    """
    empty = np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp), np.zeros(0), np.zeros(0), np.zeros(0)
    if len(index) == 0 or len(x0) == 0:
        return empty
    h, (ox, oy) = index.cell_m, index.origin
    p0 = np.stack([x0, y0])  # rows x and y, both in one pass
    p1 = p0 + np.stack([dx, dy])
    o, n = index.origin[:, None], np.array([[index.nx], [index.ny]])
    # the first and last cell, clamped to [0, n] and [-1, n - 1] (a -0.0 floor becomes cell 0 either way)
    ix0, iy0 = np.minimum(np.maximum(np.floor((np.minimum(p0, p1) - radius - o) / h), 0), n).astype(np.int64)
    ix1, iy1 = np.minimum(np.maximum(np.floor((np.maximum(p0, p1) + radius - o) / h), -1), n - 1).astype(np.int64)
    nys = np.maximum(iy1 - iy0 + 1, 0)
    seg, loc = _ragged(np.maximum(ix1 - ix0 + 1, 0) * nys)
    cx, cy = ix0[seg] + loc // nys[seg], iy0[seg] + loc % nys[seg]
    if len(seg) > 16 * len(x0):  # long segments: only the cells along them (short ones keep nearly all of theirs)
        ex, ey = _nearest_on_segment(ox + (cx + 0.5) * h - x0[seg], oy + (cy + 0.5) * h - y0[seg], dx[seg], dy[seg])
        reach = radius + h * math.sqrt(0.5) + 1e-6
        ok = ex * ex + ey * ey <= reach * reach
        seg, cx, cy = seg[ok], cx[ok], cy[ok]
    key = cx * index.ny + cy
    if index.table is not None:
        first, cnt = index.table.take(key, axis=1)  # table[:, key]
    else:
        pos = np.minimum(np.searchsorted(index.keys, key), len(index.keys) - 1)
        hit = index.keys[pos] == key
        seg, pos = seg[hit], pos[hit]
        first, cnt = index.start[pos], index.count[pos]
    # every anchor of every cell, cell by cell: index.order[first + j] for j < cnt, with one repeat
    place = cnt.cumsum()  # the first place of each cell's anchors in the pairs, after cumsum - cnt
    total = int(place[-1]) if len(place) else 0
    place -= cnt
    first -= place
    ai = index.order.take(np.arange(total) + first.repeat(cnt))
    si = seg.repeat(cnt)
    rx = index.ax.take(ai) - x0.take(si)  # index.xy[ai, 0]
    ry = index.ay.take(ai) - y0.take(si)
    ex, ey = _nearest_on_segments(rx, ry, dx, dy, si)
    return ai, si, np.sqrt(ex * ex + ey * ey), rx, ry


def compute_risk(anchors, hazards: Sequence[Hazard], static=None, cfg: RiskConfig | None = None):
    """One RiskOcc frame.

    ``anchors`` (N, 2) float64 [m] in the site frame, or an :class:`AnchorIndex` of
    them (faster: built once per site); ``hazards`` the fused objects; ``static`` (N,)
    the precomputed :func:`static_layer` (None = no static factors); the hazards may be a
    list of :class:`Hazard` or :class:`HazardColumns`. Returns ``risk``
    (N,) float64 in [0, 1] and ``eta`` (N,) float64 [s], the smallest ETA of any probe
    that reached each anchor (np.inf where none did).
    """
    cfg = cfg or RiskConfig()
    index = anchor_index(anchors)
    n = len(index)
    if static is not None:
        static = np.asarray(static, dtype=np.float64)
        if static.shape != (n,):
            raise ValueError(f"static layer has shape {static.shape}, expected ({n},)")
    jit = kernels.get()
    if n and len(hazards) and jit is not None and index.table is not None:  # compiled: the same values
        ox, oy = index.origin.tolist()
        return jit.hazard_risk(index.ax, index.ay, index.order, index.table, ox, oy, index.cell_m, index.nx, index.ny,
                               *_hazard_columns(hazards, cfg), float(cfg.point_spacing_m), float(cfg.horizon_s),
                               float(cfg.dyn_radius_m), cfg.profile == "monotone",
                               _writable(_NO_STATIC if static is None else static))
    risk = np.zeros(n)
    eta = np.full(n, np.inf)
    if n and len(hazards):
        x, y, v, fx, fy, w, _ = _expand(hazards, cfg)
        hv = cfg.horizon_s * v
        dx = (x + hv * fx) - x  # p1 - p0, as the reference computes it
        dy = (y + hv * fy) - y
        ai, pi, dist, rx, ry = _segment_pairs(index, x, y, dx, dy, cfg.dyn_radius_m)
        near = np.flatnonzero(dist <= cfg.dyn_radius_m)  # once, for the four takes
        ai, pi, rx, ry = ai.take(near), pi.take(near), rx.take(near), ry.take(near)
        vp = v.take(pi)
        pair_eta = np.sqrt(rx * rx + ry * ry) / (vp + SPEED_EPS_MPS)
        contrib = w[pi] * dyn_risk(pair_eta, vp, cfg.profile)
        risk += np.bincount(ai, weights=contrib, minlength=n)
        np.minimum.at(eta, ai, pair_eta)
    if static is not None:
        risk += static
    return np.minimum(risk, 1.0), eta


_NO_STATIC = np.zeros(0)


def _writable(a: np.ndarray) -> np.ndarray:
    """``a``, or a copy where it is read-only (the kernels are compiled for writable arrays)."""
    return a if a.flags.writeable else a.copy()


# --------------------------------------------------------------------------- static
def static_layer(anchors, static_factors: Sequence[StaticFactor], cfg: RiskConfig | None = None) -> np.ndarray:
    """(N,) float64 static risk per anchor (not clipped; :func:`compute_risk` clips).

    Each factor adds ``static_weights[type]`` once to every anchor strictly closer than
    ``static_radius_m`` to its point (one point) or polyline (several points).
    Computed once per site. An unknown factor type raises ConfigError.
    """
    cfg = cfg or RiskConfig()
    index = anchor_index(anchors)
    n = len(index)
    out = np.zeros(n)
    x0, y0, x1, y1, fac = [], [], [], [], []
    for k, sf in enumerate(static_factors):
        if sf.type not in cfg.static_weights:
            fail(f"static factor {k}.type", f"one of {', '.join(cfg.static_weights)}", sf.type)
        pts = np.asarray(sf.points, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0:
            continue
        a, b = (pts, pts) if len(pts) == 1 else (pts[:-1], pts[1:])
        x0.append(a[:, 0]), y0.append(a[:, 1]), x1.append(b[:, 0]), y1.append(b[:, 1])
        fac.append(np.full(len(a), k))
    if not n or not fac:
        return out
    x0, y0, x1, y1 = (np.concatenate(v) for v in (x0, y0, x1, y1))
    seg_factor = np.concatenate(fac)
    ai, si, dist, _, _ = _segment_pairs(index, x0, y0, x1 - x0, y1 - y0, cfg.static_radius_m)
    near = dist < cfg.static_radius_m
    f = seg_factor[si[near]]
    key = np.unique(ai[near].astype(np.int64) * len(static_factors) + f)  # each factor once per anchor
    weight_of = np.zeros(len(static_factors))
    for k, sf in enumerate(static_factors):
        weight_of[k] = cfg.static_weights[sf.type]
    np.add.at(out, key // len(static_factors), weight_of[key % len(static_factors)])
    return out


# --------------------------------------------------------------------------- wire
def risk_bytes(risk: np.ndarray, eta: np.ndarray) -> tuple[bytes, bytes]:
    """``(to_uint8(risk), eta_to_uint8(eta))`` of one frame's (N,) float64 risk and ETA (compiled
    where the kernels are in: the same bytes)."""
    jit = kernels.get()
    if jit is not None and risk.dtype == eta.dtype == np.float64 and risk.ndim == eta.ndim == 1:
        r8, e8 = jit.risk_bytes(risk, eta)
        return r8.tobytes(), e8.tobytes()
    return to_uint8(risk), eta_to_uint8(eta)


def to_uint8(risk) -> bytes:
    """(N,) risk in [0, 1] -> N bytes, round(risk * 255)."""
    r = np.maximum(np.asarray(risk, dtype=np.float64).reshape(-1), 0.0)  # np.clip, without its wrapper; in place
    np.minimum(r, 1.0, out=r)
    r *= 255.0
    return np.rint(r, out=r).astype(np.uint8).tobytes()  # np.round with no decimals, without its wrapper


def eta_to_uint8(eta) -> bytes:
    """(N,) ETA [s] -> N bytes in 0.1 s units; 255 where none (inf/NaN) or >= 25.5 s.
    A finite ETA below 25.5 s is capped at 254 so it never reads as "none"."""
    e = np.asarray(eta, dtype=np.float64).reshape(-1)
    ok = np.isfinite(e)
    ok &= e < 25.5
    q = np.maximum(e, 0.0)  # then in place: round(max(e, 0) * 10) capped at 254 where ok, 255 elsewhere
    q *= 10.0
    np.rint(q, out=q)
    np.minimum(q, 254.0, out=q)
    q[~ok] = 255.0
    return q.astype(np.uint8).tobytes()
