"""Agents and tools started on their own, as a user would on separate hosts, against a
router process; hostile input to a running cloud agent; Ctrl-C of a launch."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading
import time

import msgpack
import pytest
from mcap.reader import make_reader

from common import keys
from common.messages import Health, ObjectList, VehicleState, decode
from runtime.agentmain import decode_t0
from runtime.bus import ZenohBus
from runtime.net import free_port
from runtime.recording import read_metadata, topic_counts
from tests.conftest import REPO, wait_for

pytestmark = pytest.mark.live


def alive_watcher(bus: ZenohBus):
    seen: dict[str, bool] = {}
    lock = threading.Lock()

    def cb(key, alive):
        with lock:
            seen[key] = alive

    bus.watch_alive("vrc/**", cb)
    return seen


@pytest.mark.live(shares_host=True)
def test_record_counts_every_sample_exactly(procs, router, tmp_path):
    out = tmp_path / "rec.mcap"
    summ = tmp_path / "rec.json"
    meta = tmp_path / "meta.json"
    meta.write_text(json.dumps({"purpose": "test"}))
    health: list[Health] = []

    def on_health(key, payload):
        health.append(decode(payload))

    with ZenohBus.connect([router]) as bus:
        seen = alive_watcher(bus)
        bus.subscribe("vrc/x1/health/recorder/recorder", on_health)
        rec = procs.start("record", "-o", str(out), "--connect", router, "--site", "x1", "--key", "vrc/x1/**",
                          "--metadata", f"run={meta}", "--summary", str(summ), log="rec.log")
        wait_for(lambda: seen.get("vrc/x1/alive/recorder/recorder"), 30, "the recorder's token")
        for i in range(300):  # 1 kHz, not one burst: zenoh drops what overflows a congested queue (its default)
            st = VehicleState(lat_deg=31.0, lon_deg=121.0, heading_deg=0.0, speed_mps=1.0, source="icv-1", seq=i,
                              stamp_ns=i)
            bus.publish("vrc/x1/veh/icv-1/state", st.encode())
            time.sleep(0.001)
        for _ in range(7):
            bus.publish("vrc/x1/rsu/evil/objects", b"\xff\x00garbage")  # recorded as received, not judged
        bus.publish("vrc/other/veh/icv-1/state", b"another site: not recorded")
        wait_for(lambda: health and sum(v for k, v in health[-1].counters.items() if k.startswith("recorded:")) >= 307,
                 20, "the recorder's Health to count 307 samples")
        rec.send_signal(signal.SIGTERM)
        assert rec.wait(30) == 0
    counts = topic_counts(out)
    assert counts == {"vrc/x1/veh/icv-1/state": 300, "vrc/x1/rsu/evil/objects": 7}
    assert json.loads(summ.read_text())["counts"] == counts
    assert read_metadata(out)["run"] == {"purpose": "test"}
    with open(out, "rb") as fh:
        seqs = [m.sequence for _, ch, m in make_reader(fh).iter_messages() if ch.topic.endswith("state")]
    assert seqs == list(range(300))


def hostile_payloads() -> list[tuple[str, bytes]]:
    good = ObjectList(objects=[], source="evil", stamp_ns=0).encode()
    d = msgpack.unpackb(good)
    cases = [
        ("malformed", b"\xc1\xc1\xc1"),
        ("malformed", msgpack.packb([1, 2, 3])),
        ("schema", msgpack.packb({**d, "schema": "Nope"})),
        ("schema", msgpack.packb({**d, "v": 99})),
        ("schema", VehicleState(lat_deg=0, lon_deg=0, heading_deg=0, speed_mps=0).encode()),  # wrong kind for key
        ("missing_field", msgpack.packb({k: v for k, v in d.items() if k != "objects"}
                                        | {"objects": [{"cls": "car"}]})),
        ("wrong_type", msgpack.packb({**d, "range_m": "far"})),
        ("not_finite", msgpack.packb({**d, "range_m": math.nan})),
        ("out_of_range", msgpack.packb({**d, "sensor_lat_deg": 123.0})),
        ("oversize", msgpack.packb({**d, "objects": [{}] * 5000})),
    ]
    return cases


@pytest.mark.live(shares_host=True)
def test_cloud_counts_hostile_input_and_keeps_running(procs, router, tmp_path):
    summ = tmp_path / "cloud.json"
    health: list[Health] = []
    risk_count = [0]
    lock = threading.Lock()

    def on_health(key, payload):
        with lock:
            health.append(decode(payload))

    def on_risk(key, payload):
        with lock:
            risk_count[0] += 1

    with ZenohBus.connect([router]) as bus:
        seen = alive_watcher(bus)
        bus.subscribe("vrc/x1/health/cloud/cloud", on_health)
        bus.subscribe("vrc/x1/cloud/risk", on_risk)
        cloud = procs.start("cloud", "--connect", router, "--summary", str(summ), log="cloud.log")
        wait_for(lambda: seen.get("vrc/x1/alive/cloud/cloud"), 60, "the cloud agent")
        cases = hostile_payloads()
        for _, payload in cases:
            bus.publish("vrc/x1/rsu/evil/objects", payload)
        expected: dict[str, int] = {}
        for reason, _ in cases:
            expected[reason] = expected.get(reason, 0) + 1

        def rejected_in_health():
            with lock:
                if not health:
                    return None
                c = health[-1].counters
            got = {k.split(":", 1)[1]: v for k, v in c.items() if k.startswith("rejected:")}
            return got if got == expected else None

        wait_for(rejected_in_health, 20, f"Health to count {expected}")
        with lock:
            before = risk_count[0]
        wait_for(lambda: risk_count[0] >= before + 10, 10, "RiskMap to keep flowing")
        cloud.send_signal(signal.SIGTERM)
        assert cloud.wait(30) == 0
    data = json.loads(summ.read_text())
    assert data["rejected"] == expected
    assert data["received"] == {}


@contextlib.contextmanager
def running_launch(procs, tmp_path):
    """A 60 s ``vrc launch`` in the background (its output in ``launch.log``), yielded as
    (process, port, run folder) once every agent's liveliness token is seen and the run is
    half a second past the t0 the launcher hands out; killed if still running afterwards.
    Its start barrier's margin is 1 s: what these tests judge is the stop, not how the scene
    begins."""
    port = free_port()
    out = tmp_path / "run"
    launch = procs.start("launch", "--no-picture", "--duration", "60", "--lead", "1", "--port", str(port),
                         "--out", str(out), log="launch.log")
    try:
        wait_for(lambda: (out / "logs" / "router.ready").exists(), 60, "the launch's router")
        with ZenohBus.connect([f"tcp/127.0.0.1:{port}"]) as bus:
            seen = alive_watcher(bus)
            names = ["rsu/rsu-1", "rsu/rsu-2", "cloud/cloud", "veh/icv-1"]
            wait_for(lambda: all(seen.get(f"vrc/x1/alive/{n}") for n in names), 90, "every agent")
            # the tokens mean "ready": t0 comes from the launcher's start barrier afterwards
            t0_ns = wait_for(lambda: next((decode_t0(p) for _, p in bus.query(keys.run("x1"))), None), 30, "t0")
        wait_for(lambda: time.time_ns() > t0_ns + 500_000_000, 30, "t0")
        yield launch, port, out
    finally:
        if launch.poll() is None:
            launch.kill()


def test_ctrl_c_stops_everything_and_keeps_the_logs(procs, tmp_path):
    with running_launch(procs, tmp_path) as (launch, _, out):
        launch.send_signal(signal.SIGINT)
        code = launch.wait(60)
    stdout = (tmp_path / "launch.log").read_text()
    assert code == 130, stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failures"] == ["interrupted"]
    for name in ("rsu/rsu-1", "rsu/rsu-2", "cloud/cloud", "veh/icv-1"):
        a = summary["agents"][name]
        assert a["exit_code"] == 0 and a["summary"] is not None, name
        with pytest.raises(ProcessLookupError):
            os.kill(a["summary"]["pid"], 0)
    assert summary["mcap"]["complete"], summary["mcap"]["lost"]
    assert sum(topic_counts(out / "traffic.mcap").values()) == summary["mcap"]["messages"] > 0


@pytest.mark.live(shares_host=True)
def test_deploy_configs_run_a_router_and_an_agent(procs, tmp_path):
    """deploy/router.json5 starts a router (listen overridden to a free loopback port)
    and deploy/client.json5 connects an agent to it (endpoint overridden)."""
    port = free_port()
    ready = tmp_path / "ready"
    procs.start("router", "--config", str(REPO / "deploy" / "router.json5"), "--listen", f"tcp/127.0.0.1:{port}",
                "--ready-file", str(ready), log="router.log")
    wait_for(ready.exists, 30, "the router")
    ep = f"tcp/127.0.0.1:{port}"
    with ZenohBus.connect([ep]) as bus:
        seen = alive_watcher(bus)
        procs.start("roadside", "--id", "rsu-1", "--zenoh-config", str(REPO / "deploy" / "client.json5"),
                    "--connect", ep, log="rsu.log")
        wait_for(lambda: seen.get("vrc/x1/alive/rsu/rsu-1"), 60, "the roadside unit via the deploy config")


def _pids_with(*needles: str) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                cmd = open(f"/proc/{d}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if all(n in cmd for n in needles):
                out.append(int(d))
    return out


def test_launch_reports_an_agent_that_dies_unexpectedly(procs, tmp_path):
    with running_launch(procs, tmp_path) as (launch, port, out):
        pids = _pids_with("vrc.cli roadside", "--id rsu-2", f":{port}")
        assert len(pids) == 1, pids
        # after t0 (running_launch): the launcher has seen every agent come up and is running (killed
        # earlier, the agent may be reported as one that died during start-up, which is another test)
        os.kill(pids[0], signal.SIGKILL)  # not announced to the launcher as a fault
        code = launch.wait(60)
    stdout = (tmp_path / "launch.log").read_text()
    assert code == 1, stdout
    summary = json.loads((out / "summary.json").read_text())
    assert any("rsu/rsu-2 exited unexpectedly with code -9" in f for f in summary["failures"]), summary["failures"]
    assert "rsu/rsu-2 exited unexpectedly" in stdout
    # everything else was still stopped cleanly and flushed its summary
    for name in ("rsu/rsu-1", "cloud/cloud", "veh/icv-1"):
        assert summary["agents"][name]["exit_code"] == 0 and summary["agents"][name]["summary"], name


@pytest.mark.live(shares_host=True)
def test_an_agent_waiting_for_a_router_stops_on_sigterm(procs, tmp_path):
    """An agent started before its router waits for it, and a SIGTERM still stops it then
    (zenoh's open() would hold the main thread, where Python runs signal handlers), with
    a summary saying that nothing ran."""
    summ = tmp_path / "rsu.json"
    rsu = procs.start("roadside", "--id", "rsu-1", "--connect", f"tcp/127.0.0.1:{free_port()}",
                      "--summary", str(summ), log="rsu.log")
    time.sleep(3.0)  # imported, built, and waiting at open()
    assert rsu.poll() is None, "it waits for its router"
    rsu.send_signal(signal.SIGTERM)
    assert rsu.wait(10) == 0
    data = json.loads(summ.read_text())
    assert data["started_ns"] is None and data["sent_total"] == 0 and data["role"] == "rsu"
