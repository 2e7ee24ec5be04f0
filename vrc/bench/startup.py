"""``vrc bench startup``: how long each agent takes from its process start until it is ready.

Per agent (roadside unit, cloud, vehicle) and repeat, in fresh processes:

* ``python``: interpreter start, until the first line of the program runs;
* ``imports``: importing the agent's ``main`` module (and everything it imports);
* ``scenario``: loading the scenario file; ``core``: building the agent's core, the
  site map with it; ``start`` is these four added up (import plus site build);
* ``ready``: a real agent process, started against a router of this benchmark,
  until its liveliness token reaches this process (connecting to zenoh included).

Next to the figures, the machine's speed: the seconds a CPython loop of 3 million
additions takes, measured at the start and the end of the same run (``loop_s``), and
every figure divided by it (``/loop``), so runs on machines of different speed compare.
Printed as a table and written as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from common import keys
from common.errors import ConfigError
from common.sitecache import cache_dir
from runtime.agentmain import ArgParser, guard
from runtime.lifeline import child_env
from runtime.net import free_port
from vrc import roster
from vrc.bench import calibration
from vrc.bench.calibration import loop_cpu_seconds  # also imported from here by other benches

_MEASURED = [roster.get(name) for name in ("rsu", "cloud", "veh")]  # the agents measured, by their command
AGENTS = {r.command: r.main for r in _MEASURED}
ROLES = {r.command: r.name for r in _MEASURED}  # the role in key expressions
PHASES = ("python", "imports", "scenario", "core", "start", "ready")

# Run in a fresh interpreter: times the import of the agent's main module, then lets its main()
# parse the real command line and build the real core, with run_agent replaced by one that
# stops before connecting.
_CHILD = r"""
import json, sys, time
first = time.time_ns()
import importlib
mod = importlib.import_module(sys.argv[1])
imported = time.time_ns()
from runtime import agentmain
from common.link import LinkTable
out = {}
def measured(args, make_core, *a, queryables=None, **kw):
    t1 = time.time_ns()
    sc = agentmain.load_for_agent(args)
    t2 = time.time_ns()
    core = make_core(sc)
    LinkTable(core.role, agentmain.parse_links(args, sc), seed=args.seed, t0_ns=args.t0_ns)
    if queryables is not None:
        queryables(core)
    out.update(scenario_ns=t2 - t1, core_ns=time.time_ns() - t2)
    return 0
mod.run_agent = measured
rc = mod.main(sys.argv[2:])
print(json.dumps({"first_ns": first, "imports_ns": imported - first, "rc": rc, **out}))
"""


def loop_seconds() -> float:
    """Wall seconds of :func:`loop_cpu_seconds`'s loop (in :mod:`vrc.bench.calibration`)."""
    return loop_cpu_seconds()[0]


def agent_args(role: str, scenario: str) -> list[str]:
    from common.scenario import load_scenario

    sc = load_scenario(scenario)
    if role == "roadside":
        if not sc.rsus:
            raise ConfigError(f"scenario {sc.name!r} has no roadside unit")
        return ["--id", sc.rsus[0].id, "--scenario", scenario]
    if role == "vehicle":
        if not sc.icvs:
            raise ConfigError(f"scenario {sc.name!r} has no ICV")
        return ["--id", sc.icvs[0].id, "--scenario", scenario]
    return ["--id", "cloud", "--scenario", scenario]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return child_env(env)


