"""The shortcuts that keep ``vrc sim`` fast give what the plain computation gives: the
runner's header stamping, Health median, shared decodes, event test and unheard Health;
the memory of scripted states; the referee's batched scoring; sensing's ActorStates."""

from __future__ import annotations

import dataclasses
import math
import random
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import keys
from common.clock import VirtualClock
from common.geo import heading_to_yaw, yaw_to_heading
from common.geometry import boxes_corners, convex_distances
from common.limits import Limits
from common.messages import (
    Health,
    Intention,
    ObjectList,
    PlannedPath,
    RiskMap,
    TruthActor,
    VehicleState,
    WorldTruth,
    pack_f32,
)
from common.scenario import load_scenario
from common.stats import percentile
from common.truth import RECENT_INSTANTS, scripted_state
from runtime.bus import VirtualBus
from runtime.core import Core
from runtime.runner import AgentRunner, Simulator, _tick_p50, _with_header
from vrc.referee import MAX_BETWEEN_S, SUBSTEP_S, RefereeCore, _displacement

SITE = "s1"
MS = 1_000_000
START = 1_700_000_000 * 1_000_000_000
SC = load_scenario("occluded-pedestrian")


# -- the runner -------------------------------------------------------------------------
@pytest.mark.parametrize("msg", [
    VehicleState(lat_deg=31.0, lon_deg=121.0, heading_deg=90.0, speed_mps=1.0, stamp_ns=5),
    Intention(approach="W", maneuver="left", stamp_ns=5),
    WorldTruth(actors=[TruthActor(id="a", cls="car", x_m=1.0, y_m=2.0, yaw_rad=0.5, speed_mps=3.0, length_m=4.0,
                                  width_m=2.0)], stamp_ns=5),
    RiskMap(layout_id="L", risk=b"\x01\x02", stamp_ns=5),
    PlannedPath(vehicle_id="v", points=pack_f32(np.zeros((2, 2))), speed_limit_mps=pack_f32(np.ones(2)), stamp_ns=5),
    ObjectList(objects=[], stamp_ns=5),
    Health(role="veh", counters={"a": 1}, stamp_ns=5),
])
def test_header_stamping_is_dataclasses_replace(msg):
    got = _with_header(msg, "src-1", 7, 123)
    want = dataclasses.replace(msg, source="src-1", seq=7, sent_ns=123)
    assert type(got) is type(want) and got == want and got.encode() == want.encode()
    assert msg.source == "" and msg.seq == 0  # the message handed in is left as it was
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.seq = 8


@given(st.lists(st.integers(0, 10**9), min_size=1, max_size=40), st.booleans())
@settings(max_examples=200, deadline=None)
def test_health_tick_median_is_the_percentile(ns, constant):
    if constant:
        ns = [ns[0]] * len(ns)
    tick_ms = deque((n / 1e6 for n in ns), maxlen=1000)  # as the runner keeps them
    got, want = _tick_p50(tick_ms), percentile(tick_ms, 50)
    assert got == want and math.copysign(1.0, got) == math.copysign(1.0, want)


class World(Core):
    """role world: a truth of three actors each tick."""

    role = "world"
    site = SITE
    agent_id = "world"
    tick_period_ns = 100 * MS

    def subscriptions(self):
        return []

    def tick(self, now_ns):
        actors = [TruthActor(id=f"a{i}", cls="car", x_m=float(i), y_m=0.0, yaw_rad=0.0, speed_mps=1.0, length_m=4.0,
                             width_m=2.0) for i in range(3)]
        return [(keys.world_truth(SITE), WorldTruth(actors=actors, stamp_ns=now_ns))]

    def summary(self):
        return {}


class Keeper(Core):
    """Keeps every message it is handed, on the keys ``subscribes``; ticks to no output."""

    site = SITE
    subscribes: tuple[str, ...] = ()

    def subscriptions(self):
        return list(self.subscribes)

    def on_message(self, key, msg, now_ns):
        self.got.append(msg)

    def tick(self, now_ns):
        return []

    def summary(self):
        return {}


class Sensor(Keeper):
    """role rsu: keeps every truth it is handed; ``max_objects`` its limit on a message's items."""

    role = "rsu"
    tick_period_ns = 100 * MS
    subscribes = (keys.world_truth(SITE),)

    def __init__(self, agent_id: str, max_objects: int | None = None):
        self.agent_id = agent_id
        self.limits = None if max_objects is None else Limits(max_objects=max_objects)
        self.got: list[WorldTruth] = []


