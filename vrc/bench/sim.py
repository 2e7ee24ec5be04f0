"""``vrc bench sim``: how long ``vrc sim`` of a scenario takes, and each agent's tick
in it (the vehicle's above all), beside the machine's speed.

Each run is ``run_virtual`` of the scenario (the demo's 100 ms vehicle-cloud latency
by default), timed from the call to its return, as ``vrc sim`` prints ``wall_s``.
Every core's tick is timed with a monotonic clock around the call, and the referee's
work on each vehicle state around its ``on_message``. The figures are the median
over ``--runs`` runs of each run's median (p50), 90th percentile and mean. The referee
scores a vehicle's states in batches (``vrc.referee.BATCH_STATES``): most states only
wait for their batch, so its p50 is small and its mean is the figure to read.

Next to them, the machine's speed: the seconds a CPython loop of 3 million additions
takes (``loop_s``, before and after the runs, in a fresh interpreter), and the budgets
scaled to it: a vehicle tick p50 of 2 ms and a 20 s demo in 3 s on a machine where that
loop takes 1.06 s. The loop's CPU seconds (``loop_cpu_s``) are printed as well: where
the process is held back by a CPU quota rather than by a slower CPU, a short tick runs at
full speed between the pauses, and its p50 compares with the CPU seconds, not the wall
seconds (on an unshared machine the two are the same): each tick's CPU time is measured
too (the thread's), and the tick's budget is for its CPU p50 scaled by the loop's CPU
seconds, the wall time's by the loop's wall seconds.

Printed: the figures and the budgets; written: JSON to ``--out``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import statistics
import sys
import time
from collections import defaultdict
from datetime import UTC, datetime

from common.errors import ConfigError
from common.stats import percentile
from runtime.agentmain import ArgParser, guard
from vrc.bench import calibration
from vrc.bench.startup import loop_cpu_seconds

REF_LOOP_S = 1.06  # the 3-million-addition loop on the machine class the budgets are for
BUDGET_VEH_TICK_MS = 2.0
BUDGET_DEMO_S = 3.0  # for the 20 s demo


@contextlib.contextmanager
def timed_cores(samples: dict[str, list[float]]):
    """Time every core's tick (and the referee's on_message) into ``samples`` [ms]."""
    from cloud_agent.core import CloudCore
    from roadside_agent.core import RoadsideCore
    from vehicle_agent.core import VehicleCore
    from vrc.referee import RefereeCore

    patched = [(VehicleCore, "tick", "vehicle tick"), (RoadsideCore, "tick", "roadside tick"),
               (CloudCore, "tick", "cloud tick"), (RefereeCore, "on_message", "referee per state")]
    originals = [(cls, name, cls.__dict__[name]) for cls, name, _ in patched]

    def wrap(fn, label):
        def call(self, *args):
            t, c = time.perf_counter(), time.thread_time()
            try:
                return fn(self, *args)
            finally:
                samples[label].append((time.perf_counter() - t) * 1e3)
                samples[label + " cpu"].append((time.thread_time() - c) * 1e3)
        return call

    for cls, name, label in patched:
        setattr(cls, name, wrap(cls.__dict__[name], label))
    try:
        yield
    finally:
        for cls, name, fn in originals:
            setattr(cls, name, fn)


def one_run(sc, links, seed: int | None) -> dict:
    from vrc.sim import run_virtual

    samples: dict[str, list[float]] = defaultdict(list)
    with timed_cores(samples):
        t = time.perf_counter()
        res = run_virtual(sc, links=links, seed=seed)
        wall = time.perf_counter() - t
    ticks = {k: {"n": len(v), "p50_ms": percentile(v, 50), "p90_ms": percentile(v, 90), "max_ms": max(v),
                 "mean_ms": statistics.fmean(v), "cpu_p50_ms": percentile(samples[k + " cpu"], 50)}
             for k, v in samples.items() if v and not k.endswith(" cpu")}
    vehicles = {v.id: res.vehicle(v.id) for v in sc.icvs}
    return {"wall_s": wall, "ticks": ticks, "collided": any(v["collided"] for v in vehicles.values())}


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc bench sim", description=__doc__.split("\n\n")[0],
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("scenario", nargs="?", default="occluded-pedestrian", help="scenario file or built-in name")
    p.add_argument("--latency", default="100ms", help="vehicle-cloud latency, as vrc sim")
    p.add_argument("--seed", type=int, default=7, help="seed of the runs")
    p.add_argument("--runs", type=int, default=3, help="runs (the median of their figures is kept)")
    p.add_argument("--out", default=None, metavar="FILE", help="JSON results (default: runs/bench-sim-<UTC time>.json)")
    args = p.parse_args(argv)

    def body() -> int:
        from common.link import resolve_links
        from common.scenario import load_scenario

        if args.runs < 1:
            raise ConfigError("--runs must be >= 1")
        sc = load_scenario(args.scenario)
        links = resolve_links(sc.links, args.latency, 0.0, [], [])
        cal = calibration.measure()
        before = cal["python_loop_s"], cal["python_loop_cpu_s"]
        runs = [one_run(sc, links, args.seed) for _ in range(args.runs)]
        after = loop_cpu_seconds()
        loop_s, loop_cpu_s = (before[0] + after[0]) / 2, (before[1] + after[1]) / 2
        scale = loop_s / REF_LOOP_S
        wall = statistics.median(r["wall_s"] for r in runs)
        labels = [k for k in ("vehicle tick", "roadside tick", "cloud tick", "referee per state")
                  if all(k in r["ticks"] for r in runs)]
        ticks = {k: {f: statistics.median(r["ticks"][k][f] for r in runs)
                     for f in ("p50_ms", "p90_ms", "max_ms", "mean_ms", "cpu_p50_ms")} | {"n": runs[0]["ticks"][k]["n"]}
                 for k in labels}
        demo_budget = BUDGET_DEMO_S * sc.duration_s / 20.0 * scale
        veh = ticks.get("vehicle tick", {}).get("cpu_p50_ms")
        tick_budget = BUDGET_VEH_TICK_MS * loop_cpu_s / REF_LOOP_S  # CPU seconds against CPU seconds
        goals = {"vehicle_tick_cpu_p50_ms": {"budget_here": tick_budget, "measured": veh,
                                         "met": veh is not None and veh <= tick_budget},
                 "sim_wall_s": {"budget_here": demo_budget, "measured": wall, "met": wall <= demo_budget}}
        print(f"machine: a CPython loop of 3 million additions takes {loop_s:.3f} s ({loop_cpu_s:.3f} s of CPU; "
              f"the budgets are for {REF_LOOP_S} s: here they are x{scale:.2f})")
        print(f"vrc sim {args.scenario} --seed {args.seed} --latency {args.latency} ({sc.duration_s:g} s of scenario): "
              f"wall {wall:.3f} s, median of {args.runs} (min {min(r['wall_s'] for r in runs):.3f} s); "
              f"{wall / loop_s:.2f} loops")
        for k, v in ticks.items():
            print(f"  {k:<18} p50 {v['p50_ms']:7.3f} ms  p90 {v['p90_ms']:7.3f} ms  max {v['max_ms']:7.3f} ms  "
                  f"mean {v['mean_ms']:7.3f} ms  CPU p50 {v['cpu_p50_ms']:7.3f} ms ({v['n']} per run; "
                  f"{v['cpu_p50_ms'] / loop_cpu_s:.2f} ms per CPU loop-second)")
        for name, g in goals.items():
            meas = "n/a" if g["measured"] is None else f"{g['measured']:.3f}"
            print(f"budget {name}: {meas} against {g['budget_here']:.3f} on this machine: "
                  f"{'met' if g['met'] else 'missed'}")
        out = {"bench": "sim", "created_utc": datetime.now(UTC).isoformat(),
               "machine": {"platform": platform.platform(), "python": platform.python_version(),
                           "cpu_count": os.cpu_count(), "loop_s": loop_s, "loop_cpu_s": loop_cpu_s,
                           "loop_s_before_after": [before[0], after[0]]},
               "scenario": args.scenario, "latency": args.latency, "seed": args.seed, "runs": runs,
               "wall_s": wall, "ticks": ticks, "reference_loop_s": REF_LOOP_S, "goals": goals, "calibration": cal}
        path = calibration.out_path(args.out, "sim")
        path.write_text(json.dumps(out, indent=2))
        calibration.report(cal, path)
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
