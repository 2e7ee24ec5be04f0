"""``vrc bench scale``: what a site costs as sites are added, in virtual time.

For each count of sites (1, 2, 4, 8 by default) a corridor of that many junctions 200 m
apart (as the built-in ``corridor``: two roadside units and a cloud per site), one ICV
starting in each site and driving east through the rest, run with ``vrc sim`` for
``--duration`` scenario seconds (by default 10 s: each ICV is then still in the site it
started in, so every site carries the same load whatever the count; the handover itself is
tested in ``tests/test_corridor.py``). Every core's tick and receive path is timed on the
thread's CPU clock and charged to its site (a vehicle to the vehicles), and every payload
sent is counted against the site of its key. Per site: the cloud's cycle (CPU per tick,
p50 and p99), its rate (frames per scenario second: in virtual time the schedule's, live
it is what the host keeps up with), the CPU of its units and cloud per scenario second,
and the bytes sent on its keys per second. The ratio is a site's CPU at N sites over its
CPU at the smallest count: flat (about 1) means the cost per site does not grow as sites
are added. The machine's speed (a CPython loop of 3 million additions) is beside the
figures; JSON goes to ``runs/bench-scale-<time>.json``.

``--live 1,2,3`` also runs ``vrc launch`` of corridors of those counts (real routers, a router
per site and the backbone, real processes) for ``--live-duration`` seconds: per site the share
of a core its units and cloud used while they ran (start-up left out), its cloud's rate as
recorded and CPU per cycle (receive path included), and the bytes per second its keys carried
to the backbone's recorder (what crossed the backbone router).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict

from common import keys
from common.errors import ConfigError
from common.geo import LocalFrame
from common.stats import percentile
from runtime.agentmain import ArgParser, guard
from vrc.bench import calibration

LAT0, LON0 = 31.2304, 121.4737
SPACING_M = 200.0
ARM_M = 87.0  # box half 13 m + 87 m: neighbours' arms meet half-way
LEAD_S = 1.0  # the agents run this long before t0 (vrc sim's lead): counted in the rates


def corridor_table(n: int, duration_s: float) -> dict:
    """A corridor scenario of ``n`` sites (a parsed TOML table)."""
    f = LocalFrame(LAT0, LON0)
    sites, icvs = [], []
    ids = [f"x{k + 1}" for k in range(n)]
    for k, sid in enumerate(ids):
        lat, lon = f.to_wgs84(SPACING_M * k, 0.0)
        sites.append({"id": sid, "arm_length_m": ARM_M, "origin": {"lat_deg": round(float(lat), 8),
                                                                    "lon_deg": round(float(lon), 8)},
                      "rsus": [{"id": f"{sid}-rsu-1", "x_m": -16.0, "y_m": -10.0, "heading_deg": 60.0,
                                "range_m": 70.0, "fov_deg": 140.0},
                               {"id": f"{sid}-rsu-2", "x_m": 16.0, "y_m": 10.0, "heading_deg": 240.0,
                                "range_m": 70.0, "fov_deg": 140.0}]})
        icvs.append({"id": f"icv-{k + 1}", "sites": ids[k:], "approach": "W", "maneuver": "straight", "lane": 0,
                     "start_distance_m": 30.0, "speed_mps": 10.0, "cruise_speed_mps": 10.0})
    return {"name": f"corridor-{n}", "duration_s": duration_s, "seed": 11,
            "cloud": {"plausibility": {"site_margin_m": 100.0}}, "sites": sites, "icvs": icvs}


def one(n: int, duration_s: float) -> dict:
    from common.scenario import parse_scenario
    from vrc.sim import run_virtual

    sc = parse_scenario(corridor_table(n, duration_s), where=f"corridor-{n}")
    for s in sc.sites:
        s.site  # noqa: B018 - each site's lattice built before the clock starts
    cpu: dict[str, float] = defaultdict(float)  # site (or "vehicles") -> CPU seconds
    cloud_ms: dict[str, list[float]] = defaultdict(list)
    from runtime.runner import AgentRunner

    start = AgentRunner.start
    cores: list = []

    def timed(core):
        where = "vehicles" if core.role == "veh" else ("referee" if core.role == "referee" else core.site)
        for name in ("tick", "on_message"):
            fn = getattr(core, name)

            def call(*a, fn=fn, name=name):
                c = time.thread_time()
                try:
                    return fn(*a)
                finally:
                    d = time.thread_time() - c
                    cpu[where] += d
                    if name == "tick" and core.role == "cloud":
                        cloud_ms[core.site].append(d * 1e3)
            setattr(core, name, call)

    def start_timed(self):
        if self.core not in cores:
            cores.append(self.core)
            timed(self.core)
        return start(self)

    AgentRunner.start = start_timed
    try:
        t, c = time.perf_counter(), time.process_time()
        res = run_virtual(sc, record=True, lead_s=LEAD_S)
        wall, proc_cpu = time.perf_counter() - t, time.process_time() - c
    finally:
        AgentRunner.start = start
    sent_bytes: dict[str, int] = defaultdict(int)
    for _now, key, payload in res.published:
        k = keys.parse(key)
        if k is not None:
            sent_bytes[k.site] += len(payload)
    span = duration_s + LEAD_S
    frames = {s.site_id: res.runners[f"cloud/{s.site_id}"].core.frames for s in sc.sites}
    per_site = {s.site_id: {"cloud_cycle_p50_ms": round(percentile(cloud_ms[s.site_id], 50), 3),
                            "cloud_cycle_p99_ms": round(percentile(cloud_ms[s.site_id], 99), 3),
                            "cloud_rate_hz": round(frames[s.site_id] / span, 2),
                            "cpu_ms_per_s": round(cpu[s.site_id] / span * 1e3, 2),
                            "bytes_per_s": round(sent_bytes[s.site_id] / span)} for s in sc.sites}
    coop = all(len(res.vehicle(v.id)["mode_timeline"]) == 1 and res.vehicle(v.id)["final_mode"] == "cooperative"
               for v in sc.icvs)
    return {"sites": n, "wall_s": round(wall, 3), "process_cpu_s": round(proc_cpu, 3), "per_site": per_site,
            "site_cpu_ms_per_s_mean": round(statistics.fmean(v["cpu_ms_per_s"] for v in per_site.values()), 2),
            "cloud_cycle_p50_ms_mean": round(statistics.fmean(v["cloud_cycle_p50_ms"] for v in per_site.values()), 3),
            "cloud_cycle_p99_ms_max": max(v["cloud_cycle_p99_ms"] for v in per_site.values()),
            "bytes_per_site_per_s_mean": round(statistics.fmean(v["bytes_per_s"] for v in per_site.values())),
            "vehicles_cpu_ms_per_s": round(cpu["vehicles"] / span * 1e3, 2),
            "vehicle_cpu_ms_per_s_each": round(cpu["vehicles"] / span * 1e3 / len(sc.icvs), 2),
            "referee_cpu_ms_per_s": round(cpu["referee"] / span * 1e3, 2),
            "all_cooperative": coop}


def _toml(v) -> str:
    """A value of a corridor table in TOML (inline tables and arrays)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return "{ " + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + " }"


