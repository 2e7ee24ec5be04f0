"""The cloud's receive path at load: each long ObjectList's detections are taken as columns
once, as the list comes in (for the plausibility checks), and fusion uses those at the tick
(a short list's are taken at the tick); the tick gives what it gives from the held lists
alone, to the bit."""

from __future__ import annotations

import dataclasses

import numpy as np

from cloud_agent import fusion
from cloud_agent.core import CloudConfig, CloudCore
from common import keys
from common.messages import ObjectList, decode
from common.scenario import load_scenario
from vrc.bench.load import Load

T0 = 1_000_000_000_000


def _inputs(load: Load, k: int, now: int) -> list[tuple[str, object]]:
    out = []
    for j, rid in enumerate(load.rsu_ids):
        msg = decode(load.rsu_payload(rid, k, now), expect=ObjectList)
        if j == 0:  # a few implausible detections (too fast, too far): dropped on the way in
            objs = list(msg.objects)
            objs[3] = dataclasses.replace(objs[3], speed_mps=99.0)
            objs[5] = dataclasses.replace(objs[5], lat_deg=objs[5].lat_deg + 0.01)
            msg = dataclasses.replace(msg, objects=objs)
        elif j == 1:  # a short list: checked one by one, its columns taken at the tick
            msg = dataclasses.replace(msg, objects=msg.objects[:10])
        out.append((keys.rsu_objects(load.site, rid), msg))
    for i, (spec, *_rest) in enumerate(load.icvs):
        out.append((keys.veh_state(load.site, spec.id), load.state(i, k, now)))
        out.append((keys.veh_intent(load.site, spec.id), load.intent(i, k, now)))
    return out


def test_columns_taken_on_the_way_in_give_the_tick_it_gives_from_the_lists():
    sc = load_scenario("occluded-pedestrian")
    load = Load(sc, 4, 60, 8)
    cores = [CloudCore(sc, cfg=CloudConfig.from_dict(sc.cloud)) for _ in range(2)]
    for k in range(3):
        now = T0 + k * 100_000_000
        for core in cores:
            for key, msg in _inputs(load, k, now):
                assert core.on_message(key, msg, now) is None
        held = cores[1]._detected
        assert [len(m.objects) if c is None else len(c) for m, c in held.values()] == \
            [len(m.objects) for m in cores[1].rsu.values()] and sum(c is None for _, c in held.values()) == 1
        held.clear()  # this one takes the columns again from the lists it holds, at the tick
        tick = now + 20_000_000
        a, b = cores[0].tick(tick), cores[1].tick(tick)
        assert [(key, m.encode()) for key, m in a] == [(key, m.encode()) for key, m in b]
    assert cores[0].plaus.marked == {"implausible_speed": 3, "implausible_position": 3}


def test_one_list_at_a_time_to_the_site_frame_is_all_at_once():
    """The columns of each list on its own are those of all lists in one call, to the bit."""
    sc = load_scenario("occluded-pedestrian")
    load = Load(sc, 4, 200, 0)
    core = CloudCore(sc, cfg=CloudConfig.from_dict(sc.cloud))
    msgs = [decode(load.rsu_payload(rid, 0, T0), expect=ObjectList) for rid in load.rsu_ids]
    objs = [o for m in msgs for o in m.objects]
    x, y = core.frame.to_local(np.array([o.lat_deg for o in objs]), np.array([o.lon_deg for o in objs]))
    cols = [fusion.Detected.of(core.frame, m) for m in msgs]
    assert np.array_equal(np.concatenate([c.x for c in cols]), x)
    assert np.array_equal(np.concatenate([c.y for c in cols]), y)
    whole = fusion.detections(core.frame, msgs, T0 + 50_000_000)
    assert whole.tracks() == [t for m in msgs for t in fusion.detections_at(core.frame, m, T0 + 50_000_000)]
