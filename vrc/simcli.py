"""``vrc sim``: a scenario in virtual time, in one process (fast, exactly repeatable)."""

from __future__ import annotations

import argparse
import json
import sys
import time

from common.link import resolve_links
from common.scenario import load_scenario
from runtime.agentmain import ArgParser, guard
from vrc.sim import run_virtual


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc sim", description="Run a scenario in virtual time (in-process bus, same cores and "
                  "link impairment as a live run) and print each vehicle's summary, with the referee's verdict on it "
                  "(collided, collisions, min_gap_m, min_gap_pedestrians_m), as JSON.",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("scenario", nargs="?", default="occluded-pedestrian", help="scenario file or built-in name")
    p.add_argument("--latency", default="100ms", help="vehicle-cloud latency: '100ms' or '50-500ms'; '0' for none")
    p.add_argument("--drop", type=float, default=0.0, help="vehicle-cloud drop probability")
    p.add_argument("--link", action="append", default=[], metavar="'SND->RCV: SPEC'", help="one link's impairment")
    p.add_argument("--outage", action="append", default=[], metavar="'SND->RCV: T1-T2'", help="a link outage window")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the scenario's)")
    p.add_argument("--duration", type=float, default=None, help="scenario seconds (default: the scenario's)")
    p.add_argument("--kill-cloud-at", type=float, default=None, metavar="S", help="remove the cloud agent at time S")
    args = p.parse_args(argv)

    def body() -> int:
        sc = load_scenario(args.scenario)
        links = resolve_links(sc.links, args.latency, args.drop, args.link, args.outage)
        t = time.perf_counter()
        res = run_virtual(sc, links=links, seed=args.seed, duration_s=args.duration, kill_cloud_at_s=args.kill_cloud_at)
        wall = time.perf_counter() - t
        out = {"wall_s": round(wall, 2), "links": {k: v.describe() for k, v in links.items()},
               "link_stats": {k: r.links.stats() for k, r in res.runners.items() if r.links.links},
               "vehicles": {v.id: res.vehicle(v.id) for v in sc.icvs},
               "agents": {k: r.counts()["sent_total"] for k, r in res.runners.items()}}
        print(json.dumps(out, indent=2))
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
