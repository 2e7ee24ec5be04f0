"""Our messages as Foxglove's well-known types: one conversion for the export and the live server.

:class:`Scene` takes the site's messages (as an agent accepted them) and answers with
:class:`Out` items, each a topic, a schema name and a JSON-ready dict that validates
against that schema: Foxglove's own published JSON Schemas for the ``foxglove.*`` types
(vendored in ``foxglove_schemas/``, MIT, see its NOTICE) and ours, in :data:`OWN_SCHEMAS`,
for the two JSON views Foxglove has no type for:

========================  ======================  ==============================================
topic                     schema                  from
========================  ======================  ==============================================
``/site``                 foxglove.SceneUpdate    SiteMap: lane lines and curbs (line strips)
``/site/fix``             foxglove.LocationFix    SiteMap: the WGS84 origin of the frame
``/risk``                 foxglove.SceneUpdate    RiskMap: one flat cube per anchor, coloured
                                                  dark blue (0) .. dark red (1)
``/risk/grid``            foxglove.Grid           RiskMap: the anchors binned into cells of the
                                                  map's resolution (float32 risk, NaN: no anchor)
``/objects``              foxglove.SceneUpdate    ObjectList: an oriented cube and a label
                                                  (class and id) per detection, an entity per RSU
``/icvs``                 foxglove.SceneUpdate    VehicleState: a white cube and id, mode, speed
``/paths``                foxglove.SceneUpdate    PlannedPath: a yellow line strip per vehicle
``/icv/<id>/fix``         foxglove.LocationFix    VehicleState: WGS84 position
``/rsu/<id>/fix``         foxglove.LocationFix    ObjectList: the sensor's WGS84 position
``/icv/<id>/mode``        vrc.VehicleMode         VehicleState: mode, speed, acceleration
``/agents/<role>/<id>``   vrc.Health              Health: counters, values and the receive
                                                  links' statistics (``link:NAME:STAT``)
========================  ======================  ==============================================

The frame ``site`` is the site's local east-north-up frame: x east, y north [m], z up
from the ground, in the transverse Mercator projection centred on the SiteMap's origin
(``origin_lat_deg``, ``origin_lon_deg``; :class:`common.geo.LocalFrame`), so a metre in
it is a metre on the ground near the site. ``/site/fix`` states that origin as a
LocationFix. A message's ``timestamp`` is its ``stamp_ns``.
"""

from __future__ import annotations

import base64
import functools
import json
import math
from dataclasses import dataclass
from importlib import resources
from typing import Any, NamedTuple

import numpy as np

from common import keys
from common.geo import LocalFrame, heading_to_yaw
from common.messages import Health, ObjectList, PlannedPath, RiskMap, SiteMap, VehicleState

FRAME = "site"
CUBE_HEIGHT_M = {"pedestrian": 1.7, "cyclist": 1.6, "car": 1.5, "truck": 3.2, "bus": 3.0, "unknown": 1.5}
ICV_HEIGHT_M = 1.5
RISK_Z_M = 0.02
FOXGLOVE_TYPES = ("foxglove.SceneUpdate", "foxglove.LocationFix", "foxglove.Grid")
GRID_FLOAT32 = 7  # foxglove.NumericType FLOAT32


class Out(NamedTuple):
    topic: str
    schema: str  # a key of schemas()
    msg: dict


_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
         "required": ["sec", "nsec"]}