def test_virtual_time_decodes_a_truth_once_for_its_receivers_within_their_limits():
    clock, bus = VirtualClock(START), VirtualBus()
    a, b, small = Sensor("a"), Sensor("b"), Sensor("c", max_objects=2)
    runners = [AgentRunner(core, bus, clock, transit_ns=MS) for core in (World(), a, b, small)]
    Simulator(clock, runners).run_until(START + 1_000 * MS)
    assert len(a.got) == len(b.got) == 10
    assert all(x is y for x, y in zip(a.got, b.got, strict=True))  # one message object for both
    assert len({id(m) for m in a.got}) == 10
    assert small.got == [] and runners[3].rejected["oversize"] == 10  # its own limit still refuses them
    assert all(r.shared_decodes is None for r in runners)  # only while the simulator runs


def test_a_live_runner_decodes_for_itself():
    clock, bus = VirtualClock(START), VirtualBus()
    cores = [World(), Sensor("a"), Sensor("b")]
    runners = [AgentRunner(core, bus, clock) for core in cores]
    for r in runners:
        r.start()
    for r in runners:  # no simulator: each steps on its own, with its inbox, as live
        r.step()
    clock.advance_to(START + 1)
    for r in runners[1:]:
        r.step()
    a, b = cores[1].got, cores[2].got
    assert len(a) == len(b) == 1 and a[0] == b[0] and a[0] is not b[0]


def test_the_simulators_event_test_is_next_event_ns(monkeypatch):
    from vrc.sim import run_virtual

    seen = []
    original = AgentRunner.due_by

    def checked(self, now):
        got = original(self, now)
        assert self.clock.now_ns() == now
        seen.append(got)
        assert got == (self.next_event_ns() <= now)
        return got

    monkeypatch.setattr(AgentRunner, "due_by", checked)
    run_virtual(SC, duration_s=2.0)
    assert True in seen and False in seen


# -- scripted states -------------------------------------------------------------------
def test_scripted_states_are_the_actors_own():
    moving = [a for a in SC.actors if any(a.profile.v)]
    assert moving
    rng = random.Random(3)
    ts = [rng.uniform(-1.0, 20.0) for _ in range(200)] + [0.0, -0.0, 5.0, 5.0]
    for a in moving:
        for t in ts + ts[::-1]:
            got, want = scripted_state(a, t), a._state_at(t)
            assert got == want
    a = moving[0]
    for k in range(RECENT_INSTANTS * 3):
        scripted_state(a, 1.0 + k)
    from common import truth

    assert len(truth._recent[id(a)][1]) == RECENT_INSTANTS


# -- the referee ---------------------------------------------------------------------------
def reference_scores(ref: RefereeCore, states: list[tuple]) -> dict:
    """Each state scored on its own, in order, as the plain loop does it: gaps at the state, and
    between two states close enough the sub-steps where contact is not ruled out."""
    size = ref.size
    min_gap = np.full(len(ref.actors), math.inf)
    collisions: dict[str, float] = {}
    prev = None
    for t, me in states:
        poses = np.array([(s.x, s.y, s.yaw) for s in (a.state_at(t) for a in ref.actors)])
        mine = boxes_corners(*me)
        theirs = boxes_corners(poses[:, 0], poses[:, 1], poses[:, 2], size[:, 0], size[:, 1])
        gaps = convex_distances(mine, theirs)
        best, hit_at = gaps.copy(), {}
        if prev is not None and t - prev[0] <= MAX_BETWEEN_S and t > prev[0]:
            t_p, me_p, poses_p, gaps_p = prev
            reach = _displacement(np.array(me_p[:3]), np.array(me[:3]), me[3], me[4]) + \
                _displacement(poses_p, poses, size[:, 0], size[:, 1])
            for i in np.flatnonzero((gaps > 0.0) & (gaps_p + gaps <= reach + 1e-6)):
                n = max(2, math.ceil((t - t_p) / SUBSTEP_S))
                for k in range(1, n):
                    f = k / n
                    tk = t_p + f * (t - t_p)
                    dyaw = math.atan2(math.sin(me[2] - me_p[2]), math.cos(me[2] - me_p[2]))
                    box = boxes_corners(me_p[0] + f * (me[0] - me_p[0]), me_p[1] + f * (me[1] - me_p[1]),
                                        me_p[2] + f * dyaw, me[3], me[4])
                    s = ref.actors[i].state_at(tk)
                    g = float(convex_distances(box, boxes_corners(s.x, s.y, s.yaw, size[i, 0], size[i, 1]))[0])
                    best[i] = min(best[i], g)
                    if g <= 0.0:
                        best[i] = 0.0
                        hit_at.setdefault(i, tk)
        min_gap = np.minimum(min_gap, best)
        for i, aid in enumerate(ref.ids):
            if best[i] <= 0.0 and aid not in collisions:
                collisions[aid] = hit_at.get(i, t)
        prev = (t, me, poses, gaps)
    return {aid: round(float(g), 3) for aid, g in zip(ref.ids, min_gap, strict=True)}, \
        {k: round(v, 3) for k, v in collisions.items()}


