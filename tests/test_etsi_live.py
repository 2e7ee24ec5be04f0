"""The ETSI gateway end to end over real processes: a roadside unit on ``--wire etsi`` ->
gateway A -> UDP -> gateway B -> the cloud agent, with a real router; garbage datagrams at
gateway B's port on the way, counted."""

from __future__ import annotations

import json
import random
import signal
import socket
import threading
import time

import pytest

from common.messages import EtsiPdu, Health, ObjectList, decode
from runtime.bus import ZenohBus
from tests.conftest import wait_for

pytestmark = pytest.mark.live


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.live(shares_host=True)
def test_roadside_unit_to_cloud_through_two_gateways_over_udp(procs, router, tmp_path):
    from gateway.etsi import convert

    port = free_udp_port()
    lock = threading.Lock()
    cpms: dict[int, list[bytes]] = {}  # stamp (ms: what a TimestampIts holds) -> the CPMs the unit sent for it
    lists: list[ObjectList] = []
    cloud_health: list[Health] = []
    alive: set[str] = set()

    def on_cpm(key, payload):
        m = decode(payload)
        assert isinstance(m, EtsiPdu)
        with lock:
            cpms.setdefault((m.stamp_ns + 500_000) // 1_000_000, []).append(m.pdu)

    def on_objects(key, payload):
        with lock:
            lists.append(decode(payload))

    gw_health: list[Health] = []

    def on_health(key, payload):
        with lock:
            (gw_health if "/gateway/" in key else cloud_health).append(decode(payload))

    with ZenohBus.connect([router]) as bus:
        bus.subscribe("vrc/x1/rsu/rsu-1/cpm", on_cpm)
        bus.subscribe("vrc/x1/rsu/rsu-1/objects", on_objects)
        bus.subscribe("vrc/x1/health/cloud/cloud", on_health)
        bus.subscribe("vrc/x1/health/gateway/gw-b", on_health)
        bus.watch_alive("vrc/x1/alive/**", lambda k, up: alive.add(k) if up else alive.discard(k))
        gw_b = procs.start("gateway", "etsi", "--id", "gw-b", "--connect", router, "--listen", f"127.0.0.1:{port}",
                           "--summary", str(tmp_path / "gw-b.json"), log="gw-b.log")
        gw_a = procs.start("gateway", "etsi", "--id", "gw-a", "--connect", router, "--listen", "off",
                           "--peer", f"127.0.0.1:{port}", "--send", "cpm", "--summary", str(tmp_path / "gw-a.json"),
                           log="gw-a.log")
        wait_for(lambda: {"vrc/x1/alive/gateway/gw-a", "vrc/x1/alive/gateway/gw-b"} <= alive, 60, "both gateways")
        t0 = time.time_ns() + 2_000_000_000
        procs.start("world", "--connect", router, "--t0-ns", str(t0), log="world.log")  # the scene's truth
        procs.start("cloud", "--connect", router, "--t0-ns", str(t0), log="cloud.log")
        rsu = procs.start("roadside", "--id", "rsu-1", "--wire", "etsi", "--connect", router, "--t0-ns", str(t0),
                          log="rsu.log")
        wait_for(lambda: len(lists) >= 10, 60, "ObjectLists out of gateway B")
        # garbage at gateway B's port while the run goes on: counted, never fatal
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rng = random.Random(3)
        for i in range(300):
            tx.sendto(rng.randbytes(rng.randint(0, 300)), ("127.0.0.1", port))
            if i % 50 == 0:
                time.sleep(0.01)
        tx.close()
        with lock:
            n_before = len(lists)
        wait_for(lambda: len(lists) >= n_before + 10, 30, "ObjectLists to keep coming after the garbage")

        def cloud_received():
            with lock:
                c = cloud_health[-1].counters if cloud_health else {}
            return c.get("received:vrc/x1/rsu/rsu-1/objects", 0) >= 10

        wait_for(cloud_received, 30, "the cloud to count the gateway's ObjectLists as rsu-1's")
        for p in (rsu, gw_a):  # the senders first, so that B sees everything A sent
            p.send_signal(signal.SIGTERM)
            assert p.wait(30) == 0
        time.sleep(0.5)
        gw_b.send_signal(signal.SIGTERM)
        assert gw_b.wait(30) == 0

    station = convert.station_id("rsu", "rsu-1")
    with lock:
        got, sent = list(lists), dict(cpms)
    assert got and all(ol.source == f"etsi:{station}" for ol in got)  # none straight from the unit
    seen_objects = 0
    for ol in got:
        pdus = sent.get(ol.stamp_ns // 1_000_000)
        assert pdus, f"an ObjectList at {ol.stamp_ns} that the unit never sent as a CPM"
        want = [o for pdu in pdus for o in convert.cpm_to_objects(convert.decode_cpm_value(pdu))[0].objects]
        assert [(o.obj_id, o.cls, o.lat_deg, o.lon_deg, o.heading_deg, o.speed_mps) for o in ol.objects] == \
            [(o.obj_id, o.cls, o.lat_deg, o.lon_deg, o.heading_deg, o.speed_mps) for o in want]
        seen_objects += len(ol.objects)
    assert seen_objects > 0  # the unit sees the scene's road users
    a = json.loads((tmp_path / "gw-a.json").read_text())["counters"]
    b = json.loads((tmp_path / "gw-b.json").read_text())["counters"]
    assert a["bus:cpm"] == a["udp_out"] == a["datagrams_sent"] >= len(got)
    assert b["datagrams_received"] == a["datagrams_sent"] + 300
    assert b["udp:cpm"] == a["datagrams_sent"]
    assert sum(v for k, v in b.items() if k.startswith("udp_rejected:")) == 300
    assert b["published"] >= len(got)
    assert gw_health and gw_health[-1].role == "gateway" and gw_health[-1].counters.get("udp:cpm", 0) > 0


def test_launch_with_the_units_on_the_etsi_wire_under_the_secure_profile(procs, tmp_path):
    """vrc launch --wire etsi --secure: the units send only CPMs, the site's gateway sends them
    through UDP to itself and publishes them back as the units' ObjectLists, every link over
    mutual TLS with the router's access rules; the cloud fuses only what came through the
    gateway and the vehicle crosses cooperatively, without a collision."""
    from mcap.reader import make_reader

    from gateway.etsi import convert
    from tests.test_launch_live import cooperative_fraction

    out = tmp_path / "run"
    res = procs.run("launch", "occluded-pedestrian", "--no-picture", "--wire", "etsi", "--secure", "--duration", "12",
                    "--out", str(out), timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["ok"] and s["mcap"]["complete"], s["failures"]
    veh = s["vehicles"]["veh/icv-1"]
    assert veh["collided"] is False, veh["collisions"]
    assert veh["min_gap_pedestrians_m"]["ped-1"] > 0.5
    assert cooperative_fraction(veh["mode_timeline"], s["duration_s"]) > 0.8
    gw = s["agents"]["gateway/etsi"]
    sm, c = gw["summary"], gw["summary"]["counters"]
    assert gw["exit_code"] == 0 and gw["startup_s"][0] is not None and sm["cpu_s"] > 0
    assert c["bus:cpm"] == c["datagrams_sent"] == c["datagrams_received"] == c["udp:cpm"] == c["published"] > 0
    assert sm["rejected_total"] == 0 and sm["dropped"] == {} and sm["split"] == {"segmented": 0, "segments": 0}
    assert "clipped" in sm
    units = {r: s["agents"][f"rsu/{r}"]["summary"] for r in ("rsu-1", "rsu-2")}
    for r, u in units.items():  # each unit sent CPMs only, and every one of them came back for the cloud
        assert f"vrc/x1/rsu/{r}/objects" not in u["sent"]
        assert sm["sent"][f"vrc/x1/rsu/{r}/objects"] == u["sent"][f"vrc/x1/rsu/{r}/cpm"] > 50
    cloud = s["agents"]["cloud/cloud"]["summary"]
    assert cloud["rejected_total"] == 0
    assert all(cloud["received"].get(f"vrc/x1/rsu/{r}/objects", 0) > 50 for r in units)
    stations = {f"etsi:{convert.station_id('rsu', r)}" for r in units}
    lists = cpms = 0
    with open(out / "traffic.mcap", "rb") as fh:
        for _schema, channel, message in make_reader(fh).iter_messages():
            if channel.topic.endswith("/objects"):
                assert decode(message.data).source in stations  # nothing reached the cloud but through UDP
                lists += 1
            cpms += channel.topic.endswith("/cpm")
    assert lists == c["published"] and cpms == c["bus:cpm"]
    assert "gateway/etsi" in res.stdout and "split 0, dropped 0" in res.stdout
    rules = json.loads((out / "secure" / "router.json5").read_text())["access_control"]
    assert {"id": "subject.gateway.etsi", "cert_common_names": ["etsi"]} in rules["subjects"]


def test_the_gateway_without_a_router_fails_with_one_error_line(procs):
    from runtime.net import free_port

    res = procs.run("gateway", "etsi", "--connect", f"tcp/127.0.0.1:{free_port()}", "--listen", "127.0.0.1:0",
                    "--connect-timeout", "1", timeout=60)
    assert res.returncode == 2, res.stdout + res.stderr
    assert res.stderr.startswith("Error: no zenoh router reachable at tcp/127.0.0.1:") and \
        res.stderr.count("\n") == 1, res.stderr