_NUM_MAP = {"type": "object", "additionalProperties": {"type": "number"}}
OWN_SCHEMAS: dict[str, dict] = {
    "vrc.VehicleMode": {
        "title": "vrc.VehicleMode", "description": "A vehicle's driving mode and motion, from its VehicleState",
        "type": "object", "required": ["timestamp", "vehicle", "mode", "speed_mps", "accel_mps2"],
        "properties": {"timestamp": _TIME, "vehicle": {"type": "string"},
                       "mode": {"type": "string", "description": "cooperative, degraded, autonomous or stopped"},
                       "speed_mps": {"type": "number"}, "accel_mps2": {"type": "number"}}},
    "vrc.Health": {
        "title": "vrc.Health", "description": "An agent's Health: counters, values, each receive link's statistics",
        "type": "object", "required": ["timestamp", "role", "id", "counters", "values", "links"],
        "properties": {"timestamp": _TIME, "role": {"type": "string"}, "id": {"type": "string"},
                       "counters": _NUM_MAP, "values": _NUM_MAP,
                       "links": {"type": "object", "additionalProperties": _NUM_MAP,
                                 "description": "link name -> statistic -> value (the link:NAME:STAT entries)"}}},
}


@functools.cache
def schemas() -> dict[str, dict]:
    """Schema name -> JSON Schema document: Foxglove's (vendored, unchanged) and ours."""
    base = resources.files("vrc.interop") / "foxglove_schemas"
    out = {name: json.loads((base / f"{name}.json").read_text(encoding="utf-8")) for name in FOXGLOVE_TYPES}
    return out | OWN_SCHEMAS


# --------------------------------------------------------------------------- small shapes
def time_of(ns: int) -> dict:
    ns = max(int(ns), 0)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def color(rgba) -> dict:
    r, g, b, a = (float(v) for v in rgba)
    return {"r": r, "g": g, "b": b, "a": a}


def pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> dict:
    return {"position": {"x": float(x), "y": float(y), "z": float(z)},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}}


def entity(ident: str, stamp_ns: int, **prims: list) -> dict:
    """A SceneEntity: every primitive array is present (the schema requires them), empty unless given."""
    e = {"timestamp": time_of(stamp_ns), "frame_id": FRAME, "id": ident, "lifetime": {"sec": 0, "nsec": 0},
         "frame_locked": False, "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
         "lines": [], "triangles": [], "texts": [], "models": []}
    for k, v in prims.items():
        if k not in e:
            raise KeyError(f"no primitive array {k!r} in a SceneEntity")
        e[k] = v
    return e


def scene_update(*entities: dict) -> dict:
    return {"deletions": [], "entities": list(entities)}


def cube(x: float, y: float, z: float, yaw: float, size: tuple[float, float, float], rgba) -> dict:
    return {"pose": pose(x, y, z, yaw), "size": {"x": float(size[0]), "y": float(size[1]), "z": float(size[2])},
            "color": color(rgba)}


def line_strip(points, z: float, thickness: float, rgba) -> dict:
    return {"type": 0, "pose": pose(0, 0), "thickness": float(thickness), "scale_invariant": False,
            "points": [{"x": float(x), "y": float(y), "z": float(z)} for x, y in points],
            "color": color(rgba), "colors": [], "indices": []}


def text(x: float, y: float, z: float, words: str, rgba=(1, 1, 1, 1), font_size: float = 14.0) -> dict:
    return {"pose": pose(x, y, z), "billboard": True, "font_size": float(font_size), "scale_invariant": True,
            "color": color(rgba), "text": words}


def location_fix(stamp_ns: int, frame_id: str, lat: float, lon: float) -> dict:
    return {"timestamp": time_of(stamp_ns), "frame_id": frame_id, "latitude": float(lat), "longitude": float(lon),
            "altitude": 0.0, "position_covariance": [0.0] * 9, "position_covariance_type": 0}


# the ``jet`` colour map's piecewise-linear channels, (x, value) knots (the values are continuous)
_JET = {"r": ((0.0, 0.0), (0.35, 0.0), (0.66, 1.0), (0.89, 1.0), (1.0, 0.5)),
        "g": ((0.0, 0.0), (0.125, 0.0), (0.375, 1.0), (0.64, 1.0), (0.91, 0.0), (1.0, 0.0)),
        "b": ((0.0, 0.5), (0.11, 1.0), (0.34, 1.0), (0.65, 0.0), (1.0, 0.0))}
_JET_N = 256
_jet_table: list[np.ndarray] = []


