"""Faults injected into a live run (real processes, real zenoh): what the vehicle and
the cloud do about a crashed, restarted or frozen cloud, a lost roadside unit, a
restarted router, a downlink outage and bursty loss."""

from __future__ import annotations

import json

import pytest

from common.messages import decode
from runtime.recording import read_messages
from vehicle_agent.core import VehicleConfig

pytestmark = pytest.mark.live

CFG = VehicleConfig()
TICK = 1.0 / CFG.rate_hz
SLACK = 0.02  # scheduling slack of a busy 2-core machine [s]


def launch(procs, tmp_path, *args: str) -> dict:
    """One ``vrc launch`` of the demo with ``args``; its summary. A test that does not read
    the recording passes ``--no-record`` (no recorder, no waiting for it, no picture)."""
    out = tmp_path / "run"
    res = procs.run("launch", "occluded-pedestrian", "--latency", "100ms", "--no-picture", "--out", str(out), *args,
                    timeout=240)
    assert res.returncode == 0, res.stdout + res.stderr
    s = json.loads((out / "summary.json").read_text())
    s["_out"] = out
    return s


def modes(s: dict) -> list[dict]:
    return s["vehicles"]["veh/icv-1"]["mode_timeline"]


def first_after(timeline: list[dict], t: float, pred) -> dict | None:
    return next((m for m in timeline if m["t_s"] > t and pred(m["mode"])), None)


def fault_time(s: dict, action: str, target: str) -> float:
    return next(f["applied_t_s"] for f in s["faults"] if f["action"] == action and f["target"] == target)


def test_cloud_restarted_vehicle_returns_to_cooperative(procs, tmp_path):
    # 13 s: a second past the latest return the test allows (6 s after the restart at 6 s)
    s = launch(procs, tmp_path, "--duration", "13", "--fault", "kill:cloud@4s", "--fault", "start:cloud@6s",
               "--no-record")
    t_kill, t_start = fault_time(s, "kill", "cloud/cloud"), fault_time(s, "start", "cloud/cloud")
    tl = modes(s)
    left = first_after(tl, t_kill, lambda m: m != "cooperative")
    assert left and left["t_s"] - t_kill <= CFG.degrade_after_s + TICK + SLACK, tl
    back = first_after(tl, left["t_s"], lambda m: m == "cooperative")
    # a new cloud process imports, connects, builds its site and must stay fresh for recover_after_s
    assert back and back["t_s"] - t_start <= 6.0, tl
    assert s["agents"]["cloud/cloud"]["instances"] == 2
    assert len(s["agents"]["cloud/cloud"]["summaries"]) == 1  # the killed instance wrote none
    assert s["vehicles"]["veh/icv-1"]["collided"] is False


def test_frozen_cloud_is_detected_by_staleness(procs, tmp_path):
    """SIGSTOP keeps the cloud's sockets and liveliness token (lease 10 s) alive; the
    vehicle notices from the age of the data, long before any lease could expire."""
    # 12 s: a second past the latest return the test allows (2 s after the thaw at 9 s)
    s = launch(procs, tmp_path, "--duration", "12", "--fault", "stop:cloud@5s", "--fault", "cont:cloud@9s",
               "--no-record")
    t_stop, t_cont = fault_time(s, "stop", "cloud/cloud"), fault_time(s, "cont", "cloud/cloud")
    tl = modes(s)
    left = first_after(tl, t_stop, lambda m: m != "cooperative")
    assert left and left["t_s"] - t_stop <= CFG.degrade_after_s + TICK + SLACK, tl
    back = first_after(tl, t_cont, lambda m: m == "cooperative")
    assert back and back["t_s"] - t_cont <= 2.0, tl
    assert s["agents"]["cloud/cloud"]["instances"] == 1 and s["agents"]["cloud/cloud"]["exit_code"] == 0
    assert s["vehicles"]["veh/icv-1"]["collided"] is False


