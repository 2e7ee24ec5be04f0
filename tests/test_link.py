"""Receiver-side link impairment (common/link.py): spec parsing, delay and loss
statistics, determinism, FIFO and the choice of link by sender role."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.errors import ConfigError
from common.link import (
    Link,
    LinkSpec,
    LinkTable,
    parse_duration_ns,
    parse_latency,
    parse_link_spec,
    sender_role,
    vehicle_cloud_links,
)

MS = 1_000_000
N = 20_000


# --------------------------------------------------------------------------- parsing
@pytest.mark.parametrize("text,ns", [("100ms", 100 * MS), ("0.5s", 500 * MS), ("250", 250 * MS), ("20us", 20_000),
                                     ("7ns", 7), (" 3 ms ", 3 * MS), ("1.25s", 1_250 * MS)])
def test_parse_duration(text, ns):
    assert parse_duration_ns(text) == ns


def test_parse_latency_fixed():
    assert parse_latency("100ms") == LinkSpec("fixed", 100 * MS, 100 * MS, 0.0, True)
    assert parse_latency("0.2s") == LinkSpec("fixed", 200 * MS, 200 * MS)
    assert parse_latency("0") == LinkSpec("fixed", 0, 0)


def test_parse_latency_uniform():
    assert parse_latency("50-500ms") == LinkSpec("uniform", 50 * MS, 500 * MS, 0.0, True)
    assert parse_latency("0.05-0.5s") == LinkSpec("uniform", 50 * MS, 500 * MS)
    assert parse_latency("50ms-1s") == LinkSpec("uniform", 50 * MS, 1000 * MS)


@pytest.mark.parametrize("text", ["abc", "500-50ms", "", "10 parsecs", "-5ms", "5-", "1e3ms", "5ms-"])
def test_parse_latency_errors(text):
    with pytest.raises(ConfigError, match="--latency"):
        parse_latency(text)


@pytest.mark.parametrize("text", ["abc", "500-50ms", "10 parsecs", "1e3ms"])
def test_parse_latency_errors_quote_the_value(text):
    with pytest.raises(ConfigError) as ei:
        parse_latency(text)
    assert repr(text) in str(ei.value)


@pytest.mark.parametrize("text", ["-5ms", "5-"])
def test_parse_latency_range_errors_quote_the_value(text):
    with pytest.raises(ConfigError) as ei:
        parse_latency(text)
    assert repr(text) in str(ei.value)


def test_parse_latency_backwards_says_so():
    with pytest.raises(ConfigError, match="backwards"):
        parse_latency("500-50ms")


def test_parse_link_spec():
    s = parse_link_spec("delay=uniform(50ms,500ms) loss=0.05 fifo=false")
    assert s == LinkSpec("uniform", 50 * MS, 500 * MS, 0.05, False)
    assert parse_link_spec("delay=fixed(100ms)") == LinkSpec("fixed", 100 * MS, 100 * MS)
    assert parse_link_spec("delay=100ms loss=0") == LinkSpec("fixed", 100 * MS, 100 * MS)
    assert parse_link_spec("delay=50-500ms fifo=true") == LinkSpec("uniform", 50 * MS, 500 * MS, 0.0, True)
    assert parse_link_spec("") == LinkSpec()


def test_describe_parses_back():
    for s in (LinkSpec("uniform", 50 * MS, 500 * MS, 0.05, False), LinkSpec("fixed", 100 * MS, 100 * MS, 0.3)):
        assert parse_link_spec(s.describe()) == s


@pytest.mark.parametrize("text,token", [
    ("delay=uniform(50ms) loss=0.1", "delay=uniform(50ms)"),
    ("delay=fixed(1ms,2ms)", "delay=fixed(1ms,2ms)"),
    ("delay=uniform(5x,10ms)", "delay=uniform(5x,10ms)"),
    ("loss=0.1 loss=abc", "loss=abc"),
    ("fifo=maybe", "fifo=maybe"),
    ("delay=1ms jitter=3ms", "jitter=3ms"),
    ("delay=1ms junk", "junk"),
])
def test_parse_link_spec_errors_name_the_token(text, token):
    with pytest.raises(ConfigError) as ei:
        parse_link_spec(text)
    assert repr(token) in str(ei.value)


@pytest.mark.parametrize("text", ["delay=abc", "delay=500-50ms"])
def test_parse_link_spec_delay_errors_name_the_token(text):
    with pytest.raises(ConfigError) as ei:
        parse_link_spec(text)
    assert repr(text) in str(ei.value)


@pytest.mark.parametrize("text", ["delay=uniform(500ms,50ms)", "loss=1.5"])
def test_parse_link_spec_range_errors_name_the_token(text):
    with pytest.raises(ConfigError) as ei:
        parse_link_spec(text)
    assert text in str(ei.value)


@pytest.mark.parametrize("text", ["delay=abc", "delay=500-50ms", "delay=uniform(500ms,50ms)", "loss=1.5", "loss=-0.1",
                                  "loss=nan"])
def test_parse_link_spec_value_errors_are_config_errors(text):
    with pytest.raises(ConfigError):
        parse_link_spec(text)


@pytest.mark.parametrize("kw", [dict(delay="gauss"), dict(lo_ns=-1), dict(lo_ns=10, hi_ns=5), dict(loss=1.01)])
def test_linkspec_validation(kw):
    with pytest.raises(ConfigError):
        LinkSpec(**kw)


# --------------------------------------------------------------------------- behaviour
def recv_times(n=N, step_ns=1_000 * MS):
    return [i * step_ns for i in range(n)]


def test_fixed_link_delays_exactly():
    link = Link("veh->cloud", LinkSpec("fixed", 100 * MS, 100 * MS))
    for t in (0, 1, 5 * MS, 10**15, 10**15 + 7):
        assert link.admit(t) == t + 100 * MS
    assert link.offered == link.delivered == 5 and link.dropped == 0


def test_uniform_delays_bounds_and_mean():
    a, b = 50 * MS, 500 * MS
    link = Link("veh->cloud", LinkSpec("uniform", a, b, fifo=False), seed=3)
    d = np.array([link.admit(t) - t for t in recv_times()], dtype=np.float64)
    assert d.min() >= a and d.max() <= b
    se = (b - a) / math.sqrt(12) / math.sqrt(N)  # standard error of the mean of U(a, b)
    assert abs(d.mean() - (a + b) / 2) < 4 * se
    # and it really spreads over the interval (quartiles of U(a, b))
    q1, q3 = np.percentile(d, [25, 75])
    assert abs(q1 - (a + 0.25 * (b - a))) < 0.02 * (b - a)
    assert abs(q3 - (a + 0.75 * (b - a))) < 0.02 * (b - a)


def test_loss_rate():
    p = 0.3
    link = Link("veh->cloud", LinkSpec(loss=p), seed=11)
    out = [link.admit(t) for t in recv_times()]
    dropped = sum(x is None for x in out)
    se = math.sqrt(p * (1 - p) / N)
    assert abs(dropped / N - p) < 4 * se
    assert link.dropped == dropped and link.delivered == N - dropped and link.offered == N
    assert all(x == t for x, t in zip(out, recv_times()) if x is not None)  # no delay configured


def test_loss_one_and_zero():
    assert all(Link("x", LinkSpec(loss=1.0)).admit(t) is None for t in range(100))
    assert all(Link("x", LinkSpec(loss=0.0)).admit(t) == t for t in range(100))


def _seq(seed, name="veh->cloud"):
    link = Link(name, LinkSpec("uniform", 10 * MS, 300 * MS, loss=0.2, fifo=False), seed=seed)
    return [link.admit(t) for t in recv_times(500)]


def test_same_seed_same_sequence():
    assert _seq(1) == _seq(1)
    assert _seq(1) != _seq(2)
    assert _seq(1, "veh->cloud") != _seq(1, "cloud->veh")  # links of one run are independent


def test_fifo_never_reorders():
    link = Link("cloud->veh", LinkSpec("uniform", 0, 500 * MS, fifo=True), seed=4)
    recv = recv_times(5000, step_ns=10 * MS)  # much closer than the delay spread
    out = [link.admit(t) for t in recv]
    assert all(o >= t for o, t in zip(out, recv))
    assert all(b >= a for a, b in zip(out, out[1:]))


def test_without_fifo_reorders():
    link = Link("cloud->veh", LinkSpec("uniform", 0, 500 * MS, fifo=False), seed=4)
    out = [link.admit(t) for t in recv_times(5000, step_ns=10 * MS)]
    assert any(b < a for a, b in zip(out, out[1:]))


def test_stats():
    link = Link("veh->cloud", LinkSpec("fixed", 100 * MS, 100 * MS, loss=0.5), seed=0)
    for t in recv_times(1000):
        link.admit(t)
    s = link.stats()
    assert s["offered"] == 1000 and s["delivered"] + s["dropped"] == 1000
    assert s["delay_p50_ms"] == pytest.approx(100.0) and s["delay_max_ms"] == pytest.approx(100.0)


# --------------------------------------------------------------------------- roles
@pytest.mark.parametrize("key,role", [
    ("vrc/x1/veh/icv-1/state", "veh"),
    ("vrc/x1/veh/icv-1/intent", "veh"),
    ("vrc/x1/veh/icv-1/path", "cloud"),
    ("vrc/x1/cloud/risk", "cloud"),
    ("vrc/x1/map", "cloud"),
    ("vrc/x1/rsu/rsu-1/objects", "rsu"),
    ("vrc/x1/health/rsu/rsu-1", "rsu"),
    ("vrc/x1", "other"),
])
def test_sender_role(key, role):
    assert sender_role(key) == role


def test_link_table_picks_link_by_sender_role():
    specs = {
        "veh->cloud": LinkSpec("fixed", 100 * MS, 100 * MS),
        "rsu->cloud": LinkSpec("fixed", 20 * MS, 20 * MS),
        "cloud->veh": LinkSpec("fixed", 70 * MS, 70 * MS),
    }
    cloud = LinkTable("cloud", specs)
    assert cloud.admit("vrc/x1/veh/icv-1/state", 0) == 100 * MS
    assert cloud.admit("vrc/x1/veh/icv-1/intent", 0) == 100 * MS
    assert cloud.admit("vrc/x1/rsu/rsu-1/objects", 0) == 20 * MS
    assert cloud.admit("vrc/x1/veh/icv-1/path", 5) == 5  # cloud->cloud: not listed, ideal
    veh = LinkTable("veh", specs)
    assert veh.admit("vrc/x1/veh/icv-1/path", 0) == 70 * MS
    assert veh.admit("vrc/x1/cloud/risk", 0) == 70 * MS
    assert veh.admit("vrc/x1/veh/icv-2/state", 3) == 3  # veh->veh: ideal
    assert veh.admit("vrc/x1/rsu/rsu-1/objects", 3) == 3
    assert set(cloud.stats()) == {"veh->cloud", "rsu->cloud"}


def test_link_table_skips_ideal_links():
    t = LinkTable("cloud", {"veh->cloud": LinkSpec()})
    assert t.links == {}


def test_vehicle_cloud_links():
    lat = LinkSpec("uniform", 50 * MS, 500 * MS)
    specs = vehicle_cloud_links(lat, 0.1)
    assert specs["veh->cloud"] == specs["cloud->veh"] == LinkSpec("uniform", 50 * MS, 500 * MS, 0.1, True)
    assert vehicle_cloud_links(None) == {}
    assert vehicle_cloud_links(None, 0.2)["cloud->veh"] == LinkSpec(loss=0.2)


# --------------------------------------------------------------------------- the ideal link's short way
def _general(link: Link) -> Link:
    link._plain = None  # the general way, draws and all
    return link


@pytest.mark.parametrize("spec", [LinkSpec(), LinkSpec(fifo=False)])
def test_an_ideal_link_gives_what_the_general_way_gives_times_counts_and_stats(spec):
    rng = np.random.default_rng(3)
    recv = (rng.integers(0, 50, 3_000).cumsum() - rng.integers(0, 80, 3_000)).tolist()  # now and then backwards
    fast, slow = Link("rsu->cloud", spec, 5), _general(Link("rsu->cloud", spec, 5))
    assert fast._plain is spec
    assert [fast.deliveries(t) for t in recv] == [slow.deliveries(t) for t in recv]
    assert fast.stats() == slow.stats() and fast._last_ns == slow._last_ns
    assert fast._rng.getstate() == slow._rng.getstate()  # the fixed model draws nothing either way
    assert fast.offered == fast.delivered == 3_000


def test_only_a_spec_that_changes_nothing_and_draws_nothing_takes_the_short_way():
    assert Link("a->b", LinkSpec())._plain is not None
    for spec in (LinkSpec("fixed", MS, MS), LinkSpec(loss=0.1), LinkSpec(dup=0.1), LinkSpec(outages=((1.0, 2.0),)),
                 LinkSpec("uniform", 0, 0)):  # uniform(0, 0): ideal, but the general way draws its random numbers
        assert Link("a->b", spec)._plain is None
    link = Link("a->b", LinkSpec())
    link.spec = LinkSpec("fixed", MS, MS)  # a spec set later is judged anew
    assert link.deliveries(5) == [5 + MS]


def test_a_table_remembers_each_keys_link_and_one_without_links_hands_over_at_once():
    specs = {"rsu->cloud": LinkSpec("fixed", 2 * MS, 2 * MS), "veh->cloud": LinkSpec()}
    table = LinkTable("cloud", specs, keep_ideal=True)
    keys = ["vrc/s/rsu/r1/objects", "vrc/s/veh/v1/state", "vrc/s/cloud/risk", "not/ours"]
    for _ in range(2):  # the second time from what the table remembers
        assert [table.deliveries(k, 10) for k in keys] == [[10 + 2 * MS], [10], [10], [10]]
    assert table.links["rsu"].offered == 2 and table.links["veh"].offered == 2
    empty = LinkTable("cloud", specs)  # without keep_ideal the ideal one goes; the rsu one stays
    assert set(empty.links) == {"rsu"}
    assert LinkTable("cloud").deliveries("vrc/s/rsu/r1/objects", 7) == [7]
