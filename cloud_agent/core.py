"""The cloud agent's core: fusion, the RiskOcc map and a path per ICV, at 10 Hz.

Inputs: ObjectList from every roadside unit, VehicleState and Intention from every
ICV of the site. Each tick it fuses the newest detections (predicted to the tick
time), removes the ICVs themselves, evaluates the risk of every anchor
(:mod:`cloud_agent.risk`) and plans each ICV's path on its route lattice
(:mod:`cloud_agent.planner`, all ICVs in one pass: ``plan_many``). It also answers the SiteMap query.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from cloud_agent import fusion, kernels
from cloud_agent.planner import ConflictZone, PlannerConfig, Vehicle, movers_array, plan_many
from cloud_agent.plausibility import Plausibility, PlausibilityConfig
from cloud_agent.risk import RiskConfig, anchor_index, compute_risk, risk_bytes, static_layer
from cloud_agent.signals import held_at_red
from common import keys
from common.config import Spec, check_fields, from_table
from common.geo import LocalFrame
from common.limits import Limits
from common.messages import (
    Intention,
    Message,
    ObjectList,
    PlannedPath,
    RiskMap,
    SignalState,
    SiteMap,
    VehicleState,
    pack_f32,
)
from common.scenario import Scenario
from common.sitemap import StaticFactor
from common.stats import StageTimes
from runtime.core import Core

DEFAULT_RATE_HZ = 10.0
DEFAULT_PATH_VALIDITY_S = 1.0
# the cloud's receive path: each publisher key at most 50 messages/s (bucket 20): roadside units and
# vehicles send 10 Hz; more is a fault or a flood (see common/limits.py)
DEFAULT_LIMITS = Limits(rate_hz=50.0, rate_burst=20)
# CPU seconds of ticks after which a cloud agent brings in its compiled kernels (about what that costs
# here, numba's import and the kernels from its cache), once its ticks also take WARM_SHARE of the
# time lately: at load within a second or two; a light site never (a slow host's demo cloud, 2-3 ms
# a tick at 10 Hz, would pay seconds of loading, with its ticks held back meanwhile, to save little)
WARM_AFTER_S = 0.25
WARM_SHARE = 0.1  # of the time in the current window of WARM_WINDOW_S (at least 1 s of it)
WARM_WINDOW_S = 5.0
COLUMNS_FROM = 48  # detections a tick: from this many on, fusion and risk take them as columns (fusion.Tracks)


_POSITIVE_S = Spec("float", lo=0.0, lo_open=True, unit="s")
_POSITIVE_M = Spec("float", lo=0.0, lo_open=True, unit="m")
_CLOUD_SPECS = {  # CloudConfig's checks (common.config); the sub-tables check themselves
    "rate_hz": Spec("float", lo=0.0, lo_open=True, unit="Hz"), "max_input_age_s": _POSITIVE_S, "gate_m": _POSITIVE_M,
    "ego_gate_m": _POSITIVE_M, "path_validity_s": _POSITIVE_S, "clock_skew_s": _POSITIVE_S,
    "cycle": Spec("str", choices=("periodic", "event")), "event_min_interval_s": _POSITIVE_S,
    "cycle_offset_s": _POSITIVE_S,
}


@dataclass(frozen=True)
class CloudConfig:
    rate_hz: float = DEFAULT_RATE_HZ
    max_input_age_s: float = fusion.DEFAULT_MAX_INPUT_AGE_S
    gate_m: float = fusion.DEFAULT_GATE_M
    ego_gate_m: float = fusion.DEFAULT_EGO_GATE_M
    path_validity_s: float = DEFAULT_PATH_VALIDITY_S
    clock_skew_s: float = 0.5
    cycle: str = "periodic"  # or "event": run once every live RSU's new frame is in (rate-capped)
    event_min_interval_s: float = 0.05  # event cycle: at most one per this; the periodic tick is the fallback
    cycle_offset_s: float = 0.02  # periodic cycle: this long after the roadside units' shared sampling grid
    risk: RiskConfig = field(default_factory=RiskConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    limits: Limits = DEFAULT_LIMITS
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)

    def __post_init__(self):
        check_fields(self, "cloud", _CLOUD_SPECS)

    @classmethod
    def from_dict(cls, d: dict) -> CloudConfig:
        """Build from a scenario's ``[cloud]`` table (with ``[cloud.risk]``, ``[cloud.planner]``)."""
        if not isinstance(d, dict):
            return from_table(cls, d, "cloud")  # raises: not a table
        d = dict(d)
        risk = RiskConfig.from_dict(d.pop("risk", {}))
        planner = PlannerConfig.from_dict(d.pop("planner", {}))
        limits = Limits.from_dict(d.pop("limits", {}), "cloud.limits", base=DEFAULT_LIMITS)
        plaus = PlausibilityConfig.from_dict(d.pop("plausibility", {}))
        return from_table(cls, d, "cloud", risk=risk, planner=planner, limits=limits, plausibility=plaus)


