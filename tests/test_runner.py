"""runtime/runner.py in virtual time: AgentRunner and Simulator on a VirtualBus and a
VirtualClock, with small fake cores.

Fake cores publish VehicleState on ``vrc/s1/veh/<id>/state`` (sender role ``veh``)
and a fake ``cloud`` core records what it is handed, so the ``veh->cloud`` link of
the receiving runner applies.
"""

from __future__ import annotations

import msgpack

from common import keys
from common.clock import VirtualClock
from common.link import LinkSpec, LinkTable
from common.messages import Health, Intention, VehicleState, decode
from runtime.bus import VirtualBus
from runtime.core import Core
from runtime.runner import ALIVE, BATCH_WAKE, GONE, HEALTH_PERIOD_NS, AgentRunner, Inbox, Simulator

SITE = "s1"
MS = 1_000_000
S = 1_000_000_000
START = 1_700_000_000 * S


def state(stamp_ns: int, speed: float = 1.0) -> VehicleState:
    return VehicleState(lat_deg=31.0, lon_deg=121.0, heading_deg=90.0, speed_mps=speed, stamp_ns=stamp_ns)


class Talker(Core):
    """role veh: a VehicleState (and every other tick an Intention) each tick."""

    role = "veh"
    site = SITE

    def __init__(self, agent_id: str = "a", period_ns: int = 50 * MS, intents: bool = False):
        self.agent_id = agent_id
        self.tick_period_ns = period_ns
        self.intents = intents
        self.ticks: list[int] = []

    def subscriptions(self):
        return []

    def on_message(self, key, msg, now_ns):
        raise AssertionError("a talker subscribes to nothing")

    def tick(self, now_ns):
        self.ticks.append(now_ns)
        out = [(keys.veh_state(SITE, self.agent_id), state(now_ns))]
        if self.intents and len(self.ticks) % 2 == 1:
            intent = Intention(approach="W", maneuver="left", stamp_ns=now_ns)
            out.append((keys.veh_intent(SITE, self.agent_id), intent))
        return out

    def summary(self):
        return {}


class Listener(Core):
    """role cloud: records (key, msg, now_ns) of everything it is handed."""

    role = "cloud"
    site = SITE
    agent_id = "cloud"

    def __init__(self, period_ns: int = 100 * MS, fail_on: set[int] | None = None):
        self.tick_period_ns = period_ns
        self.got: list[tuple[str, object, int]] = []
        self.fail_on = fail_on or set()
        self.calls = 0
        self.ticks: list[int] = []

    def subscriptions(self):
        return [keys.all_veh_states(SITE), keys.all_veh_intents(SITE)]

    def on_message(self, key, msg, now_ns):
        self.calls += 1
        if self.calls in self.fail_on:
            raise RuntimeError("core bug")
        self.got.append((key, msg, now_ns))

    def tick(self, now_ns):
        self.ticks.append(now_ns)
        return []

    def summary(self):
        return {}


def capture(bus: VirtualBus, keyexpr: str) -> list[tuple[str, bytes]]:
    seen: list[tuple[str, bytes]] = []
    bus.subscribe(keyexpr, lambda k, p: seen.append((k, p)))
    return seen


def sim(*cores, links: dict | None = None, inbox_size: int = 4096):
    clock = VirtualClock(START)
    bus = VirtualBus()
    runners = [AgentRunner(c, bus, clock, LinkTable(c.role, links, seed=1), inbox_size=inbox_size) for c in cores]
    return clock, bus, runners, Simulator(clock, runners)


