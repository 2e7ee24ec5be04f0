"""``vrc deploy``: the configuration of a corridor on N hosts, a host per site and one for
the backbone, from its scenario.

    vrc deploy corridor -o deploy-out --backbone 10.0.0.1 --site x1=10.0.1.1 --site x2=10.0.2.1 ...

writes, per host, a folder: its zenoh router's config (``router.json5``: listens on port
7447 of every interface; a site's router links to the backbone's), a copy of the scenario,
and ``run.sh T0_NS`` that starts its router and its agents with that t0 (every host is given
the same t0, a few seconds ahead: ``date +%s%N``). A site's host runs its roadside units and
its cloud; the backbone's runs the vehicles (they drive from site to site), the referee and
a recorder of every site's traffic. Hosts without a ``--site`` are refused, as are sites
the scenario does not have; a single-site scenario is one site host and the backbone.
"""

from __future__ import annotations

import json
import shlex
import shutil
import sys
from pathlib import Path

from common import keys
from common.errors import ConfigError
from runtime.agentmain import ArgParser, guard

PORT = 7447


def router_config(connect: list[str]) -> dict:
    """A plain router: port 7447 on every interface, scouting off, linked to ``connect``."""
    return {"mode": "router", "listen": {"endpoints": [f"tcp/0.0.0.0:{PORT}"]},
            "connect": {"endpoints": connect},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tx": {"lease": 10000}}}}


def plan(sc, backbone: str, site_hosts: dict[str, str]) -> dict[str, dict]:
    """Host folder name -> {"router": its config, "agents": [(command, id), ...]}."""
    from vrc import roster

    sites = [s.site_id for s in sc.sites] or [sc.site_id]
    missing = [s for s in sites if s not in site_hosts]
    extra = [s for s in site_hosts if s not in sites]
    if missing or extra:
        raise ConfigError(f"--site: the scenario's sites are {', '.join(sites)}"
                          + (f"; no host for {', '.join(missing)}" if missing else "")
                          + (f"; it has no {', '.join(extra)}" if extra else ""))
    up = f"tcp/{backbone}:{PORT}"
    out: dict[str, dict] = {"backbone": {"router": router_config([]), "agents": []}}
    for s in sites:
        out[s] = {"router": router_config([up]), "agents": []}
    for role in roster.agents():
        for agent_id in role.ids(sc):
            if role.name in ("rsu", "cloud"):
                host = sc.part(agent_id).site_id if sc.sites else sites[0]
            else:
                host = "backbone"
            out[host]["agents"].append((role.command, agent_id))
    return out


def write(sc, out_dir: Path, backbone: str, site_hosts: dict[str, str]) -> dict[str, dict]:
    hosts = plan(sc, backbone, site_hosts)
    for name, h in hosts.items():
        d = out_dir / name
        d.mkdir(parents=True, exist_ok=True)
        (d / "router.json5").write_text(json.dumps(h["router"], indent=2) + "\n")
        shutil.copy(sc.source, d / "scenario.toml")
        for f in sc.data_files:
            shutil.copy(Path(sc.source).parent / f, d / f)
        here = f"tcp/127.0.0.1:{PORT}"
        lines = ["#!/bin/sh", f"# {name}: {'backbone' if name == 'backbone' else 'site ' + name} "
                 f"(host {backbone if name == 'backbone' else site_hosts[name]}); usage: ./run.sh T0_NS",
                 'set -e', 'cd "$(dirname "$0")"', 'T0="${1:?usage: ./run.sh T0_NS (the same on every host)}"',
                 "mkdir -p logs", "vrc router --config router.json5 > logs/router.log 2>&1 &", "ROUTER=$!", "sleep 1",
                 'PIDS=""']
        if name == "backbone":
            lines.append(f"vrc record -o traffic.mcap --connect {here} --site {sc.site_id} "
                         f"--key {shlex.quote(keys.everything())} > logs/recorder.log 2>&1 &")
            lines.append("RECORDER=$!")
        for command, agent_id in h["agents"]:
            lines.append(f"vrc {command} --id {shlex.quote(agent_id)} --scenario scenario.toml --connect {here} "
                         f'--t0-ns "$T0" --duration {sc.duration_s:g} --summary logs/{command}-{agent_id}.json '
                         f"> logs/{command}-{agent_id}.log 2>&1 &")
            lines.append('PIDS="$PIDS $!"')
        lines.append("wait $PIDS || echo \"an agent failed: see logs/\"  # each stops by itself after the duration")
        if name == "backbone":
            lines += ["kill -TERM $RECORDER; wait $RECORDER || true"]
        lines += ["kill -TERM $ROUTER; wait $ROUTER || true", ""]
        (d / "run.sh").write_text("\n".join(lines))
        (d / "run.sh").chmod(0o755)
    return hosts


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc deploy", description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", help="scenario file or built-in name (a corridor: [[sites]])")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="folder to write a sub-folder per host into")
    p.add_argument("--backbone", required=True, metavar="HOST", help="the backbone router's host (name or address)")
    p.add_argument("--site", action="append", default=[], metavar="SITE=HOST", help="a site's host (one per site)")
    args = p.parse_args(argv)

    def body() -> int:
        from common.scenario import load_scenario

        sc = load_scenario(args.scenario)
        site_hosts = {}
        for text in args.site:
            site, eq, host = text.partition("=")
            if not eq or not site or not host or any(c in host for c in " /"):
                raise ConfigError(f"--site {text!r}: expected SITE=HOST, e.g. x1=10.0.1.1")
            site_hosts[site] = host
        hosts = write(sc, Path(args.out), args.backbone, site_hosts)
        for name, h in hosts.items():
            print(f"{args.out}/{name}: router.json5, run.sh ({len(h['agents'])} agents)")
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
