"""Two hosts for real: Linux network namespaces joined by a veth pair. Host A runs
the router, the recorder, the world (the scene's truth), the cloud and the referee; host B
the roadside units and the vehicle. B's agents reach A only over the veth link (A's loopback is not B's).

Needs root and iproute2 (`ip netns`); skipped where either is missing."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time

import pytest

from runtime.recording import topic_counts
from tests.conftest import wait_for

pytestmark = pytest.mark.live

ADDR_A, ADDR_B = "10.231.77.1", "10.231.77.2"  # inside our own namespaces only
PORT = 7447


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=20)


@pytest.fixture
def hosts():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 for network namespaces")
    a, b = f"vrcA{os.getpid()}", f"vrcB{os.getpid()}"
    try:
        ip("netns", "add", a)
        ip("netns", "add", b)
    except subprocess.CalledProcessError as exc:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        pytest.skip(f"cannot create network namespaces here: {exc.stderr.decode().strip()}")
    try:
        ip("link", "add", f"va{os.getpid() % 10000}", "type", "veth", "peer", "name", f"vb{os.getpid() % 10000}")
        ip("link", "set", f"va{os.getpid() % 10000}", "netns", a)
        ip("link", "set", f"vb{os.getpid() % 10000}", "netns", b)
        for ns, dev, addr in ((a, f"va{os.getpid() % 10000}", ADDR_A), (b, f"vb{os.getpid() % 10000}", ADDR_B)):
            ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")
        yield a, b
    finally:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_agents_on_two_hosts(hosts, procs, tmp_path):
    a, b = hosts
    ep = f"tcp/{ADDR_A}:{PORT}"
    duration = 12.0

    def start(ns: str, name: str, *args: str):
        """``vrc ARGS`` on host ``ns``: a fork of the test worker's server that enters the namespace
        itself (without a fresh interpreter), or ``ip netns exec``."""
        return procs.start(*args, log=f"{name}.log", netns=ns)

    start(a, "router", "router", "--listen", ep, "--ready-file", str(tmp_path / "ready"))
    wait_for((tmp_path / "ready").exists, 30, "the router on host A")
    # by hand, t0 is a bet on how long the agents take to start and to settle cooperative: seven
    # fresh interpreters took up to 12 s at a third of a core beside another test; forks take
    # a fraction of that, and 10 s leaves the rest as margin
    t0 = time.time_ns() + 10_000_000_000
    common = ["--connect", ep, "--t0-ns", str(t0), "--duration", str(duration), "--latency", "100ms"]
    rec = start(a, "recorder", "record", "-o", str(tmp_path / "a.mcap"), "--connect", ep, "--site", "x1",
                "--key", "vrc/x1/**")
    agents = [
        start(a, "world", "world", *common, "--summary", str(tmp_path / "world.json")),  # the scene's truth
        start(a, "cloud", "cloud", *common, "--summary", str(tmp_path / "cloud.json")),
        start(a, "referee", "referee", *common, "--summary", str(tmp_path / "referee.json")),
        start(b, "rsu-1", "roadside", "--id", "rsu-1", *common, "--summary", str(tmp_path / "rsu-1.json")),
        start(b, "rsu-2", "roadside", "--id", "rsu-2", *common, "--summary", str(tmp_path / "rsu-2.json")),
        start(b, "icv-1", "vehicle", "--id", "icv-1", *common, "--summary", str(tmp_path / "icv-1.json")),
    ]
    for p in agents:  # each stops by itself after --duration (procs stops what is left, whatever happens)
        assert p.wait(timeout=duration + 60) == 0
    rec.send_signal(signal.SIGTERM)
    assert rec.wait(30) == 0
    veh = json.loads((tmp_path / "icv-1.json").read_text())
    cloud = json.loads((tmp_path / "cloud.json").read_text())
    referee = json.loads((tmp_path / "referee.json").read_text())
    assert referee["core"]["vehicles"]["icv-1"]["collided"] is False  # the vehicle's states judged on host A
    assert referee["core"]["states"]["icv-1"] > 200
    # cooperative when the scene started: before it, while host A's agents start as fresh interpreters
    # (a third of a core took seconds), the vehicle may have been without the cloud's data
    modes = veh["core"]["mode_timeline"]
    assert [m["mode"] for m in modes if m["t_s"] <= 0.0][-1:] == ["cooperative"], modes
    assert veh["received"].get("vrc/x1/veh/icv-1/path", 0) > 50  # paths crossed from host A to host B
    assert cloud["received"].get("vrc/x1/rsu/rsu-1/objects", 0) > 50  # detections crossed from B to A
    counts = topic_counts(tmp_path / "a.mcap")
    # the recorder is stopped as soon as the agents exit, without waiting for its own
    # count (that exactness is tested in test_agents_live); the last may be in flight, on a
    # slow host up to a second of them (a third of a core lost 16 of 330)
    assert counts["vrc/x1/veh/icv-1/state"] >= veh["sent"]["vrc/x1/veh/icv-1/state"] - 25
