"""The world of a scripted scenario: its playback (world_agent/script.py) owns the truth.

No agent but the world and the referee reads the scenario's actors: the factories hand a
roadside unit, the cloud and a vehicle the scenario with its actors hidden (reading them
raises), and they sense the world's truth. The world publishes the exact scripted state at
every instant a unit or a vehicle samples, so a run is the same as one whose units and
vehicle play the script themselves (the way before the world owned the truth), compared
here frame by frame."""

from __future__ import annotations

import dataclasses
import math

import pytest

from common import keys
from common.messages import WorldTruth, decode
from common.scenario import TruthNotYours, load_scenario
from roadside_agent.core import RoadsideCore
from vehicle_agent.core import VehicleConfig, VehicleCore
from vrc import roster
from vrc.sim import T0_NS, run_virtual

SC = load_scenario("occluded-pedestrian")
DURATION_S = 8.0


@pytest.mark.parametrize("role,agent_id", [("rsu", "rsu-1"), ("cloud", "cloud"), ("veh", "icv-1")])
def test_a_unit_the_cloud_and_a_vehicle_cannot_read_the_actors(role, agent_id):
    core = roster.get(role).build(SC, agent_id, T0_NS, 7)
    with pytest.raises(TruthNotYours, match="world's truth"):
        list(core.scenario.actors)
    with pytest.raises(TruthNotYours):
        core.scenario.truth(1.0)
    assert "Hidden" in repr(core.scenario.actors)


def test_the_world_and_the_referee_read_them():
    world = roster.get("world").build(SC, "world", T0_NS, 7)
    referee = roster.get("referee").build(SC, "referee", T0_NS, 7)
    assert len(world.engine.actors()) == len(SC.actors) == len(referee.actors)


def test_a_corridor_vehicle_gets_no_site_actors_either():
    sc = load_scenario("corridor")
    core = roster.get("veh").build(sc, sc.icvs[0].id, T0_NS, 7)
    for leg in core.legs.values():
        with pytest.raises(TruthNotYours):
            len(leg.scenario.actors)


@pytest.fixture(scope="module")
def world_run():
    return run_virtual(SC, record=True, duration_s=DURATION_S)


def truths(res) -> list[WorldTruth]:
    return [decode(p) for _, k, p in res.published if k == keys.world_truth(SC.site_id)]


def test_the_truth_is_the_exact_scripted_state_at_every_sampling_instant(world_run):
    got = truths(world_run)
    stamps = {t.stamp_ns for t in got}
    units = {T0_NS + k * 100_000_000 for k in range(-10, int(DURATION_S * 10) + 1)}  # from 1 s before t0
    vcfg = VehicleConfig.from_dict(SC.vehicle)
    veh = {T0_NS + round(vcfg.tick_offset_s * 1e9) + k * int(1e9 / vcfg.rate_hz)
           for k in range(int(DURATION_S * vcfg.rate_hz))}
    assert units | veh <= stamps  # every unit's sample and every vehicle tick has its truth
    worst = 0.0
    for t in got:
        want = SC.truth(max(0.0, (t.stamp_ns - T0_NS) / 1e9))
        assert [a.id for a in t.actors] == [s.id for s in want]
        for a, s in zip(t.actors, want):
            worst = max(worst, math.hypot(a.x_m - s.x, a.y_m - s.y), abs(a.yaw_rad - s.yaw), abs(a.speed_mps - s.speed))
    assert worst == 0.0


class _PlaysUnit(RoadsideCore):
    """A unit that plays the script itself (as before the world owned the truth)."""

    def _world_truth(self, stamp_ns):
        return SC.truth(max(0.0, (stamp_ns - self.t0_ns) / 1e9))


class _PlaysVehicle(VehicleCore):
    def _truth(self, t):
        return SC.truth(t)


def test_a_run_is_the_same_as_one_whose_units_and_vehicle_play_the_script_themselves(world_run, monkeypatch):
    def unit(sc, agent_id, t0_ns, seed, **_options):
        return _PlaysUnit(SC, agent_id, t0_ns, seed)

    def vehicle(sc, agent_id, t0_ns, seed, vehicle=None, **_options):
        return _PlaysVehicle(SC, agent_id, t0_ns, VehicleConfig.from_dict({**SC.vehicle, **(vehicle or {})}), seed=seed)

    monkeypatch.setitem(roster.ROLES, "rsu", dataclasses.replace(roster.get("rsu"), make=unit))
    monkeypatch.setitem(roster.ROLES, "veh", dataclasses.replace(roster.get("veh"), make=vehicle))
    monkeypatch.setitem(roster.ROLES, "world", dataclasses.replace(roster.get("world"), ids=lambda sc: []))  # none
    alone = run_virtual(SC, record=True, duration_s=DURATION_S)

    def frames(res):  # every unit's ObjectLists, path and RiskMap, as sent
        return [(now, k, p) for now, k, p in res.published if k.endswith(("/objects", "/path", "/risk"))]

    a, b = frames(world_run), frames(alone)
    assert len(a) == len(b) > 200
    assert a[0][0] == T0_NS - 1_000_000_000  # the units' very first sample (1 s before t0) has its truth too
    assert [x[:2] for x, y in zip(a, b) if x != y] == []  # byte for byte
    assert world_run.vehicle("icv-1") == alone.vehicle("icv-1")  # its drive, its modes, the referee's verdict


def test_live_the_world_publishes_the_units_instants_50_ms_ahead_every_200_ms():
    from world_agent.main import make_core

    core = make_core(SC, "world", T0_NS, 7, live=True)
    assert core.tick_align_ns == T0_NS - 50_000_000 and core.tick_period_ns == 200_000_000
    assert core.subscriptions() == []
    grid = [T0_NS + k * 100_000_000 for k in range(10, 16)]
    first = core.tick(grid[0] - 50_000_000)  # on its grid
    assert [m.stamp_ns for _, m in first] == grid[:2]  # the units' next two samples, nothing else
    late = core.tick(grid[2] - 20_000_000)  # a tick 30 ms late: still ahead, nothing missed
    assert [m.stamp_ns for _, m in late] == grid[2:4]


def test_a_corridor_world_plays_every_sites_actors_in_that_sites_frame(tmp_path):
    from common.scenario import resolve

    text = resolve("corridor").read_text(encoding="utf-8").replace(
        'id = "x2"\n', 'id = "x2"\nactors = [{ id = "parked-1", class = "car", length_m = 4.5, width_m = 1.8, '
        'pose = [5.25, 25.0, 0.0] }]\n', 1)
    (tmp_path / "corridor.toml").write_text(text, encoding="utf-8")
    sc = load_scenario(str(tmp_path / "corridor.toml"))
    assert roster.get("world").ids(sc) == ["world"]
    res = run_virtual(sc, record=True, duration_s=2.0)
    by_site = {}
    for _, k, p in res.published:
        if k.endswith("/world/truth"):
            by_site.setdefault(keys.parse(k).site, []).append(decode(p))
    assert set(by_site) == {"x1", "x2", "x3"} and not any(t.actors for s in ("x1", "x3") for t in by_site[s])
    assert all([(a.id, a.x_m, a.y_m) for a in t.actors] == [("parked-1", 5.25, 25.0)] for t in by_site["x2"])
    seen = {u: res.runners[f"rsu/{u}"].core.detections for u in ("x1-rsu-1", "x2-rsu-1", "x2-rsu-2")}
    assert seen["x2-rsu-1"] + seen["x2-rsu-2"] > 0  # a unit of x2 sees it
