"""``vrc bench planners``: the RiskOcc planner against A*, Dijkstra, ARA* and LPA*
on the same frames, after the paper's Table "Comparison of rule-based path planning
methods" (130 DAIR-V2X-Seq frames of a left turn).

The frames: the built-in scenario runs in virtual time (the vehicle follows the
cloud's RiskOcc paths), everything published is kept, and the roadside detections
and vehicle messages are replayed into the cloud pipeline at each of the cloud's
10 Hz ticks. Per frame every planner plans from the ICV's position to the route's
destination with the same cost (open loop: the ICV's positions are those of the
recorded run): RiskOcc and the lattice baselines on the route lattice, and A*,
Dijkstra, ARA* and LPA* once more on the full anchor graph (every anchor of the site,
8-connected, no traffic rules: the baselines as the paper ran them). Anchors, the
graph and the static layer are built once per site; fusion, risk and planning run
per frame. Any scenario gives frames, an imported real scene included (``--scenario
FILE --all-frames``).

Printed: per planner the path length, the total and maximum risk of its nodes, the
minimum clearance of the path to the true footprints of the other road users, the
success rate (the destination reached), the mean length over the frames where every
planner reached it, and the time per plan (median, p90, FPS)
for the search alone (the paper's "anchor connection" phase) and for the whole
pipeline; the paper's figures beside ours; the cloud cycle as deployed
(``CloudCore.tick``); a markdown table. Written: JSON to ``--out``.
"""

from __future__ import annotations

import argparse
import copy
import inspect
import json
import math
import os
import platform
import sys
import tempfile
import time
from datetime import UTC, datetime

import numpy as np

from cloud_agent import fusion, kernels
from cloud_agent.baselines import (
    BASELINES,
    GRAPH_BASELINES,
    AnchorGraph,
    GraphFrame,
    GraphLPAStar,
    LPAStar,
    finish_graph,
)
from cloud_agent.core import CloudConfig, CloudCore
from cloud_agent.planner import Lattice, PlannerConfig, finish, riskocc_search
from cloud_agent.risk import AnchorIndex, compute_risk, static_layer
from common import keys
from common.errors import ConfigError
from common.geo import LocalFrame
from common.link import parse_latency, vehicle_cloud_links
from common.messages import Intention, ObjectList, RiskMap, VehicleState
from common.scenario import load_scenario
from common.stats import percentile
from runtime.agentmain import ArgParser, guard
from runtime.recording import McapLog, read_decoded
from vrc.bench import calibration
from vrc.bench.risk import load_reference, time_reference
from vrc.sim import T0_NS, run_virtual

# the paper's figures (docs/method.md, "The paper's figures we compare with"): path length [m] and FPS;
# RiskOcc's FPS for the whole pipeline / the anchor-connection search only
PAPER = {
    "astar": {"path_length_m": 65.55, "fps": 166.7},
    "lpastar": {"path_length_m": 69.64, "fps": 32.3},
    "arastar": {"path_length_m": 65.55, "fps": 100.0},
    "dijkstra": {"path_length_m": 70.27, "fps": 124.6},
    "riskocc": {"path_length_m": 38.51, "fps": 1.4, "fps_anchor_connection": 274.3},
}
NAMES = {"riskocc": "RiskOcc (local, ours)", "riskocc-paper": "RiskOcc (local, paper's plain rules)",
         "riskocc-global": "RiskOcc (global)", "astar": "A* (route lattice)", "dijkstra": "Dijkstra (route lattice)",
         "arastar": "ARA* (route lattice)", "lpastar": "LPA* (route lattice)", "astar-graph": "A* (full graph)",
         "dijkstra-graph": "Dijkstra (full graph)", "arastar-graph": "ARA* (full graph)",
         "lpastar-graph": "LPA* (full graph)"}
PAPER_ROW = {"astar-graph": "astar", "dijkstra-graph": "dijkstra", "arastar-graph": "arastar",
             "lpastar-graph": "lpastar"}  # the paper's baselines searched the anchors without RiskOcc's rules
