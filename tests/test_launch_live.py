"""The distributed system for real: a zenoh router process, the recorder, two roadside
units, the cloud agent and a vehicle, each its own OS process, over zenoh on loopback.
The MCAP is read back with the mcap library itself."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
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
    # collisions and gaps are the referee's verdict on the vehicle's states, merged into the vehicle's entry
    referee = summary["agents"]["referee/referee"]["summary"]["core"]
    assert referee["vehicles"]["icv-1"]["min_gap_pedestrians_m"] == veh["min_gap_pedestrians_m"]
    assert referee["states"]["icv-1"] > 300
    # the report a user sees names every agent and the outcome
    for name in ("rsu/rsu-1", "rsu/rsu-2", "cloud/cloud", "veh/icv-1", "referee/referee", "collided: no",
                 "result: ok"):
        assert name in res.stdout
    # the picture of the most critical moment is drawn (the other live tests ask for --no-picture)
    assert (out / "critical.png").stat().st_size > 0 and "error" not in summary["critical"]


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
    assert set(kinds) == {"ObjectList", "VehicleState", "Intention", "RiskMap", "PlannedPath", "SiteMap", "Health",
                          "WorldTruth"}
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
    """Run with --no-fork-server: every process a fresh interpreter, the way the other live runs
    (forks of the fork server, tests/test_forkserver.py) are compared with. 13 s: the vehicle leaves
    cooperative a second after the kill at 6 s and is in minimal_risk two seconds after that (its data
    3 s old); from the degraded mode's speed cap at most (5 m/s) its comfortable stop at 2 m/s2
    takes 2.5 s: standing by 11.5 s at the latest, with a second and a half to spare."""
    out = tmp_path / "kill"
    res = procs.run("launch", "occluded-pedestrian", "--latency", "100ms", "--no-picture", "--duration", "13",
                    "--fault", "kill:cloud@6s", "--no-record", "--no-fork-server", "--out", str(out),
                    timeout=240)  # no recording read
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fork_server"] is None and not any(f for a in summary["agents"].values() for f in a["forked"])
    kill = [f for f in summary["faults"] if f["target"] == "cloud/cloud"]
    assert len(kill) == 1
    t_kill = kill[0]["applied_t_s"]
    veh = summary["vehicles"]["veh/icv-1"]
    left = [tr for tr in veh["mode_timeline"] if tr["t_s"] > t_kill and tr["mode"] != "cooperative"]
    assert left, veh["mode_timeline"]
    cfg = VehicleConfig()
    tick = 1.0 / cfg.rate_hz
    # the newest cloud data is stamped before the kill, so the threshold runs from then; a tick the
    # host let run late decides that much later (24 ms once, at a share of a core the host starved)
    late_s = summary["agents"]["veh/icv-1"]["summary"]["tick_late_ms_max"] / 1e3
    assert left[0]["t_s"] - t_kill <= cfg.degrade_after_s + tick + 0.02 + late_s, (late_s, veh["mode_timeline"])
    assert veh["final_mode"] == "minimal_risk"
    assert veh["final_speed_mps"] < 0.01
    assert veh["collided"] is False, veh["collisions"]
    assert "kill" in " ".join(summary["agents"]["cloud/cloud"]["events"])


def test_start_barrier_under_load_picks_t0_after_every_agent_is_ready(procs, tmp_path):
    """Two busy loops take the host's two cores while the agents start (for the first 1.5 s,
    longer than the fork server's and every agent's start-up here, 0.1-0.2 s each under this
    load: the suite's CPU is not spent on them), and the margin is half a second (before the
    barrier, the lead had to outlast every start-up): the run still ends ok, with t0 picked
    after the last agent was ready and every agent on that t0."""
    spin = "import time\nend = time.monotonic() + 1.5\nwhile time.monotonic() < end: pass"
    busy = [subprocess.Popen([sys.executable, "-c", spin]) for _ in range(2)]
    try:
        out = tmp_path / "loaded"
        res = procs.run("launch", "--duration", "4", "--lead", "0.5", "--no-record", "--out", str(out), timeout=240)
    finally:
        for p in busy:
            p.kill()
            p.wait()
    assert res.returncode == 0, res.stdout + res.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["ok"], s["failures"]
    st = s["startup"]
    handed, t0 = st["t0_handed_out_ns"], s["t0_ns"]
    assert t0 == handed + 500_000_000
    names = ["world/world", "rsu/rsu-1", "rsu/rsu-2", "cloud/cloud", "veh/icv-1", "referee/referee"]
    assert set(st["agents"]) == set(names)
    for name in names:
        a = s["agents"][name]
        ready = a["ready_ns"][0]
        assert a["started_ns"][0] < ready <= handed < t0, name  # seen ready before t0 was picked
        sm = a["summary"]
        assert sm["t0_source"] == "launcher" and sm["t0_ns"] == t0, name
        assert sm["ready_ns"] <= handed <= sm["t0_received_ns"] <= sm["started_ns"], name  # its own clock: same host
        assert sm["cpu_s"] > 0 and st["agents"][name]["startup_s"] > 0
    print("start-up under load [s]:", {n: st["agents"][n]["startup_s"] for n in names},
          "t0 handed out at", st["t0_handed_out_s"])
    assert "start s" in res.stdout and "t0 handed out at" in res.stdout


@pytest.mark.live(shares_host=True)
def test_agent_waits_at_the_barrier_and_stops_cleanly_without_t0(procs, router, tmp_path):
    """An agent started with --await-t0 declares its token and waits; a SIGTERM then ends it
    with exit 0 and a summary that says it never ran. Answered, it runs on the t0 it got."""
    from common import keys
    from runtime.agentmain import encode_t0
    from runtime.bus import ZenohBus
    from tests.conftest import wait_for

    seen: dict = {}
    with ZenohBus.connect([router]) as bus:
        bus.watch_alive("vrc/**", lambda k, a: seen.__setitem__(k, a))
        summ = tmp_path / "rsu.json"
        p = procs.start("roadside", "--id", "rsu-1", "--connect", router, "--await-t0", "--summary", str(summ))
        wait_for(lambda: seen.get(keys.alive("x1", "rsu", "rsu-1")), 60, "the waiting unit's token")
        p.send_signal(signal.SIGTERM)
        assert p.wait(30) == 0
        sm = json.loads(summ.read_text())
        assert sm["t0_ns"] is None and sm["core"] is None and sm["sent_total"] == 0 and sm["t0_queries"] >= 1
        assert sm["cpu_s"] > 0

        handed: list[int] = []  # t0 is picked when first asked, 1 s ahead (a slow host's agent, ready late,
        # would otherwise find a t0 picked before it started already over)

        def answer(_k):
            if not handed:
                handed.append(time.time_ns() + 1_000_000_000)
            return encode_t0(handed[0])

        bus.serve(keys.run("x1"), answer)
        summ2 = tmp_path / "rsu2.json"
        p2 = procs.start("roadside", "--id", "rsu-1", "--connect", router, "--await-t0", "--duration", "1.5",
                         "--summary", str(summ2))
        assert p2.wait(60) == 0
    sm = json.loads(summ2.read_text())
    assert sm["t0_ns"] == handed[0] and sm["t0_source"] == "launcher" and sm["sent_total"] > 0
    assert sm["core"]["frames"] > 0


@pytest.mark.live(shares_host=True)
def test_await_t0_and_t0_ns_exclude_each_other(procs):
    res = procs.run("vehicle", "--id", "icv-1", "--await-t0", "--t0-ns", "1", timeout=60)
    assert res.returncode == 2
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("Error:") and "--await-t0" in err[0], res.stderr
