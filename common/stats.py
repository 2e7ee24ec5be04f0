"""Summary statistics shared by the agents, the tools and the benchmarks.

One percentile: linear interpolation between the two nearest ranks (numpy's default
method), so the p50 of an even number of values is the mean of the middle two.
:func:`percentile_sorted` gives the same figure, bit for bit, from values kept sorted,
without a pass over them (a link's delays, asked for every second).

:class:`StageTimes` keeps how long each stage of a core's tick took over the last
second of ticks. A core stays sans-I/O: it never reads a clock itself; whoever runs it
(the runner, a benchmark) hands it a timer, and without one every call is a no-op.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Sequence

import numpy as np


def percentile(values: Iterable[float], q: float) -> float:
    """The ``q``-th percentile (0 to 100) of ``values``, linearly interpolated; nan when there are none."""
    a = np.asarray(values if isinstance(values, np.ndarray) else list(values), dtype=np.float64)
    return float(np.percentile(a, q)) if a.size else math.nan


def percentile_sorted(values: Sequence[float], q: float) -> float:
    """:func:`percentile` of ``values`` already sorted ascending, the same figure bit for bit, in
    constant time: the value at rank ``(n - 1) * q / 100``, interpolated towards the next one as
    numpy does (from the nearer end); nan when there are none."""
    if not 0 <= q <= 100:
        raise ValueError(f"percentile: q={q!r} is not in [0, 100]")
    n = len(values)
    if n == 0:
        return math.nan
    rank = (n - 1) * (q / 100)
    if rank >= n - 1:
        return float(values[-1])
    i = math.floor(rank)
    t = rank - i
    a, b = float(values[i]), float(values[i + 1])
    return b - (b - a) * (1 - t) if t >= 0.5 else a + (b - a) * t


class StageTimes:
    """Per-stage durations [ms] of the ticks of the last ``window_ns`` (tick time, not wall time)."""

    def __init__(self, window_ns: int = 1_000_000_000):
        self.timer: Callable[[], float] | None = None  # seconds, e.g. time.perf_counter; None: off
        self.window_ns = window_ns
        self._stages: dict[str, deque[tuple[int, float]]] = {}
        self._tick_ns = 0
        self._t = 0.0

    def start(self, now_ns: int) -> None:
        """A tick at ``now_ns`` begins: its first stage is timed from here."""
        if self.timer is not None:
            self._tick_ns = now_ns
            self._t = self.timer()

    def lap(self, stage: str) -> None:
        """``stage`` ends here; the next one is timed from here."""
        if self.timer is None:
            return
        t = self.timer()
        q = self._stages.get(stage)
        if q is None:
            q = self._stages[stage] = deque()
        q.append((self._tick_ns, (t - self._t) * 1e3))
        while q[0][0] <= self._tick_ns - self.window_ns:
            q.popleft()
        self._t = t

    def last_second_ms(self, now_ns: int | None = None) -> dict[str, list[float]]:
        """Each stage's durations [ms] over the window's ticks, oldest first (empty while off);
        with ``now_ns``, only those of the ticks in the window that ends there."""
        if now_ns is None:
            return {k: [ms for _, ms in q] for k, q in self._stages.items()}
        since = now_ns - self.window_ns
        return {k: [ms for t, ms in q if t > since] for k, q in self._stages.items()}

    def summary_ms(self, now_ns: int | None = None) -> dict[str, float]:
        """``<stage>:p50`` and ``<stage>:p99`` [ms] of each stage timed in the window (what
        an agent's Health carries as ``stage_ms``); empty while off."""
        out: dict[str, float] = {}
        for name, ms in self.last_second_ms(now_ns).items():
            if ms:
                out[f"{name}:p50"] = round(percentile(ms, 50), 4)
                out[f"{name}:p99"] = round(percentile(ms, 99), 4)
        return out
