"""``vrc experiment max-safe-speed``: the RiskOcc paper's three-scheme safety experiment
in virtual time, with the same cores and link impairment as a live run.

Schemes (``[vehicle] scheme``, see :mod:`vehicle_agent.core`): 1 onboard sensing only,
2 plus the cloud's RiskMap, 3 plus the cloud's path. For each scheme it finds the
highest initial speed at which the ICV still ends the run without any collision (the
pedestrian included), braking at most ``max_brake_mps2`` (4.0 m/s2), and at every lower
speed too: a scan up from ``--lo`` in steps of ``--scan`` (0.5 m/s; 0.1 m/s where the
vehicle passes the pedestrian closer than 0.5 m) to the first unsafe speed, then
bisection to ``--tol`` (0.05 m/s), see :func:`search_max_safe`; and the
mean acceleration at 8.0 m/s
initial speed. Then the same over vehicle-cloud latency x loss (scheme 1 uses no
cloud data: it is computed once).

Each speed tried is one virtual-time run of a scenario made from the base
scenario (default ``occluded-pedestrian-safe-speed``, see its header comment):

* the ICV's ``speed_mps`` and ``cruise_speed_mps`` are the initial speed (it keeps it
  as its cruise speed), ``[vehicle] scheme`` the scheme;
* the pedestrian is timed relative to the ICV's arrival: every time of its speed
  profile is shifted by ``d / v - d / v_file``, with ``d`` the distance from the ICV's
  front to the pedestrian's path and ``v_file`` the scenario's own ``speed_mps``;
* the run lasts until ``TAIL_S`` after that arrival (nothing later bears on the
  pedestrian, and short runs make the sweep affordable).

The same scenario, written as TOML by :func:`scenario_toml`, runs live with
``vrc launch FILE`` (the live test does exactly that).

Mean acceleration [m/s2] = (v(t_pass) - v0) / t_pass, from the vehicle's published
states, with ``t_pass`` the time its front passes the pedestrian's path (the end of the
run if it never does): the average over the approach to the pedestrian.

Outputs in ``--out``: ``max_safe_speed.csv`` (one row per scheme x latency x loss),
``table.md`` (ours beside the paper's figures) and ``max_safe_speed.png``.

``vrc experiment collision-probability`` asks the question with confidence instead: over
``--variants`` (200) randomised variants of the scene (the ICV's initial speed, the
pedestrian's timing against the collision course and their speed, the run's seed; the same
variants at every point), the share that ends in a collision per scheme, latency and loss,
with a Wilson score interval (95 %). Outputs ``collision_probability.csv``,
``variants.csv`` (every run) and ``table.md``.
"""

from __future__ import annotations

import argparse
import copy
import csv
import itertools
import math
import multiprocessing
import signal
import sys
import time
import tomllib
from collections.abc import Callable
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

from common import keys
from common.errors import ConfigError
from common.geo import LocalFrame, heading_to_yaw
from common.link import LinkSpec, parse_latency, vehicle_cloud_links
from common.messages import VehicleState, decode
from common.scenario import parse_scenario, resolve, with_absolute_data_files
from runtime.agentmain import ArgParser, guard
from vehicle_agent.core import SCHEMES

DEFAULT_SCENARIO = "occluded-pedestrian-safe-speed"
PEDESTRIAN_ID = "ped-1"
SPEED_LO_MPS = 2.0  # the stated search range of initial speeds
SPEED_HI_MPS = 20.0
TOL_MPS = 0.05
SCAN_MPS = 0.5  # the scan's step up from the lowest speed, before the bisection
FINE_MPS = 0.1  # its step once the vehicle passes the pedestrian closer than FINE_GAP_M
FINE_GAP_M = 1.0
QUICK_SCAN_MPS = 1.0
ACCEL_AT_MPS = 8.0  # the paper's initial braking speed for the mean acceleration
LATENCIES_MS = (0, 50, 100, 200, 300, 500)
LOSSES = (0.0, 0.1, 0.3)
QUICK_LATENCIES_MS = (0, 100, 300)
QUICK_LOSSES = (0.0,)
QUICK_TOL_MPS = 0.2
TAIL_S = 4.0  # simulated seconds after the ICV's nominal arrival at the pedestrian's path
LEAD_S = 4.0  # virtual seconds before t0, as the launcher's default lead: the vehicle's modes settle
SCHEME_NAMES = {1: "onboard sensing only", 2: "+ cloud RiskMap", 3: "+ cloud RiskMap and path"}
# the paper's Table "Comparison of three scenarios": max safe initial speed [m/s], mean acceleration [m/s2]
PAPER = {1: (5.42, -0.634), 2: (8.875, -0.536), 3: (9.00, -0.507)}
PAPER_REDUNDANCY_PCT = 12.5  # (v_max(3) - 8) / 8
PAPER_DECEL_CHANGE_PCT = -5.41  # (|a(3)| - |a(2)|) / |a(2)| at 8 m/s


# ----------------------------------------------------------------------------- scenario
def scenario_path(name_or_path: str) -> Path:
    """A scenario file, a built-in name or the name of a file shipped in ``common/scenarios``."""
    shipped = Path(str(resources.files("common") / "scenarios" / f"{name_or_path}.toml"))
    if not name_or_path.endswith(".toml") and shipped.is_file():
        return shipped
    return resolve(name_or_path)


class Base(dict):
    """A base scenario's TOML table (it parses as one), with ``pedestrian``, the id of the
    actor the experiment times against the ICV (``ped-1`` unless ``--pedestrian`` names
    another, such as a recorded one of an imported scene)."""

    pedestrian: str = PEDESTRIAN_ID


def _ped(base: dict) -> str:
    return getattr(base, "pedestrian", PEDESTRIAN_ID)


def _sumo_person(base: dict) -> dict | None:
    """The ``[[sumo.persons]]`` entry of the pedestrian the experiment times, in a SUMO base."""
    if base.get("world") != "sumo":
        return None
    return next((p for p in base.get("sumo", {}).get("persons", []) if p.get("id") == _ped(base)), None)


def _ped_path(sc, base: dict):
    """(the pedestrian's path (K, 2) in the site frame, their recorded track or None). A
    SUMO person's: from where they leave, on the first pedestrian lane of their first edge,
    to the nearer end of that of their last edge (the crossing between, as a line)."""
    if sc.world is None:
        ped = next(a for a in sc.actors if a.id == _ped(base))
        track = getattr(ped, "track", None)
        return (ped.path.xy if track is None else track.xy), track
    import numpy as np
    import sumolib

    person = next(p for p in sc.world.persons if p.id == _ped(base))
    net = sumolib.net.readNet(str(sc.world.net), withInternal=False)
    cx, cy = getattr(sc.site, "net_centre", (0.0, 0.0))

    def walkway(edge: str):
        lanes = [ln for ln in net.getEdge(edge).getLanes() if ln.allows("pedestrian")]
        if not lanes:
            raise ConfigError(f"scenario: {person.id}'s edge {edge!r} has no lane for pedestrians")
        return lanes[0].getShape()

    start = sumolib.geomhelper.positionAtShapeOffset(walkway(person.from_edge), person.depart_pos_m)
    ends = walkway(person.to_edge)
    end = min((ends[0], ends[-1]), key=lambda q: math.hypot(q[0] - start[0], q[1] - start[1]))
    return np.array([[start[0] - cx, start[1] - cy], [end[0] - cx, end[1] - cy]]), None


