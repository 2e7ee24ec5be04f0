"""``vrc bench risk``: time to evaluate one RiskOcc frame against the number of
anchors (1e3 to 1e6) and of dynamic objects (10 to 1e4), the literal reference of
Algorithm 1 (loops, ``tests/reference_risk.py``) beside the fast one where it
finishes within a budget, and the two on the built-in intersection.

Synthetic scenes: anchors on a 1.9 m square grid (N of them, a square of side
1.9 sqrt(N) m), objects uniform over it, classes, sizes, headings and speeds (0 to
15 m/s, one in three at rest) at random from a fixed seed. The anchor index is built
once per scene (timed apart, as the paper's "anchor network construction"); the
frame time is the median of ``--repeat`` calls of ``compute_risk``. The reference
runs once per scene, only where its estimated time (from its measured cost per
anchor-point pair) is within ``--ref-budget-s``.

Printed: the scaling table and the goals; written: JSON to ``--out`` and a log-log
PNG beside it (needs matplotlib: ``pip install -e '.[bench]'``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from cloud_agent.risk import DEFAULT_CLASS_WEIGHTS, AnchorIndex, Hazard, RiskConfig, compute_risk, static_layer
from common.errors import ConfigError
from common.scenario import load_scenario
from runtime.agentmain import ArgParser, guard
from vrc.bench import calibration

SIZES = {"pedestrian": (0.6, 0.6), "cyclist": (1.8, 0.6), "car": (4.5, 1.8), "truck": (10.0, 2.5),
         "bus": (12.0, 2.5), "unknown": (1.0, 1.0)}
GOAL_1E6_MS = 100.0
GOAL_SPEEDUP = 100.0


def load_reference():
    """The literal Algorithm 1 from the source tree's tests, or None when not there
    (an installed copy has no tests)."""
    path = Path(__file__).resolve().parents[2] / "tests" / "reference_risk.py"
    if not path.exists():
        return None
    spec = importlib.util.spec_from_file_location("reference_risk", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.reference_risk


def scene(n_anchors: int, n_objects: int, seed: int):
    side = int(round(math.sqrt(n_anchors)))
    g = np.arange(side) * 1.9
    anchors = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    rng = np.random.default_rng(seed)
    classes = sorted(SIZES)
    hazards = []
    for _ in range(n_objects):
        cls = classes[int(rng.integers(len(classes)))]
        speed = 0.0 if rng.random() < 1 / 3 else float(rng.uniform(0.0, 15.0))
        hazards.append(Hazard(*rng.uniform(0.0, g[-1], 2), float(rng.uniform(-math.pi, math.pi)), speed,
                              *SIZES[cls], cls))
    return anchors, hazards


def time_fast(index, hazards, static, cfg, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        compute_risk(index, hazards, static, cfg)
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def time_reference(ref, anchors, hazards, statics, cfg) -> float:
    t = time.perf_counter()
    ref(anchors.tolist(), hazards, statics, class_weights=cfg.class_weights, static_weights=cfg.static_weights,
        profile=cfg.profile, dyn_radius=cfg.dyn_radius_m, static_radius=cfg.static_radius_m, horizon=cfg.horizon_s,
        spacing=cfg.point_spacing_m)
    return time.perf_counter() - t


def n_points(hazards, spacing: float) -> int:
    return sum(max(1, math.ceil(h.length_m / spacing - 1e-9)) * max(1, math.ceil(h.width_m / spacing - 1e-9))
               for h in hazards)


def builtin(ref, cfg: RiskConfig, repeat: int, times_s=(2.0, 6.3, 9.0)) -> dict:
    """The built-in intersection: its anchors, its static layer, its actors (ground
    truth at a few times of the scenario) as the hazards."""
    sc = load_scenario("occluded-pedestrian")
    site = sc.site
    index = AnchorIndex(site.anchors)
    static = static_layer(index, site.static, cfg)
    rows = []
    for t in times_s:
        hz = [Hazard(a.x, a.y, a.yaw, a.speed, a.length, a.width, a.cls) for a in sc.truth(t)]
        fast = time_fast(index, hz, static, cfg, max(repeat, 20))
        row = {"t_s": t, "objects": len(hz), "fast_ms": 1e3 * fast}
        if ref is not None:
            # the reference loops over the static factors too; the fast model adds its
            # precomputed layer: compare both with and without them
            dyn = time_reference(ref, site.anchors, hz, [], cfg)
            full = time_reference(ref, site.anchors, hz, site.static, cfg)
            row.update(reference_dynamic_ms=1e3 * dyn, reference_with_static_ms=1e3 * full,
                       speedup_vs_dynamic=dyn / fast, speedup_vs_with_static=full / fast)
        rows.append(row)
    out = {"anchors": site.n_anchors, "frames": rows}
    if ref is not None:
        out["speedup_min"] = min(r["speedup_vs_dynamic"] for r in rows)
    return out


def plot(rows: list[dict], path: Path) -> str | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return "matplotlib is not installed (pip install -e '.[bench]'): no PNG"
    fig, ax = plt.subplots(figsize=(7, 5))
    for i, m in enumerate(sorted({r["objects"] for r in rows})):
        sub = sorted((r for r in rows if r["objects"] == m), key=lambda r: r["anchors"])
        color = f"C{i}"
        ax.plot([r["anchors"] for r in sub], [r["fast_ms"] for r in sub], "o-", color=color, label=f"fast, {m} objects")
        ref = [r for r in sub if r.get("reference_ms") is not None]
        if ref:
            ax.plot([r["anchors"] for r in ref], [r["reference_ms"] for r in ref], "s--", color=color,
                    label=f"reference, {m} objects")
    ax.axhline(GOAL_1E6_MS, color="grey", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("anchors")
    ax.set_ylabel("time per frame [ms]")
    ax.set_title("RiskOcc risk evaluation, one core")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return None


def table(rows: list[dict]) -> str:
    anchors = sorted({r["anchors"] for r in rows})
    objects = sorted({r["objects"] for r in rows})
    cell = {(r["anchors"], r["objects"]): r for r in rows}
    head = "| anchors \\ objects | " + " | ".join(f"{m:g}" for m in objects) + " |"
    out = [head, "| ---: |" + " ---: |" * len(objects)]
    for n in anchors:
        parts = []
        for m in objects:
            r = cell.get((n, m))
            if r is None:
                parts.append("-")
                continue
            txt = f"{r['fast_ms']:.3g}"
            if r.get("reference_ms") is not None:
                txt += f" (ref {r['reference_ms']:.3g})"
            parts.append(txt)
        out.append(f"| {n:g} | " + " | ".join(parts) + " |")
    return "\n".join(out)


def parse_list(text: str, what: str) -> list[int]:
    try:
        vals = [int(float(x)) for x in text.split(",") if x.strip()]
    except ValueError as exc:
        raise ConfigError(f"{what}: expected comma-separated numbers, got {text!r}") from exc
    if not vals or min(vals) < 1:
        raise ConfigError(f"{what}: expected numbers >= 1, got {text!r}")
    return vals


def parse_times(text: str, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError as exc:
        raise ConfigError(f"{what}: expected comma-separated seconds, got {text!r}") from exc
    if not vals or not all(math.isfinite(v) and v >= 0 for v in vals):
        raise ConfigError(f"{what}: expected seconds >= 0, got {text!r}")
    return vals


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc bench risk", description=__doc__.split("\n\n")[0],
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--anchors", default="1e3,1e4,1e5,1e6", help="anchor counts, comma-separated")
    p.add_argument("--objects", default="10,100,1e3,1e4", help="object counts, comma-separated")
    p.add_argument("--repeat", type=int, default=5, help="timed frames per scene (the median is kept)")
    p.add_argument("--ref-budget-s", type=float, default=20.0,
                   help="run the literal reference only where its estimated time is below this")
    p.add_argument("--site-times", default="2,6.3,9", metavar="S,S,...",
                   help="times of the built-in scenario (seconds) whose actors are the built-in site's hazards")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic scenes")
    p.add_argument("--no-pin", action="store_true", help="do not pin the process to one core")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="JSON results (default: runs/bench-risk-<UTC time>.json)")
    p.add_argument("--png", default=None, metavar="FILE", help="the log-log plot (default: beside --out)")
    args = p.parse_args(argv)

    def body() -> int:
        anchors_list = parse_list(args.anchors, "--anchors")
        objects_list = parse_list(args.objects, "--objects")
        if args.repeat < 1:
            raise ConfigError("--repeat must be >= 1")
        site_times = parse_times(args.site_times, "--site-times")
        core = None
        if not args.no_pin and hasattr(os, "sched_setaffinity"):
            core = min(os.sched_getaffinity(0))
            os.sched_setaffinity(0, {core})
        cal = calibration.measure()
        cfg = RiskConfig()
        ref = load_reference()
        per_pair_s = None
        rows = []
        for n in anchors_list:
            for m in objects_list:
                anchors, hazards = scene(n, m, args.seed)
                t = time.perf_counter()
                index = AnchorIndex(anchors)
                build = time.perf_counter() - t
                fast = time_fast(index, hazards, None, cfg, args.repeat)
                pairs = len(anchors) * n_points(hazards, cfg.point_spacing_m)
                row = {"anchors": len(anchors), "objects": m, "points": n_points(hazards, cfg.point_spacing_m),
                       "index_build_ms": 1e3 * build, "fast_ms": 1e3 * fast, "reference_ms": None}
                if ref is not None:
                    est = None if per_pair_s is None else per_pair_s * pairs
                    if est is None or est <= args.ref_budget_s:
                        dt = time_reference(ref, anchors, hazards, [], cfg)
                        per_pair_s = dt / pairs
                        row.update(reference_ms=1e3 * dt, speedup=dt / fast)
                    else:
                        row["reference_estimated_ms"] = 1e3 * est
                rows.append(row)
                ref_txt = f", reference {row['reference_ms']:.1f} ms" if row["reference_ms"] is not None else ""
                print(f"{len(anchors):>8} anchors {m:>6} objects ({row['points']} points): fast "
                      f"{row['fast_ms']:.3f} ms{ref_txt}", flush=True)
        site = builtin(ref, cfg, args.repeat, site_times)
        big = [r for r in rows if r["anchors"] >= 10**6 * 0.99 and r["objects"] == 1000]
        goals = {"1e6_anchors_1e3_objects_ms": {"goal": GOAL_1E6_MS, "measured": big[0]["fast_ms"] if big else None,
                                                "met": bool(big) and big[0]["fast_ms"] < GOAL_1E6_MS},
                 "speedup_on_builtin_site": {"goal": GOAL_SPEEDUP, "measured": site.get("speedup_min"),
                                             "met": site.get("speedup_min", 0.0) >= GOAL_SPEEDUP}}
        out = {"bench": "risk", "created_utc": datetime.now(UTC).isoformat(),
               "machine": {"platform": platform.platform(), "python": platform.python_version(),
                           "numpy": np.__version__, "cpu_count": os.cpu_count(), "pinned_core": core},
               "config": {"profile": cfg.profile, "dyn_radius_m": cfg.dyn_radius_m, "horizon_s": cfg.horizon_s,
                          "classes": sorted(DEFAULT_CLASS_WEIGHTS)},
               "repeat": args.repeat, "scaling": rows, "builtin_site": site, "goals": goals, "calibration": cal}
        out["markdown"] = table(rows)
        path = calibration.out_path(args.out, "risk")
        png = Path(args.png) if args.png else path.with_suffix(".png")
        note = plot(rows, png)
        out["png"] = None if note else str(png)
        path.write_text(json.dumps(out, indent=2))
        print(f"\ntime per frame [ms], fast (literal reference), one core ({os.cpu_count()} on the machine):")
        print(out["markdown"])
        for r in site["frames"]:
            extra = ""
            if "reference_dynamic_ms" in r:
                extra = (f", reference {r['reference_dynamic_ms']:.1f} ms ({r['reference_with_static_ms']:.1f} ms "
                         f"with the static factors): {r['speedup_vs_dynamic']:.0f}x "
                         f"({r['speedup_vs_with_static']:.0f}x)")
            print(f"built-in site, {site['anchors']} anchors, {r['objects']} objects at t = {r['t_s']} s: fast "
                  f"{r['fast_ms']:.3f} ms{extra}")
        for name, g in goals.items():
            meas = "n/a" if g["measured"] is None else f"{g['measured']:.3g}"
            print(f"goal {name}: {meas} against {g['goal']:g}: {'met' if g['met'] else 'missed'}")
        print(note or f"wrote {png}")
        calibration.report(cal, path)
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
