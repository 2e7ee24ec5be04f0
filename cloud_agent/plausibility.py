"""Plausibility of the cloud's inputs: what decodes may still be nonsense.

The decoder checks types and ranges; these checks use what the cloud knows about
its site and about physics. A refused message is counted as ``rejected:<reason>``
by the runner; a refused detection inside an otherwise good ObjectList is dropped
and counted as ``implausible:<reason>`` (the rest of the list is used).

==========================  ========================================================
reason                      when
==========================  ========================================================
``implausible_position``    farther than ``site_margin_m`` beyond the outermost anchor
                            (a VehicleState or a roadside unit refused; a detection dropped)
``implausible_speed``       faster than its class can move (pedestrian 12 m/s, cyclist
                            25 m/s, vehicles 70 m/s)
``implausible_jump``        a vehicle moved farther since its previous report than
                            ``max_speed * dt + jump_tolerance_m``; after
                            ``jump_resets`` such reports in a row the new place is
                            believed (a restarted vehicle), counted as ``jump_reset``
``out_of_order``            a stamp not newer than the one already held from this source
==========================  ========================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from common.config import Spec, check, check_fields, check_keys, from_table

DEFAULT_MAX_SPEED_MPS = {"pedestrian": 12.0, "cyclist": 25.0, "car": 70.0, "truck": 70.0, "bus": 70.0,
                         "unknown": 70.0}
DEFAULT_SITE_MARGIN_M = 100.0
DEFAULT_JUMP_TOLERANCE_M = 10.0
DEFAULT_JUMP_RESETS = 5


_MAX_SPEED = Spec("float", lo=0.0, lo_open=True, unit="m/s")
_PLAUSIBILITY_SPECS = {  # PlausibilityConfig's checks (common.config); max_speed_mps's entries are _MAX_SPEED
    "site_margin_m": Spec("float", lo=0.0, unit="m"),
    "jump_tolerance_m": Spec("float", lo=0.0, unit="m"),
    "jump_resets": Spec("int", lo=1),
    "max_speed_mps": Spec("table"),
}


@dataclass(frozen=True)
class PlausibilityConfig:
    site_margin_m: float = DEFAULT_SITE_MARGIN_M
    jump_tolerance_m: float = DEFAULT_JUMP_TOLERANCE_M
    jump_resets: int = DEFAULT_JUMP_RESETS
    max_speed_mps: dict = field(default_factory=lambda: dict(DEFAULT_MAX_SPEED_MPS))

    def __post_init__(self):
        check_fields(self, "cloud.plausibility", _PLAUSIBILITY_SPECS)
        check_keys("cloud.plausibility.max_speed_mps", self.max_speed_mps, DEFAULT_MAX_SPEED_MPS)
        for k, v in self.max_speed_mps.items():
            check(f"cloud.plausibility.max_speed_mps.{k}", _MAX_SPEED, v)

    @classmethod
    def from_dict(cls, d) -> PlausibilityConfig:
        cfg = from_table(cls, d, "cloud.plausibility")
        return cls(**{**cfg.__dict__, "max_speed_mps": {**DEFAULT_MAX_SPEED_MPS, **cfg.max_speed_mps}})


class Plausibility:
    """Checks against one site: its anchors (site frame, metres) set the extent."""

    def __init__(self, anchors: np.ndarray, cfg: PlausibilityConfig):
        self.cfg = cfg
        extent = float(np.hypot(anchors[:, 0], anchors[:, 1]).max()) if len(anchors) else 0.0
        self.radius_m = extent + cfg.site_margin_m
        self.vmax_vehicle = max(cfg.max_speed_mps.get(c, 70.0) for c in ("car", "truck", "bus"))
        self._last: dict[str, tuple[float, float, int]] = {}  # vehicle -> x, y, stamp of the last accepted report
        self._jumps: dict[str, int] = {}
        self.marked: dict[str, int] = {}  # detections dropped, by reason
        self.jump_resets = 0

    def inside(self, x: float, y: float) -> bool:
        return math.isfinite(x) and math.isfinite(y) and math.hypot(x, y) <= self.radius_m

    def detection(self, x: float, y: float, speed_mps: float, cls: str) -> str | None:
        """None when plausible, else the reason (also counted in ``marked``)."""
        if not self.inside(x, y):
            reason = "implausible_position"
        elif speed_mps > self.cfg.max_speed_mps.get(cls, self.vmax_vehicle):
            reason = "implausible_speed"
        else:
            return None
        self.marked[reason] = self.marked.get(reason, 0) + 1
        return reason

    def detections_ok(self, x: np.ndarray, y: np.ndarray, speed_mps: np.ndarray, classes: list[str]) -> np.ndarray:
        """:meth:`detection` for many at once: a bool (n,) array, True where plausible (the
        refused counted in ``marked`` as there). The distances come from numpy; the few within
        a hair of the radius are measured again with :func:`math.hypot`, as :meth:`inside` does,
        so the same detections pass."""
        with np.errstate(invalid="ignore", over="ignore"):
            dist = np.hypot(x, y)
        inside = np.isfinite(x) & np.isfinite(y) & (dist <= self.radius_m)
        for i in np.flatnonzero(np.abs(dist - self.radius_m) <= 1e-9 * max(self.radius_m, 1.0)).tolist():
            inside[i] = self.inside(float(x[i]), float(y[i]))
        limits, vmax = self.cfg.max_speed_mps, self.vmax_vehicle
        too_fast = np.zeros(len(inside), dtype=bool)
        for i in np.flatnonzero(inside & (speed_mps > min(vmax, *limits.values()))).tolist():  # the few that may be
            too_fast[i] = speed_mps[i] > limits.get(classes[i], vmax)
        for reason, n in (("implausible_position", len(inside) - int(inside.sum())),
                          ("implausible_speed", int(too_fast.sum()))):
            if n:
                self.marked[reason] = self.marked.get(reason, 0) + n
        return inside & ~too_fast

    def vehicle(self, vid: str, x: float, y: float, speed_mps: float, stamp_ns: int) -> str | None:
        """None when this report of vehicle ``vid`` is plausible (and then it is remembered)."""
        if not self.inside(x, y):
            return "implausible_position"
        if speed_mps > self.vmax_vehicle:
            return "implausible_speed"
        last = self._last.get(vid)
        if last is not None:
            lx, ly, lstamp = last
            dt = max(0.0, (stamp_ns - lstamp) / 1e9)
            if math.hypot(x - lx, y - ly) > self.vmax_vehicle * dt + self.cfg.jump_tolerance_m:
                n = self._jumps.get(vid, 0) + 1
                if n < self.cfg.jump_resets:
                    self._jumps[vid] = n
                    return "implausible_jump"
                self.jump_resets += 1  # it insists: a restarted vehicle, believe it
        self._jumps.pop(vid, None)
        self._last[vid] = (x, y, stamp_ns)
        return None

    def forget(self, vid: str) -> None:
        self._last.pop(vid, None)
        self._jumps.pop(vid, None)
