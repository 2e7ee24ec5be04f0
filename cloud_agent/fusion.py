"""Fusion of roadside detections in the site frame.

1. Each roadside ObjectList is converted to the local frame and every detection is
   predicted from its measurement stamp to the tick time at constant speed and
   heading (latency compensation).
2. Detections of several units that lie within ``gate_m`` of each other (and are of
   compatible classes) are one object: positions are averaged, the larger size kept.
3. Detections that match an ICV's own VehicleState (predicted the same way) in place,
   class, size and speed are the ICV itself and are removed from the hazards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cloud_agent.risk import Hazard
from common.geo import LocalFrame, heading_to_yaw
from common.messages import ObjectList, VehicleState

DEFAULT_GATE_M = 2.0
DEFAULT_EGO_GATE_M = 2.5
DEFAULT_MAX_INPUT_AGE_S = 1.0
EGO_SIZE_TOL = (1.5, 0.8)  # m: how far a detection's length, width may be from the ICV's own
EGO_SIZE_TOL_FRAC = 0.35  # or this share of the ICV's, whichever is larger
EGO_SPEED_TOL_MPS = 2.0  # a detection's speed against the ICV's, at a fresh state
EGO_MAX_ACCEL_MPS2 = 8.0  # how fast the ICV's speed may change after its state (hard braking)
EGO_HEADING_TOL_RAD = math.pi / 4  # a moving detection's heading against the ICV's, at a fresh state
EGO_MAX_YAW_RATE_RPS = 0.8  # how fast the ICV's heading may change after its state (a tight turn)
EGO_MOVING_MPS = 1.0  # slower than this, a heading says nothing

_GROUP = {"car": "veh", "truck": "veh", "bus": "veh", "unknown": "veh", "pedestrian": "vru", "cyclist": "vru"}


@dataclass(frozen=True)
class Track:
    """A detection or a vehicle in the site frame at the tick time."""

    x: float
    y: float
    yaw: float
    speed: float
    length: float
    width: float
    cls: str
    sources: tuple[str, ...]


def predict(x: float, y: float, yaw: float, speed: float, dt_s: float) -> tuple[float, float]:
    return x + speed * dt_s * math.cos(yaw), y + speed * dt_s * math.sin(yaw)


def detections_at(frame: LocalFrame, msg: ObjectList, now_ns: int) -> list[Track]:
    dt = (now_ns - msg.stamp_ns) / 1e9
    out = []
    if not msg.objects:
        return out
    xs, ys = frame.to_local(np.array([o.lat_deg for o in msg.objects], dtype=np.float64),
                            np.array([o.lon_deg for o in msg.objects], dtype=np.float64))  # one call for all
    for o, x, y in zip(msg.objects, xs.tolist(), ys.tolist()):
        yaw = heading_to_yaw(o.heading_deg)
        px, py = predict(x, y, yaw, o.speed_mps, dt)
        out.append(Track(px, py, yaw, o.speed_mps, o.length_m, o.width_m, o.cls, (msg.source,)))
    return out


def vehicle_at(frame: LocalFrame, st: VehicleState, now_ns: int) -> Track:
    x, y = frame.to_local(st.lat_deg, st.lon_deg)
    yaw = heading_to_yaw(st.heading_deg)
    px, py = predict(float(x), float(y), yaw, st.speed_mps, (now_ns - st.stamp_ns) / 1e9)
    return Track(px, py, yaw, st.speed_mps, st.length_m, st.width_m, "car", (st.source,))


def associate(tracks: list[Track], gate_m: float = DEFAULT_GATE_M) -> list[Track]:
    """Greedy nearest-neighbour merge of detections from different sources.

    Tracks are taken in source order; each joins the nearest group (measured to the
    group's first track, ties to the later group) within ``gate_m`` of a compatible
    class that holds none of its sources, else starts a group. Candidate groups come
    from a grid of ``gate_m`` cells (O(n) instead of O(n^2); the same result as the
    scan over every group, which tests/reference_fusion.py keeps as the test's oracle)."""
    if not tracks:
        return []
    cell = max(gate_m, 1e-6) * 1.001  # a little wider than the gate: rounding never hides a neighbour two cells off
    grid: dict[tuple[int, int], list[int]] = {}
    merged: list[list[Track]] = []
    for t in sorted(tracks, key=lambda t: t.sources):
        cx, cy = math.floor(t.x / cell), math.floor(t.y / cell)
        cands = sorted(i for dx in (-1, 0, 1) for dy in (-1, 0, 1) for i in grid.get((cx + dx, cy + dy), ()))
        best, best_d = None, gate_m
        for i in cands:
            group = merged[i]
            g = group[0]
            if _GROUP.get(g.cls) != _GROUP.get(t.cls) or any(s in t.sources for m in group for s in m.sources):
                continue
            d = math.hypot(g.x - t.x, g.y - t.y)
            if d <= best_d:
                best, best_d = group, d
        if best is None:
            grid.setdefault((cx, cy), []).append(len(merged))
            merged.append([t])
        else:
            best.append(t)
    return [_mean(g) for g in merged]


def _mean(group: list[Track]) -> Track:
    if len(group) == 1:
        return group[0]
    n = len(group)
    sx = sum(math.cos(t.yaw) for t in group)
    sy = sum(math.sin(t.yaw) for t in group)
    big = max(group, key=lambda t: t.length * t.width)
    return Track(sum(t.x for t in group) / n, sum(t.y for t in group) / n, math.atan2(sy, sx),
                 sum(t.speed for t in group) / n, big.length, big.width, big.cls,
                 tuple(s for t in group for s in t.sources))


def could_be_ego(t: Track, ego: Track, age_s: float = 0.0) -> bool:
    """Whether detection ``t`` may be the ICV ``ego`` by what it is, not where: a vehicle
    class, a box that agrees with the ICV's reported length and width (within
    ``EGO_SIZE_TOL`` m or ``EGO_SIZE_TOL_FRAC`` of them, whichever is larger; a size of 0 is
    unknown and agrees), a speed within ``EGO_SPEED_TOL_MPS`` of the ICV's, plus what it
    may have gained or lost since its state (``EGO_MAX_ACCEL_MPS2`` times ``age_s``), and,
    both moving, a heading within ``EGO_HEADING_TOL_RAD`` plus ``EGO_MAX_YAW_RATE_RPS`` times
    ``age_s``. So a parked truck beside the lane or an oncoming car is never taken for the
    ICV, however stale its state."""
    if _GROUP.get(t.cls) != "veh":
        return False
    for det, own, tol in ((t.length, ego.length, EGO_SIZE_TOL[0]), (t.width, ego.width, EGO_SIZE_TOL[1])):
        if det > 0 and own > 0 and abs(det - own) > max(tol, EGO_SIZE_TOL_FRAC * own):
            return False
    age_s = max(age_s, 0.0)
    if abs(t.speed - ego.speed) > EGO_SPEED_TOL_MPS + EGO_MAX_ACCEL_MPS2 * age_s:
        return False
    if t.speed < EGO_MOVING_MPS or ego.speed < EGO_MOVING_MPS:
        return True
    turn = abs(math.remainder(t.yaw - ego.yaw, math.tau))
    return turn <= EGO_HEADING_TOL_RAD + EGO_MAX_YAW_RATE_RPS * age_s


def remove_egos(tracks: list[Track], egos: list[Track], gate_m: float = DEFAULT_EGO_GATE_M,
                ages_s: list[float] | None = None) -> tuple[list[Track], int]:
    """Drop tracks that are an ICV itself; returns (hazards, how many were removed).

    Only a track that :func:`could_be_ego` (class, size, speed) is ever a candidate. Every
    candidate within ``gate_m`` of an ICV goes (its own detections, by more than one unit);
    an ICV that matched none there takes the one nearest candidate within ``gate_m + 0.5 *
    speed * age``, where ``age`` is how old its state was (over a slow link its speed may
    have changed since: without this a late state leaves the ICV's own detection behind as
    a hazard in its path). An ICV matched within ``gate_m`` takes nothing farther: that
    wider gate once took the parked truck beside the lane as well."""
    ages = [max(ages_s[i] if ages_s else 0.0, 0.0) for i in range(len(egos))]
    out, removed, matched = [], 0, set()
    for t in tracks:
        hit = [i for i, e in enumerate(egos)
               if math.hypot(t.x - e.x, t.y - e.y) <= gate_m and could_be_ego(t, e, ages[i])]
        if hit:
            removed += 1
            matched.update(hit)
        else:
            out.append(t)
    for i, e in enumerate(egos):
        if i in matched:
            continue
        grown = gate_m + 0.5 * e.speed * ages[i]
        near = [(math.hypot(t.x - e.x, t.y - e.y), j) for j, t in enumerate(out) if could_be_ego(t, e, ages[i])]
        near = [(d, j) for d, j in near if d <= grown]
        if near:
            out.pop(min(near)[1])
            removed += 1
    return out, removed


def to_hazards(tracks: list[Track]) -> list[Hazard]:
    return [Hazard(x_m=t.x, y_m=t.y, yaw_rad=t.yaw, speed_mps=t.speed, length_m=t.length, width_m=t.width, cls=t.cls)
            for t in tracks]
