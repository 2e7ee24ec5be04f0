"""``vrc export --ros2 FILE OUT``: a recording as a rosbag2 of standard ROS 2 messages.

OUT is a rosbag2 folder (``metadata.yaml`` and one ``.mcap`` file: MCAP storage,
``ros2msg`` schemas, CDR messages) written with ``rosbags``, readable by ``ros2 bag``,
Foxglove, and rosbags' own reader. The messages are ROS 2 Humble's:

==============================  ==============================  ===================================
topic                           type                            from
==============================  ==============================  ===================================
``/site``                       visualization_msgs/msg/         SiteMap: lane lines and curbs
                                MarkerArray                     (LINE_STRIP markers)
``/site/fix``                   sensor_msgs/msg/NavSatFix       SiteMap: the frame's WGS84 origin
``/risk``                       nav_msgs/msg/OccupancyGrid      RiskMap: the anchors binned into cells
                                                                of the map's resolution, risk * 100,
                                                                -1 where a cell has no anchor
``/objects``                    visualization_msgs/msg/         ObjectList: a CUBE and a
                                MarkerArray                     TEXT_VIEW_FACING marker per detection
``/icvs``                       visualization_msgs/msg/         VehicleState: a CUBE and a label
                                MarkerArray
``/icv/<id>/pose``              geometry_msgs/msg/PoseStamped   VehicleState: position and yaw
``/icv/<id>/path``              nav_msgs/msg/Path               PlannedPath: a pose per point, each
                                                                facing the next
``/icv/<id>/fix``               sensor_msgs/msg/NavSatFix       VehicleState: WGS84 position
``/icv/<id>/mode``              std_msgs/msg/String             VehicleState: vrc.VehicleMode as JSON
``/rsu/<id>/fix``               sensor_msgs/msg/NavSatFix       ObjectList: the sensor's position
==============================  ==============================  ===================================

Every header's ``frame_id`` is ``site``: the site's local east-north-up frame (x east,
y north, z up [m], the transverse Mercator projection centred on the SiteMap's origin,
which ``/site/fix`` states). An id becomes a ROS name chunk with every character other
than a letter, a digit or ``_`` as ``_`` (``icv-1`` -> ``icv_1``). The shapes are those
of :mod:`vrc.interop.scene` (the Foxglove export's), carried over field by field.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np

from common.errors import ConfigError, RecordingError
from common.keys import parse
from common.messages import PlannedPath, VehicleState
from runtime.recording.errors import writing
from vrc.interop.scene import FRAME, Out, Scene

MARKER_LIFETIME_NS = 500_000_000  # a detection's marker fades unless the next list renews it
TEXT_HEIGHT_M = 1.0
_BAD_CHUNK = re.compile(r"[^A-Za-z0-9_]")


def ros_name(name: str) -> str:
    """A Foxglove topic made a valid ROS 2 name: every chunk letters, digits and ``_``, none starting with a digit."""
    chunks = [_BAD_CHUNK.sub("_", c) for c in name.split("/") if c]
    return "/" + "/".join(f"_{c}" if c[0].isdigit() else c for c in chunks)


class RosTypes:
    """The ROS 2 Humble message classes of rosbags' type store, and CDR serialization."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.store = get_typestore(Stores.ROS2_HUMBLE)
        t = self.store.types
        self.Time, self.Duration, self.Header = (t["builtin_interfaces/msg/Time"], t["builtin_interfaces/msg/Duration"],
                                                 t["std_msgs/msg/Header"])
        self.Point, self.Quaternion, self.Vector3 = (t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Quaternion"],
                                                     t["geometry_msgs/msg/Vector3"])
        self.Pose, self.PoseStamped = t["geometry_msgs/msg/Pose"], t["geometry_msgs/msg/PoseStamped"]
        self.Color = t["std_msgs/msg/ColorRGBA"]
        self.Marker, self.MarkerArray = t["visualization_msgs/msg/Marker"], t["visualization_msgs/msg/MarkerArray"]
        self.MeshFile, self.CompressedImage = t["visualization_msgs/msg/MeshFile"], t["sensor_msgs/msg/CompressedImage"]
        self.OccupancyGrid, self.MapMetaData = t["nav_msgs/msg/OccupancyGrid"], t["nav_msgs/msg/MapMetaData"]
        self.Path = t["nav_msgs/msg/Path"]
        self.NavSatFix, self.NavSatStatus = t["sensor_msgs/msg/NavSatFix"], t["sensor_msgs/msg/NavSatStatus"]
        self.String = t["std_msgs/msg/String"]

    def serialize(self, msg) -> bytes:
        return bytes(self.store.serialize_cdr(msg, msg.__msgtype__))

    # -- small pieces, from the Foxglove shapes
    def header(self, stamp: dict) -> object:
        return self.Header(stamp=self.Time(sec=int(stamp["sec"]), nanosec=int(stamp["nsec"])), frame_id=FRAME)

    def pose(self, p: dict) -> object:
        pos, q = p["position"], p["orientation"]
        return self.Pose(position=self.Point(x=pos["x"], y=pos["y"], z=pos["z"]),
                         orientation=self.Quaternion(x=q["x"], y=q["y"], z=q["z"], w=q["w"]))

    def color(self, c: dict) -> object:
        return self.Color(r=c["r"], g=c["g"], b=c["b"], a=c["a"])

    def marker(self, header, ns: str, ident: int, kind: int, pose, scale, rgba, lifetime_ns: int, points=(),
               words: str = "") -> object:
        return self.Marker(
            header=header, ns=ns, id=ident, type=kind, action=self.Marker.ADD, pose=pose,
            scale=self.Vector3(x=scale[0], y=scale[1], z=scale[2]), color=rgba,
            lifetime=self.Duration(sec=lifetime_ns // 1_000_000_000, nanosec=lifetime_ns % 1_000_000_000),
            frame_locked=False, points=list(points), colors=[], texture_resource="",
            texture=self.CompressedImage(header=header, format="", data=np.zeros(0, np.uint8)), uv_coordinates=[],
            text=words, mesh_resource="", mesh_file=self.MeshFile(filename="", data=np.zeros(0, np.uint8)),
            mesh_use_embedded_materials=False)

    # -- the messages
    def marker_array(self, update: dict, lifetime_ns: int) -> object:
        """A foxglove.SceneUpdate as markers: per entity (its id the namespace) a CUBE per cube,
        a LINE_STRIP per line, a TEXT_VIEW_FACING per text."""
        markers = []
        for e in update["entities"]:
            header, ns, n = self.header(e["timestamp"]), e["id"], 0
            for c in e["cubes"]:
                s = c["size"]
                markers.append(self.marker(header, ns, n, self.Marker.CUBE, self.pose(c["pose"]),
                                           (s["x"], s["y"], s["z"]), self.color(c["color"]), lifetime_ns))
                n += 1
            for ln in e["lines"]:
                pts = [self.Point(x=p["x"], y=p["y"], z=p["z"]) for p in ln["points"]]
                markers.append(self.marker(header, ns, n, self.Marker.LINE_STRIP, self.pose(ln["pose"]),
                                           (ln["thickness"], 0.0, 0.0), self.color(ln["color"]), lifetime_ns, pts))
                n += 1
            for t in e["texts"]:
                markers.append(self.marker(header, ns, n, self.Marker.TEXT_VIEW_FACING, self.pose(t["pose"]),
                                           (0.0, 0.0, TEXT_HEIGHT_M), self.color(t["color"]), lifetime_ns,
                                           words=t["text"]))
                n += 1
        return self.MarkerArray(markers=markers)

    def nav_sat_fix(self, fix: dict) -> object:
        return self.NavSatFix(header=self.header(fix["timestamp"]),
                              status=self.NavSatStatus(status=0, service=1), latitude=fix["latitude"],
                              longitude=fix["longitude"], altitude=fix["altitude"],
                              position_covariance=np.asarray(fix["position_covariance"], dtype=np.float64),
                              position_covariance_type=int(fix["position_covariance_type"]))

    def occupancy_grid(self, grid: dict) -> object:
        """A foxglove.Grid of float32 risk as an OccupancyGrid: risk * 100 rounded, -1 where NaN."""
        import base64

        risk = np.frombuffer(base64.b64decode(grid["data"]), dtype="<f4")
        data = np.where(np.isnan(risk), -1, np.rint(np.clip(np.nan_to_num(risk), 0, 1) * 100)).astype(np.int8)
        cols = int(grid["column_count"])
        header = self.header(grid["timestamp"])
        info = self.MapMetaData(map_load_time=header.stamp, resolution=float(grid["cell_size"]["x"]), width=cols,
                                height=len(data) // cols, origin=self.pose(grid["pose"]))
        return self.OccupancyGrid(header=header, info=info, data=data)

    def pose_stamped(self, stamp: dict, x: float, y: float, yaw: float) -> object:
        return self.PoseStamped(header=self.header(stamp), pose=self.Pose(
            position=self.Point(x=x, y=y, z=0.0),
            orientation=self.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))))

    def path(self, stamp: dict, points: np.ndarray) -> object:
        """A pose per point, facing the next point (the last one as the one before it)."""
        d = np.diff(points, axis=0)
        yaws = np.arctan2(d[:, 1], d[:, 0]) if len(d) else np.zeros(0)
        yaws = np.append(yaws, yaws[-1] if len(yaws) else 0.0)
        return self.Path(header=self.header(stamp),
                         poses=[self.pose_stamped(stamp, float(x), float(y), float(a))
                                for (x, y), a in zip(points, yaws)])


