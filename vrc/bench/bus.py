"""``vrc bench bus``: what our bus costs over raw zenoh-python, one hop through the router.

Two processes and a router process: this one sends, an echo process sends back, so
a round trip is two hops (publisher -> router -> subscriber, twice); the figures are
round trip / 2. In the same run, for each payload:

* **raw**: bytes put with zenoh-python, the echo puts them straight back from its
  callback, the sender's callback sets an event its main thread waits on;
* **ours**: an agent at each end, the runner an agent runs (``runtime.runner.AgentRunner``)
  on a ``ZenohBus``, with a core of the bench's: the sender's runner publishes a real
  message (header, our codec); at the echo, zenoh's callback only queues the sample (the
  runner's ``Inbox``), and the runner's live loop passes it through the link layer (a
  zero-delay link that is kept, so its code runs), decodes and validates it and hands it to
  an event-driven core, whose tick gives it back to be published (header, encode); the
  sender's runner takes the echo the same way and hands it to its core;
* beside them, for context, **raw over a FIFO channel**: the bytes taken from zenoh's own
  FIFO channel by a thread of ours at each end (the idiomatic way to take samples outside
  zenoh's callback), put back at the echo; and **the codec alone**: raw's callbacks, with the
  message encoded by the sender, decoded, checked and encoded again at the echo, decoded and
  checked by the sender (what any agent that checks what it receives does at least, without
  a runner). The goal compares ours with raw.

The four take turns in blocks of 50 round trips, so that a load coming and going on a
shared host meets them alike. Payloads: a RiskMap of the demo site's size class (4 KB)
and an ObjectList of 20 detections. zenoh's shared memory (on by default for large
payloads on one host) is measured both on and off; every figure says which. Writes JSON
to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from common.clock import WallClock
from common.keys import cloud_risk, rsu_objects, schema_for_key, sender_role
from common.link import LinkSpec, LinkTable
from common.messages import DetectedObject, ObjectList, RiskMap, decode
from common.stats import percentile
from runtime.agentmain import ArgParser, guard
from runtime.bus import ZenohBus, client_config
from runtime.core import Core
from runtime.lifeline import child_env, watch_parent
from runtime.net import free_port
from runtime.runner import EVENTFD, AgentRunner, EventInbox, Inbox
from vrc.bench import calibration

KEYS = {  # (out key, echo key) per payload kind; the echo's keys carry the same schema
    "riskmap_4kB": (cloud_risk("benchping"), cloud_risk("benchpong")),
    "objectlist_20": (rsu_objects("benchping", "b"), rsu_objects("benchpong", "b")),
}


def sample_messages() -> dict[str, bytes]:
    rng = np.random.default_rng(0)
    risk = RiskMap(layout_id="0123456789abcdef", input_stamps={"rsu/rsu-1": 1, "rsu/rsu-2": 2, "veh/icv-1": 3},
                   risk=rng.integers(0, 256, 2000, dtype=np.uint8).tobytes(),
                   eta=rng.integers(0, 256, 2000, dtype=np.uint8).tobytes(), source="cloud", stamp_ns=1)
    objs = [DetectedObject(obj_id=i, cls="car", lat_deg=31.23 + i * 1e-5, lon_deg=121.47, heading_deg=90.0,
                           speed_mps=8.0, length_m=4.5, width_m=1.8) for i in range(20)]
    ol = ObjectList(objects=objs, sensor_lat_deg=31.23, sensor_lon_deg=121.47, range_m=70.0, source="b", stamp_ns=1)
    return {"riskmap_4kB": risk.encode(), "objectlist_20": ol.encode()}


def session_config(endpoint: str, shm: bool) -> zenoh.Config:
    conf = client_config([endpoint])
    conf.insert_json5("transport/shared_memory/enabled", "true" if shm else "false")
    return conf


# ------------------------------------------------------------------------- the cores ours runs
class EchoCore(Core):
    """The echo's agent: what its runner hands it on a ping key goes back on the pong key at
    once (event-driven: the runner ticks it as soon as it holds a message, as it does the
    event-driven cloud)."""

    role, agent_id, site = "cloud", "bench-echo", "benchpong"
    tick_period_ns = 1_000_000_000
    event_driven = True

    def __init__(self):
        self._pong = {ping: pong for ping, pong in KEYS.values()}
        self._out: list = []

    def subscriptions(self) -> list[str]:
        return list(self._pong)

    def on_message(self, key, msg, now_ns):
        self._out.append((self._pong[key], msg))

    def wants_tick(self, now_ns) -> bool:
        return bool(self._out)

    def tick(self, now_ns):
        out, self._out = self._out, []
        return out


class PongCore(Core):
    """The sender's agent for one payload kind: it counts what its runner hands it on the pong key."""

    role, site = "cloud", "benchping"
    tick_period_ns = 1_000_000_000
    event_driven = True

    def __init__(self, kind: str, pong: str):
        self.agent_id = f"bench-{kind}"
        self._pong = pong
        self.got = 0

    def subscriptions(self) -> list[str]:
        return [self._pong]

    def on_message(self, key, msg, now_ns):
        self.got += 1

    def tick(self, now_ns):
        return []