def measure_phases(role: str, args: list[str], t0_ns: int, timeout_s: float) -> dict[str, float]:
    """One fresh process: python, imports, scenario, core [s]."""
    spawn = time.time_ns()
    res = subprocess.run([sys.executable, "-c", _CHILD, AGENTS[role], *args, "--t0-ns", str(t0_ns)],
                         capture_output=True, text=True, timeout=timeout_s, env=_env())
    lines = res.stdout.strip().splitlines()
    if res.returncode != 0 or not lines:
        raise ConfigError(f"{role} agent did not start: {(res.stderr.strip().splitlines() or ['?'])[-1]}")
    d = json.loads(lines[-1])
    if "core_ns" not in d:
        raise ConfigError(f"{role} agent exited before it built its core (exit {d.get('rc')})")
    out = {"python": (d["first_ns"] - spawn) / 1e9, "imports": d["imports_ns"] / 1e9,
           "scenario": d["scenario_ns"] / 1e9, "core": d["core_ns"] / 1e9}
    out["start"] = sum(out.values())
    return out


class _Watcher:
    """A zenoh session that notes when each liveliness token of the site first appears."""

    def __init__(self, endpoint: str, site: str):
        from runtime.bus import ZenohBus, client_config

        self.seen: dict[str, int] = {}
        self.cv = threading.Condition()
        self.bus = ZenohBus(client_config([endpoint]))
        self.handle = self.bus.watch_alive(keys.all_alive(site), self._on)

    def _on(self, key: str, alive: bool) -> None:
        if alive:
            with self.cv:
                self.seen.setdefault(key, time.time_ns())
                self.cv.notify_all()

    def wait(self, key: str, timeout_s: float) -> int | None:
        with self.cv:
            self.cv.wait_for(lambda: key in self.seen, timeout_s)
            return self.seen.get(key)

    def close(self) -> None:
        self.handle.close()
        self.bus.close()


def measure_ready(role: str, args: list[str], endpoint: str, watcher: _Watcher, key: str,
                  timeout_s: float) -> float:
    """A real agent process: seconds from its start until its liveliness token is seen."""
    with watcher.cv:
        watcher.seen.pop(key, None)
    t0_ns = time.time_ns() + int((timeout_s + 30) * 1e9)  # far enough that the scenario never starts
    spawn = time.time_ns()
    proc = subprocess.Popen([sys.executable, "-m", AGENTS[role], *args, "--connect", endpoint, "--t0-ns", str(t0_ns)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=_env(), start_new_session=True)
    try:
        seen = watcher.wait(key, timeout_s)
        if seen is None:
            proc.kill()
            err = proc.communicate(timeout=10)[1].decode(errors="replace").strip().splitlines()
            raise ConfigError(f"{role} agent was not ready within {timeout_s:g} s"
                              + (f": {err[-1]}" if err else ""))
        return (seen - spawn) / 1e9
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)


class _Router:
    def __init__(self, tmp: str):
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        ready = os.path.join(tmp, "router-ready")
        self.proc = subprocess.Popen([sys.executable, "-m", "vrc.cli", "router", "--listen", self.endpoint,
                                      "--ready-file", ready], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, start_new_session=True, env=_env())
        deadline = time.monotonic() + 60
        while not os.path.exists(ready):
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.close()
                raise ConfigError("the router did not start")
            time.sleep(0.02)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def _summary(xs: list[float]) -> dict[str, float]:
    return {"median_s": round(statistics.median(xs), 4), "min_s": round(min(xs), 4), "max_s": round(max(xs), 4)}


