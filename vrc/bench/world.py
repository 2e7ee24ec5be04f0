"""``vrc bench world``: can the world agent hold the 10 Hz grid? Its tick (move the ICVs,
one SUMO step of 0.1 s, read every vehicle and person, build the truth) timed over a run
of SUMO traffic, beside the machine's speed.

The scenario is a SUMO scenario, or ``sumo-bench-grid``, the bench's own: a 3 x 3 grid of
signalised junctions that holds some 250 vehicles and 80 pedestrians at once (the
sumo-crossing junction's 60 m arms hold about 50 actors). With ``--per-hour`` its flows are
scaled so that every approach carries so many vehicles an hour (their shares kept), with
``--walks-per-hour`` its walks to so many pedestrians each (the grid's pedestrians come from
its routes file, which stays as it is); the world core then ticks on the grid for
``--seconds`` of scenario time, without ICVs, every tick's wall and CPU time (the thread's)
measured around the call, and the CPU time of its stages (the ICVs, SUMO's step, reading
SUMO, building the truth) inside it. Printed: p50, p99 and max over the ticks
after ``--warmup`` seconds, the most vehicles and persons at once, and the ticks over the
100 ms budget; written: JSON to ``--out``.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time
from collections import defaultdict
from importlib import resources

from common.scenario import load_scenario
from common.stats import percentile
from runtime.agentmain import ArgParser, guard
from vrc.bench import calibration

T0 = 1_700_000_000 * 1_000_000_000
GRID_NS = 100_000_000
BUDGET_MS = 100.0
# the bench's own scenarios (common/scenarios/<name>.toml, not built-ins to run) and their
# (seconds, warmup): the grid fills in some 100 s
BENCH_SCENARIOS = {"sumo-bench-grid": (300.0, 120.0)}
DEFAULT_RUN = (120.0, 30.0)


def bench_scenario(name: str):
    """A scenario by name: the bench's own, else a built-in or a file."""
    if name in BENCH_SCENARIOS:
        return load_scenario(str(resources.files("common") / "scenarios" / f"{name}.toml"))
    return load_scenario(name)


class _Timed:
    """An engine whose reads (its actors and signals) are timed, in CPU seconds of the thread."""

    def __init__(self, engine):
        self._engine = engine
        self.read_s = 0.0

    def __getattr__(self, name):
        return getattr(self._engine, name)

    def _read(self, what):
        c = time.thread_time()
        try:
            return what()
        finally:
            self.read_s += time.thread_time() - c

    def actors(self):
        return self._read(self._engine.actors)

    def signals(self):
        return self._read(self._engine.signals)


def scaled(world, per_hour: float | None, walks_per_hour: float | None, end_s: float):
    """The world with every approach's flows scaled to ``per_hour`` (their shares kept; None:
    as they are) and its walks to ``walks_per_hour`` each, ending at ``end_s`` (SUMO makes a
    walk's pedestrians whole when it loads, so a far end costs seconds at the start)."""
    flows = world.flows
    if per_hour is not None:
        by_edge: dict[str, float] = defaultdict(float)
        for f in world.flows:
            by_edge[f.from_edge] += f.per_hour
        flows = tuple(dataclasses.replace(f, per_hour=min(3600.0, f.per_hour * per_hour / by_edge[f.from_edge]))
                      for f in world.flows if by_edge[f.from_edge] > 0)
    walks = world.walks if walks_per_hour is None else tuple(
        dataclasses.replace(w, per_hour=walks_per_hour) for w in world.walks)
    return dataclasses.replace(world, flows=flows, walks=walks, end_s=end_s)