GOAL_CLOUD_HZ = 500.0
GOAL_RISK_SPEEDUP = 100.0  # the fast risk against the literal Algorithm 1 (tests/reference_risk.py), same frames
REFERENCE_EVERY = 13  # the literal one is slow (tens of ms a frame): timed on every 13th frame (10 of 130)


def pin_one_core() -> int | None:
    """Run on one core (the goals say 'on one core'); returns it, or None if not possible."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    core = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    return core


def machine() -> dict:
    return {"platform": platform.platform(), "python": platform.python_version(), "numpy": np.__version__,
            "cpu_count": os.cpu_count(), "processor": platform.processor() or platform.machine()}


# --------------------------------------------------------------------------- frames
def record_frames(sc, n_frames: int, latency: str, seed: int | None) -> tuple[list[dict], list]:
    """Run the scenario, record it as ``vrc record`` would (everything published) and
    read it back through the recording decoder, cut into the cloud's ticks: per tick the
    newest ObjectList per roadside unit, the ICV's newest VehicleState and Intention (as
    received so far, without link delay) and the tick time."""
    duration = min(sc.duration_s, n_frames / 10.0 + 2.0)
    links = vehicle_cloud_links(None if latency in ("0", "none") else parse_latency(latency), 0.0)
    res = run_virtual(sc, links=links, seed=seed, duration_s=duration, record=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "run.mcap")
        with McapLog(path, flush_period_s=None) as log:
            for now, key, payload in res.published:
                log.write(key, payload, log_time_ns=now)
        return _frames(read_decoded(path), sc.site_id, n_frames)


def _frames(recording, site: str, n_frames: int) -> tuple[list[dict], list]:
    """The frames and the feed of :func:`record_frames` from a recording's messages, in log-time order."""
    rsu: dict[str, ObjectList] = {}
    states: dict[str, VehicleState] = {}
    intents: dict[str, Intention] = {}
    frames, feed = [], []
    for m in recording:
        now, key, msg = m.log_time_ns, m.topic, m.message
        if isinstance(msg, ObjectList | VehicleState | Intention):
            feed.append((now, key, msg))
        if isinstance(msg, ObjectList):
            rsu[keys.id_from_key(key)] = msg
        elif isinstance(msg, VehicleState):
            states[keys.id_from_key(key)] = msg
        elif isinstance(msg, Intention):
            intents[keys.id_from_key(key)] = msg
        elif isinstance(msg, RiskMap) and key == keys.cloud_risk(site) and now >= T0_NS:
            for vid, st in states.items():
                if vid in intents and rsu:
                    frames.append({"now_ns": now, "vid": vid, "rsu": dict(rsu), "state": st, "intent": intents[vid],
                                   "feed_upto": len(feed)})
                    break
    return frames[:n_frames], feed


def box_clearance(points: np.ndarray, actors) -> float:
    """Smallest distance [m] from any path point to any actor's footprint (0 inside)."""
    best = math.inf
    for a in actors:
        c, s = math.cos(a.yaw), math.sin(a.yaw)
        rel = points - [a.x, a.y]
        along, across = rel @ [c, s], rel @ [-s, c]
        dx = np.maximum(np.abs(along) - a.length / 2, 0.0)
        dy = np.maximum(np.abs(across) - a.width / 2, 0.0)
        best = min(best, float(np.sqrt(dx * dx + dy * dy).min()))
    return best


# --------------------------------------------------------------------------- the bench
def make_planners(cfg: PlannerConfig) -> dict:
    """name -> (search function or object, the config it runs with): the RiskOcc strategies, every
    entry of ``cloud_agent.baselines.BASELINES``, and LPA* (a search kept between frames)."""
    return {
        "riskocc": (riskocc_search, cfg),
        "riskocc-paper": (riskocc_search, PlannerConfig.paper()),
        "riskocc-global": (riskocc_search, PlannerConfig(strategy="global")),
        **{name: (search, cfg) for name, search in BASELINES.items()},
        "lpastar": (LPAStar(), cfg),
    }


