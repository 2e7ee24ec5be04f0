"""The compiled kernels (cloud_agent.kernels) against the numpy code they stand in for:
the same RiskMaps and paths to the bit, on the frames ``vrc bench planners`` times and on
random lattices and scenes; and when a cloud agent brings them in."""

from __future__ import annotations

import numpy as np
import pytest

import cloud_agent.core as core_mod
from cloud_agent import kernels
from cloud_agent.core import CloudCore
from cloud_agent.planner import ConflictZone, PlannerConfig, plan
from cloud_agent.risk import (
    Hazard,
    HazardColumns,
    RiskConfig,
    anchor_index,
    compute_risk,
    eta_to_uint8,
    risk_bytes,
    static_layer,
    to_uint8,
)
from common.scenario import load_scenario

pytest.importorskip("numba")


@pytest.fixture(scope="module")
def jit():
    k = kernels.load()
    if k is None:
        pytest.skip(f"the kernels are not loaded here: {kernels.status}")
    return k


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("occluded-pedestrian")


def _plan_key(r) -> tuple:
    return (r.points.tobytes(), r.speed_limit.tobytes(), r.reaches_destination, r.nodes, r.cost,
            None if r.stop_xy is None else r.stop_xy.tobytes())


def _capture(monkeypatch) -> list[tuple]:
    """What CloudCore.tick computes from here on: every float64 RiskMap (risk, ETA) and path."""
    got = []
    risk_of, plans_of = core_mod.compute_risk, core_mod.plan_many

    def risk(*a, **k):
        r, e = risk_of(*a, **k)
        got.append(("risk", r.tobytes(), e.tobytes()))
        return r, e

    def plans(*a, **k):
        res = plans_of(*a, **k)
        got.extend(("plan", *_plan_key(p)) for p in res)
        return res

    monkeypatch.setattr(core_mod, "compute_risk", risk)
    monkeypatch.setattr(core_mod, "plan_many", plans)
    return got


def _cloud_run(scenario, frames, feed, monkeypatch, use) -> list[tuple]:
    """Every float64 RiskMap (risk, ETA) and path of CloudCore.tick over the frames, with ``use`` as the kernels."""
    got = _capture(monkeypatch)
    from vrc.sim import T0_NS
    core = CloudCore(scenario, t0_ns=T0_NS)
    fed = 0
    with kernels.using(use):
        for fr in frames:
            for now, key, msg in feed[fed:fr["feed_upto"]]:
                core.on_message(key, msg, now)
            fed = fr["feed_upto"]
            core.tick(fr["now_ns"])
    monkeypatch.undo()
    return got


def test_bench_frames_give_the_same_riskmaps_and_paths_to_the_bit(jit, scenario, monkeypatch):
    from vrc.bench.planners import record_frames
    frames, feed = record_frames(scenario, 131, "100ms", None)
    frames = frames[:130]
    plain = _cloud_run(scenario, frames, feed, monkeypatch, None)
    compiled = _cloud_run(scenario, frames, feed, monkeypatch, jit)
    assert len(plain) == len(compiled) >= 2 * len(frames)
    assert sum(1 for g in plain if g[0] == "plan" and not g[3]) > 0  # some paths stop: the stop's speed limits too
    for k, (a, b) in enumerate(zip(plain, compiled)):
        assert a == b, f"{a[0]} {k} differs"


@pytest.mark.parametrize("size", [(8, 200), (2, 30)], ids=["8x200", "2x30"])
def test_load_frames_give_the_same_riskmaps_and_paths_to_the_bit(jit, scenario, monkeypatch, size):
    """The load bench's traffic (50 ICVs, many of them a stop just ahead: a line, not a spline)."""
    import dataclasses

    from common import keys
    from common.messages import decode
    from vrc.bench.load import Load

    load = Load(scenario, *size, 50, seed=size[0])
    runs = []
    for use in (None, jit):
        got = _capture(monkeypatch)
        core = CloudCore(scenario)
        with kernels.using(use):
            for k in range(3):
                now = 1_000_000_000_000 + k * 100_000_000
                for rid in load.rsu_ids:
                    core.on_message(keys.rsu_objects(load.site, rid), decode(load.rsu_payload(rid, k, now)), now)
                for i, (spec, *_rest) in enumerate(load.icvs):
                    st = dataclasses.replace(load.state(i, k, now), speed_mps=float(i % 5) * 2.0)
                    core.on_message(keys.veh_state(load.site, spec.id), st, now)
                    core.on_message(keys.veh_intent(load.site, spec.id), load.intent(i, k, now), now)
                core.tick(now + 20_000_000)
        monkeypatch.undo()
        runs.append(got)
    plain, compiled = runs
    assert len(plain) == len(compiled) == 3 * 51
    for k, (a, b) in enumerate(zip(plain, compiled)):
        assert a == b, f"{a[0]} {k} differs"