def load_base(name_or_path: str = DEFAULT_SCENARIO, pedestrian: str | None = None) -> Base:
    """The base scenario as its TOML table (validated once here), its data files' names
    made absolute (the variants parse without the scenario's folder)."""
    path = scenario_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"scenario {path.name}: invalid TOML: {exc}") from exc
    except OSError as exc:
        raise ConfigError(f"scenario {path}: cannot read: {exc.strerror}") from exc
    base = Base(with_absolute_data_files(data, path.parent))
    base.pedestrian = pedestrian or PEDESTRIAN_ID
    sc = parse_scenario(copy.deepcopy(base), where=path.name)
    if len(sc.icvs) != 1:
        raise ConfigError(f"scenario {path.name}: the experiment needs exactly one ICV, has {len(sc.icvs)}")
    if sc.icvs[0].loop == "open":  # the experiment drives it; a replayed view would still show it where it was
        raise ConfigError(f"scenario {path.name}: its ICV is open loop; the experiment drives it (import the scene "
                          f"with --loop closed, which leaves the recorded ego out of the roadside unit's replay)")
    if sc.world is not None:  # SUMO's world: the pedestrian is one of its [[sumo.persons]]
        if _sumo_person(base) is None:
            have = [p.id for p in sc.world.persons]
            raise ConfigError(f"scenario {path.name}: no [[sumo.persons]] {base.pedestrian!r} (--pedestrian ID names "
                              f"the one to time; its persons: {', '.join(have[:12]) or 'none'})")
    elif not any(a.id == base.pedestrian for a in sc.actors):
        walkers = [a.id for a in sc.actors if a.cls in ("pedestrian", "cyclist")]
        raise ConfigError(f"scenario {path.name}: no actor {base.pedestrian!r} (--pedestrian ID names the one to "
                          f"time; its pedestrians and cyclists: {', '.join(walkers[:12]) or 'none'})")
    arrival_distance_m(base)  # the pedestrian crosses the ICV's route ahead of it
    return base


def _crossing(base: dict) -> tuple[float, float | None]:
    """(distance [m] from the ICV's front at its start to the pedestrian's path along its
    own route, the recorded pedestrian's track time [s] at the crossing; None when the
    pedestrian is scripted)."""
    sc = parse_scenario(copy.deepcopy(base))
    icv = sc.icvs[0]
    pid = _ped(base)
    route = sc.site.route(icv.approach, icv.maneuver)
    from common.geometry import Polyline

    line = Polyline(route.centreline(route.lane_centre_col(icv.lane)))
    x, y, _ = sc.icv_start(icv)
    s_start, _ = line.project((x, y))
    ped_xy, track = _ped_path(sc, base)
    hit = _crossing_s(line, ped_xy)
    if hit is None:
        raise ConfigError(f"scenario: {pid}'s path does not cross the ICV's route")
    d = hit[0] - s_start - icv.length_m / 2
    if d <= 0:
        raise ConfigError(f"scenario: the ICV starts past {pid}'s path")
    tau = None if track is None else float(track.t[hit[1]] + hit[2] * (track.t[hit[1] + 1] - track.t[hit[1]]))
    return d, tau


def arrival_distance_m(base: dict) -> float:
    """Distance [m] from the ICV's front at its start to the pedestrian's path, along
    its own route (the ICV's lane centre line)."""
    return _crossing(base)[0]


def _crossing_s(line, path_xy) -> tuple[float, int, float] | None:
    """Where the polyline ``path_xy`` first crosses ``line`` within its length: (the arc
    length along ``line``, the index of the path's segment, the fraction along it)."""
    import numpy as np

    pts = np.asarray(path_xy, dtype=float)
    for i, (a, b) in enumerate(itertools.pairwise(pts)):
        sa, la = line.project(a)
        sb, lb = line.project(b)
        if not (0.0 < sa < line.length or 0.0 < sb < line.length):
            continue  # beside the line's ends: the sign of the offset says nothing there
        if la == 0.0:
            return sa, i, 0.0
        if la * lb < 0:
            f = la / (la - lb)
            return line.project(a + f * (b - a))[0], i, f
    return None


def point_table(base: dict, scheme: int, speed_mps: float) -> dict:
    """The base scenario's table for one point: initial speed = cruise speed, the
    scheme, the pedestrian timed to the ICV's arrival, the run's duration."""
    if scheme not in SCHEMES:
        raise ConfigError(f"scheme {scheme!r}: expected one of {', '.join(map(str, SCHEMES))}")
    if not (speed_mps > 0 and math.isfinite(speed_mps)):
        raise ConfigError(f"initial speed {speed_mps!r} must be > 0")
    d, tau = _crossing(base)
    t = copy.deepcopy(base)
    icv = t["icvs"][0]
    v_file = float(icv.get("speed_mps", 8.0))
    shift = d / speed_mps - d / v_file
    icv["speed_mps"] = icv["cruise_speed_mps"] = round(float(speed_mps), 6)
    t.setdefault("vehicle", {})["scheme"] = int(scheme)
    if t.get("world") == "sumo":  # a SUMO person: leaves so much later (earlier) as the ICV arrives
        person = next(p for p in t["sumo"]["persons"] if p.get("id") == _ped(base))
        depart = float(person.get("depart_s", 0.0)) + shift
        if depart < 0:
            raise ConfigError(f"initial speed {speed_mps:g} m/s: {_ped(base)} would have to leave before t=0 "
                              f"(the ICV starts {d:.1f} m before their path; lower the speed or start it further)")
        person["depart_s"] = round(depart, 6)
        t["duration_s"] = round(d / speed_mps + TAIL_S, 3)
        t["name"] = f"{base['name']}-s{scheme}-v{speed_mps:g}"
        return t
    ped = next(a for a in t["actors"] if a["id"] == _ped(base))
    prof = ped.get("speed", 0.0)
    if tau is not None:  # a recorded pedestrian: at its crossing when the ICV's front arrives
        ped["track_rate"], ped["track_offset_s"] = 1.0, round(tau - d / speed_mps, 6)
    elif isinstance(prof, list):
        ped["speed"] = _shift_profile(prof, shift, speed_mps, d)
    t["duration_s"] = round(d / speed_mps + TAIL_S, 3)
    t["name"] = f"{base['name']}-s{scheme}-v{speed_mps:g}"
    return t


def _shift_profile(prof: list, shift_s: float, speed_mps: float, d: float) -> list:
    """A piecewise-linear speed profile [[t_s, v_mps], ...] later by ``shift_s`` (earlier
    if negative), cut at t = 0; the pedestrian must still stand at t = 0 (the scene
    holds still before t0, so walking they would lose the distance before it)."""
    shifted = [[round(float(ts) + shift_s, 6), float(v)] for ts, v in prof]
    before = [p for p in shifted if p[0] < 0]
    after = [p for p in shifted if p[0] >= 0]
    if before:
        if not after or any(v > 0 for _, v in before) or after[0][1] > 0 and after[0][0] > 0:
            raise ConfigError(f"initial speed {speed_mps:g} m/s: the pedestrian would have to start before t=0 "
                              f"(the ICV starts {d:.1f} m before their path; lower the speed or start it further)")
        if after[0][0] > 0:
            after.insert(0, [0.0, 0.0])
    return after


def scenario_toml(base: dict, scheme: int, speed_mps: float) -> str:
    """:func:`point_table` as a TOML file, for ``vrc launch``."""
    return dump_toml(point_table(base, scheme, speed_mps))


def dump_toml(d: dict) -> str:
    """TOML for the tables a scenario uses: scalars, arrays of numbers/strings, tables
    and arrays of tables."""
    out: list[str] = []

    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            if not math.isfinite(v):
                raise ConfigError(f"cannot write {v!r} to TOML")
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise ConfigError(f"cannot write {type(v).__name__} to TOML")

    def is_table(v) -> bool:
        return isinstance(v, dict)

    def is_table_array(v) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    def table(prefix: str, t: dict) -> None:
        for k, v in t.items():
            if not is_table(v) and not is_table_array(v):
                out.append(f"{k} = {value(v)}")
        for k, v in t.items():
            name = f"{prefix}.{k}" if prefix else k
            if is_table(v):
                out.append(f"\n[{name}]")
                table(name, v)
            elif is_table_array(v):
                for item in v:
                    out.append(f"\n[[{name}]]")
                    table(name, item)

    table("", d)
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------------------- one run
@dataclass(frozen=True)
class Outcome:
    """One virtual-time run. ``safe``: no collision at all."""

    scheme: int
    speed_mps: float
    latency_ms: float
    loss: float
    safe: bool
    collisions: dict
    min_gap_pedestrian_m: float
    mean_accel_mps2: float
    passed: bool  # the front passed the pedestrian's path before the end of the run


