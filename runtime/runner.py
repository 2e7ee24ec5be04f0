"""Binds an agent core to a bus and a clock.

A *core* is plain Python without I/O (:class:`runtime.core.Core`: its hooks and what
their defaults mean). The runner:

1. subscribes to the core's key expressions; the zenoh callback only appends
   ``(key, payload, recv_ns)`` to a bounded inbox: a core is touched by the agent's loop
   alone, while zenoh-python calls back on a thread per subscriber (docs/architecture.md,
   "Cores and the runner");
2. passes each received message through the receiver's :class:`LinkTable`
   (delay/drop) and, when it is due, decodes and validates it; a rejected message is
   counted by reason and logged, never raised;
3. calls ``core.tick(now_ns)`` at the core's rate and publishes what it returns,
   filling the header (source, per-key seq from 0, sent_ns);
4. declares the agent's liveliness token and publishes Health about once a second.

The same runner drives live runs (:meth:`AgentRunner.run_live`, wall clock, zenoh)
and virtual-time runs (:class:`Simulator`, in-process bus). Virtual time steps at every
arrival and due time. Live, a core that is not event-driven is stepped at its own
instants (ticks, Health) and handed what arrived meanwhile then, each message at the
instant it arrived or its link let it through: the same calls, without a wake-up of
the process per message (live, a wake-up and its pass through the loop cost about as
much CPU as decoding the message it brought).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import heapq
import logging
import math
import operator
import os
import select
import threading
import time
from collections.abc import Callable
from typing import Any

from common import fastwire, keys
from common.clock import Clock, VirtualClock, WallClock
from common.errors import DecodeError
from common.limits import Limits, LogLimiter, RateLimiter
from common.link import LinkTable
from common.messages import Health, Message, PlannedPath, RiskMap, WorldTruth, decode
from common.stats import percentile
from runtime.bus import Bus, Closeable
from runtime.core import Core

log = logging.getLogger("vrc.runner")

DEFAULT_INBOX = 4096
ALIVE, GONE = object(), object()  # liveliness events in the inbox
OVERSIZE = object()  # a payload refused in the callback for its size (not kept)
HEALTH_PERIOD_NS = 1_000_000_000
MAX_WAIT_S = 1.0  # the longest the live loop sleeps: how late it sees a stop that did not wake its inbox
BATCH_WAKE = 16  # batched (live, not event-driven): this many queued entries wake the loop before its next instant


# messages a virtual-time run decodes once for all its receivers (AgentRunner._decode): those that
# several cores receive and only read; and how many recent payloads it keeps
SHARED_DECODES = (WorldTruth, RiskMap, PlannedPath)
SHARED_DECODES_KEPT = 64
MAX_SCHEMAS_KEPT = 1024  # keys whose message class a runner remembers
_UNKNOWN = object()


@functools.cache
def _plain_fields(cls: type) -> bool:
    """Whether ``dataclasses.replace`` of a ``cls`` is its fields copied with some changed: a
    dataclass without ``__post_init__``, slots or fields left out of ``__init__``."""
    return (dataclasses.is_dataclass(cls) and not hasattr(cls, "__post_init__") and not hasattr(cls, "__slots__")
            and all(f.init for f in dataclasses.fields(cls)))


def _with_header(msg: Message, source: str, seq: int, sent_ns: int) -> Message:
    """``dataclasses.replace(msg, source=..., seq=..., sent_ns=...)`` (the same message), made
    without running the frozen class's ``__init__`` where that only copies fields."""
    cls = type(msg)
    if not _plain_fields(cls):
        return dataclasses.replace(msg, source=source, seq=seq, sent_ns=sent_ns)
    new = object.__new__(cls)
    d = new.__dict__
    d.update(msg.__dict__)
    d["source"], d["seq"], d["sent_ns"] = source, seq, sent_ns
    return new


_ENCODERS: dict[type, Callable[[Message], bytes]] = {}  # message class -> what encodes it (_encoder)


def _encoder(cls: type) -> Callable[[Message], bytes]:
    """What ``msg.encode()`` runs for a message of ``cls``: the compiled codec's encoder of the
    class itself where the class encodes as :class:`Message` does (two calls fewer a message),
    else ``msg.encode()`` as it is."""
    if getattr(cls, "encode", None) is Message.encode:
        enc = fastwire.encoder(cls)
        if enc is not None:
            return enc
    return operator.methodcaller("encode")


