"""The ICV's core: a kinematic bicycle at 20 Hz that follows the cloud's path and
falls back on its own when the cloud's data is late or missing.

Speed is limited so that the vehicle can stop before
(a) hazards its own onboard sensor sees (range, field of view, occlusion),
(b) cloud anchors along its path whose risk exceeds ``risk_stop_threshold``,
(c) the end of a cloud path that stops short of the destination,
never braking harder than ``max_brake_mps2`` (4.0 m/s2, the paper's limit).
(d) It follows the cloud's path only while the path keeps its half width plus
``corridor_margin_m`` from every standing object its own sensor has seen
(:mod:`vehicle_agent.clearance`): a path planned from a stale state may swerve into
a parked vehicle the cloud did not see; it then keeps its own lane, with (a) and (b)
on it, until a newer path passes the check.

Modes (see :mod:`vehicle_agent.modes`): ``cooperative`` follows the cloud path with
(a)-(c); ``degraded`` follows its own lane route with (a) only and a speed cap;
``minimal_risk`` brings the vehicle to a comfortable stop, braking harder only for a
hazard it sees.
In every mode no stop of its own choosing falls inside the junction's conflict zone
(:mod:`vehicle_agent.conflict`): before it such a stop moves to the zone's entry, once
committed the vehicle drives out, stopping there only for what its own sensor sees.

``scheme`` selects how much of the cloud the vehicle uses, after the three schemes of
the RiskOcc paper's quantitative experiment:

* 1 - onboard sensing only: its own lane route and (a), no cloud data at all (it
  subscribes to none, only to the world's truth its sensor senses, and asks for no
  path), no speed cap: it drives at its cruise speed. No mode machine; it reports mode
  ``onboard``.
* 2 - plus the cloud's RiskMap: its own lane route, (a) and (b) on that route; its
  cloud data is the RiskMap alone. The mode machine runs on the RiskMap's age;
  ``cooperative`` has no speed cap, ``degraded`` and ``minimal_risk`` as above.
* 3 - plus the cloud's path (the default): everything above.

An ICV with a recorded track (an imported scene, :mod:`common.replay`) starts where
the recording starts; with ``loop = "open"`` it stays on the recorded trajectory (its
states are the recording's poses, for replay and planner comparison); with
``loop = "closed"`` it drives as above. With recorded onboard detections
(``onboard``) its sensor reports the recording's latest frame instead of sensing the
truth.

It knows only what it senses and is told: its onboard sensor senses the world's truth
(``vrc/<site>/world/truth``: the world agent owns it; the vehicle's factory hands it the
scenario without its actors), and whether it touched anything, and how close it came to
every actor, is measured against the truth by the referee (``vrc referee``), which watches
every vehicle's state.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, fields

import numpy as np

from common import keys
from common.config import Spec, check_fields, fail, from_table
from common.geo import LocalFrame, yaw_to_heading
from common.geometry import Polyline
from common.messages import Intention, Message, PlannedPath, RiskMap, VehicleState, WorldTruth
from common.scenario import ActorState, Scenario
from common.sensing import SensorSpec, actor_state, sense
from runtime.core import Core
from vehicle_agent.clearance import StandingObjects, path_stretch
from vehicle_agent.conflict import VRU_CLASSES, KeepClear
from vehicle_agent.dynamics import BicycleState, pure_pursuit, step
from vehicle_agent.modes import ModeConfig, ModeMachine
from vehicle_agent.timing import PathTiming

_ALONG = np.array([0.0, 1.0, -1.0, -1.0, 1.0])  # a box's centre, then its corners counter-clockwise:
_ACROSS = np.array([0.0, 1.0, 1.0, -1.0, -1.0])  # signs of half its length and width
MATERIALISED_GRACE_S = 1.0  # a moving object's risk stays this long past its ETA
SCHEMES = (1, 2, 3)  # onboard only; + RiskMap; + RiskMap and path (the paper's three)
DEFAULT_SCHEME = 3
TRUTH_AHEAD_NS = 100_000_000  # a truth further ahead of the instant sensed is used only if there is no other
TRUTHS_KEPT = 8  # the world's latest truths kept, by stamp (a scripted world sends those of the period ahead)


@dataclass(frozen=True)
class VehicleConfig:
    """Every threshold of the vehicle, with its default. Set in a scenario's
    ``[vehicle]`` table."""

    rate_hz: float = 20.0
    tick_offset_s: float = 0.045  # its ticks are this long after the roadside units' sampling grid
    max_brake_mps2: float = 4.0
    comfort_brake_mps2: float = 2.0
    max_accel_mps2: float = 1.5
    degraded_speed_cap_mps: float = 5.0
    risk_stop_threshold: float = 0.7
    risk_lateral_m: float = 1.0
    stop_gap_m: float = 1.5
    sensor_range_m: float = 50.0
    sensor_fov_deg: float = 120.0
    sensor_predict_s: float = 2.0
    corridor_margin_m: float = 0.4
    clock_skew_s: float = 0.5
    degrade_after_s: float = 1.0
    minimal_risk_after_s: float = 3.0
    recover_after_s: float = 0.5
    intent_period_s: float = 1.0
    scheme: int = DEFAULT_SCHEME  # 1 onboard only, 2 + RiskMap, 3 + RiskMap and path

    def __post_init__(self):
        check_fields(self, "vehicle", _VEHICLE_SPECS)
        if self.tick_offset_s * self.rate_hz >= 1.0:
            fail("vehicle.tick_offset_s", f"less than a tick (1 / rate_hz = {1 / self.rate_hz:g} s)",
                 self.tick_offset_s)
        if isinstance(self.scheme, bool) or self.scheme not in SCHEMES:
            fail("vehicle.scheme", "1 (onboard only), 2 (+ RiskMap) or 3 (+ RiskMap and path)", self.scheme)
        ModeConfig(self.degrade_after_s, self.minimal_risk_after_s, self.recover_after_s)

    @classmethod
    def from_dict(cls, d: dict) -> VehicleConfig:
        """Build from the keys of a scenario's ``[vehicle]`` table."""
        return from_table(cls, d, "vehicle")