def make_graph_planners() -> dict:
    """name -> search on the full anchor graph: every entry of ``cloud_agent.baselines.GRAPH_BASELINES``
    and LPA* on that graph (a search kept between frames)."""
    return {**GRAPH_BASELINES, "lpastar-graph": GraphLPAStar()}


def timed(fn, repeat: int):
    """(result of the last call, median time [s] of ``repeat`` calls)."""
    ts = []
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return out, float(np.median(ts))


def run_bench(sc, frames: list[dict], feed: list, repeat: int) -> dict:
    """Every planner on every frame of one scenario, summarised."""
    return summarise([measure(sc, frames, feed, repeat)])


def measure(sc, frames: list[dict], feed: list, repeat: int) -> dict:
    """Every planner on every frame of one scenario: per planner the per-frame figures, the shared
    stages' times, the graph, the cloud cycle's tick times (:func:`summarise` pools them)."""
    cloud_cfg = CloudConfig.from_dict(sc.cloud)
    site = sc.site
    frame_geo = LocalFrame(sc.site_params.origin_lat_deg, sc.site_params.origin_lon_deg)
    t = time.perf_counter()
    index = AnchorIndex(site.anchors)
    static = static_layer(index, site.static, cloud_cfg.risk)
    build_s = time.perf_counter() - t
    t = time.perf_counter()
    graph = AnchorGraph.of_site(site)
    graph_build_s = time.perf_counter() - t
    planners = make_planners(cloud_cfg.planner)
    graph_planners = make_graph_planners()
    per: dict[str, dict[str, list]] = {n: {k: [] for k in ("search_s", "lattice_s", "finish_s", "length_m", "risk_sum",
                                                          "risk_max", "clearance_m", "reached", "cost", "expanded")}
                                       for n in [*planners, *graph_planners]}
    stages = {"fusion_s": [], "risk_s": []}
    literal = load_reference()
    reference: list[tuple[float, float]] = []  # (literal Algorithm 1, fast risk) [s] on every REFERENCE_EVERY-th frame
    for k, fr in enumerate(frames):
        now = fr["now_ns"]

        def fuse(fr=fr, now=now):
            tracks = [t for m in fr["rsu"].values() for t in fusion.detections_at(frame_geo, m, now)]
            fused = fusion.associate(tracks, cloud_cfg.gate_m)
            ego = fusion.vehicle_at(frame_geo, fr["state"], now)
            hz, _ = fusion.remove_egos(fused, [ego], cloud_cfg.ego_gate_m)
            return fusion.to_hazards(hz), ego

        (hazards, ego), t_fuse = timed(fuse, repeat)
        (risk, _), t_risk = timed(lambda: compute_risk(index, hazards, static, cloud_cfg.risk), repeat)
        stages["fusion_s"].append(t_fuse)
        stages["risk_s"].append(t_risk)
        if literal is not None and k % REFERENCE_EVERY == 0:  # without the static factors: the fast adds its layer
            reference.append((time_reference(literal, site.anchors, list(hazards), [], cloud_cfg.risk), t_risk))
        intent = fr["intent"]
        route = site.route(intent.approach, intent.maneuver)
        start = np.array([ego.x, ego.y])
        truth = sc.truth((now - T0_NS) / 1e9)
        for name, (search, pcfg) in planners.items():
            lat, t_lat = timed(lambda pcfg=pcfg: Lattice.build(route, risk, start, pcfg), repeat)
            if isinstance(search, LPAStar):
                nodes, t_search, kept = _timed_kept(search, lat, pcfg, repeat)
                expanded = kept.stats["expanded"]
            else:
                nodes, t_search = timed(lambda s=search, lat=lat, pcfg=pcfg: s(lat, pcfg), repeat)
                expanded = None
            res, t_fin = timed(lambda: finish(lat, nodes, pcfg, intent.cruise_speed_mps), repeat)
            _record(per[name], res, np.array([lat.risk[n] for n in nodes]), truth, t_lat, t_search, t_fin, expanded)
        pcfg = cloud_cfg.planner
        for name, search in graph_planners.items():
            gfr, t_lat = timed(lambda: GraphFrame.build(graph, route, risk, start, pcfg), repeat)
            if isinstance(search, GraphLPAStar):
                path, t_search, _ = _timed_kept(search, gfr, pcfg, repeat)
            else:
                path, t_search = timed(lambda s=search, gfr=gfr: s(gfr, pcfg), repeat)
            res, t_fin = timed(lambda: finish_graph(gfr, path, pcfg), repeat)
            _record(per[name], res, gfr.risk[path], truth, t_lat, t_search, t_fin, None)
    lpa = {"lpastar-graph": dict(graph_planners["lpastar-graph"].stats)}
    if isinstance(planners["lpastar"][0], LPAStar):
        lpa["lpastar"] = dict(planners["lpastar"][0].stats)
    return {"scenario": sc.name, "anchors": site.n_anchors, "anchor_build_s": build_s, "frames": len(frames),
            "graph": {"anchors": graph.n, "edges": graph.n_edges, "longest_edge_m": graph.max_edge_m,
                      "build_s": graph_build_s},
            "per": per, "stages": stages, "lpa_stats": lpa, "cycle_s": cloud_cycle_times(sc, frames, feed, repeat),
            "reference_s": reference}