# --------------------------------------------------------------------------- header
def test_seq_counts_from_zero_per_key_and_the_runner_fills_source_and_sent_ns():
    talker = Talker("a", intents=True)
    clock, bus, (runner,), s = sim(talker)
    seen = capture(bus, f"vrc/{SITE}/veh/**")
    s.run_until(START + 500 * MS)
    states = [decode(p) for k, p in seen if k.endswith("/state")]
    intents = [decode(p) for k, p in seen if k.endswith("/intent")]
    assert [m.seq for m in states] == list(range(11))  # ticks at 0, 50, ..., 500 ms
    assert [m.seq for m in intents] == list(range(6))
    assert all(m.source == "a" for m in states + intents)
    assert [m.sent_ns for m in states] == [START + i * 50 * MS for i in range(11)]
    assert [m.stamp_ns for m in states] == talker.ticks
    assert runner.sent == {keys.veh_state(SITE, "a"): 11, keys.veh_intent(SITE, "a"): 6}


def test_seq_is_per_key_not_per_runner():
    clock, bus, runners, s = sim(Talker("a"), Talker("b"))
    seen = capture(bus, f"vrc/{SITE}/veh/*/state")
    s.run_until(START + 200 * MS)
    for who in ("a", "b"):
        msgs = [decode(p) for k, p in seen if k == keys.veh_state(SITE, who)]
        assert [m.seq for m in msgs] == list(range(5)) and {m.source for m in msgs} == {who}


# --------------------------------------------------------------------------- rejections
def test_malformed_payload_is_counted_by_reason_and_never_reaches_the_core():
    listener = Listener()
    clock, bus, (runner,), s = sim(listener)
    health = capture(bus, keys.health(SITE, "cloud", "cloud"))
    runner.start()
    key = keys.veh_state(SITE, "x")
    bus.publish(key, b"\xc1 not msgpack")  # 0xc1 is never valid msgpack
    bus.publish(key, msgpack.packb({"schema": "Intention", "v": 1, "approach": "W", "maneuver": "left"}))
    bus.publish(key, state(START, speed=-5.0).encode())  # speed below 0
    bus.publish(key, msgpack.packb({"schema": "VehicleState", "v": 1, "lat_deg": 1.0}))  # fields missing
    bus.publish(key, state(START).encode())  # one good one
    runner.step()
    assert dict(runner.rejected) == {"malformed": 1, "schema": 1, "out_of_range": 1, "missing_field": 1}
    assert [m.speed_mps for _, m, _ in listener.got] == [1.0]
    assert runner.received == {key: 1}
    runner.stop()
    s.run_until(START + 1500 * MS)  # the Simulator starts it again; Health comes at 1 s
    assert health, "no Health published"
    h = decode(health[0][1], expect=Health)
    assert h.role == "cloud" and h.source == "cloud"
    assert h.counters["rejected:malformed"] == 1
    assert h.counters["rejected:schema"] == 1
    assert h.counters["rejected:out_of_range"] == 1
    assert h.counters["rejected:missing_field"] == 1
    assert h.counters[f"received:{key}"] == 1
    assert runner.counts()["rejected_total"] == 4


def test_a_core_that_raises_is_counted_as_handler_error_and_the_runner_keeps_going():
    listener = Listener(fail_on={2, 3})
    talker = Talker("a")
    clock, bus, runners, s = sim(talker, listener)
    s.run_until(START + 1000 * MS)
    cloud = runners[1]
    assert cloud.rejected["handler_error"] == 2
    assert listener.calls == len(talker.ticks) == 21
    assert len(listener.got) == 19
    assert len(listener.ticks) == 11  # it kept ticking at 10 Hz


# --------------------------------------------------------------------------- links
def test_fixed_100ms_link_delivers_exactly_100ms_later():
    talker, listener = Talker("a"), Listener()
    clock, bus, runners, s = sim(talker, listener, links={"veh->cloud": LinkSpec("fixed", 100 * MS, 100 * MS)})
    s.run_until(START + 1000 * MS)
    assert listener.got
    for _key, msg, now in listener.got:
        assert now - msg.sent_ns == 100 * MS
        assert msg.stamp_ns == msg.sent_ns
    # published at 0..1000 ms every 50 ms; the ones from 0 to 900 ms have arrived
    assert [m.seq for _, m, _ in listener.got] == list(range(19))
    st = runners[1].counts()["links"]["veh->cloud"]
    assert st["offered"] == 21 and st["dropped"] == 0 and st["delay_max_ms"] == 100.0


