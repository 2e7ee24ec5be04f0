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
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cloud_agent import kernels
from cloud_agent.risk import Hazard, HazardColumns
from common.geo import LocalFrame, heading_to_yaw
from common.messages import ObjectList, VehicleState, item_values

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
# the groups as numbers; classes not in _GROUP are one group (-1), as they are for _GROUP.get
_GROUP_CODE = {cls: ("veh", "vru").index(g) for cls, g in _GROUP.items()}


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


@dataclass(frozen=True, eq=False)
class Tracks(Sequence[Track]):
    """Many tracks as columns: ``x``, ``y``, ``yaw``, ``speed``, ``length``, ``width`` (n,)
    float64 and ``cls``, ``sources`` lists. What fusion hands on at load (thousands of
    detections a frame); it is a sequence of :class:`Track` too, so it serves wherever a
    list of tracks does (an item is made when asked for)."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray
    cls: list[str]
    sources: list[tuple[str, ...]]

    @classmethod
    def of(cls, tracks: Sequence[Track]) -> Tracks:
        if isinstance(tracks, Tracks):
            return tracks
        cols = [np.array([getattr(t, k) for t in tracks], dtype=np.float64) for k in _FLOAT_FIELDS]
        return cls(*cols, [t.cls for t in tracks], [t.sources for t in tracks])

    def __len__(self) -> int:
        return len(self.cls)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return self.take(range(len(self))[k])
        return Track(float(self.x[k]), float(self.y[k]), float(self.yaw[k]), float(self.speed[k]),
                     float(self.length[k]), float(self.width[k]), self.cls[k], self.sources[k])

    def take(self, idx) -> Tracks:
        """The tracks at the positions ``idx``, in that order."""
        at = np.asarray(idx, dtype=np.intp)
        pick = at.tolist()
        cls, sources = self.cls, self.sources
        return Tracks(self.x[at], self.y[at], self.yaw[at], self.speed[at], self.length[at], self.width[at],
                      [cls[i] for i in pick], [sources[i] for i in pick])

    def tracks(self) -> list[Track]:
        return list(map(Track, *(getattr(self, f).tolist() for f in _FLOAT_FIELDS), self.cls, self.sources))


_FLOAT_FIELDS = ("x", "y", "yaw", "speed", "length", "width")


def predict(x: float, y: float, yaw: float, speed: float, dt_s: float) -> tuple[float, float]:
    return x + speed * dt_s * math.cos(yaw), y + speed * dt_s * math.sin(yaw)


def detections_at(frame: LocalFrame, msg: ObjectList, now_ns: int, site_xy: tuple | None = None) -> list[Track]:
    """The detections of ``msg`` in the site frame, each predicted to ``now_ns`` (:func:`predict`);
    ``site_xy`` their x and y lists in the site frame if already taken (``frame.to_local``)."""
    if not msg.objects:
        return []
    dt = (now_ns - msg.stamp_ns) / 1e9
    objs = msg.objects
    if site_xy is None:
        xs, ys = frame.to_local(np.array([o.lat_deg for o in objs], dtype=np.float64),
                                np.array([o.lon_deg for o in objs], dtype=np.float64))  # one call for all
        site_xy = xs.tolist(), ys.tolist()
    src, cos, sin = (msg.source,), math.cos, math.sin
    out = []
    for o, x, y in zip(objs, *site_xy):
        yaw = heading_to_yaw(o.heading_deg)
        step = o.speed_mps * dt  # predict(), inline
        out.append(Track(x + step * cos(yaw), y + step * sin(yaw), yaw, o.speed_mps, o.length_m, o.width_m, o.cls, src))
    return out


@dataclass(frozen=True, eq=False)
class Detected:
    """One ObjectList's detections in the site frame at its measurement stamp (not yet
    predicted), as columns: ``x``, ``y``, ``yaw``, ``speed``, ``length``, ``width`` (n,)
    float64 and ``cls``. Taken from the message once (the cloud does it as the list comes
    in, for its plausibility checks, and keeps them with the list for :func:`detections`)."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray
    cls: list[str]

    @classmethod
    def of(cls, frame: LocalFrame, msg: ObjectList) -> Detected:
        if not msg.objects:
            empty = np.zeros(0)
            return cls(empty, empty, empty, empty, empty, empty, [])
        lat, lon, heading, speed, length, width, classes = item_values(msg, _COLUMNS)  # as decoded, if just now
        x, y = frame.to_local(np.array(lat, dtype=np.float64), np.array(lon, dtype=np.float64))  # one call for the list
        yaw = (90.0 - np.array(heading, dtype=np.float64)) * _DEG  # heading_to_yaw
        return cls(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64), yaw,
                   np.array(speed, dtype=np.float64), np.array(length, dtype=np.float64),
                   np.array(width, dtype=np.float64), classes)

    def __len__(self) -> int:
        return len(self.cls)

    def take(self, keep: np.ndarray) -> Detected:
        """The detections where the bool (n,) ``keep`` is True, in order."""
        cls = self.cls
        return Detected(self.x[keep], self.y[keep], self.yaw[keep], self.speed[keep], self.length[keep],
                        self.width[keep], [c for c, k in zip(cls, keep.tolist()) if k])


