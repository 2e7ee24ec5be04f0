"""Each impairment model's statistics against theory, over many samples (tolerances
are 4-5 standard errors of the estimate, so a wrong model fails and a right one
practically never does)."""

from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

from common.errors import ConfigError
from common.link import Link, LinkSpec, parse_link_spec, parse_outage_arg, resolve_links

MS = 1_000_000
N = 50_000


def delays(spec: LinkSpec, n: int = N, seed: int = 1) -> np.ndarray:
    link = Link("x->y", spec, seed)
    step = 10 * MS  # far apart: FIFO never binds for these models
    return np.array([link.admit(i * 10_000 * step) - i * 10_000 * step for i in range(n)], dtype=float) / MS


def test_normal_truncated_at_zero_matches_its_mean_and_never_goes_negative():
    mu, sd = 50.0, 40.0
    d = delays(LinkSpec("normal", int(mu * MS), int(sd * MS)))
    a = -mu / sd
    phi, Phi = math.exp(-a * a / 2) / math.sqrt(2 * math.pi), statistics.NormalDist().cdf(a)
    mean = mu + sd * phi / (1 - Phi)  # mean of a normal truncated below at 0
    assert d.min() >= 0.0
    assert abs(d.mean() - mean) < 5 * d.std() / math.sqrt(N)
    assert abs(d.mean() - mu) > 1.0  # the truncation visibly raises the mean (a clamp would too, less)


def test_gamma_is_mosaic_gamma_random_delay():
    lo, mean = 40.0, 80.0  # MOSAIC's own test case: min 40, expected 80
    d = delays(LinkSpec("gamma", int(lo * MS), int(mean * MS)))
    theta = (mean - lo) / 2  # shape 2
    assert d.min() >= lo
    assert abs(d.mean() - mean) < 5 * math.sqrt(2) * theta / math.sqrt(N)
    assert abs(d.var() - 2 * theta**2) < 0.05 * 2 * theta**2
    # the median of Gamma(2, theta) is about 1.678 theta
    assert abs(np.median(d) - (lo + 1.678347 * theta)) < 0.5


@pytest.mark.parametrize("rho", [0.0, 0.5, 0.9])
def test_correlated_uniform_delay_has_lag_one_autocorrelation_rho(rho):
    a, b = 50.0, 500.0
    d = delays(LinkSpec("uniform", int(a * MS), int(b * MS), corr=rho))
    x = d - d.mean()
    r1 = float((x[1:] * x[:-1]).sum() / (x * x).sum())
    assert abs(r1 - rho) < 0.02
    assert abs(d.mean() - (a + b) / 2) < 5.0  # [ms]; correlation widens the mean's error, so a loose bound
    # netem's scheme narrows the spread: var = (b-a)^2/12 * (1-rho)/(1+rho)
    assert d.var() == pytest.approx((b - a) ** 2 / 12 * (1 - rho) / (1 + rho), rel=0.05)


def losses(spec: LinkSpec, n: int = N, seed: int = 2) -> np.ndarray:
    link = Link("x->y", spec, seed)
    return np.array([link.admit(i * MS) is None for i in range(n)])


def bursts(lost: np.ndarray) -> list[int]:
    out, run = [], 0
    for x in lost:
        if x:
            run += 1
        elif run:
            out.append(run)
            run = 0
    return out


def test_gilbert_elliott_loss_rate_and_burst_lengths():
    p, r = 0.05, 0.5
    lost = losses(LinkSpec(ge=(p, r, 1.0, 0.0)), n=200_000)
    pi_bad = p / (p + r)
    assert abs(lost.mean() - pi_bad) < 0.005
    b = np.array(bursts(lost))
    assert abs(b.mean() - 1 / r) < 0.05  # bursts are geometric with mean 1/r
    for k in (1, 2, 3):
        assert abs((b == k).mean() - (1 - r) ** (k - 1) * r) < 0.02


def test_gilbert_elliott_with_loss_in_both_states():
    p, r, h, g = 0.1, 0.3, 0.8, 0.02
    lost = losses(LinkSpec(ge=(p, r, h, g)), n=200_000)
    pi_bad = p / (p + r)
    assert abs(lost.mean() - (pi_bad * h + (1 - pi_bad) * g)) < 0.006


def test_independent_loss_has_no_bursts_beyond_chance():
    lost = losses(LinkSpec(loss=0.3), n=100_000)
    b = np.array(bursts(lost))
    assert abs(lost.mean() - 0.3) < 4 * math.sqrt(0.3 * 0.7 / 100_000)
    assert abs(b.mean() - 1 / 0.7) < 0.03  # geometric with mean 1/(1-q)


