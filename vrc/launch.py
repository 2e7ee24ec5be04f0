"""``vrc launch``: the whole system of a scenario as separate OS processes.

Order: the router, then the recorder (waits for its liveliness token), then every
roadside unit, the cloud agent, every vehicle and the referee (``vrc referee``: it
scores every vehicle's collisions and gaps against the truth; its verdict is merged
into ``summary["vehicles"]``). The start barrier: the agents start
without a t0 (``--await-t0``); each imports, builds what it needs, declares its
liveliness token ("ready") and asks for t0 on ``vrc/<site>/run``. Once every token
is seen (not a sleep), the launcher picks ``t0 = now + --lead`` and answers it there,
for the whole run (an agent restarted by a fault gets the same t0 and joins at the
scenario time it finds). However slow the start-up, no agent starts its scenario
late; the report and ``summary.json`` say how long each agent took from process
start to ready and when t0 was handed out. It supervises the children
(a child that dies unexpectedly is reported and fails the run), applies ``--fault``
events, stops everything cleanly at the scenario's end or on Ctrl-C/SIGTERM
(agents first, then it waits until the recorder holds what they sent), collects the
summaries into ``summary.json`` and prints a short report.

``--wire etsi``: the roadside units send only CPMs (``vrc roadside --wire etsi``) and the
site's gateway (``vrc gateway etsi``, id ``etsi``) starts with the agents, behind the same
barrier: it sends every CPM over UDP to its own port and publishes what it reads back as
the unit's ObjectList, so the cloud sees the units only through real datagrams. Its row in
the report and its summary count what it had to split, drop and clip.

Every process is a fork of the fork server (``runtime.forkserver``), which imported what they all
import once, instead of a fresh interpreter (with ``--hosts netns`` the fork enters its site's
namespace itself, as ``ip netns exec`` would put it there); every one with ``--no-fork-server``
(``VRC_NO_FORK_SERVER=1``) or when the server cannot start is started as ``python -m vrc.cli ...``
as before (in its namespace's ``ip netns exec``). Either way it is a ``Child`` with the same interface.

Faults (``ACTION:TARGET@T``, T in scenario seconds; TARGET ``router`` (on a corridor: every
router, the backbone's and each site's), a role of the roster (``vrc.roster``) such as
``cloud``, ``rsu``, ``veh`` or ``referee``, or an agent id such as ``rsu-2``; on a corridor
also a site's router ``router-x2``, or a target of one site, ``ACTION:TARGET@SITE@T``:
``kill:router@x2@8s`` its router, ``kill:cloud@x2@8s`` its cloud, ``stop:rsu@x2@4s`` its units):

==========  ==========================================================
``kill``    SIGKILL (a crash: no summary, no goodbye)
``term``    SIGTERM (a clean stop)
``stop``    SIGSTOP (frozen: sockets stay open, nothing is sent)
``cont``    SIGCONT (thawed)
``start``   start it again (after kill/term), same flags, a new instance
``restart`` SIGKILL, then start again at once
==========  ==========================================================

Exit status: 0 when every agent ran and stopped as planned, 1 when one failed,
2 for a usage or configuration error, 130 when interrupted (everything is still
stopped in order and the summary and MCAP are complete).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from cloud_agent.core import CloudConfig
from common import keys
from common.errors import ConfigError, VrcError
from common.link import SITE, parse_duration_ns, resolve_links
from common.messages import Health, decode
from common.scenario import load_scenario
from runtime.agentmain import ArgParser, encode_t0, guard
from runtime.bus import CONFIG_ENV, ZenohBus, client_config
from runtime.forkserver import OFF_ENV, ForkServer, turned_off
from runtime.lifeline import child_env
from runtime.net import free_port
from runtime.recording import topic_counts
from vehicle_agent.core import VehicleConfig
from vrc import roster
from vrc.netns import parse_ms

DEFAULT_LEAD_S = 3.0  # from "every agent is ready" to t0: they get t0, build, subscribe and settle (cooperative)
STARTUP_TIMEOUT_S = 120.0  # an agent not ready by then never will be (it is reported as not connected)
STOP_TIMEOUT_S = 15.0
FAULT_ACTIONS = ("kill", "term", "stop", "cont", "start", "restart")
REACTION_WINDOW_S = 10.0
RECORDED_WAIT_S = 5.0  # at the end, the longest the launcher waits for the recorder to hold what the agents sent
STALLED_REPORTS = 3  # the recorder's Health (every 0.5 s) this many intervals in a row without one missing message
FOXGLOVE_PORT = 8765  # Foxglove's usual WebSocket port
SITE_ROLES = ("rsu", "cloud")  # a corridor's agents that belong to a site (on its router); the rest to the backbone
WIRES = ("msgpack", "etsi")  # what the roadside units send: ObjectLists, or CPMs through the ETSI gateway
NO_FORK_ENV = OFF_ENV  # set to 1: as --no-fork-server


@dataclass
class Child:
    """One supervised process. Each (re)start is a new instance with its own summary file."""

    name: str  # e.g. "rsu/rsu-1" (roster.unit)
    role: str
    agent_id: str
    argv: list[str]
    log_path: Path
    summary_dir: Path | None
    proc: subprocess.Popen | None = None
    expected_exit: bool = False
    exit_code: int | None = None
    instance: int = 0
    events: list[str] = field(default_factory=list)
    exit_codes: list[int] = field(default_factory=list)
    env_extra: dict = field(default_factory=dict)  # e.g. the secure profile's credentials
    site: str | None = None  # a corridor's site the process belongs to (its router, units, cloud)
    started_ns: list[int] = field(default_factory=list)  # per instance: when the process was started
    ready_ns: list[int | None] = field(default_factory=list)  # per instance: when its token was first seen
    forks: ForkServer | None = None  # started as a fork of this server where it can be (runtime.forkserver)
    forked: list[bool] = field(default_factory=list)  # per instance: a fork (True) or a fresh interpreter
    pids: list[int] = field(default_factory=list)  # per instance
    wrap: list[str] = field(default_factory=list)  # a fresh interpreter runs in it (a namespace's prefix)
    netns: str | None = None  # a fork enters this network namespace instead (the same host as the prefix's)

    def summary_path(self, instance: int) -> Path | None:
        if self.summary_dir is None:
            return None
        suffix = "" if instance <= 1 else f".{instance}"
        return self.summary_dir / f"{roster.file_stem(self.role, self.agent_id)}{suffix}.json"

    def summary_paths(self) -> list[Path]:
        return [p for i in range(1, self.instance + 1) if (p := self.summary_path(i)) is not None]

    def start(self, env: dict) -> None:
        self.instance += 1
        argv = list(self.argv)
        summ = self.summary_path(self.instance)
        if summ is not None:
            argv += ["--summary", str(summ)]
        self.started_ns.append(time.time_ns())
        self.ready_ns.append(None)
        env = child_env({**env, **self.env_extra})
        self.log_fh = None
        self.proc = None
        if self.forks is not None and argv[:2] == [sys.executable, "-m"] and len(argv) > 2:
            self.proc = self.forks.spawn(argv[2], argv[3:], env, self.log_path, netns=self.netns)
        self.forked.append(self.proc is not None)
        if self.proc is None:  # not served, or no fork server: a fresh interpreter (in its namespace's prefix)
            self.log_fh = open(self.log_path, "ab")
            self.proc = subprocess.Popen([*self.wrap, *argv], stdout=self.log_fh, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, env=env, start_new_session=True)
        self.pids.append(self.proc.pid)
        self.expected_exit = False
        self.exit_code = None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def startup_s(self) -> list[float | None]:
        """Per instance: seconds from process start to its liveliness token (None: never ready)."""
        pairs = zip(self.started_ns, self.ready_ns, strict=False)
        return [None if r is None else round((r - s) / 1e9, 3) for s, r in pairs]

    def signal(self, sig: int) -> None:
        if self.alive():
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def reap(self, timeout: float) -> int | None:
        """Wait for the current instance to end (SIGKILL after ``timeout``)."""
        if self.proc is None:
            return None
        try:
            self.exit_code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.exit_code = self.proc.wait(5)
            self.events.append(f"did not stop within {timeout:.0f}s: killed")
        self.exit_codes.append(self.exit_code)
        if self.log_fh is not None:
            self.log_fh.close()
        self.proc = None
        return self.exit_code


@dataclass(frozen=True)
class Fault:
    action: str
    target: str  # router, a role or an agent id, e.g. cloud, rsu-2, icv-1
    at_s: float
    text: str
    site: str | None = None  # ACTION:TARGET@SITE@T: the target within that site of a corridor


def parse_fault(text: str) -> Fault:
    m = re.match(r"^([a-z]+):([A-Za-z0-9_.-]+)(?:@([A-Za-z0-9_.-]+))?@([^@]+)$", text.strip())
    if not m or m.group(1) not in FAULT_ACTIONS:
        raise ConfigError(f"--fault {text!r}: expected ACTION:TARGET@TIME or ACTION:TARGET@SITE@TIME, e.g. "
                          f"kill:cloud@6s or kill:router@x2@8s (actions: {', '.join(FAULT_ACTIONS)})")
    at = parse_duration_ns(m.group(4), default_unit="s", what=f"--fault {text!r}") / 1e9
    return Fault(m.group(1), m.group(2), at, text, m.group(3))


AGENT_PACKAGES = ("common", "runtime", "roadside_agent", "cloud_agent", "vehicle_agent", "world_agent", "gateway",
                  "vrc")


def warm_bytecode() -> None:
    """Compile the project's modules once, before the agents start. Where bytecode is
    not written on import (PYTHONDONTWRITEBYTECODE, a read-only cache), every agent
    would compile every module it imports at each start: about 0.1 s of each start
    on a fast host, several times that on a slow one. Best effort: a source tree that
    cannot be written to is left as it is."""
    import compileall

    root = Path(__file__).resolve().parent.parent
    for pkg in AGENT_PACKAGES:
        try:
            compileall.compile_dir(root / pkg, quiet=2)
        except OSError:
            pass


def build_parser() -> ArgParser:
    p = ArgParser(prog="vrc launch", description="Run a scenario as separate processes: router, recorder, referee, "
                  "roadside units, cloud agent and vehicles; record everything to MCAP and summarise.",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("scenario", nargs="?", default="occluded-pedestrian", help="scenario file or built-in name")
    p.add_argument("--latency", default=None,
                   help="vehicle-cloud latency, both directions: '100ms' or '50-500ms' (default: the scenario's "
                        "[links], else none)")
    p.add_argument("--drop", type=float, default=0.0, metavar="P",
                   help="vehicle-cloud drop probability, both directions")
    p.add_argument("--link", action="append", default=[], metavar="'SND->RCV: SPEC'",
                   help="one link's impairment, e.g. 'veh->cloud: delay=uniform(50ms,500ms) loss=ge(0.05,0.5)'")
    p.add_argument("--outage", action="append", default=[], metavar="'SND->RCV: T1-T2'",
                   help="a window of scenario time in which a link carries nothing, e.g. 'cloud->veh: 8s-11s'")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the scenario's)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="scenario seconds to run (default: the scenario's)")
    p.add_argument("--out", default=None, metavar="DIR", help="run folder (default: runs/<scenario>-<time>)")
    p.add_argument("--port", type=int, default=None, help="router port on 127.0.0.1 (default: a free one)")
    p.add_argument("--lead", type=float, default=DEFAULT_LEAD_S, metavar="S",
                   help="the start barrier's margin: t0 is this long after every agent is ready (however long "
                        "their start-up took), for them to get t0, subscribe and publish")
    p.add_argument("--fault", action="append", default=[], metavar="ACTION:TARGET@T",
                   help=f"inject a fault at scenario time T ({', '.join(FAULT_ACTIONS)}), e.g. kill:cloud@6s, "
                        "start:cloud@9s, stop:rsu-2@4s, restart:router@12s; on a corridor ACTION:TARGET@SITE@T "
                        "targets one site's router or agents, e.g. kill:router@x2@8s, kill:cloud@x2@8s")
    p.add_argument("--cloud-cycle", choices=["periodic", "event"], default=None,
                   help="the cloud's cycle: its 10 Hz clock or event-driven (default: the scenario's)")
    p.add_argument("--no-record", action="store_true", help="do not run the MCAP recorder")
    p.add_argument("--no-picture", action="store_true",
                   help="do not draw critical.png (the recording's most critical moment) after the run")
    p.add_argument("--video", action="store_true",
                   help="also write run.mp4, a bird's-eye video of the whole recording (as vrc render --video)")
    p.add_argument("--foxglove", nargs="?", type=int, const=FOXGLOVE_PORT, default=None, metavar="PORT",
                   help=f"also serve the run to Foxglove over WebSocket on 127.0.0.1:PORT (after the scenario; "
                        f"PORT {FOXGLOVE_PORT} if left out, 0 a free one): a process of its own, vrc foxglove")
    p.add_argument("--log-io", action="store_true",
                   help="every agent also logs what it received and sent to io/<role>-<id>.mcap "
                        "(for vrc replay --verify)")
    p.add_argument("--wire", choices=WIRES, default="msgpack",
                   help="etsi: the roadside units send only CPMs (UPER) and an ETSI gateway (vrc gateway etsi) "
                        "sends them through UDP and back, as the units' ObjectLists for the cloud")
    p.add_argument("--quiet", action="store_true", help="print only the run folder")
    p.add_argument("--no-fork-server", action="store_true",
                   help=f"start every process as a fresh interpreter (as ${NO_FORK_ENV}=1 does), not as a fork of "
                        "the fork server, which imports the agents' modules once and forks each agent from it "
                        "(saves each agent's import CPU)")
    p.add_argument("--hosts", choices=("local", "netns"), default="local",
                   help="a corridor's sites: all on this host, or netns: each site's router and agents in a Linux "
                        "network namespace of its own, joined to the backbone by a veth link (needs root)")
    p.add_argument("--site-latency", default="0", metavar="MS",
                   help="a corridor's one-way delay from one site to another over the backbone, e.g. '50ms' "
                        "(either --hosts; our link layer's site->veh and site->cloud links)")
    p.add_argument("--secure", action="store_true",
                   help="the secure profile: TLS links, a credential per agent (see --auth) and router access "
                        "control by role, default deny; everything is made into the run folder's secure/")
    p.add_argument("--auth", choices=["mtls", "usrpwd"], default="mtls",
                   help="with --secure: a certificate per agent (CN = its id) or user/password")
    return p


class Launch:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.sc = load_scenario(args.scenario)
        self.seed = self.sc.seed if args.seed is None else args.seed
        self.duration = self.sc.duration_s if args.duration is None else args.duration
        if self.duration <= 0:
            raise ConfigError(f"--duration {self.duration} must be > 0")
        if not args.lead > 0:
            raise ConfigError(f"--lead {args.lead} must be > 0")
        # --site-latency: what crosses the backbone from one site to another, delayed at its receiver
        # (common.link's site links); as a --link ahead of the others, so a --link of its own replaces it
        site_ms = parse_ms(getattr(args, "site_latency", "0"))
        if site_ms and not self.sc.sites:
            raise ConfigError("--site-latency is for a corridor (a scenario with [[sites]]): the delay between sites")
        self.site_links = [f"{SITE}->{r}: delay={site_ms:g}ms" for r in ("veh", "cloud")] if site_ms else []
        self.links = resolve_links(self.sc.links, args.latency, args.drop, [*self.site_links, *args.link],
                                   args.outage)
        CloudConfig.from_dict(self.sc.cloud)  # a bad [cloud] or [vehicle] table fails here, not in a child
        VehicleConfig.from_dict(self.sc.vehicle)
        self.faults = sorted((parse_fault(f) for f in args.fault), key=lambda f: f.at_s)
        self.port = args.port or free_port()
        self.secure = args.auth if getattr(args, "secure", False) else None
        self.endpoint = f"{'tls' if self.secure else 'tcp'}/127.0.0.1:{self.port}"
        # a corridor ([[sites]]): a router per site linked to this one, the backbone; a site's units and cloud
        # connect to their site's router, the vehicles (they drive from site to site), referee and recorder here
        self.site_endpoints = {s.site_id: f"tcp/127.0.0.1:{free_port()}" for s in self.sc.sites}
        if self.site_endpoints and (self.secure or getattr(args, "wire", "msgpack") != "msgpack"):
            raise ConfigError("a corridor runs without --secure and on --wire msgpack (not yet per site)")
        self.hosts = None  # --hosts netns: a network namespace per site (vrc.netns)
        if getattr(args, "hosts", "local") == "netns":
            from vrc.netns import SiteHosts

            if not self.site_endpoints:
                raise ConfigError("--hosts netns is for a corridor (a scenario with [[sites]]): a host per site")
            self.hosts = SiteHosts(list(self.site_endpoints))
            self.site_endpoints = {s: self.hosts.site_endpoint(s) for s in self.site_endpoints}
        self.profile: dict[str, Path] = {}  # secure profile: name -> zenoh config file
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.out = Path(args.out or f"runs/{self.sc.name}-{stamp}")
        self.children: list[Child] = []
        self.stop = threading.Event()
        self.failures: list[str] = []
        self.fault_log: list[dict] = []
        self.alive: dict[str, bool] = {}
        self.alive_lock = threading.Lock()
        self.recorded: dict[str, int] = {}
        self.rec_reports = 0  # how many of the recorder's Health reports came in
        self.foxglove_port: int | None = None  # the live server's, once it serves
        if getattr(args, "foxglove", None) is not None and not 0 <= args.foxglove <= 65535:
            raise ConfigError(f"--foxglove {args.foxglove} is not a TCP port")
        self.env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.ready_s: float | None = None  # from starting the agents until every one was ready
        self.t0_ns: int | None = None  # the start barrier's answer on vrc/<site>/run, once picked
        self.t0_handed_ns: int | None = None
        self.agents_started_ns: int | None = None
        self.forks: ForkServer | None = None  # started by run() unless --no-fork-server
        targets = {"router"} | {r.name for r in roster.agents()} | {i for r in roster.agents() for i in r.ids(self.sc)}
        targets |= {f"router-{s}" for s in self.site_endpoints}  # a corridor's site router
        in_site = {s: {"router", f"router-{s}"} for s in self.site_endpoints}  # ACTION:TARGET@SITE@T
        for r in roster.agents():
            for i in r.ids(self.sc) if r.name in SITE_ROLES and self.site_endpoints else ():
                in_site[self.sc.part(i).site_id] |= {r.name, i}
        for f in self.faults:
            if f.site is not None and f.site not in in_site:
                have = ", ".join(in_site) or "none: not a corridor"
                raise ConfigError(f"--fault {f.text!r}: no site {f.site!r} (have: {have})")
            have_t = targets if f.site is None else in_site[f.site]
            if f.target not in have_t:
                where = "" if f.site is None else f" in site {f.site}"
                raise ConfigError(f"--fault {f.text!r}: no target {f.target!r}{where} "
                                  f"(have: {', '.join(sorted(have_t))})")

    # -- children --------------------------------------------------------------------
    def _child(self, role: str, agent_id: str, sub: list[str], summary: bool = True,
               site: str | None = None) -> Child:
        on_host = self.hosts is not None and site is not None  # in the site's namespace
        c = Child(roster.unit(role, agent_id), role, agent_id, [sys.executable, "-m", "vrc.cli", *sub],
                  self.out / "logs" / f"{roster.file_stem(role, agent_id)}.log",
                  self.out / "agents" if summary else None, site=site, forks=self.forks,
                  wrap=self.hosts.prefix(site) if on_host else [],
                  netns=self.hosts.netns_path(site) if on_host else None)
        if role != "router" and agent_id in self.profile:
            c.env_extra[CONFIG_ENV] = str(self.profile[agent_id])
        self.children.append(c)
        return c

    def _make_profile(self) -> None:
        """Certificates, the router's access control and a client config per agent, in the run folder."""
        from vrc.secure import make_profile, principals_of

        who = principals_of(self.sc, getattr(self.args, "wire", None))
        self.profile = make_profile(self.out / "secure", self.sc.site_id, who, self.endpoint, self.secure)

    def _agent_argv(self, role: roster.Role, agent_id: str) -> list[str]:
        endpoint = self.endpoint
        if self.site_endpoints and role.name in ("rsu", "cloud"):
            endpoint = self.site_endpoints[self.sc.part(agent_id).site_id]
        argv = [role.command, "--id", agent_id, "--scenario", self.sc.source, "--connect", endpoint,
                "--await-t0", "--seed", str(self.seed), "--duration", repr(self.duration)]
        # each agent stops by itself at the common end (t0 + duration), so none sees another's stop as
        # a loss in the run; the SIGTERM at the end is only the backstop
        if role.name == "cloud" and self.args.cloud_cycle:
            argv += ["--cycle", self.args.cloud_cycle]
        if getattr(self.args, "wire", "msgpack") in role.wires:
            argv += ["--wire", self.args.wire]
        if not role.impaired:  # the referee sees every state as sent: it judges, it is not judged
            return argv
        if self.args.latency:
            argv += ["--latency", self.args.latency]
        if self.args.drop:
            argv += ["--drop", str(self.args.drop)]
        for text in [*self.site_links, *self.args.link]:
            argv += ["--link", text]
        for text in self.args.outage:
            argv += ["--outage", text]
        if self.args.log_io:
            (self.out / "io").mkdir(parents=True, exist_ok=True)
            argv += ["--log-io", str(self.out / "io" / f"{roster.file_stem(role.name, agent_id)}.mcap")]
        return argv

    def _on_alive(self, key: str, alive: bool) -> None:
        k = keys.parse(key)
        if k is not None and k.kind == "alive":
            now = time.time_ns()
            name = roster.unit(k.role, k.id)
            with self.alive_lock:
                self.alive[name] = alive
                for c in self.children:
                    if alive and c.name == name and c.ready_ns and c.ready_ns[-1] is None:
                        c.ready_ns[-1] = now

    def _on_run_query(self, _key: str) -> bytes | None:
        """The start barrier: t0 once it is picked, no answer before (the agents ask again)."""
        with self.alive_lock:
            t0 = self.t0_ns
        return None if t0 is None else encode_t0(t0)

    def _on_rec_health(self, key: str, payload: bytes) -> None:
        try:
            h = decode(payload, expect=Health)
        except VrcError:
            return
        with self.alive_lock:
            self.recorded = {k.split(":", 1)[1]: v for k, v in h.counters.items() if k.startswith("recorded:")}
            self.rec_reports += 1

    def _wait_recorded(self, timeout_s: float, given_up: frozenset[str] = frozenset()) -> frozenset[str]:
        """Wait until the recorder reports at least what the agents say they sent (but the topics in
        ``given_up``), for ``timeout_s`` at most. Messages that can no longer arrive (sent to a router
        that was killed or restarted, or dropped on the way) are not waited for to the end: once
        STALLED_REPORTS of the recorder's intervals in a row brought none of the missing ones, the wait
        ends; the topics still short are returned (the summary then says what was lost). While they
        still arrive, however slowly, it waits on."""
        sent = {k: v for k, v in self._sent_by_agents().items() if k not in given_up}
        deadline = time.monotonic() + timeout_s
        behind: dict[str, int] = {}
        seen, last, same = None, None, 0
        while time.monotonic() < deadline:
            with self.alive_lock:
                rec, reports = dict(self.recorded), self.rec_reports
            behind = {k: rec.get(k, 0) for k, v in sent.items() if rec.get(k, 0) < v}
            if not behind:
                break
            if reports != seen:  # a new report of the recorder's: did any of the missing ones come?
                same = same + 1 if behind == last else 0
                seen, last = reports, behind
                if same >= STALLED_REPORTS:
                    break
            time.sleep(0.05)
        return frozenset(behind)

    def _summaries(self, c: Child) -> list[dict]:
        out = []
        for p in c.summary_paths():
            if p.exists():
                try:
                    out.append(json.loads(p.read_text()))
                except json.JSONDecodeError:
                    pass
        return out

    def _sent_by_agents(self) -> dict[str, int]:
        sent: dict[str, int] = {}
        for c in self.children:
            if c.role == "recorder":
                continue
            for data in self._summaries(c):
                for k, v in data.get("sent", {}).items():
                    sent[k] = sent.get(k, 0) + v
        return sent

    def _wait_alive(self, names: list[str], deadline: float) -> list[str]:
        while time.monotonic() < deadline and not self.stop.is_set():
            with self.alive_lock:
                missing = [n for n in names if not self.alive.get(n)]
            dead = [c.name for c in self.children if c.name in names and c.proc is not None and not c.alive()]
            if dead:
                return dead
            if not missing:
                return []
            time.sleep(0.02)
        with self.alive_lock:
            return [n for n in names if not self.alive.get(n)]

    # -- the run -------------------------------------------------------------------
    def run(self) -> int:
        for sub in ("logs", "agents"):
            (self.out / sub).mkdir(parents=True, exist_ok=True)
        shutil.copy(self.sc.source, self.out / "scenario.toml")
        for name in self.sc.data_files:  # an imported scenario's data files: the copy loads as well
            shutil.copy(Path(self.sc.source).parent / name, self.out / name)
        config = {"scenario": self.sc.name, "seed": self.seed, "duration_s": self.duration,
                  "links": {k: v.describe() for k, v in self.links.items()}, "faults": [f.text for f in self.faults],
                  "router": self.endpoint, "site": self.sc.site_id,
                  "origin_lat_deg": self.sc.site_params.origin_lat_deg,
                  "origin_lon_deg": self.sc.site_params.origin_lon_deg}
        (self.out / "config.json").write_text(json.dumps({k: str(v) for k, v in config.items()}, indent=2))
        handlers = {s: signal.signal(s, lambda *_: self.stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
        t_start = time.monotonic()
        warm_bytecode()
        try:
            self._start_fork_server()
            if self.secure:
                self._make_profile()
            router_conf = ["--config", str(self.profile["router"])] if self.secure else []
            if self.hosts is not None:  # the backbone listens on its end of every site's link as well
                self.hosts.create()
                router_conf += [a for s in self.site_endpoints
                                for a in ("--listen", f"tcp/{self.hosts.backbone_addr(s)}:{self.port}")]
            router = self._child("router", "router", ["router", "--listen", self.endpoint, *router_conf,
                                                      "--ready-file", str(self.out / "logs" / "router.ready")],
                                 summary=False)
            router.start(self.env)
            if not self._wait_file(self.out / "logs" / "router.ready", router, 20.0):
                self.failures.append("router did not start (see logs/router-router.log)")
                return self._finish(t_start)
            for s, ep in self.site_endpoints.items():  # a corridor's site routers, linked to the backbone
                ready = self.out / "logs" / f"router-{s}.ready"
                up = self.endpoint if self.hosts is None else f"tcp/{self.hosts.backbone_addr(s)}:{self.port}"
                r = self._child("router", f"router-{s}", ["router", "--listen", ep, "--connect", up,
                                                          "--ready-file", str(ready)], summary=False, site=s)
                r.start(self.env)
                if not self._wait_file(ready, r, 20.0):
                    self.failures.append(f"the router of site {s} did not start (see logs/router-router-{s}.log)")
                    return self._finish(t_start)
            launcher_conf = str(self.profile.get("launcher", "")) or None
            with ZenohBus(client_config([self.endpoint], config_file=launcher_conf)) as bus:
                site = self.sc.site_id
                sites = list(self.site_endpoints) or [site]  # a corridor's agents ask for t0 at their sites
                watch = [bus.watch_alive(keys.exprs(roster.get("launcher").watches, s, "launcher")[0], self._on_alive)
                         for s in sites]
                rec_health = bus.subscribe(keys.health(site, "recorder", "recorder"), self._on_rec_health)
                barrier = [bus.serve(keys.run(s), self._on_run_query) for s in sites]
                try:
                    return self._run_agents(t_start)
                finally:
                    for h in (*barrier, rec_health, *watch):
                        h.close()
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)
            if self.hosts is not None:
                self.hosts.close()  # after every child has stopped (_finish)
            if self.forks is not None:
                self.forks.close()  # after every child has stopped; a child still running is stopped by its lifeline

    def _start_fork_server(self) -> None:
        """The fork server (runtime.forkserver), unless turned off; its imports run while the router starts.
        If it cannot serve, every process starts as a fresh interpreter and the launcher says so."""
        if getattr(self.args, "no_fork_server", False) or turned_off(os.environ):
            return
        # here=True: where this launcher is itself a fork of a warm server (a test's), the server is
        # forked from it, not a fresh interpreter (0.35 s of CPU less per launch); no zenoh session yet
        self.forks = ForkServer(self.out / "logs" / "forkserver.log", self.env, on_error=self._no_fork_server,
                                here=True)

    def _no_fork_server(self, why: str) -> None:
        msg = f"vrc launch: the fork server does not serve ({why}): processes start as fresh interpreters"
        with open(self.out / "logs" / "forkserver.log", "a") as fh:
            fh.write(msg + "\n")
        print(msg, file=sys.stderr)

    def _wait_file(self, path: Path, child: Child, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if path.exists():
                return True
            if not child.alive():
                return False
            time.sleep(0.02)
        return False

    def _run_agents(self, t_start: float) -> int:
        site = self.sc.site_id
        if not self.args.no_record:
            rec = self._child("recorder", "recorder", ["record", "-o", str(self.out / "traffic.mcap"), "--connect",
                                                       self.endpoint, "--site", site,
                                                       "--key", keys.everything(keys.ANY if self.sc.sites else site),
                                                       "--query-map", site,
                                                       "--metadata", f"run={self.out / 'config.json'}",
                                                       "--attach", str(self.out / "scenario.toml"),
                                                       *(a for name in self.sc.data_files
                                                         for a in ("--attach", str(self.out / name)))])
            rec.start(self.env)
            missing = self._wait_alive(["recorder/recorder"], time.monotonic() + 30.0)
            if self.stop.is_set():
                rec.expected_exit = bool(missing)  # stopped by us in the middle of its start-up
                self.failures.append("interrupted")
                return self._finish(t_start)
            if missing:
                self.failures.append("recorder did not come up (see logs/recorder-recorder.log)")
                return self._finish(t_start)
        if getattr(self.args, "foxglove", None) is not None and not self._start_foxglove():
            return self._finish(t_start)
        agents = [self._child(role.name, agent_id, self._agent_argv(role, agent_id),
                              site=self.sc.part(agent_id).site_id if role.name in ("rsu", "cloud") else None)
                  for role in roster.agents() for agent_id in role.ids(self.sc)]  # in the roster's order
        if getattr(self.args, "wire", "msgpack") == "etsi":  # the gateway: behind the same barrier as the agents
            gw = roster.get("gateway")
            agents += [self._child(gw.name, gw_id, ["gateway", "etsi", "--id", gw_id, "--scenario", self.sc.source,
                                                    "--connect", self.endpoint, "--listen", "127.0.0.1:0",
                                                    "--peer", "self", "--send", "cpm"])
                       for gw_id in gw.ids(self.sc)]
        self.agents_started_ns = time.time_ns()
        for a in agents:
            a.start(self.env)
        missing = self._wait_alive([a.name for a in agents], time.monotonic() + STARTUP_TIMEOUT_S)
        if missing or self.stop.is_set():
            for c in agents:
                if c.name in missing and not c.alive():
                    c.expected_exit = True  # reported here, not again as a stop failure
                    self.failures.append(f"{c.name} exited during start-up with code {c.proc.returncode}"
                                         f" (see logs/{c.role}-{c.agent_id}.log)")
            silent = [c.name for c in agents if c.name in missing and c.alive()]
            if silent and not self.stop.is_set():
                self.failures.append(f"not connected within {STARTUP_TIMEOUT_S:.0f}s: {', '.join(silent)}")
            if self.stop.is_set():
                self.failures.append("interrupted")
                for c in agents:  # stopped by us in the middle of its start-up: its exit code says so, no failure
                    c.expected_exit = c.expected_exit or c.name in missing
            return self._finish(t_start)
        now = time.time_ns()
        self.ready_s = round((now - self.agents_started_ns) / 1e9, 3)
        t0_ns = now + int(self.args.lead * 1e9)
        with self.alive_lock:  # from here on, vrc/<site>/run answers it
            self.t0_ns, self.t0_handed_ns = t0_ns, now
        end_ns = t0_ns + int(self.duration * 1e9)
        pending = list(self.faults)
        while not self.stop.is_set() and time.time_ns() < end_ns:
            t = (time.time_ns() - t0_ns) / 1e9
            while pending and pending[0].at_s <= t:
                self._apply(pending.pop(0), t)
            for c in self.children:
                if c.proc is not None and not c.alive() and not c.expected_exit:
                    if c in agents and time.time_ns() >= end_ns:
                        continue  # it stopped by itself at the end (this check began a moment before it)
                    code = c.reap(1.0)
                    self.failures.append(f"{c.name} exited unexpectedly with code {code} at t={t:.2f}s")
            if any("unexpectedly" in f for f in self.failures):
                break
            time.sleep(0.02)
        if self.stop.is_set():
            self.failures.append("interrupted")
        return self._finish(t_start, t0_ns)

    def _start_foxglove(self) -> bool:
        """The live server, before the agents (a client sees the run from its start): up once its token is
        seen and it names the port it serves."""
        ready = self.out / "logs" / "foxglove.ready"
        fox = self._child("foxglove", "foxglove", ["foxglove", "--connect", self.endpoint, "--site", self.sc.site_id,
                                                    "--port", str(self.args.foxglove), "--ready-file", str(ready),
                                                    "--scenario", self.sc.source])
        fox.start(self.env)
        missing = self._wait_alive([fox.name], time.monotonic() + 30.0)
        if missing or not self._wait_file(ready, fox, 10.0):
            fox.expected_exit = not fox.alive()  # reported here, not again as a stop failure
            self.failures.append("the Foxglove server did not come up (see logs/foxglove-foxglove.log)")
            return False
        self.foxglove_port = int(ready.read_text().strip() or 0)
        return True

    def _apply(self, f: Fault, t: float) -> None:
        targets = [c for c in self.children if f.target in (c.role, c.agent_id) and c.role != "recorder"
                   and f.site in (None, c.site)]
        for c in targets:
            if f.action in ("kill", "term", "restart"):
                c.expected_exit = True
                c.signal(signal.SIGCONT)  # a frozen process must be able to die
                c.signal(signal.SIGKILL if f.action != "term" else signal.SIGTERM)
                if c.proc is not None:
                    c.reap(STOP_TIMEOUT_S)
            elif f.action == "stop":
                c.signal(signal.SIGSTOP)
            elif f.action == "cont":
                c.signal(signal.SIGCONT)
            if f.action in ("start", "restart"):
                if c.alive():
                    self.failures.append(f"--fault {f.text}: {c.name} is still running")
                    continue
                c.start(self.env)
            c.events.append(f"{f.action} at t={t:.3f}s")
            self.fault_log.append({"fault": f.text, "action": f.action, "target": c.name,
                                   "applied_t_s": round(t, 3), "applied_ns": time.time_ns()})

    def _finish(self, t_start: float, t0_ns: int | None = None) -> int:
        # the agents first; the gateway (it carries the units' last CPMs), referee, recorder and router once the
        # agents' last messages are in
        agents = [c for c in self.children if c.role not in ("router", "recorder", "referee", "gateway")]
        for c in agents:
            c.signal(signal.SIGCONT)
            c.signal(signal.SIGTERM)
        for c in agents:
            if c.proc is None:
                continue
            code = c.reap(STOP_TIMEOUT_S)
            if code != 0 and not c.expected_exit:
                self.failures.append(f"{c.name} exited with code {code}")
        short: frozenset[str] = frozenset()
        if not self.args.no_record:
            short = self._wait_recorded(RECORDED_WAIT_S)  # the last messages in flight reach the recorder (and
            # the referee)
        for role in ("gateway", "referee", "recorder", "router"):
            for c in self.children:
                if c.role == role and c.proc is not None:
                    c.signal(signal.SIGCONT)
                    c.signal(signal.SIGTERM)
                    code = c.reap(STOP_TIMEOUT_S)
                    if code != 0 and not c.expected_exit:
                        self.failures.append(f"{c.name} exited with code {code}")
            if role == "referee" and not self.args.no_record:
                self._wait_recorded(RECORDED_WAIT_S, short)  # and its own last Health (not again what stalled)
        summary = self._summary(t0_ns, time.monotonic() - t_start)
        if self.foxglove_port:
            summary["foxglove"] = {"url": f"ws://127.0.0.1:{self.foxglove_port}"}
        if not self.args.no_record and (self.out / "traffic.mcap").exists():
            if not getattr(self.args, "no_picture", False):
                summary["critical"] = self._critical_png()
            if getattr(self.args, "video", False):
                summary["video"] = self._video()
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True))
        if self.args.quiet:
            print(self.out)
        else:
            print(render_report(summary))
        if self.failures == ["interrupted"]:
            return 130
        return 1 if self.failures else 0

    def _critical_png(self) -> dict:
        """critical.png: the recording at its most critical moment (never fails the run)."""
        try:
            from vrc.tools.render import render_critical

            return render_critical(str(self.out / "traffic.mcap"), str(self.out / "critical.png"))
        except Exception as exc:  # matplotlib or a damaged file: the run's result stands, the reason is kept
            return {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"}

    def _video(self) -> dict:
        """run.mp4: the whole recording, a frame every 0.2 s (never fails the run)."""
        try:
            from vrc.tools.render import render_video

            return render_video(str(self.out / "traffic.mcap"), str(self.out / "run.mp4"))
        except Exception as exc:  # as for critical.png: the run's result stands, the reason is kept
            return {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"}

    def _summary(self, t0_ns: int | None, wall_s: float) -> dict:
        agents = {}
        for c in self.children:
            instances = self._summaries(c)
            agents[c.name] = {"exit_code": c.exit_code, "exit_codes": c.exit_codes, "events": c.events,
                              "instances": c.instance, "summary": instances[-1] if instances else None,
                              "summaries": instances, "started_ns": c.started_ns, "ready_ns": c.ready_ns,
                              "startup_s": c.startup_s(), "forked": c.forked, "pids": c.pids}
            if t0_ns is not None and c.role not in ("router", "recorder") and any(
                    sm.get("t0_source") == "launcher" and sm.get("t0_ns") is None for sm in instances):
                self.failures.append(f"{c.name} never got t0 from the launcher (see logs/{c.role}-{c.agent_id}.log)")
        mcap_path = self.out / "traffic.mcap"
        recorded = {}
        if mcap_path.exists():
            try:
                recorded = topic_counts(mcap_path)
            except VrcError as exc:
                self.failures.append(f"recording unreadable: {exc}")
        sent = self._sent_by_agents()
        lost = {k: {"sent": v, "recorded": recorded.get(k, 0)} for k, v in sent.items() if recorded.get(k, 0) < v}
        extra = {k: {"sent": v, "recorded": recorded.get(k, 0)} for k, v in sent.items() if recorded.get(k, 0) > v}
        ref = (agents.get("referee/referee") or {}).get("summary") or {}
        verdicts = (ref.get("core") or {}).get("vehicles") or {}  # collisions and gaps, judged by the referee
        vehicles = {name: {**a["summary"]["core"], **verdicts.get(name.split("/", 1)[1], {})}
                    for name, a in agents.items()
                    if name.startswith("veh/") and a["summary"] and a["summary"].get("core")}
        return {
            "scenario": self.sc.name, "seed": self.seed, "duration_s": self.duration,
            "links": {k: v.describe() for k, v in self.links.items()}, "t0_ns": t0_ns, "wall_s": round(wall_s, 2),
            "run_folder": str(self.out), "ready_after_s": self.ready_s, "startup": self._startup(t0_ns, agents),
            "fork_server": self.forks.describe() if self.forks is not None else None,
            "faults": self._reactions(vehicles), "failures": self.failures, "ok": not self.failures,
            "agents": agents, "vehicles": vehicles,
            "mcap": {"path": str(mcap_path) if mcap_path.exists() else None, "topics": recorded,
                     "messages": sum(recorded.values()), "complete": bool(recorded) and not lost,
                     "lost": lost, "unreported": extra},
        }

    def _startup(self, t0_ns: int | None, agents: dict) -> dict:
        """The start barrier in figures: each agent's first start-up (process start -> ready), when
        t0 was handed out and when each agent had it (seconds from starting the agents)."""
        base = self.agents_started_ns

        def rel(ns: int | None) -> float | None:
            return None if ns is None or base is None else round((ns - base) / 1e9, 3)

        per = {}
        for c in self.children:
            if c.role in ("router", "recorder") or not c.started_ns:
                continue
            first = next(iter(agents[c.name]["summaries"]), None) or {}
            per[c.name] = {"startup_s": c.startup_s()[0], "ready_s": rel(c.ready_ns[0]),
                           "t0_received_s": rel(first.get("t0_received_ns")), "cpu_ready_s": first.get("cpu_ready_s")}
        return {"lead_s": self.args.lead, "agents_started_ns": base, "all_ready_s": self.ready_s,
                "t0_handed_out_ns": self.t0_handed_ns, "t0_handed_out_s": rel(self.t0_handed_ns),
                "t0_s": rel(t0_ns), "agents": per}

    def _reactions(self, vehicles: dict) -> list[dict]:
        """Each fault with what the vehicles did in the following seconds."""
        out = []
        for f in self.fault_log:
            react = {}
            for name, v in vehicles.items():
                react[name] = [m for m in v["mode_timeline"]
                               if f["applied_t_s"] <= m["t_s"] <= f["applied_t_s"] + REACTION_WINDOW_S]
            out.append({**f, "vehicle_modes_after": react})
        return out


def render_report(s: dict) -> str:
    links = "; ".join(f"{k} {v}" for k, v in s["links"].items()) or "ideal"
    lines = [f"run folder: {s['run_folder']}",
             f"scenario {s['scenario']}  seed {s['seed']}  {s['duration_s']:g}s  links: {links}",
             "", f"{'agent':<22}{'sent':>8}{'received':>10}{'rejected':>10}{'cpu s':>8} {'start s':>8}  exit"]
    for name, a in s["agents"].items():
        if name.startswith("router"):
            if a["events"]:
                lines.append(f"{name:<22}{'':>45}  {a['exit_code']} {'; '.join(a['events'])}")
            continue
        rows = a["summaries"] or [{}]
        sm_all = {"sent_total": 0, "received_total": 0, "rejected_total": 0}
        for sm in rows:
            for k in sm_all:
                sm_all[k] += sm.get(k, 0) if sm else 0
        sm = rows[-1]
        if sm.get("role") == "recorder":
            sent, recv, rej = "-", sum(sm.get("counts", {}).values()), sm.get("queue_dropped", 0)
        elif not a["summaries"]:
            sent, recv, rej = "?", "?", "?"
        else:
            sent, recv, rej = sm_all["sent_total"], sm_all["received_total"], sm_all["rejected_total"]
        cpu = [sm["cpu_s"] for sm in a["summaries"] if sm.get("cpu_s") is not None]
        cpu_s = f"{sum(cpu):.1f}" if cpu else "?"
        start_s = ",".join("?" if x is None else f"{x:.2f}" for x in a.get("startup_s", [])) or "-"
        codes = ",".join(str(c) for c in a["exit_codes"]) or str(a["exit_code"])
        lines.append(f"{name:<22}{sent!s:>8}{recv!s:>10}{rej!s:>10}{cpu_s:>8} {start_s:>8}  {codes}"
                     f"{' ' + '; '.join(a['events']) if a['events'] else ''}")
    st = s.get("startup") or {}
    ready = {n: a["startup_s"] for n, a in (st.get("agents") or {}).items() if a.get("startup_s") is not None}
    if ready and st.get("t0_handed_out_s") is not None:
        slowest = max(ready, key=ready.get)
        lines.append(f"start-up: every agent ready {st['all_ready_s']:.2f}s after they were started (slowest "
                     f"{slowest} {ready[slowest]:.2f}s); t0 handed out at {st['t0_handed_out_s']:.2f}s, "
                     f"{st['lead_s']:g}s ahead of t0")
    stage_rows = []
    for name, a in s["agents"].items():
        stage_ms = ((a["summaries"] or [{}])[-1] or {}).get("stage_ms") or {}
        names = dict.fromkeys(k.rpartition(":")[0] for k in stage_ms)
        if names:
            stage_rows.append(f"  {name}: " + ", ".join(
                f"{n} {stage_ms.get(n + ':p50', 0.0):.2f} / {stage_ms.get(n + ':p99', 0.0):.2f}" for n in names))
    if stage_rows:
        lines.append("stages of the tick over each agent's last second, ms p50 / p99:")
        lines += stage_rows
    for name, v in s["vehicles"].items():
        lines.append("")
        tl = ", ".join(f"{m['t_s']:.2f}s {m['mode']}" for m in v["mode_timeline"]) or "(no transition)"
        lines.append(f"{name} modes: {tl}")
        if "collided" in v:
            gaps = ", ".join(f"{k} {g:.2f} m" for k, g in v["min_gap_pedestrians_m"].items()) or "none"
            lines.append(f"{name} min gap to pedestrians: {gaps}")
            collided = "YES " + str(v["collisions"]) if v["collided"] else "no"
        else:
            collided = "unknown (no verdict of the referee)"
        lines.append(f"{name} collided: {collided}; final speed {v['final_speed_mps']:.2f} m/s at {v['final_xy_m']}")
    link_rows = []
    for name, a in s["agents"].items():
        for sm in a["summaries"]:
            for link, st in (sm.get("links") or {}).items():
                delay = (f", delay p50 {st['delay_p50_ms']:.0f} / p90 {st['delay_p90_ms']:.0f} / max "
                         f"{st['delay_max_ms']:.0f} ms" if "delay_p50_ms" in st else "")
                link_rows.append(f"link {link} at {name}: offered {st['offered']}, delivered {st['delivered']}, "
                                 f"lost {st['dropped_loss']}, outage {st['dropped_outage']}, "
                                 f"duplicated {st['duplicated']}{delay}")
    if link_rows:
        lines.append("")
        lines += link_rows
    m = s["mcap"]
    lines.append("")
    lines.append(f"mcap: {m['path']}  {m['messages']} messages on {len(m['topics'])} topics;"
                 f" every sent message recorded: {'yes' if m['complete'] else 'NO ' + json.dumps(m['lost'])}")
    for f in s["faults"]:
        react = "; ".join(f"{veh}: " + (", ".join(f"{x['t_s']:.2f}s {x['mode']}" for x in modes) or "no mode change")
                          for veh, modes in f["vehicle_modes_after"].items())
        lines.append(f"fault: {f['fault']} -> {f['target']} at t={f['applied_t_s']:.2f}s; {react}")
    crit = s.get("critical") or {}
    if crit.get("png"):
        lines.append(f"picture of the most critical moment (t={crit['t_s']:.2f}s of the recording, risk "
                     f"{crit['risk_near_icv']:.2f} near an ICV): {crit['png']}")
    elif crit.get("error"):
        lines.append(f"no critical.png: {crit['error']}")
    video = s.get("video") or {}
    if video.get("path"):
        lines.append(f"video of the whole run ({video['frames']} frames, {video['fps']:g} a second): {video['path']}")
    elif video.get("error"):
        lines.append(f"no run.mp4: {video['error']}")
    for name, a in s["agents"].items():
        sm = a.get("summary") or {}
        if name.startswith("gateway/") and "counters" in sm:
            c = sm["counters"]
            lines.append(f"{name}: {c.get('bus:cpm', 0)} CPMs of the units -> {c.get('datagrams_sent', 0)} datagrams "
                         f"-> {c.get('udp:cpm', 0)} CPMs read back -> {c.get('published', 0)} ObjectLists; split "
                         f"{sm.get('split', {}).get('segmented', 0)}, dropped {sum(sm.get('dropped', {}).values())}, "
                         f"clipped {sum(sm.get('clipped', {}).values())}, rejected {sm.get('rejected_total', 0)}")
    if s.get("foxglove"):
        lines.append(f"served to Foxglove at {s['foxglove']['url']} (Open connection, Foxglove WebSocket)")
    lines.append("result: " + ("ok" if s["ok"] else "FAILED: " + "; ".join(s["failures"])))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return guard(lambda: Launch(args).run())


if __name__ == "__main__":
    sys.exit(main())
