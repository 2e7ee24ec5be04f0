"""A link's delay percentiles (what each agent's Health carries every second) are kept sorted as
delays arrive; they must stay the figures :func:`common.stats.percentile` gives over the same
kept delays, exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

import common.link as link_mod
from common.link import Link, LinkSpec
from common.stats import percentile, percentile_sorted

MS = 1_000_000
QS = (0, 1, 10, 25, 50, 75, 90, 99, 99.9, 100)


@pytest.mark.parametrize("seed", range(4))
def test_percentile_sorted_is_percentile_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    for n in list(range(1, 40)) + [99, 100, 101, 1000, 4321]:
        if seed % 2:  # ties, whole milliseconds
            v = rng.integers(0, 20, n).astype(np.float64)
        else:  # delays as the link keeps them: ns over 1e6
            v = rng.integers(0, 500 * MS, n).astype(np.float64) / 1e6
        s = np.sort(v)
        for q in QS + tuple(rng.uniform(0, 100, 5)):
            assert percentile_sorted(s, q) == percentile(v, q), (n, q)


def test_percentile_sorted_of_nothing_and_a_q_out_of_range():
    assert math.isnan(percentile_sorted([], 50))
    assert percentile_sorted([1.0, 2.0, 4.0], 50) == 2.0 and percentile_sorted([1.0, 2.0, 4.0], 75) == 3.0
    with pytest.raises(ValueError, match="not in"):
        percentile_sorted([1.0], 101)


def delay_figures(delays_ns: list[int]) -> dict:
    """What stats() must give: the old computation, straight over the delays (none: no figures)."""
    if not delays_ns:
        return {}
    arr = np.asarray(delays_ns, dtype=np.float64) / 1e6
    return {"delay_p50_ms": percentile(arr, 50), "delay_p90_ms": percentile(arr, 90),
            "delay_p99_ms": percentile(arr, 99), "delay_max_ms": float(arr.max())}


def figures(st: dict) -> dict:
    return {k: v for k, v in st.items() if k.startswith("delay_")}


def run(link: Link, n: int, ask_at: set[int], seed: int = 0) -> list[tuple[dict, list[int]]]:
    """``n`` messages on ``link``, its stats asked after the i-th for each i in ``ask_at``: each
    answer with every delay delivered so far (from the delivery times the link returned)."""
    rng = np.random.default_rng(seed)
    recv = rng.integers(0, 30 * MS, n).cumsum().tolist()
    seen: list[int] = []
    answers = []
    for i, t in enumerate(recv, 1):
        seen.extend(d - t for d in link.deliveries(t))
        if i in ask_at:
            answers.append((link.stats(), list(seen)))
    return answers


@pytest.mark.parametrize("spec", [
    LinkSpec("uniform", 50 * MS, 500 * MS, loss=0.1, dup=0.05),  # FIFO: a delay can grow behind the one before
    LinkSpec("gamma", 20 * MS, 60 * MS, fifo=False, corr=0.3),
    LinkSpec("fixed", 0, 0, fifo=False),  # the ideal link's short way
    LinkSpec("normal", 40 * MS, 30 * MS),
])
def test_stats_give_the_percentiles_of_the_delays_delivered_asked_now_and_then(spec):
    link = Link("veh->cloud", spec, seed=3)
    ask = {1, 2, 3, 50, 51, 400, 401, 402, 1999, 2000, 3000}  # once a delay, a few together, many together
    answers = run(link, 3000, ask)
    assert len(answers) == len(ask)
    for st, delays in answers:
        assert figures(st) == delay_figures(delays)
    assert link.stats() == answers[-1][0]  # nothing new: the same figures


def test_the_window_is_the_first_kept_delays_asked_before_during_and_after_it_fills(monkeypatch):
    monkeypatch.setattr(link_mod, "KEPT_DELAYS", 500)
    spec = LinkSpec("uniform", 10 * MS, 900 * MS, fifo=False)
    asked = Link("veh->cloud", spec, seed=1)
    answers = run(asked, 2000, {100, 499, 500, 501, 1200, 2000})
    for st, delays in answers:
        assert figures(st) == delay_figures(delays[:500])
    assert asked.offered == 2000 and len(asked._kept_ms) == 500
    once = Link("veh->cloud", spec, seed=1)  # never asked until the end: the same window
    (st, delays), = run(once, 2000, {2000})
    assert st == answers[-1][0] and figures(st) == delay_figures(delays[:500])


def test_no_delay_figures_before_a_delivery():
    link = Link("veh->cloud", LinkSpec(loss=1.0))
    assert "delay_p50_ms" not in link.stats()
    link.admit(0)
    st = link.stats()
    assert st["dropped"] == 1 and figures(st) == {}
