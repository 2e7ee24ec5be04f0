"""The distributed system for real: a zenoh router process, the recorder, two roadside
units, the cloud agent and a vehicle, each its own OS process, over zenoh on loopback.
The MCAP is read back with the mcap library itself."""

from __future__ import annotations

import json
from collections import Counter

import pytest
from mcap.reader import make_reader

from common.messages import decode
from vehicle_agent.core import VehicleConfig

pytestmark = pytest.mark.live


def cooperative_fraction(timeline: list[dict], duration: float) -> float:
    """Share of [0, duration] the vehicle spent in `cooperative`."""
    t, mode, total = 0.0, "degraded", 0.0
    for tr in timeline:
        if tr["t_s"] <= 0:
            mode = tr["mode"]
            continue
        if mode == "cooperative":
            total += min(tr["t_s"], duration) - t
        t, mode = min(tr["t_s"], duration), tr["mode"]
    if mode == "cooperative":
        total += duration - t
    return total / duration


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """One demo run shared by the tests of this module (it takes ~25 s)."""
    from tests.conftest import Procs

    out = tmp_path_factory.mktemp("demo") / "run"
    res = Procs(out.parent).run("launch", "occluded-pedestrian", "--latency", "100ms", "--out", str(out), timeout=240)
    return res, out


def test_demo_ends_without_collision_and_mostly_cooperative(demo_run):
    res, out = demo_run
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"], summary["failures"]
    veh = summary["vehicles"]["veh/icv-1"]
    assert veh["collided"] is False, veh["collisions"]
    assert veh["min_gap_pedestrians_m"]["ped-1"] > 0.5
    assert cooperative_fraction(veh["mode_timeline"], summary["duration_s"]) > 0.8
    # the report a user sees names every agent and the outcome
    for name in ("rsu/rsu-1", "rsu/rsu-2", "cloud/cloud", "veh/icv-1", "collided: no", "result: ok"):
        assert name in res.stdout


def test_mcap_holds_every_kind_and_exactly_what_was_sent(demo_run):
    res, out = demo_run
    assert res.returncode == 0, res.stdout + res.stderr
    kinds: Counter = Counter()
    per_topic: Counter = Counter()
    with open(out / "traffic.mcap", "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "msgpack"
            msg = decode(message.data)  # every recorded payload is a valid message
            assert schema.name == msg.SCHEMA
            kinds[msg.SCHEMA] += 1
            per_topic[channel.topic] += 1
    assert set(kinds) == {"ObjectList", "VehicleState", "Intention", "RiskMap", "PlannedPath", "SiteMap", "Health"}
    sent: Counter = Counter()
    for f in (out / "agents").glob("*.json"):
        data = json.loads(f.read_text())
        if data["role"] != "recorder":
            sent.update(data["sent"])
    assert sent, "no agent reported what it sent"
    for topic, n in sent.items():
        assert per_topic[topic] == n, f"{topic}: sent {n}, recorded {per_topic[topic]}"
    # the only recorded topic nobody published is the map the recorder fetched by query
    assert set(per_topic) - set(sent) == {"vrc/x1/map"}


def test_cloud_output_rate_and_rsu_inputs(demo_run):
    res, out = demo_run
    summary = json.loads((out / "summary.json").read_text())
    cloud = summary["agents"]["cloud/cloud"]["summary"]
    wall = (cloud["stopped_ns"] - cloud["started_ns"]) / 1e9
    risk = cloud["sent"]["vrc/x1/cloud/risk"]
    assert 8.0 <= risk / wall <= 10.5  # ~10 Hz over its whole life
    assert cloud["received"]["vrc/x1/rsu/rsu-1/objects"] > 100
    assert cloud["received"]["vrc/x1/rsu/rsu-2/objects"] > 100
    assert cloud["rejected_total"] == 0


def test_cloud_killed_vehicle_falls_back_and_stops(procs, tmp_path):
    out = tmp_path / "kill"
    res = procs.run("launch", "occluded-pedestrian", "--latency", "100ms", "--duration", "14",
                    "--fault", "kill:cloud@6s", "--out", str(out), timeout=240)
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / "summary.json").read_text())
    kill = [f for f in summary["faults"] if f["target"] == "cloud/cloud"]
    assert len(kill) == 1
    t_kill = kill[0]["applied_t_s"]
    veh = summary["vehicles"]["veh/icv-1"]
    left = [tr for tr in veh["mode_timeline"] if tr["t_s"] > t_kill and tr["mode"] != "cooperative"]
    assert left, veh["mode_timeline"]
    cfg = VehicleConfig()
    tick = 1.0 / cfg.rate_hz
    # the newest cloud data is stamped before the kill, so the threshold runs from then
    assert left[0]["t_s"] - t_kill <= cfg.degrade_after_s + tick + 0.02, veh["mode_timeline"]
    assert veh["final_mode"] == "minimal_risk"
    assert veh["final_speed_mps"] < 0.01
    assert veh["collided"] is False, veh["collisions"]
    assert "kill" in " ".join(summary["agents"]["cloud/cloud"]["events"])
