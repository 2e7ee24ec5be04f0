"""The vehicle's own check of the cloud's path: does it keep clear of what the vehicle
itself has seen standing?

The cloud plans from the vehicle's state as it was when the cloud last heard of it
(half a second and more ago on a slow link) and from the roadside units' view, which
may miss a parked vehicle or see it late. Its path may then swerve through an
obstacle the vehicle's own sensor saw a moment ago. The onboard sensor looks forward
only, so an obstacle the vehicle is passing is out of its view just when it matters:
like any vehicle stack it keeps a short memory of the standing objects it has seen
(their last seen box, forgotten once they are farther than the sensor's range or
seen moving) and measures the path's clearance to those boxes. Pedestrians and
cyclists are not kept: they may walk off unseen, and the hazard check predicts them.

Sans-I/O: everything comes from the vehicle core's sensing and state.
"""

from __future__ import annotations

import math

import numpy as np

from common.geometry import Polyline
from common.scenario import ActorState
from vehicle_agent.conflict import VRU_CLASSES

STANDING_MPS = 0.3  # an object seen slower than this is kept as standing
SAMPLE_M = 0.5  # the path is checked at this spacing, whatever its vertices' spacing


class StandingObjects:
    """The last seen box of every standing object the onboard sensor has reported."""

    def __init__(self, forget_m: float):
        self.forget_m = forget_m
        self.boxes: dict[str, tuple[float, float, float, float, float]] = {}  # id -> x, y, yaw, length, width

    def update(self, seen: list[ActorState], x: float, y: float) -> None:
        """Take in one sensor report, the vehicle at ``(x, y)``."""
        for o in seen:
            if o.cls in VRU_CLASSES:
                continue
            if abs(o.speed) <= STANDING_MPS:
                self.boxes[o.id] = (o.x, o.y, o.yaw, o.length, o.width)
            else:
                self.boxes.pop(o.id, None)
        far = [k for k, b in self.boxes.items() if math.hypot(b[0] - x, b[1] - y) > self.forget_m]
        for k in far:
            del self.boxes[k]

    def all_farther(self, x: float, y: float, dist: float) -> bool:
        """True if every point of every kept box is farther than ``dist`` from ``(x, y)`` (by its
        centre's distance less its half diagonal, with a micrometre to spare for rounding)."""
        return all(math.hypot(b[0] - x, b[1] - y) - math.hypot(b[3], b[4]) / 2 > dist + 1e-6
                   for b in self.boxes.values())

    def clearance(self, pts: np.ndarray) -> float:
        """The smallest distance [m] from any of ``pts`` (N, 2) to any kept box (0 inside one;
        inf with no box or no point)."""
        if not self.boxes or not len(pts):
            return math.inf
        b = np.array(list(self.boxes.values()))  # (B, 5)
        c, s = np.cos(b[:, 2]), np.sin(b[:, 2])
        dx = pts[:, 0:1] - b[:, 0]  # (N, B)
        dy = pts[:, 1:2] - b[:, 1]
        along = np.maximum(np.abs(dx * c + dy * s) - b[:, 3] / 2, 0.0)
        across = np.maximum(np.abs(-dx * s + dy * c) - b[:, 4] / 2, 0.0)
        return float(np.sqrt(along * along + across * across).min())


def path_stretch(line: Polyline, s_from: float, s_to: float) -> np.ndarray:
    """Points of ``line`` every ``SAMPLE_M`` from ``s_from`` to ``s_to`` (clipped to the line)."""
    lo, hi = max(s_from, 0.0), min(s_to, line.length)
    if hi < lo:
        return np.zeros((0, 2))
    s = np.append(np.arange(lo, hi, SAMPLE_M), hi)
    return np.column_stack([np.interp(s, line.s, line.xy[:, 0]), np.interp(s, line.s, line.xy[:, 1])])
