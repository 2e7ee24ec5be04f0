"""vrc/sim.py: the built-in scenario in virtual time (each 20 s run takes ~3 s, so
the runs are shared by module fixtures and kept few)."""

from __future__ import annotations

import pytest

from cloud_agent.core import CloudConfig
from common import keys
from common.link import parse_latency, resolve_links, vehicle_cloud_links
from common.messages import decode
from common.scenario import load_scenario
from vehicle_agent.core import VehicleConfig
from vrc.sim import T0_NS, run_virtual

S = 1_000_000_000
SC = load_scenario("occluded-pedestrian")
VCFG = VehicleConfig.from_dict(SC.vehicle)
TICK_S = 1.0 / VCFG.rate_hz
DEMO_LINKS = vehicle_cloud_links(parse_latency("100ms"))


@pytest.fixture(scope="module")
def demo():
    return run_virtual(SC, links=DEMO_LINKS)


@pytest.fixture(scope="module")
def killed():
    return run_virtual(SC, links=DEMO_LINKS, kill_cloud_at_s=6.0, record=True)


def test_same_seed_gives_identical_vehicle_summaries(demo):
    again = run_virtual(SC, links=DEMO_LINKS)
    assert again.vehicle("icv-1") == demo.vehicle("icv-1")
    assert {k: r.counts()["sent"] for k, r in again.runners.items()} == \
        {k: r.counts()["sent"] for k, r in demo.runners.items()}


def test_demo_runs_every_agent(demo):
    assert set(demo.runners) == {"world/world", "rsu/rsu-1", "rsu/rsu-2", "cloud/cloud", "veh/icv-1", "referee/referee"}
    cloud = demo.runners["cloud/cloud"].counts()
    # 10 Hz RiskMap from 1 s before t0 to 20 s, and a path each tick once the intention is in
    assert 205 <= cloud["sent"][keys.cloud_risk(SC.site_id)] <= 212
    assert cloud["rejected_total"] == 0
    links = demo.runners["veh/icv-1"].counts()["links"]["cloud->veh"]
    assert links["dropped"] == 0 and links["delay_p50_ms"] == links["delay_max_ms"] == 100.0


def test_demo_ends_without_collision_cooperative_from_t0_on(demo):
    v = demo.vehicle("icv-1")
    assert v["collided"] is False and v["collisions"] == {}
    tl = v["mode_timeline"]
    assert len(tl) == 1 and tl[0]["mode"] == "cooperative" and tl[0]["t_s"] <= 0.0
    assert v["final_mode"] == "cooperative"
    assert v["max_decel_mps2"] <= VCFG.max_brake_mps2 + 1e-9
    assert v["min_gap_pedestrians_m"]["ped-1"] > 0.5
    assert v["final_xy_m"][1] > 40.0  # it got through the intersection into the north arm
    assert v["rejected_stale"] == 0 and v["rejected_layout"] == 0


def test_after_the_cloud_is_killed_each_state_reaches_each_agent_once(killed):
    # the others are started again without the cloud, each subscribed once (they were twice)
    sent = killed.runners["veh/icv-1"].counts()["sent"][keys.veh_state(SC.site_id, "icv-1")]
    for unit in ("rsu/rsu-1", "rsu/rsu-2", "referee/referee"):
        counts = killed.runners[unit].counts()
        assert counts["received"][keys.veh_state(SC.site_id, "icv-1")] == sent and counts["rejected"] == {}


def test_cloud_killed_at_6s_vehicle_degrades_in_time_and_stops_in_minimal_risk(killed):
    cloud_keys = (keys.cloud_risk(SC.site_id), keys.veh_path(SC.site_id, "icv-1"))
    cloud_msgs = [decode(p) for _, k, p in killed.published if k in cloud_keys]
    assert cloud_msgs
    last_ns = max(m.stamp_ns for m in cloud_msgs)
    # the cloud ticks on the roadside units' grid plus its offset: its last tick before 6 s
    off_ns, period_ns = int(CloudConfig().cycle_offset_s * S), int(S / CloudConfig().rate_hz)
    assert last_ns == T0_NS + off_ns + ((6 * S - off_ns) // period_ns) * period_ns
    assert max(now for now, k, _ in killed.published if k in cloud_keys) == last_ns

    core = killed.runners["veh/icv-1"].core
    transitions = core.modes.transitions
    left = next(ns for ns, mode, _ in transitions if ns > T0_NS and mode != "cooperative")
    assert left > last_ns + VCFG.degrade_after_s * S  # not before the data got too old
    assert left <= last_ns + (VCFG.degrade_after_s + TICK_S) * S + 1_000  # at most one tick late
    modes = [m for ns, m, _ in transitions if ns > T0_NS]
    assert modes == ["degraded", "minimal_risk"]

    v = killed.vehicle("icv-1")
    assert v["final_mode"] == "minimal_risk"
    assert v["final_speed_mps"] == 0.0
    assert v["collided"] is False
    assert v["max_decel_mps2"] <= VCFG.max_brake_mps2 + 1e-9


def test_uniform_50_to_500ms_latency_no_collision():
    res = run_virtual(SC, links=vehicle_cloud_links(parse_latency("50-500ms")))
    v = res.vehicle("icv-1")
    assert v["collided"] is False
    assert v["max_decel_mps2"] <= VCFG.max_brake_mps2 + 1e-9
    st = res.runners["veh/icv-1"].counts()["links"]["cloud->veh"]
    assert 50.0 <= st["delay_p50_ms"] <= 500.0 and st["delay_max_ms"] <= 500.0


def test_the_referee_sees_every_state_unimpaired_and_its_verdict_is_in_the_vehicle_summary():
    links = resolve_links(SC.links, "100ms", 0.0, ["veh->referee: loss=0.5"], [])  # never applied to it
    res = run_virtual(SC, links=links, duration_s=3.0)
    key = keys.veh_state(SC.site_id, "icv-1")
    referee = res.runners["referee/referee"]
    assert referee.counts()["received"][key] >= res.runners["veh/icv-1"].counts()["sent"][key] - 1  # 1 in transit
    assert referee.core.summary()["states"]["icv-1"] == 60  # t 0.045 .. 2.995 s
    v = res.vehicle("icv-1")
    assert {k: v[k] for k in ("min_gap_m", "min_gap_pedestrians_m", "collided", "collisions")} == \
        referee.core.verdict("icv-1")
    assert set(v["min_gap_m"]) == {a.id for a in SC.actors} and "mode_timeline" in v
    assert "min_gap_m" not in res.runners["veh/icv-1"].core.summary()  # the vehicle does not judge itself
