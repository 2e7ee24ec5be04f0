"""The roadside unit's core (roadside_agent/core.py), ticked directly: it samples the
scene on the shared grid t0 + k * period, and the noise of a sample depends only on
the seed, the unit, the sample's index and the object, not on when the unit started
or on what else it saw. That is what lets a live unit, started a few seconds before
t0 by the launcher, report the same frames as the same unit in virtual time."""

from __future__ import annotations

import dataclasses

from common import keys
from common.messages import ObjectList
from common.scenario import load_scenario
from roadside_agent.core import RoadsideCore
from world_agent.core import script_truth

S = 1_000_000_000
MS = 1_000_000
T0 = 1_700_000_000 * S
PERIOD = 100 * MS
SC = load_scenario("occluded-pedestrian")
RSU = SC.rsus[0].id


def frame(core: RoadsideCore, now_ns: int, sc=SC) -> ObjectList | None:
    """The unit's frame of a tick at ``now_ns``, the world's truth of its sample (``sc``'s
    actors played back) handed to it first, as a scripted world does."""
    stamp = core.sample_ns(now_ns)[1]
    core.on_message(keys.world_truth(sc.site_id), script_truth(sc.actors, T0, stamp), now_ns)
    out = core.tick(now_ns)
    return out[0][1] if out else None


def objects(msg: ObjectList) -> list[tuple]:
    return [(o.obj_id, o.lat_deg, o.lon_deg) for o in msg.objects]


def test_the_scene_has_noise_to_compare():
    assert SC.rsu(RSU).noise_sd_m > 0 and SC.rsu(RSU).miss_prob > 0


def test_a_unit_started_late_reports_the_same_frames_as_one_running_since_before():
    early, late = RoadsideCore(SC, RSU, T0, seed=5), RoadsideCore(SC, RSU, T0, seed=5)
    for k in range(-40, 20):  # from 4 s before t0
        frame(early, T0 + k * PERIOD)
    for k in range(20, 40):  # the late one starts at t = 2 s
        a, b = frame(early, T0 + k * PERIOD), frame(late, T0 + k * PERIOD)
        assert a.objects and objects(a) == objects(b)


def test_another_seed_gives_other_noise():
    a, b = RoadsideCore(SC, RSU, T0, seed=5), RoadsideCore(SC, RSU, T0, seed=6)
    now = T0 + 20 * PERIOD
    assert objects(frame(a, now)) != objects(frame(b, now))


def test_an_objects_noise_does_not_depend_on_the_other_objects_in_view():
    alone = dataclasses.replace(SC, actors=[a for a in SC.actors if a.id == "truck-1"])
    full, single = RoadsideCore(SC, RSU, T0, seed=5), RoadsideCore(alone, RSU, T0, seed=5)
    now = T0 + 20 * PERIOD
    seen_full, seen_single = objects(frame(full, now)), objects(frame(single, now, alone))
    assert len(seen_full) > len(seen_single) == 1
    assert seen_single[0] in seen_full  # the truck, at the very same noisy position


def test_a_tick_a_few_ms_late_samples_the_grid_instant():
    on_time, late = RoadsideCore(SC, RSU, T0, seed=5), RoadsideCore(SC, RSU, T0, seed=5)
    k = 25
    a, b = frame(on_time, T0 + k * PERIOD), frame(late, T0 + k * PERIOD + 7 * MS)
    assert b.stamp_ns == a.stamp_ns == T0 + k * PERIOD
    assert objects(a) == objects(b)


def test_a_second_tick_in_the_same_period_publishes_nothing():
    core = RoadsideCore(SC, RSU, T0, seed=5)
    assert frame(core, T0 + 10 * PERIOD + 60 * MS) is not None
    assert frame(core, T0 + 10 * PERIOD + 90 * MS) is None  # the same sample, once is enough
    assert frame(core, T0 + 11 * PERIOD).stamp_ns == T0 + 11 * PERIOD
