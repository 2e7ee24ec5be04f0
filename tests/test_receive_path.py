"""The runner's receive path under a flood: a too-large ObjectList is refused before it
is built, the rate limit runs on arrival times (a backlog is no burst), a tick due
during a backlog runs on time, and a flood of rejections logs a few lines a second."""

from __future__ import annotations

import logging

import msgpack
import pytest

from common import keys
from common import messages as messages_mod
from common.clock import VirtualClock
from common.limits import Limits, LogLimiter
from common.messages import DetectedObject, ObjectList
from runtime.bus import VirtualBus
from runtime.core import Core
from runtime.runner import AgentRunner

SITE = "s1"
MS = 1_000_000
S = 1_000_000_000
START = 1_700_000_000 * S


def objects_list(n: int, stamp_ns: int = START) -> bytes:
    obj = DetectedObject(obj_id=1, cls="car", lat_deg=31.0, lon_deg=121.0, heading_deg=0.0, speed_mps=1.0,
                         length_m=4.0, width_m=2.0)
    return ObjectList(objects=[obj] * n, stamp_ns=stamp_ns).encode()


class Sink(Core):
    """role cloud: keeps what it is handed, ticks every 100 ms."""

    role = "cloud"
    site = SITE
    agent_id = "cloud"
    tick_period_ns = 100 * MS

    def __init__(self, limits: Limits | None = None):
        self.limits = limits or Limits()
        self.got: list[int] = []
        self.ticks: list[tuple[int, int]] = []  # (tick time, messages handed so far)

    def subscriptions(self):
        return [keys.rsu_objects(SITE, "*")]

    def on_message(self, key, msg, now_ns):
        self.got.append(msg.stamp_ns)

    def tick(self, now_ns):
        self.ticks.append((now_ns, len(self.got)))
        return []

    def summary(self):
        return {}


class SteppingClock:
    """A clock that moves ``per_read_ns`` at every read: a live agent whose every step costs time."""

    def __init__(self, t: int, per_read_ns: int):
        self.t, self.per_read_ns = t, per_read_ns

    def now_ns(self) -> int:
        self.t += self.per_read_ns
        return self.t


def test_a_too_large_object_list_is_refused_before_it_is_built(monkeypatch):
    core = Sink(Limits(max_objects=100))
    r = AgentRunner(core, VirtualBus(), VirtualClock(START))
    decoded = []  # payloads the codec parsed in full (it builds the items as it goes)
    real = messages_mod._decode
    monkeypatch.setattr(messages_mod, "_decode", lambda p, expect: decoded.append(len(p)) or real(p, expect))
    key = keys.rsu_objects(SITE, "a")
    r._deliver(key, objects_list(101), START)
    assert r.rejected == {"oversize": 1} and decoded == []  # counted as before, never built
    r._deliver(key, objects_list(100, START + 1), START)
    assert core.got == [START + 1] and len(decoded) == 1
    # the walk leaves every other defect of a large payload to the decoder, which names it
    bad = msgpack.unpackb(objects_list(101))
    r._deliver(key, msgpack.packb({**bad, "schema": "VehicleState"}), START)
    r._deliver(key, msgpack.packb({**bad, "objects": "x" * 20_000}), START)
    r._deliver(key, objects_list(101)[:-500], START)
    assert r.rejected == {"oversize": 1, "schema": 1, "wrong_type": 1, "malformed": 1}


def test_the_rate_limit_counts_arrivals_not_a_backlog():
    """25 messages a second from one publisher, under a 50 Hz limit with a bucket of 20,
    handed over in one late step: none is refused."""
    core = Sink(Limits(rate_hz=50.0, rate_burst=20))
    r = AgentRunner(core, VirtualBus(), VirtualClock(START))
    key = keys.rsu_objects(SITE, "a")
    for i in range(25):  # received 40 ms apart, all handed over at once a second later
        r.inbox.put((key, objects_list(1, START + i * 40 * MS), START + i * 40 * MS))
    r.clock.advance_to(START + S)
    r.step()
    assert r.rejected == {} and len(core.got) == 25
    for i in range(30):  # a real burst is still one: 30 arriving at the same instant
        r.inbox.put((key, objects_list(1, START + 2 * S + i), START + 2 * S))
    r.clock.advance_to(START + 2 * S)
    r.step()
    assert r.rejected == {"rate_limited": 10}


