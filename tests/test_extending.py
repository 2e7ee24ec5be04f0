"""The worked examples of docs/extending.md, run for real: each test does what its section
tells a newcomer to do (registered inside the test, so the tree itself is unchanged) and checks
that the rest of the system picks the addition up without another edit."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cloud_agent import baselines
from cloud_agent.baselines import BASELINES, astar, plan_with
from cloud_agent.planner import Lattice, Node, PlannerConfig
from common import keys, link
from common.errors import ConfigError
from common.link import DELAY_MODELS, DelayModel, LinkTable, parse_link_spec, resolve_links, sender_role
from common.sitemap import SiteParams, build_site
from tests.test_baselines import assert_valid, brute_force, random_lattice


# --------------------------------------------------------------------------- a new planner baseline
def rowdp(lat: Lattice, cfg: PlannerConfig, stats: baselines.SearchStats | None = None) -> list[Node]:
    """docs/extending.md's example baseline: a row-by-row dynamic programme. The lattice is a DAG
    ordered by rows, so the cheapest path to each node of row r + 1 extends the cheapest path to one
    of its predecessors in row r; it ends on the cheapest node of the furthest row reached."""
    r0, c0 = lat.start
    best: dict[int, tuple[float, list[Node]]] = {c0: (float(lat.score[r0, c0]), [(r0, c0)])}
    for r in range(r0, lat.last_row):
        nxt: dict[int, tuple[float, list[Node]]] = {}
        for c, (cost, path) in best.items():
            for cc in lat.succ[r][c]:
                cand = cost + float(lat.score[r + 1, cc])
                if cc not in nxt or cand < nxt[cc][0]:
                    nxt[cc] = (cand, [*path, (r + 1, cc)])
        if not nxt:
            break
        if stats is not None:
            stats.expanded += len(best)
        best = nxt
    return min(best.values(), key=lambda cp: cp[0])[1]


def test_a_new_planner_baseline(monkeypatch, tmp_path):
    monkeypatch.setitem(BASELINES, "rowdp", rowdp)  # step 2 of the section: one entry in BASELINES

    # it is what tests/test_baselines.py checks every entry against: the brute-force optimum
    rng = np.random.default_rng(11)
    for k in range(40):
        lat, cfg = random_lattice(rng, cut_corners=bool(k % 2), prune=bool(k % 3))
        row, cost = brute_force(lat)
        nodes = BASELINES["rowdp"](lat, cfg)
        assert_valid(lat, nodes)
        assert nodes[-1][0] == row
        assert lat.cost(nodes) == pytest.approx(cost, abs=1e-9)

    # through the planner API on the built-in site's left turn, beside A*
    site = build_site(SiteParams("x1", 31.23, 121.47))
    route = site.route("W", "left")
    risk = np.zeros(site.n_anchors)
    risk[route.nodes[6:9, :2].ravel()] = 0.3  # some risk ahead in the inner lanes
    start = route.xy[1, 1]
    ours, ref = plan_with(BASELINES["rowdp"], route, risk, start), plan_with(astar, route, risk, start)
    assert ours.reaches_destination and ref.reaches_destination
    assert ours.cost == pytest.approx(ref.cost, abs=1e-9)
    assert len(ours.points) > 10 and np.isfinite(ours.points).all()

    # and the planner bench runs it without another edit
    from vrc.bench import planners as bench_planners

    out = tmp_path / "planners.json"
    assert bench_planners.main(["--frames", "2", "--repeat", "1", "--no-pin", "--out", str(out)]) == 0
    result = json.loads(out.read_text())["planners"]["rowdp"]
    assert result["label"] == "rowdp" and 0.0 <= result["success_rate"] <= 1.0


# --------------------------------------------------------------------------- a new impairment model
def exponential_ns(u: float, lo: int, hi: int) -> int:
    """docs/extending.md's example delay model, ``exponential(MIN,MEAN)``: MIN plus an exponential
    delay of mean MEAN - MIN, by inverse transform of the uniform ``u``."""
    return int(lo - (hi - lo) * math.log1p(-u))


def test_a_new_impairment_model(monkeypatch):
    # step 1 of the section: one entry in common.link.DELAY_MODELS
    monkeypatch.setitem(DELAY_MODELS, "exponential", DelayModel(2, exponential_ns, order="mean below its minimum"))

    spec = parse_link_spec("delay=exponential(20ms,60ms) loss=0.1")
    assert (spec.delay, spec.lo_ns, spec.hi_ns, spec.loss) == ("exponential", 20_000_000, 60_000_000, 0.1)
    assert parse_link_spec(spec.describe()) == spec  # the report's spec reads back
    with pytest.raises(ConfigError, match="exponential takes 2 duration"):
        parse_link_spec("delay=exponential(20ms)")
    with pytest.raises(ConfigError, match="mean below its minimum"):
        parse_link_spec("delay=exponential(60ms,20ms)")
    assert "exponential" in str(pytest.raises(ConfigError, parse_link_spec, "delay=pareto(1ms,2ms)").value)

    # its statistics: mean MEAN, sd MEAN - MIN, nothing below MIN
    ln = link.Link("veh->cloud", spec, seed=3)
    d = np.array([ln.draw_delay_ns() for _ in range(50_000)]) / 1e6
    assert d.min() >= 20.0
    assert d.mean() == pytest.approx(60.0, abs=1.0)
    assert d.std() == pytest.approx(40.0, abs=1.5)

    # a run's links take it from --link, and a receiver's link table applies it by sender role
    key = keys.veh_state("x1", "icv-1")
    name = f"{sender_role(key)}->cloud"
    links = resolve_links(None, links=[f"{name}: delay=exponential(20ms,60ms) loss=0.1"])
    table = LinkTable("cloud", links, seed=3)
    t, n, out = 0, 20_000, []
    for _ in range(n):
        t += 100_000_000  # 10 Hz
        out.append(table.deliveries(key, t))
    st = table.stats()[name]
    assert st["offered"] == n and st["delivered"] + st["dropped_loss"] == n
    assert st["dropped_loss"] / n == pytest.approx(0.1, abs=0.01)
    delivered = [ds[0] for ds in out if ds]
    assert all(b >= a for a, b in zip(delivered, delivered[1:], strict=False))  # FIFO by default
    # the quantiles of MIN + Exp(MEAN - MIN): p50 20 + 40 ln 2 = 47.7 ms, p90 20 + 40 ln 10 = 112.1 ms (FIFO
    # holds back only a message that would overtake the one 100 ms before it: rare here, and only upwards)
    assert 47.7 - 1.5 < st["delay_p50_ms"] < 47.7 + 2.5
    assert 112.1 - 4.0 < st["delay_p90_ms"] < 112.1 + 6.0
