"""``vrc export --foxglove FILE OUT``: a recording as Foxglove's well-known schemas.

OUT is an MCAP file of JSON messages (message encoding ``json``) on channels whose
schemas are JSON Schema documents named after Foxglove's well-known types, so the
run opens in Foxglove's 3D and Map panels with nothing installed:

=====================  ======================  ==========================================
topic                  schema                  from
=====================  ======================  ==========================================
``/site``              foxglove.SceneUpdate    SiteMap: lane lines and curbs (line strips)
``/risk``              foxglove.SceneUpdate    RiskMap: one flat cube per anchor, coloured
                                               dark blue (0) .. dark red (1)
``/objects``           foxglove.SceneUpdate    ObjectList: an oriented cube per detection
                                               (one entity per roadside unit)
``/icvs``              foxglove.SceneUpdate    VehicleState: a white cube and the mode as text
``/paths``             foxglove.SceneUpdate    PlannedPath: a yellow line strip per vehicle
``/icv/<id>/fix``      foxglove.LocationFix    VehicleState: WGS84 position
``/rsu/<id>/fix``      foxglove.LocationFix    ObjectList: the sensor's WGS84 position
=====================  ======================  ==========================================

Geometry is in the frame ``site`` (x east, y north [m] from the site origin). Each
message's log time is the recorded one; its ``timestamp`` the message's ``stamp_ns``.
The schemas are written here from Foxglove's published field layout (only the fields
used are listed; Foxglove recognises the types by name).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from common.errors import ConfigError
from common.geo import LocalFrame, heading_to_yaw
from common.keys import id_from_key
from common.messages import ObjectList, PlannedPath, RiskMap, SiteMap, VehicleState
from runtime.agentmain import ArgParser, guard
from runtime.recording import read_decoded
from runtime.recording.errors import open_for_writing, writing

FRAME = "site"
CUBE_HEIGHT_M = {"pedestrian": 1.7, "cyclist": 1.6, "car": 1.5, "truck": 3.2, "bus": 3.0, "unknown": 1.5}
ICV_HEIGHT_M = 1.5
RISK_Z_M = 0.02

# --------------------------------------------------------------------------- JSON Schemas
NUM, INT, STR, BOOL = {"type": "number"}, {"type": "integer"}, {"type": "string"}, {"type": "boolean"}


def _obj(title: str, props: dict[str, Any], required: list[str] | None = None) -> dict:
    return {"title": title, "type": "object", "properties": props,
            "required": list(props) if required is None else required}


NSEC = {"type": "integer", "minimum": 0, "maximum": 999_999_999}
TIME = _obj("time", {"sec": {"type": "integer", "minimum": 0}, "nsec": NSEC})
DURATION = _obj("duration", {"sec": INT, "nsec": NSEC})
VECTOR3 = _obj("foxglove.Vector3", {"x": NUM, "y": NUM, "z": NUM})
POINT3 = _obj("foxglove.Point3", {"x": NUM, "y": NUM, "z": NUM})
QUATERNION = _obj("foxglove.Quaternion", {"x": NUM, "y": NUM, "z": NUM, "w": NUM})
COLOR = _obj("foxglove.Color", {"r": NUM, "g": NUM, "b": NUM, "a": NUM})
POSE = _obj("foxglove.Pose", {"position": VECTOR3, "orientation": QUATERNION})
CUBE = _obj("foxglove.CubePrimitive", {"pose": POSE, "size": VECTOR3, "color": COLOR})
LINE = _obj("foxglove.LinePrimitive", {
    "type": {"type": "integer", "enum": [0, 1, 2], "description": "0 line strip, 1 line loop, 2 line list"},
    "pose": POSE, "thickness": NUM, "scale_invariant": BOOL, "points": {"type": "array", "items": POINT3},
    "color": COLOR, "colors": {"type": "array", "items": COLOR}, "indices": {"type": "array", "items": INT}})
TEXT = _obj("foxglove.TextPrimitive", {"pose": POSE, "billboard": BOOL, "font_size": NUM, "scale_invariant": BOOL,
                                       "color": COLOR, "text": STR})
KEY_VALUE = _obj("foxglove.KeyValuePair", {"key": STR, "value": STR})
ENTITY = _obj("foxglove.SceneEntity", {
    "timestamp": TIME, "frame_id": STR, "id": STR, "lifetime": DURATION, "frame_locked": BOOL,
    "metadata": {"type": "array", "items": KEY_VALUE}, "cubes": {"type": "array", "items": CUBE},
    "lines": {"type": "array", "items": LINE}, "texts": {"type": "array", "items": TEXT}},
    ["timestamp", "frame_id", "id", "lifetime", "frame_locked"])
DELETION = _obj("foxglove.SceneEntityDeletion", {"timestamp": TIME, "type": {"type": "integer", "enum": [0, 1]},
                                                 "id": STR})
SCENE_UPDATE = _obj("foxglove.SceneUpdate", {"deletions": {"type": "array", "items": DELETION},
                                             "entities": {"type": "array", "items": ENTITY}})
LOCATION_FIX = _obj("foxglove.LocationFix", {
    "timestamp": TIME, "frame_id": STR, "latitude": {"type": "number", "minimum": -90, "maximum": 90},
    "longitude": {"type": "number", "minimum": -180, "maximum": 180}, "altitude": NUM,
    "position_covariance": {"type": "array", "items": NUM, "minItems": 9, "maxItems": 9},
    "position_covariance_type": {"type": "integer", "enum": [0, 1, 2, 3]}})
SCHEMAS = {"foxglove.SceneUpdate": SCENE_UPDATE, "foxglove.LocationFix": LOCATION_FIX}


# --------------------------------------------------------------------------- builders
def _time(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _color(rgba) -> dict:
    r, g, b, a = (float(v) for v in rgba)
    return {"r": r, "g": g, "b": b, "a": a}


def _pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> dict:
    return {"position": {"x": float(x), "y": float(y), "z": float(z)},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}}


def _entity(ident: str, stamp_ns: int, **prims: list) -> dict:
    return {"timestamp": _time(stamp_ns), "frame_id": FRAME, "id": ident, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [], **prims}


def _fix(stamp_ns: int, frame_id: str, lat: float, lon: float) -> dict:
    return {"timestamp": _time(stamp_ns), "frame_id": frame_id, "latitude": float(lat), "longitude": float(lon),
            "altitude": 0.0, "position_covariance": [0.0] * 9, "position_covariance_type": 0}


def risk_colors(risk: np.ndarray) -> np.ndarray:
    """(N, 4) RGBA in [0, 1]: the ``jet`` colour map, dark blue (0) .. dark red (1)."""
    import matplotlib

    return matplotlib.colormaps["jet"](np.clip(risk, 0.0, 1.0))


class Exporter:
    """Writes Foxglove messages to one MCAP stream (JSON, one schema per well-known type)."""

    def __init__(self, out_stream):
        self.writer = Writer(out_stream, compression=CompressionType.ZSTD)
        self.writer.start(profile="", library="riskocc-vrc export")
        self.schema_ids: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.anchors: np.ndarray | None = None
        self.frame: LocalFrame | None = None

    def emit(self, topic: str, schema: str, t_ns: int, msg: dict) -> None:
        if schema not in self.schema_ids:
            self.schema_ids[schema] = self.writer.register_schema(schema, "jsonschema",
                                                                  json.dumps(SCHEMAS[schema]).encode())
        if topic not in self.channels:
            self.channels[topic] = self.writer.register_channel(topic, "json", self.schema_ids[schema])
        self.writer.add_message(self.channels[topic], t_ns, json.dumps(msg, separators=(",", ":")).encode(), t_ns,
                                self.counts.get(topic, 0))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def site(self, t_ns: int, sm: SiteMap) -> None:
        self.anchors = sm.anchors_array()
        self.frame = LocalFrame(sm.origin_lat_deg, sm.origin_lon_deg)
        style = {"solid_line": ((1, 1, 1, 1), 0.15), "dashed_line": ((1, 1, 1, 0.6), 0.1),
                 "curb": ((0.5, 0.5, 0.5, 1), 0.25)}
        lines = []
        for st in sm.static:
            pts = np.frombuffer(st.points, dtype="<f4").reshape(-1, 2)
            if len(pts) < 2:
                continue
            rgba, thick = style.get(st.type, ((0.7, 0.7, 0.7, 1), 0.1))
            lines.append({"type": 0, "pose": _pose(0, 0), "thickness": thick, "scale_invariant": False,
                          "points": [{"x": float(x), "y": float(y), "z": 0.0} for x, y in pts],
                          "color": _color(rgba), "colors": [], "indices": []})
        self.emit("/site", "foxglove.SceneUpdate", t_ns, {"deletions": [], "entities": [
            _entity(f"site/{sm.site}", sm.stamp_ns or t_ns, lines=lines)]})

    def risk(self, t_ns: int, rm: RiskMap, resolution_m: float) -> None:
        if self.anchors is None:
            return
        risk = rm.risk_array()
        if len(risk) != len(self.anchors):
            return  # another layout than the recorded SiteMap's
        side = resolution_m * 0.9
        cubes = [{"pose": _pose(x, y, RISK_Z_M), "size": {"x": side, "y": side, "z": 0.04},
                  "color": _color((c[0], c[1], c[2], 0.8))}
                 for (x, y), c in zip(self.anchors, risk_colors(risk), strict=True)]
        self.emit("/risk", "foxglove.SceneUpdate", t_ns, {"deletions": [], "entities": [
            _entity("risk", rm.stamp_ns, cubes=cubes)]})

    def objects(self, t_ns: int, rsu: str, ol: ObjectList) -> None:
        cubes = []
        for o in ol.objects:
            x, y = self.frame.to_local(o.lat_deg, o.lon_deg)
            h = CUBE_HEIGHT_M.get(o.cls, 1.5)
            cubes.append({"pose": _pose(float(x), float(y), h / 2, heading_to_yaw(o.heading_deg)),
                          "size": {"x": max(o.length_m, 0.3), "y": max(o.width_m, 0.3), "z": h},
                          "color": _color((1.0, 0.4, 0.8, 0.7) if o.cls == "pedestrian" else (0.2, 0.8, 1.0, 0.6))})
        self.emit("/objects", "foxglove.SceneUpdate", t_ns, {"deletions": [], "entities": [
            _entity(f"rsu/{rsu}", ol.stamp_ns, cubes=cubes)]})
        self.emit(f"/rsu/{rsu}/fix", "foxglove.LocationFix", t_ns,
                  _fix(ol.stamp_ns, f"rsu/{rsu}", ol.sensor_lat_deg, ol.sensor_lon_deg))

    def icv(self, t_ns: int, vid: str, st: VehicleState) -> None:
        x, y = self.frame.to_local(st.lat_deg, st.lon_deg)
        yaw = heading_to_yaw(st.heading_deg)
        cube = {"pose": _pose(float(x), float(y), ICV_HEIGHT_M / 2, yaw),
                "size": {"x": st.length_m, "y": st.width_m, "z": ICV_HEIGHT_M}, "color": _color((1, 1, 1, 1))}
        text = {"pose": _pose(float(x), float(y), ICV_HEIGHT_M + 1.0), "billboard": True, "font_size": 14.0,
                "scale_invariant": True, "color": _color((1, 1, 1, 1)),
                "text": f"{vid} {st.mode} {st.speed_mps:.1f} m/s"}
        self.emit("/icvs", "foxglove.SceneUpdate", t_ns, {"deletions": [], "entities": [
            _entity(f"icv/{vid}", st.stamp_ns, cubes=[cube], texts=[text])]})
        self.emit(f"/icv/{vid}/fix", "foxglove.LocationFix", t_ns, _fix(st.stamp_ns, f"icv/{vid}", st.lat_deg,
                                                                        st.lon_deg))

    def path(self, t_ns: int, vid: str, pp: PlannedPath) -> None:
        line = {"type": 0, "pose": _pose(0, 0), "thickness": 0.3, "scale_invariant": False,
                "points": [{"x": float(x), "y": float(y), "z": 0.1} for x, y in pp.points_array()],
                "color": _color((1.0, 1.0, 0.0, 1.0)), "colors": [], "indices": []}
        self.emit("/paths", "foxglove.SceneUpdate", t_ns, {"deletions": [], "entities": [
            _entity(f"path/{vid}", pp.stamp_ns, lines=[line])]})

    def finish(self) -> None:
        self.writer.finish()


def export_foxglove(src: str | os.PathLike, dst: str | os.PathLike) -> dict[str, int]:
    """Write ``dst`` from the recording ``src``; returns messages per output topic."""
    src, dst = os.fspath(src), os.fspath(dst)
    first_ns = site = None
    for m in read_decoded(src):  # the first message's time and the SiteMap, which is recorded early
        first_ns = m.log_time_ns if first_ns is None else first_ns
        if m.schema_name == SiteMap.SCHEMA:
            site = m
            break
    if site is None:
        raise ConfigError(f"{src} holds no SiteMap (record with --query-map SITE): no geometry to export")
    if site.error is not None:
        raise ConfigError(f"{src}: its SiteMap does not decode: {site.error}")
    sm = site.message
    with open_for_writing(dst) as stream, writing(dst, "export to"):
        ex = Exporter(stream)
        ex.site(first_ns, sm)  # the site first, so every panel has it from the start
        for m in read_decoded(src):
            msg = m.message  # None where the agents would have rejected it: exported is what they accepted
            cls = type(msg)
            if cls not in (RiskMap, ObjectList, VehicleState, PlannedPath):
                continue
            if cls is RiskMap:
                ex.risk(m.log_time_ns, msg, sm.resolution_m)
            elif cls is ObjectList:
                ex.objects(m.log_time_ns, id_from_key(m.topic), msg)
            elif cls is VehicleState:
                ex.icv(m.log_time_ns, id_from_key(m.topic), msg)
            else:
                ex.path(m.log_time_ns, id_from_key(m.topic), msg)
        ex.finish()
    return dict(sorted(ex.counts.items()))


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc export", description="Export a recording for another tool. --foxglove: Foxglove "
                  "well-known schemas (SceneUpdate for the risk map, objects, ICVs and paths; LocationFix for geo "
                  "positions) as JSON messages with JSON Schema channels.",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--foxglove", action="store_true", required=True, help="export as Foxglove well-known schemas")
    p.add_argument("file", help="the MCAP recording")
    p.add_argument("out", help="the MCAP file to write")
    args = p.parse_args(argv)

    def body() -> int:
        if os.path.abspath(args.file) == os.path.abspath(args.out):
            raise ConfigError("FILE and OUT must be different files")
        counts = export_foxglove(args.file, args.out)
        print(f"wrote {args.out}: {sum(counts.values())} messages on {len(counts)} topics")
        for topic, n in counts.items():
            print(f"  {topic:<24}{n:>8}")
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