def detections(frame: LocalFrame, msgs: Sequence[ObjectList], now_ns: int,
               columns: Sequence[Detected] | None = None) -> Tracks:
    """The detections of all ``msgs``, message by message, as :func:`detections_at` gives
    each (the same values: math's cos and sin, :func:`predict`'s operations), in columns
    (for many: no Track per detection). ``columns``: each message's :class:`Detected`,
    when the caller has them already (else they are taken here)."""
    cols = [Detected.of(frame, m) for m in msgs] if columns is None else columns
    counts = [len(c) for c in cols]
    if not sum(counts):
        return Tracks.of([])
    dt = np.array([(now_ns - m.stamp_ns) / 1e9 for m in msgs], dtype=np.float64).repeat(counts)
    x, y, yaw, speed, length, width = (np.concatenate([getattr(c, k) for c in cols]) for k in _FLOAT_FIELDS)
    step = speed * dt
    y_list = yaw.tolist()
    x = x + step * np.array(list(map(math.cos, y_list)), dtype=np.float64)
    y = y + step * np.array(list(map(math.sin, y_list)), dtype=np.float64)
    return Tracks(x, y, yaw, speed, length, width, [c for col in cols for c in col.cls],
                  [(m.source,) for m, n in zip(msgs, counts) for _ in range(n)])


_DEG = math.pi / 180.0  # math.radians multiplies by this
_COLUMNS = ("lat_deg", "lon_deg", "heading_deg", "speed_mps", "length_m", "width_m", "cls")  # Detected.of's


def vehicle_at(frame: LocalFrame, st: VehicleState, now_ns: int) -> Track:
    x, y = frame.to_local(st.lat_deg, st.lon_deg)
    yaw = heading_to_yaw(st.heading_deg)
    px, py = predict(float(x), float(y), yaw, st.speed_mps, (now_ns - st.stamp_ns) / 1e9)
    return Track(px, py, yaw, st.speed_mps, st.length_m, st.width_m, "car", (st.source,))


def associate(tracks: Sequence[Track], gate_m: float = DEFAULT_GATE_M) -> Sequence[Track]:
    """Greedy nearest-neighbour merge of detections from different sources.

    Tracks are taken in source order; each joins the nearest group (measured to the
    group's first track, ties to the later group) within ``gate_m`` of a compatible
    class that holds none of its sources, else starts a group; a group is one track,
    its members' mean (:func:`_mean`). The pairs of tracks near enough to matter are
    found first (:func:`_earlier_neighbours`), so the walk in source order only looks
    at those (the same result as the scan over every group, which
    tests/reference_fusion.py keeps as the test's oracle). Given :class:`Tracks`, it
    gives Tracks (the means column by column, :func:`_means`); given a list, a list."""
    if isinstance(tracks, Tracks):
        cols = tracks.take(sorted(range(len(tracks)), key=tracks.sources.__getitem__))  # stable, as sorted()
        jit = kernels.get()
        ends, a, dist = _earlier_neighbours(cols.x, cols.y, cols.cls, gate_m, arrays=jit is not None)
        masks = _source_masks(cols.sources) if jit is not None else None
        if masks is not None:  # compiled: the same groups
            group, first = jit.groups(masks, np.asarray(ends, dtype=np.intp), np.asarray(a, dtype=np.intp),
                                      np.asarray(dist, dtype=np.float64), float(gate_m))
            first = first.tolist()
        else:
            if jit is not None:  # arrays, for the kernel it could not take (past 63 sources)
                ends, a, dist = (np.asarray(v).tolist() for v in (ends, a, dist))
            group, first = _groups(cols.sources, ends, a, dist, gate_m)
            group = np.array(group, dtype=np.intp)
        return cols if len(first) == len(cols) else _means(cols, group, first)
    order = sorted(tracks, key=lambda t: t.sources)
    ends, a, dist = _earlier_neighbours([t.x for t in order], [t.y for t in order], [t.cls for t in order], gate_m)
    group, first = _groups([t.sources for t in order], ends, a, dist, gate_m)
    merged: list[list[Track]] = [[] for _ in first]
    for g, t in zip(group, order, strict=True):
        merged[g].append(t)
    return [_mean(g) for g in merged]