class CloudCore(Core):
    role = "cloud"
    # what it sends, receives, watches (roadside presence) and answers; vrc.roster reads these
    publishes = (keys.Topic("risk"), keys.Topic("path"))
    subscribes = (keys.Topic("objects"), keys.Topic("state"), keys.Topic("intent"), keys.Topic("signal"))
    watches = (keys.Topic("alive", role="rsu"),)
    serves = {keys.Topic("map"): "site_map"}  # topic -> the method that answers it

    def __init__(self, scenario: Scenario, cloud_id: str = "cloud", cfg: CloudConfig | None = None,
                 t0_ns: int | None = None):
        self.scenario = scenario
        self.agent_id = cloud_id
        self.site = scenario.site_id
        self.cfg = cfg or CloudConfig.from_dict(scenario.cloud)
        self.tick_period_ns = int(1e9 / self.cfg.rate_hz)
        self.event_driven = self.cfg.cycle == "event"
        self.t0_ns = t0_ns
        # periodic: compute just after the roadside units sample (they tick on the t0 grid)
        self.tick_align_ns = None if t0_ns is None or self.event_driven else t0_ns + int(self.cfg.cycle_offset_s * 1e9)
        self.map = scenario.site
        # lazy: its first conversion is after t0; the agent's process makes it in a thread (main.py)
        self.frame = LocalFrame(scenario.site_params.origin_lat_deg, scenario.site_params.origin_lon_deg, lazy=True)
        self.anchors = anchor_index(self.map.anchors)  # the site's, bucketed once (a private copy)
        self.static = static_layer(self.anchors, self.map.static, self.cfg.risk)
        self.signals: dict[str, SignalState] = {}  # per roadside unit, the newest (held: a red stays red)
        self._red: tuple = ()  # the red signals' (unit, id, stop line) the static layer has as roadblocks
        self.rsu: dict[str, ObjectList] = {}
        self._detected: dict[str, tuple[ObjectList, fusion.Detected | None]] = {}  # each held list, its columns
        self._site_xys: dict[str, tuple[ObjectList, tuple]] = {}  # a short one, its x and y lists
        self.rsu_ids = [r.id for r in scenario.rsus]  # the units this site expects
        self.rsu_alive: dict[str, bool] = {}
        self.rsu_recv_ns: dict[str, int] = {}
        self._new_frames: set[str] = set()
        self._last_tick_ns: int | None = None
        self.alive_watch = self.watches[0].expr(self.site, cloud_id)
        self.states: dict[str, VehicleState] = {}
        self.intents: dict[str, Intention] = {}
        self._first_site = {v.id: v.sites[0] for v in scenario.icvs if v.sites}  # a corridor's: where each starts
        self.last_risk: np.ndarray | None = None
        self._site_map: SiteMap | None = None
        self.counters = {"stale_inputs": 0, "future_inputs": 0, "egos_removed": 0, "plans": 0, "plans_stopped": 0,
                         "rsu_lost": 0, "rsu_back": 0, "silent_rsu_inputs": 0, "signal_changes": 0}
        self.frames = 0
        self.coverage_missing: list[str] = []
        self.limits = self.cfg.limits  # read by the runner: sizes, queues, rate per publisher
        self.plaus = Plausibility(self.map.anchors, self.cfg.plausibility)
        self._zones: dict[str, ConflictZone] = {}  # route id -> its conflict zone (built on first use)
        # time per stage of the tick over the last second; timed only once given a timer (stages.timer)
        self.stages = StageTimes()
        # set by the cloud agent's process (not vrc sim's short runs): once its ticks have taken
        # WARM_AFTER_S of CPU in all and WARM_SHARE of the time lately, it brings in the
        # compiled kernels in a thread of their own (cloud_agent.kernels; numpy, the same values,
        # until they are in). CPU, not wall time: a busy host's preemptions are not the ticks' cost.
        self.warm_kernels = False
        self._ticks_s = 0.0
        self._window = [0.0, 0.0]  # time.monotonic() the window began at, CPU seconds of ticks in it

    def on_message(self, key: str, msg: Message, now_ns: int) -> str | None:
        """Take one input; a reason string when it is refused (the runner counts it)."""
        if msg.stamp_ns > now_ns + self.cfg.clock_skew_s * 1e9:
            self.counters["future_inputs"] += 1
            return None
        src = keys.id_from_key(key)
        held = {ObjectList: self.rsu, VehicleState: self.states, Intention: self.intents,
                SignalState: self.signals}.get(type(msg))
        if held is not None:
            old = held.get(src)
            if old is not None and msg.stamp_ns <= old.stamp_ns:
                return "out_of_order"  # repeated or older than what we hold: newest wins
            if old is None and len(held) >= self.cfg.limits.max_sources:
                return "too_many_sources"
        if isinstance(msg, ObjectList):
            if self.rsu_alive.get(src) is False:  # gone: a late frame must not bring it back
                self.counters["silent_rsu_inputs"] += 1
                return None
            msg, detected = self._plausible_objects(msg)
            self.rsu[src] = msg
            if isinstance(detected, tuple):  # a short list: the x and y lists
                self._site_xys[src] = (msg, detected)
                detected = None
            self._detected[src] = (msg, detected)
            self.rsu_recv_ns[src] = now_ns
            self._new_frames.add(src)
        elif isinstance(msg, VehicleState):
            x, y = self.frame.to_local(msg.lat_deg, msg.lon_deg)
            reason = self.plaus.vehicle(src, float(x), float(y), msg.speed_mps, msg.stamp_ns)
            if reason is not None:
                return reason
            self.states[src] = msg
        elif isinstance(msg, Intention):
            self.intents[src] = msg
        elif isinstance(msg, SignalState):
            self.signals[src] = msg
        return None

    def crossed(self, key: str) -> bool:
        """A vehicle's message came over the backbone while the vehicle is in another site: the
        one its newest Intention names (before any, the first site of its route)."""
        k = keys.parse(key)
        if k is None or k.sender != "veh":
            return False
        intent = self.intents.get(k.id)
        here = intent.site if intent is not None else self._first_site.get(k.id, "")
        return here not in ("", self.site)

    def _apply_signals(self) -> None:
        """The stop lines of the red signals as roadblocks on the static layer, which is
        computed again when that set changes (a signal turning red adds its factor, turning
        green or yellow drops it)."""
        red = tuple(sorted((src, s.id, s.stop_line) for src, m in self.signals.items() for s in m.signals
                           if s.state == "red"))
        if red == self._red:
            return
        self._red = red
        lines = [StaticFactor("roadblock", np.frombuffer(line, dtype="<f4").reshape(-1, 2).astype(np.float64))
                 for _, _, line in red]
        self.static = static_layer(self.anchors, [*self.map.static, *lines], self.cfg.risk)
        self.counters["signal_changes"] += 1

    def _plausible_objects(self, msg: ObjectList) -> tuple[ObjectList, fusion.Detected | tuple | None]:
        """The list without detections outside the site or faster than their class (counted),
        and its detections' positions in the site frame (for fusion, taken once here): for a
        long list as columns, for a short one, checked one by one where numpy's set-up costs
        more, the x and the y as lists."""
        objs = msg.objects
        if not objs:
            return msg, None
        if len(objs) < COLUMNS_FROM:
            xs, ys = self.frame.to_local(np.array([o.lat_deg for o in objs]), np.array([o.lon_deg for o in objs]))
            xs, ys = np.atleast_1d(xs).tolist(), np.atleast_1d(ys).tolist()
            ok = [self.plaus.detection(x, y, o.speed_mps, o.cls) is None for o, x, y in zip(objs, xs, ys)]
            if all(ok):
                return msg, (xs, ys)
            return dataclasses.replace(msg, objects=[o for o, k in zip(objs, ok) if k]), (
                [x for x, k in zip(xs, ok) if k], [y for y, k in zip(ys, ok) if k])
        detected = fusion.Detected.of(self.frame, msg)
        ok = self.plaus.detections_ok(detected.x, detected.y, detected.speed, detected.cls)
        if ok.all():
            return msg, detected
        return dataclasses.replace(msg, objects=[o for o, k in zip(objs, ok.tolist()) if k]), detected.take(ok)

    def _columns(self, src: str, msg: ObjectList) -> fusion.Detected:
        """The columns of the list held from ``src``: those taken as it came in, else taken now."""
        held = self._detected.get(src)
        if held is not None and held[0] is msg and held[1] is not None:
            return held[1]
        return fusion.Detected.of(self.frame, msg)

    def _site_xy(self, src: str, msg: ObjectList) -> tuple | None:
        """The site-frame x and y of a short list held from ``src`` as taken when it came in (None: not taken)."""
        held = self._site_xys.get(src)
        return held[1] if held is not None and held[0] is msg else None

    def health_counters(self) -> dict[str, int]:
        """Detections dropped as implausible, by reason, and believed jumps (for Health)."""
        out = {f"implausible:{k}": v for k, v in self.plaus.marked.items()}
        if self.plaus.jump_resets:
            out["jump_reset"] = self.plaus.jump_resets
        return out

    def on_alive(self, key: str, alive: bool, now_ns: int) -> None:
        """Presence of a roadside unit: a silent one is dropped from fusion at once."""
        rsu_id = keys.id_from_key(key)
        was = self.rsu_alive.get(rsu_id)
        self.rsu_alive[rsu_id] = alive
        if not alive and was:
            self.counters["rsu_lost"] += 1
            self.rsu.pop(rsu_id, None)
            self._detected.pop(rsu_id, None)
            self._site_xys.pop(rsu_id, None)
        elif alive and was is False:
            self.counters["rsu_back"] += 1

    def site_map(self, now_ns: int) -> SiteMap:
        """The SiteMap answer (built once: it runs in a zenoh query callback)."""
        if self._site_map is None:
            self._site_map = self.map.to_message(source=self.agent_id, stamp_ns=now_ns)
        return self._site_map

    def _fresh(self, msgs: dict, now_ns: int) -> dict:
        out = {}
        for k, m in msgs.items():
            if (now_ns - m.stamp_ns) / 1e9 <= self.cfg.max_input_age_s:
                out[k] = m
            else:
                self.counters["stale_inputs"] += 1
        return out

    def wants_tick(self, now_ns: int) -> bool:
        """Event-driven cycle: every live roadside unit has delivered a new frame, and the last
        cycle was at least ``event_min_interval_s`` ago."""
        if self.cfg.cycle != "event" or not self._new_frames:
            return False
        if self._last_tick_ns is not None and now_ns - self._last_tick_ns < self.cfg.event_min_interval_s * 1e9:
            return False
        return self._frames_in()

    def tick_wanted_at(self, now_ns: int) -> int | None:
        """Event-driven: a full set of new frames that came less than ``event_min_interval_s``
        after the last cycle is cycled on when that interval ends. (Left to the next message
        instead, a cycle that once ran late, e.g. after a vehicle's state on a starved host, held
        the next frames back until the next state came, and so on: the cycles locked onto the
        vehicle's phase, 55-75 ms after the frames.)"""
        if self.cfg.cycle != "event" or not self._new_frames or self._last_tick_ns is None or not self._frames_in():
            return None
        return self._last_tick_ns + int(self.cfg.event_min_interval_s * 1e9)

    def _frames_in(self) -> bool:
        """Whether every live roadside unit has delivered a new frame since the last cycle."""
        live = {r for r in self.rsu_ids if self.rsu_alive.get(r, r in self.rsu)}
        return live <= self._new_frames

    def tick(self, now_ns: int) -> list[tuple[str, Message]]:
        if not self.warm_kernels:
            return self._tick(now_ns)
        t = time.thread_time()
        out = self._tick(now_ns)
        used = time.thread_time() - t
        self._ticks_s += used
        w, wall = self._window, time.monotonic()
        if not w[0] or wall - w[0] > WARM_WINDOW_S:
            w[0], w[1] = wall, 0.0
        w[1] += used
        if self._ticks_s >= WARM_AFTER_S and w[1] >= WARM_SHARE * max(wall - w[0], 1.0):
            self.warm_kernels = False  # what bringing them in costs, about, and the ticks weigh: load
            kernels.warm_up()
        return out

    def _tick(self, now_ns: int) -> list[tuple[str, Message]]:
        self._last_tick_ns = now_ns
        self._new_frames = set()
        self.stages.start(now_ns)
        rsu = self._fresh(self.rsu, now_ns)
        states = self._fresh(self.states, now_ns)
        if sum(len(m.objects) for m in rsu.values()) >= COLUMNS_FROM:
            tracks = fusion.detections(self.frame, list(rsu.values()), now_ns,  # columns from here to the risk
                                       [self._columns(k, m) for k, m in rsu.items()])
        else:  # a few: a list, numpy's set-up would cost more than it saves
            tracks = [t for k, m in rsu.items()
                      for t in fusion.detections_at(self.frame, m, now_ns, self._site_xy(k, m))]
        self.stages.lap("to_site_frame")
        fused = fusion.associate(tracks, self.cfg.gate_m)
        self.stages.lap("associate")
        egos = {vid: fusion.vehicle_at(self.frame, st, now_ns) for vid, st in states.items()}
        ages = [(now_ns - states[vid].stamp_ns) / 1e9 for vid in egos]
        hazards, removed = fusion.remove_egos(fused, list(egos.values()), self.cfg.ego_gate_m, ages)
        self.counters["egos_removed"] += removed
        self.stages.lap("remove_egos")
        fused_hazards = fusion.to_hazards(hazards)
        self._apply_signals()
        standing = fused_hazards
        if self._red:  # a vehicle driving up to a red light is predicted to stop at its line
            fused_hazards, standing = held_at_red(fused_hazards, [np.frombuffer(ln, dtype="<f4").reshape(-1, 2)
                                                                  for *_, ln in self._red], self.cfg.risk.horizon_s)
        risk, eta = compute_risk(self.anchors, fused_hazards, self.static, self.cfg.risk)
        movers = movers_array(standing)
        self.last_risk = risk
        self.frames += 1
        stamps = {f"rsu/{k}": m.stamp_ns for k, m in rsu.items()}
        stamps.update({f"veh/{k}": m.stamp_ns for k, m in states.items()})
        recv = {f"rsu/{k}": self.rsu_recv_ns[k] for k in rsu if k in self.rsu_recv_ns}
        missing = sorted((set(self.rsu_ids) | set(self.rsu)) - set(rsu))
        risk8, eta8 = risk_bytes(risk, eta)
        out: list[tuple[str, Message]] = [(keys.cloud_risk(self.site), RiskMap(
            layout_id=self.map.layout_id, horizon_s=self.cfg.risk.horizon_s, input_stamps=stamps,
            risk=risk8, eta=eta8, coverage_missing=missing, input_recv_ns=recv,
            cycle_start_ns=now_ns, stamp_ns=now_ns))]
        self.coverage_missing = missing
        self.stages.lap("risk")
        # a corridor's vehicle names the site it is in and the next: once it names neither, it has left
        planned = [vid for vid in egos if vid in self.intents
                   and self.site in (self.intents[vid].site or self.site, self.intents[vid].next_site)]
        vehicles = [self._vehicle(egos[vid], states[vid], self.intents[vid]) for vid in planned]
        results = plan_many(vehicles, risk, self.cfg.planner, anchor_eta=eta, movers=movers)
        for vid, v, res in zip(planned, vehicles, results, strict=True):
            self.counters["plans"] += 1
            self.counters["plans_stopped"] += int(not res.reaches_destination)
            out.append((keys.veh_path(self.site, vid), PlannedPath(
                vehicle_id=vid, route_id=v.route.route_id, layout_id=self.map.layout_id,
                points=pack_f32(res.points), speed_limit_mps=pack_f32(res.speed_limit),
                valid_until_ns=now_ns + int(self.cfg.path_validity_s * 1e9),
                reaches_destination=bool(res.reaches_destination), input_stamps=stamps, input_recv_ns=recv,
                cycle_start_ns=now_ns, stamp_ns=now_ns)))
        self.stages.lap("plan_all")
        return out

    def _vehicle(self, ego: fusion.Track, st: VehicleState, intent: Intention) -> Vehicle:
        """What the planner needs of one ICV: its route (and the route's conflict zone, built
        on first use), where it is at the tick time, its speeds and its length."""
        route = self.map.route(intent.approach, intent.maneuver)
        zone = self._zones.get(route.route_id)
        if zone is None:
            zone = self._zones[route.route_id] = ConflictZone.of(self.map, route)
        return Vehicle(route, np.array([ego.x, ego.y]), intent.cruise_speed_mps, speed_mps=st.speed_mps,
                       vehicle_length_m=st.length_m, zone=zone)

    def summary(self) -> dict:
        return {"frames": self.frames, "anchors": self.map.n_anchors, "layout_id": self.map.layout_id,
                "coverage_missing": self.coverage_missing, **self.counters, **self.health_counters(),
                "kernels": kernels.status["state"], "kernels_load_s": kernels.status["load_s"],
                "kernels_rss_kb": kernels.status["rss_kb"]}
