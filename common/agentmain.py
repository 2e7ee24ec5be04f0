"""What every agent's command line shares: flags, logging, signals, the bus, the
runner and the summary file.

``main(argv) -> int`` functions of the agents call :func:`agent_parser` for the
common flags and :func:`run_agent` to run a core until Ctrl-C/SIGTERM (or
``--duration``), then write ``--summary`` and exit 0. Errors are one line.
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

from common.bus import DEFAULT_PORT, ZenohBus, client_config
from common.clock import WallClock
from common.errors import VrcError
from common.link import LinkSpec, LinkTable, resolve_links
from common.runner import AgentRunner
from common.scenario import Scenario, load_scenario

log = logging.getLogger("vrc")

DEFAULT_CONNECT = f"tcp/127.0.0.1:{DEFAULT_PORT}"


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
                   help="a zenoh json5 config file to start from (its connect endpoints stand unless --connect is given)")
    p.add_argument("--t0-ns", type=int, default=None,
                   help="scenario start time t=0 in UTC ns, the same for every process (default: now + 1 s)")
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
    if args.t0_ns is None:
        args.t0_ns = time.time_ns() + 1_000_000_000
    return sc


def setup_logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level.upper()), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def run_agent(args: argparse.Namespace, make_core: Callable[[Scenario], object], *,
              queryables: Callable[[object], dict] | None = None) -> int:
    """Build the core, connect, run until a signal or ``--duration``; write the summary."""
    setup_logging(args.log_level)
    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    sc = load_for_agent(args)
    core = make_core(sc)
    links = LinkTable(core.role, parse_links(args, sc), seed=args.seed, t0_ns=args.t0_ns)
    connect = args.connect or ([] if args.zenoh_config else [DEFAULT_CONNECT])
    conf = client_config(connect, config_file=args.zenoh_config)
    until = None if args.duration is None else args.t0_ns + int(args.duration * 1e9)
    started = time.time_ns()
    io_log = None
    if getattr(args, "log_io", None):
        from common.iolog import IoLog

        io_log = IoLog(args.log_io, role=core.role, agent_id=core.agent_id, site=core.site, t0_ns=args.t0_ns,
                       seed=args.seed, args=vars(args), scenario_path=sc.source)
    with ZenohBus(conf) as bus:
        runner = AgentRunner(core, bus, WallClock(), links, queryables=queryables(core) if queryables else None,
                             io_log=io_log)
        try:
            runner.run_live(stop, until_ns=until)
        finally:
            if io_log is not None:
                io_log.close()
            if args.summary:
                write_summary(args.summary, {
                    "role": core.role, "id": core.agent_id, "site": core.site, "pid": os.getpid(),
                    "started_ns": started, "stopped_ns": time.time_ns(), "t0_ns": args.t0_ns,
                    **runner.counts(), "core": core.summary(),
                })
    return 0


def write_summary(path: str, data: dict) -> None:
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
