"""``vrc launch corridor`` for real: a router per site linked to a backbone router, each
site's units and cloud on its own router, the vehicles on the backbone. Two runs. In the
first, icv-1 is handed from x1 to x2 cooperative throughout, while x3's router is killed
early: icv-2, in x3, falls back as for a lost cloud and stops; icv-1, two sites away, never
notices. What crosses from one site to another gets 50 ms (``--site-latency``, our link
layer). In the second, every router stays up and both vehicles drive through all three
sites, cooperative in each."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import warnings

import pytest

from common import keys
from runtime.recording import topic_counts
from vehicle_agent.core import VehicleConfig
from vrc.tools.info import file_info

pytestmark = pytest.mark.live

CFG = VehicleConfig()
TICK = 1.0 / CFG.rate_hz
SLACK = 0.02  # scheduling slack of a busy 2-core machine [s]
STARVED_S = 0.25  # ticks this late: the host, not the system, decides whether data ages past degrade_after_s


class StarvedHost(UserWarning):
    """The host ran the agents' ticks so late that the run is judged by what it allowed."""
SITE_MS = 50  # the one-way delay from site to site


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be made here (None: they can)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return "needs root and iproute2"
    probe = f"vrcprobe{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True)
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None if made.returncode == 0 else made.stderr.decode().strip()


def test_corridor_handover_and_a_dead_site_router(procs, tmp_path):
    """Where network namespaces can be made (root, iproute2), each site's router and agents
    run in a namespace of its own and reach the backbone only over its veth link
    (``--hosts netns``); elsewhere everything is on loopback. The same run and checks either
    way: one run of about 40 s, not one of each, for the suite's time."""
    if netns_unavailable() is not None:
        check_run(procs, tmp_path)
        return

    def ours() -> set[str]:
        listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split()
        return {n for n in listed if n.startswith("vrc") and "-" in n}

    before = ours()
    out = check_run(procs, tmp_path, "--hosts", "netns")
    for site in ("x1", "x2", "x3"):  # each site's router listened on its own end of its link, not on loopback
        assert "listening on tcp/10." in (out / "logs" / f"router-router-{site}.log").read_text()
    assert ours() <= before  # the namespaces are gone with the run


def one_agent(s: dict, name: str) -> dict:
    """The summary of an agent's one instance."""
    [sm] = s["agents"][name]["summaries"]
    return sm


