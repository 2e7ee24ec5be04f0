"""Recorded data in a scenario: replayed detections, recorded tracks and an observed site.

An imported scenario (``vrc import``, :mod:`vrc.importers.v2x_seq`) keeps its data in
a sidecar file next to its TOML (an ``.npz`` of plain arrays, no pickles), which the
scenario names where it uses it:

* ``[[rsus]] replay = "FILE"``: the unit sends the recorded detections of its id
  (``objects/<id>/...``) at their own frames instead of sensing the truth;
* ``[[actors]] track = "FILE"``: the actor follows its recorded poses
  (``track/<id>/...``), and is off stage before its first and after its last one (half a frame either side);
  ``track/<id>/seen_by/<unit>`` names its ids in a replayed unit's detections, which a
  retimed actor (``track_rate``, ``track_offset_s``) takes along;
* ``[[icvs]] track = "FILE"``: the ICV starts at its recorded start; with
  ``loop = "open"`` it stays on the recorded trajectory; ``onboard = "FILE"``: its
  onboard sensor reports the recorded detections of ``objects/<id>/...``;
* ``[site] kind = "observed"`` with ``data = "FILE"``: the anchors and route
  lattices come from the file (``site/...``) instead of the parametric builder.

Everything here is pure but :func:`load_sidecar`, which reads the file once per path.
All positions are in the site's local frame (x east, y north [m]), yaws in radians
counter-clockwise from east, times in scenario seconds from the scene's first frame.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.errors import ConfigError
from common.sitemap import Route, Site, StaticFactor, _layout_id

OFFSTAGE_XY = 1.0e6  # where a recorded actor is before its first and after its last pose [m]
MAX_INTERP_GAP_S = 0.5  # a track is interpolated across gaps up to this long, held otherwise
ON_STAGE_MARGIN_S = 0.05  # a recorded pose stands for its frame: half a 10 Hz frame either side
SIDECAR_FORMAT = 1


@dataclass(frozen=True)
class Detections:
    """Recorded detections of one sensor, sorted by frame: ``frame`` (M,) int (index
    at ``rate_hz`` from the scene's first frame), ``obj`` (M,) int track ids, ``cls``
    (M,) class names, ``x``, ``y``, ``yaw``, ``speed``, ``length``, ``width`` (M,)."""

    rate_hz: float
    frame: np.ndarray
    obj: np.ndarray
    cls: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray

    @functools.cached_property
    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        frames = np.unique(self.frame)
        return frames, np.searchsorted(self.frame, frames, side="left")

    @property
    def frames(self) -> np.ndarray:
        """The frame indices that hold at least one detection."""
        return self._bounds[0]

    def rows(self, k: int) -> slice:
        """The rows of frame ``k`` (an empty slice when the frame is missing)."""
        lo = int(np.searchsorted(self.frame, k, side="left"))
        hi = int(np.searchsorted(self.frame, k, side="right"))
        return slice(lo, hi)

    def latest_frame(self, t: float) -> int | None:
        """The last recorded frame at or before scenario time ``t``."""
        frames = self.frames
        i = int(np.searchsorted(frames, math.floor(t * self.rate_hz + 1e-6), side="right")) - 1
        return None if i < 0 else int(frames[i])

    def retimed(self, ids, rate: float, offset_s: float, n_frames: int) -> Detections:
        """These detections with the objects ``ids`` retimed as a retimed recorded actor
        (:class:`TrackActor`): at frame k they are where they were at frame
        round((rate * k / rate_hz + offset_s) * rate_hz) (nowhere when that frame is
        outside their rows), their speeds times ``rate``; every other row as it was."""
        mine = np.isin(self.obj, np.asarray(list(ids), dtype=np.int64))
        if not mine.any():
            return self
        keep = ~mine
        cols = {k: getattr(self, k) for k in ("frame", "obj", "cls", "x", "y", "yaw", "speed", "length", "width")}
        src_rows = np.flatnonzero(mine)
        src_frame = self.frame[src_rows]
        ks = np.arange(int(n_frames))
        j = np.rint((rate * ks / self.rate_hz + offset_s) * self.rate_hz).astype(np.int64)
        new_rows, new_frames = [], []
        for k, jk in zip(ks, j):
            hit = src_rows[src_frame == jk]
            new_rows.extend(hit.tolist())
            new_frames.extend([k] * len(hit))
        idx = np.asarray(new_rows, dtype=np.int64)
        out = {k: np.concatenate([v[keep], v[idx]]) for k, v in cols.items()}
        out["frame"] = np.concatenate([self.frame[keep], np.asarray(new_frames, dtype=np.int64)])
        out["speed"] = np.concatenate([self.speed[keep], self.speed[idx] * rate])
        order = np.argsort(out["frame"], kind="stable")
        return Detections(rate_hz=self.rate_hz, **{k: v[order] for k, v in out.items()})

    def states(self, k: int, prefix: str = "obj"):
        """The detections of frame ``k`` as :class:`common.scenario.ActorState` objects."""
        from common.scenario import ActorState

        sl = self.rows(k)
        return [ActorState(f"{prefix}-{int(o)}", str(c), float(x), float(y), float(a), float(v), float(ln), float(w))
                for o, c, x, y, a, v, ln, w in zip(self.obj[sl], self.cls[sl], self.x[sl], self.y[sl],
                                                   self.yaw[sl], self.speed[sl], self.length[sl], self.width[sl])]


@dataclass(frozen=True)
class Track:
    """A recorded trajectory: ``t`` (K,) increasing scenario seconds, ``x``, ``y``,
    ``yaw``, ``speed`` (K,)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray

    def on_stage(self, t: float) -> bool:
        return bool(self.t[0] - ON_STAGE_MARGIN_S - 1e-9 <= t < self.t[-1] + ON_STAGE_MARGIN_S - 1e-9)

    def pose(self, t: float) -> tuple[float, float, float, float]:
        """(x, y, yaw, speed) at ``t``, linear between two poses (the shorter way round
        for the yaw) when they are at most ``MAX_INTERP_GAP_S`` apart, else the earlier
        one held; the end poses held beyond the ends."""
        ts = self.t
        if t <= ts[0]:
            i, f = 0, 0.0
        elif t >= ts[-1]:
            i, f = len(ts) - 1, 0.0
        else:
            i = int(np.searchsorted(ts, t, side="right")) - 1
            gap = ts[i + 1] - ts[i]
            f = (t - ts[i]) / gap if gap <= MAX_INTERP_GAP_S else 0.0
        if f == 0.0:
            return float(self.x[i]), float(self.y[i]), float(self.yaw[i]), float(self.speed[i])
        d_yaw = math.atan2(math.sin(self.yaw[i + 1] - self.yaw[i]), math.cos(self.yaw[i + 1] - self.yaw[i]))
        return (float(self.x[i] + f * (self.x[i + 1] - self.x[i])), float(self.y[i] + f * (self.y[i + 1] - self.y[i])),
                float(self.yaw[i] + f * d_yaw), float(self.speed[i] + f * (self.speed[i + 1] - self.speed[i])))

    @property
    def xy(self) -> np.ndarray:
        return np.stack([self.x, self.y], axis=1)


class TrackActor:
    """An actor of the scenario's truth that follows a recorded :class:`Track`: the
    same interface as :class:`common.scenario.ActorSpec` (``id``, ``cls``, ``length_m``,
    ``width_m``, ``profile``, ``state_at``). Off stage (more than half a frame,
    ``ON_STAGE_MARGIN_S``, before its first or after its last pose) it stands at
    ``OFFSTAGE_XY``, far outside any site, so no sensor sees it and no gap to it counts.
    Its ``profile`` is a placeholder that says "moving": its state depends on the time,
    so every user asks ``state_at`` at every instant. ``rate`` and ``offset_s`` retime the
    recording: at scenario time t it is where the track was at ``rate * t + offset_s``,
    its speed times ``rate`` (the safety experiment moves and speeds up a recorded
    pedestrian so)."""

    def __init__(self, actor_id: str, cls: str, length_m: float, width_m: float, track: Track,
                 rate: float = 1.0, offset_s: float = 0.0):
        from common.scenario import SpeedProfile

        self.id, self.cls, self.length_m, self.width_m, self.track = actor_id, cls, length_m, width_m, track
        self.rate, self.offset_s = float(rate), float(offset_s)
        self.profile = SpeedProfile((0.0,), (1.0,))
        self._last: tuple[float, object] | None = None

    def state_at(self, t: float):
        from common.scenario import ActorState

        if self._last is not None and self._last[0] == t:
            return self._last[1]
        tau = self.rate * t + self.offset_s if (self.rate != 1.0 or self.offset_s) else t
        if self.track.on_stage(tau):
            x, y, yaw, v = self.track.pose(tau)
            v *= self.rate
        else:
            x, y, yaw, v = OFFSTAGE_XY, OFFSTAGE_XY, 0.0, 0.0
        s = ActorState(self.id, self.cls, x, y, yaw, v, self.length_m, self.width_m)
        self._last = (t, s)
        return s


# --------------------------------------------------------------------------- the sidecar file
@functools.lru_cache(maxsize=8)
def _read(path: str, mtime_ns: int) -> dict[str, np.ndarray]:
    import zipfile  # here: every scenario's load imports this module, few read a data file (np.load imports it)

    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ConfigError(f"data file {path}: cannot read: {exc}") from exc


def load_sidecar(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a sidecar file (read once per path and modification time)."""
    try:
        st = path.stat()
    except OSError as exc:
        raise ConfigError(f"data file {path}: cannot read: {exc.strerror}") from exc
    data = _read(str(path), st.st_mtime_ns)
    fmt = data.get("format")
    if fmt is None or int(fmt) != SIDECAR_FORMAT:
        raise ConfigError(f"data file {path}: not a scenario data file of format {SIDECAR_FORMAT}")
    return data


def _need(data: dict, key: str, where: str) -> np.ndarray:
    if key not in data:
        raise ConfigError(f"{where}: the data file has no {key!r}", field=where, reason="missing_field")
    return data[key]


def detections_from(data: dict, unit: str, where: str) -> Detections:
    p = f"objects/{unit}/"
    cols = {k: _need(data, p + k, where) for k in ("frame", "obj", "cls", "x", "y", "yaw", "speed", "length", "width")}
    n = len(cols["frame"])
    if any(len(v) != n for v in cols.values()) or np.any(np.diff(cols["frame"]) < 0):
        raise ConfigError(f"{where}: the data file's {p}* arrays differ in length or are not sorted by frame",
                          field=where)
    rate = float(_need(data, p + "rate_hz", where))
    return Detections(rate_hz=rate, frame=cols["frame"].astype(np.int64), obj=cols["obj"].astype(np.int64),
                      cls=cols["cls"].astype(str), **{k: cols[k].astype(np.float64) for k in
                                                      ("x", "y", "yaw", "speed", "length", "width")})


def signal_states_from(data: dict, sid: str, where: str) -> tuple[list[float], list[str]]:
    """A recorded signal's states: ``signal/<id>/t`` (K,) increasing scenario seconds and
    ``signal/<id>/state`` (K,) each state from its time on."""
    p = f"signal/{sid}/"
    ts, st = _need(data, p + "t", where).astype(np.float64), _need(data, p + "state", where).astype(str)
    if len(ts) < 1 or len(ts) != len(st):
        raise ConfigError(f"{where}: the data file's signal {sid!r} is empty or uneven", field=where)
    return ts.tolist(), st.tolist()


def track_from(data: dict, tid: str, where: str) -> Track:
    p = f"track/{tid}/"
    cols = {k: _need(data, p + k, where).astype(np.float64) for k in ("t", "x", "y", "yaw", "speed")}
    if len(cols["t"]) < 1 or any(len(v) != len(cols["t"]) for v in cols.values()) or np.any(np.diff(cols["t"]) <= 0):
        raise ConfigError(f"{where}: the data file's track {tid!r} is empty, uneven or its times do not increase",
                          field=where)
    return Track(**cols)


def observed_site(params, data: dict, where: str):
    """The :class:`common.sitemap.Site` of an observed site: anchors, route lattices and
    static factors as the data file holds them (``site/...``); no lane markings, curbs
    or crosswalks unless the file has them."""

    anchors = _need(data, "site/anchors", where).astype(np.float64).reshape(-1, 2)
    routes = {}
    for rid in _need(data, "site/route_ids", where).astype(str).tolist():
        p = f"site/route/{rid}/"
        approach, _, maneuver = rid.partition("-")
        nodes = _need(data, p + "nodes", where).astype(np.int64)
        if nodes.size and (nodes.min() < 0 or nodes.max() >= len(anchors)):
            raise ConfigError(f"{where}: route {rid!r} names anchors the site does not have", field=where)
        routes[rid] = Route(
            route_id=rid, approach=approach, maneuver=maneuver, exit_arm=str(_need(data, p + "exit_arm", where)),
            s=_need(data, p + "s", where).astype(np.float64), zone=_need(data, p + "zone", where).astype(np.int64),
            q=_need(data, p + "q", where).astype(np.float64), xy=_need(data, p + "xy", where).astype(np.float64),
            nodes=nodes, preset=_need(data, p + "preset", where).astype(bool),
            legal_lanes=tuple(int(v) for v in _need(data, p + "legal_lanes", where)),
            col_lane=_need(data, p + "col_lane", where).astype(np.int64))
    static = []
    types = data.get("site/static_types", np.zeros(0, dtype=str)).astype(str).tolist()
    for i, kind in enumerate(types):
        static.append(StaticFactor(kind, _need(data, f"site/static/{i}", where).astype(np.float64).reshape(-1, 2)))
    crosswalks = [data[k].astype(np.float64).reshape(-1, 2) for k in sorted(data) if k.startswith("site/crosswalk/")]
    site = ObservedSite(params=params, anchors=anchors, routes=routes, static=static, crosswalks=crosswalks)
    site.layout_id = _layout_id(site)
    return site


class ObservedSite(Site):
    """A site whose anchors and routes come from data: its SiteMap carries no builder
    parameters (there are no lanes, widths or arms to tell)."""

    def to_message(self, *, source: str = "", stamp_ns: int = 0):
        return dataclasses.replace(super().to_message(source=source, stamp_ns=stamp_ns), params={})
