"""What every agent's command line shares: flags, logging, signals, the bus, the
runner and the summary file.

``main(argv) -> int`` functions of the agents call :func:`agent_parser` for the
common flags and :func:`run_agent` to run a core until Ctrl-C/SIGTERM (or
``--duration``), then write ``--summary`` and exit 0. Errors are one line.

The start barrier (``--await-t0``, how ``vrc launch`` starts its agents): the agent
imports, loads its scenario and builds its core once (so a bad id fails now and what
is slow to build is warm), connects, declares its liveliness token, which then means
"ready and waiting", and asks the launcher for t0 on ``vrc/<site>/run`` until it
answers (:func:`await_t0`). Only then does it build its core on that t0 and run. An
agent that comes up after t0 (a restart) gets the same t0 and joins at the scenario
time it finds. With ``--t0-ns`` (agents started by hand on several hosts) nothing waits.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from common import keys
from common.clock import WallClock
from common.errors import DecodeError, VrcError
from common.link import LinkSpec, LinkTable, resolve_links
from common.scenario import Scenario, load_scenario
from runtime.bus import DEFAULT_PORT, Bus, Stopped, ZenohBus, client_config
from runtime.runner import AgentRunner

log = logging.getLogger("vrc")

DEFAULT_CONNECT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
T0_POLL_S = 0.1  # how often an agent at the start barrier asks for t0 (the launcher's margin covers it)
T0_QUERY_TIMEOUT_S = 1.0
# zenoh's thread pools for an agent's session (unless $ZENOH_RUNTIME says otherwise): one receive
# worker instead of two. An agent's link to its router is read by one task; with two workers the
# same traffic cost a roadside unit about a third more receive-thread CPU (the idle one is woken too)
AGENT_ZENOH_RUNTIME = "(rx: (worker_threads: 1))"


class ArgParser(argparse.ArgumentParser):
    """argparse that exits 2 with one 'Error: ...' line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"Error: {self.prog}: {message}\n")


