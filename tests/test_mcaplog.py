"""MCAP log: write every message kind, read it back with mcap's own reader and ours."""

from __future__ import annotations

import base64
import json
import threading
from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from common import keys
from common.errors import ConfigError, RecordingError, SchemaError, VrcError
from common.messages import (
    SCHEMAS,
    DetectedObject,
    EtsiPdu,
    Health,
    Intention,
    ObjectList,
    PlannedPath,
    RiskMap,
    RouteInfo,
    SignalInfo,
    SignalState,
    SiteMap,
    StaticInfo,
    TruthActor,
    VehicleState,
    WorldTruth,
    decode,
    pack_f32,
    pack_i32,
    pack_u8,
)
from runtime.recording import (
    LoggedMessage,
    McapLog,
    MessageDecoderFactory,
    json_schema,
    read_decoded,
    read_messages,
    read_metadata,
    topic_counts,
)

SITE = "t1"
T0 = 1_700_000_000_000_000_000


def sample_messages() -> list[tuple[str, bytes]]:
    """(key, payload) for every message kind plus an unknown key."""
    obj = DetectedObject(obj_id=7, cls="pedestrian", lat_deg=31.0, lon_deg=121.0, heading_deg=90.0,
                         speed_mps=1.2, length_m=0.5, width_m=0.5)
    route = RouteInfo(route_id="N_left", rows=2, cols=3, nodes=pack_i32(np.arange(6) - 1), preset=pack_u8(np.ones(6)))
    msgs = [
        (keys.rsu_objects(SITE, "rsu1"), ObjectList(objects=[obj], sensor_lat_deg=31.0, sensor_lon_deg=121.0,
                                                    range_m=80.0, source="rsu1", seq=1)),
        (keys.rsu_objects(SITE, "rsu2"), ObjectList(source="rsu2", seq=1)),
        (keys.veh_state(SITE, "veh1"), VehicleState(lat_deg=31.0, lon_deg=121.0, heading_deg=180.0, speed_mps=8.0,
                                                    source="veh1")),
        (keys.veh_intent(SITE, "veh1"), Intention(approach="N", maneuver="left", source="veh1")),
        (keys.cloud_risk(SITE), RiskMap(layout_id="L1", risk=pack_u8(np.arange(10)), eta=pack_u8(np.full(10, 255)),
                                        input_stamps={"rsu1": T0})),
        (keys.veh_path(SITE, "veh1"), PlannedPath(vehicle_id="veh1", points=pack_f32(np.zeros((4, 2))),
                                                  speed_limit_mps=pack_f32(np.ones(4)))),
        (keys.site_map(SITE), SiteMap(site=SITE, origin_lat_deg=31.0, origin_lon_deg=121.0, resolution_m=0.5,
                                      layout_id="L1", anchors=pack_f32(np.ones((5, 2))), routes=[route],
                                      static=[StaticInfo(type="building", points=pack_f32(np.zeros((3, 2))))],
                                      params={"a": 1.5})),
        (keys.health(SITE, "cloud", "cloud1"), Health(role="cloud", counters={"rx": 3}, values={"age_s": 0.1})),
        (keys.rsu_cpm(SITE, "rsu1"), EtsiPdu(pdu=bytes.fromhex("020e123456780266ac43"), source="rsu1")),
        (keys.rsu_signal(SITE, "rsu1"), SignalState(signals=[SignalInfo(id="s1", state="red",
                                                                        stop_line=pack_f32(np.zeros((2, 2))))])),
        (keys.world_truth(SITE), WorldTruth(actors=[TruthActor(id="N-S.0", cls="car", x_m=1.0, y_m=2.0, yaw_rad=0.5,
                                                               speed_mps=3.0, length_m=4.5, width_m=1.8)])),
    ]
    out = [(key, msg.encode()) for key, msg in msgs]
    out.append(("vrc/t1/something/else", b"\x01\x02 not ours"))
    return out


EXPECTED_SCHEMA = {
    "rsu/rsu1/objects": "ObjectList", "rsu/rsu2/objects": "ObjectList", "veh/veh1/state": "VehicleState",
    "veh/veh1/intent": "Intention", "cloud/risk": "RiskMap", "veh/veh1/path": "PlannedPath", "map": "SiteMap",
    "health/cloud/cloud1": "Health", "rsu/rsu1/cpm": "EtsiPdu", "rsu/rsu1/signal": "SignalState",
    "world/truth": "WorldTruth", "something/else": "",
}
REPEATS = 3  # each sample is written this many times


