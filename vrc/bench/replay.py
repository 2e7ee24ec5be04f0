"""``vrc bench replay``: does replay keep its schedule, and does it drift?

A recording of ``--duration`` seconds (default 60) is made from the real messages
of a recorded run (tiled in time: the golden run of the tests, or ``--file``),
then replayed at ``--rate`` through a real router process onto a subscriber in this
process. Printed and written as JSON: the publish-side schedule error (actual
publish minus schedule) p50/p99/max, the same at the subscriber (receive minus
schedule, the router hop included), how many messages were more than 10 ms late,
and the drift: the error's linear trend over the run [ms per minute] and its last
tenth minus its first tenth. For scale, how late plain 5 ms sleeps wake up on the
machine at the same time (a VM that stalls for 100 ms makes every message due in
that time late, whatever the player does).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from common import keys
from common.errors import ConfigError
from common.stats import percentile
from runtime.agentmain import ArgParser, guard
from runtime.bus import ZenohBus, client_config
from runtime.lifeline import child_env
from runtime.net import free_port
from runtime.recording import McapLog, read_messages
from vrc.bench import calibration
from vrc.tools.replay import Player

GOLDEN = Path(__file__).resolve().parents[2] / "tests" / "data" / "golden-traffic.mcap"


def tiled(src: str, out: str, duration_s: float) -> int:
    """Write ``out``: the messages of ``src`` repeated back to back for ``duration_s`` of log time."""
    msgs = list(read_messages(src))
    if not msgs:
        raise ConfigError(f"{src} holds no messages")
    span = msgs[-1].log_time_ns - msgs[0].log_time_ns + 100_000_000
    t0, n, k = msgs[0].log_time_ns, 0, 0
    end = t0 + int(duration_s * 1e9)
    with McapLog(out, flush_period_s=None) as log:
        while True:
            for m in msgs:
                t = m.log_time_ns + k * span
                if t > end:
                    return n
                log.write(m.topic, m.payload, log_time_ns=t, publish_time_ns=t, sequence=n)
                n += 1
            k += 1


def _stats(ms: np.ndarray, t_s: np.ndarray) -> dict:
    tenth = max(1, len(ms) // 10)
    slope = float(np.polyfit(t_s, ms, 1)[0]) * 60.0 if len(ms) > 2 else 0.0
    return {"n": int(len(ms)), "late_over_10ms": int(np.sum(ms > 10.0)),
            "p50_ms": round(percentile(ms, 50), 3),
            "p99_ms": round(percentile(ms, 99), 3), "max_ms": round(float(ms.max()), 3),
            "trend_ms_per_min": round(slope, 3), "last_minus_first_tenth_ms": round(float(ms[-tenth:].mean()
                                                                                             - ms[:tenth].mean()), 3)}


def sleep_baseline(seconds: float = 5.0, period_s: float = 0.005) -> dict:
    """How late plain 5 ms sleeps wake up on this machine right now: the floor under any schedule."""
    over = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t = time.monotonic_ns()
        time.sleep(period_s)
        over.append((time.monotonic_ns() - t) / 1e6 - period_s * 1e3)
    a = np.asarray(over)
    return {"n": len(a), "p50_ms": round(percentile(a, 50), 3), "p99_ms": round(percentile(a, 99), 3),
            "max_ms": round(float(a.max()), 3)}


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc bench replay", description=__doc__.strip().splitlines()[0],
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--file", default=str(GOLDEN), help="the recording whose messages are tiled")
    p.add_argument("--duration", type=float, default=60.0, metavar="S", help="seconds of recording to replay")
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--baseline-s", type=float, default=5.0, metavar="S",
                   help="seconds of plain 5 ms sleeps timed after the replay, for scale")
    p.add_argument("--out", default="bench-replay.json", metavar="FILE", help="JSON results")
    args = p.parse_args(argv)

    def body() -> int:
        if not (args.duration > 0 and args.rate > 0 and args.baseline_s > 0):
            raise ConfigError("--duration, --rate and --baseline-s must be > 0")
        cal = calibration.measure()
        with tempfile.TemporaryDirectory() as tmp:
            rec = os.path.join(tmp, "tiled.mcap")
            n = tiled(args.file, rec, args.duration)
            msgs = list(read_messages(rec))
            endpoint = f"tcp/127.0.0.1:{free_port()}"
            ready = os.path.join(tmp, "ready")
            router = subprocess.Popen([sys.executable, "-m", "vrc.cli", "router", "--listen", endpoint,
                                       "--ready-file", ready], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, start_new_session=True, env=child_env())
            try:
                deadline = time.monotonic() + 30
                while not os.path.exists(ready):
                    if time.monotonic() > deadline or router.poll() is not None:
                        raise ConfigError("the router did not start")
                    time.sleep(0.02)
                result = _run(endpoint, msgs, args.rate)
            finally:
                router.terminate()
                router.wait(10)
        result["sleep_baseline"] = sleep_baseline(args.baseline_s)
        result.update({"messages": n, "duration_s": args.duration, "rate": args.rate, "baseline_s": args.baseline_s,
                       "cpus": os.cpu_count(), "load_1min": round(os.getloadavg()[0], 2), "calibration": cal})
        Path(args.out).write_text(json.dumps(result, indent=2))
        pub, sub = result["publish"], result["receive"]
        print(f"replay of {n} messages over {args.duration:g} s at rate {args.rate:g} "
              f"(load {result['load_1min']} on {result['cpus']} CPUs)")
        print("| side | n | late > 10 ms | p50 ms | p99 ms | max ms | trend ms/min | last-first tenth ms |\n"
              "|---|---|---|---|---|---|---|---|")
        for name, st in (("publish", pub), ("receive", sub)):
            print(f"| {name} | {st['n']} | {st['late_over_10ms']} | {st['p50_ms']} | {st['p99_ms']} | {st['max_ms']} | "
                  f"{st['trend_ms_per_min']} | {st['last_minus_first_tenth_ms']} |")
        b = result["sleep_baseline"]
        print(f"machine floor: a 5 ms sleep wakes late by p50 {b['p50_ms']} ms, p99 {b['p99_ms']} ms, "
              f"max {b['max_ms']} ms")
        calibration.report(cal, args.out)
        return 0

    return guard(body)


def _run(endpoint: str, msgs, rate: float) -> dict:
    recv: dict[str, list[int]] = collections.defaultdict(list)
    lock = threading.Lock()

    def on_sample(key: str, payload: bytes) -> None:
        t = time.monotonic_ns()
        with lock:
            recv[key].append(t)

    with ZenohBus(client_config([endpoint])) as sub_bus, ZenohBus(client_config([endpoint])) as pub_bus:
        sub_bus.subscribe(keys.everything(), on_sample)
        topics = sorted({m.topic for m in msgs})
        pubs = {t: pub_bus.session.declare_publisher(t) for t in topics}
        deadline = time.monotonic() + 10
        while not all(p.matching_status.matching for p in pubs.values()) and time.monotonic() < deadline:
            time.sleep(0.01)
        player = Player(lambda k, pl: pubs[k].put(pl), rate=rate)
        player.play(iter(msgs))
        time.sleep(0.5)  # the last messages' way through the router (a benchmark, not a test)
    first, base = msgs[0].log_time_ns, player.base_ns
    targets = np.array([base + int((m.log_time_ns - first) / rate) for m in msgs], dtype=np.int64)
    pub_err = np.asarray(player.stats.errors_ns, dtype=np.float64) / 1e6
    t_s = (targets - base) / 1e9
    by_topic: dict[str, list[int]] = collections.defaultdict(list)
    for i, m in enumerate(msgs):
        by_topic[m.topic].append(i)
    rx_err, rx_t = [], []
    lost = 0
    for topic, idx in by_topic.items():
        got = recv.get(topic, [])
        lost += max(0, len(idx) - len(got))
        for i, r in zip(idx, got):
            rx_err.append((r - targets[i]) / 1e6)
            rx_t.append(t_s[i])
    order = np.argsort(rx_t)
    return {"publish": _stats(pub_err, t_s), "receive": _stats(np.asarray(rx_err)[order], np.asarray(rx_t)[order]),
            "received": len(rx_err), "lost": lost}


if __name__ == "__main__":
    sys.exit(main())