def _timed_kept(search, frame, pcfg, repeat: int):
    """A search kept between frames (LPA*) timed ``repeat`` times, each from the state the
    previous frame left: the first ``repeat - 1`` runs on copies, the last on the kept search
    itself, which that run advances by this frame (no further untimed run, and with
    ``--repeat 1`` no copy). Its result, the median time and the kept search (for its stats)."""
    ts = []
    for i in range(repeat):
        trial = search if i == repeat - 1 else copy.deepcopy(search)
        t = time.perf_counter()
        out = trial(frame, pcfg)
        ts.append(time.perf_counter() - t)
    return out, float(np.median(ts)), search


def _record(rec: dict, res, node_risk: np.ndarray, truth, t_lat: float, t_search: float, t_fin: float,
            expanded) -> None:
    """One planner's figures on one frame, appended to its record."""
    rec["search_s"].append(t_search)
    rec["lattice_s"].append(t_lat)
    rec["finish_s"].append(t_fin)
    rec["length_m"].append(float(np.linalg.norm(np.diff(res.points, axis=0), axis=1).sum()))
    rec["risk_sum"].append(float(node_risk.sum()))
    rec["risk_max"].append(float(node_risk.max()))
    rec["clearance_m"].append(box_clearance(res.points, truth))
    rec["reached"].append(bool(res.reaches_destination))
    rec["cost"].append(res.cost)
    rec["expanded"].append(expanded)


