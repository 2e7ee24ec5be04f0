"""Plane geometry in the site frame: polylines with arc length, oriented boxes,
segment tests. Arrays are float64, metres; yaw in radians CCW from east."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class Polyline:
    """A polyline with arc-length parameterisation.

    ``xy`` is (M, 2) [m]; consecutive duplicate points are removed.
    """

    def __init__(self, xy):
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0:
            raise ValueError("a polyline needs at least one point")
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9
        self.xy = pts[keep]
        seg = np.linalg.norm(np.diff(self.xy, axis=0), axis=1)
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self.s[-1])

    def point_at(self, s: float) -> np.ndarray:
        """(2,) position at arc length ``s`` (clamped to the ends)."""
        if len(self.xy) == 1:
            return self.xy[0].copy()
        s = min(max(float(s), 0.0), self.length)
        i = int(np.searchsorted(self.s, s, side="right") - 1)
        i = min(max(i, 0), len(self.xy) - 2)
        t = (s - self.s[i]) / max(self.s[i + 1] - self.s[i], 1e-12)
        return self.xy[i] + t * (self.xy[i + 1] - self.xy[i])

    def yaw_at(self, s: float) -> float:
        """Tangent direction [rad] at arc length ``s``."""
        if len(self.xy) == 1:
            return 0.0
        s = min(max(float(s), 0.0), self.length)
        i = int(np.searchsorted(self.s, s, side="right") - 1)
        i = min(max(i, 0), len(self.xy) - 2)
        d = self.xy[i + 1] - self.xy[i]
        return math.atan2(d[1], d[0])

    def project(self, p) -> tuple[float, float]:
        """(s, lateral) of point ``p``: arc length of the nearest point and signed
        offset (positive to the left of the direction of travel)."""
        p = np.asarray(p, dtype=np.float64)
        if len(self.xy) == 1:
            d = p - self.xy[0]
            return 0.0, float(np.hypot(*d))
        a = self.xy[:-1]
        d = self.xy[1:] - a
        L2 = np.maximum((d * d).sum(axis=1), 1e-12)
        t = np.clip(((p - a) * d).sum(axis=1) / L2, 0.0, 1.0)
        proj = a + t[:, None] * d
        dist = np.linalg.norm(p - proj, axis=1)
        i = int(np.argmin(dist))
        s = self.s[i] + t[i] * math.sqrt(L2[i])
        cross = d[i, 0] * (p[1] - a[i, 1]) - d[i, 1] * (p[0] - a[i, 0])
        return float(s), float(math.copysign(dist[i], cross))

    def resample(self, step: float) -> np.ndarray:
        n = max(2, int(math.ceil(self.length / step)) + 1)
        return np.array([self.point_at(s) for s in np.linspace(0.0, self.length, n)])


def box_corners(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    """(4, 2) corners of an oriented box centred at (x, y), counter-clockwise."""
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = length / 2.0, width / 2.0
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([x, y])


def segments_intersect(p1, p2, q1, q2) -> bool:
    """True if closed segments p1-p2 and q1-q2 intersect (proper or touching)."""

    def orient(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    return (d1 * d2 < 0) and (d3 * d4 < 0)


def segment_hits_polygon(a, b, poly: np.ndarray) -> bool:
    """True if segment a-b crosses any edge of polygon ``poly`` (K, 2)."""
    k = len(poly)
    for i in range(k):
        if segments_intersect(a, b, poly[i], poly[(i + 1) % k]):
            return True
    return False


def point_in_polygon(p, poly: np.ndarray) -> bool:
    x, y = p
    inside = False
    k = len(poly)
    for i in range(k):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % k]
        if (y1 > y) != (y2 > y):
            xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
            if xc > x:
                inside = not inside
    return inside


def polygon_distance(pa: np.ndarray, pb: np.ndarray) -> float:
    """Smallest distance between two convex polygons (0 if they overlap)."""
    if any(point_in_polygon(p, pb) for p in pa) or any(point_in_polygon(p, pa) for p in pb):
        return 0.0
    best = math.inf
    for poly1, poly2 in ((pa, pb), (pb, pa)):
        k = len(poly2)
        for p in poly1:
            for i in range(k):
                best = min(best, point_segment_distance(p, poly2[i], poly2[(i + 1) % k]))
    for i in range(len(pa)):
        for j in range(len(pb)):
            if segments_intersect(pa[i], pa[(i + 1) % len(pa)], pb[j], pb[(j + 1) % len(pb)]):
                return 0.0
    return best


def point_segment_distance(p, a, b) -> float:
    p, a, b = (np.asarray(v, dtype=np.float64) for v in (p, a, b))
    d = b - a
    L2 = float(d @ d)
    t = 0.0 if L2 < 1e-12 else min(max(float((p - a) @ d) / L2, 0.0), 1.0)
    return float(np.linalg.norm(p - (a + t * d)))


@dataclass(frozen=True)
class Pose:
    """Position [m] and yaw [rad] in the site frame."""

    x: float
    y: float
    yaw: float
