"""``vrc bench world``: can the world agent hold the 10 Hz grid? Its tick (move the ICVs,
one SUMO step of 0.1 s, read every vehicle and person, build the truth) timed over a run
of SUMO traffic, beside the machine's speed.

The scenario's flows are scaled so that every approach carries ``--per-hour`` vehicles an
hour (their shares kept) and its walks to ``--walks-per-hour`` pedestrians each; the world
core then ticks on the grid for ``--seconds`` of scenario time, without ICVs, every tick's
wall and CPU time (the thread's) measured around the call. Printed: p50, p99 and max over
the ticks after ``--warmup`` seconds, the most actors at once, and the ticks over the
100 ms budget; written: JSON to ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from collections import defaultdict

from common.scenario import load_scenario
from common.stats import percentile
from runtime.agentmain import ArgParser, guard
from vrc.bench import calibration

T0 = 1_700_000_000 * 1_000_000_000
GRID_NS = 100_000_000


def scaled(world, per_hour: float, walks_per_hour: float | None):
    """The world with every approach's flows scaled to ``per_hour`` (their shares kept)."""
    by_edge: dict[str, float] = defaultdict(float)
    for f in world.flows:
        by_edge[f.from_edge] += f.per_hour
    flows = tuple(dataclasses.replace(f, per_hour=min(3600.0, f.per_hour * per_hour / by_edge[f.from_edge]))
                  for f in world.flows if by_edge[f.from_edge] > 0)
    walks = world.walks if walks_per_hour is None else tuple(
        dataclasses.replace(w, per_hour=walks_per_hour) for w in world.walks)
    return dataclasses.replace(world, flows=flows, walks=walks, end_s=1e6)


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc bench world", description=__doc__.split("\n\n")[0],
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--scenario", default="sumo-crossing", help="a SUMO scenario (world = \"sumo\")")
    p.add_argument("--per-hour", type=float, default=600.0, help="vehicles an hour on every approach")
    p.add_argument("--walks-per-hour", type=float, default=None, help="pedestrians an hour per walk (default: as is)")
    p.add_argument("--seconds", type=float, default=120.0, help="scenario seconds to run")
    p.add_argument("--warmup", type=float, default=30.0, help="seconds not counted while the net fills")
    p.add_argument("--out", default=None, help="JSON file (default: runs/bench-world-<time>.json)")
    args = p.parse_args(argv)

    def body() -> int:
        from common.errors import ConfigError
        from world_agent.core import WorldCore
        from world_agent.sumo import SumoEngine

        sc = load_scenario(args.scenario)
        if sc.world is None:
            raise ConfigError(f"scenario {sc.name!r} has no SUMO world")
        world = scaled(sc.world, args.per_hour, args.walks_per_hour)
        cal = calibration.measure()
        engine = SumoEngine(world, getattr(sc.site, "net_centre", (0.0, 0.0)), seed=sc.seed)
        core = WorldCore(sc, T0, engine)
        wall, cpu, counts = [], [], []
        try:
            for k in range(int(round(args.seconds * 10))):
                w0, c0 = time.perf_counter(), time.thread_time()
                out = core.tick(T0 + k * GRID_NS)
                w1, c1 = time.perf_counter(), time.thread_time()
                if k >= args.warmup * 10:
                    wall.append((w1 - w0) * 1e3)
                    cpu.append((c1 - c0) * 1e3)
                counts.append(len(out[0][1].actors) if out else 0)
        finally:
            engine.close()
        n_veh = core.actor_ids - set(getattr(engine, "persons_seen", ()))
        res = {
            "scenario": sc.name, "per_hour_per_approach": args.per_hour, "seconds": args.seconds,
            "warmup_s": args.warmup, "ticks_measured": len(wall), "backend": engine.backend,
            "tick_wall_ms": {"p50": round(statistics.median(wall), 3), "p99": round(percentile(wall, 99), 3),
                             "max": round(max(wall), 3)} if wall else {},
            "tick_cpu_ms": {"p50": round(statistics.median(cpu), 3), "p99": round(percentile(cpu, 99), 3)}
            if cpu else {},
            "over_budget_ticks": sum(1 for x in wall if x > 100.0),
            "max_actors": max(counts) if counts else 0,
            "mean_actors_measured": round(statistics.mean(counts[int(args.warmup * 10):]), 1)
            if counts[int(args.warmup * 10):] else 0,
            "vehicles_seen": len(n_veh), "persons_seen": len(getattr(engine, "persons_seen", ())),
            "calibration": cal,
        }
        print(f"world tick over {len(wall)} ticks after {args.warmup:g} s ({engine.backend}, "
              f"{args.per_hour:g} veh/h per approach): wall p50 {res['tick_wall_ms'].get('p50')} / "
              f"p99 {res['tick_wall_ms'].get('p99')} / max {res['tick_wall_ms'].get('max')} ms, "
              f"CPU p50 {res['tick_cpu_ms'].get('p50')} ms; {res['over_budget_ticks']} over 100 ms")
        print(f"actors at once: max {res['max_actors']}, mean {res['mean_actors_measured']} "
              f"({res['vehicles_seen']} vehicles and {res['persons_seen']} persons in all)")
        path = calibration.out_path(args.out, "world")
        path.write_text(json.dumps(res, indent=2) + "\n", encoding="utf-8")
        calibration.report(cal, path)
        return 0

    return guard(body)
