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
_TO = np.array([2, 3, 4, 1])  # the column of the corner each edge runs to (corner k to k + 1)
_SIGNS = tuple(zip(_ALONG.tolist(), _ACROSS.tolist()))  # _occluded_loop: the centre's and corners' signs
_EDGES = ((1, 2), (2, 3), (3, 4), (4, 1))  # _occluded_loop: each edge's corners (indices of _SIGNS)
LOOP_MAX_PAIRS = 30  # occluded_all: targets x other objects up to which the plain loop is the faster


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
    footprint (a proper crossing, as :func:`common.geometry.segments_intersect`).

    A small scene (a vehicle's few objects in view, a unit's handful) is tested in a plain
    loop that stops at a sight line's first blocking edge and at a target's first clear
    sight line; a larger one in numpy, every pair at once. Both make every float the same
    way (one IEEE operation after another, in the same order), so they tell the same."""
    n = len(scene)
    idx = list(range(n)) if targets is None else list(targets)
    if n < 2 or not idx:
        return np.zeros(len(idx), dtype=bool)
    box = np.array([(o.x, o.y, o.yaw, o.length, o.width) for o in scene], dtype=np.float64)
    if len(idx) * (n - 1) <= LOOP_MAX_PAIRS:
        return _occluded_loop(sensor, scene, idx, box)
    return _occluded_arrays(sensor, scene, idx, targets is None, box)


def _occluded_loop(sensor: SensorSpec, scene: list[ActorState], idx: list[int], box: np.ndarray) -> np.ndarray:
    """:func:`occluded_all` target by target, in Python floats: the values numpy's way makes
    (the yaws' cosines and sines from numpy, as there; the rest the same operations on the
    same doubles), with the loops cut short where the answer is known."""
    yaw = box[:, 2:3]
    cos, sin = np.cos(yaw).ravel().tolist(), np.sin(yaw).ravel().tolist()
    ex, ey = float(sensor.x), float(sensor.y)
    ends = []  # each object's centre and corners
    edges = []  # each footprint edge a -> b: its object's id, a, a -> b, eye -> a, eye -> b, the eye against it
    for (x, y, _, length, width), c, s, o in zip(box.tolist(), cos, sin, scene):
        hl, hw = length / 2.0, width / 2.0
        p = []
        for sa, sc in _SIGNS:
            lx, ly = hl * sa, hw * sc
            p.append((lx * c - ly * s + x, lx * s + ly * c + y))
        ends.append(p)
        for k, j in _EDGES:
            (ax, ay), (bx, by) = p[k], p[j]
            ux, uy, rx, ry = bx - ax, by - ay, ax - ex, ay - ey
            edges.append((o.id, ax, ay, ux, uy, rx, ry, bx - ex, by - ey, uy * rx - ux * ry))
    out = np.zeros(len(idx), dtype=bool)
    for t, i in enumerate(idx):
        tid = scene[i].id  # an object never blocks itself (nor another of its id)
        others = [e for e in edges if e[0] != tid]
        for px, py in ends[i]:
            vx, vy = px - ex, py - ey
            for _, ax, ay, ux, uy, rx, ry, rbx, rby, d1 in others:
                if d1 * (ux * (py - ay) - uy * (px - ax)) < 0 and (vx * ry - vy * rx) * (vx * rby - vy * rbx) < 0:
                    break  # this sight line is blocked
            else:
                break  # a clear sight line: visible
        else:
            out[t] = True  # every sight line blocked
    return out


def _occluded_arrays(sensor: SensorSpec, scene: list[ActorState], idx: list[int], whole: bool,
                     box: np.ndarray) -> np.ndarray:
    """:func:`occluded_all` in numpy: every sight line against every edge at once. ``box`` is
    the scene's (n, 5) x, y, yaw, length, width; ``whole``: the targets are the whole scene."""
    n = len(scene)
    # each object's centre and corners (n, 5) in x and y, the same floats as box_corners' ways of
    # making them; plain 2-D arrays, the few numpy calls on a small scene being what costs
    yaw = box[:, 2:3]
    c, s = np.cos(yaw), np.sin(yaw)
    lx, ly = box[:, 3:4] / 2.0 * _ALONG, box[:, 4:5] / 2.0 * _ACROSS
    cx = lx * c - ly * s + box[:, 0:1]
    cy = lx * s + ly * c + box[:, 1:2]
    ex, ey = sensor.x, sensor.y
    ax, ay = cx[:, 1:].ravel(), cy[:, 1:].ravel()  # (n * 4,) footprint edges, each running a -> b
    bx, by = cx.take(_TO, axis=1).ravel(), cy.take(_TO, axis=1).ravel()
    ux, uy = bx - ax, by - ay  # each edge's vector
    rx, ry = ax - ex, ay - ey  # from the eye to each a
    d1 = uy * rx - ux * ry  # the eye against each edge
    if whole:
        px, py = cx.reshape(-1, 1), cy.reshape(-1, 1)  # (T * 5, 1) sight-line ends
    else:
        px, py = cx.take(idx, axis=0).reshape(-1, 1), cy.take(idx, axis=0).reshape(-1, 1)
    d2 = ux * (py - ay) - uy * (px - ax)  # each sight-line end against each edge (T * 5, n * 4)
    vx, vy = px - ex, py - ey  # each sight line
    d3 = vx * ry - vy * rx  # each edge's ends against each sight line: a here, b in d3b
    d3b = vx * (by - ey) - vy * (bx - ex)
    hit = (d1 * d2 < 0) & (d3 * d3b < 0)
    ids = [o.id for o in scene]  # an object never blocks itself:
    if len(set(ids)) == n:  # ids all different, the target's own edges
        hit &= _not_own(n, tuple(idx))
    else:  # every object of the target's id
        ida = np.array(ids, dtype=object)
        hit &= np.repeat(np.repeat(ida[idx, None] != ida[None, :], 5, axis=0), 4, axis=1)
    return hit.any(axis=1).reshape(len(idx), 5).all(axis=1)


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