def _random_risk(rng, n: int, blocks: int) -> np.ndarray:
    risk = rng.random(n) * rng.choice([0.0, 0.2, 0.45], size=n)
    risk[rng.integers(0, n, size=blocks)] = 0.9  # some nodes blocked: stops, lane changes
    return risk


@pytest.mark.parametrize("cfg", [PlannerConfig(), PlannerConfig(strategy="global"), PlannerConfig.paper(),
                                 PlannerConfig(smooth_sigma_nodes=2.5, step_m=0.3),
                                 PlannerConfig(smooth_sigma_nodes=0.4, step_m=1.3, risk_slowdown=0.9)],
                         ids=["default", "global", "paper", "wide", "narrow"])
def test_random_plans_are_the_same_to_the_bit(jit, scenario, cfg):
    rng = np.random.default_rng(7)
    site = scenario.site
    routes = list(site.routes.values())
    compiled_used = 0
    for k in range(60):
        route = routes[k % len(routes)]
        risk = _random_risk(rng, site.n_anchors, int(rng.integers(0, 12)))
        r, c = int(rng.integers(0, route.rows // 2)), int(rng.integers(0, route.cols))
        start = route.xy[r, c] + rng.normal(0.0, 0.8, 2)
        zone = ConflictZone.of(site, route) if k % 2 else None
        kw = {"zone": zone, "speed_mps": float(rng.uniform(0, 9)), "cruise_speed_mps": float(rng.uniform(3, 12))}
        with kernels.using(None):
            want = plan(route, risk, start, cfg, **kw)
        with kernels.using(jit):
            got = plan(route, risk, start, cfg, **kw)
        assert _plan_key(got) == _plan_key(want), f"plan {k} on {route.route_id} differs"
        compiled_used += len(want.points) > 1
    assert compiled_used > 30


def _hazards(rng, m: int, columns: bool):
    cls = rng.choice(["pedestrian", "car", "truck", "cyclist", "bus", "unknown"], size=m).tolist()
    cols = dict(x_m=rng.uniform(-40, 40, m), y_m=rng.uniform(-40, 40, m), yaw_rad=rng.uniform(-np.pi, np.pi, m),
                speed_mps=np.where(rng.random(m) < 0.3, 0.0, rng.uniform(0.0, 25.0, m)),
                length_m=rng.uniform(0.3, 12.0, m), width_m=rng.uniform(0.3, 3.0, m))
    if columns:
        return HazardColumns(**cols, cls=cls)
    return [Hazard(*(float(cols[f][i]) for f in cols), cls[i]) for i in range(m)]


@pytest.mark.parametrize("profile", ["paper", "monotone"])
def test_random_risk_is_the_same_to_the_bit(jit, scenario, profile):
    rng = np.random.default_rng(3)
    cfg = RiskConfig(profile=profile)
    grid = np.stack(np.meshgrid(np.arange(-45.0, 45.0, 1.7), np.arange(-45.0, 45.0, 1.9)), axis=-1).reshape(-1, 2)
    for anchors in (scenario.site.anchors, grid + rng.normal(0, 0.3, grid.shape)):
        index = anchor_index(anchors)
        assert index.table is not None
        static = static_layer(index, scenario.site.static, cfg)
        for k, m in enumerate((1, 3, 20, 90, 400)):  # few (each footprint's shape looked up) and many
            hazards = _hazards(rng, m, columns=k % 2 == 0)
            for st in (None, static):
                with kernels.using(None):
                    want = compute_risk(index, hazards, st, cfg)
                with kernels.using(jit):
                    got = compute_risk(index, hazards, st, cfg)
                assert want[0].tobytes() == got[0].tobytes() and want[1].tobytes() == got[1].tobytes(), (m, st is None)


@pytest.mark.parametrize("once", [True, False])
def test_near_pairs_are_the_same_set(jit, once):
    from cloud_agent.fusion import _near_pairs
    rng = np.random.default_rng(11)
    for n, m in ((5, 7), (60, 300), (400, 1600)):
        ax, ay = rng.uniform(-60, 60, n), rng.uniform(-60, 60, n)
        if once:
            ax[1:3], ay[1:3] = ax[0] + np.array([2.5, 1e-12]), ay[0]  # on the reach, a hair from the first
            bx, by, reach = ax, ay, 2.5
        else:
            bx, by, reach = rng.uniform(-60, 60, m), rng.uniform(-60, 60, m), rng.uniform(0.5, 6.0, n)
            ax[:3] = bx[:3] + np.array([0.0, 2.5, 1e-12])  # the same point, on the reach, a hair from it
            ay[:3] = by[:3]
            reach[1] = 2.5
        with kernels.using(None):
            want = _near_pairs(ax, ay, bx, by, reach, once=once)
        with kernels.using(jit):
            got = _near_pairs(ax, ay, bx, by, reach, once=once)
        assert sorted(zip(*(v.tolist() for v in want))) == sorted(zip(*(v.tolist() for v in got)))
        assert len(want[0]) > 0


def test_riskmap_bytes_are_the_same(jit):
    rng = np.random.default_rng(5)
    risk = np.concatenate([rng.random(500), np.arange(256) / 255.0, (np.arange(510) + 0.5) / 510.0,
                           [0.0, 1.0, -0.2, 1.7, 1.0 - 1e-17]])
    eta = np.concatenate([rng.uniform(-1.0, 30.0, 500), np.arange(256) / 10.0, (np.arange(510) + 0.5) / 20.0,
                          [np.inf, np.nan, 25.5, 25.49999, -0.0]])
    with kernels.using(jit):
        got = risk_bytes(risk, eta)
    assert got == (to_uint8(risk), eta_to_uint8(eta))


def test_nothing_is_compiled_on_the_way(jit):
    """Every kernel was compiled once, by kernels.load, for the types its callers pass (none
    compiled again in a tick: run after the tests above)."""
    for name in kernels.KERNELS:
        assert len(getattr(jit, name).signatures) == 1, name


def test_every_kernel_called_is_one_warm_compiles_and_the_cache_has_it(jit):
    for name in kernels.KERNELS:
        assert getattr(jit, name).signatures, name
    import os
    if not os.environ.get("NUMBA_CACHE_DIR"):  # else numba keeps them there
        assert kernels._cached()  # kernels.load wrote (or found) them beside the source


def test_the_switch_turns_them_off(monkeypatch):
    monkeypatch.setenv(kernels.ENV, "0")
    assert not kernels.available()
    monkeypatch.setenv(kernels.ENV, "1")
    assert kernels.available()


def test_a_cloud_agent_brings_them_in_after_its_ticks_took_long_enough(scenario, monkeypatch):
    calls = []
    monkeypatch.setattr(kernels, "warm_up", lambda: calls.append(1))
    core = CloudCore(scenario)
    core.tick(1_000_000_000)
    assert calls == []  # vrc sim's cores never do
    core.warm_kernels = True
    monkeypatch.setattr(core_mod, "WARM_AFTER_S", 1e9)
    core.tick(1_100_000_000)
    assert calls == [] and core._ticks_s > 0
    monkeypatch.setattr(core_mod, "WARM_AFTER_S", 0.0)
    monkeypatch.setattr(core_mod, "WARM_SHARE", 1e9)  # enough CPU, but a light share of the time: not yet
    core.tick(1_200_000_000)
    assert calls == []
    monkeypatch.setattr(core_mod, "WARM_SHARE", 0.0)
    core.tick(1_300_000_000)
    core.tick(1_400_000_000)
    assert calls == [1] and not core.warm_kernels


def test_a_light_cloud_on_a_slow_host_never_brings_them_in(scenario, monkeypatch):
    """A tick of 3 ms of CPU at 10 Hz (the demo's cloud on a slow host) reaches WARM_AFTER_S in
    time, but takes 3 % of the time: loading would cost more than it saves."""
    calls = []
    monkeypatch.setattr(kernels, "warm_up", lambda: calls.append(1))
    clock = {"cpu": 0.0, "wall": 100.0}
    monkeypatch.setattr(core_mod.time, "thread_time", lambda: clock["cpu"])
    monkeypatch.setattr(core_mod.time, "monotonic", lambda: clock["wall"])
    core = CloudCore(scenario)
    core.warm_kernels = True
    core._tick = lambda now_ns: (clock.__setitem__("cpu", clock["cpu"] + 0.003), [])[1]
    for k in range(200):  # 20 s at 10 Hz: 0.6 s of ticks
        core.tick(1_000_000_000 + k * 100_000_000)
        clock["wall"] += 0.1
    assert calls == [] and core._ticks_s > core_mod.WARM_AFTER_S
    core._tick = lambda now_ns: (clock.__setitem__("cpu", clock["cpu"] + 0.05), [])[1]  # now at load: 50 ms a tick
    for k in range(100):
        core.tick(21_000_000_000 + k * 100_000_000)
        clock["wall"] += 0.1
    assert calls == [1]


def test_warm_up_brings_them_in_aside_and_freezes(jit):
    """The agent's path in a process of its own, the cache taken as stale: compiled (here: read
    from the cache the fixture filled) in a process aside, loaded in a thread, what is held
    then frozen."""
    import subprocess
    import sys
    from pathlib import Path

    code = ("import gc; from cloud_agent import kernels; assert kernels.get() is None; "
            "kernels._cached = lambda: False; kernels.warm_up(); "
            "kernels._thread.join(); "
            "print(kernels.status['state'], kernels.get() is not None, gc.get_freeze_count() > 0, "
            "kernels.status['rss_kb'] > 1000)")  # what numba and the kernels hold, said for the summary
    res = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1], capture_output=True,
                         text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["ready", "True", "True", "True"]