def links_for(latency_ms: float, loss: float) -> dict[str, LinkSpec]:
    lat = parse_latency(f"{latency_ms:g}ms") if latency_ms > 0 else None
    return vehicle_cloud_links(lat, loss)


def run_point(base: dict, scheme: int, speed_mps: float, latency_ms: float = 0.0, loss: float = 0.0,
              seed: int | None = None) -> Outcome:
    from vrc.sim import T0_NS, run_virtual

    sc = parse_scenario(point_table(base, scheme, speed_mps))
    res = run_virtual(sc, links=links_for(latency_ms, loss), seed=seed, lead_s=LEAD_S, record=True)
    icv = sc.icvs[0]
    summ = res.vehicle(icv.id)
    pid = _ped(base)
    accel, passed = mean_acceleration(res.published, sc, icv, _ped_path(sc, base)[0], T0_NS)
    return Outcome(scheme, float(speed_mps), float(latency_ms), float(loss), not summ["collided"],
                   summ["collisions"], float(summ["min_gap_m"].get(pid, math.inf)), accel, passed)


def mean_acceleration(published, sc, icv, ped_xy, t0_ns: int) -> tuple[float, bool]:
    """(v(t_pass) - v0) / t_pass from the ICV's published states (see the module doc)."""
    import numpy as np

    frame = LocalFrame(sc.site_params.origin_lat_deg, sc.site_params.origin_lon_deg)
    key = keys.veh_state(sc.site_id, icv.id)
    a, b = np.asarray(ped_xy[0], float), np.asarray(ped_xy[-1], float)
    normal = np.array([-(b - a)[1], (b - a)[0]])
    x0, y0, _ = sc.icv_start(icv)
    side0 = float(np.dot(np.array([x0, y0]) - a, normal))
    last = None
    for _now, k, payload in published:
        if k != key:
            continue
        m = decode(payload, expect=VehicleState)
        t = (m.stamp_ns - t0_ns) / 1e9
        if t <= 0:
            continue
        x, y = frame.to_local(m.lat_deg, m.lon_deg)
        yaw = heading_to_yaw(m.heading_deg)
        front = np.array([x + math.cos(yaw) * icv.length_m / 2, y + math.sin(yaw) * icv.length_m / 2])
        last = (t, m.speed_mps)
        if float(np.dot(front - a, normal)) * side0 <= 0:
            return (m.speed_mps - icv.speed_mps) / t, True
    if last is None:
        return 0.0, False
    return (last[1] - icv.speed_mps) / last[0], False


# ----------------------------------------------------------------------------- bisection
@dataclass(frozen=True)
class Bisection:
    """``max_safe``: the highest safe speed found (None: not even ``lo`` is safe);
    ``min_unsafe``: the lowest unsafe one (None: ``hi`` is safe, so the answer is
    at least ``hi``); ``evaluations``: (speed, safe) in the order tried."""

    max_safe: float | None
    min_unsafe: float | None
    evaluations: tuple[tuple[float, bool], ...]

    @property
    def censored(self) -> str:
        if self.max_safe is None:
            return "below range"
        if self.min_unsafe is None:
            return "at or above range"
        return ""


def bisect_max_safe(is_safe: Callable[[float], bool], lo: float, hi: float, tol: float = TOL_MPS) -> Bisection:
    """The highest x in [lo, hi] with ``is_safe(x)``, to ``tol``, assuming safety is
    monotone (safe below some speed, unsafe above). Evaluates ``lo`` and ``hi`` first,
    then halves the bracket until it is at most ``tol`` wide."""
    _check_range(lo, hi, tol)
    evals: list[tuple[float, bool]] = []
    ev = _recorder(is_safe, evals)
    if not ev(lo):
        return Bisection(None, lo, tuple(evals))
    if ev(hi):
        return Bisection(hi, None, tuple(evals))
    return _bisect(ev, lo, hi, tol, evals)


def search_max_safe(probe: Callable[[float], tuple[bool, float]], lo: float, hi: float, tol: float = TOL_MPS,
                    scan: float = SCAN_MPS, fine: float = FINE_MPS, fine_gap_m: float = FINE_GAP_M) -> Bisection:
    """The top of the safe range that starts at ``lo``. ``probe(v)`` is (safe, min gap
    [m] to the pedestrian). Scans up from ``lo`` in steps of ``scan``, or of ``fine``
    once the last safe speed passed the pedestrian closer than ``fine_gap_m``, to the
    first unsafe speed, then bisects between it and the last safe one to ``tol``.

    Safety is not monotone in speed in this experiment: the pedestrian's timing moves
    against the 10 Hz cycles as the speed changes, so the vehicle reacts a cycle
    earlier or later and the gap it leaves is a sawtooth in speed; where that sawtooth
    grazes zero, safe and unsafe speeds alternate over a band 0.4 to 1 m/s wide. A
    bisection over the whole range can end on a safe island in that band; the scan
    stops at the band's first unsafe speed, unless that unsafe pocket is narrower than
    ``fine`` (the fine step applies where gaps are small, i.e. near such a band)."""
    _check_range(lo, hi, tol)
    if not (scan > 0 and fine > 0):
        raise ConfigError(f"the scan steps must be > 0, got {scan} and {fine}")
    evals: list[tuple[float, bool]] = []

    def ev(x: float) -> tuple[bool, float]:
        ok, gap = probe(x)
        evals.append((x, bool(ok)))
        return bool(ok), gap

    ok, gap = ev(lo)
    if not ok:
        return Bisection(None, lo, tuple(evals))
    a = lo
    while True:
        x = min(round(a + (fine if gap < fine_gap_m else scan), 6), hi)
        ok, gap = ev(x)
        if not ok:
            return _bisect(lambda v: ev(v)[0], a, x, tol, evals)
        if x >= hi:
            return Bisection(hi, None, tuple(evals))
        a = x


def _check_range(lo: float, hi: float, tol: float) -> None:
    if not (lo < hi) or not (tol > 0):
        raise ConfigError(f"bisection needs lo < hi and tol > 0, got lo={lo} hi={hi} tol={tol}")


def _recorder(is_safe: Callable[[float], bool], evals: list) -> Callable[[float], bool]:
    def ev(x: float) -> bool:
        ok = bool(is_safe(x))
        evals.append((x, ok))
        return ok
    return ev


def _bisect(ev: Callable[[float], bool], a: float, b: float, tol: float, evals: list) -> Bisection:
    """``a`` safe, ``b`` unsafe: halve until the bracket is at most ``tol`` wide."""
    while b - a > tol + 1e-12:
        mid = round((a + b) / 2, 6)
        if ev(mid):
            a = mid
        else:
            b = mid
    return Bisection(a, b, tuple(evals))


# ----------------------------------------------------------------------------- the sweep
@dataclass(frozen=True)
class Task:
    scheme: int
    latency_ms: float
    loss: float
    lo: float
    hi: float
    tol: float
    seed: int | None
    scan: float = SCAN_MPS


@dataclass(frozen=True)
class Row:
    scheme: int
    latency_ms: float
    loss: float
    max_safe_mps: float | None
    min_unsafe_mps: float | None
    censored: str
    runs: int
    mean_accel_at_8_mps2: float
    safe_at_8: bool
    min_gap_ped_at_8_m: float
    wall_s: float


_BASE: dict | None = None


def _init_worker(base: dict) -> None:
    global _BASE
    _BASE = base


