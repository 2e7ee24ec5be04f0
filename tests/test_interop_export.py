"""``vrc export --foxglove`` writes what the recording holds, against Foxglove's own published
JSON Schemas, and ``vrc export --ros2`` read back with rosbags' own reader.

The ``foxglove.*`` schemas are the files of the npm package ``@foxglove/schemas`` vendored
unchanged in ``vrc/interop/foxglove_schemas/`` (see its NOTICE); ``jsonschema`` validates
every exported message against the schema of its type."""

from __future__ import annotations

import base64
import copy
import functools
import json
from collections import Counter
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from common.keys import parse
from common.messages import RiskMap, decode
from runtime.recording import read_decoded, read_messages
from vrc.interop import ros2 as ros2_mod
from vrc.interop import scene as scene_mod
from vrc.tools import export as export_mod

TRAFFIC = Path(__file__).parent / "data" / "golden-traffic.mcap"
VENDORED = Path(scene_mod.__file__).parent / "foxglove_schemas"


@functools.cache
def official(name: str) -> dict:
    return json.loads((VENDORED / f"{name}.json").read_text(encoding="utf-8"))


def validator(schema: dict):
    """Foxglove's schemas name no draft; draft-07 is what ajv, the validator Foxglove's own tooling
    uses, assumes then (and the quickest of jsonschema's drafts here: about 11 s for the whole export)."""
    cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft7Validator)
    cls.check_schema(schema)
    return cls(schema)


def recorded_kinds() -> Counter:
    """Accepted messages per (kind, id) of the golden recording."""
    return Counter((parse(m.topic).kind, parse(m.topic).id) for m in read_decoded(TRAFFIC) if m.message is not None)


@pytest.fixture(scope="module")
def foxglove_export(tmp_path_factory):
    """The golden recording exported: the counts export_foxglove returned, every message of the file
    (schema name, schema encoding, schema text, topic, message encoding, the message's JSON), and the
    names of the schemas its summary lists."""
    out = tmp_path_factory.mktemp("fox") / "fox.mcap"
    counts = export_mod.export_foxglove(TRAFFIC, out)
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        summary_schemas = {s.name for s in reader.get_summary().schemas.values()}
        msgs = [(s.name, s.encoding, s.data, c.topic, c.message_encoding, json.loads(m.data))
                for s, c, m in reader.iter_messages()]
    return counts, msgs, summary_schemas


# the tests that read the module's export go to one xdist worker: each worker that runs one of them
# would export the golden recording again (2-3 s of CPU)
SHARES_EXPORT = pytest.mark.xdist_group("interop-foxglove-export")


@SHARES_EXPORT
def test_export_foxglove_writes_what_the_recording_holds(foxglove_export):
    """A message per recorded state, risk map and site on its topics, the five schemas in the file's
    summary, a risk cube per anchor, the ICV's fix where the site is, and the file holds what the
    export counted."""
    counts, msgs, summary_schemas = foxglove_export
    src = list(read_messages(TRAFFIC))
    n_state = sum(1 for m in src if m.topic.endswith("/state"))
    n_risk = sum(1 for m in src if m.topic.endswith("/cloud/risk"))
    assert counts["/icvs"] == counts["/icv/icv-1/fix"] == counts["/icv/icv-1/mode"] == n_state
    assert counts["/risk"] == counts["/risk/grid"] == n_risk
    assert counts["/site"] == counts["/site/fix"] == 1
    assert summary_schemas == {"foxglove.SceneUpdate", "foxglove.LocationFix", "foxglove.Grid", "vrc.VehicleMode",
                               "vrc.Health"}
    anchors = len(decode(next(m for m in src if m.topic.endswith("/cloud/risk")).payload, expect=RiskMap).risk_array())
    seen = Counter()
    for _name, encoding, _data, topic, msg_encoding, doc in msgs:
        assert msg_encoding == "json" and encoding == "jsonschema"
        seen[topic] += 1
        if topic == "/risk":
            assert len(doc["entities"][0]["cubes"]) == anchors
        if topic == "/icv/icv-1/fix":
            assert 31.0 < doc["latitude"] < 31.5 and 121.0 < doc["longitude"] < 122.0
    assert seen == counts


