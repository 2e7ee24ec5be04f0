"""A range/field-of-view sensor with occlusion by other objects' footprints,
position noise and misses. Used by roadside units and by the ICV's onboard sensor.

An object is visible when its centre is within range and field of view and the line
of sight to its centre or to one of its corners crosses no other object's footprint.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import random
import threading
from dataclasses import dataclass

import numpy as np

from common.scenario import ActorState


def _quick_actor_state():
    """A maker of :class:`ActorState` (id, cls, x, y, yaw, speed, length, width), the same object as
    its constructor makes, in a quarter of the time: the frozen dataclass's ``__init__`` sets each
    field through ``object.__setattr__``, this fills its ``__dict__`` in field order. The
    constructor itself wherever the class is not such a plain dataclass of these fields."""
    fields = dataclasses.fields(ActorState)
    if ([f.name for f in fields] != ["id", "cls", "x", "y", "yaw", "speed", "length", "width"]
            or not all(f.init for f in fields) or hasattr(ActorState, "__post_init__")
            or hasattr(ActorState, "__slots__")):
        return ActorState

    def actor_state(aid, cls, x, y, yaw, speed, length, width, _new=object.__new__, _cls=ActorState):
        o = _new(_cls)
        d = o.__dict__
        d["id"], d["cls"], d["x"], d["y"], d["yaw"], d["speed"], d["length"], d["width"] = \
            aid, cls, x, y, yaw, speed, length, width
        return o

    return actor_state


actor_state = _quick_actor_state()

_ALONG = np.array([0.0, 1.0, -1.0, -1.0, 1.0])  # a box's centre, then its corners counter-clockwise
_ACROSS = np.array([0.0, 1.0, 1.0, -1.0, -1.0])  # as box_corners gives them: signs of half its length, width
_NEXT = [1, 2, 3, 0]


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
    off = (math.atan2(dy, dx) - sensor.yaw + math.pi) % (2 * math.pi) - math.pi  # as common.geo.wrap_angle
    return abs(off) <= math.radians(sensor.fov_deg) / 2


def occluded(sensor: SensorSpec, target: ActorState, others: list[ActorState]) -> bool:
    """True if every sight line to the target's centre and corners is blocked."""
    return bool(occluded_all(sensor, [target, *(o for o in others if o.id != target.id)])[0])


def occluded_all(sensor: SensorSpec, scene: list[ActorState], targets: list[int] | None = None) -> np.ndarray:
    """:func:`occluded` of every object of ``scene`` (or of those at indices
    ``targets``) by the others, all at once: each sight line from the sensor to an
    object's centre and corners is tested against every edge of every other object's
    footprint (a proper crossing, as :func:`common.geometry.segments_intersect`)."""
    n = len(scene)
    idx = list(range(n)) if targets is None else list(targets)
    if n < 2 or not idx:
        return np.zeros(len(idx), dtype=bool)
    x, y, yaw, length, width = np.array([(o.x, o.y, o.yaw, o.length, o.width) for o in scene], dtype=np.float64).T
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    lx, ly = (length / 2.0)[:, None] * _ALONG, (width / 2.0)[:, None] * _ACROSS
    pts = np.empty((n, 5, 2))  # centres and corners (x, y)
    pts[:, :, 0] = lx * c - ly * s + x[:, None]
    pts[:, :, 1] = lx * s + ly * c + y[:, None]
    p = pts[idx].reshape(-1, 1, 2)  # (T * 5, 1, 2) sight-line ends
    a = pts[:, 1:].reshape(-1, 2)  # (N * 4, 2) footprint edges, each running a -> b, where b is the next edge's a
    u = a[_next_corners(n)] - a  # each edge's vector
    r = a - (sensor.x, sensor.y)  # from the eye to each a
    ux, uy, rx, ry = u[:, 0], u[:, 1], r[:, 0], r[:, 1]
    d1 = uy * rx - ux * ry  # the eye against each edge (the same floats as ux * (ey - ay) - uy * (ex - ax))
    w = p - a  # (T * 5, N * 4, 2) from each a to each sight-line end
    d2 = ux * w[:, :, 1] - uy * w[:, :, 0]  # each sight-line end against each edge
    v = p[:, 0] - (sensor.x, sensor.y)  # (T * 5, 2) each sight line
    d3 = v[:, 0:1] * ry - v[:, 1:2] * rx  # each edge's ends against each sight line: a here, b in d3[:, nxt]
    hit = (d1 * d2 < 0) & (d3 * d3[:, _next_corners(n)] < 0)
    ids = [o.id for o in scene]  # an object never blocks itself:
    if len(set(ids)) == n:  # ids all different, the target's own edges
        hit &= _not_own(n, tuple(idx))
    else:  # every object of the target's id
        ida = np.array(ids, dtype=object)
        hit &= np.repeat(np.repeat(ida[idx, None] != ida[None, :], 5, axis=0), 4, axis=1)
    return hit.reshape(len(idx), 5, -1).any(axis=2).all(axis=1)


