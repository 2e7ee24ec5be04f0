"""Algorithm 1 of the RiskOcc paper, literally: a loop over anchors, objects and
static factors. The oracle that ``cloud_agent.risk`` is compared with.

Written for clarity, not speed (about a microsecond per anchor-point pair), and on
purpose without numpy or the code under test: every parameter is passed in. The
numbers follow docs/method.md, "The risk of one frame":

* each dynamic object is a grid of points (**ours**: the centres of equal pieces no
  longer than ``spacing`` along and across its footprint), every point with its own
  probe p0 -> p0 + horizon * v * (cos yaw, sin yaw);
* an anchor whose distance to a probe is <= ``dyn_radius`` gets
  ``w_class * risk_dyn(ETA)`` with ETA = |anchor - p0| / (v + 0.01);
* a static factor (one point, or a polyline of several) closer than
  ``static_radius`` adds its weight once;
* the sum is clipped at 1.0.

Floating point: a distance is ``sqrt(dx*dx + dy*dy)``, and the nearest point of a
segment is found with t = ((a - p0) . d) / (d . d) clipped to [0, 1], d = p1 - p0,
then (a - p0) - t * d. The fast code computes these in the same order, so that the
two agree exactly on objects placed right at the 2.0 m and 1.0 m boundaries (a
different but equally good order could put such an anchor on the other side).
"""

from __future__ import annotations

import math

SPEED_EPS = 0.01  # Algorithm 1: ETA = dis / (speed + 0.01)
ETA_KNEE = 3.0  # Eq. 2: the polynomial up to 3.0 s, 0.5 beyond
STATIONARY = 0.5
MONOTONE_SLOW = 0.5  # monotone profile: slower than this [m/s] counts as stationary


def poly(eta: float) -> float:
    """Eq. 2, the fitted Risk-ETA polynomial."""
    return 0.0667 * eta * eta * eta - 0.3 * eta * eta + 0.0333 * eta + 1.0


def risk_dyn(eta: float, speed: float, profile: str) -> float:
    if profile == "paper":
        return poly(eta) if eta <= ETA_KNEE else STATIONARY
    if profile == "monotone":
        if speed < MONOTONE_SLOW:
            return STATIONARY
        return poly(min(eta, ETA_KNEE))
    raise ValueError(f"unknown profile {profile!r}")


def dist(ax: float, ay: float, bx: float, by: float) -> float:
    dx = ax - bx
    dy = ay - by
    return math.sqrt(dx * dx + dy * dy)


def dist_to_segment(ax: float, ay: float, x0: float, y0: float, x1: float, y1: float) -> float:
    dx = x1 - x0
    dy = y1 - y0
    rx = ax - x0
    ry = ay - y0
    l2 = dx * dx + dy * dy
    t = (rx * dx + ry * dy) / l2 if l2 > 1e-12 else 0.0
    t = min(max(t, 0.0), 1.0)
    ex = rx - t * dx
    ey = ry - t * dy
    return math.sqrt(ex * ex + ey * ey)


def offsets(length: float, spacing: float) -> list[float]:
    """Centres of ceil(length / spacing) equal pieces of the footprint, from its middle."""
    k = max(1, math.ceil(length / spacing - 1e-9))
    return [(i + 0.5) * (length / k) - length / 2 for i in range(k)]


def footprint_points(obj, spacing: float) -> list[tuple[float, float]]:
    fx, fy = math.cos(obj.yaw_rad), math.sin(obj.yaw_rad)
    lx, ly = -fy, fx
    pts = []
    for a in offsets(obj.length_m, spacing):
        for b in offsets(obj.width_m, spacing):
            pts.append((obj.x_m + (a * fx + b * lx), obj.y_m + (a * fy + b * ly)))
    return pts


def reference_risk(anchors, objects, statics, *, class_weights: dict, static_weights: dict,
                   profile: str = "paper", dyn_radius: float = 2.0, static_radius: float = 1.0,
                   horizon: float = 3.0, spacing: float = 1.9) -> tuple[list[float], list[float]]:
    """Risk and smallest ETA per anchor.

    ``anchors`` a sequence of (x, y) [m]; ``objects`` anything with ``x_m, y_m,
    yaw_rad, speed_mps, length_m, width_m, cls``; ``statics`` anything with ``type``
    and ``points`` (a sequence of (x, y)). Returns two lists: risk in [0, 1] and ETA
    [s] (math.inf where no probe reached the anchor).
    """
    risks, etas = [], []
    for ax, ay in anchors:
        ax, ay = float(ax), float(ay)
        degree_risk = 0.0
        best_eta = math.inf
        for obj in objects:
            v = obj.speed_mps
            fx, fy = math.cos(obj.yaw_rad), math.sin(obj.yaw_rad)
            for x0, y0 in footprint_points(obj, spacing):
                x1 = x0 + (horizon * v) * fx
                y1 = y0 + (horizon * v) * fy
                if dist_to_segment(ax, ay, x0, y0, x1, y1) <= dyn_radius:
                    eta = dist(ax, ay, x0, y0) / (v + SPEED_EPS)
                    degree_risk += class_weights[obj.cls] * risk_dyn(eta, v, profile)
                    best_eta = min(best_eta, eta)
        for st in statics:
            pts = [(float(p[0]), float(p[1])) for p in st.points]
            if len(pts) == 0:
                continue
            if len(pts) == 1:
                d = dist(ax, ay, pts[0][0], pts[0][1])
            else:
                d = min(dist_to_segment(ax, ay, *pts[i], *pts[i + 1]) for i in range(len(pts) - 1))
            if d < static_radius:
                degree_risk += static_weights[st.type]
        if degree_risk > 1.0:
            degree_risk = 1.0
        risks.append(degree_risk)
        etas.append(best_eta)
    return risks, etas