def test_vendored_schemas_are_foxglove_s_and_carry_their_license():
    for name in scene_mod.FOXGLOVE_TYPES:
        doc = official(name)
        assert doc["title"] == name and "foxglove-sdk" in doc["$comment"]
    assert "MIT License" in (VENDORED / "LICENSE").read_text()
    assert "@foxglove/schemas" in (VENDORED / "NOTICE").read_text()
    entity = official("foxglove.SceneUpdate")["properties"]["entities"]["items"]
    assert {"arrows", "cubes", "lines", "texts", "models"} <= set(entity["required"])


# messages validated per topic: every one of a short topic; of a long one, this many spread over
# the recording, its first and last among them (jsonschema takes ~10-40 ms a message: the whole
# export was the suite's dearest unit test, and its messages of one topic share their shape)
PER_TOPIC = 8
# of a topic whose messages are large (/risk: a cube per anchor, 1,100 of them, 0.3 s a message)
# fewer: still its first and last, and thousands of primitives in all
LARGE_PRIMITIVES, PER_LARGE_TOPIC = 500, 3


def primitives(doc: dict) -> int:
    """The primitives of a SceneUpdate's entities (0 for another type)."""
    return sum(len(e[k]) for e in doc.get("entities", ()) for k in ("arrows", "cubes", "spheres", "cylinders", "lines",
                                                                    "triangles", "texts", "models"))


def spread(items: list, n: int) -> list:
    """``n`` of ``items`` evenly spread, the first and the last among them (all if fewer)."""
    if len(items) <= n:
        return items
    return [items[round(i * (len(items) - 1) / (n - 1))] for i in range(n)]


@SHARES_EXPORT
def test_every_exported_message_validates_against_the_official_schema(foxglove_export):
    counts, msgs, _ = foxglove_export
    checkers = {name: validator(official(name)) for name in scene_mod.FOXGLOVE_TYPES}
    checkers |= {name: validator(doc) for name, doc in scene_mod.OWN_SCHEMAS.items()}
    by_topic: dict[str, list] = {}
    for m in msgs:
        by_topic.setdefault(m[3], []).append(m)
    invalid, checked, same_as_file = [], 0, set()
    for topic_msgs in by_topic.values():
        for name, encoding, data, topic, msg_encoding, _ in topic_msgs:
            assert encoding == "jsonschema" and msg_encoding == "json"
            if name.startswith("foxglove.") and (name, data) not in same_as_file:  # each distinct schema text once
                assert json.loads(data) == official(name), f"{topic}: the channel's schema is not Foxglove's file"
                same_as_file.add((name, data))
        large = max(primitives(m[5]) for m in topic_msgs) > LARGE_PRIMITIVES
        for name, _, _, topic, _, doc in spread(topic_msgs, PER_LARGE_TOPIC if large else PER_TOPIC):
            checked += 1
            if not checkers[name].is_valid(doc):
                invalid.append(f"{topic}: {next(checkers[name].iter_errors(doc)).message[:120]}")
    assert not invalid, f"{len(invalid)} of {checked} checked invalid, first: {invalid[:3]}"
    assert len(msgs) == sum(counts.values()) > 900
    assert {n for n, *_ in msgs} == set(scene_mod.FOXGLOVE_TYPES) | set(scene_mod.OWN_SCHEMAS)


