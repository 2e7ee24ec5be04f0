"""``vrc foxglove``: serve a live site to Foxglove over WebSocket (``foxglove-sdk``).

It subscribes to the site's detections, vehicle states, paths, risk map and every
agent's Health, asks the cloud for the SiteMap (again every second until it answers),
turns each message it accepts into Foxglove's well-known types with
:class:`vrc.interop.scene.Scene` (the conversion ``vrc export --foxglove`` uses: the
same topics, schemas and frame) and logs them on JSON channels whose schemas are
Foxglove's own JSON Schemas. Open ``ws://HOST:PORT`` in Foxglove ("Open connection",
Foxglove WebSocket): the 3D panel shows ``/site``, ``/risk/grid`` (the risk map as a
Grid; the export's per-anchor cubes on ``/risk`` are left out live), ``/objects``,
``/icvs`` and ``/paths`` in the frame ``site``; the Map panel the
LocationFix topics; a Raw Messages or Plot panel ``/icv/<id>/mode`` and
``/agents/<role>/<id>`` (counters, and the receive links' statistics under ``links``).

The site is logged again every ``--site-every`` seconds, so a client that connects late
gets it. A payload that does not decode as its key's message is counted and dropped,
never stops the server. Like the recorder it declares a liveliness token
(``vrc/<site>/alive/foxglove/<id>``) and publishes its Health (``received``,
``rejected``, ``published``) once a second; ``vrc launch --foxglove [PORT]`` starts it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from collections import Counter

from common import keys
from common.errors import ConfigError, DecodeError
from common.messages import Health, SiteMap, decode
from runtime.agentmain import DEFAULT_CONNECT, ArgParser, guard, setup_logging, write_summary
from runtime.bus import ZenohBus, client_config
from vrc import roster
from vrc.interop.scene import Out, Scene, schemas, topics_of

ROLE = "foxglove"
DEFAULT_PORT = 8765


class Bridge:
    """Samples in, :class:`Out` items to ``sink(out, t_ns)``; thread-safe (zenoh calls back
    from its own threads)."""

    def __init__(self, sink, clock=time.time_ns):
        self.sink, self.clock = sink, clock
        self.scene = Scene(risk_cubes=False)  # the risk map goes out as its Grid
        self.lock = threading.Lock()
        self.received: Counter = Counter()
        self.rejected: Counter = Counter()
        self.published: Counter = Counter()
        self.site_outs: list[Out] = []

    def on_sample(self, key: str, payload: bytes) -> None:
        cls = keys.schema_for_key(key)
        if cls is None:
            return
        try:
            msg = decode(payload, expect=cls)
        except DecodeError:
            with self.lock:
                self.rejected[key] += 1
            return
        now = self.clock()
        with self.lock:
            self.received[key] += 1
            try:
                outs = self.scene.convert(key, msg, now)
            except Exception:  # a message we accept but cannot draw is counted, never fatal
                self.rejected[key] += 1
                return
            if isinstance(msg, SiteMap):
                self.site_outs = outs
            for out in outs:
                self.sink(out, now)
                self.published[out.topic] += 1

    def repeat_site(self) -> None:
        now = self.clock()
        with self.lock:
            for out in self.site_outs:
                self.sink(out, now)
                self.published[out.topic] += 1

    def counters(self) -> dict[str, int]:
        with self.lock:
            return {"received": sum(self.received.values()), "rejected": sum(self.rejected.values()),
                    "published": sum(self.published.values())}


class FoxgloveSink:
    """A foxglove-sdk WebSocket server with one JSON channel per topic, made on first use."""

    def __init__(self, host: str, port: int, name: str):
        import foxglove

        self._fg = foxglove
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        except Exception as exc:
            raise ConfigError(f"cannot serve Foxglove on {host}:{port}: {str(exc).splitlines()[0]}") from exc
        self.channels: dict[str, object] = {}

    @property
    def port(self) -> int:
        return self.server.port

    def declare(self, topic: str, schema: str):
        """The channel of a topic (advertised to every client from now on)."""
        ch = self.channels.get(topic)
        if ch is None:
            doc = self._fg.Schema(name=schema, encoding="jsonschema", data=json.dumps(schemas()[schema]).encode())
            ch = self.channels[topic] = self._fg.Channel(topic, schema=doc, message_encoding="json",
                                                         context=self.context)
        return ch

    def __call__(self, out: Out, t_ns: int) -> None:
        self.declare(out.topic, out.schema).log(json.dumps(out.msg, separators=(",", ":")).encode(), log_time=t_ns)

    def stop(self) -> None:
        self.server.stop()


def _expected_topics(scenario: str) -> dict[str, str]:
    from common.scenario import load_scenario

    sc = load_scenario(scenario)
    agents = [(role.name, i) for role in roster.ROLES.values() if role.reports for i in role.ids(sc)]
    out = topics_of([r.id for r in sc.rsus], [v.id for v in sc.icvs], agents)
    out.pop("/risk")  # live, the risk map is its Grid
    return out


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc foxglove", description="Serve a live site to Foxglove over WebSocket: the risk map "
                  "(SceneUpdate and Grid), detections, ICVs and paths (SceneUpdate), LocationFix for the site, "
                  "vehicles and roadside units, the vehicles' modes and every agent's Health with its links' "
                  "statistics as JSON; until Ctrl-C or SIGTERM.",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--site", required=True, help="the site id whose keys it serves")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"zenoh router to connect to (repeatable; default {DEFAULT_CONNECT})")
    p.add_argument("--id", default="foxglove", help="its id (liveliness token, Health)")
    p.add_argument("--scenario", default=None, metavar="FILE",
                   help="the run's scenario: every topic of its roadside units, vehicles and agents is advertised "
                        "from the start (without it, a topic when its first message arrives)")
    p.add_argument("--host", default="127.0.0.1", help="address the WebSocket server binds to")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="WebSocket port (0: a free one)")
    p.add_argument("--site-every", type=float, default=2.0, metavar="S",
                   help="log the site again this often, for clients that connect late")
    p.add_argument("--ready-file", default=None, metavar="FILE", help="write the served port here once it serves")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop by itself after S seconds")
    p.add_argument("--summary", default=None, metavar="FILE", help="write its counts as JSON here on exit")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])
    args = p.parse_args(argv)

    def body() -> int:
        setup_logging(args.log_level)
        keys.check_id(args.site, "--site")
        keys.check_id(args.id, "--id")
        if not 0 <= args.port <= 65535:
            raise ConfigError(f"--port {args.port} is not a TCP port")
        if not args.site_every > 0:
            raise ConfigError(f"--site-every {args.site_every} must be > 0")
        stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        started, cpu0 = time.time_ns(), time.process_time()
        expected = _expected_topics(args.scenario) if args.scenario else {}
        sink = FoxgloveSink(args.host, args.port, f"riskocc-vrc {args.site}")
        for topic, schema in expected.items():  # advertised before any client connects, and so before it subscribes
            sink.declare(topic, schema)
        bridge = Bridge(sink)
        health_key = keys.health(args.site, ROLE, args.id)
        sent = 0
        try:
            with ZenohBus(client_config(args.connect or [DEFAULT_CONNECT])) as bus:
                exprs = keys.exprs(roster.get(ROLE).subscribes, args.site, args.id, ROLE)
                subs = [bus.subscribe(ke, bridge.on_sample) for ke in exprs]
                token = bus.declare_alive(keys.alive(args.site, ROLE, args.id))
                if args.ready_file:  # whole or not at all: a reader never sees half of it
                    with open(args.ready_file + ".tmp", "w", encoding="utf-8") as fh:
                        fh.write(f"{sink.port}\n")
                    os.replace(args.ready_file + ".tmp", args.ready_file)
                map_key = keys.site_map(args.site)
                deadline = None if args.duration is None else time.monotonic() + args.duration
                next_site = time.monotonic() + args.site_every
                seq = 0
                try:
                    while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
                        if not bridge.site_outs:
                            try:
                                replies = bus.query(map_key, timeout_s=1.0)
                            except Exception:
                                replies = []
                            if replies:
                                bridge.on_sample(map_key, replies[0][1])
                        elif time.monotonic() >= next_site:
                            bridge.repeat_site()
                            next_site = time.monotonic() + args.site_every
                        bus.publish(health_key, Health(role=ROLE, counters=bridge.counters(), source=args.id,
                                                       seq=seq, stamp_ns=time.time_ns(),
                                                       sent_ns=time.time_ns()).encode())
                        seq += 1
                        sent += 1
                        stop.wait(1.0 if bridge.site_outs else 0.2)
                finally:
                    token.close()
                    for s in subs:
                        s.close()
        finally:
            sink.stop()
            if args.summary:
                c = bridge.counters()
                write_summary(args.summary, {
                    "role": ROLE, "id": args.id, "port": sink.port, "started_ns": started,
                    "stopped_ns": time.time_ns(), "cpu_s": round(time.process_time() - cpu0, 3),
                    "received": dict(bridge.received), "rejected": dict(bridge.rejected),
                    "published": dict(bridge.published), "sent": {health_key: sent} if sent else {},
                    "sent_total": sent, "received_total": c["received"],
                    "rejected_total": c["rejected"]})
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
