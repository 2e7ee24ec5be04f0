"""The RiskOcc risk model (METHOD.md sections 3-4, the paper's Algorithm 1).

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
from scipy.spatial import cKDTree

from common.config import from_table
from common.errors import ConfigError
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


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _check_weights(name: str, given, defaults: Mapping[str, float]) -> dict[str, float]:
    """The defaults overridden by ``given``; every key known, every value in [0, 1]."""
    if not isinstance(given, Mapping):
        raise ConfigError(f"cloud.risk.{name} must be a table of weights, got {type(given).__name__}")
    out = dict(defaults)
    for key, w in given.items():
        if key not in defaults:
            raise ConfigError(f"cloud.risk.{name}: unknown type {key!r} (known: {', '.join(defaults)})")
        if not _is_number(w) or not 0.0 <= w <= 1.0:
            raise ConfigError(f"cloud.risk.{name}.{key} must be a number in [0, 1], got {w!r}")
        out[key] = float(w)
    return out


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
        if self.profile not in PROFILES:
            raise ConfigError(f"cloud.risk.profile must be one of {', '.join(PROFILES)}, got {self.profile!r}")
        for name in ("dyn_radius_m", "static_radius_m", "horizon_s"):
            v = getattr(self, name)
            if not _is_number(v) or v < 0:
                raise ConfigError(f"cloud.risk.{name} must be a number >= 0, got {v!r}")
        if not _is_number(self.point_spacing_m) or self.point_spacing_m <= 0:
            raise ConfigError(f"cloud.risk.point_spacing_m must be a number > 0, got {self.point_spacing_m!r}")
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
        if self.cls not in DEFAULT_CLASS_WEIGHTS:
            raise ValueError(f"Hazard.cls must be one of {', '.join(DEFAULT_CLASS_WEIGHTS)}, got {self.cls!r}")
        for name in ("x_m", "y_m", "yaw_rad", "speed_mps", "length_m", "width_m"):
            v = getattr(self, name)
            if not _is_number(v):
                raise ValueError(f"Hazard.{name} must be a finite number, got {v!r}")
        if self.speed_mps < 0 or self.length_m < 0 or self.width_m < 0:
            raise ValueError("Hazard.speed_mps, length_m and width_m must be >= 0")


# --------------------------------------------------------------------------- dynamic
def _paper_poly(eta: np.ndarray) -> np.ndarray:
    """The paper's fitted Risk-ETA curve: 1.0 at ETA 0, ~0.20 at ETA 3 s."""
    return 0.0667 * eta**3 - 0.3 * eta**2 + 0.0333 * eta + 1.0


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
    raise ConfigError(f"cloud.risk.profile must be one of {', '.join(PROFILES)}, got {profile!r}")


def _points_along(length: float, spacing: float) -> np.ndarray:
    """Offsets [m] along a footprint of ``length``: the centres of ceil(length/spacing)
    equal pieces, so neighbours are <= spacing apart (one centre point if short)."""
    k = max(1, math.ceil(length / spacing - 1e-9))
    return (np.arange(k) + 0.5) * (length / k) - length / 2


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
    xy, speed, yaw, weight = [], [], [], []
    for h in hazards:
        along = _points_along(h.length_m, cfg.point_spacing_m)
        across = _points_along(h.width_m, cfg.point_spacing_m)
        fwd = np.array([math.cos(h.yaw_rad), math.sin(h.yaw_rad)])
        left = np.array([-fwd[1], fwd[0]])
        grid = (along[:, None, None] * fwd + across[None, :, None] * left).reshape(-1, 2)
        xy.append(np.array([h.x_m, h.y_m]) + grid)
        speed.append(np.full(len(grid), h.speed_mps))
        yaw.append(np.full(len(grid), h.yaw_rad))
        weight.append(np.full(len(grid), cfg.class_weights[h.cls]))
    if not xy:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0)
    return np.concatenate(xy), np.concatenate(speed), np.concatenate(yaw), np.concatenate(weight)


def _probe_pairs(anchors: np.ndarray, p0: np.ndarray, p1: np.ndarray, radius: float):
    """(anchor index, point index) pairs whose anchor lies within ``radius`` of the
    probe p0-p1 (inclusive).

    Prefilter: each probe is cut into pieces no longer than ``2 * max(radius, 0.5)``
    and a k-d tree finds the anchors within ``radius`` + half a piece of each piece's
    midpoint. A pair is kept once, by the piece holding the probe point nearest to the
    anchor, and only if that nearest point is within ``radius``.
    """
    d = p1 - p0
    length = np.linalg.norm(d, axis=1)
    piece_m = 2.0 * max(radius, 0.5)
    n_pieces = np.maximum(1, np.ceil(length / piece_m)).astype(np.intp)
    owner = np.repeat(np.arange(len(p0)), n_pieces)  # point of each piece
    k = np.arange(len(owner)) - np.repeat(np.cumsum(n_pieces) - n_pieces, n_pieces)  # piece number
    mid = p0[owner] + ((k + 0.5) / n_pieces[owner])[:, None] * d[owner]
    ball = radius + piece_m / 2 + 1e-6
    pairs = cKDTree(mid).sparse_distance_matrix(cKDTree(anchors), ball, output_type="ndarray")
    piece, ai = pairs["i"].astype(np.intp), pairs["j"].astype(np.intp)
    pi = owner[piece]
    L2 = length[pi] ** 2
    rel = anchors[ai] - p0[pi]
    t = np.clip(np.where(L2 > 1e-12, (rel * d[pi]).sum(axis=1) / np.maximum(L2, 1e-12), 0.0), 0.0, 1.0)
    own_piece = np.minimum((t * n_pieces[pi]).astype(np.intp), n_pieces[pi] - 1) == k[piece]
    near = np.linalg.norm(rel - t[:, None] * d[pi], axis=1) <= radius
    keep = own_piece & near
    return ai[keep], pi[keep]