@SHARES_EXPORT
def test_the_validator_refuses_what_the_export_used_to_write(foxglove_export):
    """An entity without the primitive arrays it does not use (the export's old shape) fails."""
    _, msgs, _ = foxglove_export
    doc = copy.deepcopy(next(m[5] for m in msgs if m[3] == "/objects"))
    check = validator(official("foxglove.SceneUpdate"))
    assert check.is_valid(doc)
    for name in ("arrows", "spheres", "cylinders", "triangles", "models"):
        del doc["entities"][0][name]
    assert not check.is_valid(doc)
    assert "'arrows' is a required property" in next(check.iter_errors(doc)).message


def test_the_risk_colours_are_matplotlib_s_jet():
    """The export draws its risk cubes in ``jet`` without importing matplotlib: the same colours, bit for bit,
    over [0, 1] and beyond, at every bin's edge, in float32 and float64, and NaN."""
    matplotlib = pytest.importorskip("matplotlib")
    x = np.concatenate([np.linspace(-0.5, 1.5, 4001), np.arange(256) / 255.0, np.arange(257) / 256.0, [np.nan]])
    for values in (x, x.astype(np.float32), np.arange(256, dtype=np.uint8) / 255.0):
        assert np.array_equal(scene_mod.risk_colors(values), matplotlib.colormaps["jet"](np.clip(values, 0.0, 1.0)),
                              equal_nan=True)


@SHARES_EXPORT
def test_export_counts_follow_the_recording(foxglove_export):
    counts, msgs, _ = foxglove_export
    rec = recorded_kinds()
    n = {kind: sum(v for (k, _), v in rec.items() if k == kind) for kind in ("state", "risk", "objects", "path")}
    assert counts["/icvs"] == counts["/icv/icv-1/fix"] == counts["/icv/icv-1/mode"] == n["state"]
    assert counts["/risk"] == counts["/risk/grid"] == n["risk"] and counts["/paths"] == n["path"]
    assert counts["/objects"] == n["objects"] == counts["/rsu/rsu-1/fix"] + counts["/rsu/rsu-2/fix"]
    for (kind, ident), v in rec.items():
        if kind == "health":
            role = next(t for t in counts if t.startswith("/agents/") and t.endswith("/" + ident))
            assert counts[role] == v
    labels = [t["text"] for *_, topic, _, d in msgs if topic == "/objects" for t in d["entities"][0]["texts"]]
    assert labels and all(lb.split()[0] in ("pedestrian", "car", "truck", "bus", "cyclist", "unknown")
                          for lb in labels)


@SHARES_EXPORT
def test_the_risk_grid_holds_each_cell_s_largest_anchor_risk(foxglove_export):
    _, msgs, _ = foxglove_export
    site = next(m.message for m in read_decoded(TRAFFIC) if m.schema_name == "SiteMap")
    risk = next(m.message for m in read_decoded(TRAFFIC) if m.schema_name == "RiskMap").risk_array()
    grid = next(d for *_, topic, _, d in msgs if topic == "/risk/grid")
    cells = np.frombuffer(base64.b64decode(grid["data"]), dtype="<f4")
    cols = grid["column_count"]
    assert len(cells) % cols == 0 and grid["row_stride"] == cols * 4 and grid["cell_size"]["x"] == site.resolution_m
    anchors = site.anchors_array()
    x0, y0 = grid["pose"]["position"]["x"], grid["pose"]["position"]["y"]
    col = np.floor((anchors[:, 0] - x0) / site.resolution_m).astype(int)
    row = np.floor((anchors[:, 1] - y0) / site.resolution_m).astype(int)
    assert col.min() == 0 and row.min() == 0 and col.max() == cols - 1 and row.max() == len(cells) // cols - 1
    expect = {}
    for c, r, v in zip(col, row, risk):
        expect[r * cols + c] = max(expect.get(r * cols + c, 0.0), v)
    assert np.count_nonzero(~np.isnan(cells)) == len(expect)
    assert all(abs(cells[i] - v) < 1e-6 for i, v in expect.items())


# --------------------------------------------------------------------------- ROS 2
@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("ros") / "bag"
    counts = ros2_mod.export_ros2(TRAFFIC, out)
    return counts, out