def test_a_tick_due_in_a_backlog_runs_on_time():
    core = Sink()
    clock = SteppingClock(START, MS)  # every read of the clock costs 1 ms
    r = AgentRunner(core, VirtualBus(), clock)
    key = keys.rsu_objects(SITE, "a")
    r.step()  # first tick, at once
    assert len(core.ticks) == 1
    for i in range(400):
        r.inbox.put((key, objects_list(1, START + i), clock.t))
    first_due = r._next_tick_ns
    r.step()
    assert len(core.ticks) == 2 and core.ticks[1][0] - first_due <= 5 * MS  # ran when due, not after 400 ms
    assert 0 < core.ticks[1][1] < 400  # with part of the backlog
    while r._pending:
        r.step()
    assert len(core.got) == 400 and r.rejected == {}
    assert all(b[0] - a[0] <= 100 * MS + 5 * MS for a, b in zip(core.ticks, core.ticks[1:]))


def test_virtual_time_still_hands_over_everything_due_before_the_tick():
    core = Sink()
    r = AgentRunner(core, VirtualBus(), VirtualClock(START))
    key = keys.rsu_objects(SITE, "a")
    r.step()
    for i in range(400):
        r.inbox.put((key, objects_list(1, START + i), START))
    r.clock.advance_to(START + 100 * MS)
    r.step()
    assert core.ticks[-1] == (START + 100 * MS, 400)


def test_a_flood_of_rejections_logs_a_few_lines_a_second(caplog):
    core = Sink()
    r = AgentRunner(core, VirtualBus(), VirtualClock(START))
    key = keys.rsu_objects(SITE, "a")
    with caplog.at_level(logging.WARNING, logger="vrc.runner"):
        for i in range(1000):  # 1000 bad payloads in 2 s
            r._deliver(key, b"\xc1", START + i * 2 * MS)
    assert r.rejected == {"malformed": 1000}
    lines = [rec.getMessage() for rec in caplog.records]
    assert 5 <= len(lines) <= 15
    assert any("more rejected for malformed" in line for line in lines)


@pytest.mark.parametrize("burst", [1, 3])
def test_log_limiter_counts_what_it_skips(burst):
    lim = LogLimiter(burst=burst, period_ns=S)
    said = [lim.allow("x", START + i * 100 * MS) for i in range(25)]  # 2.5 s, 10 a second
    logged = [i for i, v in enumerate(said) if v is not None]
    assert logged == [w + j for w in (0, 10, 20) for j in range(burst)]
    assert sum(v for v in said if v) == 2 * (10 - burst)  # each window's skipped, told at the next window
    assert lim.allow("y", START) == 0  # kinds are apart


def test_decode_bounds_the_items_of_the_message_list_field():
    """The item limit is the codec's: declared by the message (ObjectList.ITEMS), counted
    before building for an expected class, after it otherwise; other messages pass."""
    from common.errors import FieldError
    from common.messages import VehicleState, decode

    for expect in (ObjectList, None):
        with pytest.raises(FieldError) as err:
            decode(objects_list(101), expect=expect, max_items=100)
        text = str(err.value)
        assert err.value.reason == "oversize" and err.value.field == "objects"
        assert "at most 100 items" in text and "got a list of 101 items" in text
        assert len(decode(objects_list(100), expect=expect, max_items=100).objects) == 100
    state = VehicleState(lat_deg=31.0, lon_deg=121.0, heading_deg=0.0, speed_mps=1.0, stamp_ns=START).encode()
    assert decode(state, expect=VehicleState, max_items=0).stamp_ns == START