def _jet() -> np.ndarray:
    """(256, 4) RGBA: ``jet`` sampled at 256 even steps of [0, 1], as matplotlib's table of it is
    (the channels interpolated between their knots, alpha 1)."""
    if not _jet_table:
        inner = ((_JET_N - 1) * np.linspace(0.0, 1.0, _JET_N))[1:-1]  # in steps of the table
        rgb = []
        for knots in _JET.values():
            x, y = np.array(knots).T
            x = x * (_JET_N - 1)
            i = np.searchsorted(x, inner)  # the knot at or after each inner step
            frac = (inner - x[i - 1]) / (x[i] - x[i - 1])
            rgb.append(np.concatenate([[y[0]], frac * (y[i] - y[i - 1]) + y[i - 1], [y[-1]]]))
        _jet_table.append(np.clip(np.stack([*rgb, np.ones(_JET_N)], axis=1), 0.0, 1.0))
    return _jet_table[0]


def risk_colors(risk: np.ndarray) -> np.ndarray:
    """(N, 4) RGBA in [0, 1]: the ``jet`` colour map, dark blue (0) .. dark red (1); a value
    falls in one of 256 equal bins of [0, 1] (1 in the last), NaN is transparent black. The
    colours of matplotlib's ``jet``, without importing matplotlib (most of a second)."""
    x = np.clip(np.asarray(risk), 0.0, 1.0)
    if x.dtype.kind != "f":
        x = x.astype(np.float64)
    bad = np.isnan(x)
    idx = np.minimum(np.where(bad, 0.0, x) * _JET_N, _JET_N - 1).astype(np.intp)
    out = _jet()[idx]
    out[bad] = 0.0
    return out


@dataclass(frozen=True)
class Raster:
    """The anchors binned into square cells of side ``cell_m``: cell (col, row) covers
    x in [x0 + col*cell_m, x0 + (col+1)*cell_m), y likewise from y0; ``cell[i]`` is anchor
    i's flat index (row * cols + col)."""

    x0: float
    y0: float
    cell_m: float
    cols: int
    rows: int
    cell: np.ndarray

    @classmethod
    def of(cls, anchors: np.ndarray, cell_m: float) -> Raster:
        lo = np.floor(anchors.min(axis=0) / cell_m) * cell_m if len(anchors) else np.zeros(2)
        ij = np.floor((anchors - lo) / cell_m).astype(np.int64) if len(anchors) else np.zeros((0, 2), np.int64)
        cols, rows = (int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1) if len(anchors) else (1, 1)
        return cls(float(lo[0]), float(lo[1]), float(cell_m), cols, rows, ij[:, 1] * cols + ij[:, 0])

    def values(self, risk: np.ndarray) -> np.ndarray:
        """(rows * cols,) float32, row-major from (x0, y0): the largest risk of a cell's anchors, NaN for none."""
        out = np.full(self.rows * self.cols, -np.inf)
        np.maximum.at(out, self.cell, risk)
        out[np.isneginf(out)] = np.nan
        return out.astype(np.float32)


def link_stats(counters: dict, values: dict) -> dict[str, dict[str, float]]:
    """``link:NAME:STAT`` entries of a Health, grouped: NAME -> STAT -> value."""
    out: dict[str, dict[str, float]] = {}
    for table in (counters, values):
        for k, v in table.items():
            if k.startswith("link:"):
                name, _, stat = k[5:].rpartition(":")
                out.setdefault(name, {})[stat] = v
    return out


# --------------------------------------------------------------------------- the scene
def topics_of(rsus: list[str], vehicles: list[str], agents: list[tuple[str, str]]) -> dict[str, str]:
    """Topic -> schema name of everything :class:`Scene` answers for a site with these
    roadside units, vehicles and (role, id) agents, before any message arrives (the live
    server advertises them at once)."""
    su, fix = "foxglove.SceneUpdate", "foxglove.LocationFix"
    out = {"/site": su, "/site/fix": fix, "/risk": su, "/risk/grid": "foxglove.Grid", "/objects": su, "/icvs": su,
           "/paths": su}
    out |= {f"/rsu/{r}/fix": fix for r in rsus}
    for v in vehicles:
        out |= {f"/icv/{v}/fix": fix, f"/icv/{v}/mode": "vrc.VehicleMode"}
    return out | {f"/agents/{role}/{ident}": "vrc.Health" for role, ident in agents}