def runner_for(core: Core, bus: ZenohBus, inbox_kind: str) -> AgentRunner:
    """An agent's runner for ``core`` on ``bus``: a zero-delay link from each sender role of the
    bench's keys that is kept (so that its code runs, as an impaired link's would), the runner's
    inbox or the one ``inbox_kind`` names."""
    links = {f"{sender_role(key)}->{core.role}": LinkSpec() for pair in KEYS.values() for key in pair}
    runner = AgentRunner(core, bus, WallClock(), LinkTable(core.role, links, keep_ideal=True), declare_alive=False)
    if inbox_kind != "lock":
        runner.inbox = INBOXES[inbox_kind](runner.inbox._maxlen)
    return runner


# ------------------------------------------------------------------------- echo side
INBOXES = {"lock": Inbox, "eventfd": EventInbox}  # the runner's hand-over, and the eventfd one to compare

# what --steps times at the echo, in turn: zenoh's callback to the loop awake; the loop's turn to the
# decode (the inbox drained, the link, the schedule, the rate limit); the decode; the decode's end to
# the publish (the core's on_message and tick, the header, the encode); the publish
STEPS = ("handover", "take", "decode", "tick_encode", "publish")


def _fifo_echo(sub, pub) -> None:
    """Raw over zenoh's FIFO channel: this thread takes each sample from the channel and puts its
    bytes back (until the session closes)."""
    try:
        while True:
            pub.put(sub.handler.recv().payload.to_bytes())
    except zenoh.ZError:  # the channel closed with the session
        pass


