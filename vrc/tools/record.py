"""``vrc record``: record key expressions to an MCAP file from its own process.

The zenoh callback only queues the sample with its receive time; a writer thread
writes it. Each payload is stored as received (``log_time`` = receive time,
``publish_time`` = the message's ``sent_ns``, ``sequence`` = its ``seq``). The
recorder has no link impairment: it sees what was sent. It declares a liveliness
token (``vrc/<site>/alive/recorder/<id>``) once it is subscribed, so a launcher can
wait for it before starting the agents, and publishes its own Health (per-topic
counts of what it has written, ``recorded:<topic>``) twice a second, so a launcher
or a test can wait until it has everything instead of sleeping.

Bounded loss: the chunk in progress goes to the OS every ``--flush-period`` (0.25 s),
also when idle (the writer wakes when a flush is due), so a SIGKILLed recorder loses
that period plus however late its writer runs (``vrc recover`` makes the rest a valid
file). ``--split-size`` / ``--split-duration``
rotate files. Drops are visible: every publisher's ``seq`` is tracked per topic and
its gaps are in the summary (``seq_gaps``) and in each file's ``seq_gaps`` metadata
record (JSON per topic); the ``versions`` record names the software that wrote it.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import queue
import signal
import sys
import threading
import time
from importlib import metadata as importlib_metadata

from common import keys
from common.errors import ConfigError
from common.messages import Health
from runtime.agentmain import DEFAULT_CONNECT, ArgParser, guard, setup_logging, write_summary
from runtime.bus import Stopped, ZenohBus, client_config
from runtime.recording import McapLog, RotatingMcapLog, SeqTracker, message_header

_STOP = object()
IDLE_WAKE_S = 0.2  # the writer wakes at least this often when idle
# the recorder hands its chunk to the OS this often: what a SIGKILL loses is this plus how late the
# writer runs (on a loaded 2-core host a second's period lost up to a second and more)
RECORD_FLUSH_PERIOD_S = 0.25


def versions() -> dict[str, str]:
    """Software versions for the file's ``versions`` metadata record."""
    out = {"python": platform.python_version()}
    for dist in ("riskocc-vrc", "mcap", "eclipse-zenoh", "numpy", "msgpack", "zstandard"):
        try:
            out[dist] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            out[dist] = "unknown"
    return out