def agent_parser(prog: str, description: str, id_help: str, default_id: str | None = None) -> ArgParser:
    p = ArgParser(prog=prog, description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--id", default=default_id, required=default_id is None, help=id_help)
    p.add_argument("--scenario", default="occluded-pedestrian",
                   help="scenario/site file (TOML) or the name of a built-in scenario")
    p.add_argument("--site", default=None, help="site id used in key expressions (default: the scenario's site id)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"zenoh router to connect to, e.g. tcp/HOST:PORT (repeatable; default {DEFAULT_CONNECT})")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="a zenoh json5 config file to start from "
                        "(its connect endpoints stand unless --connect is given)")
    start = p.add_mutually_exclusive_group()
    start.add_argument("--t0-ns", type=int, default=None,
                       help="scenario start time t=0 in UTC ns, the same for every process; for agents started "
                            "by hand (default: now + 1 s, unless --await-t0)")
    start.add_argument("--await-t0", action="store_true",
                       help="the start barrier: come up, declare liveliness ('ready') and wait until the launcher "
                            "hands out t0 on vrc/<site>/run (vrc launch starts its agents so)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop by itself after scenario time S (default: run until Ctrl-C or SIGTERM)")
    p.add_argument("--latency", default=None, metavar="DELAY",
                   help="receive-side vehicle-cloud latency: fixed '100ms' or uniform range '50-500ms'")
    p.add_argument("--drop", type=float, default=0.0, metavar="P", help="receive-side vehicle-cloud drop probability")
    p.add_argument("--link", action="append", default=[], metavar="'SND->RCV: SPEC'",
                   help="a receive-side link, replacing the scenario's, e.g. 'veh->cloud: delay=uniform(50ms,500ms) "
                        "loss=ge(0.05,0.5)' (delay fixed/uniform/normal/gamma, corr, loss P or ge(p,r[,bad[,good]]), "
                        "outage, dup, fifo)")
    p.add_argument("--outage", action="append", default=[], metavar="'SND->RCV: T1-T2'",
                   help="scenario-time windows in which a link carries nothing, e.g. 'cloud->veh: 8s-11s'")
    p.add_argument("--seed", type=int, default=None, help="seed of noise and link impairment (default: the scenario's)")
    p.add_argument("--summary", default=None, metavar="FILE", help="write this agent's summary JSON here on exit")
    p.add_argument("--log-io", default=None, metavar="FILE",
                   help="log to this MCAP file what the agent received after impairment (with receive times) "
                        "and what it sent, for an exact replay into its core (vrc replay --verify)")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"], help="log level")
    return p


def parse_links(args: argparse.Namespace, sc: Scenario | None = None) -> dict[str, LinkSpec]:
    return resolve_links(sc.links if sc else None, args.latency, args.drop, args.link, args.outage)


def load_for_agent(args: argparse.Namespace) -> Scenario:
    sc = load_scenario(args.scenario)
    if args.site:
        from common.keys import check_id

        sc.site_params = dataclasses.replace(sc.site_params, site_id=check_id(args.site, "--site"))
        sc._site = None
    if args.seed is None:
        args.seed = sc.seed
    if args.t0_ns is None and not getattr(args, "await_t0", False):
        args.t0_ns = time.time_ns() + 1_000_000_000
    return sc


def encode_t0(t0_ns: int) -> bytes:
    """The launcher's answer on ``vrc/<site>/run``."""
    return json.dumps({"t0_ns": int(t0_ns)}).encode()


def decode_t0(payload: bytes) -> int:
    """t0 [UTC ns] from an answer on ``vrc/<site>/run``; DecodeError if it is not one."""
    try:
        data = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise DecodeError(f"run answer is not JSON: {exc}", reason="malformed") from exc
    t0 = data.get("t0_ns") if isinstance(data, dict) else None
    if not isinstance(t0, int) or isinstance(t0, bool) or t0 <= 0:
        raise DecodeError(f"run answer has no positive integer t0_ns: {payload[:80]!r}", field="t0_ns",
                          reason="field")
    return t0


def await_t0(bus: Bus, site: str, stop: threading.Event, counts: dict | None = None, *,
             poll_s: float = T0_POLL_S, timeout_s: float = T0_QUERY_TIMEOUT_S) -> int | None:
    """Ask ``vrc/<site>/run`` for t0 until an answer comes (its t0) or ``stop`` is set (None).
    ``counts`` gets ``queries`` and ``rejected`` (answers that were no t0: logged, never fatal)."""
    counts = {} if counts is None else counts
    counts.setdefault("queries", 0)
    counts.setdefault("rejected", 0)
    key = keys.run(site)
    while not stop.is_set():
        counts["queries"] += 1
        try:
            replies = bus.query(key, timeout_s=timeout_s)
        except Exception as exc:  # e.g. the router is restarting: ask again
            log.info("asking %s for t0 failed: %s", key, exc)
            replies = []
        for _key, payload in replies:
            try:
                return decode_t0(payload)
            except DecodeError as exc:
                counts["rejected"] += 1
                log.warning("ignored an answer on %s: %s", key, exc)
        stop.wait(poll_s)
    return None


def setup_logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level.upper()), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def run_agent(args: argparse.Namespace, make_core: Callable[[Scenario], object], *,
              queryables: Callable[[object], dict] | None = None) -> int:
    """Build the core, connect, run until a signal or ``--duration``; write the summary.
    With ``--await-t0``: declare liveliness first and wait for t0 (the module's docstring)."""
    setup_logging(args.log_level)
    stop = threading.Event()
    wake: list[Callable[[], None]] = []  # the running loop's wake-up: a signal ends its wait at once

    def on_signal(signum, _frame):
        stop.set()
        for w in wake:
            w()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    awaiting = bool(getattr(args, "await_t0", False))
    sc = load_for_agent(args)
    if awaiting:  # built once on a provisional t0 before ready: errors now, caches and imports warm
        args.t0_ns = time.time_ns()
    core = make_core(sc)
    link_specs = parse_links(args, sc)
    connect = args.connect or ([] if args.zenoh_config else [DEFAULT_CONNECT])
    conf = client_config(connect, config_file=args.zenoh_config)
    os.environ.setdefault("ZENOH_RUNTIME", AGENT_ZENOH_RUNTIME)  # read when the first session opens
    started = time.time_ns()
    start: dict = {"t0_source": "launcher" if awaiting else "--t0-ns"}
    try:
        bus = ZenohBus(conf, stop=stop)
    except Stopped:  # stopped before any router was reached: nothing ran, the summary says so
        log.info("stopped while waiting for a router at %s", ", ".join(connect) or "the --zenoh-config endpoints")
        if args.summary:
            write_summary(args.summary, _nothing_ran(core, start))
        return 0
    with bus:
        token = None
        if awaiting:
            token = bus.declare_alive(keys.alive(core.site, core.role, core.agent_id))
            start.update(ready_ns=time.time_ns(), cpu_ready_s=round(time.process_time(), 3))
            counts: dict = {}
            t0 = await_t0(bus, core.site, stop, counts)
            start.update(t0_received_ns=None if t0 is None else time.time_ns(), t0_queries=counts["queries"],
                         t0_rejected=counts["rejected"])
            if t0 is None:  # stopped at the barrier: nothing ran, the summary says so
                token.close()
                if args.summary:
                    write_summary(args.summary, _nothing_ran(core, start))
                return 0
            args.t0_ns = t0
            core = make_core(sc)
            started = time.time_ns()
        try:
            links = LinkTable(core.role, link_specs, seed=args.seed, t0_ns=args.t0_ns,
                              crossed=getattr(core, "crossed", None))
            until = None if args.duration is None else args.t0_ns + int(args.duration * 1e9)
            io_log = None
            if getattr(args, "log_io", None):
                from runtime.iolog import IoLog

                io_log = IoLog(args.log_io, role=core.role, agent_id=core.agent_id, site=core.site,
                               t0_ns=args.t0_ns, seed=args.seed, args=vars(args), scenario_path=sc.source)
            runner = AgentRunner(core, bus, WallClock(), links, queryables=queryables(core) if queryables else None,
                                 io_log=io_log, declare_alive=token is None)
            wake.append(runner.inbox.wake)
            if not awaiting:
                start.update(ready_ns=time.time_ns(), cpu_ready_s=round(time.process_time(), 3))
            try:
                runner.run_live(stop, until_ns=until)
                # "end": it ran to the run's end (a stop signal after it changes nothing); "signal": stopped before
                start["stopped_by"] = "end" if until is not None and time.time_ns() >= until else "signal"
            finally:
                if io_log is not None:
                    io_log.close()
                if args.summary:
                    write_summary(args.summary, {
                        "role": core.role, "id": core.agent_id, "site": core.site, "pid": os.getpid(),
                        "started_ns": started, "stopped_ns": time.time_ns(), "t0_ns": args.t0_ns, **start,
                        **runner.counts(), "core": core.summary(),
                    })
        finally:
            if token is not None:
                token.close()
    done_with_signals()
    return 0