def _tick_p50(tick_ms) -> float:
    """:func:`common.stats.percentile` (tick_ms, 50) of a runner's tick durations (integer
    nanoseconds / 1e6: never NaN, never -0.0); at once where they are all the same (in virtual
    time every tick takes no time): numpy's interpolation between equal values gives that value."""
    lo = min(tick_ms)
    if lo == max(tick_ms) and (lo != 0.0 or math.copysign(1.0, lo) > 0):
        return float(lo)
    return percentile(tick_ms, 50)


class Inbox:
    """Bounded, thread-safe hand-over from bus callbacks to the agent loop.
    When full, the oldest entry is dropped and counted (``overflow``).

    A put wakes a waiting loop through a plain lock held while nothing new came
    (released by ``put``, taken back by ``wait``): one C-level lock operation on each
    side per message, where a condition variable costs a new lock and a waiter list
    on every wait."""

    def __init__(self, maxlen: int = DEFAULT_INBOX):
        self._q: collections.deque = collections.deque()
        self._maxlen = maxlen
        self._lock = threading.Lock()
        self._wake = threading.Lock()
        self._wake.acquire()  # held: nothing to wake for
        self.wake_at = 1  # a put wakes the loop once this many entries wait (see AgentRunner.batched)
        self.overflow = 0

    def put(self, item: Any) -> None:
        q = self._q
        with self._lock:
            if len(q) >= self._maxlen:
                q.popleft()
                self.overflow += 1
            q.append(item)
            n = len(q)
        if n >= self.wake_at:
            self.wake()

    def wake(self) -> None:
        """End a :meth:`wait` now (or the next one, if none is waiting)."""
        try:
            self._wake.release()
        except RuntimeError:  # released already: a wake-up is pending
            pass

    def drain(self) -> list:
        with self._lock:
            items = list(self._q)
            self._q.clear()
        return items

    def wait(self, timeout_s: float) -> None:
        """Until enough is put (``wake_at``) or it is woken, or ``timeout_s`` passes; at once if
        enough waits already."""
        if len(self._q) >= self.wake_at:  # pressing(), a call fewer
            self._wake.acquire(blocking=False)  # what is queued now is drained next: its wake-up is spent
        elif timeout_s > 0:
            self._wake.acquire(timeout=timeout_s)

    def pressing(self) -> bool:
        """Whether the loop should take what waits now (``wake_at`` entries or more)."""
        return len(self._q) >= self.wake_at

    def __len__(self) -> int:
        return len(self._q)


EVENTFD = hasattr(os, "eventfd") and hasattr(select, "poll")  # Linux


class EventInbox(Inbox):
    """:class:`Inbox` with its wake-up an eventfd (Linux) instead of a lock: the writing
    thread leaves the interpreter for the write, so the woken loop runs at once rather than
    when the callback's thread next lets go (thread to thread, about half the lock's latency
    at p50; ``vrc bench bus --inbox eventfd`` compares the two through a router). The runner
    uses :class:`Inbox`; the bus callbacks only queue, either way."""

    def __init__(self, maxlen: int = DEFAULT_INBOX):
        super().__init__(maxlen)
        self._fd = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
        self._poll = select.poll()
        self._poll.register(self._fd, select.POLLIN)

    def wake(self) -> None:
        os.eventfd_write(self._fd, 1)

    def wait(self, timeout_s: float) -> None:
        if self.pressing():
            self._spend()  # what is queued now is drained next: its wake-up is spent
        elif timeout_s > 0 and self._poll.poll(math.ceil(timeout_s * 1000)):
            self._spend()

    def _spend(self) -> None:
        try:
            os.eventfd_read(self._fd)
        except BlockingIOError:  # no wake-up pending
            pass

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __del__(self) -> None:
        self.close()