def max_safe_speed(base: dict, scheme: int, latency_ms: float = 0.0, loss: float = 0.0, *, lo: float = SPEED_LO_MPS,
                   hi: float = SPEED_HI_MPS, tol: float = TOL_MPS, scan: float = SCAN_MPS,
                   seed: int | None = None) -> Bisection:
    """The max safe initial speed of one point (:func:`search_max_safe`)."""
    def probe(v: float) -> tuple[bool, float]:
        o = run_point(base, scheme, v, latency_ms, loss, seed)
        return o.safe, o.min_gap_pedestrian_m

    return search_max_safe(probe, lo, hi, tol, scan)


def run_task(task: Task, base: dict | None = None) -> Row:
    base = base if base is not None else _BASE
    t = time.perf_counter()
    b = max_safe_speed(base, task.scheme, task.latency_ms, task.loss, lo=task.lo, hi=task.hi, tol=task.tol,
                       scan=task.scan, seed=task.seed)
    at8 = run_point(base, task.scheme, ACCEL_AT_MPS, task.latency_ms, task.loss, task.seed)
    return Row(task.scheme, task.latency_ms, task.loss, b.max_safe, b.min_unsafe, b.censored, len(b.evaluations) + 1,
               round(at8.mean_accel_mps2, 4), at8.safe, round(at8.min_gap_pedestrian_m, 3),
               round(time.perf_counter() - t, 2))


def tasks_for(latencies: tuple, losses: tuple, lo: float, hi: float, tol: float, seed: int | None,
              scan: float = SCAN_MPS) -> list[Task]:
    """Scheme 1 once (it uses no cloud data), schemes 2 and 3 at every latency x loss;
    the no-impairment points first."""
    out = [Task(1, 0.0, 0.0, lo, hi, tol, seed, scan)]
    pts = sorted(((float(la), float(lo_)) for la in latencies for lo_ in losses),
                 key=lambda p: (p != (0.0, 0.0), p[1], p[0]))
    for lat, loss in pts:
        for s in (2, 3):
            out.append(Task(s, lat, loss, lo, hi, tol, seed, scan))
    return out


def sweep(base: dict, tasks: list[Task], jobs: int,
          progress: Callable[[Row, int, int], None] | None = None) -> list[Row]:
    rows: list[Row] = []
    if jobs <= 1:
        for task in tasks:
            rows.append(run_task(task, base))
            if progress:
                progress(rows[-1], len(rows), len(tasks))
        return rows
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(jobs, initializer=_init_worker, initargs=(base,)) as pool:
        for row in pool.imap_unordered(run_task, tasks):
            rows.append(row)
            if progress:
                progress(row, len(rows), len(tasks))
    return rows


# ----------------------------------------------------------------------------- outputs
def _fmt_speed(r: Row) -> str:
    if r.max_safe_mps is None:
        return f"< {r.min_unsafe_mps:g}"
    if r.min_unsafe_mps is None:
        return f">= {r.max_safe_mps:g}"
    return f"{r.max_safe_mps:.2f}"


def read_csv(path: Path) -> list[Row]:
    """The rows of a ``max_safe_speed.csv`` (to redraw a table or plot)."""
    conv = {"scheme": int, "runs": int, "safe_at_8": lambda v: v == "True", "censored": str}
    rows = []
    with open(path, newline="") as fh:
        for rec in csv.DictReader(fh):
            fields = {k: (None if v == "" and k != "censored" else conv.get(k, float)(v)) for k, v in rec.items()}
            rows.append(Row(**fields))
    return rows


def write_csv(rows: list[Row], path: Path) -> None:
    names = list(asdict(rows[0]).keys()) if rows else [f for f in Row.__dataclass_fields__]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=names)
        w.writeheader()
        for r in sorted(rows, key=lambda r: (r.scheme, r.loss, r.latency_ms)):
            w.writerow({k: ("" if v is None else v) for k, v in asdict(r).items()})


def _change_pct(a: float, b: float) -> str:
    return f"{100.0 * (a - b) / b:+.1f} %" if b else "n/a"


def render_table(rows: list[Row], meta: dict) -> str:
    by = {(r.scheme, r.latency_ms, r.loss): r for r in rows}
    base = {s: by.get((s, 0.0, 0.0)) for s in SCHEMES}
    lines = [
        (f"Scenario `{meta['scenario']}`, seed {meta['seed']}, initial speeds searched in "
        f"[{meta['lo']:g}, {meta['hi']:g}] m/s (a scan up in {meta.get('scan', SCAN_MPS):g} m/s steps, "
        f"{FINE_MPS:g} m/s once the gap to the pedestrian is under {FINE_GAP_M:g} m, to the first "
        f"unsafe speed, then bisection to {meta['tol']:g} m/s), braking at most 4.0 m/s2; "
        "safe = no collision at all. Mean acceleration at 8.0 m/s initial speed, over the approach "
        "until the front passes the pedestrian's path."),
        "",
        "No network impairment (schemes 2 and 3: vehicle-cloud latency 0, loss 0):",
        "",
        "| scheme | uses | max safe initial speed, ours | paper | mean acceleration at 8 m/s, ours | paper |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for s in SCHEMES:
        r = base[s]
        ours_v = _fmt_speed(r) + " m/s" if r else "-"
        ours_a = (f"{r.mean_accel_at_8_mps2:.3f} m/s2" + ("" if r.safe_at_8 else " (collided)")) if r else "-"
        lines.append(f"| {s} | {SCHEME_NAMES[s]} | {ours_v} | {PAPER[s][0]:g} m/s | {ours_a} | {PAPER[s][1]:g} m/s2 |")
    r2, r3 = base[2], base[3]
    if r2 and r3 and r3.max_safe_mps is not None:
        red = _change_pct(r3.max_safe_mps, ACCEL_AT_MPS)
        dec = (_change_pct(abs(r3.mean_accel_at_8_mps2), abs(r2.mean_accel_at_8_mps2))
               if r2.mean_accel_at_8_mps2 else "n/a")
        lines += ["", (f"Headline (scheme 3): max safe initial speed over 8 m/s {red} "
                       f"(paper {PAPER_REDUNDANCY_PCT:+.1f} %); "
                  f"mean deceleration at 8 m/s against scheme 2 {dec} (paper {PAPER_DECEL_CHANGE_PCT:+.2f} %).")]
    lats = sorted({r.latency_ms for r in rows})
    losses = sorted({r.loss for r in rows})
    if len(lats) > 1 or len(losses) > 1:
        lines += ["", ("Max safe initial speed [m/s] against vehicle-cloud latency (both directions) and loss; "
                  f"scheme 1 (no cloud data) is {_fmt_speed(base[1]) if base[1] else '-'} throughout:"), ""]
        lines.append("| scheme | loss | " + " | ".join(f"{la:g} ms" for la in lats) + " |")
        lines.append("| --- | --- | " + " | ".join("---" for _ in lats) + " |")
        for s in (2, 3):
            for loss in losses:
                cells = [(_fmt_speed(by[(s, la, loss)]) if (s, la, loss) in by else "-") for la in lats]
                lines.append(f"| {s} | {loss * 100:g} % | " + " | ".join(cells) + " |")
    lines += ["", f"{meta['runs']} virtual-time runs in {meta['wall_s']:.0f} s with {meta['jobs']} job(s)."]
    return "\n".join(lines) + "\n"


def plot(rows: list[Row], path: Path, meta: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=120)
    lats = sorted({r.latency_ms for r in rows})
    losses = sorted({r.loss for r in rows})
    styles = {0.0: "-", 0.1: "--", 0.3: ":"}
    colours = {1: "tab:red", 2: "tab:blue", 3: "tab:green"}
    s1 = next((r for r in rows if r.scheme == 1), None)
    if s1 and s1.max_safe_mps is not None:
        ax.plot(lats, [s1.max_safe_mps] * len(lats), color=colours[1], marker="o", label="scheme 1: " + SCHEME_NAMES[1])
    for s in (2, 3):
        for loss in losses:
            pts = sorted((r.latency_ms, r.max_safe_mps) for r in rows
                         if r.scheme == s and r.loss == loss and r.max_safe_mps is not None)
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], color=colours[s], linestyle=styles.get(loss, "-."),
                        marker="o", label=f"scheme {s}: {SCHEME_NAMES[s]}, loss {loss * 100:g} %")
    for s in SCHEMES:  # the paper's figures (no latency given there)
        ax.axhline(PAPER[s][0], color=colours[s], linewidth=0.8, linestyle="-.", alpha=0.5)
        ax.annotate(f"paper, scheme {s}: {PAPER[s][0]:g}", (1.0, PAPER[s][0]), xycoords=("axes fraction", "data"),
                    xytext=(-4, 2 if s != 2 else -9), textcoords="offset points", ha="right", fontsize=7,
                    color=colours[s], alpha=0.8)
    ax.set_xlabel("vehicle-cloud latency, each direction [ms]")
    ax.set_ylabel("max safe initial speed [m/s]")
    ax.set_title(f"Max safe initial speed, braking at most 4 m/s2 ({meta['scenario']})", fontsize=9)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ----------------------------------------------------------------------------- collision probability