def test_transit_time_comes_before_the_link_in_virtual_time():
    talker, listener = Talker("a"), Listener()
    clock, bus = VirtualClock(START), VirtualBus()
    link = LinkTable("cloud", {"veh->cloud": LinkSpec("fixed", 100 * MS, 100 * MS)}, seed=1)
    runners = [AgentRunner(talker, bus, clock), AgentRunner(listener, bus, clock, link, transit_ns=1 * MS)]
    Simulator(clock, runners).run_until(START + 1000 * MS)
    assert listener.got and all(now - m.sent_ns == 101 * MS for _, m, now in listener.got)
    # a message sent on a 100 ms tick of both is used on the listener's next tick, not on that one
    assert all(now not in listener.ticks for *_, now in listener.got)


def test_without_a_link_delivery_is_immediate():
    talker, listener = Talker("a"), Listener()
    clock, bus, runners, s = sim(talker, listener)
    s.run_until(START + 300 * MS)
    assert [now - m.sent_ns for _, m, now in listener.got] == [0] * 7


def test_a_link_only_applies_to_its_receiver():
    # the link is the cloud runner's veh->cloud: on the bus itself the talker's messages are on time
    talker, listener = Talker("a"), Listener()
    clock, bus, runners, s = sim(talker, listener, links={"veh->cloud": LinkSpec("fixed", 100 * MS, 100 * MS)})
    seen = capture(bus, keys.veh_state(SITE, "a"))
    s.run_until(START + 200 * MS)
    assert [decode(p).sent_ns for _, p in seen] == [START + i * 50 * MS for i in range(5)]


def test_loss_one_link_delivers_nothing_and_counts_drops():
    talker, listener = Talker("a"), Listener()
    clock, bus, runners, s = sim(talker, listener, links={"veh->cloud": LinkSpec("fixed", 0, 0, loss=1.0)})
    health = capture(bus, keys.health(SITE, "cloud", "cloud"))
    s.run_until(START + 1000 * MS)
    assert listener.got == []
    cloud = runners[1]
    assert cloud.dropped_by_link == 21
    assert cloud.counts()["link_dropped"] == 21
    assert cloud.counts()["links"]["veh->cloud"]["dropped"] == 21
    h = decode(health[-1][1], expect=Health)
    assert h.counters["link_dropped"] == 21


# --------------------------------------------------------------------------- inbox
def test_inbox_overflow_drops_the_oldest_and_counts_it():
    box = Inbox(3)
    for i in range(5):
        box.put(i)
    assert len(box) == 3 and box.overflow == 2
    assert box.drain() == [2, 3, 4]
    assert box.drain() == [] and box.overflow == 2


def test_runner_inbox_overflow_is_counted_and_only_the_newest_reach_the_core():
    listener = Listener()
    clock, bus, (runner,), s = sim(listener, inbox_size=2)
    runner.start()
    key = keys.veh_state(SITE, "x")
    for i in range(5):
        bus.publish(key, state(START + i).encode())
    runner.step()
    assert [m.stamp_ns for _, m, _ in listener.got] == [START + 3, START + 4]
    assert runner.counts()["inbox_overflow"] == 3
    assert runner.health(clock.now_ns()).counters["inbox_overflow"] == 3
    runner.stop()


# --------------------------------------------------------------------------- schedule
def test_ticks_happen_at_the_cores_period():
    fast, slow = Talker("a", period_ns=50 * MS), Listener(period_ns=100 * MS)
    clock, bus, runners, s = sim(fast, slow)
    s.run_until(START + 2 * S)
    assert fast.ticks == [START + i * 50 * MS for i in range(41)]
    assert slow.ticks == [START + i * 100 * MS for i in range(21)]


def test_odd_period_keeps_its_schedule():
    core = Talker("a", period_ns=30 * MS)
    clock, bus, runners, s = sim(core)
    s.run_until(START + 1 * S)
    assert core.ticks == [START + i * 30 * MS for i in range(34)]


