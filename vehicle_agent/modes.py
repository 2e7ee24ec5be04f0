"""The vehicle's mode machine: cooperative -> degraded -> minimal_risk, and back.

It decides from the age of the newest usable cloud data (the older of the newest
RiskMap and PlannedPath stamps, against the vehicle's own clock):

* ``cooperative`` while that age is at most ``degrade_after_s``;
* ``degraded`` once it is older (own lane route, onboard sensor only, speed cap);
* ``minimal_risk`` once it is older than ``minimal_risk_after_s`` (the RiskMap's
  3 s horizon: nothing the cloud said still covers the present);
* back to ``cooperative`` only after the data has stayed fresh for
  ``recover_after_s`` (hysteresis against flapping on a lossy link).

A vehicle starts ``degraded``. If no usable data arrives at all, it goes to
``minimal_risk`` once ``minimal_risk_after_s`` have passed since its first update;
from ``minimal_risk`` it only leaves for ``cooperative`` (through the same recovery).
"""

from __future__ import annotations

from dataclasses import dataclass

from common.config import Spec, check_fields, fail

DEFAULT_DEGRADE_AFTER_S = 1.0
DEFAULT_MINIMAL_RISK_AFTER_S = 3.0
DEFAULT_RECOVER_AFTER_S = 0.5


@dataclass(frozen=True)
class ModeConfig:
    degrade_after_s: float = DEFAULT_DEGRADE_AFTER_S
    minimal_risk_after_s: float = DEFAULT_MINIMAL_RISK_AFTER_S
    recover_after_s: float = DEFAULT_RECOVER_AFTER_S

    def __post_init__(self):
        check_fields(self, "vehicle", _MODE_SPECS)
        if self.degrade_after_s >= self.minimal_risk_after_s:
            fail("vehicle.degrade_after_s", f"less than minimal_risk_after_s ({self.minimal_risk_after_s:g} s)",
                 self.degrade_after_s)


_MODE_SPECS = {  # ModeConfig's checks (common.config)
    "degrade_after_s": Spec("float", lo=0.0, lo_open=True, unit="s"),
    "minimal_risk_after_s": Spec("float", lo=0.0, lo_open=True, unit="s"),
    "recover_after_s": Spec("float", lo=0.0, unit="s"),
}


class ModeMachine:
    def __init__(self, cfg: ModeConfig, start_mode: str = "degraded"):
        self.cfg = cfg
        self.mode = start_mode
        self._fresh_since_ns: int | None = None
        self._first_ns: int | None = None
        self._had_data = False
        self.transitions: list[tuple[int, str, str]] = []  # (now_ns, mode, reason)

    def update(self, now_ns: int, data_age_s: float | None) -> str:
        """Feed the current data age (None = never had usable data); returns the mode."""
        c = self.cfg
        if self._first_ns is None:
            self._first_ns = now_ns
        if data_age_s is None:  # no data: as old as the uptime, or lost altogether after some
            data_age_s_eff = float("inf") if self._had_data else (now_ns - self._first_ns) / 1e9
        else:
            self._had_data = True
            data_age_s_eff = data_age_s
        fresh = data_age_s is not None and data_age_s <= c.degrade_after_s
        if fresh:
            if self._fresh_since_ns is None:
                self._fresh_since_ns = now_ns
        else:
            self._fresh_since_ns = None
        new = self.mode
        if self.mode == "cooperative":
            if not fresh:
                new = "minimal_risk" if data_age_s is None or data_age_s > c.minimal_risk_after_s else "degraded"
        else:
            if fresh and (now_ns - self._fresh_since_ns) / 1e9 >= c.recover_after_s:
                new = "cooperative"
            elif self.mode == "degraded" and data_age_s_eff > c.minimal_risk_after_s:
                new = "minimal_risk"
        if new != self.mode:
            reason = "no data" if data_age_s is None else f"data age {data_age_s:.2f}s"
            self.transitions.append((now_ns, new, reason))
            self.mode = new
        return self.mode