def done_with_signals() -> None:
    """Everything is written and the session closed: a stop signal now (the launcher's at the
    run's end, when this agent stopped by itself a moment before) has nothing left to stop.
    Ignored, not left to the interpreter: while it shuts down it puts the default handlers back,
    and a SIGTERM then would end the process with -15 instead of its own exit code 0."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


def _nothing_ran(core, start: dict) -> dict:
    """The summary of an agent stopped before its scenario started (at the barrier, or
    still waiting for a router)."""
    return {"role": core.role, "id": core.agent_id, "site": core.site, "pid": os.getpid(),
            "started_ns": None, "stopped_ns": time.time_ns(), "t0_ns": None, **start,
            "sent": {}, "received": {}, "rejected": {}, "sent_total": 0, "received_total": 0,
            "rejected_total": 0, "core": None}


def write_summary(path: str, data: dict) -> None:
    """``data`` as JSON, atomically; with ``cpu_s``, the CPU seconds (user + system, every thread)
    the process has used so far, unless ``data`` has its own."""
    data = {"cpu_s": round(time.process_time(), 3), **data}
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=str))
    os.replace(tmp, p)


def guard(fn: Callable[[], int]) -> int:
    """Run a main body: a VrcError becomes one 'Error: ...' line and exit code 2."""
    try:
        return fn()
    except VrcError as exc:
        print(f"Error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