def run_echo(endpoint: str, shm: bool, ready_file: str, inbox_kind: str = "lock", steps_skip: int | None = None) -> int:
    """Echo raw, raw over a FIFO channel and ours until stdin closes. Ours is an agent: an
    :class:`AgentRunner` live (``run_live``) with an :class:`EchoCore`. With ``steps_skip``
    (``--steps``), time each step of ours at the echo (:data:`STEPS`) and raw's put from its
    callback, past the first ``steps_skip`` round trips of each payload, and write the medians
    [us] beside ``ready_file`` (``<ready_file>.steps.json``) when stopped. The timing wraps
    the runner's callback, inbox wait, decode and publish (a call more each)."""
    watch_parent()  # the bench may be killed before it stops this echo
    zenoh.init_log_from_env_or("error")
    bus = ZenohBus(session_config(endpoint, shm))
    session = bus.session
    raw_puts: dict[str, list[int]] = {kind: [] for kind in KEYS}
    clock = time.perf_counter_ns

    def timed_put(sample, pub, puts):
        payload = sample.payload.to_bytes()
        t0 = clock()
        pub.put(payload)
        puts.append(clock() - t0)

    for kind, (ping, pong) in KEYS.items():
        pub = session.declare_publisher(f"{pong}/raw")
        if steps_skip is None:
            session.declare_subscriber(f"{ping}/raw", lambda s, pub=pub: pub.put(s.payload.to_bytes()))
        else:
            session.declare_subscriber(f"{ping}/raw", lambda s, pub=pub, puts=raw_puts[kind]: timed_put(s, pub, puts))
        cpub, cls = session.declare_publisher(f"{pong}/codec"), schema_for_key(ping)  # the codec alone:
        session.declare_subscriber(f"{ping}/codec", lambda s, pub=cpub, cls=cls: pub.put(  # checked, encoded again
            decode(s.payload.to_bytes(), expect=cls).encode()))
        sub = session.declare_subscriber(f"{ping}/fifo", zenoh.handlers.FifoChannel(16))
        threading.Thread(target=_fifo_echo, args=(sub, session.declare_publisher(f"{pong}/fifo")), daemon=True).start()
    runner = runner_for(EchoCore(), bus, inbox_kind)
    timed: dict[str, list[tuple[int, ...]]] = {ping: [] for ping, _ in KEYS.values()}
    if steps_skip is not None:
        _time_steps(runner, bus, timed)
    stop = threading.Event()
    loop = threading.Thread(target=runner.run_live, args=(stop,), daemon=True)
    loop.start()
    deadline = time.monotonic() + 10
    while len(runner._handles) < len(KEYS) and time.monotonic() < deadline:  # run_live subscribes first
        time.sleep(0.01)
    Path(ready_file).write_text("ready")
    sys.stdin.read()  # until the parent closes our stdin
    stop.set()
    runner.inbox.wake()
    loop.join(2)
    bus.close()
    if steps_skip is not None:
        out = {}
        for kind, (ping, _) in KEYS.items():
            rows = np.asarray(timed[ping][steps_skip:], dtype=np.float64).reshape(-1, len(STEPS)) / 1e3
            out[kind] = {f"{name}_us": round(percentile(rows[:, i], 50), 1) if len(rows) else None
                         for i, name in enumerate(STEPS)}
            puts = np.asarray(raw_puts[kind][steps_skip:], dtype=np.float64) / 1e3
            out[kind]["raw_put_us"] = round(percentile(puts, 50), 1) if len(puts) else None  # raw's one step
        Path(f"{ready_file}.steps.json").write_text(json.dumps(out))
    return 0


def _time_steps(runner: AgentRunner, bus: ZenohBus, timed: dict[str, list]) -> None:
    """Wrap the runner's callback, inbox wait, decode and publish with clocks: per ping message,
    :data:`STEPS`' durations appended to ``timed[ping key]`` when its echo is published (the
    bench has one message in flight at a time)."""
    clock = time.perf_counter_ns
    on_sample, wait, decode_, publish = runner._on_sample, runner.inbox.wait, runner._decode, bus.publish
    pong_of = {pong: ping for ping, pong in KEYS.values()}
    mark: dict[str, int] = {}

    def timed_sample(key, payload):
        mark["called"] = clock()
        on_sample(key, payload)

    def timed_wait(timeout_s):
        wait(timeout_s)
        mark["awake"] = clock()

    def timed_decode(key, payload):
        mark["decode"] = clock()
        msg = decode_(key, payload)
        mark["decoded"] = clock()
        return msg

    def timed_publish(key, payload):
        t0 = clock()
        publish(key, payload)
        ping = pong_of.get(key)
        if ping is not None and "decoded" in mark:
            m = mark
            timed[ping].append((m["awake"] - m["called"], m["decode"] - m["awake"], m["decoded"] - m["decode"],
                                t0 - m["decoded"], clock() - t0))

    runner._on_sample, runner.inbox.wait, runner._decode, bus.publish = timed_sample, timed_wait, timed_decode, \
        timed_publish