class Scene:
    """Turns the site's messages into :class:`Out` items. It needs the SiteMap (for the
    frame's origin and the anchors) before anything with geometry: until then it answers
    only Health. ``risk_cubes=False`` leaves out the risk map's cubes on ``/risk`` (a
    quarter of a megabyte of JSON a frame) and keeps its Grid."""

    def __init__(self, risk_cubes: bool = True) -> None:
        self.risk_cubes = risk_cubes
        self.site_map: SiteMap | None = None
        self.frame: LocalFrame | None = None
        self.anchors: np.ndarray | None = None
        self.raster: Raster | None = None

    def on_site(self, sm: SiteMap, t_ns: int) -> list[Out]:
        self.site_map = sm
        self.anchors = sm.anchors_array()
        self.frame = LocalFrame(sm.origin_lat_deg, sm.origin_lon_deg)
        self.raster = Raster.of(self.anchors, sm.resolution_m)
        style = {"solid_line": ((1, 1, 1, 1), 0.15), "dashed_line": ((1, 1, 1, 0.6), 0.1),
                 "curb": ((0.5, 0.5, 0.5, 1), 0.25)}
        lines = []
        for st in sm.static:
            pts = np.frombuffer(st.points, dtype="<f4").reshape(-1, 2)
            if len(pts) >= 2:
                rgba, thick = style.get(st.type, ((0.7, 0.7, 0.7, 1), 0.1))
                lines.append(line_strip(pts, 0.0, thick, rgba))
        stamp = sm.stamp_ns or t_ns
        return [Out("/site", "foxglove.SceneUpdate", scene_update(entity(f"site/{sm.site}", stamp, lines=lines))),
                Out("/site/fix", "foxglove.LocationFix", location_fix(stamp, FRAME, sm.origin_lat_deg,
                                                                      sm.origin_lon_deg))]

    def convert(self, key: str, msg: Any, t_ns: int) -> list[Out]:
        """The items for one message received on ``key`` (none for what has no view here)."""
        if isinstance(msg, SiteMap):
            return self.on_site(msg, t_ns)
        k = keys.parse(key)
        ident = "" if k is None else k.id
        if isinstance(msg, Health):
            return [self.health(k.role if k is not None else msg.role, ident or msg.source, msg)]
        if self.frame is None:
            return []
        if isinstance(msg, RiskMap):
            return self.risk(msg)
        if isinstance(msg, ObjectList):
            return self.objects(ident, msg)
        if isinstance(msg, VehicleState):
            return self.icv(ident, msg)
        if isinstance(msg, PlannedPath):
            return self.path(ident, msg)
        return []

    def risk(self, rm: RiskMap) -> list[Out]:
        risk = rm.risk_array()
        if len(risk) != len(self.anchors):
            return []  # another layout than the SiteMap's
        side = float(self.site_map.resolution_m * 0.9)
        cubes = []
        if self.risk_cubes:  # what cube(x, y, RISK_Z_M, 0.0, (side, side, 0.04), (r, g, b, 0.8)) gives, per anchor
            z, h = float(RISK_Z_M), 0.04
            rgb = risk_colors(risk)[:, :3].tolist()
            cubes = [{"pose": {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0,
                                                                                      "w": 1.0}},
                      "size": {"x": side, "y": side, "z": h}, "color": {"r": r, "g": g, "b": b, "a": 0.8}}
                     for (x, y), (r, g, b) in zip(self.anchors.tolist(), rgb, strict=True)]
        r = self.raster
        grid = {"timestamp": time_of(rm.stamp_ns), "frame_id": FRAME, "pose": pose(r.x0, r.y0, RISK_Z_M),
                "column_count": r.cols, "cell_size": {"x": r.cell_m, "y": r.cell_m}, "row_stride": r.cols * 4,
                "cell_stride": 4, "fields": [{"name": "risk", "offset": 0, "type": GRID_FLOAT32}],
                "data": base64.b64encode(r.values(risk).astype("<f4").tobytes()).decode("ascii")}
        out = [Out("/risk/grid", "foxglove.Grid", grid)]
        if self.risk_cubes:
            out.insert(0, Out("/risk", "foxglove.SceneUpdate", scene_update(entity("risk", rm.stamp_ns, cubes=cubes))))
        return out

    def objects(self, rsu: str, ol: ObjectList) -> list[Out]:
        cubes, texts = [], []
        for o in ol.objects:
            x, y = self.frame.to_local(o.lat_deg, o.lon_deg)
            h = CUBE_HEIGHT_M.get(o.cls, 1.5)
            cubes.append(cube(x, y, h / 2, heading_to_yaw(o.heading_deg), (max(o.length_m, 0.3), max(o.width_m, 0.3),
                                                                            h),
                              (1.0, 0.4, 0.8, 0.7) if o.cls == "pedestrian" else (0.2, 0.8, 1.0, 0.6)))
            texts.append(text(x, y, h + 0.8, f"{o.cls} {o.obj_id}", font_size=12.0))
        return [Out("/objects", "foxglove.SceneUpdate",
                    scene_update(entity(f"rsu/{rsu}", ol.stamp_ns, cubes=cubes, texts=texts))),
                Out(f"/rsu/{rsu}/fix", "foxglove.LocationFix",
                    location_fix(ol.stamp_ns, f"rsu/{rsu}", ol.sensor_lat_deg, ol.sensor_lon_deg))]

    def local_pose(self, st: VehicleState) -> tuple[float, float, float]:
        """A vehicle's (x, y, yaw) in the site frame."""
        x, y = self.frame.to_local(st.lat_deg, st.lon_deg)
        return float(x), float(y), heading_to_yaw(st.heading_deg)

    def icv(self, vid: str, st: VehicleState) -> list[Out]:
        x, y, yaw = self.local_pose(st)
        body = cube(x, y, ICV_HEIGHT_M / 2, yaw, (st.length_m, st.width_m, ICV_HEIGHT_M), (1, 1, 1, 1))
        label = text(x, y, ICV_HEIGHT_M + 1.0, f"{vid} {st.mode} {st.speed_mps:.1f} m/s")
        mode = {"timestamp": time_of(st.stamp_ns), "vehicle": vid, "mode": st.mode,
                "speed_mps": float(st.speed_mps), "accel_mps2": float(st.accel_mps2)}
        return [Out("/icvs", "foxglove.SceneUpdate",
                    scene_update(entity(f"icv/{vid}", st.stamp_ns, cubes=[body], texts=[label]))),
                Out(f"/icv/{vid}/fix", "foxglove.LocationFix",
                    location_fix(st.stamp_ns, f"icv/{vid}", st.lat_deg, st.lon_deg)),
                Out(f"/icv/{vid}/mode", "vrc.VehicleMode", mode)]

    def path(self, vid: str, pp: PlannedPath) -> list[Out]:
        line = line_strip(pp.points_array(), 0.1, 0.3, (1.0, 1.0, 0.0, 1.0))
        return [Out("/paths", "foxglove.SceneUpdate", scene_update(entity(f"path/{vid}", pp.stamp_ns, lines=[line])))]

    def health(self, role: str, ident: str, h: Health) -> Out:
        counters = {k: int(v) for k, v in h.counters.items()}
        values = {k: float(v) for k, v in h.values.items() if math.isfinite(v)}
        return Out(f"/agents/{role}/{ident}", "vrc.Health",
                   {"timestamp": time_of(h.stamp_ns), "role": role, "id": ident, "counters": counters,
                    "values": values, "links": link_stats(counters, values)})