def run(roles: list[str], scenario: str, repeat: int, ready: bool, timeout_s: float) -> dict:
    from common.scenario import load_scenario
    from vrc.launch import warm_bytecode

    site = load_scenario(scenario).site_id
    warm_bytecode()  # as vrc launch does before it starts the agents
    cal = calibration.measure()
    loop_before = cal["python_loop_s"]
    samples: dict[str, dict[str, list[float]]] = {r: {p: [] for p in PHASES} for r in roles}
    argv = {r: agent_args(r, scenario) for r in roles}
    with tempfile.TemporaryDirectory() as tmp:
        router = _Router(tmp) if ready else None
        watcher = None
        try:
            if router is not None:
                watcher = _Watcher(router.endpoint, site)
            for _ in range(repeat):
                for role in roles:  # interleaved, so a change of the machine's load spreads over every agent
                    t0_ns = time.time_ns() + 3_600_000_000_000
                    for phase, v in measure_phases(role, argv[role], t0_ns, timeout_s).items():
                        samples[role][phase].append(v)
                    if watcher is not None:
                        agent_id = argv[role][1]
                        key = keys.alive(site, ROLES[role], agent_id)
                        samples[role]["ready"].append(measure_ready(role, argv[role], router.endpoint, watcher,
                                                                    key, timeout_s))
        finally:
            if watcher is not None:
                watcher.close()
            if router is not None:
                router.close()
    loop_after = loop_seconds()
    loop_s = (loop_before + loop_after) / 2
    agents = {}
    for role in roles:
        agents[role] = {p: {**_summary(xs), "median_per_loop": round(statistics.median(xs) / loop_s, 3),
                            "samples_s": [round(x, 4) for x in xs]}
                        for p, xs in samples[role].items() if xs}
    return {"scenario": scenario, "repeat": repeat, "loop_3m_additions_s": {
        "before": round(loop_before, 4), "after": round(loop_after, 4), "mean": round(loop_s, 4)},
        "cpus": os.cpu_count(), "load_1min": round(os.getloadavg()[0], 2), "python": sys.version.split()[0],
        "bytecode": "warmed before the agents start, as vrc launch does", "site_cache": str(cache_dir() or "off"),
        "agents": agents, "calibration": cal}


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc bench startup", description=__doc__.strip().splitlines()[0],
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--agents", default=",".join(AGENTS), help="comma-separated: " + ", ".join(AGENTS))
    p.add_argument("--scenario", default="occluded-pedestrian", help="scenario file or built-in name")
    p.add_argument("--repeat", type=int, default=5, help="fresh processes per agent and phase")
    p.add_argument("--no-ready", action="store_true", help="skip the real agent run against a router")
    p.add_argument("--timeout", type=float, default=60.0, metavar="S", help="longest wait for one agent")
    p.add_argument("--out", default=None, metavar="FILE", help="JSON results (default: runs/bench-startup-<time>.json)")
    args = p.parse_args(argv)

    def body() -> int:
        roles = [r.strip() for r in args.agents.split(",") if r.strip()]
        bad = [r for r in roles if r not in AGENTS]
        if bad or not roles:
            raise ConfigError(f"--agents: unknown agent {', '.join(bad) or '(none)'} (have: {', '.join(AGENTS)})")
        if args.repeat < 1 or args.timeout <= 0:
            raise ConfigError("--repeat must be >= 1 and --timeout > 0")
        result = run(roles, args.scenario, args.repeat, not args.no_ready, args.timeout)
        out = calibration.out_path(args.out, "startup")
        out.write_text(json.dumps(result, indent=2))
        loop = result["loop_3m_additions_s"]
        print(f"agent start-up, scenario {args.scenario}, median of {args.repeat} fresh processes "
              f"(load {result['load_1min']} on {result['cpus']} CPUs)")
        print(f"machine: a CPython loop of 3 million additions takes {loop['mean']:.3f} s "
              f"(before {loop['before']:.3f} s, after {loop['after']:.3f} s)")
        print(calibration.line(result["calibration"]))
        print(f"site cache: {result['site_cache']}; bytecode: {result['bytecode']}")
        phases = [ph for ph in PHASES if any(ph in a for a in result["agents"].values())]
        print("| agent | " + " | ".join(f"{ph} s" for ph in phases) + " | start /loop |")
        print("|---|" + "---|" * (len(phases) + 1))
        for role, a in result["agents"].items():
            print(f"| {role} | " + " | ".join(f"{a[ph]['median_s']:.3f}" for ph in phases)
                  + f" | {a['start']['median_per_loop']:.2f} |")
        print("start = python + imports + scenario + core (import and site build); ready = a real process until "
              "its liveliness token is seen")
        print(f"wrote {out}")
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