def _source_masks(sources: list[tuple[str, ...]]) -> np.ndarray | None:
    """Each track's sources as the bits of one int64 (a bit a source, in the order first seen), for the
    compiled :func:`_groups`; None past 63 sources."""
    bit: dict[str, int] = {}
    of: dict[tuple[str, ...], int] = {}
    out = []
    for src in sources:
        m = of.get(src)
        if m is None:
            m = 0
            for name in src:
                b = bit.get(name)
                if b is None:
                    b = bit[name] = len(bit)
                    if b > 62:
                        return None
                m |= 1 << b
            of[src] = m
        out.append(m)
    return np.array(out, dtype=np.int64)


def _groups(sources: list[tuple[str, ...]], ends: list[int], a: list[int], dist: list[float],
            gate_m: float) -> tuple[list[int], list[int]]:
    """The walk of :func:`associate` over tracks in source order with the candidates of
    :func:`_earlier_neighbours`: the group of each track, and the track that started
    each group."""
    group = [-1] * len(sources)
    first: list[int] = []
    held: list[set[str]] = []  # the sources of each group
    for i, src in enumerate(sources):
        best, best_d = -1, gate_m
        for k in range(ends[i], ends[i + 1]):
            j = a[k]
            if first[group[j]] == j and dist[k] <= best_d and held[group[j]].isdisjoint(src):
                best, best_d = group[j], dist[k]
        if best < 0:
            group[i] = len(first)
            first.append(i)
            held.append(set(src))
        else:
            group[i] = best
            held[best].update(src)
    return group, first


_SMALL = 64  # pairs: up to this many, plain loops are faster than numpy's set-up


def _earlier_neighbours(x, y, cls: list[str], gate_m: float, arrays: bool = False) -> tuple:
    """For each track (at ``x``, ``y``, of class ``cls``) the earlier tracks of its class
    group within ``gate_m`` of it, earliest first, with their distance: track k's are
    ``a[ends[k]:ends[k + 1]]``, at ``dist[ends[k]:ends[k + 1]]``; lists, or with ``arrays``
    numpy arrays where numpy found them (for the compiled walk)."""
    n = len(cls)
    if n * (n - 1) // 2 <= _SMALL:
        xs, ys = (v if type(v) is list and all(type(e) is float for e in v)  # as floats already
                  else np.asarray(v, dtype=np.float64).tolist() for v in (x, y))
        kinds = [_GROUP.get(c) for c in cls]
        ends, a, dist = [0], [], []
        for k in range(n):
            xk, yk, kind = xs[k], ys[k], kinds[k]
            for i in range(k):
                if kinds[i] != kind or abs(xs[i] - xk) > gate_m:  # hypot is never below |dx|
                    continue
                d = math.hypot(xs[i] - xk, ys[i] - yk)
                if d <= gate_m:
                    a.append(i)
                    dist.append(d)
            ends.append(len(a))
        return ends, a, dist
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    kind = np.array([_GROUP_CODE.get(c, -1) for c in cls])
    i, k = _near_pairs(x, y, x, y, gate_m, once=True)
    ok = kind[i] == kind[k]
    i, k = i[ok], k[ok]
    first = np.argsort(k * n + i, kind="stable")  # by the later track, then by the earlier (np.lexsort((i, k)))
    i, k = i[first], k[first]
    dist = np.array(list(map(math.hypot, (x[i] - x[k]).tolist(), (y[i] - y[k]).tolist())), dtype=np.float64)
    near = np.flatnonzero(dist <= gate_m)  # math.hypot's values, compared and kept in numpy
    ends = np.searchsorted(k.take(near), np.arange(n + 1))
    if arrays:
        return ends, i.take(near), dist.take(near)
    return ends.tolist(), i.take(near).tolist(), dist.take(near).tolist()