# ``collision-probability``: the three schemes over latency and loss as the share of randomised
# variants of the scene that end in a collision, with a Wilson score interval. A variant draws
# the ICV's initial (and cruise) speed, the pedestrian's timing against the collision course and
# their running speed, and the seed of the run (sensor noise, link loss); the same variants run at
# every scheme and point, so the points differ by the scheme and the network only.
CP_VARIANTS = 200
CP_CONFIDENCE = 0.95
CP_LATENCIES_MS = (0, 100, 300, 500)
CP_LOSSES = (0.0, 0.3)
CP_QUICK_VARIANTS = 12
CP_QUICK_LATENCIES_MS = (0, 300)
CP_QUICK_LOSSES = (0.0,)
ICV_SPEED_RANGE_MPS = (6.0, 10.0)  # around the paper's 8 m/s initial braking speed
PED_SHIFT_RANGE_S = (-0.75, 0.75)  # the pedestrian's arrival in the lane's middle against the ICV's front's
PED_SPEED_RANGE = (0.75, 1.25)  # factor on the pedestrian's speeds (3 m/s in the shipped scene)


@dataclass(frozen=True)
class Variant:
    """One randomised variant: the ICV's initial speed; the pedestrian's arrival in the middle of
    the ICV's lane ``ped_shift_s`` after the ICV's front would reach their path at that speed (0:
    a collision course if the ICV does not react); their speeds times ``ped_speed_factor`` (the
    arrival kept); the seed of the run."""

    index: int
    icv_speed_mps: float
    ped_shift_s: float
    ped_speed_factor: float
    seed: int


def draw_variants(n: int, seed: int, icv_speed=ICV_SPEED_RANGE_MPS, ped_shift=PED_SHIFT_RANGE_S,
                  ped_speed=PED_SPEED_RANGE) -> list[Variant]:
    """``n`` variants, uniform over the ranges, reproducible from ``seed``."""
    import numpy as np

    if n < 1:
        raise ConfigError(f"--variants {n} must be >= 1")
    for name, (a, b) in (("ICV speed", icv_speed), ("pedestrian shift", ped_shift), ("pedestrian speed", ped_speed)):
        if not (math.isfinite(a) and math.isfinite(b) and a <= b):
            raise ConfigError(f"{name} range [{a}, {b}] must be finite with lo <= hi")
    if icv_speed[0] <= 0 or ped_speed[0] <= 0:
        raise ConfigError("the ICV speed and the pedestrian speed factor must be > 0")
    rng = np.random.default_rng(seed)
    v = rng.uniform(*icv_speed, n)
    dt = rng.uniform(*ped_shift, n)
    k = rng.uniform(*ped_speed, n)
    seeds = rng.integers(0, 2**31 - 1, n)
    return [Variant(i, round(float(v[i]), 4), round(float(dt[i]), 4), round(float(k[i]), 4), int(seeds[i]))
            for i in range(n)]


def variant_table(base: dict, scheme: int, variant: Variant) -> dict:
    """The scenario of one variant (:func:`point_table` at its speed, then the pedestrian's profile
    sped up by the factor about their arrival and shifted): speeds times k and times t mapped to
    t_a + (t - t_a) / k + shift, t_a = the ICV's nominal arrival, so every stretch of their path is
    covered k times faster and the arrival moves by the shift alone."""
    t = point_table(base, scheme, variant.icv_speed_mps)
    d, tau = _crossing(base)
    t_a = d / variant.icv_speed_mps
    ped = next(a for a in t["actors"] if a["id"] == _ped(base))
    prof = ped.get("speed", 0.0)
    k, dt = variant.ped_speed_factor, variant.ped_shift_s
    if tau is not None:  # recorded: at track time tau + k (t - t_a - dt), k times as fast
        ped["track_rate"], ped["track_offset_s"] = round(k, 6), round(tau - k * (t_a + dt), 6)
    elif isinstance(prof, list):
        moved = [[t_a + (float(ts) - t_a) / k + dt, float(vv) * k] for ts, vv in prof]
        ped["speed"] = _shift_profile(moved, 0.0, variant.icv_speed_mps, d)
    elif "track" not in ped:
        ped["speed"] = float(prof) * k
    t["duration_s"] = round(t["duration_s"] + max(dt, 0.0) + max(0.0, 1.0 / k - 1.0) * TAIL_S, 3)
    t["name"] = f"{base['name']}-s{scheme}-variant{variant.index}"
    return t


@dataclass(frozen=True)
class VariantOutcome:
    scheme: int
    latency_ms: float
    loss: float
    variant: int
    collided: bool
    collided_pedestrian: bool
    min_gap_pedestrian_m: float


def run_variant(base: dict, scheme: int, variant: Variant, latency_ms: float = 0.0,
                loss: float = 0.0) -> VariantOutcome:
    """One variant at one point, in virtual time."""
    from vrc.sim import run_virtual

    sc = parse_scenario(variant_table(base, scheme, variant))
    res = run_virtual(sc, links=links_for(latency_ms, loss), seed=variant.seed, lead_s=LEAD_S)
    summ = res.vehicle(sc.icvs[0].id)
    pid = _ped(base)
    return VariantOutcome(scheme, float(latency_ms), float(loss), variant.index, bool(summ["collided"]),
                          pid in summ["collisions"], float(summ["min_gap_m"].get(pid, math.inf)))


def wilson_interval(k: int, n: int, confidence: float = CP_CONFIDENCE) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion, ``k`` successes in ``n`` trials."""
    from statistics import NormalDist

    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k={k} n={n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence {confidence} must be in (0, 1)")
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class ProbRow:
    scheme: int
    latency_ms: float
    loss: float
    variants: int
    collisions: int
    pedestrian_collisions: int
    p_collision: float
    ci_lo: float
    ci_hi: float
    min_gap_ped_median_m: float
    saved_vs_scheme1: int = 0  # variants scheme 1 collides in and this point does not (the same variants)
    lost_vs_scheme1: int = 0  # and the other way round
    mcnemar_p: float = 1.0  # exact two-sided McNemar test of the two counts


def mcnemar_exact_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value of ``b`` and ``c`` discordant pairs (a binomial test of
    min(b, c) in b + c trials at 1/2)."""
    if b < 0 or c < 0:
        raise ValueError(f"counts must be >= 0, got {b} and {c}")
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2**n
    return min(1.0, 2.0 * tail)