# the Foxglove topics carried over, and as what
_SCENE_TOPICS = {"/site": 0, "/objects": MARKER_LIFETIME_NS, "/icvs": MARKER_LIFETIME_NS}


class BagConverter:
    """One recorded message -> its ROS 2 messages, as (topic, type name, message)."""

    def __init__(self) -> None:
        self.scene = Scene(risk_cubes=False)  # the bag carries the risk map as its OccupancyGrid only
        self.types = RosTypes()

    def convert(self, key: str, msg, t_ns: int) -> list[tuple[str, str, object]]:
        ty, out = self.types, []
        for item in self.scene.convert(key, msg, t_ns):
            out.extend(self._from_scene(item))
        if self.scene.frame is not None:
            vid = (parse(key).id if parse(key) is not None else "") or "unknown"
            if isinstance(msg, VehicleState):
                x, y, yaw = self.scene.local_pose(msg)
                stamp = {"sec": msg.stamp_ns // 1_000_000_000, "nsec": msg.stamp_ns % 1_000_000_000}
                out.append((ros_name(f"/icv/{vid}/pose"), "geometry_msgs/msg/PoseStamped",
                            ty.pose_stamped(stamp, x, y, yaw)))
            elif isinstance(msg, PlannedPath):
                stamp = {"sec": msg.stamp_ns // 1_000_000_000, "nsec": msg.stamp_ns % 1_000_000_000}
                out.append((ros_name(f"/icv/{vid}/path"), "nav_msgs/msg/Path",
                            ty.path(stamp, msg.points_array().astype(np.float64))))
        return out

    def _from_scene(self, item: Out) -> list[tuple[str, str, object]]:
        ty = self.types
        if item.schema == "foxglove.SceneUpdate" and item.topic in _SCENE_TOPICS:
            return [(item.topic, "visualization_msgs/msg/MarkerArray",
                     ty.marker_array(item.msg, _SCENE_TOPICS[item.topic]))]
        if item.schema == "foxglove.LocationFix":
            return [(ros_name(item.topic), "sensor_msgs/msg/NavSatFix", ty.nav_sat_fix(item.msg))]
        if item.schema == "foxglove.Grid":
            return [("/risk", "nav_msgs/msg/OccupancyGrid", ty.occupancy_grid(item.msg))]
        if item.schema == "vrc.VehicleMode":
            return [(ros_name(item.topic), "std_msgs/msg/String",
                     ty.String(data=json.dumps(item.msg, separators=(",", ":"))))]
        return []  # the paths' lines (Path does), Health


def export_ros2(src: str | os.PathLike, dst: str | os.PathLike) -> dict[str, int]:
    """Write the rosbag2 folder ``dst`` (which must not exist) from the recording ``src``;
    returns messages per topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

    from vrc.tools.export import recorded_messages

    dst = Path(dst)
    if dst.exists():
        raise ConfigError(f"{dst} exists: a bag is written to a new folder")
    messages = recorded_messages(src)
    conv = BagConverter()
    counts: dict[str, int] = {}
    connections = {}
    with writing(str(dst), "export to"):
        try:
            with Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as bag:
                for t_ns, key, msg in messages:
                    for topic, typename, ros_msg in conv.convert(key, msg, t_ns):
                        if topic not in connections:
                            connections[topic] = bag.add_connection(topic, typename, typestore=conv.types.store)
                        bag.write(connections[topic], t_ns, conv.types.serialize(ros_msg))
                        counts[topic] = counts.get(topic, 0) + 1
        except WriterError as exc:
            raise RecordingError(f"cannot write the bag {dst}: {exc}", path=str(dst), reason="write") from exc
    return dict(sorted(counts.items()))
