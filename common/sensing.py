"""A range/field-of-view sensor with occlusion by other objects' footprints,
position noise and misses. Used by roadside units and by the ICV's onboard sensor.

An object is visible when its centre is within range and field of view and the line
of sight to its centre or to one of its corners crosses no other object's footprint.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, replace

import numpy as np

from common.geo import wrap_angle
from common.geometry import box_corners, segment_hits_polygon
from common.scenario import ActorState


@dataclass(frozen=True)
class SensorSpec:
    """Pose in the site frame (x, y [m], yaw [rad]) and its limits."""

    x: float
    y: float
    yaw: float
    range_m: float
    fov_deg: float
    noise_sd_m: float = 0.0
    miss_prob: float = 0.0


def in_fov(sensor: SensorSpec, x: float, y: float) -> bool:
    dx, dy = x - sensor.x, y - sensor.y
    if math.hypot(dx, dy) > sensor.range_m:
        return False
    if sensor.fov_deg >= 360.0:
        return True
    bearing = math.atan2(dy, dx)
    return abs(float(wrap_angle(bearing - sensor.yaw))) <= math.radians(sensor.fov_deg) / 2


def occluded(sensor: SensorSpec, target: ActorState, others: list[ActorState]) -> bool:
    """True if every sight line to the target's centre and corners is blocked."""
    eye = np.array([sensor.x, sensor.y])
    pts = [np.array([target.x, target.y])] + list(box_corners(target.x, target.y, target.yaw, target.length, target.width))
    polys = [box_corners(o.x, o.y, o.yaw, o.length, o.width) for o in others if o.id != target.id]
    if not polys:
        return False
    for p in pts:
        if not any(segment_hits_polygon(eye, p, poly) for poly in polys):
            return False
    return True


def sense(sensor: SensorSpec, objects: list[ActorState], rng: random.Random | None = None,
          exclude: str | None = None, *, noise_key: str | None = None) -> list[ActorState]:
    """What the sensor reports of ``objects`` (truth): visible ones, with noise and misses.
    ``exclude`` is the id of the sensor's own carrier (an ICV does not see itself).

    Misses and noise are drawn from ``rng`` in order or, with ``noise_key``, for each
    object from its own generator seeded with the key and the object's id: then an
    object's noise in a sample depends on nothing else in view and on no earlier sample
    (a unit that started late, or was restarted, reports the same sample alike)."""
    rng = rng or random.Random(0)
    scene = [o for o in objects if o.id != exclude]
    out = []
    for o in scene:
        if not in_fov(sensor, o.x, o.y) or occluded(sensor, o, scene):
            continue
        if noise_key is not None and (sensor.miss_prob > 0 or sensor.noise_sd_m > 0):
            rng = random.Random(f"{noise_key}:{o.id}")
        if sensor.miss_prob > 0 and rng.random() < sensor.miss_prob:
            continue
        if sensor.noise_sd_m > 0:
            o = replace(o, x=o.x + rng.gauss(0.0, sensor.noise_sd_m), y=o.y + rng.gauss(0.0, sensor.noise_sd_m))
        out.append(o)
    return out
