"""The MCAP toolchain against real processes and real zenoh: a SIGKILLed recorder
loses nothing it had flushed and ``vrc recover`` makes its file whole; ``vrc replay``
puts exactly the recorded messages back on the wire."""

from __future__ import annotations

import collections
import json
import random
import signal
import threading
import time
from pathlib import Path

import pytest

from common.messages import Health, VehicleState, decode
from runtime.bus import ZenohBus
from runtime.recording import file_summary, read_messages, topic_counts
from tests.conftest import wait_for

pytestmark = pytest.mark.live

TRAFFIC = Path(__file__).parent / "data" / "golden-traffic.mcap"


@pytest.mark.live(shares_host=True)
def test_sigkilled_recorder_keeps_everything_flushed(procs, router, tmp_path):
    out = tmp_path / "rec.mcap"
    health: list[Health] = []
    n = 400
    with ZenohBus.connect([router]) as bus:
        alive = threading.Event()
        bus.watch_alive("vrc/x1/alive/recorder/*", lambda k, a: alive.set() if a else None)
        bus.subscribe("vrc/x1/health/recorder/recorder", lambda k, p: health.append(decode(p)))
        rec = procs.start("record", "-o", str(out), "--connect", router, "--site", "x1", "--key", "vrc/x1/**",
                          log="rec.log")
        wait_for(alive.is_set, 30, "the recorder's token")
        for i in range(n):
            st = VehicleState(lat_deg=31.0, lon_deg=121.0, heading_deg=0.0, speed_mps=1.0, source="icv-1", seq=i,
                              stamp_ns=time.time_ns())
            bus.publish("vrc/x1/veh/icv-1/state", st.encode())
        # the recorder says it has handed all of them to the OS (at most a flush period after the last)
        wait_for(lambda: health and health[-1].counters.get("flushed", 0) >= n, 30, "the recorder to flush")
        rec.send_signal(signal.SIGKILL)
        assert rec.wait(10) == -signal.SIGKILL
    assert not file_summary_ok(out)  # killed: no summary section
    res = procs.run("recover", str(out), str(tmp_path / "fixed.mcap"), "--json")
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert report["messages"] == {"vrc/x1/veh/icv-1/state": n} and not report["complete"]
    seqs = [decode(m.payload).seq for m in read_messages(tmp_path / "fixed.mcap")]
    assert seqs == list(range(n))
    info = procs.run("info", str(tmp_path / "fixed.mcap"), "--json")
    assert json.loads(info.stdout)["topics"]["vrc/x1/veh/icv-1/state"]["seq"]["missing"] == 0


@pytest.mark.live(shares_host=True)
def test_a_recorder_sigkilled_mid_stream_loses_at_most_a_second(procs, router, tmp_path):
    """Killed while a 200 Hz stream runs, with no wait for a flush: what the recovered
    file lacks of the traffic sent before the kill spans at most 1 s (the recorder
    hands its chunk to the OS every --flush-period, 0.25 s by default)."""
    out = tmp_path / "rec.mcap"
    sent_ns: list[int] = []
    with ZenohBus.connect([router]) as bus:
        alive = threading.Event()
        bus.watch_alive("vrc/x1/alive/recorder/*", lambda k, a: alive.set() if a else None)
        rec = procs.start("record", "-o", str(out), "--connect", router, "--site", "x1", "--key", "vrc/x1/**",
                          log="rec.log")
        wait_for(alive.is_set, 30, "the recorder's token")
        kill_at = 2.0 + random.random()  # anywhere in the recorder's flush cycle
        start = time.monotonic()
        kill_ns = None
        i = 0
        while time.monotonic() - start < 3.2:
            if kill_ns is None and time.monotonic() - start >= kill_at:
                kill_ns = time.time_ns()
                rec.send_signal(signal.SIGKILL)
            now = time.time_ns()
            st = VehicleState(lat_deg=31.0, lon_deg=121.0, heading_deg=0.0, speed_mps=1.0, source="icv-1", seq=i,
                              stamp_ns=now)
            bus.publish("vrc/x1/veh/icv-1/state", st.encode())
            sent_ns.append(now)
            i += 1
            time.sleep(0.005)
        assert rec.wait(10) == -signal.SIGKILL
    res = procs.run("recover", str(out), str(tmp_path / "fixed.mcap"), "--json")
    assert res.returncode == 0, res.stderr
    seqs = [decode(m.payload).seq for m in read_messages(tmp_path / "fixed.mcap")]
    assert seqs == list(range(len(seqs)))  # what is kept is everything up to a point
    before = sum(1 for t in sent_ns if t < kill_ns)
    lost_s = 0.0 if len(seqs) >= before else (kill_ns - sent_ns[len(seqs)]) / 1e9
    print(f"killed {kill_at:.2f} s into the stream: sent before the kill {before}, recovered {len(seqs)}, "
          f"lost the last {lost_s:.3f} s")
    assert sent_ns[before - 1] - sent_ns[0] >= 1.5e9  # the stream before the kill is longer than the bound
    assert lost_s <= 1.0, (before, len(seqs), lost_s)


def file_summary_ok(path: Path) -> bool:
    try:
        return file_summary(path)["indexed"]
    except Exception:
        return False


