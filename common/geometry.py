"""Plane geometry in the site frame: polylines with arc length, oriented boxes,
segment tests. Arrays are float64, metres; yaw in radians CCW from east."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

CHUNK = 8  # Polyline.project_many: segments per chunk of its coarse search
DENSE_MAX = 4096  # Polyline.project_many: points x segments up to which it measures every pair


class Polyline:
    """A polyline with arc-length parameterisation.

    ``xy`` is (M, 2) [m]; consecutive duplicate points are removed.
    """

    def __init__(self, xy):
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0:
            raise ValueError("a polyline needs at least one point")
        seg = _lengths(pts)
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = seg > 1e-9
        self.xy = pts[keep]  # a copy, whatever is kept
        if len(self.xy) < len(pts):  # (else the segments are those measured)
            seg = _lengths(self.xy)
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self.s[-1])
        self.xy.setflags(write=False)  # what is derived from them is cached
        self.s.setflags(write=False)
        self._s_list = self.s.tolist()  # plain floats: point_at and yaw_at run on them, as on the arrays
        self._xy_list = self.xy.tolist()
        self._last: tuple = (None, None)  # project(): the last point asked for and its answer

    def _index(self, s: float) -> tuple[float, int]:
        """``s`` clamped to the line and the index of the segment it lies on."""
        s = min(max(float(s), 0.0), self.length)
        i = bisect.bisect_right(self._s_list, s) - 1
        return s, min(max(i, 0), len(self._s_list) - 2)

    def point_at(self, s: float) -> np.ndarray:
        """(2,) position at arc length ``s`` (clamped to the ends)."""
        if len(self.xy) == 1:
            return self.xy[0].copy()
        s, i = self._index(s)
        s0, s1 = self._s_list[i], self._s_list[i + 1]
        t = (s - s0) / max(s1 - s0, 1e-12)
        (x0, y0), (x1, y1) = self._xy_list[i], self._xy_list[i + 1]
        return np.array([x0 + t * (x1 - x0), y0 + t * (y1 - y0)])

    def yaw_at(self, s: float) -> float:
        """Tangent direction [rad] at arc length ``s``."""
        if len(self.xy) == 1:
            return 0.0
        _, i = self._index(s)
        (x0, y0), (x1, y1) = self._xy_list[i], self._xy_list[i + 1]
        return math.atan2(y1 - y0, x1 - x0)

    def project(self, p) -> tuple[float, float]:
        """(s, lateral) of point ``p``: arc length of the nearest point and signed
        offset (positive to the left of the direction of travel)."""
        key = (x, y) = (float(p[0]), float(p[1]))
        if self._last[0] == key:  # a vehicle's tracker and speed plan ask for the same point in a tick
            return self._last[1]
        if len(self.xy) == 1:
            return 0.0, float(np.hypot(x - self.xy[0, 0], y - self.xy[0, 1]))
        ax, ay, dx, dy, L2, root, _, _ = self._segments()
        t = np.minimum(np.maximum(((x - ax) * dx + (y - ay) * dy) / L2, 0.0), 1.0)
        ex, ey = x - (ax + t * dx), y - (ay + t * dy)  # from the nearest point of each segment
        dist = np.sqrt(ex * ex + ey * ey)
        i = int(dist.argmin())
        s = self._s_list[i] + float(t[i]) * float(root[i])
        cross = float(dx[i]) * (y - float(ay[i])) - float(dy[i]) * (x - float(ax[i]))
        self._last = (key, (s, math.copysign(float(dist[i]), cross)))
        return self._last[1]

    def project_many(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(s, lateral) arrays (N,) of points (N, 2), each as :meth:`project` gives it.

        A few points are measured against every segment at once; more, each against the
        segments of those chunks (runs of ``CHUNK`` segments) whose bounding box is no
        farther from it than the nearest chunk's first vertex: a segment elsewhere
        cannot be the nearest, so the result is the full search's."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if len(self.xy) == 1:
            d = p - self.xy[0]
            return np.zeros(len(p)), np.hypot(d[:, 0], d[:, 1])
        if len(p) == 0:
            return np.zeros(0), np.zeros(0)
        sx, sy, vx, vy, L2, root, (xmin, ymin, xmax, ymax), (fx, fy) = self._segments()
        px, py = p[:, 0], p[:, 1]
        if len(sx) <= CHUNK or len(p) * len(sx) <= DENSE_MAX:  # (N, segments) arrays, as project's
            t = np.minimum(np.maximum(((px[:, None] - sx) * vx + (py[:, None] - sy) * vy) / L2, 0.0), 1.0)
            ex, ey = px[:, None] - (sx + t * vx), py[:, None] - (sy + t * vy)
            dist = np.sqrt(ex * ex + ey * ey)
            i = dist.argmin(axis=1)
            rows = np.arange(len(p))
            cross = vx[i] * (py - sy[i]) - vy[i] * (px - sx[i])
            return self.s[i] + t[rows, i] * root[i], np.copysign(dist[rows, i], cross)
        # a lower bound of each point's distance to each chunk, and an upper bound of its nearest
        gx = np.maximum(np.maximum(xmin - px[:, None], px[:, None] - xmax), 0.0)
        gy = np.maximum(np.maximum(ymin - py[:, None], py[:, None] - ymax), 0.0)
        lower = np.hypot(gx, gy)  # (N, chunks)
        upper = np.hypot(fx - px[:, None], fy - py[:, None]).min(axis=1)
        pi, ci = np.nonzero(lower <= upper[:, None] * (1.0 + 1e-9) + 1e-9)  # by point, then chunk
        seg = ((ci * CHUNK)[:, None] + np.arange(CHUNK)).ravel()
        pi = np.repeat(pi, CHUNK)
        keep = seg < len(sx)
        pi, seg = pi[keep], seg[keep]
        ax, ay, dx, dy = sx[seg], sy[seg], vx[seg], vy[seg]
        qx, qy = px[pi], py[pi]
        t = np.minimum(np.maximum(((qx - ax) * dx + (qy - ay) * dy) / L2[seg], 0.0), 1.0)
        ex, ey = qx - (ax + t * dx), qy - (ay + t * dy)
        dist = np.sqrt(ex * ex + ey * ey)
        # per point, the first of its nearest segments (as argmin over all of them)
        starts = np.flatnonzero(np.concatenate([[True], pi[1:] != pi[:-1]]))
        low = np.minimum.reduceat(dist, starts)
        hits = np.flatnonzero(dist == low[np.cumsum(np.concatenate([[False], pi[1:] != pi[:-1]]))])
        k = hits[np.concatenate([[True], pi[hits][1:] != pi[hits][:-1]])]
        i = seg[k]
        s = self.s[i] + t[k] * root[i]
        cross = vx[i] * (py - sy[i]) - vy[i] * (px - sx[i])
        return s, np.copysign(dist[k], cross)

    def near(self, points, dist) -> np.ndarray:
        """(N,) mask of points (N, 2) that may lie within ``dist`` (a scalar or one per
        point) of the line: False only where the bounding box of every chunk of it is
        farther (a cheap test before :meth:`project_many`)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        reach = np.asarray(dist, dtype=np.float64) * (1.0 + 1e-9) + 1e-9  # never False at ``dist`` exactly
        if len(self.xy) == 1:
            return np.hypot(p[:, 0] - self.xy[0, 0], p[:, 1] - self.xy[0, 1]) <= reach
        xmin, ymin, xmax, ymax = self._segments()[6]
        px, py = p[:, 0:1], p[:, 1:2]
        gx = np.maximum(np.maximum(xmin - px, px - xmax), 0.0)
        gy = np.maximum(np.maximum(ymin - py, py - ymax), 0.0)
        return (gx * gx + gy * gy).min(axis=1) <= reach * reach

    def _segments(self):
        """Per segment its start (x, y), vector (x, y), squared and plain length; per
        chunk of ``CHUNK`` segments its bounding box (xmin, ymin, xmax, ymax) and first
        vertex (x, y): arrays, computed once."""
        cached = self.__dict__.get("_seg_cache")
        if cached is None:
            x, y = self.xy[:, 0].copy(), self.xy[:, 1].copy()
            sx, sy = x[:-1], y[:-1]
            vx, vy = x[1:] - sx, y[1:] - sy
            L2 = np.maximum(vx * vx + vy * vy, 1e-12)
            chunks = -(-len(sx) // CHUNK)
            pad = chunks * CHUNK + 1 - len(x)  # the last vertex repeated: chunk k spans vertices kC..kC+C
            bounds = []
            for v in (x, y):
                vp = np.concatenate([v, np.repeat(v[-1:], pad)])
                runs, ends = vp[:-1].reshape(chunks, CHUNK), vp[CHUNK::CHUNK]
                bounds.append((np.minimum(runs.min(axis=1), ends), np.maximum(runs.max(axis=1), ends)))
            (xmin, xmax), (ymin, ymax) = bounds
            cached = self._seg_cache = (sx, sy, vx, vy, L2, np.sqrt(L2), (xmin, ymin, xmax, ymax),
                                        (x[::CHUNK][:chunks], y[::CHUNK][:chunks]))
        return cached

    def resample(self, step: float) -> np.ndarray:
        n = max(2, int(math.ceil(self.length / step)) + 1)
        return np.array([self.point_at(s) for s in np.linspace(0.0, self.length, n)])


def _lengths(pts: np.ndarray) -> np.ndarray:
    """(M - 1,) lengths of the segments of points (M, 2): the floats of
    ``np.linalg.norm(np.diff(pts, axis=0), axis=1)`` (the root of the two squares' sum), without
    its generality."""
    dx, dy = pts[1:, 0] - pts[:-1, 0], pts[1:, 1] - pts[:-1, 1]
    return np.sqrt(dx * dx + dy * dy)


def box_corners(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    """(4, 2) corners of an oriented box centred at (x, y), counter-clockwise."""
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = length / 2.0, width / 2.0
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([x, y])


def boxes_corners(x, y, yaw, length, width) -> np.ndarray:
    """(N, 4, 2) corners of N oriented boxes, as :func:`box_corners` gives each; the
    arguments are arrays (N,) or scalars (then (4, 2))."""
    x, y, yaw, length, width = (np.asarray(v, dtype=np.float64)[..., None] for v in (x, y, yaw, length, width))
    c, s = np.cos(yaw), np.sin(yaw)
    lx, ly = length / 2.0 * _ALONG, width / 2.0 * _ACROSS  # (N, 4), counter-clockwise as box_corners
    return np.stack([lx * c - ly * s + x, lx * s + ly * c + y], axis=-1)


_ALONG = np.array([1.0, -1.0, -1.0, 1.0])  # a box's corners: signs of half its length and width
_ACROSS = np.array([1.0, 1.0, -1.0, -1.0])


def convex_distances(pa, pb) -> np.ndarray:
    """Smallest distances (N,) between pairs of convex polygons ``pa`` (N, K, 2) and
    ``pb`` (N, L, 2) (0 where a pair overlaps or touches), exact as
    :func:`polygon_distance`; one polygon (K, 2) or (1, K, 2) pairs with every
    polygon of the other side. A pair is apart when an edge normal of one separates
    them (the separating-axis theorem), and then its distance is the smallest from a
    vertex of one to an edge of the other."""
    pa = np.asarray(pa, dtype=np.float64).reshape(-1, *np.shape(pa)[-2:])
    pb = np.asarray(pb, dtype=np.float64).reshape(-1, *np.shape(pb)[-2:])
    n = max(len(pa), len(pb))  # one polygon (1, K, 2) pairs with each of the other side's
    pa, pb = np.broadcast_to(pa, (n, *pa.shape[1:])), np.broadcast_to(pb, (n, *pb.shape[1:]))
    if pa.shape == pb.shape:  # as many vertices on both sides (boxes): both directions in one batch,
        p, q = np.concatenate([pa, pb]), np.concatenate([pb, pa])  # a against b, then b against a
        px, py, qx, qy = p[..., 0], p[..., 1], q[..., 0], q[..., 1]
        apart = _separated(px, py, qx, qy).reshape(2, n).any(axis=0)
        dist = _vertex_edge(px, py, qx, qy).reshape(2, n).min(axis=0)
        return np.where(apart, dist, 0.0)
    ax, ay, bx, by = pa[..., 0], pa[..., 1], pb[..., 0], pb[..., 1]
    apart = _separated(ax, ay, bx, by) | _separated(bx, by, ax, ay)
    dist = np.minimum(_vertex_edge(ax, ay, bx, by), _vertex_edge(bx, by, ax, ay))
    return np.where(apart, dist, 0.0)


def _separated(px: np.ndarray, py: np.ndarray, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
    """(N,) True where an edge normal of polygon p (vertices px, py (N, K)) separates
    it from polygon q (qx, qy (N, L))."""
    nx, ny = py - _next(py), _next(px) - px  # the edges' normals (any sign)
    pp = nx[:, :, None] * px[:, None, :] + ny[:, :, None] * py[:, None, :]  # (N, axes, K)
    qq = nx[:, :, None] * qx[:, None, :] + ny[:, :, None] * qy[:, None, :]  # (N, axes, L)
    return ((pp.max(axis=2) < qq.min(axis=2)) | (qq.max(axis=2) < pp.min(axis=2))).any(axis=1)


def _next(v: np.ndarray) -> np.ndarray:
    """Each polygon's vertices (N, K) from the second on, then the first: the ends of its edges."""
    return np.concatenate([v[:, 1:], v[:, :1]], axis=1)


def _vertex_edge(px: np.ndarray, py: np.ndarray, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
    """(N,) smallest distance from a vertex of polygon p (px, py (N, K)) to an edge of
    polygon q (qx, qy (N, L))."""
    dx, dy = (_next(qx) - qx)[:, None, :], (_next(qy) - qy)[:, None, :]  # (N, 1, L) edges
    L2 = dx * dx + dy * dy
    ax, ay = qx[:, None, :], qy[:, None, :]
    vx, vy = px[:, :, None], py[:, :, None]  # (N, K, 1) vertices
    flat = L2 < 1e-12  # a degenerate edge: its first point
    along = ((vx - ax) * dx + (vy - ay) * dy) / np.where(flat, 1.0, L2)
    t = np.where(flat, 0.0, np.minimum(np.maximum(along, 0.0), 1.0))
    ex, ey = vx - (ax + t * dx), vy - (ay + t * dy)
    return np.sqrt(ex * ex + ey * ey).min(axis=(1, 2))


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