def test_batched_scoring_is_each_state_scored_on_its_own():
    """A vehicle that weaves through the actors (touching some between its states, and with
    gaps in its states) is scored as the plain loop scores it, and alike in any batching."""
    rng = random.Random(11)
    ped = next(a for a in SC.actors if a.cls == "pedestrian")
    states, t = [], 0.05
    for k in range(300):
        s = ped.state_at(t) if k % 3 else rng.choice(SC.actors).state_at(t)
        x, y = s.x + rng.uniform(-4.0, 4.0), s.y + rng.uniform(-4.0, 4.0)
        states.append((t, (x, y, rng.uniform(-math.pi, math.pi), 4.5, 1.8)))
        t += rng.choice([0.05, 0.05, 0.05, 0.1, 0.3])  # some further apart than MAX_BETWEEN_S
    want_gaps, want_hits = reference_scores(RefereeCore(SC, START), states)
    assert want_hits  # the walk does touch actors
    for batch in (1, 7, 20, 300):
        ref = RefereeCore(SC, START)
        for i in range(0, len(states), batch):
            track = ref._track("v")
            for t, me in states[i:i + batch]:
                track.pending.append((t, me, ref._poses(t)))
            ref._score(track)
        v = ref.verdict("v")
        assert v["min_gap_m"] == want_gaps and v["collisions"] == want_hits
        assert list(v["collisions"]) == list(want_hits)  # first contacts in the same order


def test_referee_states_through_messages_match_measure():
    ref_a, ref_b = RefereeCore(SC, START), RefereeCore(SC, START)
    rng = random.Random(5)
    for k in range(1, 90):
        stamp = START + k * 50 * MS
        lat, lon = ref_a.frame.to_wgs84(rng.uniform(-3, 6), 20 + k * 0.2)
        msg = VehicleState(lat_deg=float(lat), lon_deg=float(lon), heading_deg=yaw_to_heading(rng.uniform(-3, 3)),
                           speed_mps=1.0, stamp_ns=stamp)
        assert ref_a.on_message(keys.veh_state(SC.site_id, "v"), msg, stamp) is None
        x, y = ref_b.frame.to_local(msg.lat_deg, msg.lon_deg)
        ref_b.measure("v", (stamp - START) / 1e9, float(x), float(y), heading_to_yaw(msg.heading_deg), 4.5, 1.8)
    assert ref_a.verdict("v") == ref_b.verdict("v")
    assert ref_a.summary() == ref_b.summary()


class HealthWatcher(Keeper):
    """role cloud: keeps every Health it is handed."""

    role = "cloud"
    agent_id = "watcher"
    tick_period_ns = 1_000 * MS
    subscribes = (keys.health(SITE, "rsu", "a"),)

    def __init__(self):
        self.got: list[Health] = []


def test_unheard_health_is_counted_not_built_and_heard_health_goes_on_in_sequence():
    clock, bus = VirtualClock(START), VirtualBus()
    sensor = AgentRunner(Sensor("a"), bus, clock)
    built = []
    original = sensor.health
    sensor.health = lambda now: built.append(now) or original(now)
    Simulator(clock, [sensor]).run_until(START + 3_500 * MS)  # Health at 1, 2, 3 s: nobody listens
    key = keys.health(SITE, "rsu", "a")
    assert sensor.sent[key] == 3 and built == [] and bus.published == 3
    watcher = HealthWatcher()
    Simulator(clock, [sensor, AgentRunner(watcher, bus, clock)]).run_until(START + 5_500 * MS)
    assert [m.seq for m in watcher.got] == [3, 4] and sensor.sent[key] == 5 and len(built) == 2
    recorded = []
    again = AgentRunner(Sensor("a"), VirtualBus(), clock, on_publish=lambda k, p, now: recorded.append(k))
    Simulator(clock, [again]).run_until(START + 6_500 * MS)
    assert recorded == [key]  # a recorded run builds every Health


def test_quick_actor_state_is_the_constructors():
    from common.scenario import ActorState
    from common.sensing import actor_state

    args = ("ped-1", "pedestrian", 1.5, -2.25, 0.3, 1.4, 0.6, 0.6)
    got, want = actor_state(*args), ActorState(*args)
    assert type(got) is ActorState and got == want and hash(got) == hash(want) and repr(got) == repr(want)
    assert list(vars(got).items()) == list(vars(want).items())
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.x = 0.0