def _figures(xs: list[float]) -> dict:
    return {"p50": round(statistics.median(xs), 3), "p99": round(percentile(xs, 99), 3),
            "max": round(max(xs), 3)} if xs else {}


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc bench world", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="sumo-crossing",
                   help=f"a SUMO scenario (world = \"sumo\"), or the bench's own: {', '.join(BENCH_SCENARIOS)} "
                        "(default: sumo-crossing)")
    p.add_argument("--per-hour", type=float, default=None,
                   help="vehicles an hour on every approach (default: the scenario's flows as they are)")
    p.add_argument("--walks-per-hour", type=float, default=None,
                   help="pedestrians an hour per walk (default: as they are)")
    p.add_argument("--seconds", type=float, default=None,
                   help=f"scenario seconds to run (default: {DEFAULT_RUN[0]:g}; sumo-bench-grid: "
                        f"{BENCH_SCENARIOS['sumo-bench-grid'][0]:g})")
    p.add_argument("--warmup", type=float, default=None,
                   help=f"seconds not counted while the net fills (default: {DEFAULT_RUN[1]:g}; sumo-bench-grid: "
                        f"{BENCH_SCENARIOS['sumo-bench-grid'][1]:g})")
    p.add_argument("--out", default=None, help="JSON file (default: runs/bench-world-<time>.json)")
    args = p.parse_args(argv)
    seconds, warmup = BENCH_SCENARIOS.get(args.scenario, DEFAULT_RUN)
    seconds = seconds if args.seconds is None else args.seconds
    warmup = warmup if args.warmup is None else args.warmup
    if not 0.1 <= seconds <= 3600.0:
        p.error(f"--seconds: expected 0.1 to 3600, got {seconds:g}")
    if not 0.0 <= warmup < seconds:
        p.error(f"--warmup: expected 0 or more and less than --seconds ({seconds:g}), got {warmup:g}")
    for name in ("per_hour", "walks_per_hour"):
        v = getattr(args, name)
        if v is not None and not 0.0 <= v <= 3600.0:
            p.error(f"--{name.replace('_', '-')}: expected 0 to 3600, got {v:g}")

    def body() -> int:
        from common.errors import ConfigError
        from world_agent.core import WorldCore
        from world_agent.sumo import SumoEngine

        sc = bench_scenario(args.scenario)
        if sc.world is None:
            raise ConfigError(f"scenario {sc.name!r} has no SUMO world")
        world = scaled(sc.world, args.per_hour, args.walks_per_hour, seconds)
        cal = calibration.measure()
        engine = SumoEngine(world, getattr(sc.site, "net_centre", (0.0, 0.0)), seed=sc.seed)
        timed = _Timed(engine)
        core = WorldCore(sc, T0, timed)
        core.stages.timer = time.thread_time  # as a live runner times them (it, on the wall clock)
        n_ticks, first = int(round(seconds * 10)), int(round(warmup * 10))
        wall, cpu, n_veh, n_per = [], [], [], []
        stages: dict[str, list[float]] = defaultdict(list)
        try:
            for k in range(n_ticks):
                timed.read_s = 0.0
                w0, c0 = time.perf_counter(), time.thread_time()
                out = core.tick(T0 + k * GRID_NS)
                w1, c1 = time.perf_counter(), time.thread_time()
                actors = out[0][1].actors if out else []
                persons = sum(1 for a in actors if a.cls == "pedestrian")
                n_veh.append(len(actors) - persons)
                n_per.append(persons)
                if k >= first:
                    wall.append((w1 - w0) * 1e3)
                    cpu.append((c1 - c0) * 1e3)
                    last = {name: ms[-1] for name, ms in core.stages.last_second_ms().items() if ms}
                    read = timed.read_s * 1e3
                    stages["icvs"].append(last.get("icvs", 0.0))
                    stages["sumo_step"].append(last.get("step", 0.0))
                    stages["sumo_read"].append(read)
                    stages["truth_build"].append(max(0.0, last.get("truth", 0.0) - read))
        finally:
            engine.close()
        persons_seen = set(getattr(engine, "persons_seen", ()))
        measured = slice(first, None)

        def at_once(xs: list[int]) -> dict:
            xs_m = xs[measured]
            return {"max": max(xs) if xs else 0, "min_measured": min(xs_m) if xs_m else 0,
                    "mean_measured": round(statistics.mean(xs_m), 1) if xs_m else 0}

        res = {
            "scenario": sc.name, "per_hour_per_approach": args.per_hour, "walks_per_hour": args.walks_per_hour,
            "seconds": seconds, "warmup_s": warmup, "ticks_measured": len(wall), "backend": engine.backend,
            "tick_wall_ms": _figures(wall), "tick_cpu_ms": _figures(cpu),
            "stage_cpu_ms": {name: _figures(xs) | {"mean": round(statistics.mean(xs), 3)}
                             for name, xs in stages.items()},
            "over_budget_ticks": sum(1 for x in wall if x > BUDGET_MS),
            "vehicles_at_once": at_once(n_veh), "persons_at_once": at_once(n_per),
            "max_actors": max(v + q for v, q in zip(n_veh, n_per)) if n_veh else 0,
            "vehicles_seen": len(core.actor_ids - persons_seen), "persons_seen": len(persons_seen),
            "calibration": cal,
        }
        tw, tc, va, pa = res["tick_wall_ms"], res["tick_cpu_ms"], res["vehicles_at_once"], res["persons_at_once"]
        flows = "flows as they are" if args.per_hour is None else f"{args.per_hour:g} veh/h per approach"
        print(f"{sc.name}: world tick over {len(wall)} ticks after {warmup:g} s ({engine.backend}, {flows}): "
              f"wall p50 {tw.get('p50')} / p99 {tw.get('p99')} / max {tw.get('max')} ms, "
              f"CPU p50 {tc.get('p50')} / p99 {tc.get('p99')} / max {tc.get('max')} ms; "
              f"{res['over_budget_ticks']} over {BUDGET_MS:g} ms")
        print("stages, CPU mean ms: " + ", ".join(f"{name} {f['mean']}" for name, f in res["stage_cpu_ms"].items()))
        print(f"at once: vehicles max {va['max']} (measured: min {va['min_measured']}, mean {va['mean_measured']}), "
              f"persons max {pa['max']} (measured: min {pa['min_measured']}, mean {pa['mean_measured']}); "
              f"{res['vehicles_seen']} vehicles and {res['persons_seen']} persons in all")
        path = calibration.out_path(args.out, "world")
        path.write_text(json.dumps(res, indent=2) + "\n", encoding="utf-8")
        calibration.report(cal, path)
        return 0

    return guard(body)