_VEHICLE_SPECS = {  # VehicleConfig's checks (common.config): every value a number >= 0, these > 0
    **{f.name: Spec("float", lo=0.0) for f in fields(VehicleConfig)},
    "rate_hz": Spec("float", lo=0.0, lo_open=True, unit="Hz"),
    "max_brake_mps2": Spec("float", lo=0.0, lo_open=True, unit="m/s^2"),
}


class VehicleCore(Core):
    role = "veh"
    # what it sends and, at the most (scheme 3), receives; vrc.roster reads these
    publishes = (keys.Topic("state", keys.SELF), keys.Topic("intent", keys.SELF))
    subscribes = (keys.Topic("risk"), keys.Topic("path", keys.SELF), keys.Topic("truth"))

    def __init__(self, scenario: Scenario, veh_id: str, t0_ns: int, cfg: VehicleConfig | None = None, seed: int = 0):
        self.scenario = scenario
        self.spec = scenario.icv(veh_id)
        self.agent_id = veh_id
        self.site = scenario.site_id
        self.t0_ns = t0_ns
        self.cfg = cfg or VehicleConfig.from_dict(scenario.vehicle)
        self.tick_period_ns = int(1e9 / self.cfg.rate_hz)
        # the control loop runs on the shared time grid from t0 (as the roadside units sample on it):
        # when in its period a cloud message lands does not depend on when the process started, so a
        # live run and a virtual-time run of the same scenario react at the same instants. Its ticks
        # are tick_offset_s (45 ms) after the units' sampling instants: clear of their read-out and of
        # the cloud's cycle (20 ms after them), and with latencies in multiples of 50 ms its states and
        # the cloud's output land about 25 ms before the tick that uses them
        self.tick_align_ns = t0_ns + round(self.cfg.tick_offset_s * 1e9)
        # lazy: its first conversion is after t0; the agent's process makes it in a thread (main.py)
        self.frame = LocalFrame(scenario.site_params.origin_lat_deg, scenario.site_params.origin_lon_deg, lazy=True)
        x, y, yaw = scenario.icv_start(self.spec)
        self.state = BicycleState(x, y, yaw, self.spec.speed_mps)
        self.accel = 0.0
        self.route = scenario.site.route(self.spec.approach, self.spec.maneuver)
        self.anchors = scenario.site.anchors
        self.layout_id = scenario.site.layout_id
        c = self.cfg
        self.modes = ModeMachine(ModeConfig(c.degrade_after_s, c.minimal_risk_after_s, c.recover_after_s))
        self.rng = random.Random(f"{seed}:{veh_id}")
        self.path_msg: PlannedPath | None = None
        self.path_line: Polyline | None = None
        self.risk_msg: RiskMap | None = None
        self.risk: np.ndarray | None = None
        self.eta: np.ndarray = np.zeros(0, dtype=np.uint8)
        self._limits: tuple = (None, None)  # _path_limits: the path and its speed limits
        self._hot_on_line: tuple = (None, None, None)  # _risky_anchors: RiskMap, line, (s, lateral) of hot anchors
        self.own_line = self._own_lane_line()
        self._steps = np.arange(0.0, self.cfg.sensor_predict_s + 1e-9, 0.25)  # the onboard sensor's predictions
        self._first_step = self._steps == 0.0
        # the stretch of the box where it would stand in other lanes' traffic: no stop of its choosing there
        self.keep_clear = KeepClear(scenario.site, self.own_line.xy, self.spec.approach, self.spec.length_m,
                                    min(self.cfg.degraded_speed_cap_mps, self.spec.cruise_speed_mps),
                                    self.cfg.max_brake_mps2, self.cfg.comfort_brake_mps2)
        self.zone_state = ""
        self.last_tick_ns: int | None = None
        self.last_intent_ns = -(10**18)
        self.rejected_stale = 0
        self.standing = StandingObjects(self.cfg.sensor_range_m)  # what it saw standing, for (d)
        self.refused_path_ns: int | None = None  # the stamp of the last path refused for (d)
        self.refused_paths = 0
        self.timing = PathTiming()
        self.rejected_layout = 0
        self.max_decel = 0.0
        self.decel_sum = 0.0
        self.decel_n = 0
        self.limit_reason = ""
        self.world_truth: WorldTruth | None = None  # the world's latest truth: what its onboard sensor senses
        self.world_truths: dict[int, WorldTruth] = {}  # the latest TRUTHS_KEPT, by stamp

    # -- inputs -------------------------------------------------------------------
    def subscriptions(self) -> list[str]:
        uses = {"risk": self.cfg.scheme >= 2, "path": self.cfg.scheme >= 3,  # what this scheme uses
                "truth": self.spec.onboard is None and self.spec.loop != "open"}  # the world's actors, for its sensor
        return keys.exprs([t for t in self.subscribes if uses[t.kind]], self.site, self.agent_id)

    def on_message(self, key: str, msg: Message, now_ns: int) -> None:
        if isinstance(msg, WorldTruth):  # the scene its onboard sensor senses
            if msg.stamp_ns <= now_ns + self.cfg.clock_skew_s * 1e9 and msg.stamp_ns not in self.world_truths:
                self.world_truths[msg.stamp_ns] = msg
                while len(self.world_truths) > TRUTHS_KEPT:
                    del self.world_truths[min(self.world_truths)]
                if self.world_truth is None or msg.stamp_ns > self.world_truth.stamp_ns:
                    self.world_truth = msg
            return
        if self.cfg.scheme == 1 or (self.cfg.scheme == 2 and isinstance(msg, PlannedPath)):
            return  # data this scheme does not use
        if msg.stamp_ns > now_ns + self.cfg.clock_skew_s * 1e9:
            self.rejected_stale += 1  # from the future beyond the tolerated skew
            return
        if isinstance(msg, PlannedPath):
            if msg.vehicle_id != self.agent_id or (self.path_msg and msg.stamp_ns <= self.path_msg.stamp_ns):
                return
            pts = msg.points_array()
            if len(pts) < 2:
                return
            self.path_msg, self.path_line = msg, Polyline(pts)
            self.timing.add(msg, now_ns)
        elif isinstance(msg, RiskMap):
            if msg.layout_id != self.layout_id or len(msg.risk) != len(self.anchors):
                self.rejected_layout += 1
                return
            if self.risk_msg and msg.stamp_ns <= self.risk_msg.stamp_ns:
                return
            self.risk_msg, self.risk = msg, msg.risk_array()
            self.eta = np.frombuffer(msg.eta, dtype=np.uint8)

    def data_age_s(self, now_ns: int) -> float | None:
        if self.cfg.scheme == 2:
            return None if self.risk_msg is None else (now_ns - self.risk_msg.stamp_ns) / 1e9
        if self.path_msg is None or self.risk_msg is None:
            return None
        return (now_ns - min(self.path_msg.stamp_ns, self.risk_msg.stamp_ns)) / 1e9

    # -- the loop -----------------------------------------------------------------
    def scenario_time(self, now_ns: int) -> float:
        return (now_ns - self.t0_ns) / 1e9

    def tick(self, now_ns: int) -> list[tuple[str, Message]]:
        self.stages.start(now_ns)  # timed live only (the runner's timer)
        # scheme 1 has no cloud data to judge: no mode machine, own route and sensor
        mode = "onboard" if self.cfg.scheme == 1 else self.modes.update(now_ns, self.data_age_s(now_ns))
        self.stages.lap("mode")
        t = self.scenario_time(now_ns)
        if self.spec.loop == "open":
            self._replay_pose(t)
        elif t >= 0 and self.last_tick_ns is not None:
            dt = min((now_ns - max(self.last_tick_ns, self.t0_ns)) / 1e9, 0.2)  # the scene starts at t0
            if dt > 0:
                self._drive(mode, t, dt)
        self.stages.lap("drive")
        self.last_tick_ns = now_ns
        out: list[tuple[str, Message]] = [(keys.veh_state(self.site, self.agent_id), self._state_msg(now_ns, mode))]
        if self.cfg.scheme >= 3 and now_ns - self.last_intent_ns >= self.cfg.intent_period_s * 1e9:
            self.last_intent_ns = now_ns
            out.append((keys.veh_intent(self.site, self.agent_id), Intention(
                approach=self.spec.approach, maneuver=self.spec.maneuver,
                cruise_speed_mps=self.spec.cruise_speed_mps, stamp_ns=now_ns)))
        self.stages.lap("messages")
        return out

    def _replay_pose(self, t: float) -> None:
        """Open loop: the recorded pose at ``t`` (the start pose before the scene)."""
        x, y, yaw, v = self.spec.track.pose(max(t, 0.0))
        old = self.state
        self.state = BicycleState(x, y, yaw, v)
        if self.last_tick_ns is not None and t > 0:
            self.accel = (v - old.v) * self.cfg.rate_hz

    def _drive(self, mode: str, t: float, dt: float) -> None:
        s = self.state
        follow_path = self.cfg.scheme >= 3 and mode == "cooperative" and self.path_line is not None
        if follow_path and not self._path_clear():
            follow_path = False  # (d): its own lane, with the RiskMap's stops on it, as scheme 2
        line = self.path_line if follow_path else self.own_line
        steer = pure_pursuit(s, line, max(4.0, 0.8 * s.v))
        v_target, hazard_stop, soft_stops = self._speed_plan(mode, line, t)
        accel = self._accel(v_target, hazard_stop, soft_stops, mode)
        self.state = step(s, accel, steer, dt)
        self.accel = (self.state.v - s.v) / dt
        if self.accel < 0:
            self.max_decel = max(self.max_decel, -self.accel)
            self.decel_sum += -self.accel
            self.decel_n += 1

    def _speed_plan(self, mode: str, line: Polyline, t: float) -> tuple[float, list[float], list[float]]:
        """Target speed, distances [m] to hazard stops (hard braking allowed) and to
        soft stops (comfortable braking), measured from the vehicle's front."""
        s_here, _ = line.project((self.state.x, self.state.y))
        front = self.spec.length_m / 2
        cruise = self.spec.cruise_speed_mps
        predict = self.keep_clear.predict_vehicles(self.state.x, self.state.y, self.state.v)
        hazards = [d - front - self.cfg.stop_gap_m for d in self._sensed_obstacles(line, s_here, t, predict)]
        soft: list[float] = []
        risky: list[float] = []  # stops for the cloud's data: kept out of the conflict zone with soft
        if self.cfg.scheme == 1:
            pass  # onboard only, at its cruise speed
        elif (self.cfg.scheme == 2 or line is not self.path_line) and mode == "cooperative":
            # its own route at its cruise speed, stopping before risky anchors on it (scheme 3 too,
            # while it refuses the cloud's path)
            risky = [d - front - self.cfg.stop_gap_m for d in self._risky_anchors(line, s_here)]
        elif mode == "cooperative":
            pm = self.path_msg
            lim = self._path_limits(pm)
            if len(lim) == len(line.xy):
                dx, dy = line.xy[:, 0] - self.state.x, line.xy[:, 1] - self.state.y
                i = int(np.sqrt(dx * dx + dy * dy).argmin())  # the nearest point's limit
                cruise = min(cruise, float(lim[min(i + 1, len(lim) - 1)]) + 0.5)
            if not pm.reaches_destination:
                soft.append(line.length - s_here - front)
            risky = [d - front - self.cfg.stop_gap_m for d in self._risky_anchors(line, s_here)]
        elif mode == "degraded":
            cruise = min(cruise, self.cfg.degraded_speed_cap_mps)
            # the last RiskMap still covers what it predicted beyond its age
            risky = [d - front - self.cfg.stop_gap_m for d in self._risky_anchors(line, s_here, aged=True)]
        else:  # minimal_risk: a comfortable stop
            cruise = 0.0
        zp = self.keep_clear.apply(self.state.x, self.state.y, self.state.v, cruise, hazards, risky, soft)
        self.zone_state = zp.state
        return zp.v_target, zp.hazards, zp.soft

    def _accel(self, v_target: float, hazards: list[float], soft: list[float], mode: str) -> float:
        c, v = self.cfg, self.state.v
        if v > v_target + 0.05:
            a = -c.comfort_brake_mps2  # down to the target (a cap, a stop) at a comfortable rate
        else:
            a = max(-c.comfort_brake_mps2, min(c.max_accel_mps2, 1.0 * (v_target - v)))
        self.limit_reason = "cruise"
        # a stop point (the end of a path that stops short) must not be passed either:
        # both kinds may brake up to the limit; they start gently, when v^2/2d > 0.3
        for dists, cap in ((soft, c.max_brake_mps2), (hazards, c.max_brake_mps2)):
            for d in dists:
                if d <= 0.05:
                    need = c.max_brake_mps2 if v > 0 else 0.0
                else:
                    need = v * v / (2 * d)
                if need > 0.3 or d <= 0.05:  # start braking early and gently
                    brake = min(cap, max(need * 1.2, 0.0))
                    if -brake < a:
                        a = -brake
                        self.limit_reason = "hazard" if dists is hazards else "path_end"
                    if d <= 1.0 and v < 1.0:
                        a = min(a, -v / 0.1)  # hold the stop
        return max(a, -c.max_brake_mps2)

    def _sensed_obstacles(self, line: Polyline, s_here: float, t: float, predict_vehicles: bool = True) -> list[float]:
        """Along-path distances from the vehicle centre to onboard-sensed objects that
        are, or within ``sensor_predict_s`` will be, in the corridor ahead (vehicles
        only where they are now, without ``predict_vehicles``)."""
        c = self.cfg
        me = self.state
        half = self.spec.length_m / 2
        sensor = SensorSpec(me.x + math.cos(me.yaw) * half, me.y + math.sin(me.yaw) * half,
                            me.yaw, c.sensor_range_m, c.sensor_fov_deg)
        if self.spec.onboard is not None:  # recorded detections: the data is the sensor
            k = self.spec.onboard.latest_frame(t)
            seen = [] if k is None else self.spec.onboard.states(k)
        else:
            ego = actor_state(self.agent_id, "car", me.x, me.y, me.yaw, me.v, self.spec.length_m, self.spec.width_m)
            seen = sense(sensor, self._truth(t) + [ego], self.rng, exclude=self.agent_id)
        if self.cfg.scheme >= 3:
            self.standing.update(seen, me.x, me.y)
        if not seen:
            return []
        half = self.spec.width_m / 2 + c.corridor_margin_m
        # every object's centre and corners at every prediction step (each 0.25 s, at its own
        # speed and heading; a standing object once); those that may be within ``half`` of the
        # line are projected onto it at once
        o = np.array([(o.x, o.y, o.yaw, o.speed if predict_vehicles or o.cls in VRU_CLASSES else 0.0, o.length, o.width,
                       math.cos(o.yaw), math.sin(o.yaw)) for o in seen])  # (N, 8)
        steps = self._steps
        run = o[:, 3:4] * steps  # (N, steps) [m]
        ox, oy = o[:, 0:1] + run * o[:, 6:7], o[:, 1:2] + run * o[:, 7:8]
        keep = ((o[:, 3:4] != 0.0) | self._first_step).ravel()
        which = np.repeat(np.arange(len(o)), len(steps))[keep]  # the object of each kept step
        # each kept step's centre and corners (K, 5), the corners as common.geometry.boxes_corners
        yaw, hl, hw = o[which, 2:3], o[which, 4:5] / 2.0, o[which, 5:6] / 2.0
        c, s, lx, ly = np.cos(yaw), np.sin(yaw), hl * _ALONG, hw * _ACROSS
        pts = np.empty((len(which), 5, 2))
        pts[:, :, 0] = lx * c - ly * s + ox.ravel()[keep][:, None]
        pts[:, :, 1] = lx * s + ly * c + oy.ravel()[keep][:, None]
        pts = pts.reshape(-1, 2)
        near = line.near(pts, half)  # the others are farther than half from the line
        if not near.any():
            return []
        d = np.full(len(pts), math.inf)
        sp, lat = line.project_many(pts[near])
        # ahead, or alongside the vehicle's own length (a side swipe): stop now
        inside = (np.abs(lat) < half) & (s_here - self.spec.length_m / 2 < sp) & (sp <= line.length + 0.5)
        d[near] = np.where(inside, np.maximum(sp - s_here, 0.0), math.inf)
        best = np.full(len(o), math.inf)
        np.minimum.at(best, which, d.reshape(-1, 5).min(axis=1))
        return best[best < math.inf].tolist()

    def _path_limits(self, pm: PlannedPath) -> np.ndarray:
        """The path's speed limits (``speed_array``), decoded once per path."""
        if self._limits[0] is not pm:
            self._limits = (pm, pm.speed_array())
        return self._limits[1]

    def _path_clear(self) -> bool:
        """(d): whether the cloud's path keeps the vehicle's half width plus ``corridor_margin_m``
        from every standing object its own sensor has seen, over the stretch from its rear to
        ``sensor_predict_s`` at its speed plus its stopping distance (at least 10 m) ahead. A
        path refused once stays refused until a newer one arrives."""
        pm, line, s = self.path_msg, self.path_line, self.state
        if self.refused_path_ns == pm.stamp_ns:
            return False
        s_here, lateral = line.project((s.x, s.y))
        v = max(s.v, 0.0)
        ahead = max(10.0, v * self.cfg.sensor_predict_s + v * v / (2 * self.cfg.max_brake_mps2))
        need = self.spec.width_m / 2 + self.cfg.corridor_margin_m
        # every point of the stretch is no farther along the line from the vehicle's foot on it than
        # the stretch reaches, and the foot is |lateral| from the vehicle: boxes farther from the
        # vehicle than that plus ``need`` keep the path clear without sampling it
        if self.standing.all_farther(s.x, s.y, abs(lateral) + max(ahead, self.spec.length_m / 2) + need):
            return True
        pts = path_stretch(line, s_here - self.spec.length_m / 2, s_here + ahead)
        if self.standing.clearance(pts) >= need:
            return True
        self.refused_path_ns = pm.stamp_ns
        self.refused_paths += 1
        return False

    def _risky_anchors(self, line: Polyline, s_here: float, aged: bool = False) -> list[float]:
        """Along-path distances to anchors on the path with risk above the threshold.

        With ``aged`` (degraded mode) the RiskMap is used for the ``horizon - age`` it
        still covers: nothing once it is older than its horizon, and of a moving
        object's risks only those whose ETA has not passed by more than
        ``MATERIALISED_GRACE_S`` (stationary risks carry no ETA and stay)."""
        if self.risk is None:
            return []
        cached = self._hot_on_line
        if not aged and cached[0] is self.risk_msg and cached[1] is line:
            sp, lat = cached[2]  # the same RiskMap and line as the tick before: the same anchors on it
        else:
            hot_mask = self.risk > self.cfg.risk_stop_threshold
            if aged:
                age = (self.last_tick_ns - self.risk_msg.stamp_ns) / 1e9 if self.last_tick_ns else 0.0
                if age > self.risk_msg.horizon_s:
                    return []
                if len(self.eta) == len(self.risk):
                    hot_mask &= (self.eta == 255) | (self.eta / 10.0 + MATERIALISED_GRACE_S >= age)
            hot = self.anchors[hot_mask]
            hot = hot[line.near(hot, self.cfg.risk_lateral_m)]  # the others are farther from the line
            sp, lat = line.project_many(hot) if len(hot) else (np.zeros(0), np.zeros(0))
            if not aged:  # aged, the anchors depend on the age too
                self._hot_on_line = (self.risk_msg, line, (sp, lat))
        on = (np.abs(lat) <= self.cfg.risk_lateral_m) & (sp > s_here + self.spec.length_m / 2)
        return (sp[on] - s_here).tolist()  # the same floats as float() of each

    def _truth(self, t: float) -> list[ActorState]:
        """The world's truth at scenario time ``t``: the truth of that instant if the world sent
        one (a scripted world sends one for every tick of the vehicle in virtual time: the exact
        scripted state), else the newest at most ``TRUTH_AHEAD_NS`` ahead of ``t`` (or the newest
        of all), each actor moved on at its speed to ``t`` (at most 1 s)."""
        at_ns = self.t0_ns + round(t * 1e9)
        w = self.world_truths.get(at_ns)
        if w is None:
            near = [s for s in self.world_truths if s <= at_ns + TRUTH_AHEAD_NS]
            w = self.world_truths[max(near)] if near else self.world_truth
        if w is None:
            return []
        dt = max(-1.0, min(t - (w.stamp_ns - self.t0_ns) / 1e9, 1.0))
        return [actor_state(a.id, a.cls, a.x_m + a.speed_mps * dt * math.cos(a.yaw_rad),
                           a.y_m + a.speed_mps * dt * math.sin(a.yaw_rad), a.yaw_rad, a.speed_mps, a.length_m,
                           a.width_m) for a in w.actors]

    def _own_lane_line(self) -> Polyline:
        """The lane route the vehicle follows on its own: the nearest lane-centre column."""
        r = self.route
        centres = [c for c in range(r.cols) if r.col_lane[c] >= 0]
        p = np.array([self.state.x, self.state.y])
        col = min(centres, key=lambda c: float(np.min(np.linalg.norm(r.xy[:, c] - p, axis=1))))
        return Polyline(r.centreline(col))

    def _state_msg(self, now_ns: int, mode: str) -> VehicleState:
        lat, lon = self.frame.to_wgs84(self.state.x, self.state.y)
        return VehicleState(lat_deg=float(lat), lon_deg=float(lon), heading_deg=yaw_to_heading(self.state.yaw),
                            speed_mps=max(0.0, self.state.v), accel_mps2=max(-20.0, min(20.0, self.accel)),
                            length_m=self.spec.length_m, width_m=self.spec.width_m, mode=mode, stamp_ns=now_ns)

    def summary(self) -> dict:
        return {
            "mode_timeline": [{"t_s": round((ns - self.t0_ns) / 1e9, 3), "mode": m, "reason": r}
                              for ns, m, r in self.modes.transitions],
            "final_mode": self.modes.mode,
            "final_speed_mps": round(self.state.v, 3),
            "final_xy_m": [round(self.state.x, 2), round(self.state.y, 2)],
            "max_decel_mps2": round(self.max_decel, 3),
            "mean_decel_mps2": round(self.decel_sum / self.decel_n, 3) if self.decel_n else 0.0,
            "rejected_stale": self.rejected_stale,
            "rejected_layout": self.rejected_layout,
            "refused_paths": self.refused_paths,
            "path_timing": self.timing.summary(),
        }