# ------------------------------------------------------------------------- sender side
def measure(endpoint: str, shm: bool, n: int, warmup: int, inbox_kind: str = "lock") -> list[dict]:
    bus = ZenohBus(session_config(endpoint, shm))
    session = bus.session
    msgs = sample_messages()
    results = []
    waiting: dict = {}  # the FIFO case's receive: since when it waits, and on which subscriber
    watchdog = threading.Thread(target=_watch_fifo, args=(waiting,), daemon=True)
    watchdog.start()
    try:
        for kind, (ping, pong) in KEYS.items():
            payload = msgs[kind]
            # raw
            got = threading.Event()
            session.declare_subscriber(f"{pong}/raw", lambda s: got.set())
            pub = session.declare_publisher(f"{ping}/raw")
            raw_case = (lambda: pub.put(payload), lambda: (got.wait(2.0), got.clear())[0])
            # raw over zenoh's FIFO channel, received by this thread
            fsub = session.declare_subscriber(f"{pong}/fifo", zenoh.handlers.FifoChannel(16))
            fpub = session.declare_publisher(f"{ping}/fifo")
            fifo_case = (lambda: fpub.put(payload), lambda: _fifo_recv(fsub, waiting))
            # the codec alone, in raw's callbacks: the message encoded here, decoded, checked and encoded
            # again at the echo, decoded and checked here
            cgot = threading.Event()
            cls = schema_for_key(pong)
            session.declare_subscriber(f"{pong}/codec", lambda s, cls=cls: (decode(s.payload.to_bytes(), expect=cls),
                                                                           cgot.set()))
            cpub = session.declare_publisher(f"{ping}/codec")
            cmsg = decode(payload)
            codec_case = (lambda: cpub.put(cmsg.encode()), lambda: (cgot.wait(2.0), cgot.clear())[0])
            # ours: an agent's runner publishes the message and hands the echo to its core
            msg = decode(payload)
            core = PongCore(kind, pong)
            runner = runner_for(core, bus, inbox_kind)
            runner.start()
            now_ns = time.time_ns  # the runner's clock: a WallClock

            def send(runner=runner, msg=msg):
                runner.publish(ping, msg, now_ns())

            def recv(runner=runner, core=core) -> bool:
                # run_live's turn (step, then wait for the next event), begun at the wait
                got, deadline = core.got, time.monotonic() + 2.0
                while core.got == got:
                    if time.monotonic() > deadline:
                        return False
                    wait_ns = runner.next_event_ns() - now_ns()
                    if wait_ns > 0:
                        runner.inbox.wait(min(wait_ns / 1e9, 0.5))
                    runner.step()
                return True

            raw, ours, fifo, codec = _loops([raw_case, (send, recv), fifo_case, codec_case], n, warmup)
            results.append(_row(kind, len(payload), shm, raw, ours, fifo, codec))
            runner.stop()
    finally:
        waiting["closed"] = True
        bus.close()
    return results


def _fifo_recv(sub, waiting: dict) -> bool:
    """One sample from ``sub``'s FIFO channel, as the echo's thread takes it; False if it did not
    come within 2 s (:func:`_watch_fifo` closes the subscriber then: the channel has no timeout)."""
    waiting["since"], waiting["sub"] = time.monotonic(), sub
    try:
        sub.handler.recv()
        return True
    except zenoh.ZError:
        return False
    finally:
        waiting["since"] = None


def _watch_fifo(waiting: dict) -> None:
    while not waiting.get("closed"):
        time.sleep(0.25)
        since = waiting.get("since")
        if since is not None and time.monotonic() - since > 2.0:
            waiting["sub"].undeclare()


BLOCK = 50  # round trips of one case before the other's: both cases meet the same load on a shared host


