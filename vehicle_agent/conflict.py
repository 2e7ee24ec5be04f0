"""Keeping the junction's conflict zone clear: where the vehicle may stop.

The conflict zone of the vehicle's route is the stretch inside the junction box where
it crosses, merges with or runs against other lanes' traffic
(:func:`common.sitemap.conflict_interval`). Scripted and human traffic there does not
wait for a vehicle that stands in its lane, so the vehicle never *chooses* to stop
inside that stretch:

* before it (its front not yet past the entry), every stop the vehicle plans for the
  cloud's data -- the end of a path that stops short, a risky anchor, the
  ``minimal_risk`` stop -- that would leave its body inside the zone becomes a stop
  at the entry (a stop line), if it can still stop there at its braking limit;
* once committed (front past the entry, or too fast to stop before it), those stops
  inside the zone are dropped and, if there were any (the zone is contested) or its
  target speed would stop it where it is (minimal_risk's), it drives on at no less
  than the clearing speed until its rear is past the exit, braking for a stop
  beyond only once it must.

A hazard its own sensor sees in its path (a pedestrian, a roadblock) still stops it
anywhere: that one is in its own lane, not a lane it blocks.

The zone is computed once, on the vehicle's own lane route, and the vehicle's place in
it is measured along that route; a cloud path runs through the box on the same lane
(the route lattice allows only the legal lane centres there), so distances along the
line it follows agree with distances along its own route where it matters.
"""

from __future__ import annotations

from dataclasses import dataclass

from common.geometry import Polyline
from common.sitemap import Site, conflict_interval

VRU_CLASSES = ("pedestrian", "cyclist")  # their predicted path counts in the zone too
WAIT_BRAKE_SHARE = 0.6  # leaving a contested zone, a stop beyond it waits while this share of max braking makes it
STOPPING_TARGET_MPS = 1.0  # a target speed below this stops the vehicle where it is
ENTERED_TOL_M = 0.3  # a front this far past the entry has entered (a stop at the line may overshoot a little)


@dataclass
class ZonePlan:
    """What :meth:`KeepClear.apply` made of a tick's speed plan."""

    v_target: float
    hazards: list[float]
    soft: list[float]
    state: str  # "none" (no zone ahead), "before", "committed", "cleared"


class KeepClear:
    """The conflict zone of one vehicle's route and the rule above.

    ``route_xy`` (K, 2) [m] is the vehicle's own lane route, ``approach`` its approach
    arm, ``length_m`` its length; ``clear_speed_mps`` the speed at which it leaves the
    zone when it would otherwise stop there; ``max_brake_mps2`` its braking limit, ``comfort_brake_mps2`` the
    rate of a stop with no hazard (minimal_risk)."""

    def __init__(self, site: Site, route_xy, approach: str, length_m: float, clear_speed_mps: float,
                 max_brake_mps2: float, comfort_brake_mps2: float):
        self.length = float(length_m)
        self.clear_speed = float(clear_speed_mps)
        self.max_brake = float(max_brake_mps2)
        self.comfort_brake = float(comfort_brake_mps2)
        self.own = Polyline(route_xy)
        self.zone = conflict_interval(site, self.own.xy, approach)  # (s_enter, s_exit) along the own route
        self._last: tuple | None = None

    def locate(self, x: float, y: float, v: float) -> tuple[str, float]:
        """(state, front): where the vehicle (centre) at ``(x, y)`` at speed ``v`` stands
        towards the zone -- "none" (its route has none), "before", "committed" (front
        past the entry, or too fast to stop before it at the braking limit), "cleared"
        (rear past the exit) -- and its front's arc length along the own route [m]."""
        if self.zone is None:
            return "none", 0.0
        if self._last is not None and self._last[0] == (x, y, v):
            return self._last[1]  # the same pose twice in a tick (predict_vehicles, then apply)
        self._last = ((x, y, v), self._locate(x, y, v))
        return self._last[1]

    def _locate(self, x: float, y: float, v: float) -> tuple[str, float]:
        s_here, _ = self.own.project((x, y))
        front = s_here + self.length / 2
        a, b = self.zone
        if front - self.length > b:
            return "cleared", front
        to_entry = a - front
        if to_entry < -ENTERED_TOL_M or (v > 0.1 and to_entry < v * v / (2 * self.max_brake) - 0.05):
            return "committed", front
        return "before", front

    def predict_vehicles(self, x: float, y: float, v: float) -> bool:
        """False while committed to the zone: a vehicle the sensor sees counts as a hazard
        where it is now, not where it will be. Crossing traffic on its way to the
        vehicle's path is what it must clear the zone for; braking for it there would
        leave it standing in that traffic's lane. A vehicle already in its path, and
        every pedestrian and cyclist where it is going, still stop it."""
        return self.locate(x, y, v)[0] != "committed"

    def apply(self, x: float, y: float, v: float, v_target: float, sensed: list[float],
              zone_stops: list[float], soft: list[float]) -> ZonePlan:
        """The tick's speed plan with the zone kept clear, for the vehicle (centre) at
        ``(x, y)`` at speed ``v``. Distances are from the vehicle's front along the
        line it follows: ``sensed`` hazards its own sensor sees (kept as they are),
        ``zone_stops`` hazard stops from the cloud's data (risky anchors), ``soft`` the
        end of a path that stops short. ``v_target`` 0 is a stop where the vehicle is
        (minimal_risk). Distances along the line and along the own route agree in the
        box, where both run down the same lane."""
        state, front = self.locate(x, y, v)
        if state in ("none", "cleared"):
            return ZonePlan(v_target, sensed + zone_stops, soft, state)
        a, b = self.zone
        to_entry = a - front

        def inside(d: float) -> bool:  # the body, stopped with its front at front + d, overlaps (a, b)
            return front + d > a and front + d - self.length < b

        def short_of_exit(d: float) -> bool:  # stopped with its front at front + d, the rear is not past b
            return front + d - self.length < b

        if state == "committed":
            # committed, it can no longer stop before the entry either: every stop short of the
            # point where its rear is past the exit would leave it inside
            keep = [d for d in zone_stops if not short_of_exit(d)]
            kept_soft = [d for d in soft if not short_of_exit(d)]
            # contested (the cloud's data would stop it inside) or a target that would stop it here
            # (minimal_risk's): it leaves at no less than the clearing speed; else its own target stands
            contested = len(keep) < len(zone_stops) or len(kept_soft) < len(soft)
            if not (contested or v_target < STOPPING_TARGET_MPS):
                return ZonePlan(v_target, sensed + keep, kept_soft, "committed")
            # stops beyond the exit wait until it has cleared, as long as it can still make them from
            # the exit at most at WAIT_BRAKE_SHARE of its braking limit
            clear_in = b + self.length - front

            def can_wait(d: float) -> bool:
                return v * v / (2 * max(d - clear_in, 0.01)) <= WAIT_BRAKE_SHARE * self.max_brake

            keep = [d for d in keep if not can_wait(d)]
            kept_soft = [d for d in kept_soft if not can_wait(d)]
            return ZonePlan(max(v_target, self.clear_speed), sensed + keep, kept_soft, "committed")
        # before the zone: a stop that would leave the body inside moves back to the entry
        moved = [to_entry if inside(d) else d for d in zone_stops]
        soft = [max(to_entry, 0.0) if inside(d) else d for d in soft]
        if v_target <= 0.0 and inside(v * v / (2 * self.comfort_brake)):
            soft.append(max(to_entry, 0.0))  # the comfortable stop would end inside: stop at the line
        return ZonePlan(v_target, sensed + moved, soft, "before")