@pytest.fixture(scope="module")
def logfile(tmp_path_factory):
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    meta = {"run": {"scenario": "occluded-pedestrian", "seed": "42"}}
    log = McapLog(path, metadata=meta, chunk_size=1024)  # small chunks: several chunks in the file
    samples = sample_messages()
    for r in range(REPEATS):
        for i, (key, payload) in enumerate(samples):
            t = T0 + (r * len(samples) + i) * 1_000_000
            log.write(key, payload, log_time_ns=t, publish_time_ns=t - 500, sequence=r)
    log.add_metadata("site", {"name": SITE})
    log.add_attachment("scenario.toml", b"name = 'x'\n", "application/toml")
    assert log.counts == {key: REPEATS for key, _ in samples}
    assert log.bytes_written == REPEATS * sum(len(p) for _, p in samples)
    log.close()
    log.close()  # a second close is a no-op
    assert log.closed
    return path, samples


def test_mcap_reader_sees_channels_schemas_and_payloads(logfile):
    path, samples = logfile
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "vrc"
        seen: dict[str, list[bytes]] = {}
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "msgpack"
            expected = EXPECTED_SCHEMA[channel.topic.removeprefix(f"vrc/{SITE}/")]
            if expected:
                assert schema is not None and schema.name == expected and schema.encoding == "jsonschema"
            else:
                assert schema is None and channel.schema_id == 0
            seen.setdefault(channel.topic, []).append(message.data)
        summary = reader.get_summary()
        attachments = list(reader.iter_attachments())
    assert seen == {key: [payload] * REPEATS for key, payload in samples}
    assert len(summary.schemas) == len(SCHEMAS)  # one schema per message type, shared by both RSU keys
    assert len(summary.channels) == len(samples)  # one channel per key
    assert summary.statistics.chunk_count > 1
    for schema in summary.schemas.values():
        doc = json.loads(schema.data)
        assert doc["title"] == schema.name and "properties" in doc
    assert [(a.name, a.media_type, a.data) for a in attachments] == [
        ("scenario.toml", "application/toml", b"name = 'x'\n")]


def test_read_messages_round_trip(logfile):
    path, samples = logfile
    msgs = list(read_messages(path))
    assert len(msgs) == REPEATS * len(samples)
    assert all(isinstance(m, LoggedMessage) for m in msgs)
    assert [m.log_time_ns for m in msgs] == sorted(m.log_time_ns for m in msgs)
    first = msgs[: len(samples)]
    assert [(m.topic, m.payload) for m in first] == samples
    assert all(m.publish_time_ns == m.log_time_ns - 500 for m in msgs)
    assert [m.sequence for m in msgs[:: len(samples)]] == list(range(REPEATS))
    for m in first:
        assert m.schema_name == EXPECTED_SCHEMA[m.topic.removeprefix(f"vrc/{SITE}/")]
        if m.schema_name:
            assert decode(m.payload).SCHEMA == m.schema_name


def test_read_messages_topic_filter(logfile):
    path, _ = logfile
    wanted = {keys.cloud_risk(SITE), keys.veh_state(SITE, "veh1")}
    msgs = list(read_messages(path, topics=wanted))
    assert {m.topic for m in msgs} == wanted and len(msgs) == 2 * REPEATS


def test_our_decoder_factory_serves_mcaps_own_reader(logfile):
    """Registered with mcap's reader, iter_decoded_messages gives each payload as the
    message its channel's schema names; the unknown key's payload is refused, not raised."""
    path, samples = logfile
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[MessageDecoderFactory()])
        got = [(ch.topic, value) for _, ch, _, value in reader.iter_decoded_messages(log_time_order=False)]
    assert len(got) == REPEATS * len(samples)
    for (topic, value), (key, payload) in zip(got[:len(samples)], samples, strict=True):
        assert topic == key
        if EXPECTED_SCHEMA[key.removeprefix(f"vrc/{SITE}/")]:
            assert value == decode(payload)
        else:
            assert isinstance(value, SchemaError)


