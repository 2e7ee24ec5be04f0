"""The live Foxglove server: a real foxglove-sdk WebSocket server and a real WebSocket client
(``websockets``) speaking Foxglove's WebSocket protocol: the server's info, channel
advertisements with Foxglove's own JSON Schemas, subscriptions, and binary message frames
(opcode 1, subscription id, log time, payload). First in-process over the golden
recording's messages, then (live) a whole ``vrc launch --foxglove``."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time
from pathlib import Path

import jsonschema
import pytest

from runtime.recording import read_messages
from vrc.interop import live as live_mod
from vrc.interop import scene as scene_mod

TRAFFIC = Path(__file__).parent / "data" / "golden-traffic.mcap"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]  # the SDK's name for it, and the protocol's first
MESSAGE_DATA = 1


async def _watch(port: int, until, connect_timeout_s: float = 30.0) -> dict:
    """Connect, subscribe to every advertised channel, collect messages until ``until()`` or the server closes."""
    import websockets

    deadline = time.monotonic() + connect_timeout_s
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)
    out = {"subprotocol": ws.subprotocol, "ops": [], "channels": {}, "messages": {}, "statuses": []}
    subs: dict[int, str] = {}
    async with ws:
        while not until(out):
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except asyncio.TimeoutError:
                continue
            except websockets.ConnectionClosed:
                break
            if isinstance(frame, str):
                doc = json.loads(frame)
                out["ops"].append(doc["op"])
                if doc["op"] == "status":
                    out["statuses"].append(doc.get("message", ""))
                if doc["op"] == "advertise":
                    new = []
                    for ch in doc["channels"]:
                        out["channels"][ch["topic"]] = ch
                        subs[len(subs) + 1] = ch["topic"]
                        new.append({"id": len(subs), "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            elif frame[0] == MESSAGE_DATA:
                sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
                out["messages"].setdefault(subs[sub_id], []).append(json.loads(frame[13:]))
    return out


def watch(port: int, until, **kw) -> dict:
    return asyncio.run(_watch(port, until, **kw))


def check_against_schemas(seen: dict, per_topic: int | None = None) -> None:
    """Every advertised schema is the vendored one of its name; every message validates against
    it, or with ``per_topic`` that many of each topic's, spread evenly from its first to its last
    (jsonschema takes milliseconds a message: the nine hundred of a 4 s live run were seconds of CPU)."""
    for topic, ch in seen["channels"].items():
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema", topic
        schema = json.loads(ch["schema"])
        assert schema == scene_mod.schemas()[ch["schemaName"]], topic
        check = jsonschema.validators.validator_for(schema)(schema)
        msgs = seen["messages"].get(topic, [])
        if per_topic is not None and len(msgs) > per_topic:
            msgs = [msgs[round(i * (len(msgs) - 1) / (per_topic - 1))] for i in range(per_topic)]
        for msg in msgs:
            errors = list(check.iter_errors(msg))
            assert not errors, f"{topic}: {errors[0].message[:200]}"


def test_the_server_advertises_every_topic_and_serves_the_golden_run():
    sink = live_mod.FoxgloveSink("127.0.0.1", 0, "test")
    try:
        expected = scene_mod.topics_of(["rsu-1", "rsu-2"], ["icv-1"],
                                       [("cloud", "cloud"), ("rsu", "rsu-1"), ("rsu", "rsu-2"), ("veh", "icv-1")])
        expected.pop("/risk")
        for topic, schema in expected.items():
            sink.declare(topic, schema)
        bridge = live_mod.Bridge(sink)
        done = threading.Event()

        def feed():
            while not done.wait(0.05):  # until the client is subscribed to every channel
                if len(seen_channels) == len(expected):
                    break
            time.sleep(0.3)
            for m in read_messages(TRAFFIC):
                bridge.on_sample(m.topic, m.payload)
            bridge.on_sample("vrc/x1/veh/icv-1/state", b"\x93garbage")  # counted, never raised
            done.set()

        seen_channels: dict = {}
        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()

        def until(out):
            seen_channels.update(out["channels"])
            return done.is_set() and len(out["messages"].get("/agents/cloud/cloud", [])) >= 6 and \
                len(out["messages"].get("/icv/icv-1/mode", [])) >= 100

        seen = watch(sink.port, until)
        feeder.join(10)
    finally:
        sink.stop()
    assert seen["subprotocol"] in SUBPROTOCOLS and seen["ops"][0] == "serverInfo"
    assert set(seen["channels"]) == set(expected)
    assert {t: c["schemaName"] for t, c in seen["channels"].items()} == expected
    for topic in ("/site", "/site/fix", "/risk/grid", "/objects", "/icvs", "/paths", "/icv/icv-1/fix",
                  "/rsu/rsu-1/fix", "/agents/veh/icv-1"):
        assert seen["messages"].get(topic), f"nothing on {topic}"
    assert bridge.counters()["rejected"] == 1 and bridge.counters()["received"] > 400
    check_against_schemas(seen)
    assert not seen["statuses"], seen["statuses"]


@pytest.mark.live
def test_launch_foxglove_serves_the_run(procs, tmp_path):
    out = tmp_path / "run"
    log = tmp_path / "launch.log"
    proc = procs.start("launch", "occluded-pedestrian", "--duration", "4", "--latency", "50ms", "--out", str(out),
                       "--video", "--no-picture", "--foxglove", "0", log=log.name)
    try:
        ready = out / "logs" / "foxglove.ready"
        deadline = time.monotonic() + 90
        while not ready.exists():
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "the Foxglove server never named its port"
            time.sleep(0.05)
        port = int(ready.read_text())
        seen = watch(port, lambda o: False)  # until the run ends and the server closes
        code = proc.wait(120)
    finally:
        if proc.poll() is None:
            proc.kill()
    stdout = log.read_text()
    assert code == 0, stdout
    assert seen["subprotocol"] in SUBPROTOCOLS and seen["ops"][0] == "serverInfo"
    for topic, schema in {"/site": "foxglove.SceneUpdate", "/site/fix": "foxglove.LocationFix",
                          "/risk/grid": "foxglove.Grid", "/objects": "foxglove.SceneUpdate",
                          "/icvs": "foxglove.SceneUpdate", "/paths": "foxglove.SceneUpdate",
                          "/icv/icv-1/fix": "foxglove.LocationFix", "/icv/icv-1/mode": "vrc.VehicleMode",
                          "/agents/cloud/cloud": "vrc.Health"}.items():
        assert seen["channels"][topic]["schemaName"] == schema
        assert seen["messages"].get(topic), f"nothing arrived on {topic}"
    check_against_schemas(seen, per_topic=20)
    links = [m["links"] for m in seen["messages"]["/agents/cloud/cloud"] if m["links"]]
    assert links and "offered" in next(iter(links[-1].values()))  # the cloud's receive link, with its counts
    summary = json.loads((out / "summary.json").read_text())
    assert summary["foxglove"]["url"] == f"ws://127.0.0.1:{port}" and summary["ok"]
    # the report names where it served, and links the video of the run (the demo's test checks the picture)
    assert f"served to Foxglove at ws://127.0.0.1:{port}" in stdout
    assert str(out / "run.mp4") in stdout and not (out / "critical.png").exists()
    assert summary["video"]["frames"] > 10 and (out / "run.mp4").stat().st_size > 10_000
    fox = summary["agents"]["foxglove/foxglove"]["summary"]
    assert fox["received_total"] > 100 and fox["rejected_total"] == 0