def test_health_is_published_about_once_per_virtual_second():
    talker = Talker("a")
    clock, bus, (runner,), s = sim(talker)
    health = capture(bus, keys.health(SITE, "veh", "a"))
    s.run_until(START + 5 * S + 10 * MS)
    msgs = [decode(p, expect=Health) for _, p in health]
    assert [m.stamp_ns for m in msgs] == [START + i * HEALTH_PERIOD_NS for i in range(1, 6)]
    assert HEALTH_PERIOD_NS == S
    assert [m.seq for m in msgs] == list(range(5))
    assert all(m.role == "veh" and m.source == "a" for m in msgs)
    # at 1 s the ticks at 0..1000 ms have been counted (the tick comes first)
    assert msgs[0].counters[f"sent:{keys.veh_state(SITE, 'a')}"] == 21
    assert "tick_ms_p50" in msgs[0].values and "tick_ms_max" in msgs[0].values


def test_runner_declares_liveliness_while_running():
    clock, bus, (runner,), s = sim(Talker("a"))
    seen = []
    bus.watch_alive(keys.all_alive(SITE), lambda k, alive: seen.append((k, alive)))
    runner.start()
    assert seen == [(keys.alive(SITE, "veh", "a"), True)]
    runner.stop()
    assert seen[-1] == (keys.alive(SITE, "veh", "a"), False)


def test_handler_error_is_in_health():
    listener = Listener(fail_on={1})
    clock, bus, runners, s = sim(Talker("a"), listener)
    health = capture(bus, keys.health(SITE, "cloud", "cloud"))
    s.run_until(START + 1 * S)
    h = decode(health[-1][1], expect=Health)
    assert h.counters["rejected:handler_error"] == 1


class OnGrid(Listener):
    """A listener whose 100 ms ticks are on the grid START + 20 ms + k * 100 ms."""

    tick_align_ns = START + 20 * MS
    t0_ns = START