def test_read_decoded_accepts_what_an_agent_would(tmp_path):
    path = tmp_path / "mixed.mcap"
    good = VehicleState(lat_deg=31.0, lon_deg=121.0, heading_deg=0.0, speed_mps=1.0, source="veh1", seq=4)
    with McapLog(path) as log:
        log.write(keys.veh_state(SITE, "veh1"), good.encode(), log_time_ns=T0)
        log.write(keys.veh_state(SITE, "veh1"), b"\xc1 not msgpack", log_time_ns=T0 + 1)
        log.write(keys.veh_state(SITE, "veh1"), Intention(approach="N", maneuver="left").encode(), log_time_ns=T0 + 2)
        log.write("vrc/t1/not/ours", good.encode(), log_time_ns=T0 + 3)
    msgs = list(read_decoded(path))
    assert [m.payload for m in msgs] == [m.payload for m in read_messages(path)]
    assert msgs[0].message == good and msgs[0].error is None
    assert msgs[1].message is None and msgs[1].error.reason == "malformed"
    assert msgs[2].message is None and isinstance(msgs[2].error, SchemaError)  # an Intention on a state key
    assert msgs[3].message is None and isinstance(msgs[3].error, SchemaError)  # no schema: not decoded as a guess
    headers = [m.message for m in read_decoded(path, headers_only=True)]
    assert headers[0] == {"seq": 4, "stamp_ns": 0, "sent_ns": 0, "source": "veh1", "schema": "VehicleState",
                          "mode": "cooperative"} and headers[1] == {}
    assert headers[3]["source"] == "veh1" and all(m.error is None for m in read_decoded(path, headers_only=True))


