"""The vehicle's mode machine (vehicle_agent/modes.py): thresholds, hysteresis and
the transition log."""

from __future__ import annotations

import pytest

from common.errors import ConfigError
from vehicle_agent.modes import ModeConfig, ModeMachine

S = 1_000_000_000  # ns per second
CFG = ModeConfig(degrade_after_s=1.0, minimal_risk_after_s=3.0, recover_after_s=0.5)


def ns(t: float) -> int:
    return int(round(t * S))


def run(m: ModeMachine, samples):
    """Feed (t_s, age_s) pairs; return the mode after each."""
    return [m.update(ns(t), age) for t, age in samples]


def test_starts_degraded():
    m = ModeMachine(CFG)
    assert m.mode == "degraded"
    assert m.transitions == []


def test_no_data_at_start_up_degraded_then_minimal_risk():
    """Never any data: degraded until minimal_risk_after_s since the first update."""
    m = ModeMachine(CFG)
    assert run(m, [(t, None) for t in (10.0, 11.0, 13.0, 13.05, 30.0)]) == ["degraded"] * 3 + ["minimal_risk"] * 2
    assert m.transitions == [(ns(13.05), "minimal_risk", "no data")]


def test_becomes_cooperative_only_after_recover_time():
    m = ModeMachine(CFG)
    modes = run(m, [(10.0, 0.1), (10.1, 0.1), (10.3, 0.2), (10.49, 0.1), (10.5, 0.1), (10.6, 0.1)])
    assert modes == ["degraded"] * 4 + ["cooperative"] * 2
    assert m.transitions == [(ns(10.5), "cooperative", "data age 0.10s")]


def test_fresh_means_at_most_degrade_after():
    m = ModeMachine(CFG)
    assert run(m, [(0.0, 1.0), (0.5, 1.0)]) == ["degraded", "cooperative"]  # age == 1.0 is still fresh
    m = ModeMachine(CFG)
    assert run(m, [(0.0, 1.01), (0.5, 1.01), (5.0, 1.01)]) == ["degraded"] * 3


def test_zero_recover_time_recovers_at_once():
    m = ModeMachine(ModeConfig(1.0, 3.0, 0.0))
    assert m.update(ns(2.0), 0.2) == "cooperative"


def cooperative_machine(t0=0.0):
    m = ModeMachine(CFG)
    run(m, [(t0, 0.1), (t0 + 0.5, 0.1)])
    assert m.mode == "cooperative"
    return m


def test_degrades_when_age_exceeds_threshold():
    m = cooperative_machine()
    assert run(m, [(1.0, 0.6), (1.4, 1.0), (1.5, 1.1)]) == ["cooperative", "cooperative", "degraded"]
    assert m.transitions[-1] == (ns(1.5), "degraded", "data age 1.10s")


def test_minimal_risk_when_age_exceeds_its_threshold():
    m = cooperative_machine()
    modes = run(m, [(1.5, 1.1), (2.0, 2.0), (3.0, 3.0), (3.1, 3.1), (4.0, 4.0)])
    assert modes == ["degraded", "degraded", "degraded", "minimal_risk", "minimal_risk"]
    assert [(t, mode) for t, mode, _ in m.transitions[1:]] == [(ns(1.5), "degraded"), (ns(3.1), "minimal_risk")]


def test_straight_to_minimal_risk_on_a_jump():
    m = cooperative_machine()
    assert m.update(ns(5.0), 4.5) == "minimal_risk"
    m = cooperative_machine()
    assert m.update(ns(5.0), None) == "minimal_risk"  # data lost altogether
    assert m.transitions[-1] == (ns(5.0), "minimal_risk", "no data")


def test_single_fresh_sample_does_not_bring_it_back():
    m = cooperative_machine()
    run(m, [(2.0, 1.5)])
    assert m.mode == "degraded"
    # a lossy link: one fresh sample between stale ones, repeatedly
    modes = run(m, [(2.1, 0.2), (2.2, 1.3), (2.3, 0.2), (2.9, 1.3), (3.0, 0.1), (3.4, 0.3), (3.45, 1.2)])
    assert set(modes) == {"degraded"}
    # then fresh for long enough
    modes = run(m, [(4.0, 0.1), (4.2, 0.2), (4.49, 0.1), (4.5, 0.1)])
    assert modes == ["degraded", "degraded", "degraded", "cooperative"]


def test_recovers_from_minimal_risk_with_hysteresis():
    m = cooperative_machine()
    run(m, [(5.0, 4.0)])
    assert m.mode == "minimal_risk"
    assert run(m, [(6.0, 0.1), (6.3, 0.1), (6.4, 3.5), (6.6, 0.1), (7.0, 0.1), (7.1, 0.1)]) == [
        "minimal_risk", "minimal_risk", "minimal_risk", "minimal_risk", "minimal_risk", "cooperative"]


def test_degraded_after_data_then_minimal_risk_when_lost():
    """Once there was data, losing it in degraded mode demotes to minimal_risk."""
    m = ModeMachine(CFG)
    assert run(m, [(0.0, 2.0), (1.0, 3.5)]) == ["degraded", "minimal_risk"]
    m = ModeMachine(CFG)
    assert run(m, [(0.0, 0.1), (0.5, 0.1), (2.0, 1.5), (3.0, None)]) == [
        "degraded", "cooperative", "degraded", "minimal_risk"]


def test_transitions_are_recorded_with_times():
    m = ModeMachine(CFG)
    seq = [(0.0, 0.1), (0.5, 0.2), (1.0, 0.3), (2.0, 1.2), (4.0, 3.2), (4.5, 0.1), (5.0, 0.1), (6.0, None)]
    run(m, seq)
    assert m.transitions == [
        (ns(0.5), "cooperative", "data age 0.20s"),
        (ns(2.0), "degraded", "data age 1.20s"),
        (ns(4.0), "minimal_risk", "data age 3.20s"),
        (ns(5.0), "cooperative", "data age 0.10s"),
        (ns(6.0), "minimal_risk", "no data"),
    ]
    # each transition's mode is the one reported from then on
    assert m.mode == m.transitions[-1][1]
    times = [t for t, _, _ in m.transitions]
    assert times == sorted(times)


def test_no_transition_logged_without_a_change():
    m = cooperative_machine()
    n = len(m.transitions)
    run(m, [(t / 10, 0.2) for t in range(10, 50)])
    assert len(m.transitions) == n


@pytest.mark.parametrize("kw", [dict(degrade_after_s=0.0), dict(degrade_after_s=3.0, minimal_risk_after_s=3.0),
                                dict(degrade_after_s=4.0), dict(recover_after_s=-0.1)])
def test_config_validation(kw):
    with pytest.raises(ConfigError):
        ModeConfig(**kw)