def check_run(procs, tmp_path, *extra: str):
    out = tmp_path / "run"
    res = procs.run("launch", "corridor", "--no-picture", "--duration", "17", "--fault", "kill:router@x3@3s",
                    "--site-latency", f"{SITE_MS}ms", "--out", str(out), *extra, timeout=240)
    assert res.returncode == 0, res.stdout + res.stderr
    s = json.loads((out / "summary.json").read_text())
    t_kill = next(f["applied_t_s"] for f in s["faults"] if f["target"] == "router/router-x3")
    one, two = s["vehicles"]["veh/icv-1"], s["vehicles"]["veh/icv-2"]
    # icv-1: x1 then x2, cooperative throughout (its data never older than degrade_after_s) on a host
    # that kept the schedule. Seventeen processes at a third of a core beside another test ran ticks
    # up to 0.56 s late: icv-1's data then aged past the threshold for a moment, it drove slower
    # meanwhile and crossed later. There it must come back within that lateness, never stop, and
    # still hand over cooperative; said in the report, never silently.
    late_s = max((one_agent(s, n).get("tick_late_ms_max") or 0.0) / 1e3
                 for n in ("veh/icv-1", "cloud/x1", "cloud/x2", "rsu/x1-rsu-1", "rsu/x1-rsu-2"))
    tl = one["mode_timeline"]
    [h] = one["handovers"]
    assert (h["from"], h["to"], h["mode"], h["had_path"], h["had_risk"]) == ("x1", "x2", "cooperative", True, True)
    if late_s < STARVED_S:
        assert [m["mode"] for m in tl] == ["cooperative"], tl
        assert 14.0 < h["t_s"] < 15.0, h
    else:
        warnings.warn(f"ticks ran up to {late_s:.2f} s late (a starved host): icv-1's modes {tl}", StarvedHost,
                      stacklevel=2)
        assert "minimal_risk" not in [m["mode"] for m in tl] and tl[-1]["mode"] == "cooperative", tl
        for off, back in zip(tl, tl[1:]):
            if off["mode"] != "cooperative":
                assert back["t_s"] - off["t_s"] <= late_s + CFG.recover_after_s + TICK + SLACK, tl
        assert 14.0 < h["t_s"] < 17.0, h
    assert one["site"] == "x2" and not one["collided"]
    # x2's path and RiskMap were in before the boundary: at the handover younger than the vehicle's
    # staleness threshold (a cycle or two on a quiet host; 0.49 s at a third of a core; the virtual
    # run in test_corridor.py holds it to one cycle)
    assert h["data_age_s"] < 1.0, h  # VehicleConfig.degrade_after_s
    # x2's and x3's data crossed the backbone while icv-1 was in x1: 50 ms late at the receiver (the link layer's
    # delay on top of the host's, which is not in the figure), and so did icv-1's messages to x2's cloud
    site = one_agent(s, "veh/icv-1")["links"]["site->veh"]
    assert site["offered"] > 20 and site["delay_p50_ms"] == pytest.approx(SITE_MS, abs=1.0), site
    assert one_agent(s, "cloud/x2")["links"]["site->cloud"]["offered"] > 10
    assert "site->veh delay=fixed(50ms)" in res.stdout  # the report's links
    # icv-2, in x3: out of cooperative within its staleness threshold plus a tick of the kill, then stopped
    left = next(m for m in two["mode_timeline"] if m["mode"] != "cooperative")
    assert left["t_s"] - t_kill <= CFG.degrade_after_s + TICK + SLACK, two["mode_timeline"]
    assert two["final_mode"] == "minimal_risk" and two["final_speed_mps"] == 0.0 and not two["collided"]
    # one recorder on the backbone has every site's traffic: each cloud's RiskMap, icv-1's paths from x1 and x2
    topics = topic_counts(out / "traffic.mcap")
    for site in ("x1", "x2", "x3"):
        assert topics.get(keys.cloud_risk(site), 0) > 0, site
    assert topics.get(keys.veh_path("x1", "icv-1"), 0) > 100 and topics.get(keys.veh_path("x2", "icv-1"), 0) > 20
    assert topics[keys.cloud_risk("x3")] < topics[keys.cloud_risk("x1")] / 2  # x3 went silent at 3 s of 17
    sites = file_info(out / "traffic.mcap")["sites"]  # vrc info's traffic per site
    assert set(sites) == {"x1", "x2", "x3"} and all(v["messages"] > 100 and v["bytes_per_s"] > 0
                                                    for v in sites.values())
    return out


@pytest.mark.long
def test_two_vehicles_drive_through_all_three_sites_cooperative(procs, tmp_path):
    """Every router alive, 36 s of scene: icv-1 drives x1, x2, x3 and icv-2 the other way, each
    cooperative in every site, with one handover per boundary and the next site's path and
    RiskMap in before it (in network namespaces where they can be made, else on loopback). No
    recorder: the other run checks the recording. Marked long (``--long`` runs it): its 17
    processes take about 0.4 of a fast core for 36 s, nearly the two cores of a slow host, where
    the vehicle's data then ran late beside the rest of the suite (1.07 s at a third of a core);
    the virtual run of the same corridor (tests/test_corridor.py) is in every run."""
    hosts = [] if netns_unavailable() is not None else ["--hosts", "netns"]
    out = tmp_path / "run"
    res = procs.run("launch", "corridor", "--no-picture", "--no-record", "--duration", "36", "--out", str(out),
                    *hosts, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["ok"], s["failures"]
    for vid, order in (("icv-1", ["x1", "x2", "x3"]), ("icv-2", ["x3", "x2", "x1"])):
        v = s["vehicles"][f"veh/{vid}"]
        assert [m["mode"] for m in v["mode_timeline"]] == ["cooperative"], (vid, v["mode_timeline"])
        assert v["site"] == order[-1] and not v["collided"], vid
        hs = v["handovers"]
        assert [(h["from"], h["to"]) for h in hs] == list(zip(order, order[1:])), (vid, hs)
        # the next site's data was in before each boundary; live it is judged against the vehicle's
        # staleness threshold (a cycle or two on a quiet host), the virtual run holds it to one cycle
        assert all(h["mode"] == "cooperative" and h["had_path"] and h["had_risk"] and h["data_age_s"] < 1.0
                   for h in hs), (vid, hs)
        assert v["max_data_age_s"] < CFG.degrade_after_s, vid  # never a stretch that left it without data