def test_a_core_on_a_grid_stays_in_phase_after_a_stall_and_the_lateness_is_counted():
    core = OnGrid()
    clock, bus = VirtualClock(START), VirtualBus()
    r = AgentRunner(core, bus, clock)
    r.start()
    for t_ms in (20, 120, 400, 420, 520):  # the tick due at 220 ms runs 180 ms late (a stalled host)
        clock.advance_to(START + t_ms * MS)
        r.step()
    # the missed ticks are skipped and it is back on the grid at once (not at 400 - 50 + k * 100 ms)
    assert [(t - START) // MS for t in core.ticks] == [20, 120, 400, 420, 520]
    c = r.counts()
    assert c["tick_late_ms_max"] == 180.0 and c["ticks_late"] == 1


# --------------------------------------------------------------------------- batched hand-over
class Recorder(Listener):
    """A listener that hears presence events too: one log of every call, in order, with its now."""

    alive_watch = keys.all_alive(SITE)

    def __init__(self):
        super().__init__()
        self.log: list[tuple] = []

    def on_message(self, key, msg, now_ns):
        self.log.append(("msg", msg.stamp_ns, now_ns))

    def on_alive(self, key, alive, now_ns):
        self.log.append(("alive" if alive else "gone", now_ns))

    def tick(self, now_ns):
        self.log.append(("tick", now_ns))
        return []


def test_batched_hand_over_makes_the_calls_of_one_step_per_message():
    """What a live runner does for a core that is not event-driven: messages wait for the next
    tick and are handed over then, each at its arrival or due time, presence events in between,
    as stepping at every arrival and due time (virtual time) hands them over."""
    link = {"veh->cloud": LinkSpec("fixed", 30 * MS, 30 * MS)}
    peer = keys.alive(SITE, "rsu", "r1")
    arrivals = [(5, "s"), (20, "s"), (41, ALIVE), (60, "s"), (95, GONE), (130, "s"), (180, "s"), (199, "s"), (250, "s")]

    def entry(t_ms, what):
        t = START + t_ms * MS
        if what == "s":
            return (keys.veh_state(SITE, "a"), state(t).encode(), t)
        return (peer, what, t)

    def run(batched: bool):
        core, clock = Recorder(), VirtualClock(START)
        r = AgentRunner(core, VirtualBus(), clock, LinkTable("cloud", link, seed=1))
        r.batched = batched
        r.inbox.wake_at = BATCH_WAKE if batched else 1
        steps = [0]

        def step_until(t):  # every step the runner asks for before t
            while r.next_event_ns() < t:
                clock.advance_to(max(r.next_event_ns(), clock.now_ns()))
                r.step()
                steps[0] += 1

        for t_ms, what in arrivals:
            step_until(START + t_ms * MS)
            clock.advance_to(START + t_ms * MS)
            r.inbox.put(entry(t_ms, what))
        step_until(START + 400 * MS)
        return core.log, steps[0]

    eager, eager_steps = run(False)
    batched, batched_steps = run(True)
    assert batched == eager
    assert ("alive", START + 41 * MS) in eager and ("msg", START + 20 * MS, START + 50 * MS) in eager
    assert eager.index(("msg", START + 5 * MS, START + 35 * MS)) < eager.index(("alive", START + 41 * MS)) \
        < eager.index(("msg", START + 20 * MS, START + 50 * MS))  # in the order of their instants
    assert batched_steps < eager_steps


def test_a_live_run_ends_without_the_presence_events_after_its_end():
    """Agents of a run stop at the same end, each a moment apart: a unit whose token goes
    just after the end must not reach the cloud as a lost unit (it did, under load, and the
    cloud counted two lost units for one killed). What came before the end is handed over."""
    import threading

    core, clock = Recorder(), VirtualClock(START)
    r = AgentRunner(core, VirtualBus(), clock, LinkTable("cloud", {}, seed=1))
    end = START + 100 * MS
    r.inbox.put((keys.alive(SITE, "rsu", "r1"), GONE, START + 50 * MS))  # before the end: the core's
    r.inbox.put((keys.alive(SITE, "rsu", "r2"), GONE, START + 120 * MS))  # after it: not the core's
    clock.advance_to(START + 130 * MS)  # the loop sees the end at once
    r.run_live(threading.Event(), until_ns=end)
    assert [e for e in core.log if e[0] == "gone"] == [("gone", START + 50 * MS)]


class _SteppingClock(VirtualClock):
    """A clock that moves on at every reading, as a busy host's does while a loop turns."""

    def __init__(self, t0: int, step_ns: int):
        super().__init__(t0)
        self.step_ns = step_ns

    def now_ns(self) -> int:
        t = super().now_ns()
        self.advance_to(t + self.step_ns)
        return t


def test_no_step_of_a_live_run_runs_past_its_end():
    """The loop sees the clock before the end, the step it then starts reads it after: that
    step must not hand the core a presence event from after the end (under load a unit that
    stopped at the same end a moment earlier was counted lost from such a step)."""
    import threading

    core = Recorder()
    clock = _SteppingClock(START + 98 * MS, MS)  # start 98 ms, the loop 99 ms, the step 100 ms
    r = AgentRunner(core, VirtualBus(), clock, LinkTable("cloud", {}, seed=1))
    r.inbox.put((keys.alive(SITE, "rsu", "r1"), GONE, START + 90 * MS))  # before the end: the core's
    r.inbox.put((keys.alive(SITE, "rsu", "r2"), GONE, START + 100 * MS + 1))  # after it: not the core's
    r.run_live(threading.Event(), until_ns=START + 100 * MS)
    assert [e for e in core.log if e[0] == "gone"] == [("gone", START + 90 * MS)]


# --------------------------------------------------------------------------- live, one message a wake-up
class EventRecorder(Recorder):
    """A recorder the runner steps at every message (event-driven), ticking when it holds one."""

    event_driven = True

    def __init__(self):
        super().__init__()
        self.held = 0

    def on_message(self, key, msg, now_ns):
        super().on_message(key, msg, now_ns)
        self.held += 1

    def wants_tick(self, now_ns):
        return self.held > 0

    def tick(self, now_ns):
        self.held = 0
        return super().tick(now_ns)


def _live(links: dict | None = None, keep_ideal: bool = False):
    core, clock = EventRecorder(), VirtualClock(START)
    r = AgentRunner(core, VirtualBus(), clock, LinkTable("cloud", links or {}, seed=1, keep_ideal=keep_ideal),
                    declare_alive=False)  # (its own token would be a presence event of its core's)
    r.start()
    r.step()  # the first step: the schedules begin (and the first tick)
    core.log.clear()
    return core, clock, r


def _arrive(r: AgentRunner, clock: VirtualClock, t_ms: float, what=None) -> None:
    t = START + int(t_ms * MS)
    if what is None:
        r._on_sample(keys.veh_state(SITE, "a"), state(t).encode())
    else:
        r.inbox.put((keys.alive(SITE, "rsu", "r1"), what, t))


def test_a_message_taken_alone_is_handed_over_in_its_step_and_counted_as_a_queued_one_is():
    for keep_ideal in (False, True):  # no link, and an ideal link that is kept
        core, clock, r = _live({"veh->cloud": LinkSpec()}, keep_ideal)
        for t_ms in (1, 2, 5):
            clock.advance_to(START + t_ms * MS)
            _arrive(r, clock, t_ms)
            clock.advance_to(START + t_ms * MS + 300_000)  # the loop wakes 0.3 ms later
            r.step()
        at = [START + t * MS + 300_000 for t in (1, 2, 5)]
        assert core.log == [e for t in at for e in (("msg", t - 300_000, t), ("tick", t))]
        assert r._n == 3 and not r._pending and r.received[keys.veh_state(SITE, "a")] == 3
        if keep_ideal:
            st = r.links.stats()["veh->cloud"]
            assert (st["offered"], st["delivered"], st["delay_max_ms"]) == (3, 3, 0.0)


def test_what_is_not_one_message_due_now_goes_the_queued_way_in_order():
    core, clock, r = _live({"veh->cloud": LinkSpec("fixed", 10 * MS, 10 * MS)})
    clock.advance_to(START + 1 * MS)
    _arrive(r, clock, 1)  # due at 11 ms: queued
    r.step()
    assert r._pending and [e for e in core.log if e[0] == "msg"] == []
    clock.advance_to(START + 12 * MS)
    _arrive(r, clock, 12)  # taken alone but behind the one queued: queued too, handed over after it
    r.step()
    assert [e[:2] for e in core.log if e[0] == "msg"] == [("msg", START + 1 * MS)]
    core2, clock2, r2 = _live()
    clock2.advance_to(START + 3 * MS)
    _arrive(r2, clock2, 2, ALIVE)
    _arrive(r2, clock2, 3)  # two taken at once: the presence event first, as ever
    r2.step()
    assert [e[0] for e in core2.log] == ["alive", "msg", "tick"]


def test_the_runners_encoder_of_a_class_writes_what_its_encode_writes():
    from common.messages import ObjectList, RiskMap
    from runtime.runner import _encoder

    msgs = [state(START), Intention(approach="W", maneuver="left", stamp_ns=START),
            RiskMap(layout_id="0123456789abcdef", risk=b"\x01" * 8, eta=b"\x02" * 8, stamp_ns=START),
            ObjectList(objects=[], stamp_ns=START), Health(role="cloud", counters={"a": 1}, stamp_ns=START)]
    for msg in msgs:
        assert _encoder(type(msg))(msg) == msg.encode()

    class Own(Intention):  # a class with an encode of its own keeps it
        def encode(self) -> bytes:
            return b"own"

    assert _encoder(Own)(Own(approach="W", maneuver="left", stamp_ns=START)) == b"own"
