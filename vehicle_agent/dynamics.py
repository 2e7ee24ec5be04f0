"""Kinematic bicycle model and a pure-pursuit path tracker.

State in the site frame: x, y [m] of the vehicle's centre, yaw [rad], speed [m/s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.geometry import Polyline

DEFAULT_WHEELBASE_M = 2.7
DEFAULT_MAX_STEER_RAD = math.radians(35.0)


@dataclass
class BicycleState:
    x: float
    y: float
    yaw: float
    v: float


def step(s: BicycleState, accel_mps2: float, steer_rad: float, dt_s: float,
         wheelbase_m: float = DEFAULT_WHEELBASE_M, max_steer_rad: float = DEFAULT_MAX_STEER_RAD) -> BicycleState:
    """Advance the kinematic bicycle model (centre-referenced, no slip) by ``dt_s``.
    Speed never goes negative (no reversing)."""
    steer = max(-max_steer_rad, min(max_steer_rad, steer_rad))
    v_new = s.v + accel_mps2 * dt_s
    v_new = 0.0 if v_new < 1e-9 else v_new  # no reversing, and no float dust at a stop
    v_mid = 0.5 * (s.v + v_new)
    beta = math.atan(0.5 * math.tan(steer))
    x = s.x + v_mid * math.cos(s.yaw + beta) * dt_s
    y = s.y + v_mid * math.sin(s.yaw + beta) * dt_s
    yaw = s.yaw + v_mid / (0.5 * wheelbase_m) * math.sin(beta) * dt_s
    return BicycleState(x, y, math.atan2(math.sin(yaw), math.cos(yaw)), v_new)


def pure_pursuit(s: BicycleState, path: Polyline, lookahead_m: float,
                 wheelbase_m: float = DEFAULT_WHEELBASE_M) -> float:
    """Steering angle [rad] towards the point ``lookahead_m`` ahead along ``path``."""
    s_here, _ = path.project((s.x, s.y))
    target = path.point_at(s_here + lookahead_m)
    if s_here + lookahead_m > path.length:  # past the end: aim along the last segment
        extra = s_here + lookahead_m - path.length
        yaw_end = path.yaw_at(path.length)
        target = target + extra * np.array([math.cos(yaw_end), math.sin(yaw_end)])
    dx, dy = target[0] - s.x, target[1] - s.y
    alpha = math.atan2(dy, dx) - s.yaw
    ld = max(math.hypot(dx, dy), 1e-3)
    return math.atan2(2.0 * wheelbase_m * math.sin(alpha), ld)