def test_lost_roadside_unit_is_dropped_and_reported_missing(procs, tmp_path):
    s = launch(procs, tmp_path, "--duration", "8", "--fault", "kill:rsu-2@3s")
    t_kill = fault_time(s, "kill", "rsu/rsu-2")
    cloud = s["agents"]["cloud/cloud"]["summary"]
    assert cloud["core"]["rsu_lost"] == 1 and cloud["core"]["coverage_missing"] == ["rsu-2"]
    t0 = s["t0_ns"]
    before, after, latest = [], [], None
    for m in read_messages(s["_out"] / "traffic.mcap", topics=["vrc/x1/cloud/risk"]):
        rm = decode(m.payload)
        t = (rm.stamp_ns - t0) / 1e9
        latest = t if latest is None else max(latest, t)
        if 0.0 <= t < t_kill:
            before.append(rm.coverage_missing)
        elif t > t_kill + 0.5:  # liveliness of a killed process is gone within milliseconds
            after.append(rm.coverage_missing)
    assert before and all(x == [] for x in before)
    assert after and all(x == ["rsu-2"] for x in after)
    assert s["vehicles"]["veh/icv-1"]["collided"] is False
    # every agent stops by itself at the common end, so none sees another's stop as a loss (the
    # launcher's SIGTERM came first to rsu-1, and a busy cloud then counted it lost and ticked on)
    end_s = s["duration_s"]
    for name in ("rsu/rsu-1", "cloud/cloud", "veh/icv-1", "world/world"):
        assert s["agents"][name]["summary"]["stopped_by"] == "end", name
    assert latest <= end_s, latest  # no tick past the end
    if procs.server is not None:  # the launcher is a fork of the worker's warm server: its own is forked from it
        assert s["fork_server"]["started"] == "forked from the starter" and s["fork_server"]["forked"] >= 8


def test_router_restart_every_agent_resumes_on_its_own(procs, tmp_path):
    s = launch(procs, tmp_path, "--duration", "12", "--fault", "restart:router@5s")
    t_restart = fault_time(s, "restart", "router/router")
    for name in ("rsu/rsu-1", "rsu/rsu-2", "cloud/cloud", "veh/icv-1", "recorder/recorder"):
        a = s["agents"][name]
        assert a["instances"] == 1 and a["exit_code"] == 0, name  # nobody was restarted but the router
    back = first_after(modes(s), t_restart, lambda m: m == "cooperative")
    assert back is not None or all(m["mode"] == "cooperative" for m in modes(s)), modes(s)
    t0 = s["t0_ns"]
    late = {}
    for m in read_messages(s["_out"] / "traffic.mcap"):
        if (m.log_time_ns - t0) / 1e9 > t_restart + 3.0:
            late[m.topic] = late.get(m.topic, 0) + 1
    for topic in ("vrc/x1/rsu/rsu-1/objects", "vrc/x1/rsu/rsu-2/objects", "vrc/x1/cloud/risk",
                  "vrc/x1/veh/icv-1/path", "vrc/x1/veh/icv-1/state"):
        assert late.get(topic, 0) > 10, (topic, late)  # traffic flows again through the new router


def test_three_second_downlink_outage(procs, tmp_path):
    # 10 s: a second past the latest return the test allows (recover_after_s + 0.5 s after the outage)
    s = launch(procs, tmp_path, "--duration", "10", "--outage", "cloud->veh: 5s-8s", "--no-record")
    tl = modes(s)
    left = first_after(tl, 5.0, lambda m: m != "cooperative")
    assert left and left["t_s"] <= 5.0 + CFG.degrade_after_s + TICK + SLACK, tl
    assert left["mode"] == "degraded"  # 3 s is not longer than the minimal-risk threshold
    back = first_after(tl, 8.0, lambda m: m == "cooperative")
    assert back and 8.0 + CFG.recover_after_s <= back["t_s"] <= 8.0 + CFG.recover_after_s + 0.5, tl
    veh = s["agents"]["veh/icv-1"]["summary"]
    link = veh["links"]["cloud->veh"]
    assert 50 <= link["dropped_outage"] <= 70 and link["dropped_loss"] == 0  # ~30 RiskMaps + ~30 paths
    assert s["vehicles"]["veh/icv-1"]["collided"] is False


def test_thirty_percent_gilbert_elliott_loss(procs, tmp_path):
    ge = "delay=100ms loss=ge(0.15,0.35)"  # stationary loss p/(p+r) = 0.3, bursts of 1/r = 2.9 on average
    s = launch(procs, tmp_path, "--link", f"cloud->veh: {ge}", "--link", f"veh->cloud: {ge}", "--no-record")
    for agent, link in (("veh/icv-1", "cloud->veh"), ("cloud/cloud", "veh->cloud")):
        st = s["agents"][agent]["summary"]["links"][link]
        assert 0.2 <= st["dropped_loss"] / st["offered"] <= 0.4, st
    assert s["vehicles"]["veh/icv-1"]["collided"] is False