def summarise(outcomes: list[VariantOutcome], confidence: float = CP_CONFIDENCE) -> list[ProbRow]:
    """One row per (scheme, latency, loss): the collision share and its Wilson interval."""
    from statistics import median

    groups: dict[tuple, list[VariantOutcome]] = {}
    for o in outcomes:
        groups.setdefault((o.scheme, o.latency_ms, o.loss), []).append(o)
    ref = {o.variant: o.collided for o in groups.get((1, 0.0, 0.0), [])}
    rows = []
    for (s, la, lo), os_ in sorted(groups.items()):
        n, k = len(os_), sum(o.collided for o in os_)
        ci = wilson_interval(k, n, confidence)
        saved = sum(ref[o.variant] and not o.collided for o in os_ if o.variant in ref)
        lost = sum(o.collided and not ref[o.variant] for o in os_ if o.variant in ref)
        rows.append(ProbRow(s, la, lo, n, k, sum(o.collided_pedestrian for o in os_), round(k / n, 4),
                            round(ci[0], 4), round(ci[1], 4), round(median(o.min_gap_pedestrian_m for o in os_), 3),
                            saved, lost, float(f"{mcnemar_exact_p(saved, lost):.3g}")))
    return rows


def read_variants(path: Path) -> list[VariantOutcome]:
    """The runs of a ``variants.csv`` (to redraw the table)."""
    out = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            out.append(VariantOutcome(int(r["scheme"]), float(r["latency_ms"]), float(r["loss"]), int(r["variant"]),
                                      r["collided"] == "True", r["collided_pedestrian"] == "True",
                                      float(r["min_gap_pedestrian_m"])))
    return out


def cp_points(latencies, losses) -> list[tuple[int, float, float]]:
    """(scheme, latency, loss): scheme 1 once (it uses no cloud data), 2 and 3 at every point."""
    pts = [(1, 0.0, 0.0)]
    for la, lo in sorted((float(a), float(b)) for a in latencies for b in losses):
        pts += [(2, la, lo), (3, la, lo)]
    return pts


def _cp_job(job: tuple) -> VariantOutcome:
    scheme, latency_ms, loss, variant = job
    return run_variant(_BASE, scheme, variant, latency_ms, loss)


def collision_probability(base: dict, variants: list[Variant], points, jobs: int = 1,
                          progress: Callable[[int, int], None] | None = None) -> list[VariantOutcome]:
    """Every variant at every point; ``jobs`` worker processes."""
    work = [(s, la, lo, v) for s, la, lo in points for v in variants]
    out: list[VariantOutcome] = []
    if jobs <= 1:
        _init_worker(base)
        results = map(_cp_job, work)
        pool = None
    else:
        pool = multiprocessing.get_context("spawn").Pool(jobs, initializer=_init_worker, initargs=(base,))
        results = pool.imap_unordered(_cp_job, work, chunksize=4)
    try:
        for o in results:
            out.append(o)
            if progress:
                progress(len(out), len(work))
    finally:
        if pool is not None:
            pool.terminate()
    return out


def render_prob_table(rows: list[ProbRow], meta: dict) -> str:
    """Markdown: collision probability [%] with its interval, per scheme and loss against latency."""
    by = {(r.scheme, r.latency_ms, r.loss): r for r in rows}
    lats = sorted({r.latency_ms for r in rows if r.scheme != 1})
    losses = sorted({r.loss for r in rows if r.scheme != 1})

    def cell(r: ProbRow | None) -> str:
        if r is None:
            return "-"
        return f"{100 * r.p_collision:.1f} % [{100 * r.ci_lo:.1f}, {100 * r.ci_hi:.1f}]"

    pct = round(100 * meta["confidence"])
    lines = [(f"Scenario `{meta['scenario']}`, {meta['variants']} variants (seed {meta['seed']}): ICV initial "
              f"speed uniform in [{meta['icv_speed'][0]:g}, {meta['icv_speed'][1]:g}] m/s, the pedestrian's arrival "
              f"in the ICV's lane {meta['ped_shift'][0]:+g} to {meta['ped_shift'][1]:+g} s against the collision "
              f"course, their speed x [{meta['ped_speed'][0]:g}, {meta['ped_speed'][1]:g}], a seed each; the same "
              f"variants at every point. Collision = any contact; {pct} % Wilson score intervals."),
             "", "| scheme | uses | loss | " + " | ".join(f"{la:g} ms" for la in lats) + " |",
             "| --- | --- | --- | " + " | ".join("---:" for _ in lats) + " |"]
    s1 = by.get((1, 0.0, 0.0))
    if s1:
        lines.append(f"| 1 | {SCHEME_NAMES[1]} | any | " + " | ".join(cell(s1) for _ in lats) + " |")
    for s in (2, 3):
        for lo in losses:
            lines.append(f"| {s} | {SCHEME_NAMES[s]} | {lo * 100:g} % | "
                         + " | ".join(cell(by.get((s, la, lo))) for la in lats) + " |")
    paired = [r for r in rows if r.scheme != 1]
    if s1 and paired:
        lines += ["", ("Against scheme 1 on the same variants: variants saved (scheme 1 collides, this one does "
                       "not) / lost (the other way round), exact McNemar p:"), "",
                  "| scheme | loss | " + " | ".join(f"{la:g} ms" for la in lats) + " |",
                  "| --- | --- | " + " | ".join("---:" for _ in lats) + " |"]
        for s in (2, 3):
            for lo in losses:
                cells = []
                for la in lats:
                    r = by.get((s, la, lo))
                    cells.append("-" if r is None else
                                 f"{r.saved_vs_scheme1} / {r.lost_vs_scheme1}, p {r.mcnemar_p:.2g}")
                lines.append(f"| {s} | {lo * 100:g} % | " + " | ".join(cells) + " |")
    lines += ["", f"{meta['runs']} virtual-time runs in {meta['wall_s']:.0f} s with {meta['jobs']} job(s)."]
    return "\n".join(lines) + "\n"