class Recorder:
    """Subscribes to key expressions on a bus and writes every sample to an McapLog
    (or a RotatingMcapLog), tracking every publisher's seq per topic."""

    def __init__(self, bus, log: McapLog | RotatingMcapLog, keyexprs: list[str], max_queue: int = 100_000,
                 own_health: str = ""):
        self.bus, self.log, self.keyexprs = bus, log, keyexprs
        self.own_health = own_health  # not recorded: it would count itself
        self.q: queue.Queue = queue.Queue(maxsize=max_queue)
        self.dropped = 0
        self.received = collections.Counter()
        self.seqs = SeqTracker()
        self._thread = threading.Thread(target=self._write_loop, name="mcap-writer", daemon=True)
        self._subs = []
        if isinstance(log, RotatingMcapLog):
            log.before_close = self._before_close

    def _before_close(self, log: McapLog) -> None:
        """Each file ends with the seq gaps so far and the recorder's own drop count."""
        log.add_metadata("seq_gaps", self.seqs.as_metadata())
        log.add_metadata("recorder", {"queue_dropped": str(self.dropped), "keys": " ".join(self.keyexprs),
                                      "seq_missing": str(self.seqs.missing_total())})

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
            due = self.log.flush_due_in_s()  # wake when written data is due to reach the OS, not later
            try:
                item = self.q.get(timeout=IDLE_WAKE_S if due is None else min(IDLE_WAKE_S, max(due, 0.001)))
            except queue.Empty:
                self.log.maybe_flush()  # idle: what was written still reaches the OS on time
                continue
            if item is _STOP:
                return
            key, payload, recv_ns = item
            h = message_header(payload)
            seq, sent = h.get("seq", 0), h.get("sent_ns", 0)
            if "seq" in h:
                self.seqs.observe(key, h.get("source", ""), seq)
            self.received[key] += 1
            self.log.write(key, payload, log_time_ns=recv_ns, publish_time_ns=sent or recv_ns, sequence=seq)

    def health(self, seq: int) -> Health:
        counters = {f"recorded:{k}": v for k, v in dict(self.log.counts).items()}
        counters["queue_dropped"] = self.dropped
        counters["seq_missing"] = self.seqs.missing_total()
        counters["flushed"] = self.log.flushed_messages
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
        if not isinstance(self.log, RotatingMcapLog):
            self._before_close(self.log)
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
    p.add_argument("--attach", action="append", default=[], metavar="FILE",
                   help="attach a file (e.g. the scenario TOML) to the MCAP (repeatable)")
    p.add_argument("--flush-period", type=float, default=RECORD_FLUSH_PERIOD_S, metavar="S",
                   help="hand the chunk in progress to the OS at least this often: the most a SIGKILL loses")
    p.add_argument("--split-size", type=float, default=None, metavar="MB",
                   help="start a new file (<stem>_N.mcap) when the current one reaches MB megabytes")
    p.add_argument("--split-duration", type=float, default=None, metavar="S",
                   help="start a new file (<stem>_N.mcap) every S seconds of log time")
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd", help="chunk compression")
    p.add_argument("--chunk-size", type=int, default=256 * 1024, metavar="BYTES",
                   help="uncompressed size at which a chunk is closed (a flush closes it earlier)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop by itself after S seconds")
    p.add_argument("--summary", default=None, metavar="FILE", help="write per-topic counts as JSON here on exit")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])
    args = p.parse_args(argv)

    def body() -> int:
        setup_logging(args.log_level)
        keys.check_id(args.site, "--site")
        keys.check_id(args.id, "--id")
        meta = {"versions": versions()}
        for item in args.metadata:
            meta.update(_read_metadata_arg(item))
        attachments = [_read_attachment(path) for path in args.attach]
        if args.flush_period <= 0 or args.chunk_size <= 0:
            raise ConfigError("--flush-period and --chunk-size must be > 0")
        stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        started = time.time_ns()
        log = RotatingMcapLog(args.out, metadata=meta, compression=args.compression, chunk_size=args.chunk_size,
                              flush_period_s=args.flush_period,
                              max_bytes=None if args.split_size is None else int(args.split_size * 1e6),
                              max_duration_s=args.split_duration)
        for name, data in attachments:
            log.add_attachment(name, data, "application/toml" if name.endswith(".toml") else "application/octet-stream")
        try:
            bus = ZenohBus(client_config(args.connect or [DEFAULT_CONNECT]), stop=stop)
        except Stopped:  # a signal while it waited for the router: an empty, finished recording
            log.close()
            return 0
        with bus:
            health_key = keys.health(args.site, "recorder", args.id)
            rec = Recorder(bus, log, args.key or [keys.everything()], own_health=health_key)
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
                                                 "counts": dict(log.counts), "queue_dropped": rec.dropped,
                                                 "files": log.paths, "seq_gaps": rec.seqs.stats,
                                                 "seq_missing": rec.seqs.missing_total(),
                                                 "late_writes": log.late_writes})
        return 0

    return guard(body)


def _read_metadata_arg(item: str) -> dict[str, dict[str, str]]:
    name, eq, path = item.partition("=")
    if not eq or not name:
        raise ConfigError(f"--metadata {item!r}: expected NAME=JSONFILE")
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except OSError as exc:
        raise ConfigError(f"--metadata {item!r}: cannot read {path}: {exc.strerror or exc}") from exc
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--metadata {item!r}: {path} is not JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"--metadata {item!r}: {path} must hold a JSON object")
    return {name: {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in data.items()}}


def _read_attachment(path: str) -> tuple[str, bytes]:
    try:
        with open(path, "rb") as fh:
            return os.path.basename(path), fh.read()
    except OSError as exc:
        raise ConfigError(f"--attach {path}: {exc.strerror or exc}") from exc


if __name__ == "__main__":
    sys.exit(main())