def corridor_toml(n: int, duration_s: float) -> str:
    t = corridor_table(n, duration_s)
    lines = [f"{k} = {_toml(t[k])}" for k in ("name", "duration_s", "seed")]
    lines += ["", "[cloud.plausibility]", f"site_margin_m = {t['cloud']['plausibility']['site_margin_m']!r}"]
    for table in ("sites", "icvs"):
        for item in t[table]:
            lines += ["", f"[[{table}]]"] + [f"{k} = {_toml(v)}" for k, v in item.items()]
    return "\n".join(lines) + "\n"


def one_live(n: int, duration_s: float, folder) -> dict:
    """``vrc launch`` of a corridor of ``n`` sites: per site its agents' CPU while they ran (start-up
    left out), its cloud's rate and CPU per cycle, and the bytes its keys carried to the backbone's
    recorder per second."""
    import json
    import subprocess

    from vrc.tools.info import file_info

    toml = folder / f"corridor-{n}.toml"
    toml.write_text(corridor_toml(n, duration_s))
    out = folder / f"run-{n}"
    res = subprocess.run([sys.executable, "-m", "vrc.cli", "launch", str(toml), "--out", str(out), "--quiet"],
                         capture_output=True, text=True, timeout=120 + 10 * duration_s * n)
    if res.returncode != 0:
        raise RuntimeError(f"vrc launch of {n} sites failed ({res.returncode}): {res.stderr.strip()[-300:]}")
    summary = json.loads((out / "summary.json").read_text())
    info = file_info(out / "traffic.mcap")
    per_site = {}
    for k in range(n):
        site = f"x{k + 1}"
        busy, frames, cloud_cpu = 0.0, 0, 0.0
        for a in summary["agents"].values():
            for sm in a["summaries"]:
                if sm.get("site") != site or sm.get("role") not in ("rsu", "cloud"):
                    continue
                ran = sm["cpu_s"] - sm.get("cpu_ready_s", 0.0)
                busy += ran / max((sm["stopped_ns"] - sm["ready_ns"]) / 1e9, 1e-9)
                if sm["role"] == "cloud":
                    frames, cloud_cpu = sm["core"]["frames"], ran
        risk = info["topics"].get(keys.cloud_risk(site), {})
        flowing = 0.0  # each of its topics' bytes over the time it flowed (not the recorder's start-up)
        for topic, t in info["topics"].items():
            parsed = keys.parse(topic)
            span = (t["last_ns"] - t["first_ns"]) / 1e9
            if parsed is not None and parsed.site == site and span > 0:
                flowing += t["bytes"] / span
        per_site[site] = {"cpu_share": round(busy, 4), "cloud_rate_hz": risk.get("rate_hz"),
                          "cloud_cpu_per_cycle_ms": round(cloud_cpu / frames * 1e3, 3) if frames else None,
                          "bytes_per_s": round(flowing)}
    return {"sites": n, "wall_s": summary["wall_s"], "ok": summary["ok"], "per_site": per_site,
            "cpu_share_per_site_mean": round(statistics.fmean(v["cpu_share"] for v in per_site.values()), 4),
            "bytes_per_site_per_s_mean": round(statistics.fmean(v["bytes_per_s"] or 0 for v in per_site.values()))}