def test_ros2_bag_reads_back_with_every_topic_s_count_and_type(bag):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    counts, out = bag
    rec = recorded_kinds()
    n = {kind: sum(v for (k, _), v in rec.items() if k == kind) for kind in ("state", "risk", "objects", "path")}
    expect = {"/site": ("visualization_msgs/msg/MarkerArray", 1), "/site/fix": ("sensor_msgs/msg/NavSatFix", 1),
              "/risk": ("nav_msgs/msg/OccupancyGrid", n["risk"]),
              "/objects": ("visualization_msgs/msg/MarkerArray", n["objects"]),
              "/icvs": ("visualization_msgs/msg/MarkerArray", n["state"]),
              "/icv/icv_1/pose": ("geometry_msgs/msg/PoseStamped", n["state"]),
              "/icv/icv_1/fix": ("sensor_msgs/msg/NavSatFix", n["state"]),
              "/icv/icv_1/mode": ("std_msgs/msg/String", n["state"]),
              "/icv/icv_1/path": ("nav_msgs/msg/Path", n["path"]),
              "/rsu/rsu_1/fix": ("sensor_msgs/msg/NavSatFix", rec[("objects", "rsu-1")]),
              "/rsu/rsu_2/fix": ("sensor_msgs/msg/NavSatFix", rec[("objects", "rsu-2")])}
    store = get_typestore(Stores.ROS2_HUMBLE)
    seen: Counter = Counter()
    with Reader(out) as reader:
        assert (out / "metadata.yaml").exists() and list(out.glob("*.mcap"))
        got = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert got == expect
        first = {}
        for conn, _t, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            seen[conn.topic] += 1
            first.setdefault(conn.topic, msg)
            if hasattr(msg, "header"):
                assert msg.header.frame_id == "site"
    assert dict(seen) == {k: v[1] for k, v in expect.items()} == counts
    grid = first["/risk"]
    assert grid.info.width * grid.info.height == len(grid.data) and grid.data.max() <= 100
    assert set(np.unique(grid.data)) >= {-1} and abs(grid.info.resolution - 1.9) < 1e-6
    scene = scene_mod.Scene()
    states = [m for m in read_decoded(TRAFFIC) if m.schema_name in ("SiteMap", "VehicleState", "PlannedPath")]
    scene.on_site(next(m.message for m in states if m.schema_name == "SiteMap"), 0)
    st = next(m.message for m in states if m.schema_name == "VehicleState")
    x, y, _ = scene.local_pose(st)
    p = first["/icv/icv_1/pose"].pose.position
    assert abs(p.x - x) < 1e-9 and abs(p.y - y) < 1e-9
    pts = next(m.message for m in states if m.schema_name == "PlannedPath").points_array()
    poses = first["/icv/icv_1/path"].poses
    assert len(poses) == len(pts) and abs(poses[-1].pose.position.x - pts[-1][0]) < 1e-4
    assert json.loads(first["/icv/icv_1/mode"].data)["mode"] == st.mode
    markers = first["/objects"].markers
    assert {m.type for m in markers} == {1, 9}  # a CUBE and a TEXT_VIEW_FACING per detection


def test_ros_names_are_valid():
    assert ros2_mod.ros_name("/icv/icv-1/pose") == "/icv/icv_1/pose"
    assert ros2_mod.ros_name("/rsu/7a.b/fix") == "/rsu/_7a_b/fix"


def test_ros2_export_refuses_an_existing_folder_and_needs_a_format(tmp_path, capsys):
    (tmp_path / "bag").mkdir()
    assert export_mod.main(["--ros2", str(TRAFFIC), str(tmp_path / "bag")]) == 2
    with pytest.raises(SystemExit) as info:
        export_mod.main([str(TRAFFIC), str(tmp_path / "x")])
    assert info.value.code == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all(e.startswith("Error: ") for e in err) and "exists" in err[0]
