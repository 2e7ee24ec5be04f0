"""``vrc gateway etsi``: the ETSI gateway's I/O, a zenoh session and a UDP socket around
:class:`gateway.etsi.core.EtsiGateway`.

Zenoh callbacks hand each payload of the subscribed kinds to the core and send the datagrams it
returns to every ``--peer``; a receiving thread hands each datagram that arrives on ``--listen``
to the core and publishes what it returns (each key numbered from 0, ``sent_ns`` stamped). The
main thread publishes the gateway's Health once a second (its counters: every datagram and
payload, what was split, dropped, clipped), declares its liveliness token, and on SIGTERM,
Ctrl-C or ``--duration`` writes ``--summary`` and exits 0. A router that cannot be reached
within ``--connect-timeout`` is one ``Error: ...`` line and exit 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import signal
import socket
import threading
import time
from collections import Counter

from common import keys
from common.errors import BusError, ConfigError
from common.messages import Health
from runtime.agentmain import DEFAULT_CONNECT, ArgParser, guard, setup_logging, write_summary
from runtime.bus import Stopped, ZenohBus, client_config

log = logging.getLogger("vrc.gateway")

DEFAULT_LISTEN = "127.0.0.1:4790"
HEALTH_PERIOD_S = 1.0
CONNECT_TIMEOUT_S = 10.0  # no router by then: an error, not a wait for ever
SELF_PEER = "self"  # --peer self: the address it listens on (one gateway through UDP and back)


def udp_address(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConfigError(f"{what} {text!r} is not HOST:PORT")
    return host.strip("[]"), int(port)


def parser() -> ArgParser:
    p = ArgParser(prog="vrc gateway etsi", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                  description="Bridges zenoh and UDP datagrams of ETSI ITS messages (UPER): roadside units' "
                              "ObjectLists <-> CPMs (TS 103 324 Release 2), vehicles' VehicleStates <-> CAMs "
                              "(EN 302 637-2). What comes in over UDP is published on zenoh; what --send selects "
                              "on zenoh goes to every --peer.")
    p.add_argument("--id", default="gw", help="gateway id (its Health and liveliness token)")
    p.add_argument("--scenario", default="occluded-pedestrian",
                   help="scenario whose roadside units and vehicles the station ids name")
    p.add_argument("--site", default=None, help="site id in key expressions (default: the scenario's)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"zenoh router to connect to (repeatable; default {DEFAULT_CONNECT})")
    p.add_argument("--zenoh-config", default=None, metavar="FILE", help="a zenoh json5 config file to start from")
    p.add_argument("--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
                   help="UDP address to receive CPMs and CAMs on ('off': none)")
    p.add_argument("--peer", action="append", default=[], metavar="HOST:PORT",
                   help=f"UDP address to send datagrams to (repeatable; none: nothing is sent; '{SELF_PEER}': the "
                        "--listen address, so one gateway sends its datagrams through UDP to itself)")
    p.add_argument("--send", default="objects,cpm,state", metavar="KINDS",
                   help="what goes from zenoh to the peers: objects (ObjectList -> CPM), cpm (a unit's CPMs on "
                        "--wire etsi, as they are), state (VehicleState -> CAM)")
    p.add_argument("--asn1c", action="store_true",
                   help="encode cpmContainers without its extension bit, as asn1c-based stacks do")
    p.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S, metavar="S",
                   help="give up (one Error line, exit 2) when no router answers within S seconds")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop by itself after S seconds")
    p.add_argument("--summary", default=None, metavar="FILE", help="write the gateway's counters here on exit")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])
    return p


class GatewayShell:
    """The sockets and threads around one core."""

    def __init__(self, core, bus, sock: socket.socket | None, peers: list[tuple[str, int]], gateway_id: str):
        self.core, self.bus, self.sock, self.peers, self.id = core, bus, sock, peers, gateway_id
        self.lock = threading.Lock()
        self.seq: Counter = Counter()
        self.io: Counter = Counter()
        self.sent: Counter = Counter()  # zenoh key -> messages published on it (Health too)
        self.stop = threading.Event()
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if peers else None

    def on_sample(self, key: str, payload: bytes) -> None:
        with self.lock:
            datagrams = self.core.from_bus(key, payload, time.time_ns())
        for d in datagrams:
            for peer in self.peers:
                try:
                    self.out.sendto(d, peer)
                    self.io["datagrams_sent"] += 1
                except OSError:
                    self.io["send_errors"] += 1

    def publish(self, out) -> None:
        for key, msg in out:
            with self.lock:
                seq = self.seq[key]
                self.seq[key] += 1
            msg = dataclasses.replace(msg, seq=seq, sent_ns=time.time_ns())
            self.bus.publish(key, msg.encode())
            with self.lock:
                self.io["published"] += 1
                self.sent[key] += 1

    def receive_loop(self) -> None:
        """Until ``stop``, and then until the socket has been quiet for its timeout: the datagrams
        already sent to it (the last CPMs a gateway sent itself) are still published."""
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                if self.stop.is_set():
                    return
                continue
            except OSError:
                if self.stop.is_set():
                    return
                self.io["receive_errors"] += 1
                continue
            self.io["datagrams_received"] += 1
            with self.lock:
                out = self.core.from_udp(data, time.time_ns())
            try:
                self.publish(out)
            except Exception:  # a closed session at shutdown, a bus hiccup: counted
                self.io["publish_errors"] += 1

    def counters(self) -> dict[str, int]:
        with self.lock:
            return {**dict(self.core.stats), **dict(self.io)}

    def health(self) -> Health:
        return Health(role="gateway", counters=self.counters(), source=self.id, stamp_ns=time.time_ns())

    def publish_health(self, key: str) -> None:
        self.bus.publish(key, self.health().encode())
        with self.lock:
            self.sent[key] += 1

    def totals(self) -> dict:
        """What the launch report counts for every agent: messages sent on zenoh (per key),
        inputs taken (bus payloads and datagrams, by kind) and rejected (by reason)."""
        c = self.counters()
        received = {k: v for k, v in c.items() if k.startswith(("bus:", "bus_skipped:", "udp:"))}
        rejected = {k: v for k, v in c.items() if k.startswith(("bus_rejected:", "udp_rejected:"))}
        with self.lock:
            sent = dict(self.sent)
        return {"sent": sent, "received": received, "rejected": rejected, "sent_total": sum(sent.values()),
                "received_total": sum(received.values()), "rejected_total": sum(rejected.values()),
                "split": {k: c.get(k, 0) for k in ("segmented", "segments")},
                "dropped": {k: v for k, v in c.items() if k.startswith("dropped:")},
                "clipped": {k: v for k, v in c.items() if k.startswith("clipped:")}}


def run(args: argparse.Namespace) -> int:
    from common.scenario import load_scenario
    from gateway.etsi import asn1spec
    from gateway.etsi.core import EtsiGateway

    setup_logging(args.log_level)
    keys.check_id(args.id, "--id")
    sc = load_scenario(args.scenario)
    site = keys.check_id(args.site, "--site") if args.site else sc.site_id
    send = tuple(k for k in args.send.split(",") if k) if args.peer else ()
    try:
        core = EtsiGateway.for_scenario(sc, send=send, variant="cpm-asn1c" if args.asn1c else "cpm")
    except ValueError as exc:
        raise ConfigError(f"--send: {exc}") from None
    core.site = site
    if not args.connect_timeout > 0:
        raise ConfigError(f"--connect-timeout {args.connect_timeout} must be > 0")
    if SELF_PEER in args.peer and args.listen == "off":
        raise ConfigError(f"--peer {SELF_PEER} needs a --listen address")
    peers = [udp_address(p, "--peer") for p in args.peer if p != SELF_PEER]
    sock = None
    if args.listen != "off":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(udp_address(args.listen, "--listen"))
        except OSError as exc:
            raise ConfigError(f"--listen {args.listen}: {exc.strerror}") from None
        sock.settimeout(0.2)
        if SELF_PEER in args.peer:
            peers.append(sock.getsockname()[:2])
    asn1spec.spec(core.variant)  # compiled (or loaded) before the first datagram, not on it
    asn1spec.spec("cam")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    connect = args.connect or ([] if args.zenoh_config else [DEFAULT_CONNECT])
    conf = client_config(connect, config_file=args.zenoh_config)
    conf.insert_json5("connect/timeout_ms", str(int(args.connect_timeout * 1000)))
    started = time.time_ns()
    try:
        bus = ZenohBus(conf, stop=stop)
    except Stopped:  # a signal while it waited for the router: nothing ran
        return 0
    except BusError:
        raise BusError(f"no zenoh router reachable at {', '.join(connect) or 'the --zenoh-config endpoints'} "
                       f"within {args.connect_timeout:g} s") from None
    with bus:
        shell = GatewayShell(core, bus, sock, peers, args.id)
        shell.stop = stop
        handles = [bus.subscribe(expr, shell.on_sample) for expr in core.subscriptions()]
        rx = None
        if sock is not None:
            rx = threading.Thread(target=shell.receive_loop, name="udp-rx", daemon=True)
            rx.start()
        token = bus.declare_alive(keys.alive(site, "gateway", args.id))
        until = None if args.duration is None else time.monotonic() + args.duration
        next_health = time.monotonic()
        try:
            while not stop.is_set() and (until is None or time.monotonic() < until):
                with shell.lock:
                    expired = core.expire(time.time_ns())
                shell.publish(expired)
                if time.monotonic() >= next_health:
                    shell.publish_health(keys.health(site, "gateway", args.id))
                    next_health += HEALTH_PERIOD_S
                stop.wait(0.1)
        finally:
            for h in handles:  # nothing new from zenoh; what is on its way over UDP still comes through
                h.close()
            stop.set()
            if rx is not None:
                rx.join(2)
                sock.close()
            token.close()
            if args.summary:
                write_summary(args.summary, {"role": "gateway", "id": args.id, "site": site, "pid": os.getpid(),
                                             "started_ns": started, "stopped_ns": time.time_ns(),
                                             "listen": args.listen, "peers": args.peer, "send": list(send),
                                             "asn1": asn1spec.timings, "counters": shell.counters(),
                                             **shell.totals()})
    return 0


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    return guard(lambda: run(args))
