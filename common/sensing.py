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
from common.geometry import boxes_corners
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
    return bool(occluded_all(sensor, [target, *(o for o in others if o.id != target.id)])[0])


def occluded_all(sensor: SensorSpec, scene: list[ActorState]) -> np.ndarray:
    """(N,) :func:`occluded` of every object of ``scene`` by the others, all at once:
    each sight line from the sensor to an object's centre and corners is tested
    against every edge of every other object's footprint (a proper crossing, as
    :func:`common.geometry.segments_intersect`)."""
    n = len(scene)
    if n < 2:
        return np.zeros(n, dtype=bool)
    a = np.array([(o.x, o.y, o.yaw, o.length, o.width) for o in scene], dtype=np.float64)
    q1 = boxes_corners(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4])  # (N, 4, 2) footprints
    q2 = np.roll(q1, -1, axis=1)  # their edges run q1 -> q2
    pts = np.concatenate([a[:, None, :2], q1], axis=1)  # (N, 5, 2) sight-line ends: centre, corners
    ex, ey = sensor.x, sensor.y
    px, py = pts[:, :, None, None, 0], pts[:, :, None, None, 1]  # (N, 5, 1, 1): target i, point k
    ax, ay, bx, by = q1[..., 0], q1[..., 1], q2[..., 0], q2[..., 1]  # (N, 4): object j, edge m
    d1 = (bx - ax) * (ey - ay) - (by - ay) * (ex - ax)  # the eye against each edge
    d2 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)  # each sight-line end against each edge
    d3 = (px - ex) * (ay - ey) - (py - ey) * (ax - ex)  # each edge's ends against each sight line
    d4 = (px - ex) * (by - ey) - (py - ey) * (bx - ex)
    hit = (d1 * d2 < 0) & (d3 * d4 < 0)  # (N, 5, N, 4)
    ids = [o.id for o in scene]
    other = np.array([[i != j for j in ids] for i in ids])  # (N, N): an object never blocks itself
    blocked = (hit.any(axis=3) & other[:, None, :]).any(axis=2)  # (N, 5)
    return blocked.all(axis=1)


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
    hidden = occluded_all(sensor, scene)
    for o, h in zip(scene, hidden):
        if h or not in_fov(sensor, o.x, o.y):
            continue
        if noise_key is not None and (sensor.miss_prob > 0 or sensor.noise_sd_m > 0):
            rng = random.Random(f"{noise_key}:{o.id}")
        if sensor.miss_prob > 0 and rng.random() < sensor.miss_prob:
            continue
        if sensor.noise_sd_m > 0:
            o = replace(o, x=o.x + rng.gauss(0.0, sensor.noise_sd_m), y=o.y + rng.gauss(0.0, sensor.noise_sd_m))
        out.append(o)
    return out
