"""An ICV on a corridor of sites: one :class:`~vehicle_agent.core.VehicleCore` per site it
drives through (a *leg*, in that site's frame, with that site's route, anchors and
keep-clear zone), of which the leg of the site it is in drives; a handover moves its
state to the next leg.

The sites are cells: a vehicle is in the site whose origin is the nearest (the cells meet
half-way between two junctions, where their arms end). Within ``handover_ahead_m`` of the
boundary ahead it announces the next site: its Intention (``site``, ``next_site``) and its
state go to both, so the next site's cloud plans for it before it arrives, and it takes
that site's RiskMap and path as well (it subscribes to every site of its route, and drops
what a site it is neither in nor approaching sends). While it holds both paths it follows
them joined at the boundary: the current site's path up to it, the next site's beyond it,
so that the end of a site's lattice is never a stop. At the boundary the next leg takes
over, already holding its site's data; the old site's path and RiskMap stop counting, and the
old site is sent one more Intention, naming the site it is in now: its cloud stops planning for it.
Its state still goes to the site behind it while it is within ``handover_ahead_m`` of it
(that site's units and cloud see it leave).

A message of a site it is not in came over the backbone (:meth:`CorridorVehicleCore.crossed`):
the link ``site->veh`` delays it (``vrc launch --site-latency``).

One mode machine spans the legs: it runs on the age of the current site's data; a site
that sends nothing (no cloud there, or a dead one) ages as a lost cloud does, from the
newest data the vehicle had of the site before.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common import keys
from common.geometry import Polyline
from common.messages import Intention, Message, WorldTruth, pack_f32
from common.scenario import Scenario
from runtime.core import Core
from vehicle_agent.core import VehicleConfig, VehicleCore
from vehicle_agent.dynamics import BicycleState

HANDOVER_AHEAD_M = 40.0  # announce the next site this far before its boundary [m]


class CorridorVehicleCore(Core):
    role = "veh"
    publishes = VehicleCore.publishes
    subscribes = VehicleCore.subscribes

    def __init__(self, scenario: Scenario, veh_id: str, t0_ns: int, cfg: VehicleConfig | None = None,
                 seed: int = 0, handover_ahead_m: float = HANDOVER_AHEAD_M):
        self.spec = scenario.icv(veh_id)
        self.route = tuple(self.spec.sites) or (scenario.site_id,)
        self.legs = {s: VehicleCore(scenario.part(s), veh_id, t0_ns, cfg, seed=seed) for s in self.route}
        first = self.legs[self.route[0]]
        self.cfg = first.cfg
        self.agent_id, self.site, self.t0_ns = veh_id, self.route[0], t0_ns  # Health and presence: its first site
        self.tick_period_ns, self.tick_align_ns = first.tick_period_ns, first.tick_align_ns
        self.modes = first.modes
        for leg in self.legs.values():
            leg.modes = self.modes  # one mode machine across the sites
        self.ahead_m = handover_ahead_m
        ref = first.frame  # every site's origin in the first site's frame: the cells
        self.origins = {s: np.array(ref.to_local(leg.frame.lat0_deg, leg.frame.lon0_deg), dtype=np.float64)
                        for s, leg in self.legs.items()}
        self._gaps: dict[tuple[str, str], float] = {}
        self.k = 0  # the index in route of the site it is in
        self.next_site = ""  # announced: within ahead_m of its boundary
        self.last_tick_ns: int | None = None
        self.last_intent_ns = -(10**18)
        self.last_data_ns: int | None = None  # the older stamp of the last site's path and RiskMap it left
        self.handovers: list[dict] = []
        self.other_site = 0  # messages from a site it is neither in nor approaching
        self.max_data_age_s = 0.0  # the largest age of its data on a cooperative tick
        self._joined: tuple = (None, None, None)  # (the current path, the next site's, the two joined)
        self._left = ""  # the site it has just left, until its cloud is told

    # -- where it is ------------------------------------------------------------------
    @property
    def leg(self) -> VehicleCore:
        return self.legs[self.route[self.k]]

    def _here(self) -> np.ndarray:
        """Its position in the first site's frame."""
        leg = self.leg
        lat, lon = leg.frame.to_wgs84(leg.state.x, leg.state.y)
        return np.array(self.legs[self.route[0]].frame.to_local(lat, lon), dtype=np.float64)

    def _past(self, p: np.ndarray, a: str, b: str) -> float:
        """How far ``p`` is past the boundary between the cells of sites ``a`` and ``b`` [m]
        (negative: still in ``a``'s)."""
        oa, ob = self.origins[a], self.origins[b]
        return float((p - oa) @ (p - oa) - (p - ob) @ (p - ob)) / self._twice_gap(a, b)

    def _twice_gap(self, a: str, b: str) -> float:
        """Twice the distance between the origins of sites ``a`` and ``b`` [m], worked out once a pair."""
        g = self._gaps.get((a, b))
        if g is None:
            g = self._gaps[(a, b)] = 2.0 * float(np.linalg.norm(self.origins[b] - self.origins[a]))
        return g

    def _past_each(self, pts: np.ndarray, a: str, b: str) -> np.ndarray:
        """:meth:`_past` of each row of ``pts`` (n x 2), at once: the same values to the bit (a
        two-value dot product is the sum of the two squares)."""
        oa, ob = self.origins[a], self.origins[b]
        da, db = pts - oa, pts - ob
        return ((da[:, 0] * da[:, 0] + da[:, 1] * da[:, 1]) - (db[:, 0] * db[:, 0] + db[:, 1] * db[:, 1])) / (
            self._twice_gap(a, b))

    def _to_leg(self, src: VehicleCore, dst: VehicleCore, xy: np.ndarray) -> np.ndarray:
        lat, lon = src.frame.to_wgs84(xy[:, 0], xy[:, 1])
        x, y = dst.frame.to_local(lat, lon)
        return np.column_stack([x, y]).astype(np.float64)

    def _locate(self, now_ns: int) -> np.ndarray:
        """Hand over at the boundary; announce the next site within ``ahead_m`` of it. Returns
        where it is (the first site's frame)."""
        p = self._here()
        while self.k + 1 < len(self.route) and self._past(p, self.route[self.k], self.route[self.k + 1]) >= 0.0:
            self._handover(now_ns)
        nxt = self.route[self.k + 1] if self.k + 1 < len(self.route) else ""
        self.next_site = nxt if nxt and -self._past(p, self.route[self.k], nxt) <= self.ahead_m else ""
        return p

    def _handover(self, now_ns: int) -> None:
        old, new = self.leg, self.legs[self.route[self.k + 1]]
        s = old.state
        ahead = np.array([[s.x, s.y], [s.x + math.cos(s.yaw), s.y + math.sin(s.yaw)]])
        (x, y), (x1, y1) = self._to_leg(old, new, ahead)
        new.state = BicycleState(float(x), float(y), math.atan2(y1 - y, x1 - x), s.v)
        new.accel, new.last_tick_ns = old.accel, old.last_tick_ns
        new.own_line = new._own_lane_line()
        stamps = [m.stamp_ns for m in (old.path_msg, old.risk_msg) if m is not None]
        if stamps:
            self.last_data_ns = min(stamps)
        old.path_msg = old.path_line = old.risk_msg = old.risk = None  # the site it left stops counting
        age = new.data_age_s(now_ns)  # what it holds of the site it enters
        self._joined = (None, None, None)
        self.handovers.append({"t_s": round((now_ns - self.t0_ns) / 1e9, 3), "from": self.route[self.k],
                               "to": self.route[self.k + 1], "mode": self.modes.mode,
                               "had_path": new.path_msg is not None, "had_risk": new.risk_msg is not None,
                               "data_age_s": None if age is None else round(age, 3)})
        self.k += 1
        self._left = self.route[self.k - 1]  # told at the next intention that the vehicle has left it

    # -- inputs -----------------------------------------------------------------------
    def subscriptions(self) -> list[str]:
        return [e for leg in self.legs.values() for e in leg.subscriptions()]

    def on_message(self, key: str, msg: Message, now_ns: int) -> str | None:
        k = keys.parse(key)
        site = k.site if k is not None else ""
        if isinstance(msg, WorldTruth):  # every leg's sensor has its site's truth at hand
            return self.legs[site].on_message(key, msg, now_ns) if site in self.legs else None
        if site != self.route[self.k] and site != self.next_site:
            self.other_site += 1
            return None
        return self.legs[site].on_message(key, msg, now_ns)

    def crossed(self, key: str) -> bool:
        """A site's message (its cloud's, its units') came over the backbone: from a site it is not in."""
        k = keys.parse(key)
        return k is not None and k.sender in ("cloud", "rsu") and k.site != self.route[self.k]

    def _data_age(self, now_ns: int) -> float | None:
        age = self.leg.data_age_s(now_ns)
        if age is None and self.last_data_ns is not None:  # a silent site: as the data it had ages
            age = (now_ns - self.last_data_ns) / 1e9
        return age

    def _join_paths(self) -> None:
        """The current site's path up to the boundary and the next site's beyond it, as one."""
        leg = self.leg
        cur = leg.path_msg if leg.path_msg is not self._joined[2] else self._joined[0]
        nxt = self.legs[self.next_site].path_msg if self.next_site else None
        if cur is None or nxt is None:
            if cur is not None and leg.path_msg is not cur:
                leg.path_msg, leg.path_line = cur, Polyline(cur.points_array())
            return
        if self._joined[0] is cur and self._joined[1] is nxt:
            return
        a, b = self.route[self.k], self.next_site
        first = self.legs[self.route[0]]
        pa, pb = cur.points_array(), self._to_leg(self.legs[b], leg, nxt.points_array())
        la, lb = cur.speed_array(), nxt.speed_array()
        in_a = self._past_each(self._to_leg(leg, first, pa), a, b) < 0.0
        in_b = self._past_each(self._to_leg(leg, first, pb), a, b) >= 0.0
        pts = np.vstack([pa[in_a], pb[in_b]])
        if len(pts) < 2 or len(la) != len(pa) or len(lb) != len(pb):
            return
        joined = dataclasses.replace(cur, points=pack_f32(pts), speed_limit_mps=pack_f32(np.concatenate(
            [la[in_a], lb[in_b]])), reaches_destination=nxt.reaches_destination)
        leg.path_msg, leg.path_line = joined, Polyline(joined.points_array())
        self._joined = (cur, nxt, joined)

    # -- the loop ---------------------------------------------------------------------
    def tick(self, now_ns: int) -> list[tuple[str, Message]]:
        p = self._locate(now_ns)
        leg = self.leg
        age = self._data_age(now_ns)
        mode = "onboard" if self.cfg.scheme == 1 else self.modes.update(now_ns, age)
        if mode == "cooperative" and age is not None:
            self.max_data_age_s = max(self.max_data_age_s, age)
        t = leg.scenario_time(now_ns)
        if t >= 0 and self.last_tick_ns is not None:
            dt = min((now_ns - max(self.last_tick_ns, self.t0_ns)) / 1e9, 0.2)
            if dt > 0:
                if self.cfg.scheme >= 3:
                    self._join_paths()
                leg._drive(mode, t, dt)
        leg.last_tick_ns = self.last_tick_ns = now_ns
        state = leg._state_msg(now_ns, mode)
        here, nxt = self.route[self.k], self.next_site
        sites = [here] + ([nxt] if nxt else [])
        if self.k > 0 and self._past(p, self.route[self.k - 1], here) <= self.ahead_m:
            sites.insert(0, self.route[self.k - 1])  # just out of it: its units and cloud see it leave
        out: list[tuple[str, Message]] = [(keys.veh_state(s, self.agent_id), state) for s in sites]
        left, self._left = self._left, ""
        if self.cfg.scheme >= 3 and (left or now_ns - self.last_intent_ns >= self.cfg.intent_period_s * 1e9):
            self.last_intent_ns = now_ns
            for s in ([left] if left else []) + [here] + ([nxt] if nxt else []):  # the one left: it is out
                spec = self.legs[s].spec
                out.append((keys.veh_intent(s, self.agent_id), Intention(
                    approach=spec.approach, maneuver=spec.maneuver, cruise_speed_mps=spec.cruise_speed_mps,
                    site=here, next_site=nxt, stamp_ns=now_ns)))
        return out

    def summary(self) -> dict:
        out = self.leg.summary()
        legs = list(self.legs.values())
        n = sum(x.decel_n for x in legs)
        out.update(max_decel_mps2=round(max(x.max_decel for x in legs), 3),
                   mean_decel_mps2=round(sum(x.decel_sum for x in legs) / n, 3) if n else 0.0,
                   rejected_stale=sum(x.rejected_stale for x in legs),
                   rejected_layout=sum(x.rejected_layout for x in legs),
                   refused_paths=sum(x.refused_paths for x in legs),
                   site=self.route[self.k], sites=list(self.route), handovers=self.handovers,
                   other_site_messages=self.other_site, max_data_age_s=round(self.max_data_age_s, 3))
        return out