def _floats(text: str, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ConfigError(f"{what} {text!r}: expected numbers separated by commas") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{what} {text!r}: expected finite numbers separated by commas")
    return vals


def _range(text: str, what: str) -> tuple[float, float]:
    vals = _floats(text, what)
    if len(vals) != 2 or vals[0] > vals[1]:
        raise ConfigError(f"{what} {text!r}: expected LO,HI with LO <= HI")
    return vals[0], vals[1]


def write_probability(out: Path, rows: list[ProbRow], outcomes: list[VariantOutcome], variants: list[Variant] | None,
                      meta: dict) -> str:
    """``collision_probability.csv``, ``variants.csv`` (when the variants are given), ``meta.json`` and
    ``table.md`` in ``out``; returns the table."""
    import json

    with open(out / "collision_probability.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(ProbRow.__dataclass_fields__))
        w.writeheader()
        w.writerows(asdict(r) for r in rows)
    if variants is not None:
        by_index = {v.index: v for v in variants}
        with open(out / "variants.csv", "w", newline="") as fh:
            fields = list(VariantOutcome.__dataclass_fields__) + ["icv_speed_mps", "ped_shift_s", "ped_speed_factor",
                                                                  "seed"]
            w = csv.DictWriter(fh, fieldnames=fields)
            w.writeheader()
            for o in sorted(outcomes, key=lambda o: (o.scheme, o.loss, o.latency_ms, o.variant)):
                v = by_index[o.variant]
                w.writerow({**asdict(o), "icv_speed_mps": v.icv_speed_mps, "ped_shift_s": v.ped_shift_s,
                            "ped_speed_factor": v.ped_speed_factor, "seed": v.seed})
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    table = render_prob_table(rows, meta)
    (out / "table.md").write_text(table)
    return table


def redraw_probability(folder: Path) -> int:
    """``collision-probability --table-from DIR``: the table and summary again from a run's
    ``variants.csv`` and ``meta.json``."""
    import json

    try:
        meta = json.loads((folder / "meta.json").read_text())
        outcomes = read_variants(folder / "variants.csv")
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"--table-from {folder}: not a collision-probability folder ({exc})") from None
    if not outcomes:
        raise ConfigError(f"--table-from {folder}: variants.csv holds no runs")
    rows = summarise(outcomes, meta.get("confidence", CP_CONFIDENCE))
    print(write_probability(folder, rows, outcomes, None, meta))
    return 0


def run_probability(args: argparse.Namespace) -> int:
    """``collision-probability``: every variant at every point; the table, CSVs."""
    if args.table_from:
        return redraw_probability(Path(args.table_from))
    if args.jobs < 1:
        raise ConfigError(f"--jobs {args.jobs} must be >= 1")
    if not 0.0 < args.confidence < 1.0:
        raise ConfigError(f"--confidence {args.confidence} must be in (0, 1)")
    lats = _floats(args.latencies, "--latencies") if args.latencies else (
        CP_QUICK_LATENCIES_MS if args.quick else CP_LATENCIES_MS)
    losses = _floats(args.losses, "--losses") if args.losses else (CP_QUICK_LOSSES if args.quick else CP_LOSSES)
    if any(la < 0 for la in lats) or any(not 0.0 <= lo <= 1.0 for lo in losses):
        raise ConfigError("--latencies must be >= 0 and --losses in [0, 1]")
    n = args.variants if args.variants is not None else (CP_QUICK_VARIANTS if args.quick else CP_VARIANTS)
    ranges = {"icv_speed": _range(args.icv_speed, "--icv-speed"), "ped_shift": _range(args.ped_shift, "--ped-shift"),
              "ped_speed": _range(args.ped_speed, "--ped-speed")}
    base = load_base(args.scenario, args.pedestrian)
    if _sumo_person(base) is not None:
        raise ConfigError(f"scenario {base['name']}: collision-probability varies a scripted pedestrian's speed "
                          f"profile; a SUMO person has none (max-safe-speed, scan and scenario take it)")
    seed = args.seed if args.seed is not None else int(base.get("seed", 0))
    variants = draw_variants(n, seed, **ranges)
    for v in (min(variants, key=lambda v: v.icv_speed_mps), max(variants, key=lambda v: v.icv_speed_mps)):
        variant_table(base, 1, Variant(v.index, v.icv_speed_mps, ranges["ped_shift"][0], ranges["ped_speed"][0], 0))
    points = cp_points(lats, losses)
    out = Path(args.out or f"runs/collision-probability-{time.strftime('%Y%m%d-%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    print(f"{len(points)} points x {n} variants ({base['name']}, {args.jobs} job(s)) -> {out}", file=sys.stderr,
          flush=True)
    t0 = time.perf_counter()
    step = max(1, len(points) * n // 20)

    def progress(done: int, total: int) -> None:
        if done % step == 0 or done == total:
            print(f"[{done}/{total}] {time.perf_counter() - t0:6.0f}s", file=sys.stderr, flush=True)

    outcomes = collision_probability(base, variants, points, args.jobs, progress)
    wall = time.perf_counter() - t0
    rows = summarise(outcomes, args.confidence)
    meta = {"scenario": base["name"], "seed": seed, "variants": n, "confidence": args.confidence, **ranges,
            "runs": len(outcomes), "wall_s": wall, "jobs": args.jobs}
    table = write_probability(out, rows, outcomes, variants, meta)
    print(table)
    print(f"wrote {out / 'collision_probability.csv'}, {out / 'variants.csv'}, {out / 'table.md'} ({wall:.0f} s)",
          file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- CLI
PED_HELP = ("the actor timed against the ICV (default ped-1); in an imported scene a recorded pedestrian "
            "or cyclist whose track crosses the ego's route")


def build_parser() -> ArgParser:
    p = ArgParser(prog="vrc experiment", description="The RiskOcc paper's three-scheme safety experiment in "
                  "virtual time: max safe initial speed per scheme (a scan up, then bisection), "
                  "the mean acceleration at 8 m/s, "
                  "swept over vehicle-cloud latency and loss.", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sub = p.add_subparsers(dest="experiment", required=True, metavar="EXPERIMENT")
    m = sub.add_parser("max-safe-speed", help="max safe initial speed per scheme, over latency and loss",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    m.error = p.error  # type: ignore[method-assign]  # one 'Error: ...' line and exit 2
    m.add_argument("--scenario", default=DEFAULT_SCENARIO, help="base scenario file or shipped name")
    m.add_argument("--pedestrian", default=None, metavar="ID", help=PED_HELP)
    m.add_argument("--out", default=None, metavar="DIR", help="output folder (default: runs/experiment-<time>)")
    m.add_argument("--quick", action="store_true",
                   help=f"a coarse subset for a smoke run: latency {', '.join(map(str, QUICK_LATENCIES_MS))} ms, "
                        f"no loss, to {QUICK_TOL_MPS} m/s")
    m.add_argument("--seed", type=int, default=None, help="seed of every run (default: the scenario's)")
    m.add_argument("--jobs", type=int, default=1, metavar="N", help="worker processes, one point each")
    m.add_argument("--lo", type=float, default=SPEED_LO_MPS, help="lowest initial speed searched [m/s]")
    m.add_argument("--hi", type=float, default=SPEED_HI_MPS, help="highest initial speed searched [m/s]")
    m.add_argument("--tol", type=float, default=None,
                   help=f"bisection tolerance [m/s] (default {TOL_MPS}, --quick {QUICK_TOL_MPS})")
    m.add_argument("--scan", type=float, default=None,
                   help=f"step [m/s] of the scan up from --lo before the bisection, where the vehicle passes the "
                        f"pedestrian {FINE_GAP_M:g} m or more away ({FINE_MPS:g} m/s where closer) "
                        f"(default {SCAN_MPS}, --quick {QUICK_SCAN_MPS})")

    def point_args(q: argparse.ArgumentParser, speed: bool) -> None:
        q.error = p.error  # type: ignore[method-assign]
        q.add_argument("--scenario", default=DEFAULT_SCENARIO, help="base scenario file or shipped name")
        q.add_argument("--pedestrian", default=None, metavar="ID", help=PED_HELP)
        q.add_argument("--scheme", type=int, required=True, choices=SCHEMES, help="1, 2 or 3")
        if speed:
            q.add_argument("--speed", type=float, required=True, help="initial speed [m/s]")

    sc = sub.add_parser("scan", help="every speed of a range at one point: safe, min gap, collision time",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    point_args(sc, speed=False)
    sc.add_argument("--latency", type=float, default=0.0, metavar="MS", help="vehicle-cloud latency, each way [ms]")
    sc.add_argument("--loss", type=float, default=0.0, help="vehicle-cloud loss probability, each way")
    sc.add_argument("--from", dest="v_from", type=float, required=True, help="first initial speed [m/s]")
    sc.add_argument("--to", dest="v_to", type=float, required=True, help="last initial speed [m/s]")
    sc.add_argument("--step", type=float, default=0.1, help="speed step [m/s]")
    sc.add_argument("--seed", type=int, default=None, help="seed of every run (default: the scenario's)")
    sc.add_argument("--jobs", type=int, default=1, metavar="N", help="worker processes")
    sc.add_argument("--csv", default=None, metavar="FILE", help="also write the rows as CSV")
    cp = sub.add_parser("collision-probability",
                        help="collision probability per scheme, latency and loss over randomised variants, "
                             "with confidence intervals", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    cp.error = p.error  # type: ignore[method-assign]
    cp.add_argument("--scenario", default=DEFAULT_SCENARIO, help="base scenario file or shipped name")
    cp.add_argument("--pedestrian", default=None, metavar="ID", help=PED_HELP)
    cp.add_argument("--out", default=None, metavar="DIR",
                    help="output folder (default: runs/collision-probability-<time>)")
    cp.add_argument("--quick", action="store_true",
                    help=f"a smoke run: {CP_QUICK_VARIANTS} variants, latency "
                         f"{', '.join(map(str, CP_QUICK_LATENCIES_MS))} ms, no loss")
    cp.add_argument("--variants", type=int, default=None,
                    help=f"randomised variants per point (default {CP_VARIANTS}, --quick {CP_QUICK_VARIANTS})")
    cp.add_argument("--latencies", default=None, metavar="MS,MS,...",
                    help=f"vehicle-cloud latencies, each way [ms] (default {','.join(map(str, CP_LATENCIES_MS))})")
    cp.add_argument("--losses", default=None, metavar="P,P,...",
                    help=f"vehicle-cloud loss probabilities, each way (default {','.join(map(str, CP_LOSSES))})")
    cp.add_argument("--icv-speed", default=",".join(map(str, ICV_SPEED_RANGE_MPS)), metavar="LO,HI",
                    help="range of the ICV's initial speed [m/s]")
    cp.add_argument("--ped-shift", default=",".join(map(str, PED_SHIFT_RANGE_S)), metavar="LO,HI",
                    help="range of the pedestrian's arrival in the ICV's lane against the collision course [s]")
    cp.add_argument("--ped-speed", default=",".join(map(str, PED_SPEED_RANGE)), metavar="LO,HI",
                    help="range of the factor on the pedestrian's speeds")
    cp.add_argument("--confidence", type=float, default=CP_CONFIDENCE, help="level of the Wilson score intervals")
    cp.add_argument("--seed", type=int, default=None, help="seed of the variants' draw (default: the scenario's)")
    cp.add_argument("--jobs", type=int, default=1, metavar="N", help="worker processes")
    cp.add_argument("--table-from", default=None, metavar="DIR",
                    help="run nothing: redraw the table and summary from a finished run's folder")
    pt = sub.add_parser("scenario", help="write one point's scenario as TOML, to run it live with vrc launch",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    point_args(pt, speed=True)
    pt.add_argument("--out", required=True, metavar="FILE", help="the TOML file to write")
    return p


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt  # SIGTERM as Ctrl-C: the pool's workers are terminated on the way out


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        previous = signal.signal(signal.SIGTERM, _interrupt)
        try:
            return {"max-safe-speed": run, "scan": run_scan, "scenario": run_scenario,
                    "collision-probability": run_probability}[args.experiment](args)
        finally:
            signal.signal(signal.SIGTERM, previous)

    return guard(body)


def run(args: argparse.Namespace) -> int:
    """The body of ``max-safe-speed`` (parsed arguments in, exit status out)."""
    if args.jobs < 1:
        raise ConfigError(f"--jobs {args.jobs} must be >= 1")
    if not (0 < args.lo < args.hi):
        raise ConfigError(f"need 0 < --lo < --hi, got {args.lo} and {args.hi}")
    tol = args.tol if args.tol is not None else (QUICK_TOL_MPS if args.quick else TOL_MPS)
    if not tol > 0:
        raise ConfigError(f"--tol {tol} must be > 0")
    scan = args.scan if args.scan is not None else (QUICK_SCAN_MPS if args.quick else SCAN_MPS)
    if not scan > 0:
        raise ConfigError(f"--scan {scan} must be > 0")
    base = load_base(args.scenario, args.pedestrian)
    point_table(base, 1, args.hi)  # the pedestrian can be timed over the whole range
    seed = args.seed if args.seed is not None else int(base.get("seed", 0))
    out = Path(args.out or f"runs/experiment-{time.strftime('%Y%m%d-%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    lats, losses = (QUICK_LATENCIES_MS, QUICK_LOSSES) if args.quick else (LATENCIES_MS, LOSSES)
    tasks = tasks_for(lats, losses, args.lo, args.hi, tol, seed, scan)
    print(f"{len(tasks)} points ({base['name']}, [{args.lo:g}, {args.hi:g}] m/s to {tol:g} m/s, "
          f"{args.jobs} job(s)) -> {out}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()

    def progress(r: Row, done: int, total: int) -> None:
        print(f"[{done}/{total}] {time.perf_counter() - t0:6.0f}s  scheme {r.scheme}  latency {r.latency_ms:g} ms  "
              f"loss {r.loss * 100:g} %:  max safe {_fmt_speed(r)} m/s  mean accel at 8 m/s "
              f"{r.mean_accel_at_8_mps2:.3f} m/s2{'' if r.safe_at_8 else ' (collided)'}  ({r.runs} runs, "
              f"{r.wall_s:.0f}s)", file=sys.stderr, flush=True)

    rows = sweep(base, tasks, args.jobs, progress)
    wall = time.perf_counter() - t0
    meta = {"scenario": base["name"], "seed": seed, "lo": args.lo, "hi": args.hi, "tol": tol, "scan": scan,
            "jobs": args.jobs,
            "runs": sum(r.runs for r in rows), "wall_s": wall}
    write_csv(rows, out / "max_safe_speed.csv")
    table = render_table(rows, meta)
    (out / "table.md").write_text(table)
    plot(rows, out / "max_safe_speed.png", meta)
    print(table)
    print(f"wrote {out / 'max_safe_speed.csv'}, {out / 'table.md'}, {out / 'max_safe_speed.png'} "
          f"({wall:.0f} s)", file=sys.stderr)
    return 0


def _scan_one(job: tuple) -> Outcome:
    base, scheme, speed, latency_ms, loss, seed = job
    return run_point(base, scheme, speed, latency_ms, loss, seed)


def run_scan(args: argparse.Namespace) -> int:
    """``scan``: one virtual-time run per speed of a range, one line each (and CSV)."""
    if not (0 < args.v_from <= args.v_to) or not args.step > 0:
        raise ConfigError(f"need 0 < --from <= --to and --step > 0, got {args.v_from}, {args.v_to}, {args.step}")
    if args.latency < 0 or not (0.0 <= args.loss <= 1.0):
        raise ConfigError(f"need --latency >= 0 and --loss in [0, 1], got {args.latency} and {args.loss}")
    if args.jobs < 1:
        raise ConfigError(f"--jobs {args.jobs} must be >= 1")
    base = load_base(args.scenario, args.pedestrian)
    seed = args.seed if args.seed is not None else int(base.get("seed", 0))
    n = math.floor((args.v_to - args.v_from) / args.step + 1e-9) + 1
    speeds = [round(args.v_from + k * args.step, 6) for k in range(n)]
    point_table(base, args.scheme, max(speeds))  # the pedestrian can be timed for the fastest one
    jobs = [(base, args.scheme, v, args.latency, args.loss, seed) for v in speeds]
    print(f"scheme {args.scheme}, latency {args.latency:g} ms, loss {args.loss * 100:g} %, seed {seed}: "
          f"{len(speeds)} runs", file=sys.stderr, flush=True)
    print(f"{'speed m/s':>9}  {'safe':<4}  {'min gap m':>9}  collision at s")
    rows = []
    if args.jobs == 1:
        outcomes = map(_scan_one, jobs)
        pool = None
    else:
        pool = multiprocessing.get_context("spawn").Pool(args.jobs)
        outcomes = pool.imap(_scan_one, jobs)
    try:
        for o in outcomes:
            hit = o.collisions.get(_ped(base), min(o.collisions.values(), default=None))
            print(f"{o.speed_mps:9.2f}  {'yes' if o.safe else 'NO':<4}  {o.min_gap_pedestrian_m:9.3f}  "
                  f"{'' if hit is None else f'{hit:.3f}'}", flush=True)
            rows.append({"speed_mps": o.speed_mps, "safe": o.safe, "min_gap_ped_m": round(o.min_gap_pedestrian_m, 4),
                         "collision_s": "" if hit is None else hit})
    finally:
        if pool is not None:
            pool.terminate()
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    return 0


def run_scenario(args: argparse.Namespace) -> int:
    """``scenario``: one point's scenario as a TOML file for ``vrc launch``."""
    base = load_base(args.scenario, args.pedestrian)
    Path(args.out).write_text(scenario_toml(base, args.scheme, args.speed))
    print(f"wrote {args.out}: scheme {args.scheme} at {args.speed:g} m/s; run it with "
          f"vrc launch {args.out} --seed {int(base.get('seed', 0))} [--latency MS]", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