def _loops(cases: list[tuple], n: int, warmup: int) -> list[np.ndarray]:
    """One hop [ms] of each ``(send, recv)`` case, ``n`` round trips each after ``warmup``, the
    cases taking turns in blocks of :data:`BLOCK` (raw, ours, ..., raw, ...): a load that comes
    and goes on the host meets both alike, where one case run after the other met it in one."""
    out: list[list[float]] = [[] for _ in cases]
    for start in range(0, n + warmup, BLOCK):
        for (send, recv), times in zip(cases, out):
            for i in range(start, min(start + BLOCK, n + warmup)):
                t = time.perf_counter_ns()
                send()
                if not recv():
                    raise RuntimeError("an echo did not come back within 2 s")
                if i >= warmup:
                    times.append((time.perf_counter_ns() - t) / 2 / 1e6)  # one hop = round trip / 2 [ms]
    return [np.asarray(times) for times in out]


def _row(kind: str, size: int, shm: bool, raw: np.ndarray, ours: np.ndarray, fifo: np.ndarray,
         codec: np.ndarray) -> dict:
    def p(a: np.ndarray, q: float) -> float:
        return round(percentile(a, q), 4)

    return {"payload": kind, "bytes": size, "shared_memory": shm, "n": len(raw),
            "raw_p50_ms": p(raw, 50), "raw_p90_ms": p(raw, 90), "ours_p50_ms": p(ours, 50), "ours_p90_ms": p(ours, 90),
            "ratio_p50": round(percentile(ours, 50) / percentile(raw, 50), 3),
            "overhead_p50_ms": round(percentile(ours, 50) - percentile(raw, 50), 4),
            # beside, for context: raw bytes taken from zenoh's FIFO channel by a thread of ours
            "raw_fifo_p50_ms": p(fifo, 50), "raw_fifo_p90_ms": p(fifo, 90),
            "ratio_fifo_p50": round(percentile(ours, 50) / percentile(fifo, 50), 3),
            # and the codec alone in raw's callbacks: the least an agent that checks what it receives adds
            "codec_p50_ms": p(codec, 50), "codec_p90_ms": p(codec, 90),
            "ratio_codec_p50": round(percentile(codec, 50) / percentile(raw, 50), 3)}