def summarise(measured: list[dict]) -> dict:
    """The figures of one or more scenarios' :func:`measure`, their frames pooled."""
    names = list(measured[0]["per"])
    per = {n: {k: [x for m in measured for x in m["per"][n][k]] for k in measured[0]["per"][n]} for n in names}
    stages = {k: [x for m in measured for x in m["stages"][k]] for k in measured[0]["stages"]}
    n_frames = sum(m["frames"] for m in measured)
    summary = {}
    common = [all(rec["reached"][k] for rec in per.values()) for k in range(n_frames)]  # every planner reached
    for name, rec in per.items():
        both = [x for x, c in zip(rec["length_m"], common, strict=True) if c]
        whole = [a + b + c + d + e for a, b, c, d, e in zip(stages["fusion_s"], stages["risk_s"], rec["lattice_s"],
                                                              rec["search_s"], rec["finish_s"], strict=True)]
        summary[name] = {
            "label": NAMES.get(name, name),
            "path_length_m_mean": float(np.mean(rec["length_m"])),
            "path_length_m_mean_all_reached": float(np.mean(both)) if both else None,
            "frames_all_reached": int(sum(common)),
            "risk_sum_mean": float(np.mean(rec["risk_sum"])),
            "risk_max_max": float(np.max(rec["risk_max"])),
            "clearance_m_min": float(np.min(rec["clearance_m"])),
            "clearance_m_median": float(np.median(rec["clearance_m"])),
            "success_rate": float(np.mean(rec["reached"])),
            "cost_mean": float(np.mean(rec["cost"])),
            "search_ms_median": 1e3 * float(np.median(rec["search_s"])),
            "search_ms_p90": 1e3 * percentile(rec["search_s"], 90),
            "search_fps": 1.0 / float(np.median(rec["search_s"])),
            "pipeline_ms_median": 1e3 * float(np.median(whole)),
            "pipeline_ms_p90": 1e3 * percentile(whole, 90),
            "pipeline_fps": 1.0 / float(np.median(whole)),
            "lattice_ms_median": 1e3 * float(np.median(rec["lattice_s"])),
            "finish_ms_median": 1e3 * float(np.median(rec["finish_s"])),
        }
    for name in ("lpastar", "lpastar-graph"):
        stats = [m["lpa_stats"][name] for m in measured if name in m["lpa_stats"]]
        if stats:
            summary[name]["lpa_stats"] = {k: sum(st[k] for st in stats) for k in stats[0]}
    ts = [x for m in measured for x in m["cycle_s"]]
    med = float(np.median(ts))
    cycle = {"tick_ms_median": 1e3 * med, "tick_ms_p90": 1e3 * percentile(ts, 90), "hz": 1.0 / med,
             "goal_hz": GOAL_CLOUD_HZ, "goal_met": 1.0 / med >= GOAL_CLOUD_HZ}
    ref = [(a, b) for m in measured for a, b in m.get("reference_s", [])]
    speedups = [a / b for a, b in ref]
    risk_vs_literal = {"frames": len(ref), "goal": GOAL_RISK_SPEEDUP,
                       "literal_ms_median": 1e3 * float(np.median([a for a, _ in ref])) if ref else None,
                       "speedup_min": min(speedups) if ref else None,
                       "speedup_median": float(np.median(speedups)) if ref else None,
                       "goal_met": bool(ref) and min(speedups) >= GOAL_RISK_SPEEDUP}
    per_frame = {name: {k: rec[k] for k in ("length_m", "reached", "clearance_m", "cost")} for name, rec in per.items()}
    first = measured[0]
    return {"anchors": sum(m["anchors"] for m in measured), "anchor_build_s": first["anchor_build_s"],
            "frames": n_frames, "per_frame": per_frame, "graph": first["graph"],
            "scenarios": [{k: m[k] for k in ("scenario", "anchors", "frames", "graph")} for m in measured],
            "stages_ms_median": {k: 1e3 * float(np.median(v)) for k, v in stages.items()},
            "planners": summary, "cloud_cycle": cycle, "risk_vs_literal": risk_vs_literal}


def cloud_cycle_times(sc, frames: list[dict], feed: list, repeat: int) -> list[float]:
    """``CloudCore.tick`` as deployed (fusion, risk, a plan per ICV, the messages),
    with the recorded inputs fed in up to each frame: the median time [s] per frame."""
    kwargs = {"t0_ns": T0_NS} if "t0_ns" in inspect.signature(CloudCore).parameters else {}
    core = CloudCore(sc, **kwargs)
    fed = 0
    ts = []
    for fr in frames:
        for now, key, msg in feed[fed:fr["feed_upto"]]:
            core.on_message(key, msg, now)
        fed = fr["feed_upto"]
        _, t = timed(lambda: core.tick(fr["now_ns"]), repeat)
        ts.append(t)
    return ts


