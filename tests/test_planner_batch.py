"""All ICVs planned in one pass (planner.plan_many) against one plan() per ICV.

The frames are those of ``vrc bench load``: 8 roadside units of 200 detections and 50
ICVs on every approach and maneuver of the built-in site, fused and turned into risk
as the cloud does; the ICVs here also move and some share a route and a start, so
that the shared per-route work is used by several vehicles at once."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cloud_agent import fusion
from cloud_agent.core import CloudCore
from cloud_agent.planner import PlannerConfig, movers_array, plan, plan_many
from cloud_agent.risk import compute_risk
from common import keys
from common.messages import decode
from common.scenario import load_scenario
from vrc.bench.load import Load

T0 = 1_000_000_000_000
PERIOD = 100_000_000


@pytest.fixture(scope="module")
def frames():
    """(vehicles, risk, eta, movers) of cloud frames of the load bench's traffic: its 8 x 200
    detections, and lighter ones (2 x 30, 1 x 5) on which some paths reach the destination."""
    sc = load_scenario("occluded-pedestrian")
    out = []
    for k, (n_rsus, n_objects) in enumerate([(8, 200), (2, 30), (1, 5)]):
        load = Load(sc, n_rsus, n_objects, 50, seed=k + 1)
        core = CloudCore(sc)
        now = T0 + k * PERIOD
        for rid in load.rsu_ids:
            core.on_message(keys.rsu_objects(load.site, rid), decode(load.rsu_payload(rid, k, now)), now)
        for i, (spec, *_rest) in enumerate(load.icvs):
            st = dataclasses.replace(load.state(i, k, now), speed_mps=float(i % 5) * 2.0)  # some move
            core.on_message(keys.veh_state(load.site, spec.id), st, now)
            core.on_message(keys.veh_intent(load.site, spec.id), load.intent(i, k, now), now)
        tracks = [t for m in core.rsu.values() for t in fusion.detections_at(core.frame, m, now)]
        egos = {vid: fusion.vehicle_at(core.frame, st, now) for vid, st in core.states.items()}
        hazards, _ = fusion.remove_egos(fusion.associate(tracks, core.cfg.gate_m), list(egos.values()))
        hazards = fusion.to_hazards(hazards)
        risk, eta = compute_risk(core.map.anchors, hazards, core.static, core.cfg.risk)
        vehicles = [core._vehicle(egos[v], core.states[v], core.intents[v]) for v in egos]
        vehicles += vehicles[:5]  # the same vehicles twice: one route, one start, several results
        out.append((vehicles, risk, eta, movers_array(hazards)))
    return out


def _same(a, b) -> bool:
    return (np.array_equal(a.points, b.points) and np.array_equal(a.speed_limit, b.speed_limit)
            and a.reaches_destination == b.reaches_destination and a.nodes == b.nodes and a.cost == b.cost
            and (a.stop_xy is None) == (b.stop_xy is None)
            and (a.stop_xy is None or np.array_equal(a.stop_xy, b.stop_xy)))


def _one_by_one(vehicles, risk, eta, movers, cfg):
    return [plan(v.route, risk, v.start_xy, cfg, v.cruise_speed_mps, zone=v.zone, anchor_eta=eta,
                 speed_mps=v.speed_mps, vehicle_length_m=v.vehicle_length_m, movers=movers) for v in vehicles]


@pytest.mark.parametrize("cfg", [PlannerConfig(), PlannerConfig(strategy="global"), PlannerConfig.paper(),
                                 PlannerConfig(horizon_rows=12, preview_rows=2), PlannerConfig(threshold=0.9)],
                         ids=["default", "global", "paper", "horizon", "threshold"])
def test_every_icv_gets_exactly_its_single_plan(frames, cfg):
    stopped = reached = 0
    for vehicles, risk, eta, movers in frames:
        batch = plan_many(vehicles, risk, cfg, anchor_eta=eta, movers=movers)
        single = _one_by_one(vehicles, risk, eta, movers, cfg)
        assert len(batch) == len(vehicles)
        for k, (a, b) in enumerate(zip(batch, single, strict=True)):
            assert _same(a, b), f"vehicle {k} on {vehicles[k].route.route_id}"
        reached += sum(r.reaches_destination for r in single)
        stopped += sum(not r.reaches_destination for r in single)
    assert reached and stopped  # the frames hold both kinds of path


def test_without_zones_or_eta_too(frames):
    vehicles, risk, _, _ = frames[0]
    bare = [dataclasses.replace(v, zone=None) for v in vehicles]
    batch = plan_many(bare, risk)
    assert all(_same(a, b) for a, b in zip(batch, _one_by_one(bare, risk, None, None, PlannerConfig()), strict=True))


def test_a_bad_vehicle_is_refused_as_plan_refuses_it(frames):
    vehicles, risk, _, _ = frames[0]
    with pytest.raises(ValueError, match="cruise_speed_mps"):
        plan_many([dataclasses.replace(vehicles[0], cruise_speed_mps=-1.0)], risk)
    with pytest.raises(ValueError, match="start_xy"):
        plan_many([dataclasses.replace(vehicles[0], start_xy=np.array([np.nan, 0.0]))], risk)
    assert plan_many([], risk) == []