def table(rows: list[dict]) -> str:
    head = ("| payload | bytes | shared memory | raw p50 / p90 [ms] | ours p50 / p90 [ms] | ours / raw at p50 "
            "| raw over a FIFO channel p50 / p90 [ms] | ours / that at p50 | the codec alone p50 / p90 [ms] "
            "| the codec alone / raw at p50 |\n"
            "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    lines = [head] + [
        f"| {r['payload']} | {r['bytes']} | {'on' if r['shared_memory'] else 'off'} | {r['raw_p50_ms']:.3f} / "
        f"{r['raw_p90_ms']:.3f} | {r['ours_p50_ms']:.3f} / {r['ours_p90_ms']:.3f} | {r['ratio_p50']:.2f} | "
        f"{r['raw_fifo_p50_ms']:.3f} / {r['raw_fifo_p90_ms']:.3f} | {r['ratio_fifo_p50']:.2f} | "
        f"{r['codec_p50_ms']:.3f} / {r['codec_p90_ms']:.3f} | {r['ratio_codec_p50']:.2f} |"
        for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc bench bus", description=__doc__.split("\n\n")[0].split(": ", 1)[1],
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("-n", type=int, default=2000, help="round trips per case")
    p.add_argument("--warmup", type=int, default=200, help="round trips discarded first")
    p.add_argument("--shm", choices=["on", "off", "both"], default="both", help="zenoh shared memory setting")
    p.add_argument("--out", default=None, help="JSON file (default runs/bench-bus-<time>.json)")
    p.add_argument("--inbox", choices=sorted(INBOXES), default="lock",
                   help="the hand-over from zenoh's callback to the loop on both sides: the runner's (lock) "
                        "or runtime.runner.EventInbox (eventfd, Linux)")
    p.add_argument("--steps", action="store_true",
                   help="also time each step of ours at the echo (the hand-over from zenoh's callback to the loop, "
                        "the link and inbox, decode, encode, publish): medians per payload, in the JSON and printed")
    p.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--steps-skip", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--connect", default=None, help=argparse.SUPPRESS)
    p.add_argument("--ready-file", default=None, help=argparse.SUPPRESS)
    p.add_argument("--shm-on", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.echo:
        return run_echo(args.connect, args.shm_on, args.ready_file, args.inbox, args.steps_skip)
    if args.n < 10 or args.warmup < 0:
        p.error("-n must be >= 10 and --warmup >= 0")
    if args.inbox == "eventfd" and not EVENTFD:
        p.error("--inbox eventfd needs Linux (os.eventfd)")
    return guard(lambda: _bench(args))


def _bench(args) -> int:
    out = Path(args.out or f"runs/bench-bus-{time.strftime('%Y%m%d-%H%M%S')}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    cal = calibration.measure()
    print(calibration.line(cal), file=sys.stderr)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    tmp = out.with_suffix(".tmp")
    tmp.mkdir(exist_ok=True)
    env = child_env(dict(os.environ, PYTHONUNBUFFERED="1"))
    router = subprocess.Popen([sys.executable, "-m", "vrc.cli", "router", "--listen", ep, "--ready-file",
                               str(tmp / "router")], stderr=subprocess.DEVNULL, env=env)
    rows: list[dict] = []
    try:
        _wait(tmp / "router")
        for shm in ([True, False] if args.shm == "both" else [args.shm == "on"]):
            ready = tmp / f"echo-{shm}"
            echo = subprocess.Popen([sys.executable, "-m", "vrc.bench.bus", "--echo", "--connect", ep, "--ready-file",
                                     str(ready), "--inbox", args.inbox] + (["--shm-on"] if shm else [])
                                    + (["--steps-skip", str(args.warmup)] if args.steps else []),
                                    stdin=subprocess.PIPE, env=env)
            try:
                _wait(ready)
                time.sleep(0.5)  # let the echo's subscriptions propagate through the router
                rows += measure(ep, shm, args.n, args.warmup, args.inbox)
            finally:
                echo.stdin.close()
                echo.wait(10)
            steps_file = Path(f"{ready}.steps.json")
            steps = json.loads(steps_file.read_text()) if args.steps and steps_file.exists() else {}
            for r in rows[-len(KEYS):]:
                print(f"{r['payload']:<14} {r['bytes']:>6} B  shm {'on ' if shm else 'off'}  "
                      f"raw p50 {r['raw_p50_ms']:.3f} ms"
                      f"  ours p50 {r['ours_p50_ms']:.3f} ms  ratio {r['ratio_p50']:.2f}"
                      f"  (raw over a FIFO channel {r['raw_fifo_p50_ms']:.3f} ms, ratio {r['ratio_fifo_p50']:.2f};"
                      f" the codec alone {r['codec_p50_ms']:.3f} ms, {r['ratio_codec_p50']:.2f} x raw)",
                      file=sys.stderr)
                if r["payload"] in steps:
                    r["echo_steps_p50_us"] = steps[r["payload"]]
                    print("    at the echo, p50 [us]: " + "  ".join(
                        f"{k[:-3]} {v}" for k, v in steps[r["payload"]].items()), file=sys.stderr)
    finally:
        router.terminate()
        router.wait(10)
        for f in tmp.iterdir():
            f.unlink()
        tmp.rmdir()
    result = {"bench": "bus", "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0],
                                          "zenoh": zenoh.__version__ if hasattr(zenoh, "__version__") else "?"},
              "hop": "round trip / 2, client -> router -> client, separate processes", "rows": rows,
              "interleaved": f"raw, ours, raw over a FIFO channel and the codec alone in turns of {BLOCK} round trips",
              "inbox": args.inbox,
              "goal": "ours at most 1.25 x raw at p50", "calibration": cal}
    out.write_text(json.dumps(result, indent=2))
    print(table(rows))
    calibration.report(cal, out)
    return 0


def _wait(path: Path, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if time.monotonic() > deadline:
            raise RuntimeError(f"{path.name} did not get ready in {timeout:.0f}s")
        time.sleep(0.02)


if __name__ == "__main__":
    sys.exit(main())