# --------------------------------------------------------------------------- output
def markdown(out: dict) -> str:
    rows = ["| planner | path length [m] | same frames [m] | risk sum / max | min clearance [m] | success | "
            "search median / p90 [ms] | search FPS | pipeline median / p90 [ms] | pipeline FPS | paper: length, FPS |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for name, s in out["planners"].items():
        pp = PAPER.get(PAPER_ROW[name]) if name in PAPER_ROW else PAPER.get(name) if name == "riskocc" else None
        if name == "riskocc":
            paper = f"{pp['path_length_m']}, {pp['fps']} / {pp['fps_anchor_connection']}"
        else:
            paper = f"{pp['path_length_m']}, {pp['fps']}" if pp else "-"
        same = "-" if s["path_length_m_mean_all_reached"] is None else f"{s['path_length_m_mean_all_reached']:.2f}"
        rows.append(f"| {s['label']} | {s['path_length_m_mean']:.2f} | {same} | {s['risk_sum_mean']:.2f} / "
                    f"{s['risk_max_max']:.2f} | {s['clearance_m_min']:.2f} | {100 * s['success_rate']:.0f} % | "
                    f"{s['search_ms_median']:.3f} / {s['search_ms_p90']:.3f} | {s['search_fps']:.0f} | "
                    f"{s['pipeline_ms_median']:.3f} / {s['pipeline_ms_p90']:.3f} | {s['pipeline_fps']:.0f} | {paper} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc bench planners", description=__doc__.split("\n\n")[0],
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--scenario", action="append", default=None, metavar="FILE",
                   help="scenario file or built-in name (default occluded-pedestrian); given several times, "
                        "their frames are pooled (e.g. the scenes of one dataset)")
    p.add_argument("--from-s", action="append", type=float, default=None, metavar="S",
                   help="leave out the frames before this scenario time [s]; once for all scenarios or once "
                        "per --scenario (scenes that overlap in time: each frame once)")
    p.add_argument("--frames", type=int, default=130, help="consecutive cloud frames to plan on")
    p.add_argument("--all-frames", action="store_true",
                   help="every frame the scenario gives instead (an imported real scene: its whole length)")
    p.add_argument("--repeat", type=int, default=5, help="timed runs per frame and stage (the median is kept)")
    p.add_argument("--latency", default="100ms", help="vehicle-cloud latency of the recorded run")
    p.add_argument("--seed", type=int, default=None, help="seed of the recorded run (default: the scenario's)")
    p.add_argument("--no-pin", action="store_true", help="do not pin the process to one core")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="JSON results (default: runs/bench-planners-<UTC time>.json)")
    args = p.parse_args(argv)

    def body() -> int:
        if args.frames < 1 or args.repeat < 1:
            raise ConfigError("--frames and --repeat must be >= 1")
        names = args.scenario or ["occluded-pedestrian"]
        starts = args.from_s or [0.0]
        if len(starts) == 1:
            starts = starts * len(names)
        if len(starts) != len(names) or any(not (math.isfinite(x) and x >= 0) for x in starts):
            raise ConfigError(f"--from-s: one value >= 0, or one per --scenario ({len(names)}), got {args.from_s}")
        core = None if args.no_pin else pin_one_core()
        kernels.load()  # the compiled kernels, as the cloud agent runs once they are in (VRC_JIT=0: numpy)
        jit = dict(kernels.status)
        measured, scs = [], []
        for name, from_s in zip(names, starts, strict=True):
            sc = load_scenario(name)
            want = 1_000_000 if args.all_frames else args.frames
            frames, feed = record_frames(sc, want + int(from_s * 10) + 1, args.latency, args.seed)
            frames = [f for f in frames if f["now_ns"] - T0_NS >= from_s * 1e9 - 1e6][:want]
            if not frames or (len(frames) < args.frames and not args.all_frames):
                raise ConfigError(f"--frames {args.frames}: scenario {sc.name} gives only {len(frames)} frames "
                                  f"with an ICV{f' from {from_s:g} s' if from_s else ''}")
            scs.append(sc)
            measured.append(measure(sc, frames, feed, args.repeat))
        cal = calibration.measure()
        loop_s, loop_cpu_s = cal["python_loop_s"], cal["python_loop_cpu_s"]
        res = summarise(measured)
        ours, astar_ = res["planners"]["riskocc"], res["planners"]["astar"]
        speedup = astar_["search_ms_median"] / ours["search_ms_median"]
        label = " + ".join(sc.name for sc in scs)
        out = {"bench": "planners", "scenario": label, "from_s": starts, "created_utc": datetime.now(UTC).isoformat(),
               "machine": {**machine(), "pinned_core": core, "loop_s": loop_s, "loop_cpu_seconds": loop_cpu_s},
               "repeat": args.repeat, "paper": PAPER, "calibration": cal, "kernels": jit, **res,
               "goals": {"cloud_cycle_hz": {"goal": GOAL_CLOUD_HZ, "measured": res["cloud_cycle"]["hz"],
                                            "met": res["cloud_cycle"]["goal_met"]},
                         "riskocc_faster_than_astar": {"astar_over_riskocc_search_time": speedup,
                                                       "met": speedup > 1.0},
                         "fast_risk_over_literal": {"goal": GOAL_RISK_SPEEDUP,
                                                    "measured": res["risk_vs_literal"]["speedup_min"],
                                                    "met": res["risk_vs_literal"]["goal_met"]}}}
        out["markdown"] = markdown(out)
        path = calibration.out_path(args.out, "planners")
        path.write_text(json.dumps(out, indent=2))
        cyc = res["cloud_cycle"]
        print(f"{res['frames']} frames of {label}, {machine()['cpu_count']} cores, pinned to core {core}; "
              f"loop_cpu_seconds {loop_cpu_s:.3f} (wall {loop_s:.3f})")
        for m in measured:
            gr = m["graph"]
            print(f"  {m['scenario']}: {m['frames']} frames, {m['anchors']} anchors (index built once: "
                  f"{1e3 * m['anchor_build_s']:.1f} ms), full graph {gr['edges']} edges (longest "
                  f"{gr['longest_edge_m']:.2f} m, built once in {1e3 * gr['build_s']:.1f} ms)")
        print(f"compiled kernels: {jit['state']}" + (f" (brought in in {jit['load_s']:.2f} s)" if jit["load_s"] else "")
              + (f": {jit['error']}" if jit["error"] else ""))
        both = next(iter(res["planners"].values()))["frames_all_reached"]
        print(f"'same frames': the {both} frames on which every planner reaches the destination")
        print(f"per frame, median: fusion {res['stages_ms_median']['fusion_s']:.3f} ms, "
              f"risk {res['stages_ms_median']['risk_s']:.3f} ms")
        print(out["markdown"])
        print(f"cloud cycle (CloudCore.tick, one ICV): median {cyc['tick_ms_median']:.3f} ms, p90 "
              f"{cyc['tick_ms_p90']:.3f} ms = {cyc['hz']:.0f} Hz (goal {GOAL_CLOUD_HZ:.0f} Hz: "
              f"{'met' if cyc['goal_met'] else 'missed'})")
        print(f"A* search time / RiskOcc search time: {speedup:.2f} ({'met' if speedup > 1 else 'missed'})")
        rl = res["risk_vs_literal"]
        if rl["frames"]:
            print(f"fast risk / literal Algorithm 1 (without the static factors, {rl['frames']} of the frames): "
                  f"{rl['speedup_min']:.0f}x at worst, {rl['speedup_median']:.0f}x median (literal "
                  f"{rl['literal_ms_median']:.1f} ms; goal {GOAL_RISK_SPEEDUP:.0f}x: "
                  f"{'met' if rl['goal_met'] else 'missed'})")
        else:
            print("fast risk / literal Algorithm 1: not measured (the literal one lives in the source tree's tests)")
        calibration.report(cal, path)
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