@pytest.mark.live(shares_host=True)
def test_replay_json_is_the_counts_alone_whatever_zenoh_logs(procs, router, tmp_path, monkeypatch):
    """zenoh's own log lines go to file descriptor 1; with --json they go to stderr and stdout holds
    the JSON only (a starved host's shared-memory watchdog errors once broke the counts' parse)."""
    monkeypatch.setenv("RUST_LOG", "info")  # zenoh logs a session's id and close at info
    res = procs.run("replay", str(TRAFFIC), "--connect", router, "--rate", "50", "--json", "--no-keys",
                    "--wait-subscribers", "0", timeout=120)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["published"] == topic_counts(TRAFFIC)
    assert "zenoh" in res.stderr  # the log lines were written, to stderr


@pytest.mark.live(shares_host=True)
def test_replay_puts_exactly_the_recording_back_on_the_wire(procs, router, tmp_path):
    """Round trip: the golden recording replayed (4x, restamped) into a new recorder gives the
    same messages per topic, in order, byte for byte apart from the shifted times."""
    expected = topic_counts(TRAFFIC)
    again = tmp_path / "again.mcap"
    health: list[Health] = []
    with ZenohBus.connect([router]) as bus:
        alive = threading.Event()
        bus.watch_alive("vrc/x1/alive/recorder/*", lambda k, a: alive.set() if a else None)
        bus.subscribe("vrc/x1/health/recorder/recorder", lambda k, p: health.append(decode(p)))
        rec = procs.start("record", "-o", str(again), "--connect", router, "--site", "x1", "--key", "vrc/x1/**",
                          log="rec.log")
        wait_for(alive.is_set, 30, "the recorder's token")
        res = procs.run("replay", str(TRAFFIC), "--connect", router, "--rate", "4", "--restamp", "--json",
                        "--no-keys", timeout=120)
        assert res.returncode == 0, res.stderr
        summary = json.loads(res.stdout)
        assert summary["published"] == expected and not summary["interrupted"]
        total = sum(expected.values())
        wait_for(lambda: health and sum(v for k, v in health[-1].counters.items() if k.startswith("recorded:"))
                 >= total, 30, "the recorder to hold every replayed message")
        rec.send_signal(signal.SIGTERM)
        assert rec.wait(30) == 0
    assert topic_counts(again) == expected
    for topic in expected:
        a = [decode(m.payload) for m in read_messages(TRAFFIC, topic)]
        b = [(decode(m.payload), m.log_time_ns) for m in read_messages(again, topic)]
        shift = b[0][0].stamp_ns - a[0].stamp_ns
        assert [m.seq for m in a] == [m.seq for m, _ in b]
        for orig, (new, _) in zip(a, b):  # restamped: every time moved by one shift, the rest as recorded
            assert new.stamp_ns - orig.stamp_ns == shift  # (a time of 0, "not set", stays 0)
            assert new.sent_ns - orig.sent_ns == (shift if orig.sent_ns else 0)
            assert orig.__class__(**{**orig.__dict__, "stamp_ns": new.stamp_ns, "sent_ns": new.sent_ns,
                                     **{k: getattr(new, k) for k in ("valid_until_ns", "input_stamps",
                                                                     "input_recv_ns", "cycle_start_ns")
                                        if hasattr(new, k)}}) == new
        # as old on arrival as when recorded (a few seconds at most under load), not the days since
        ages = sorted(t - m.stamp_ns for m, t in b)
        assert ages[len(ages) // 2] < 5_000_000_000

    # a selection: only the cloud's output, from 1 s to 2 s
    first = file_summary(TRAFFIC)["start_ns"]
    want = collections.Counter(m.topic for m in read_messages(TRAFFIC)
                               if m.topic.startswith("vrc/x1/cloud")
                               and first + 10**9 <= m.log_time_ns <= first + 2 * 10**9)
    res = procs.run("replay", str(TRAFFIC), "--connect", router, "--topics", "vrc/*/cloud/**", "--start", "1s",
                    "--end", "2s", "--json", "--no-keys", "--wait-subscribers", "0")
    assert res.returncode == 0 and json.loads(res.stdout)["published"] == dict(want)


@pytest.mark.live(shares_host=True)
def test_replay_pauses_steps_and_quits_from_the_keyboard(router, tmp_path):
    """On a terminal (a pty here): space pauses, s publishes one message, q quits with the counts."""
    import os
    import pty
    import re
    import select
    import subprocess
    import sys

    from tests.conftest import REPO

    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "vrc.cli", "replay", str(TRAFFIC), "--connect", router,
                             "--rate", "0.5", "--wait-subscribers", "0", "--json"], stdin=slave, stderr=slave,
                            stdout=subprocess.PIPE, cwd=REPO, start_new_session=True)
    os.close(slave)
    seen = b""

    def read_until(needle: bytes, timeout: float) -> None:
        nonlocal seen
        deadline = time.monotonic() + timeout
        while needle not in seen:
            left = deadline - time.monotonic()
            assert left > 0, f"no {needle!r} on the terminal; it showed {seen[-300:]!r}"
            if select.select([master], [], [], min(left, 0.2))[0]:
                try:
                    seen += os.read(master, 4096)
                except OSError:
                    break

    try:
        read_until(b"space: pause", 60)  # playing, progress line shown
        os.write(master, b" ")
        read_until(b"paused (space: resume, s: step)", 30)
        paused_at = int(re.findall(rb"(\d+) msgs  paused", seen)[-1])
        for k in (1, 2):  # each s publishes exactly one more message, and it stays paused
            seen = b""
            os.write(master, b"s")
            read_until(b"%d msgs  paused" % (paused_at + k), 30)
        os.write(master, b"q")
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        os.close(master)
    summary = json.loads(out)
    assert proc.returncode == 130 and summary["interrupted"]
    assert 0 < summary["messages"] < sum(topic_counts(TRAFFIC).values())
