"""``vrc export --foxglove|--ros2 FILE OUT``: a recording for Foxglove or for ROS 2 tools.

``--foxglove``: OUT is an MCAP file of JSON messages (message encoding ``json``) on
channels whose schemas are Foxglove's own published JSON Schemas of its well-known types
(``foxglove.SceneUpdate``, ``foxglove.LocationFix``, ``foxglove.Grid``, vendored in
``vrc/interop/foxglove_schemas/``) and two of ours (``vrc.VehicleMode``, ``vrc.Health``),
so the run opens in Foxglove's 3D, Map and Plot panels with nothing installed. Every
message validates against the schema its channel names. The topics, and the frame
``site`` (the site's local east-north-up frame), are those of :mod:`vrc.interop.scene`,
the conversion the live server (``vrc launch --foxglove``) uses too.

``--ros2``: OUT is a rosbag2 folder (MCAP storage, ``ros2msg`` schemas, CDR messages):
see :mod:`vrc.interop.ros2`.

Each message's log time is the recorded one; its ``timestamp`` (or ROS header stamp) the
message's ``stamp_ns``. What the agents would have rejected is not exported.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from mcap.writer import CompressionType, Writer

from common.errors import ConfigError
from common.messages import SiteMap
from runtime.agentmain import ArgParser, guard
from runtime.recording import read_decoded
from runtime.recording.errors import open_for_writing, writing
from vrc.interop.scene import FRAME, Out, Scene, risk_colors, schemas

__all__ = ["FRAME", "Exporter", "export_foxglove", "main", "recorded_messages", "risk_colors"]


class Exporter:
    """Writes :class:`Out` items to one MCAP stream (JSON, a JSON Schema channel per type)."""

    def __init__(self, out_stream):
        self.writer = Writer(out_stream, compression=CompressionType.ZSTD)
        self.writer.start(profile="", library="riskocc-vrc export")
        self.schema_ids: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def emit(self, t_ns: int, out: Out) -> None:
        topic, schema = out.topic, out.schema
        if schema not in self.schema_ids:
            self.schema_ids[schema] = self.writer.register_schema(schema, "jsonschema",
                                                                  json.dumps(schemas()[schema]).encode())
        if topic not in self.channels:
            self.channels[topic] = self.writer.register_channel(topic, "json", self.schema_ids[schema])
        self.writer.add_message(self.channels[topic], t_ns, json.dumps(out.msg, separators=(",", ":")).encode(),
                                t_ns, self.counts.get(topic, 0))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def finish(self) -> None:
        self.writer.finish()


def recorded_messages(src: str | os.PathLike):
    """(log time, key, message) of a recording, the SiteMap first (at the first message's
    time, so every panel has the site from the start) and not again; messages that do not
    decode are left out. A recording without a SiteMap is a ConfigError."""
    src = os.fspath(src)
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

    def gen():
        yield first_ns, site.topic, site.message
        for m in read_decoded(src):
            if m.message is not None and m.schema_name != SiteMap.SCHEMA:
                yield m.log_time_ns, m.topic, m.message

    return gen()


def export_foxglove(src: str | os.PathLike, dst: str | os.PathLike) -> dict[str, int]:
    """Write ``dst`` from the recording ``src``; returns messages per output topic."""
    dst = os.fspath(dst)
    messages = recorded_messages(src)
    scene = Scene()
    with open_for_writing(dst) as stream, writing(dst, "export to"):
        ex = Exporter(stream)
        for t_ns, key, msg in messages:
            for out in scene.convert(key, msg, t_ns):
                ex.emit(t_ns, out)
        ex.finish()
    return dict(sorted(ex.counts.items()))


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc export", description="Export a recording for another tool. --foxglove: an MCAP file "
                  "of JSON messages in Foxglove's well-known schemas (SceneUpdate for the site, risk map, objects, "
                  "ICVs and paths; Grid for the risk map; LocationFix for geo positions). --ros2: a rosbag2 folder "
                  "(MCAP storage) of standard ROS 2 messages (MarkerArray, OccupancyGrid, Path, PoseStamped, "
                  "NavSatFix). Geometry is in the site's local east-north-up frame 'site'.",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    fmt = p.add_mutually_exclusive_group(required=True)
    fmt.add_argument("--foxglove", action="store_true", help="an MCAP file in Foxglove's well-known schemas")
    fmt.add_argument("--ros2", action="store_true", help="a rosbag2 folder (MCAP storage) of ROS 2 messages")
    p.add_argument("file", help="the MCAP recording")
    p.add_argument("out", help="the MCAP file (--foxglove) or the bag folder, which must not exist (--ros2)")
    args = p.parse_args(argv)

    def body() -> int:
        if os.path.abspath(args.file) == os.path.abspath(args.out):
            raise ConfigError("FILE and OUT must be different files")
        if args.ros2:
            from vrc.interop.ros2 import export_ros2

            counts = export_ros2(args.file, args.out)
        else:
            counts = export_foxglove(args.file, args.out)
        print(f"wrote {args.out}: {sum(counts.values())} messages on {len(counts)} topics")
        for topic, n in counts.items():
            print(f"  {topic:<28}{n:>8}")
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
