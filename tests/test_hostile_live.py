"""A running cloud agent under a 1 kHz mixed stream of valid and hostile messages for
10 s, over a real router (on a host slower than our fast kind, a stream as much slower:
see ``flood_rate_hz``): it keeps publishing its RiskMap at 10 Hz, its memory (RSS
from /proc) stays bounded, and its Health counts every message exactly: each valid
one received, each hostile one rejected under its reason, each implausible detection
marked."""

from __future__ import annotations

import json
import math
import signal
import threading
import time

import msgpack
import pytest
import zenoh

from common import keys
from common.geo import LocalFrame
from common.messages import DetectedObject, Health, ObjectList, VehicleState, decode
from common.scenario import load_scenario
from runtime.bus import ZenohBus, client_config
from runtime.net import free_port
from tests.conftest import wait_for
from tests.test_bench_calibration import check_calibration

pytestmark = pytest.mark.live

RATE_HZ = 1000  # on a host of our fast kind (see flood_rate_hz)
FAST_LOOP_S = 0.3  # the slowest "fast" host: the 3-million-addition loop in 0.3 s of wall time
FLOOD_S = 10.0
N_KEYS = 40  # 25 Hz per publisher key: under the cloud's per-publisher limit (50/s, bucket 20)
SC = load_scenario("occluded-pedestrian")
SITE = SC.site_id
FRAME = LocalFrame(SC.site_params.origin_lat_deg, SC.site_params.origin_lon_deg)


def rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise AssertionError(f"no VmRSS for {pid}")


def _ped(i: int, x: float, y: float, speed: float) -> DetectedObject:
    lat, lon = FRAME.to_wgs84(x, y)
    return DetectedObject(obj_id=i, cls="pedestrian", lat_deg=float(lat), lon_deg=float(lon), heading_deg=90.0,
                          speed_mps=speed, length_m=0.6, width_m=0.6)


_VALID = msgpack.unpackb(ObjectList(objects=[_ped(0, 2.0, 30.0, 1.4), _ped(1, -3.0, 35.0, 40.0)]).encode())


def valid(stamp_ns: int) -> bytes:
    """A good list: one pedestrian near the centre, one at 40 m/s (marked implausible)."""
    return msgpack.packb({**_VALID, "stamp_ns": stamp_ns, "sent_ns": stamp_ns})


def hostile_cases() -> list[tuple[str, bytes]]:
    d = msgpack.unpackb(ObjectList(objects=[], stamp_ns=1).encode())
    obj = msgpack.unpackb(valid(1))["objects"][0]
    return [
        ("malformed", b"\xc1\xc1\xc1"),
        ("malformed", msgpack.packb([1, 2, 3])),
        ("schema", msgpack.packb({**d, "schema": "Nope"})),
        ("schema", msgpack.packb({**d, "v": 99})),
        ("schema", VehicleState(lat_deg=0, lon_deg=0, heading_deg=0, speed_mps=0).encode()),
        ("missing_field", msgpack.packb({**d, "objects": [{"cls": "car"}]})),
        ("wrong_type", msgpack.packb({**d, "range_m": "far"})),
        ("not_finite", msgpack.packb({**d, "range_m": math.nan})),
        ("out_of_range", msgpack.packb({**d, "sensor_lat_deg": 123.0})),
        ("oversize", msgpack.packb({**d, "objects": [obj] * 1001})),  # over the cloud's max_objects (1000)
        ("oversize", msgpack.packb({**d, "objects": [{}] * 5000})),  # over the codec's hard limit
    ]


def flood_rate_hz() -> int:
    """RATE_HZ on a fast host; on a slower or busier one (the loop's wall time over FAST_LOOP_S)
    as much less. The stream is sent from this process, through a router, to the cloud, all on
    one host, and zenoh-python alone costs a receiver some 75 us of CPU a sample on a fast host
    (measured: a callback subscriber at 1 kHz): on a host 5x slower with a core busy, 1 kHz is
    more than the sender, the router and the cloud together get, whatever the cloud does."""
    from vrc.bench.calibration import loop_cpu_seconds

    wall_s, _ = loop_cpu_seconds()
    return max(100, round(RATE_HZ * min(1.0, FAST_LOOP_S / wall_s)))


