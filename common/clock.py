"""Clocks. Cores never read a clock: runners pass ``now_ns`` in.

``WallClock`` is UTC nanoseconds of this host; ``VirtualClock`` is advanced by the
discrete-event simulator. Scenario time is ``(now_ns - t0_ns) / 1e9``.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now_ns(self) -> int: ...


class WallClock:
    """UTC nanoseconds of this host (assumed NTP/PTP synchronised across hosts)."""

    def now_ns(self) -> int:
        return time.time_ns()


class VirtualClock:
    """A clock that only moves when told to."""

    def __init__(self, start_ns: int = 0):
        self._now = int(start_ns)

    def now_ns(self) -> int:
        return self._now

    def advance_to(self, t_ns: int) -> None:
        if t_ns < self._now:
            raise ValueError(f"virtual clock cannot go back from {self._now} to {t_ns}")
        self._now = int(t_ns)


def scenario_time_s(now_ns: int, t0_ns: int) -> float:
    return (now_ns - t0_ns) / 1e9


NS = 1_000_000_000