def test_read_decoded_skips_channels_in_another_encoding(tmp_path):
    path = tmp_path / "json.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        ch = w.register_channel("/other", "json", 0)
        w.add_message(ch, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    (m,) = read_decoded(path)
    assert m.message is None and m.error.reason == "malformed"
    assert [m.message for m in read_decoded(path, headers_only=True)] == [{}]


def test_no_private_mcap_api_in_the_project():
    root = Path(__file__).resolve().parents[1]
    for pkg in ("common", "runtime", "roadside_agent", "cloud_agent", "vehicle_agent", "vrc"):
        for py in (root / pkg).rglob("*.py"):
            text = py.read_text()
            assert "_Writer__" not in text and "_Reader__" not in text, py
            assert "from mcap._" not in text and "import mcap._" not in text, py


def test_topic_counts_without_statistics(tmp_path):
    path = tmp_path / "nostats.mcap"
    with open(path, "wb") as fh:  # a file from another writer, without a statistics record
        writer = Writer(fh, use_statistics=False)
        writer.start()
        channel = writer.register_channel(keys.cloud_risk(SITE), "msgpack", 0)
        for i in range(5):
            writer.add_message(channel, log_time=i, data=b"x", publish_time=i)
        writer.finish()
    assert topic_counts(path) == {keys.cloud_risk(SITE): 5}
    assert [m.log_time_ns for m in read_messages(path, topics=keys.cloud_risk(SITE))] == list(range(5))


def test_topic_counts_and_metadata(logfile):
    path, samples = logfile
    assert topic_counts(path) == {key: REPEATS for key, _ in samples}
    assert read_metadata(path) == {"run": {"scenario": "occluded-pedestrian", "seed": "42"}, "site": {"name": SITE}}


def test_json_schemas_describe_real_messages():
    jsonschema = pytest.importorskip("jsonschema")
    for cls in SCHEMAS.values():
        doc = json_schema(cls)
        jsonschema.Draft202012Validator.check_schema(doc)
        assert doc["$schema"].endswith("2020-12/schema") and doc["description"]
        assert {"schema", "v", "source", "seq", "stamp_ns", "sent_ns"} <= set(doc["properties"])
    validator_for = {name: jsonschema.Draft202012Validator(json_schema(cls)) for name, cls in SCHEMAS.items()}
    for key, payload in sample_messages():
        cls = keys.schema_for_key(key)
        if cls is not None:
            validator_for[cls.SCHEMA].validate(_as_json(msgpack.unpackb(payload)))


def test_json_schema_field_details():
    risk = json_schema(RiskMap)["properties"]
    assert "msgpack bin" in risk["risk"]["description"] and "uint8" in risk["risk"]["description"]
    assert "packed little-endian float32 (P,2)" in json_schema(PlannedPath)["properties"]["points"]["description"]
    objects = json_schema(ObjectList)["properties"]["objects"]
    assert objects["type"] == "array" and objects["maxItems"] == 2000
    cls = objects["items"]["properties"]["cls"]
    assert cls["enum"] == ["car", "truck", "bus", "pedestrian", "cyclist", "unknown"]
    lat = objects["items"]["properties"]["lat_deg"]
    assert (lat["minimum"], lat["maximum"]) == (-90.0, 90.0)
    route_fields = json_schema(SiteMap)["properties"]["routes"]["items"]["properties"]
    assert route_fields["nodes"]["description"].startswith("packed")
    assert json_schema(Intention)["required"] == ["schema", "v", "approach", "maneuver"]


def test_concurrent_writes_exact_counts(tmp_path):
    path = tmp_path / "threads.mcap"
    per_thread, payload = 500, Health(role="veh", counters={"x": 1}).encode()

    def worker(n: int) -> None:
        key = keys.health(SITE, "veh", f"veh{n}")
        for i in range(per_thread):
            log.write(key, payload, log_time_ns=T0 + i, sequence=i)
            log.write(keys.cloud_risk(SITE), payload, log_time_ns=T0 + i)

    with McapLog(path, chunk_size=4096) as log:
        threads = [threading.Thread(target=worker, args=(n,)) for n in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    expected = {keys.health(SITE, "veh", f"veh{n}"): per_thread for n in range(4)}
    expected[keys.cloud_risk(SITE)] = 4 * per_thread
    assert log.counts == expected
    assert topic_counts(path) == expected
    counted: dict[str, int] = {}
    for m in read_messages(path):
        counted[m.topic] = counted.get(m.topic, 0) + 1
    assert counted == expected


def test_write_after_close_is_dropped(tmp_path):
    log = McapLog(tmp_path / "late.mcap", compression="none")
    log.close()
    log.write("vrc/t1/cloud/risk", b"x", log_time_ns=1)
    assert log.late_writes == 1 and log.counts == {}
    assert topic_counts(tmp_path / "late.mcap") == {}


def test_missing_and_invalid_files_raise_recording_error(tmp_path):
    missing = tmp_path / "nope.mcap"
    for fn in (read_messages, read_decoded, topic_counts, read_metadata):
        with pytest.raises(RecordingError, match="nope.mcap") as info:
            fn(missing)
        assert info.value.reason == "unreadable"
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not an mcap file at all" * 10)
    for fn in (read_messages, read_decoded):
        with pytest.raises(RecordingError, match="garbage.mcap") as info:
            list(fn(garbage))
        assert isinstance(info.value, VrcError) and not isinstance(info.value, ConfigError)
        assert info.value.reason == "corrupt" and "\n" not in str(info.value)
    truncated = tmp_path / "truncated.mcap"
    with McapLog(tmp_path / "full.mcap") as log:
        log.write(keys.cloud_risk(SITE), b"abc", log_time_ns=1)
    truncated.write_bytes((tmp_path / "full.mcap").read_bytes()[:-40])
    with pytest.raises(RecordingError, match="truncated.mcap") as info:
        topic_counts(truncated)
    assert info.value.reason == "corrupt"


def test_bad_arguments_raise_config_error(tmp_path):
    with pytest.raises(ConfigError, match="compression"):
        McapLog(tmp_path / "a.mcap", compression="brotli")
    with pytest.raises(RecordingError, match="cannot create") as info:
        McapLog(tmp_path / "no" / "such" / "dir.mcap")
    assert info.value.reason == "write"
    with McapLog(tmp_path / "b.mcap") as log:
        with pytest.raises(ConfigError, match="log_time_ns"):
            log.write("vrc/t1/map", b"", log_time_ns=-1)
        with pytest.raises(ConfigError, match="strings"):
            log.add_metadata("bad", {"n": 1})  # type: ignore[dict-item]


def _as_json(value):
    """msgpack-decoded data in the JSON data model: bin becomes a base64 string."""
    if isinstance(value, bytes):
        return base64.b64encode(value).decode()
    if isinstance(value, dict):
        return {k: _as_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_as_json(v) for v in value]
    return value