def _site_counts(flag: str, text: str, most: int, example: str) -> list[int]:
    """``text`` as a list of site counts, each from 1 to ``most``, or a ConfigError naming ``flag``."""
    try:
        counts = [int(x) for x in text.split(",")]
    except ValueError:
        raise ConfigError(f"{flag} {text!r}: expected counts like {example}") from None
    if not counts or any(not 1 <= n <= most for n in counts):
        raise ConfigError(f"{flag} {text!r}: each count from 1 to {most}")
    return counts


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc bench scale", description=__doc__.split("\n\n")[0],
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--sites", default="1,2,4,8", help="the counts of sites, comma-separated")
    p.add_argument("--duration", type=float, default=10.0, help="scenario seconds per run")
    p.add_argument("--out", default=None, metavar="FILE", help="JSON results (default: runs/bench-scale-<time>.json)")
    p.add_argument("--live", default=None, metavar="COUNTS",
                   help="also run vrc launch of corridors of these counts of sites (e.g. 1,2,3), each for "
                        "--live-duration scenario seconds: real routers and processes")
    p.add_argument("--live-duration", type=float, default=8.0, help="scenario seconds of each live run")
    args = p.parse_args(argv)

    def body() -> int:
        import json
        from pathlib import Path

        counts = _site_counts("--sites", args.sites, 64, "1,2,4,8")
        if not 1.0 <= args.duration <= 600.0:
            raise ConfigError(f"--duration {args.duration}: from 1 to 600 scenario seconds")
        live_counts = _site_counts("--live", args.live, 8, "1,2,3") if args.live else []
        cal = calibration.measure()
        loop_s, loop_cpu_s = cal["python_loop_s"], cal["python_loop_cpu_s"]
        rows = [one(n, args.duration) for n in counts]
        base = rows[0]["site_cpu_ms_per_s_mean"]
        for r in rows:
            r["site_cpu_ratio"] = round(r["site_cpu_ms_per_s_mean"] / base, 3) if base else None
        print(f"machine: a CPython loop of 3 million additions takes {loop_s:.3f} s ({loop_cpu_s:.3f} s of CPU)")
        print(f"virtual time, {args.duration:g} s of scenario per run; per site: 2 roadside units and a cloud")
        print(f"{'sites':>5} {'wall s':>7} {'cloud Hz':>8} {'cycle p50':>9} {'p99 max':>8} {'CPU/site':>9} "
              f"{'ratio':>6} {'kB/s/site':>9} {'veh each':>8} {'coop':>5}")
        for r in rows:
            rate = statistics.fmean(v["cloud_rate_hz"] for v in r["per_site"].values())
            print(f"{r['sites']:>5} {r['wall_s']:>7.2f} {rate:>8.1f} {r['cloud_cycle_p50_ms_mean']:>7.2f}ms "
                  f"{r['cloud_cycle_p99_ms_max']:>6.2f}ms {r['site_cpu_ms_per_s_mean']:>6.1f}ms/s "
                  f"{r['site_cpu_ratio']:>6.2f} {r['bytes_per_site_per_s_mean'] / 1e3:>9.1f} "
                  f"{r['vehicle_cpu_ms_per_s_each']:>5.1f}ms/s {'yes' if r['all_cooperative'] else 'no':>5}")
        live = []
        if live_counts:
            import tempfile

            with tempfile.TemporaryDirectory() as tmp:
                try:
                    live = [one_live(n, args.live_duration, Path(tmp)) for n in live_counts]
                except RuntimeError as exc:
                    print(f"Error: {exc}", file=sys.stderr)
                    return 1
            base_live = live[0]["cpu_share_per_site_mean"]
            print(f"live (vrc launch, {args.live_duration:g} s of scenario; a router per site and the backbone):")
            print(f"{'sites':>5} {'wall s':>7} {'cloud Hz':>8} {'CPU/cycle':>9} {'CPU/site':>9} {'ratio':>6} "
                  f"{'kB/s/site':>9} {'ok':>4}")
            for r in live:
                r["cpu_share_ratio"] = round(r["cpu_share_per_site_mean"] / base_live, 3) if base_live else None
                rates = [v["cloud_rate_hz"] for v in r["per_site"].values() if v["cloud_rate_hz"]]
                cyc = [v["cloud_cpu_per_cycle_ms"] for v in r["per_site"].values() if v["cloud_cpu_per_cycle_ms"]]
                print(f"{r['sites']:>5} {r['wall_s']:>7.1f} {statistics.fmean(rates) if rates else 0:>8.2f} "
                      f"{statistics.fmean(cyc) if cyc else 0:>7.2f}ms {100 * r['cpu_share_per_site_mean']:>7.1f}% "
                      f"{r['cpu_share_ratio']:>6.2f} {r['bytes_per_site_per_s_mean'] / 1e3:>9.1f} "
                      f"{'yes' if r['ok'] else 'no':>4}")
        out = calibration.out_path(args.out, "scale")
        out.write_text(json.dumps({"machine": {"loop_s": loop_s, "loop_cpu_seconds": loop_cpu_s}, "calibration": cal,
                                   "duration_s": args.duration, "rows": rows, "live": live}, indent=2))
        calibration.report(cal, out)
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