def test_outage_windows_drop_exactly_what_falls_inside():
    t0 = 1_000 * MS
    link = Link("cloud->veh", LinkSpec(outages=((8.0, 11.0), (15.0, 15.5))), t0_ns=t0)
    times = [t0 + i * 10 * MS for i in range(2000)]  # 0 .. 20 s every 10 ms
    got = [link.admit(t) for t in times]
    inside = [8.0 <= (t - t0) / 1e9 < 11.0 or 15.0 <= (t - t0) / 1e9 < 15.5 for t in times]
    assert [g is None for g in got] == inside
    assert link.dropped_outage == sum(inside) == 350 and link.dropped_loss == 0


def test_duplication_rate_and_both_copies_delivered():
    link = Link("x->y", LinkSpec("fixed", 5 * MS, 5 * MS, dup=0.1), seed=3)
    copies = [len(link.deliveries(i * MS)) for i in range(N)]
    assert set(copies) == {1, 2}
    assert abs(np.mean(np.array(copies) == 2) - 0.1) < 4 * math.sqrt(0.09 / N)
    assert link.duplicated == sum(c - 1 for c in copies) and link.delivered == sum(copies)


def test_reordering_only_when_not_fifo():
    for fifo, expect_reordered in ((True, False), (False, True)):
        link = Link("x->y", LinkSpec("uniform", 0, 200 * MS, fifo=fifo), seed=4)
        out = [link.admit(i * 10 * MS) for i in range(2000)]
        reordered = any(b < a for a, b in zip(out, out[1:], strict=False))
        assert reordered == expect_reordered


def test_seeded_and_reproducible():
    spec = parse_link_spec("delay=gamma(10ms,60ms) corr=0.3 loss=ge(0.05,0.4) dup=0.05")
    a = [Link("veh->cloud", spec, 7).deliveries(i * MS) for i in range(3000)]
    b = [Link("veh->cloud", spec, 7).deliveries(i * MS) for i in range(3000)]
    c = [Link("veh->cloud", spec, 8).deliveries(i * MS) for i in range(3000)]
    assert a == b and a != c


def test_full_syntax_round_trips_through_describe():
    text = "delay=normal(100ms,30ms) corr=0.25 loss=ge(0.05,0.5,0.9,0.01) outage=8s-11s,15s-16s dup=0.01 fifo=false"
    spec = parse_link_spec(text)
    assert spec == LinkSpec("normal", 100 * MS, 30 * MS, 0.0, False, 0.25, (0.05, 0.5, 0.9, 0.01),
                            ((8.0, 11.0), (15.0, 16.0)), 0.01)
    assert parse_link_spec(spec.describe()) == spec


@pytest.mark.parametrize("text, token", [
    ("delay=gamma(5ms)", "delay=gamma(5ms)"),
    ("delay=pareto(5ms,6ms)", "delay=pareto(5ms,6ms)"),
    ("delay=gamma(80ms,40ms)", "delay=gamma(80ms,40ms)"),
    ("delay=100ms loss=ge(1.5,0.5)", "loss=ge(1.5,0.5)"),
    ("loss=ge(0.1)", "loss=ge(0.1)"),
    ("loss=lots", "loss=lots"),
    ("corr=1", "corr=1"),
    ("outage=11s-8s", "outage=11s-8s"),
    ("dup=2", "dup=2"),
    ("jitter=5ms", "jitter=5ms"),
])
def test_bad_spec_points_at_the_wrong_token(text, token):
    with pytest.raises(ConfigError) as ei:
        parse_link_spec(text)
    assert repr(token) in str(ei.value)


def test_precedence_scenario_then_latency_then_link_then_outage():
    base = {"veh->cloud": parse_link_spec("delay=5ms"), "rsu->cloud": parse_link_spec("delay=10ms")}
    out = resolve_links(base, "100ms", 0.1, ["rsu->cloud: delay=20ms"], ["cloud->veh: 8s-11s"])
    assert out["veh->cloud"] == LinkSpec("fixed", 100 * MS, 100 * MS, 0.1)
    assert out["rsu->cloud"] == LinkSpec("fixed", 20 * MS, 20 * MS)
    assert out["cloud->veh"].outages == ((8.0, 11.0),) and out["cloud->veh"].lo_ns == 100 * MS
    with pytest.raises(ConfigError, match="--outage"):
        parse_outage_arg("cloud->veh 8s-11s")