def _near_pairs(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray, reach,
                once: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) of a point of a and a point of b at most ``reach`` (one for all,
    or one per point of a) apart, and maybe a hair farther: callers decide on their own
    exact distance. The points of b are bucketed in square cells at least a little wider
    than the largest reach (wider where the points spread far: at most ``_MAX_CELLS``), so
    a pair is looked for only in the 3 x 3 cells around each point of a. ``once`` (a and b
    the same points): each pair of two points once, as (i, j) with i < j, looked for in a
    point's own cell after it and in the 4 cells after that cell."""
    empty = np.zeros(0, dtype=np.intp)
    if not len(ax) or not len(bx):
        return empty, empty
    reach = np.broadcast_to(np.asarray(reach, dtype=np.float64), ax.shape)
    ox, oy = min(ax.min(), bx.min()), min(ay.min(), by.min())
    span = max(ax.max(), bx.max()) - ox, max(ay.max(), by.max()) - oy
    h = max(float(reach.max()) * 1.001, 1e-6, math.sqrt((span[0] + 1) * (span[1] + 1) / _MAX_CELLS))
    nx, ny = int(span[0] / h) + 3, int(span[1] / h) + 3  # a free cell either side
    jit = kernels.get()
    if jit is not None:  # compiled: the same pairs (in another order; every caller sorts them)
        return jit.near_pairs(np.ascontiguousarray(ax, dtype=np.float64), np.ascontiguousarray(ay, dtype=np.float64),
                              np.ascontiguousarray(bx, dtype=np.float64), np.ascontiguousarray(by, dtype=np.float64),
                              np.array(reach, dtype=np.float64), float(h), float(ox), float(oy), nx, ny, bool(once))
    akey = (np.floor((ax - ox) / h).astype(np.intp) + 1) * ny + np.floor((ay - oy) / h).astype(np.intp) + 1
    bkey = (np.floor((bx - ox) / h).astype(np.intp) + 1) * ny + np.floor((by - oy) / h).astype(np.intp) + 1
    border = np.argsort(bkey, kind="stable")  # b's points cell by cell
    count = np.bincount(bkey, minlength=nx * ny)
    start = count.cumsum() - count
    if once:
        around = np.array([0, 1, ny - 1, ny, ny + 1], dtype=np.intp)  # its own cell first
    else:
        around = np.array([dx * ny + dy for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.intp)
    want = (akey[:, None] + around).ravel()  # the cells around every point of a
    lo, n = start[want], count[want]
    if once:  # in its own cell, the points after it in b's cell order only
        after = np.empty(len(border), dtype=np.intp)
        after[border] = np.arange(1, len(border) + 1)
        n[::len(around)] += lo[::len(around)] - after
        lo[::len(around)] = after
    cell = np.arange(len(want)).repeat(n)
    i = cell // len(around)
    j = border[lo[cell] + (np.arange(len(cell)) - (n.cumsum() - n).repeat(n))]
    if once:
        i, j = np.minimum(i, j), np.maximum(i, j)
    dx, dy = bx[j] - ax[i], by[j] - ay[i]
    slack = reach[i] * (1 + 1e-9) + 1e-9
    near = dx * dx + dy * dy <= slack * slack
    return i[near], j[near]


_MAX_CELLS = 1 << 16  # the cell table of _near_pairs: 0.5 MB at most


def _means(cols: Tracks, group: np.ndarray, first: list[int]) -> Tracks:
    """One track per group of ``cols`` (``group`` (n,) each track's, ``first`` each group's
    first track): a group of one is that track; of more, the mean of its members' position
    and speed (summed in their order), their mean heading on the circle, the class and size
    of the largest footprint (the first of equal ones) and all their sources in order."""
    n_groups = len(first)
    count = np.bincount(group, minlength=n_groups)
    one = count == 1

    def mean(v: np.ndarray) -> np.ndarray:
        return np.where(one, v[first], np.bincount(group, weights=v, minlength=n_groups) / count)

    yaws = cols.yaw.tolist()
    sx = np.bincount(group, weights=list(map(math.cos, yaws)), minlength=n_groups)
    sy = np.bincount(group, weights=list(map(math.sin, yaws)), minlength=n_groups)
    yaw = np.where(one, cols.yaw[first], list(map(math.atan2, sy.tolist(), sx.tolist())))
    by_size = np.argsort(-(cols.length * cols.width), kind="stable")  # each group's largest first, in order:
    by_size = by_size[np.argsort(group[by_size], kind="stable")]  # np.lexsort((pos, -area, group))
    big = by_size[count.cumsum() - count]
    sources = [()] * n_groups
    for g, src in zip(group.tolist(), cols.sources):
        sources[g] += src
    return Tracks(mean(cols.x), mean(cols.y), yaw, mean(cols.speed), cols.length[big], cols.width[big],
                  [cols.cls[b] for b in big.tolist()], sources)


def _mean(group: list[Track]) -> Track:
    """One group's track, as :func:`_means` makes it, in plain Python: the same sums in
    the same order (from 0.0, one member after another, as numpy's bincount adds)."""
    if len(group) == 1:
        return group[0]
    x = y = speed = sx = sy = 0.0
    big = group[0]
    for t in group:
        x += t.x
        y += t.y
        speed += t.speed
        sx += math.cos(t.yaw)
        sy += math.sin(t.yaw)
        if t.length * t.width > big.length * big.width:
            big = t
    n = len(group)
    return Track(x / n, y / n, math.atan2(sy, sx), speed / n, big.length, big.width, big.cls,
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


def remove_egos(tracks: Sequence[Track], egos: list[Track], gate_m: float = DEFAULT_EGO_GATE_M,
                ages_s: list[float] | None = None) -> tuple[Sequence[Track], int]:
    """Drop tracks that are an ICV itself; returns (hazards, how many were removed), the
    hazards :class:`Tracks` if the tracks were, else a list.

    Only a track that :func:`could_be_ego` (class, size, speed) is ever a candidate. Every
    candidate within ``gate_m`` of an ICV goes (its own detections, by more than one unit);
    an ICV that matched none there takes the one nearest candidate within ``gate_m + 0.5 *
    speed * age``, where ``age`` is how old its state was (over a slow link its speed may
    have changed since: without this a late state leaves the ICV's own detection behind as
    a hazard in its path). An ICV matched within ``gate_m`` takes nothing farther: that
    wider gate once took the parked truck beside the lane as well. Only the track-ICV
    pairs within the wider gate are looked at (:func:`_track_ego_pairs`)."""
    ages = [max(ages_s[i] if ages_s else 0.0, 0.0) for i in range(len(egos))]
    if not len(tracks) or not egos:
        return (tracks if isinstance(tracks, Tracks) else list(tracks)), 0
    grown = [gate_m + 0.5 * e.speed * ages[i] for i, e in enumerate(egos)]
    reach = [max(gate_m, g) for g in grown]
    pairs = []  # (track, ICV, distance) of the candidates within the wider gate, by track, then by ICV
    cols = isinstance(tracks, Tracks)
    xs, ys = (tracks.x.tolist(), tracks.y.tolist()) if cols else ([t.x for t in tracks], [t.y for t in tracks])
    for j, i in _track_ego_pairs(xs, ys, egos, reach):
        e = egos[i]
        d = math.hypot(xs[j] - e.x, ys[j] - e.y)
        if d <= reach[i] and could_be_ego(tracks[j], e, ages[i]):
            pairs.append((j, i, d))
    gone, matched = set(), set()
    for j, i, d in pairs:
        if d <= gate_m:
            gone.add(j)
            matched.add(i)
    removed = len(gone)
    for i in range(len(egos)):
        if i in matched:
            continue
        near = [(d, j) for j, k, d in pairs if k == i and j not in gone and d <= grown[i]]
        if near:  # the nearest; ties to the earlier track, as the hazards keep their order
            gone.add(min(near)[1])
            removed += 1
    if isinstance(tracks, Tracks):
        return tracks.take([j for j in range(len(tracks)) if j not in gone]), removed
    return [t for j, t in enumerate(tracks) if j not in gone], removed


def _track_ego_pairs(xs: list[float], ys: list[float], egos: list[Track], reach: list[float]) -> list[tuple[int, int]]:
    """(track, ICV) index pairs of the tracks at ``xs``, ``ys``, by track, then by ICV:
    every pair within the ICV's ``reach``, and maybe some a hair farther (the caller measures)."""
    if len(xs) * len(egos) <= _SMALL:
        return [(j, i) for j in range(len(xs)) for i in range(len(egos))]
    ei, ti = _near_pairs(np.array([e.x for e in egos], dtype=np.float64),
                         np.array([e.y for e in egos], dtype=np.float64),
                         np.array(xs, dtype=np.float64), np.array(ys, dtype=np.float64), np.array(reach))
    first = np.argsort(ti * len(egos) + ei, kind="stable")  # by track, then by ICV (np.lexsort((ei, ti)))
    return list(zip(ti[first].tolist(), ei[first].tolist()))


def to_hazards(tracks: Sequence[Track]) -> list[Hazard] | HazardColumns:
    """The tracks as the risk model's hazards: :class:`HazardColumns` for :class:`Tracks`,
    else a list of :class:`Hazard`."""
    if isinstance(tracks, Tracks):
        return HazardColumns(tracks.x, tracks.y, tracks.yaw, tracks.speed, tracks.length, tracks.width, tracks.cls)
    return [Hazard(t.x, t.y, t.yaw, t.speed, t.length, t.width, t.cls) for t in tracks]
