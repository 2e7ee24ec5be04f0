"""The roadside unit's core: senses the world's ground truth at its rate with range, field
of view, occlusion, noise and misses, and returns ObjectList messages in WGS84.

A unit with recorded detections (``[[rsus]] replay``, :mod:`common.replay`) has no
sensor model: the data is the sensor. At sample k it sends the recorded frame k as it
is (a frame the recording lacks is a sample with no ObjectList).

The scene is the world agent's ground truth (``vrc/<site>/world/truth``; the unit never
reads the scenario's actors): the latest truth at or before the sample, its actors moved on
at their speed to the sample's instant. A scripted scenario's world publishes a truth for
every sampling instant (the scripted state there, exactly); SUMO's world one each 0.1 s.

ICVs are part of the scene: their true poses come from their VehicleState messages
(predicted to the measurement time), so the roadside sensor sees them and they
occlude like any other object.

A unit that serves traffic signals (``[[signals]] rsu``) also sends their states at every
sample (SignalState on ``vrc/<site>/rsu/<id>/signal``), recorded frames missing or not. In a
world scenario the world's truth carries its traffic lights (the signal controller's word);
each is relayed by the unit nearest its stop line, as a roadside unit relays the SPaT of its
junction's controller.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from common import keys
from common.geo import LocalFrame, heading_to_yaw, yaw_to_heading
from common.messages import (
    DetectedObject,
    Message,
    ObjectList,
    SignalInfo,
    SignalState,
    VehicleState,
    WorldTruth,
    pack_f32,
)
from common.scenario import ActorState, Scenario
from common.sensing import SensorSpec, actor_state, sense
from runtime.core import Core

CLOCK_SKEW_NS = 500_000_000  # VehicleStates stamped further in the future are ignored
TRUTHS_KEPT = 8  # the world's latest truths kept, by stamp (a scripted world sends those of the period ahead)


def object_id(name: str) -> int:
    """A stable numeric id for an actor name (what a tracker would assign)."""
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


class RoadsideCore(Core):
    role = "rsu"
    # what it sends and receives (vrc.roster reads these: the router's access rules come from them)
    publishes = (keys.Topic("objects", keys.SELF), keys.Topic("signal", keys.SELF))
    subscribes = (keys.Topic("state"), keys.Topic("truth"))

    def __init__(self, scenario: Scenario, rsu_id: str, t0_ns: int, seed: int = 0):
        self.scenario = scenario
        self.spec = scenario.rsu(rsu_id)
        self.agent_id = rsu_id
        self.site = scenario.site_id
        self.t0_ns = t0_ns
        self.frame = LocalFrame(scenario.site_params.origin_lat_deg, scenario.site_params.origin_lon_deg)
        self.tick_period_ns = int(1e9 / self.spec.rate_hz)
        self.tick_align_ns = t0_ns  # every unit samples on the same grid (PTP-triggered sensors)
        lat0, lon0 = self.frame.to_wgs84(self.spec.x_m, self.spec.y_m)
        self.sensor_lat_lon = (float(lat0), float(lon0))  # where it stands, on every ObjectList
        self.sensor = SensorSpec(self.spec.x_m, self.spec.y_m, heading_to_yaw(self.spec.heading_deg),
                                 self.spec.range_m, self.spec.fov_deg, self.spec.noise_sd_m, self.spec.miss_prob)
        self.seed = seed
        self.last_sample: int | None = None
        self.vehicles: dict[str, tuple[VehicleState, float, float]] = {}
        self.frames = 0
        self.detections = 0
        self.rejected_future = 0
        self.world_truths: dict[int, WorldTruth] = {}  # the latest TRUTHS_KEPT, by stamp
        self.signals = [s for s in getattr(scenario, "signals", []) if s.rsu == rsu_id]
        self._relays: dict[tuple[str, bytes], bool] = {}  # a world signal -> this unit is the nearest to it

    def subscriptions(self) -> list[str]:
        # a unit replaying recorded detections needs no truth, but for a SUMO world's signals it relays
        needs_truth = self.spec.replay is None or getattr(self.scenario, "world", None) is not None
        return keys.exprs([t for t in self.subscribes if t.kind != "truth" or needs_truth], self.site, self.agent_id,
                          self.role)

    def on_message(self, key: str, msg: Message, now_ns: int) -> None:
        if msg.stamp_ns > now_ns + CLOCK_SKEW_NS:
            self.rejected_future += 1
            return
        if isinstance(msg, VehicleState):
            x, y = self.frame.to_local(msg.lat_deg, msg.lon_deg)
            self.vehicles[keys.id_from_key(key)] = (msg, float(x), float(y))  # the key, not the header, says who
        elif isinstance(msg, WorldTruth):
            self.world_truths[msg.stamp_ns] = msg
            while len(self.world_truths) > TRUTHS_KEPT:
                del self.world_truths[min(self.world_truths)]

    def _icv_truth(self, now_ns: int) -> list[ActorState]:
        out = []
        for vid, (st, x, y) in self.vehicles.items():
            dt = max(0.0, min((now_ns - st.stamp_ns) / 1e9, 1.0))
            yaw = heading_to_yaw(st.heading_deg)
            ahead = st.speed_mps * dt
            out.append(actor_state(vid, "car", x + ahead * math.cos(yaw), y + ahead * math.sin(yaw),
                                  yaw, st.speed_mps, st.length_m, st.width_m))
        return out

    def _world_truth(self, stamp_ns: int) -> list[ActorState]:
        """The world's actors at ``stamp_ns``: the latest truth at or before it (else the
        earliest after), each moved on along its heading at its speed (at most 1 s)."""
        if not self.world_truths:
            return []
        before = [s for s in self.world_truths if s <= stamp_ns]
        truth = self.world_truths[max(before) if before else min(self.world_truths)]
        dt = max(-1.0, min((stamp_ns - truth.stamp_ns) / 1e9, 1.0))
        return [actor_state(a.id, a.cls, a.x_m + a.speed_mps * dt * math.cos(a.yaw_rad),
                           a.y_m + a.speed_mps * dt * math.sin(a.yaw_rad), a.yaw_rad, a.speed_mps, a.length_m,
                           a.width_m) for a in truth.actors]

    def sample_ns(self, now_ns: int) -> tuple[int, int]:
        """(index, instant) of the sample a tick at ``now_ns`` takes: the latest instant of
        the shared grid t0 + k * period. The sensor is triggered on the grid; the process
        reading it out a few ms late does not move the scene it saw."""
        k = (now_ns - self.t0_ns) // self.tick_period_ns
        return k, self.t0_ns + k * self.tick_period_ns

    def tick(self, now_ns: int) -> list[tuple[str, Message]]:
        k, stamp_ns = self.sample_ns(now_ns)
        if k == self.last_sample:
            return []  # a tick late by a period or more: that sample is out already
        self.last_sample = k
        self.stages.start(now_ns)  # timed live only (the runner's timer)
        t = max(0.0, (stamp_ns - self.t0_ns) / 1e9)
        relayed = self._world_signals(stamp_ns)
        out = [self._signal_state(t, stamp_ns, relayed)] if self.signals or relayed else []
        if self.spec.replay is not None:
            seen = self.spec.replay.states(k) if k >= 0 else []
            if not seen:
                return out  # a frame the recording does not have
        else:
            scene = self._world_truth(stamp_ns) + self._icv_truth(stamp_ns)
            seen = sense(self.sensor, scene, noise_key=f"{self.seed}:{self.agent_id}:{k}")
        self.stages.lap("sense")
        objs = []
        if seen:
            lats, lons = self.frame.to_wgs84(np.array([o.x for o in seen], dtype=np.float64),
                                             np.array([o.y for o in seen], dtype=np.float64))
            for o, lat, lon in zip(seen, lats.tolist(), lons.tolist()):
                objs.append(DetectedObject(
                    obj_id=object_id(o.id), cls=o.cls, lat_deg=lat, lon_deg=lon,
                    heading_deg=yaw_to_heading(o.yaw), speed_mps=float(o.speed), length_m=o.length, width_m=o.width,
                ))
        lat0, lon0 = self.sensor_lat_lon
        self.frames += 1
        self.detections += len(objs)
        msg = ObjectList(objects=objs, sensor_lat_deg=lat0, sensor_lon_deg=lon0,
                         range_m=self.spec.range_m, stamp_ns=stamp_ns)
        self.stages.lap("detections")
        return [*out, (keys.rsu_objects(self.site, self.agent_id), msg)]

    def _world_signals(self, stamp_ns: int) -> list[SignalInfo]:
        """The world's signals this unit relays, as the latest truth at or before ``stamp_ns``
        has them: those whose stop line is nearer to it than to any other unit (the first
        unit of the scenario on a tie)."""
        before = [s for s in self.world_truths if s <= stamp_ns]
        if not before:
            return []
        out = []
        for info in self.world_truths[max(before)].signals:
            mine = self._relays.get((info.id, info.stop_line))
            if mine is None:
                cx, cy = info.stop_line_array().mean(axis=0) if info.stop_line else (0.0, 0.0)
                near = min(self.scenario.rsus, key=lambda r: math.hypot(r.x_m - cx, r.y_m - cy))
                mine = self._relays[(info.id, info.stop_line)] = near.id == self.agent_id
                while len(self._relays) > 1024:  # a hostile truth's signals do not pile up
                    del self._relays[next(iter(self._relays))]
            if mine:
                out.append(info)
        return out

    def _signal_state(self, t: float, stamp_ns: int, relayed: list | None = None) -> tuple[str, SignalState]:
        infos = list(relayed or ())
        for s in self.signals:
            state, remain = s.state_at(t)
            infos.append(SignalInfo(id=s.id, state=state, stop_line=pack_f32(s.stop_line), remain_s=round(remain, 3)))
        return keys.rsu_signal(self.site, self.agent_id), SignalState(signals=infos[:256], stamp_ns=stamp_ns)

    def summary(self) -> dict:
        return {"frames": self.frames, "detections": self.detections, "rejected_future": self.rejected_future}