def test_cloud_under_a_1khz_hostile_stream(procs, tmp_path):
    rate_hz = flood_rate_hz()
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    ready = tmp_path / "router.ready"
    procs.start("router", "--listen", ep, "--ready-file", str(ready), log="router.log")
    wait_for(ready.exists, 30, "the router")
    summ = tmp_path / "cloud.json"
    lock = threading.Lock()
    health: list[Health] = []
    risk_stamps: list[int] = []
    alive: dict[str, bool] = {}

    def on_health(_k, payload):
        with lock:
            health.append(decode(payload, expect=Health))

    def on_risk(_k, payload):
        with lock:
            risk_stamps.append(msgpack.unpackb(payload)["stamp_ns"])

    with ZenohBus.connect([ep]) as bus:
        bus.watch_alive("vrc/**", lambda k, a: alive.__setitem__(k, a))
        bus.subscribe(keys.health(SITE, "cloud", "cloud"), on_health)
        bus.subscribe(keys.cloud_risk(SITE), on_risk)
        cloud = procs.start("cloud", "--connect", ep, "--summary", str(summ), log="cloud.log")
        wait_for(lambda: alive.get(keys.alive(SITE, "cloud", "cloud")), 60, "the cloud agent")
        wait_for(lambda: len(risk_stamps) >= 10, 30, "the cloud's first RiskMaps")

        # our own session, congestion control BLOCK: nothing we send is dropped on the way
        session = zenoh.open(client_config([ep]))
        try:
            pkeys = [keys.rsu_objects(SITE, f"fz-{i:02d}") for i in range(N_KEYS)]
            pubs = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK) for k in pkeys}
            cases = hostile_cases()
            big = b"\x00" * (1024 * 1024 + 1)  # over max_payload_bytes: refused before it is queued
            last_valid: dict[str, bytes] = {}
            expected: dict[str, int] = {}
            n_valid = n_sent = 0
            rss: list[tuple[float, int]] = []
            t_start = time.monotonic()
            start_ns = time.time_ns()
            next_rss = 0.0
            i = 0  # the next slot to send
            while True:
                t = time.monotonic() - t_start
                if t >= FLOOD_S:
                    break
                now_slot = int(t * rate_hz)
                if now_slot < i:  # ahead of schedule
                    time.sleep((i - now_slot) / rate_hz)
                    continue
                i = max(i, now_slot - 200)  # behind: catch up, at most 5 extra per key (the bucket holds 20)
                for slot in range(i, now_slot + 1):
                    key = pkeys[slot % N_KEYS]
                    kind = (slot // N_KEYS) % 10
                    if kind < 5 or (kind == 5 and key not in last_valid):
                        payload = last_valid[key] = valid(time.time_ns())
                        n_valid += 1
                    else:
                        if kind == 5:
                            payload, reason = last_valid[key], "out_of_order"  # a replay: the stamp is not newer
                        elif slot % 2000 == 7:
                            payload, reason = big, "oversize"
                        else:
                            reason, payload = cases[slot % len(cases)]
                        expected[reason] = expected.get(reason, 0) + 1
                    pubs[key].put(payload)
                    n_sent += 1
                i = now_slot + 1
                if t >= next_rss:
                    rss.append((round(t, 2), rss_kb(cloud.pid)))
                    next_rss += 0.5
            end_ns = time.time_ns()
            flood_s = time.monotonic() - t_start
        finally:
            session.close()

        def exact():
            with lock:
                if not health:
                    return None
                c = health[-1].counters
            got = {k.split(":", 1)[1]: v for k, v in c.items() if k.startswith("rejected:")}
            recv = sum(v for k, v in c.items() if k.startswith("received:") and "/fz-" in k)
            return (got, recv, c.get("implausible:implausible_speed", 0), c["inbox_overflow"]) \
                if got == expected and recv == n_valid else None

        try:
            got = wait_for(exact, 30, f"Health to count {expected} rejected and {n_valid} received")
        except AssertionError:
            with lock:
                last = health[-1].counters if health else {}
            raise AssertionError(f"expected rejected {expected}, {n_valid} received; Health has "
                                 f"{ {k: v for k, v in last.items() if not k.startswith('link')} }") from None
        assert got[2] == n_valid and got[3] == 0  # one 40 m/s pedestrian marked per valid list; no overflow
        rss.append((round(time.monotonic() - t_start, 2), rss_kb(cloud.pid)))
        cloud.send_signal(signal.SIGTERM)
        assert cloud.wait(30) == 0
    with lock:
        during = [s for s in risk_stamps if start_ns <= s <= end_ns]
    window_s = (end_ns - start_ns) / 1e9
    report = {"sent": n_sent, "rate_hz": round(n_sent / flood_s), "planned_rate_hz": rate_hz, "valid": n_valid,
              "rejected": expected,
              "riskmaps_in_window": len(during), "window_s": round(window_s, 2), "rss_kb": rss}
    (tmp_path / "hostile.json").write_text(json.dumps(report, indent=1))
    print(json.dumps({k: v for k, v in report.items() if k != "rss_kb"}),
          f"rss {rss[0][1]} -> {max(r for _, r in rss)} kB (max)")
    assert n_sent >= 0.5 * rate_hz * FLOOD_S, report  # ~1 kHz on a fast host (loaded: 700-1000 Hz)
    assert len(during) >= 0.9 * 10 * window_s, report  # 10 Hz output held through the flood
    # bounded memory: after the first 2 s (imports, first allocations) RSS grows by less than 40 MB,
    # besides what the compiled kernels hold where a starved cloud's ticks brought them in mid-run
    # (once: +40 MB at 0.4 of a core, a step, then flat)
    data = json.loads(summ.read_text())
    kernels_kb = (data.get("core") or {}).get("kernels_rss_kb") or 0
    settled = [r for t, r in rss if t >= 2.0]
    assert max(settled) - settled[0] < 40_000 + kernels_kb, (kernels_kb, rss)
    assert data["rejected"] == expected


def test_bench_load_runs_and_counts_every_message(procs, tmp_path):
    """``vrc bench load`` end to end at a small size: real router, real cloud, the JSON it writes.
    (No figure is judged here; the bench prints them. No warm-up: the kernels' loading is not what
    this checks.)"""
    out = tmp_path / "load.json"
    res = procs.run("bench", "load", "--rsus", "2", "--objects", "20", "--icvs", "3", "--duration", "2",
                    "--warmup", "0", "--out", str(out), timeout=180)
    assert res.returncode == 0, res.stdout + res.stderr
    d = json.loads(out.read_text())
    assert d["sent"]["objects"] > 0 and d["cloud_received"] == d["sent"]  # nothing lost on the way
    assert d["riskmaps"] > 0 and d["drops"]["summary_inbox_overflow"] == 0
    assert d["in_process_stages"]["detections"] == 40 and d["in_process_stages"]["vehicles"] == 3
    check_calibration(d)