@functools.lru_cache(maxsize=256)
def _not_own(n: int, idx: tuple[int, ...]) -> np.ndarray:
    """(T * 5, N * 4) False where a sight line to target ``idx[t]`` meets an edge of that same object."""
    mask = np.ones((len(idx), 5, n, 4), dtype=bool)
    mask[np.arange(len(idx)), :, list(idx), :] = False
    mask = mask.reshape(len(idx) * 5, n * 4)
    mask.setflags(write=False)
    return mask


_keyed = threading.local()


def _keyed_generator() -> random.Random:
    """The calling thread's generator for keyed draws (made once: making one costs as much as
    seeding it; sense re-seeds it before every use, so no state carries from one use to the next)."""
    rng = getattr(_keyed, "rng", None)
    if rng is None:
        rng = _keyed.rng = random.Random(0)
    return rng


@functools.lru_cache(maxsize=64)
def _next_corners(n: int) -> np.ndarray:
    """(4 n,) for every edge of n boxes (corner k of box i at 4 i + k) the corner it runs to."""
    nxt = (4 * np.arange(n)[:, None] + _NEXT).reshape(-1)
    nxt.setflags(write=False)
    return nxt


def sense(sensor: SensorSpec, objects: list[ActorState], rng: random.Random | None = None,
          exclude: str | None = None, *, noise_key: str | None = None) -> list[ActorState]:
    """What the sensor reports of ``objects`` (truth): visible ones, with noise and misses.
    ``exclude`` is the id of the sensor's own carrier (an ICV does not see itself).

    Misses and noise are drawn from ``rng`` in order or, with ``noise_key``, for each
    object from its own generator seeded with the key and the object's id: then an
    object's noise in a sample depends on nothing else in view and on no earlier sample
    (a unit that started late, or was restarted, reports the same sample alike)."""
    if noise_key is None:
        rng = rng or random.Random(0)
    else:  # one generator of this thread's, re-seeded for each object: the same draws as a new one each
        keyed = _keyed_generator()
    scene = [o for o in objects if o.id != exclude]
    out = []
    in_view = []  # in_fov of each, its sensor's constants taken once
    ex, ey, reach, yaw = sensor.x, sensor.y, sensor.range_m, sensor.yaw
    everywhere, half_fov = sensor.fov_deg >= 360.0, math.radians(sensor.fov_deg) / 2
    for i, o in enumerate(scene):
        dx, dy = o.x - ex, o.y - ey
        if math.hypot(dx, dy) > reach:
            continue
        if everywhere or abs((math.atan2(dy, dx) - yaw + math.pi) % (2 * math.pi) - math.pi) <= half_fov:
            in_view.append(i)
    for i, h in zip(in_view, occluded_all(sensor, scene, in_view)):
        if h:
            continue
        o = scene[i]
        if noise_key is not None and (sensor.miss_prob > 0 or sensor.noise_sd_m > 0):
            keyed.seed(f"{noise_key}:{o.id}")
            rng = keyed
        if sensor.miss_prob > 0 and rng.random() < sensor.miss_prob:
            continue
        if sensor.noise_sd_m > 0:
            x = o.x + rng.gauss(0.0, sensor.noise_sd_m)
            o = actor_state(o.id, o.cls, x, o.y + rng.gauss(0.0, sensor.noise_sd_m), o.yaw, o.speed, o.length, o.width)
        out.append(o)
    return out