def compute_risk(anchors, hazards: Sequence[Hazard], static=None, cfg: RiskConfig | None = None):
    """One RiskOcc frame.

    ``anchors`` (N, 2) float64 [m], site frame; ``hazards`` the fused objects;
    ``static`` (N,) the precomputed :func:`static_layer` (None = no static factors).
    Returns ``risk`` (N,) float64 in [0, 1] and ``eta`` (N,) float64 [s], the smallest
    ETA of any probe that reached each anchor (np.inf where none did).
    """
    cfg = cfg or RiskConfig()
    anchors = np.asarray(anchors, dtype=np.float64).reshape(-1, 2)
    n = len(anchors)
    risk = np.zeros(n)
    eta = np.full(n, np.inf)
    xy, speed, yaw, weight = object_points(hazards, cfg)
    if n and len(xy):
        p1 = xy + (cfg.horizon_s * speed)[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
        ai, pi = _probe_pairs(anchors, xy, p1, cfg.dyn_radius_m)
        pair_eta = np.linalg.norm(anchors[ai] - xy[pi], axis=1) / (speed[pi] + SPEED_EPS_MPS)
        contrib = weight[pi] * dyn_risk(pair_eta, speed[pi], cfg.profile)
        risk += np.bincount(ai, weights=contrib, minlength=n)
        np.minimum.at(eta, ai, pair_eta)
    if static is not None:
        static = np.asarray(static, dtype=np.float64)
        if static.shape != (n,):
            raise ValueError(f"static layer has shape {static.shape}, expected ({n},)")
        risk += static
    return np.minimum(risk, 1.0), eta


# --------------------------------------------------------------------------- static
def _factor_distance(anchors: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) distance [m] from each anchor to a point (K = 1) or polyline (K > 1)."""
    if len(points) == 1:
        return np.linalg.norm(anchors - points[0], axis=1)
    a, b = points[:-1], points[1:]  # (S, 2) segments
    d = b - a
    L2 = np.maximum((d * d).sum(axis=1), 1e-12)
    rel = anchors[:, None, :] - a[None, :, :]  # (N, S, 2)
    t = np.clip((rel * d).sum(axis=2) / L2, 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * d, axis=2).min(axis=1)


def static_layer(anchors, static_factors: Sequence[StaticFactor], cfg: RiskConfig | None = None) -> np.ndarray:
    """(N,) float64 static risk per anchor (not clipped; :func:`compute_risk` clips).

    Each factor adds ``static_weights[type]`` once to every anchor strictly closer than
    ``static_radius_m`` to its point (one point) or polyline (several points).
    Computed once per site. An unknown factor type raises ConfigError.
    """
    cfg = cfg or RiskConfig()
    anchors = np.asarray(anchors, dtype=np.float64).reshape(-1, 2)
    out = np.zeros(len(anchors))
    for k, sf in enumerate(static_factors):
        if sf.type not in cfg.static_weights:
            raise ConfigError(f"static factor {k}: unknown type {sf.type!r} (known: {', '.join(cfg.static_weights)})")
        pts = np.asarray(sf.points, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0 or len(anchors) == 0:
            continue
        out[_factor_distance(anchors, pts) < cfg.static_radius_m] += cfg.static_weights[sf.type]
    return out


# --------------------------------------------------------------------------- wire
def to_uint8(risk) -> bytes:
    """(N,) risk in [0, 1] -> N bytes, round(risk * 255)."""
    r = np.clip(np.asarray(risk, dtype=np.float64), 0.0, 1.0)
    return np.round(r * 255.0).astype(np.uint8).tobytes()


def eta_to_uint8(eta) -> bytes:
    """(N,) ETA [s] -> N bytes in 0.1 s units; 255 where none (inf/NaN) or >= 25.5 s.
    A finite ETA below 25.5 s is capped at 254 so it never reads as "none"."""
    e = np.asarray(eta, dtype=np.float64)
    ok = np.isfinite(e) & (e < 25.5)
    q = np.minimum(np.round(np.where(ok, np.maximum(e, 0.0), 0.0) * 10.0), 254.0)
    return np.where(ok, q, 255.0).astype(np.uint8).tobytes()