class AgentRunner:
    def __init__(self, core: Core, bus: Bus, clock: Clock, links: LinkTable | None = None, *,
                 inbox_size: int = DEFAULT_INBOX, queryables: dict[str, Callable[[int], Message]] | None = None,
                 on_publish: Callable[[str, bytes, int], None] | None = None,
                 io_log: Callable[[str, str, bytes, int], None] | None = None, transit_ns: int = 0,
                 declare_alive: bool = True):
        self.core = core
        self.bus = bus
        self.clock = clock  # (and its reading, _now_ns)
        self.links = links or LinkTable(core.role)
        self.limits: Limits = core.limits or Limits(inbox=inbox_size)
        self.inbox = Inbox(inbox_size if inbox_size != DEFAULT_INBOX else self.limits.inbox)
        self.rate = (RateLimiter(self.limits.rate_hz, self.limits.rate_burst, self.limits.max_publishers)
                     if self.limits.rate_hz > 0 else None)
        self.queryables = queryables or {}
        self._event_driven = bool(core.event_driven)
        # False: the caller holds the agent's liveliness token already (an agent that declared it
        # when it was ready, before it knew t0 and built this runner)
        self.declare_alive = declare_alive
        self.on_publish = on_publish
        # optional I/O log: io_log(direction, key, payload, now_ns) with direction "in" (handed to the core:
        # after the link, decoding and limits), "out" (published), "alive"/"gone" (presence events)
        self.io_log = io_log
        # virtual time only: the sender's processing and the transport before a message can be used
        # (a live message always arrives after the instant it was sent; in virtual time the bus is instant)
        self.transit_ns = int(transit_ns)
        # virtual time (the Simulator sets it): the bus calls back on the simulator's thread, inside the
        # sender's step, so a payload goes to the receiver's link at once instead of waiting in the inbox
        # for a step of the receiver's own: the same link decisions in the same order, one step fewer
        self.direct = False
        # virtual time (the Simulator sets it): payload -> its message, shared by the runners of one
        # simulation, for the classes in SHARED_DECODES (see _decode)
        self.shared_decodes: dict[bytes, Message] | None = None
        self._schemas: dict[str, type | None] = {}  # key -> the message class it carries (_decode)
        # live (run_live sets it for a core that is not event-driven): messages wait in the inbox, and
        # a link's delayed ones in the link queue, for the loop's next instant (a tick, Health, or
        # BATCH_WAKE entries queued) and are handed over then, in order, each at the instant it arrived
        # or fell due (what a step at that instant would have handed over), instead of waking the loop
        # for every one
        self.batched = False
        self._end_ns: int | None = None  # live: the run's end (run_live's until_ns); no step runs past it
        self._pending: list[tuple[int, int, str, bytes, int]] = []  # (due_ns, n, key, payload, recv_ns)
        self._log_limit = LogLimiter()  # rejections are counted each, logged a few a second per reason
        self._n = 0
        self._handles: list[Closeable] = []
        self._seq: dict[str, int] = collections.defaultdict(int)
        self.sent: dict[str, int] = collections.defaultdict(int)
        self.received: dict[str, int] = collections.defaultdict(int)
        self.rejected: dict[str, int] = collections.defaultdict(int)
        self.dropped_by_link = 0
        self._next_tick_ns: int | None = None
        self._next_health_ns: int | None = None
        self.tick_ms: collections.deque = collections.deque(maxlen=1000)
        # how late periodic ticks ran against their schedule, from the core's t0 on (a stalled host
        # shows here: a live run is only a model of virtual time while these stay small)
        self.tick_late_ms_max = 0.0
        self.ticks_late = 0  # ticks later than a quarter of the period

    @property
    def clock(self) -> Clock:
        return self._clock

    @clock.setter
    def clock(self, clock: Clock) -> None:
        self._clock = clock
        # its reading, taken about ten times a message live: a wall clock's is time.time_ns itself
        # (what WallClock.now_ns returns), without a Python call around it
        self._now_ns = time.time_ns if type(clock) is WallClock else clock.now_ns

    # -- lifecycle ---------------------------------------------------------------
    def start(self) -> None:
        for ke in self.core.subscriptions():
            self._handles.append(self.bus.subscribe(ke, self._on_sample))
        for ke, make in self.queryables.items():
            self._handles.append(self.bus.serve(ke, lambda _k, make=make: make(self._now_ns()).encode()))
        if self.core.alive_watch:
            self._handles.append(self.bus.watch_alive(self.core.alive_watch, self._on_alive))
        if self.declare_alive:
            self._handles.append(self.bus.declare_alive(keys.alive(self.core.site, self.core.role, self.core.agent_id)))

    def stop(self) -> None:
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()

    def _on_alive(self, key: str, alive: bool) -> None:
        self.inbox.put((key, ALIVE if alive else GONE, self._now_ns()))

    def _on_sample(self, key: str, payload: bytes) -> None:
        if len(payload) > self.limits.max_payload_bytes:  # not even queued: counted in the loop
            payload = OVERSIZE
        if not self.direct:
            self.inbox.put((key, payload, self._now_ns() + self.transit_ns))
        elif payload is OVERSIZE:
            self.rejected["oversize"] += 1
        else:
            self._schedule(key, payload, self._now_ns() + self.transit_ns)

    # -- one step ----------------------------------------------------------------
    def next_event_ns(self) -> int:
        now = self._now_ns()
        inbox = self.inbox
        if self._next_tick_ns is None or len(inbox._q) >= inbox.wake_at:  # never stepped yet, or something queued
            return now
        t, h = self._next_tick_ns, self._next_health_ns  # the earliest of these that is set, else now
        if h is not None and (t is None or h < t):
            t = h
        if self._pending and not self.batched:  # batched: handed over at the next instant, at their due times
            p = self._pending[0][0]
            if t is None or p < t:
                t = p
        return now if t is None else t

    def due_by(self, now: int) -> bool:
        """``next_event_ns() <= now`` on a clock that reads ``now`` (the Simulator's test, without
        reading the clock)."""
        inbox = self.inbox
        if self._next_tick_ns is None or self._next_tick_ns <= now or len(inbox._q) >= inbox.wake_at:
            return True
        h = self._next_health_ns
        if h is not None and h <= now:
            return True
        pending = self._pending
        return bool(pending) and not self.batched and pending[0][0] <= now

    def step(self) -> None:
        """One turn of the loop: take what the callbacks handed over, hand the core what
        its links let through by now, tick if a tick is due, publish Health if due."""
        now = self._now_ns()
        if self._end_ns is not None and now >= self._end_ns:
            return  # the run ended while the loop turned (a busy host): nothing runs past the end
        if self.batched:
            self._take_inbox_in_time(now)
        else:
            if self.inbox._q:  # (nothing queued: nothing to take; a put meanwhile is taken next step)
                now = self._take_inbox(now)
            if self._pending and self._pending[0][0] <= now:
                now = self._deliver_due(now)
        if self._next_tick_ns is None:  # the first step: the schedules start here
            self._next_tick_ns = self._first_tick(now)
            self._next_health_ns = now + HEALTH_PERIOD_NS
        if now >= self._next_tick_ns or self.core.wants_tick(now):
            self._tick(now)
        elif self._event_driven:  # a tick the core wants by a known instant: due then
            at = self.core.tick_wanted_at(now)
            if at is not None and at < self._next_tick_ns:
                self._next_tick_ns = at
        if now >= self._next_health_ns:
            self._publish_health(now)

    # -- presence, links, delivery -------------------------------------------------
    def _take_inbox(self, now: int) -> int:
        """What the callbacks queued: presence events go to the core now, payloads to the links.
        Returns the time the step goes on at: ``now``, or, where the one payload taken was due at
        once and handed over here, what :meth:`_deliver_due` would have returned for it."""
        items = self.inbox.drain()
        if len(items) == 1 and not self._pending:  # live, event-driven: one message a wake-up, as a rule
            key, payload, recv_ns = items[0]
            if payload is not ALIVE and payload is not GONE and payload is not OVERSIZE:
                times = self.links.deliveries(key, recv_ns)
                if len(times) == 1 and times[0] <= now:
                    # due now and nothing else waits: what the link queue would hand over at once, and
                    # in the same way (its order number taken, then _deliver_due's turn for one payload)
                    self._n += 1
                    tick_at = self._next_tick_ns
                    self._deliver(key, payload, now, recv_ns)
                    if tick_at is not None and now < tick_at <= self._now_ns():
                        return self._now_ns()
                    return now
                self._queue(key, payload, recv_ns, times)
                return now
        for key, payload, recv_ns in items:
            if payload is ALIVE or payload is GONE:
                if self._after_end(recv_ns):
                    continue
                self._presence(key, payload is ALIVE, now)
            elif payload is OVERSIZE:
                self.rejected["oversize"] += 1
            else:
                self._schedule(key, payload, recv_ns)
        return now

    def _after_end(self, recv_ns: int) -> bool:
        """A presence event that came after the live run's end is not the core's: the agents of
        a run stop at the same end, each a moment apart, and a unit that stopped a moment before
        this agent is not a lost unit."""
        return self._end_ns is not None and recv_ns > self._end_ns

    def _take_inbox_in_time(self, until: int) -> None:
        """Batched: what the callbacks queued and what the links let through by ``until``, in
        the order of their instants, each at its own (a presence event after the payloads due
        before it)."""
        for key, payload, recv_ns in self.inbox.drain():
            if payload is ALIVE or payload is GONE:
                if self._after_end(recv_ns):
                    continue
                at = min(recv_ns, until)  # later than until: queued while this step began
                self._deliver_until(at)
                self._presence(key, payload is ALIVE, at)
            elif payload is OVERSIZE:
                self.rejected["oversize"] += 1
            else:
                self._schedule(key, payload, recv_ns)
        self._deliver_until(until)

    def _deliver_until(self, t: int) -> None:
        """Batched: hand over every payload due by ``t``, each at the instant it fell due."""
        pending = self._pending
        while pending and pending[0][0] <= t:
            due, _, key, payload, recv_ns = heapq.heappop(pending)
            self._deliver(key, payload, due, recv_ns)

    def _presence(self, key: str, alive: bool, now: int) -> None:
        """A liveliness token came or went: it bypasses the links and the codec."""
        if self.io_log is not None:
            self.io_log("alive" if alive else "gone", key, b"", now)
        self.core.on_alive(key, alive, now)

    def _schedule(self, key: str, payload: bytes, recv_ns: int) -> None:
        """The receiver's link decides when (and how many times) a payload is handed over."""
        self._queue(key, payload, recv_ns, self.links.deliveries(key, recv_ns))

    def _queue(self, key: str, payload: bytes, recv_ns: int, times: list[int]) -> None:
        """Queue a payload at the delivery times its link gave it (none: dropped by the link)."""
        if not times:
            self.dropped_by_link += 1
        for due in times:
            if len(self._pending) >= self.limits.max_pending:
                self.rejected["link_queue_full"] += 1
                continue
            self._n += 1
            heapq.heappush(self._pending, (due, self._n, key, payload, recv_ns))

    def _deliver_due(self, now: int) -> int:
        """Hand over every payload due by ``now``; returns the time the tick runs at.
        Live, behind a backlog, a tick that falls due meanwhile runs then, with the rest
        of the backlog after it (virtual time's clock stands still in a step)."""
        tick_at = self._next_tick_ns
        pending = self._pending
        while pending and pending[0][0] <= now:
            _, _, key, payload, recv_ns = heapq.heappop(pending)
            self._deliver(key, payload, now, recv_ns)
            if tick_at is not None and now < tick_at <= self._now_ns():
                return self._now_ns()
        return now

    # -- the tick policies -----------------------------------------------------------
    def _tick(self, now: int) -> None:
        """Run the core's tick (due on the schedule or asked for by the core) and publish its output."""
        if now >= self._next_tick_ns:
            self._count_lateness(now)
        clock = self._now_ns
        started = clock()
        for key, msg in self.core.tick(now):
            self.publish(key, msg, now)
        self.tick_ms.append((clock() - started) / 1e6)
        # (_next_tick's event-driven case, a call fewer: an event-driven core ticks at every message)
        self._next_tick_ns = now + int(1.5 * self.core.tick_period_ns) if self._event_driven else self._next_tick(now)

    def _first_tick(self, now: int) -> int:
        """Now, or for a core with ``tick_align_ns`` the next instant of its tick grid
        (a synchronised sensor samples on a shared clock grid, e.g. every 100 ms from t0)."""
        return now if self.core.tick_align_ns is None else self._on_grid(now)

    def _next_tick(self, now: int) -> int:
        """When the tick after one at ``now`` is due. Event-driven: the clock is only the
        fallback, 1.5 periods on. Periodic: the schedule is kept but never caught up by more
        than one period; a core on a grid skips to the grid's next instant (it stays in phase)."""
        period = self.core.tick_period_ns
        if self._event_driven:
            return now + int(1.5 * period)
        late = now - period // 2
        return max(self._next_tick_ns + period, late if self.core.tick_align_ns is None else self._on_grid(late))

    def _on_grid(self, t: int) -> int:
        """The first instant of the core's tick grid at or after ``t``."""
        align, period = self.core.tick_align_ns, self.core.tick_period_ns
        return align + -(-(t - align) // period) * period

    def _count_lateness(self, now: int) -> None:
        """How late a tick due on the schedule runs, once the core's scenario has begun
        (``t0_ns``; a stalled host shows here)."""
        due, start = self._next_tick_ns, self.core.t0_ns
        if start is None or due >= start:
            late = now - due
            self.tick_late_ms_max = max(self.tick_late_ms_max, late / 1e6)
            self.ticks_late += late > self.core.tick_period_ns // 4

    def _deliver(self, key: str, payload: bytes, now: int, recv_ns: int | None = None) -> None:
        """Rate limit, decode and validate one payload, and hand it to the core; a refusal is counted."""
        # before decoding, so a flood costs little; on the time the message arrived, not the time a
        # backlog lets it through (in a backlog, a publisher within its rate would look like a burst)
        if self.rate is not None and not self.rate.allow(key, now if recv_ns is None else recv_ns):
            self.rejected["rate_limited"] += 1
            return
        try:
            msg = self._decode(key, payload)
        except DecodeError as exc:
            self._rejected(key, exc, now)
            return
        if self.io_log is not None:  # what the core gets: after the link, the codec and the limits
            self.io_log("in", key, payload, now)
        try:
            reason = self.core.on_message(key, msg, now)
        except Exception:  # a core bug must not stop the agent: count it, log it
            self.received[key] += 1
            self.rejected["handler_error"] += 1
            log.exception("%s/%s failed to handle %s", self.core.role, self.core.agent_id, key)
            return
        if isinstance(reason, str):  # the core refused it (implausible, out of order, ...)
            self.rejected[reason] += 1
            if self._log_limit.allow(reason, now) is not None:
                log.info("%s/%s refused a message on %s: %s", self.core.role, self.core.agent_id, key, reason)
        else:
            self.received[key] += 1

    def _decode(self, key: str, payload: bytes) -> Message:
        """:func:`common.messages.decode` of a payload for ``key``. In virtual time a payload
        every subscriber of a simulation receives (a world truth goes to each roadside unit, the
        vehicle and the referee) is decoded once: the others get the same message object (a
        frozen dataclass; cores never change a message in place) if it passes their own checks
        (the key's class, their limit on its items), else it is decoded again, so that a refusal
        is the codec's own."""
        expect = self._schemas.get(key, _UNKNOWN)
        if expect is _UNKNOWN:
            expect = self._schemas[key] = keys.schema_for_key(key)
            if len(self._schemas) > MAX_SCHEMAS_KEPT:  # a hostile publisher's many keys do not pile up
                del self._schemas[next(iter(self._schemas))]
        max_items = self.limits.max_objects
        shared = self.shared_decodes
        if shared is None or type(payload) is not bytes:
            return decode(payload, expect=expect, max_items=max_items)
        msg = shared.get(payload)
        if msg is not None and type(msg) is expect and (
                max_items is None or msg.ITEMS is None or len(getattr(msg, msg.ITEMS)) <= max_items):
            return msg
        msg = decode(payload, expect=expect, max_items=max_items)
        if type(msg) in SHARED_DECODES:
            if len(shared) >= SHARED_DECODES_KEPT:
                del shared[next(iter(shared))]
            shared[payload] = msg
        return msg

    def _rejected(self, key: str, exc: DecodeError, now: int) -> None:
        """Count a payload the codec or the limits refused; log a few a second per reason."""
        self.rejected[exc.reason] += 1
        more = self._log_limit.allow(exc.reason, now)
        if more is not None:
            log.warning("%s/%s rejected a message on %s: %s%s", self.core.role, self.core.agent_id, key, exc,
                        f" ({more} more rejected for {exc.reason} since the last one logged)" if more else "")

    # -- output ---------------------------------------------------------------------
    def publish(self, key: str, msg: Message, now: int) -> None:
        seq = self._seq[key]
        msg = _with_header(msg, self.core.agent_id, seq, self._now_ns())
        self._seq[key] = seq + 1
        enc = _ENCODERS.get(type(msg))
        if enc is None:
            enc = _ENCODERS[type(msg)] = _encoder(type(msg))
        payload = enc(msg)
        self.bus.publish(key, payload)
        self.sent[key] += 1
        if self.on_publish is not None:
            self.on_publish(key, payload, now)
        if self.io_log is not None:
            self.io_log("out", key, payload, now)

    def _publish_health(self, now: int) -> None:
        key = keys.health(self.core.site, self.core.role, self.core.agent_id)
        if self.direct and self.on_publish is None and self.io_log is None and not self.bus.heard(key):
            # virtual time, and nothing would receive or record it: counted as sent (its seq taken), not built
            self._seq[key] += 1
            self.sent[key] += 1
            self.bus.unheard(key)
        else:
            self.publish(key, self.health(now), now)
        self._next_health_ns += HEALTH_PERIOD_NS

    def health(self, now: int) -> Health:
        counters = {f"sent:{k}": v for k, v in self.sent.items()}
        counters.update({f"received:{k}": v for k, v in self.received.items()})
        counters.update({f"rejected:{k}": v for k, v in self.rejected.items()})
        counters["inbox_overflow"] = self.inbox.overflow
        counters["link_dropped"] = self.dropped_by_link
        counters.update(self.core.health_counters())
        values = {}
        for name, st in self.links.stats().items():
            for k in ("offered", "delivered", "dropped_loss", "dropped_outage", "duplicated"):
                counters[f"link:{name}:{k}"] = st[k]
            for k in ("delay_p50_ms", "delay_p90_ms", "delay_max_ms"):
                if k in st:
                    values[f"link:{name}:{k}"] = st[k]
        if self.tick_ms:
            values["tick_ms_p50"] = _tick_p50(self.tick_ms)
            values["tick_ms_max"] = max(self.tick_ms)
        values["tick_late_ms_max"] = round(self.tick_late_ms_max, 3)
        stages = getattr(self.core, "stages", None)
        stage_ms = stages.summary_ms(now) if stages is not None else {}
        return Health(role=self.core.role, counters=counters, values=values, stage_ms=stage_ms, stamp_ns=now)

    def counts(self) -> dict:
        return {
            "sent": dict(self.sent),
            "received": dict(self.received),
            "rejected": dict(self.rejected),
            "sent_total": sum(self.sent.values()),
            "received_total": sum(self.received.values()),
            "rejected_total": sum(self.rejected.values()),
            "inbox_overflow": self.inbox.overflow,
            "link_dropped": self.dropped_by_link,
            "links": self.links.stats(),
            "tick_late_ms_max": round(self.tick_late_ms_max, 3),
            "ticks_late": self.ticks_late,
            # each stage of the core's tick over its last second of ticks (empty unless timed: live)
            "stage_ms": stages.summary_ms() if (stages := getattr(self.core, "stages", None)) is not None else {},
        }

    # -- live loop ---------------------------------------------------------------
    def run_live(self, stop: threading.Event, until_ns: int | None = None) -> None:
        """Run on the wall clock until ``stop`` is set or ``until_ns`` passes (whoever sets
        ``stop`` calls ``inbox.wake()`` too, else the loop sees it within ``MAX_WAIT_S``). A core
        that is not event-driven gets its messages batched (``batched``): the same messages at the
        same instants, without a wake-up of the loop for each."""
        self.batched = not self.core.event_driven
        self._end_ns = until_ns
        if self.batched:
            self.inbox.wake_at = BATCH_WAKE
        stages = getattr(self.core, "stages", None)
        if stages is not None and stages.timer is None:  # live: the core's stages are timed (Health shows them)
            stages.timer = time.perf_counter
        self.start()
        try:
            while not stop.is_set():
                now = self._now_ns()
                if until_ns is not None and now >= until_ns:
                    break
                self.step()
                wait_ns = self.next_event_ns() - self._now_ns()
                if until_ns is not None:
                    wait_ns = min(wait_ns, until_ns - self._now_ns())
                if wait_ns > 0:
                    self.inbox.wait(min(wait_ns / 1e9, MAX_WAIT_S))
            if self.batched:  # what arrived before the end and still waits
                end = self._now_ns()
                self._take_inbox_in_time(end if until_ns is None else min(end, until_ns))
        finally:
            self.stop()


class Simulator:
    """Discrete-event run of several runners on one VirtualBus and VirtualClock."""

    def __init__(self, clock: VirtualClock, runners: list[AgentRunner]):
        self.clock = clock
        self.runners = runners

    def run_until(self, t_end_ns: int) -> None:
        shared: dict = {}
        for r in self.runners:
            r.direct = True
            r.shared_decodes = shared
            r.start()
        try:
            runners, clock = self.runners, self.clock
            while True:
                t = min([r.next_event_ns() for r in runners])
                if t > t_end_ns:
                    break
                now = max(t, clock.now_ns())
                clock.advance_to(now)  # and only here: the clock stands still while the runners step
                for r in runners:
                    if r.due_by(now):  # (after those before it stepped: they may have handed it messages)
                        r.step()
        finally:
            for r in self.runners:
                r.stop()
                r.direct = False
                r.shared_decodes = None
