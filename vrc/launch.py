"""``vrc launch``: the whole system of a scenario as separate OS processes.

Order: the router, then the recorder (waits for its liveliness token), then every
roadside unit, the cloud agent and every vehicle with one shared ``t0``. It waits
until each agent's liveliness token is seen (not a sleep), supervises the children
(a child that dies unexpectedly is reported and fails the run), applies ``--fault``
events, stops everything cleanly at the scenario's end or on Ctrl-C/SIGTERM
(agents first, so the recorder still hears their last messages), collects the
summaries into ``summary.json`` and prints a short report.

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
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from cloud_agent.core import CloudConfig
from common import keys
from common.agentmain import ArgParser, guard
from common.bus import ZenohBus, client_config
from common.errors import ConfigError, VrcError
from common.link import parse_duration_ns, parse_latency
from common.mcaplog import topic_counts
from common.messages import Health, decode
from common.scenario import load_scenario
from vehicle_agent.core import VehicleConfig

DEFAULT_LEAD_S = 4.0
STOP_TIMEOUT_S = 15.0


@dataclass
class Child:
    name: str  # e.g. "rsu/rsu-1"
    role: str
    agent_id: str
    argv: list[str]
    log_path: Path
    summary_path: Path | None
    proc: subprocess.Popen | None = None
    expected_exit: bool = False
    exit_code: int | None = None
    events: list[str] = field(default_factory=list)

    def start(self, env: dict) -> None:
        self.log_fh = open(self.log_path, "ab")
        self.proc = subprocess.Popen(self.argv, stdout=self.log_fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     env=env, start_new_session=True)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def wait(self, timeout: float) -> int | None:
        if self.proc is None:
            return None
        try:
            self.exit_code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.exit_code = self.proc.wait(5)
            self.events.append(f"did not stop within {timeout:.0f}s: killed")
        self.log_fh.close()
        return self.exit_code


@dataclass(frozen=True)
class Fault:
    action: str  # kill | stop | cont
    target: str  # role or id, e.g. cloud, rsu-2, icv-1
    at_s: float
    text: str


def parse_fault(text: str) -> Fault:
    m = re.match(r"^(kill|stop|cont):([A-Za-z0-9_.-]+)@(.+)$", text.strip())
    if not m:
        raise ConfigError(f"--fault {text!r}: expected ACTION:TARGET@TIME, e.g. kill:cloud@6s (actions: kill, stop, cont)")
    at = parse_duration_ns(m.group(3), default_unit="s", what=f"--fault {text!r}") / 1e9
    return Fault(m.group(1), m.group(2), at, text)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def build_parser() -> ArgParser:
    p = ArgParser(prog="vrc launch", description="Run a scenario as separate processes: router, recorder, "
                  "roadside units, cloud agent and vehicles; record everything to MCAP and summarise.",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("scenario", nargs="?", default="occluded-pedestrian", help="scenario file or built-in name")
    p.add_argument("--latency", default="100ms", help="vehicle-cloud latency, both directions: '100ms' or '50-500ms'; '0' for none")
    p.add_argument("--drop", type=float, default=0.0, metavar="P", help="vehicle-cloud drop probability, both directions")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the scenario's)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="scenario seconds to run (default: the scenario's)")
    p.add_argument("--out", default=None, metavar="DIR", help="run folder (default: runs/<scenario>-<time>)")
    p.add_argument("--port", type=int, default=None, help="router port on 127.0.0.1 (default: a free one)")
    p.add_argument("--lead", type=float, default=DEFAULT_LEAD_S, metavar="S",
                   help="seconds between starting the agents and t0, for them to connect")
    p.add_argument("--fault", action="append", default=[], metavar="ACTION:TARGET@T",
                   help="inject a fault at scenario time T: kill (SIGKILL), stop (SIGSTOP), cont (SIGCONT); "
                        "e.g. kill:cloud@6s")
    p.add_argument("--no-record", action="store_true", help="do not run the MCAP recorder")
    p.add_argument("--quiet", action="store_true", help="print only the run folder")
    return p


class Launch:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.sc = load_scenario(args.scenario)
        self.seed = self.sc.seed if args.seed is None else args.seed
        self.duration = self.sc.duration_s if args.duration is None else args.duration
        if self.duration <= 0:
            raise ConfigError(f"--duration {self.duration} must be > 0")
        if args.latency not in ("0", "none"):
            parse_latency(args.latency)
        if not (0.0 <= args.drop <= 1.0):
            raise ConfigError(f"--drop {args.drop} is not a probability in [0, 1]")
        CloudConfig.from_dict(self.sc.cloud)  # a bad [cloud] or [vehicle] table fails here, not in a child
        VehicleConfig.from_dict(self.sc.vehicle)
        self.faults = sorted((parse_fault(f) for f in args.fault), key=lambda f: f.at_s)
        self.port = args.port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.out = Path(args.out or f"runs/{self.sc.name}-{stamp}")
        self.children: list[Child] = []
        self.stop = threading.Event()
        self.failures: list[str] = []
        self.fault_log: list[dict] = []
        self.alive: dict[str, bool] = {}
        self.alive_lock = threading.Lock()
        self.recorded: dict[str, int] = {}

    # -- children --------------------------------------------------------------------
    def _child(self, role: str, agent_id: str, sub: list[str], summary: bool = True) -> Child:
        name = f"{role}/{agent_id}"
        summ = self.out / "agents" / f"{role}-{agent_id}.json" if summary else None
        argv = [sys.executable, "-m", "vrc.cli", *sub]
        if summ:
            argv += ["--summary", str(summ)]
        c = Child(name, role, agent_id, argv, self.out / "logs" / f"{role}-{agent_id}.log", summ)
        self.children.append(c)
        return c

    def _agent_argv(self, sub: str, agent_id: str, t0_ns: int) -> list[str]:
        argv = [sub, "--id", agent_id, "--scenario", self.sc.source, "--connect", self.endpoint,
                "--t0-ns", str(t0_ns), "--seed", str(self.seed)]
        if self.args.latency not in ("0", "none"):
            argv += ["--latency", self.args.latency]
        if self.args.drop:
            argv += ["--drop", str(self.args.drop)]
        return argv

    def _on_alive(self, key: str, alive: bool) -> None:
        parts = key.split("/")
        if len(parts) >= 5:
            with self.alive_lock:
                self.alive[f"{parts[3]}/{parts[4]}"] = alive

    def _on_rec_health(self, key: str, payload: bytes) -> None:
        try:
            h = decode(payload, expect=Health)
        except VrcError:
            return
        with self.alive_lock:
            self.recorded = {k.split(":", 1)[1]: v for k, v in h.counters.items() if k.startswith("recorded:")}

    def _wait_recorded(self, timeout_s: float) -> None:
        """Wait until the recorder reports at least what the agents say they sent."""
        sent = self._sent_by_agents()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.alive_lock:
                rec = dict(self.recorded)
            if all(rec.get(k, 0) >= v for k, v in sent.items()):
                return
            time.sleep(0.05)

    def _sent_by_agents(self) -> dict[str, int]:
        sent: dict[str, int] = {}
        for c in self.children:
            if c.summary_path and c.summary_path.exists() and c.role != "recorder":
                try:
                    data = json.loads(c.summary_path.read_text())
                except json.JSONDecodeError:
                    continue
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
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        config = {"scenario": self.sc.name, "seed": self.seed, "duration_s": self.duration,
                  "latency": self.args.latency, "drop": self.args.drop, "faults": [f.text for f in self.faults],
                  "router": self.endpoint, "site": self.sc.site_id, "origin_lat_deg": self.sc.site_params.origin_lat_deg,
                  "origin_lon_deg": self.sc.site_params.origin_lon_deg}
        (self.out / "config.json").write_text(json.dumps({k: str(v) for k, v in config.items()}, indent=2))
        handlers = {s: signal.signal(s, lambda *_: self.stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
        t_start = time.monotonic()
        try:
            router = self._child("router", "router", ["router", "--listen", self.endpoint,
                                                      "--ready-file", str(self.out / "logs" / "router.ready")], summary=False)
            router.start(env)
            if not self._wait_file(self.out / "logs" / "router.ready", router, 20.0):
                self.failures.append("router did not start (see logs/router-router.log)")
                return self._finish(t_start)
            with ZenohBus(client_config([self.endpoint])) as bus:
                watch = bus.watch_alive("vrc/**", self._on_alive)
                rec_health = bus.subscribe(keys.health(self.sc.site_id, "recorder", "recorder"), self._on_rec_health)
                try:
                    return self._run_agents(env, router, t_start)
                finally:
                    rec_health.close()
                    watch.close()
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)

    def _wait_file(self, path: Path, child: Child, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if path.exists():
                return True
            if not child.alive():
                return False
            time.sleep(0.02)
        return False

    def _run_agents(self, env: dict, router: Child, t_start: float) -> int:
        site = self.sc.site_id
        if not self.args.no_record:
            rec = self._child("recorder", "recorder", ["record", "-o", str(self.out / "traffic.mcap"), "--connect",
                                                       self.endpoint, "--site", site, "--key", f"vrc/{site}/**", "--query-map", site,
                                                       "--metadata", f"run={self.out / 'config.json'}"])
            rec.start(env)
            missing = self._wait_alive(["recorder/recorder"], time.monotonic() + 30.0)
            if missing:
                self.failures.append("recorder did not come up (see logs/recorder-recorder.log)")
                return self._finish(t_start)
        t0_ns = time.time_ns() + int(self.args.lead * 1e9)
        agents = [self._child("rsu", r.id, self._agent_argv("roadside", r.id, t0_ns)) for r in self.sc.rsus]
        agents.append(self._child("cloud", "cloud", self._agent_argv("cloud", "cloud", t0_ns)))
        agents += [self._child("veh", v.id, self._agent_argv("vehicle", v.id, t0_ns)) for v in self.sc.icvs]
        for a in agents:
            a.start(env)
        deadline = time.monotonic() + max(self.args.lead, 1.0) + 30.0
        missing = self._wait_alive([a.name for a in agents], deadline)
        ready_s = time.time_ns() / 1e9 - (t0_ns / 1e9 - self.args.lead)
        self.ready_s = round(ready_s, 3)
        if missing:
            for c in agents:
                if c.name in missing and not c.alive():
                    c.expected_exit = True  # reported here, not again as a stop failure
                    self.failures.append(f"{c.name} exited during start-up with code {c.proc.returncode}"
                                         f" (see logs/{c.role}-{c.agent_id}.log)")
            silent = [c.name for c in agents if c.name in missing and c.alive()]
            if silent:
                self.failures.append(f"not connected: {', '.join(silent)}")
            return self._finish(t_start, t0_ns)
        if time.time_ns() > t0_ns:
            self.failures.append(f"agents were ready only {ready_s:.1f}s after start, after t0 (raise --lead)")
        end_ns = t0_ns + int(self.duration * 1e9)
        pending = list(self.faults)
        while not self.stop.is_set() and time.time_ns() < end_ns:
            t = (time.time_ns() - t0_ns) / 1e9
            while pending and pending[0].at_s <= t:
                self._apply(pending.pop(0), t)
            for c in self.children:
                if c.proc is not None and not c.alive() and not c.expected_exit and c.exit_code is None:
                    c.exit_code = c.proc.returncode
                    self.failures.append(f"{c.name} exited unexpectedly with code {c.exit_code} at t={t:.2f}s")
                    c.expected_exit = True
            if any("unexpectedly" in f for f in self.failures):
                break
            time.sleep(0.02)
        if self.stop.is_set():
            self.failures.append("interrupted")
        return self._finish(t_start, t0_ns)

    def _apply(self, f: Fault, t: float) -> None:
        targets = [c for c in self.children if f.target in (c.role, c.agent_id) and c.role not in ("router", "recorder")]
        if not targets:
            self.failures.append(f"--fault {f.text}: no agent named {f.target!r}")
            return
        sig = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "cont": signal.SIGCONT}[f.action]
        for c in targets:
            if f.action == "kill":
                c.expected_exit = True
            c.signal(sig)
            c.events.append(f"{f.action} at t={t:.3f}s")
            self.fault_log.append({"fault": f.text, "target": c.name, "applied_t_s": round(t, 3),
                                   "applied_ns": time.time_ns()})

    def _finish(self, t_start: float, t0_ns: int | None = None) -> int:
        agents = [c for c in self.children if c.role not in ("router", "recorder")]
        for c in agents:
            c.signal(signal.SIGCONT)
            c.signal(signal.SIGTERM)
        for c in agents:
            code = c.wait(STOP_TIMEOUT_S)
            if code not in (0, None) and not c.expected_exit:
                self.failures.append(f"{c.name} exited with code {code}")
        if not self.args.no_record:
            self._wait_recorded(5.0)  # the last messages in flight reach the recorder
        for role in ("recorder", "router"):
            for c in self.children:
                if c.role == role:
                    c.signal(signal.SIGTERM)
                    code = c.wait(STOP_TIMEOUT_S)
                    if code not in (0, None):
                        self.failures.append(f"{c.name} exited with code {code}")
        summary = self._summary(t0_ns, time.monotonic() - t_start)
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True))
        if self.args.quiet:
            print(self.out)
        else:
            print(render_report(summary))
        if self.failures == ["interrupted"]:
            return 130
        return 1 if self.failures else 0

    def _summary(self, t0_ns: int | None, wall_s: float) -> dict:
        agents = {}
        for c in self.children:
            data = None
            if c.summary_path and c.summary_path.exists():
                try:
                    data = json.loads(c.summary_path.read_text())
                except json.JSONDecodeError:
                    data = None
            agents[c.name] = {"exit_code": c.exit_code, "events": c.events, "summary": data}
        mcap_path = self.out / "traffic.mcap"
        recorded = {}
        if mcap_path.exists():
            try:
                recorded = topic_counts(mcap_path)
            except VrcError as exc:
                self.failures.append(f"recording unreadable: {exc}")
        sent: dict[str, int] = {}
        for a in agents.values():
            s = a["summary"]
            if s and a["summary"].get("role") != "recorder":
                for k, v in s.get("sent", {}).items():
                    sent[k] = sent.get(k, 0) + v
        missing = {k: {"sent": v, "recorded": recorded.get(k, 0)} for k, v in sent.items() if recorded.get(k, 0) != v}
        vehicles = {name: a["summary"]["core"] for name, a in agents.items()
                    if name.startswith("veh/") and a["summary"]}
        return {
            "scenario": self.sc.name, "seed": self.seed, "duration_s": self.duration, "latency": self.args.latency,
            "drop": self.args.drop, "t0_ns": t0_ns, "wall_s": round(wall_s, 2), "run_folder": str(self.out),
            "ready_after_s": getattr(self, "ready_s", None), "faults": self.fault_log, "failures": self.failures,
            "ok": not self.failures, "agents": agents, "vehicles": vehicles,
            "mcap": {"path": str(mcap_path) if mcap_path.exists() else None, "topics": recorded,
                     "messages": sum(recorded.values()), "complete": bool(recorded) and not missing,
                     "mismatch": missing},
        }


def render_report(s: dict) -> str:
    lines = [f"run folder: {s['run_folder']}",
             f"scenario {s['scenario']}  seed {s['seed']}  {s['duration_s']:g}s  latency {s['latency']}  drop {s['drop']:g}",
             "", f"{'agent':<22}{'sent':>8}{'received':>10}{'rejected':>10}  exit"]
    for name, a in s["agents"].items():
        if name.startswith("router"):
            continue
        sm = a["summary"] or {}
        if sm.get("role") == "recorder":
            sent, recv, rej = "-", sum(sm.get("counts", {}).values()), sm.get("queue_dropped", 0)
        else:
            sent, recv, rej = sm.get("sent_total", "?"), sm.get("received_total", "?"), sm.get("rejected_total", "?")
        lines.append(f"{name:<22}{sent!s:>8}{recv!s:>10}{rej!s:>10}  {a['exit_code']}{' ' + '; '.join(a['events']) if a['events'] else ''}")
    for name, v in s["vehicles"].items():
        lines.append("")
        tl = ", ".join(f"{m['t_s']:.2f}s {m['mode']}" for m in v["mode_timeline"]) or "(no transition)"
        lines.append(f"{name} modes: {tl}")
        gaps = ", ".join(f"{k} {g:.2f} m" for k, g in v["min_gap_pedestrians_m"].items()) or "none"
        lines.append(f"{name} min gap to pedestrians: {gaps}")
        lines.append(f"{name} collided: {'YES ' + str(v['collisions']) if v['collided'] else 'no'};"
                     f" final speed {v['final_speed_mps']:.2f} m/s at {v['final_xy_m']}")
    m = s["mcap"]
    lines.append("")
    lines.append(f"mcap: {m['path']}  {m['messages']} messages on {len(m['topics'])} topics;"
                 f" every sent message recorded: {'yes' if m['complete'] else 'NO ' + json.dumps(m['mismatch'])}")
    for f in s["faults"]:
        lines.append(f"fault: {f['fault']} -> {f['target']} at t={f['applied_t_s']:.2f}s")
    lines.append("result: " + ("ok" if s["ok"] else "FAILED: " + "; ".join(s["failures"])))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return guard(lambda: Launch(args).run())


if __name__ == "__main__":
    sys.exit(main())
