"""``vrc record``: record key expressions to an MCAP file from its own process.

The zenoh callback only queues the sample with its receive time; a writer thread
writes it. Each payload is stored as received (``log_time`` = receive time,
``publish_time`` = the message's ``sent_ns``, ``sequence`` = its ``seq``). The
recorder has no link impairment: it sees what was sent. It declares a liveliness
token (``vrc/<site>/alive/recorder/<id>``) once it is subscribed, so a launcher can
wait for it before starting the agents, and publishes its own Health (per-topic
counts of what it has written, ``recorded:<topic>``) twice a second, so a launcher
or a test can wait until it has everything instead of sleeping.
"""

from __future__ import annotations

import argparse
import collections
import json
import queue
import signal
import sys
import threading
import time

import msgpack

from common import keys
from common.agentmain import DEFAULT_CONNECT, ArgParser, guard, setup_logging, write_summary
from common.bus import ZenohBus, client_config
from common.mcaplog import McapLog
from common.messages import Health

_STOP = object()


def _header(payload: bytes) -> tuple[int, int]:
    """(seq, sent_ns) of a payload, (0, 0) when it is not one of ours."""
    try:
        d = msgpack.unpackb(payload, raw=False)
        seq, sent = d.get("seq", 0), d.get("sent_ns", 0)
        return (seq if isinstance(seq, int) and seq >= 0 else 0), (sent if isinstance(sent, int) and sent >= 0 else 0)
    except Exception:
        return 0, 0


class Recorder:
    """Subscribes to key expressions on a bus and writes every sample to an McapLog."""

    def __init__(self, bus, log: McapLog, keyexprs: list[str], max_queue: int = 100_000, own_health: str = ""):
        self.bus, self.log, self.keyexprs = bus, log, keyexprs
        self.own_health = own_health  # not recorded: it would count itself
        self.q: queue.Queue = queue.Queue(maxsize=max_queue)
        self.dropped = 0
        self.received = collections.Counter()
        self._thread = threading.Thread(target=self._write_loop, name="mcap-writer", daemon=True)
        self._subs = []

    def start(self) -> None:
        self._thread.start()
        for ke in self.keyexprs:
            self._subs.append(self.bus.subscribe(ke, self._on_sample))

    def _on_sample(self, key: str, payload: bytes) -> None:
        if key == self.own_health:
            return
        try:
            self.q.put_nowait((key, payload, time.time_ns()))
        except queue.Full:
            self.dropped += 1

    def _write_loop(self) -> None:
        while True:
            item = self.q.get()
            if item is _STOP:
                return
            key, payload, recv_ns = item
            seq, sent = _header(payload)
            self.received[key] += 1
            self.log.write(key, payload, log_time_ns=recv_ns, publish_time_ns=sent or recv_ns, sequence=seq)

    def health(self, seq: int) -> Health:
        counters = {f"recorded:{k}": v for k, v in dict(self.log.counts).items()}
        counters["queue_dropped"] = self.dropped
        return Health(role="recorder", counters=counters, source="recorder", seq=seq, stamp_ns=time.time_ns(),
                      sent_ns=time.time_ns())

    def fetch_map(self, key: str, stop: threading.Event, period_s: float = 1.0) -> None:
        """Query the SiteMap until one reply arrives, and record it like a sample."""
        while not stop.is_set():
            try:
                replies = self.bus.query(key, timeout_s=period_s)
            except Exception:
                replies = []
            if replies:
                self._on_sample(key, replies[0][1])
                return
            stop.wait(period_s)

    def stop(self) -> None:
        for s in self._subs:
            s.close()
        self._subs.clear()
        self.q.put(_STOP)
        self._thread.join(timeout=30)
        self.log.close()


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc record", description="Record key expressions to an MCAP file (one channel per key, "
                  "msgpack messages, a JSON Schema per message type) until Ctrl-C or SIGTERM.",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("-o", "--out", required=True, metavar="FILE", help="the MCAP file to write")
    p.add_argument("--key", action="append", default=None, metavar="KEYEXPR",
                   help="key expression to record (repeatable; default vrc/**)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"zenoh router to connect to (repeatable; default {DEFAULT_CONNECT})")
    p.add_argument("--site", default="all", help="site id used for the recorder's liveliness token")
    p.add_argument("--id", default="recorder", help="recorder id (liveliness token)")
    p.add_argument("--query-map", default=None, metavar="SITE",
                   help="also fetch the SiteMap of SITE from its queryable (retrying every second until it answers) "
                        "and record it on vrc/SITE/map")
    p.add_argument("--metadata", action="append", default=[], metavar="NAME=JSONFILE",
                   help="add an MCAP metadata record from a JSON object of strings (repeatable)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop by itself after S seconds")
    p.add_argument("--summary", default=None, metavar="FILE", help="write per-topic counts as JSON here on exit")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])
    args = p.parse_args(argv)

    def body() -> int:
        setup_logging(args.log_level)
        keys.check_id(args.site, "--site")
        keys.check_id(args.id, "--id")
        meta = {}
        for item in args.metadata:
            name, eq, path = item.partition("=")
            if not eq:
                from common.errors import ConfigError

                raise ConfigError(f"--metadata {item!r}: expected NAME=JSONFILE")
            with open(path, encoding="utf-8") as fh:
                meta[name] = {str(k): str(v) for k, v in json.load(fh).items()}
        stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        started = time.time_ns()
        log = McapLog(args.out, metadata=meta)
        with ZenohBus(client_config(args.connect or [DEFAULT_CONNECT])) as bus:
            health_key = keys.health(args.site, "recorder", args.id)
            rec = Recorder(bus, log, args.key or ["vrc/**"], own_health=health_key)
            rec.start()
            token = bus.declare_alive(keys.alive(args.site, "recorder", args.id))
            if args.query_map:
                threading.Thread(target=rec.fetch_map, args=(keys.site_map(args.query_map), stop), daemon=True).start()
            deadline = None if args.duration is None else time.monotonic() + args.duration
            try:
                seq = 0
                while not stop.wait(0.5):
                    bus.publish(health_key, rec.health(seq).encode())
                    seq += 1
                    if deadline is not None and time.monotonic() >= deadline:
                        break
            finally:
                token.close()
                rec.stop()
                if args.summary:
                    write_summary(args.summary, {"role": "recorder", "id": args.id, "out": args.out,
                                                 "started_ns": started, "stopped_ns": time.time_ns(),
                                                 "counts": dict(log.counts), "queue_dropped": rec.dropped})
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
