"""``vrc bench e2e``: from a detection's measurement stamp at a roadside unit to the
vehicle holding the path that used it, over real processes with zero injected latency.

It runs ``vrc launch`` twice (the cloud on its periodic clock, then event-driven) and
reads the vehicle's path timing (see ``vehicle_agent/timing.py``): p50/p90 of the whole
and of its parts (roadside sensing + first hop, the wait for the cloud's cycle, the
cycle itself, the second hop). Writes JSON to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common.errors import VrcError
from common.keys import schema_for_key
from common.messages import RiskMap
from runtime.agentmain import ArgParser, guard
from vehicle_agent.timing import PARTS
from vrc.bench import calibration

GOAL_MS = 5.0  # everything but the wait, at p50


def run_one(cycle: str, duration: float, scenario: str, folder: Path) -> dict:
    res = subprocess.run([sys.executable, "-m", "vrc.cli", "launch", scenario, "--duration", str(duration),
                          "--no-record", "--cloud-cycle", cycle, "--out", str(folder), "--quiet"],
                         capture_output=True, text=True, timeout=duration + 180)
    if res.returncode != 0:
        raise VrcError(f"the {cycle} run failed: {res.stdout.strip()} {res.stderr.strip()}")
    s = json.loads((folder / "summary.json").read_text())
    timing = next(iter(s["vehicles"].values()))["path_timing"]
    if not timing.get("n"):
        raise VrcError(f"the {cycle} run produced no path timing")
    cloud = s["agents"]["cloud/cloud"]["summary"]
    wall = (cloud["stopped_ns"] - cloud["started_ns"]) / 1e9
    rate = sum(v for k, v in cloud["sent"].items() if schema_for_key(k) is RiskMap) / wall
    but_wait = timing["hop_rsu_cloud_p50_ms"] + timing["cycle_p50_ms"] + timing["hop_cloud_veh_p50_ms"]
    # how often the host let a roadside unit's tick run a quarter period late or more: an event-driven
    # cloud waits for the last unit's frame of an instant, so on a starved host its wait is theirs
    # and the vehicles' (their ticks at 20 Hz show a host that stalls every process now and then, as a
    # CPU quota spent before its period ends does, even where the units' ticks fall between the stalls)
    return {"cycle": cycle, **timing, "all_but_wait_p50_ms": round(but_wait, 3), "cloud_rate_hz": round(rate, 2),
            "units_ticks_late_share": _late_share(s, "rsu/", "/objects"),
            "vehicles_ticks_late_share": _late_share(s, "veh/", "/state")}


def _late_share(summary: dict, role: str, each_tick: str) -> float | None:
    """The share of the ticks of the ``role`` agents that ran a quarter period late or more, over
    the messages they send once a tick (the key ending ``each_tick``)."""
    agents = [a["summary"] for name, a in summary["agents"].items() if name.startswith(role) and a.get("summary")]
    ticks = sum(v for a in agents for k, v in a["sent"].items() if k.endswith(each_tick))
    late = sum(a.get("ticks_late", 0) for a in agents)
    return round(late / ticks, 3) if ticks else None


def table(rows: list[dict]) -> str:
    head = "| cloud cycle | " + " | ".join(f"{p} p50 / p90 [ms]" for p in PARTS) + " | n |\n"
    head += "| --- |" + " ---: |" * (len(PARTS) + 1)
    lines = [head]
    for r in rows:
        cells = " | ".join(f"{r[p + '_p50_ms']:.2f} / {r[p + '_p90_ms']:.2f}" for p in PARTS)
        lines.append(f"| {r['cycle']} | {cells} | {r['n']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc bench e2e", description="Detection-to-vehicle latency over real processes, the "
                  "cloud periodic and event-driven.", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--duration", type=float, default=10.0, help="scenario seconds per run")
    p.add_argument("--scenario", default="occluded-pedestrian")
    p.add_argument("--out", default=None, help="JSON file (default runs/bench-e2e-<time>.json)")
    args = p.parse_args(argv)

    def body() -> int:
        out = Path(args.out or f"runs/bench-e2e-{time.strftime('%Y%m%d-%H%M%S')}.json")
        out.parent.mkdir(parents=True, exist_ok=True)
        rows = []
        cal = calibration.measure()
        with tempfile.TemporaryDirectory() as tmp:
            for cycle in ("periodic", "event"):
                rows.append(run_one(cycle, args.duration, args.scenario, Path(tmp) / cycle))
                r = rows[-1]
                print(f"{cycle:<9} e2e p50 {r['e2e_p50_ms']:.2f} ms, wait p50 {r['wait_p50_ms']:.2f} ms, all but "
                      f"the wait {r['all_but_wait_p50_ms']:.2f} ms, cloud at {r['cloud_rate_hz']:.1f} Hz",
                      file=sys.stderr)
        result = {"bench": "e2e", "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]},
                  "injected_latency": "none", "goal_all_but_wait_p50_ms": GOAL_MS, "rows": rows,
                  "calibration": cal}
        out.write_text(json.dumps(result, indent=2))
        print(table(rows))
        calibration.report(cal, out)
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
