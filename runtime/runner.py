"""Binds an agent core to a bus and a clock.

A *core* is plain Python without I/O (see ``Core``). The runner:

1. subscribes to the core's key expressions; the zenoh callback only appends
   ``(key, payload, recv_ns)`` to a bounded inbox (one slow zenoh callback stalls
   the whole session; docs/architecture.md, "Cores and the runner");
2. passes each received message through the receiver's :class:`LinkTable`
   (delay/drop) and, when it is due, decodes and validates it; a rejected message is
   counted by reason and logged, never raised;
3. calls ``core.tick(now_ns)`` at the core's rate and publishes what it returns,
   filling the header (source, per-key seq from 0, sent_ns);
4. declares the agent's liveliness token and publishes Health about once a second.

The same runner drives live runs (:meth:`AgentRunner.run_live`, wall clock, zenoh)
and virtual-time runs (:class:`Simulator`, in-process bus).
"""

from __future__ import annotations

import collections
import dataclasses
import heapq
import logging
import threading
from collections.abc import Callable
from typing import Any, Protocol

import msgpack

from common import keys
from runtime.bus import Bus, Closeable
from common.clock import Clock, VirtualClock
from common.errors import DecodeError
from common.limits import Limits, LogLimiter, RateLimiter
from common.link import LinkTable
from common.messages import DetectedObject, Health, Message, ObjectList, decode
from common.stats import percentile

log = logging.getLogger("vrc.runner")

DEFAULT_INBOX = 4096
ALIVE, GONE = object(), object()  # liveliness events in the inbox
OVERSIZE = object()  # a payload refused in the callback for its size (not kept)
HEALTH_PERIOD_NS = 1_000_000_000


class Core(Protocol):
    role: str
    agent_id: str
    site: str
    tick_period_ns: int

    def subscriptions(self) -> list[str]: ...
    # optional: ``alive_watch`` (a key expression) and ``on_alive(key, alive, now_ns)``;
    # ``wants_tick(now_ns) -> bool`` for a core that ticks on events as well as on time;
    # ``tick_align_ns``: tick on the grid align + k * period instead of from the first step;
    # ``event_driven``: with wants_tick, the periodic tick is a fallback 1.5 periods after the last
    # ``limits``: a common.limits.Limits for its receive path (sizes, queues, rate per publisher);
    # ``on_message`` may return a reason string: the message is refused and counted as rejected:<reason>;
    # ``health_counters() -> dict[str, int]``: more counters for Health (e.g. marked detections)
    def on_message(self, key: str, msg: Message, now_ns: int) -> None: ...
    def tick(self, now_ns: int) -> list[tuple[str, Message]]: ...
    def summary(self) -> dict: ...


def _min_wire_bytes(cls: type) -> int:
    """The fewest msgpack bytes one ``cls`` map can take: its required keys, each with a one-byte value."""
    names = [f.name for f in dataclasses.fields(cls)
             if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    return 1 + sum(2 + len(n.encode()) for n in names)


def _refuse_too_many_objects(payload: bytes, max_objects: int) -> None:
    """Raise the ``oversize`` DecodeError of an ObjectList with more than ``max_objects``
    detections, found by walking the msgpack structure without building it (a few
    hundred microseconds for a thousand detections, where the decoder takes
    milliseconds to build and check them); anything else wrong with the payload is
    left to the decoder to name."""
    try:
        u = msgpack.Unpacker(raw=False, strict_map_key=True, max_buffer_size=max(len(payload), 1))
        u.feed(payload)
        head: dict = {}
        count = -1
        for _ in range(u.read_map_header()):
            name = u.unpack()
            if name == "objects" and count < 0:
                try:
                    count = u.read_array_header()
                except msgpack.UnpackValueError:
                    return  # not a list: the decoder's wrong_type
                for _ in range(count):
                    u.skip()
            elif name in ("schema", "v"):
                head[name] = u.unpack()
            else:
                u.skip()
    except Exception:  # not msgpack, not a map, cut short: the decoder says what
        return
    if head.get("schema") == ObjectList.SCHEMA and head.get("v") == ObjectList.VERSION and count > max_objects:
        raise DecodeError(f"{count} objects exceed {max_objects}", field="objects", reason="oversize")


class Inbox:
    """Bounded, thread-safe hand-over from bus callbacks to the agent loop.
    When full, the oldest entry is dropped and counted (``overflow``)."""

    def __init__(self, maxlen: int = DEFAULT_INBOX):
        self._q: collections.deque = collections.deque()
        self._maxlen = maxlen
        self._cv = threading.Condition()
        self.overflow = 0

    def put(self, item: Any) -> None:
        with self._cv:
            if len(self._q) >= self._maxlen:
                self._q.popleft()
                self.overflow += 1
            self._q.append(item)
            self._cv.notify()

    def drain(self) -> list:
        with self._cv:
            items = list(self._q)
            self._q.clear()
        return items

    def wait(self, timeout_s: float) -> None:
        with self._cv:
            if not self._q and timeout_s > 0:
                self._cv.wait(timeout_s)

    def __len__(self) -> int:
        return len(self._q)


class AgentRunner:
    def __init__(self, core: Core, bus: Bus, clock: Clock, links: LinkTable | None = None, *,
                 inbox_size: int = DEFAULT_INBOX, queryables: dict[str, Callable[[int], Message]] | None = None,
                 on_publish: Callable[[str, bytes, int], None] | None = None,
                 io_log: Callable[[str, str, bytes, int], None] | None = None, transit_ns: int = 0,
                 declare_alive: bool = True):
        self.core = core
        self.bus = bus
        self.clock = clock
        self.links = links or LinkTable(core.role)
        self.limits: Limits = getattr(core, "limits", None) or Limits(inbox=inbox_size)
        self.inbox = Inbox(inbox_size if inbox_size != DEFAULT_INBOX else self.limits.inbox)
        self.rate = (RateLimiter(self.limits.rate_hz, self.limits.rate_burst, self.limits.max_publishers)
                     if self.limits.rate_hz > 0 else None)
        self.queryables = queryables or {}
        # the core's optional event hooks, looked up once rather than on every step (a core has them or not)
        self._wants_tick = getattr(core, "wants_tick", None)
        self._event_driven = bool(self._wants_tick) and getattr(core, "event_driven", False)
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
        self._pending: list[tuple[int, int, str, bytes, int]] = []  # (due_ns, n, key, payload, recv_ns)
        self._log_limit = LogLimiter()  # rejections are counted each, logged a few a second per reason
        self._objects_bound = self.limits.max_objects * _min_wire_bytes(DetectedObject)  # payload bytes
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

    # -- lifecycle ---------------------------------------------------------------
    def start(self) -> None:
        for ke in self.core.subscriptions():
            self._handles.append(self.bus.subscribe(ke, self._on_sample))
        for ke, make in self.queryables.items():
            self._handles.append(self.bus.serve(ke, lambda _k, make=make: make(self.clock.now_ns()).encode()))
        watch = getattr(self.core, "alive_watch", None)  # optional: a core that wants presence events
        if watch:
            self._handles.append(self.bus.watch_alive(watch, self._on_alive))
        if self.declare_alive:
            self._handles.append(self.bus.declare_alive(keys.alive(self.core.site, self.core.role, self.core.agent_id)))

    def stop(self) -> None:
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()

    def _on_alive(self, key: str, alive: bool) -> None:
        self.inbox.put((key, ALIVE if alive else GONE, self.clock.now_ns()))

    def _on_sample(self, key: str, payload: bytes) -> None:
        if len(payload) > self.limits.max_payload_bytes:  # not even queued: counted in the loop
            payload = OVERSIZE
        self.inbox.put((key, payload, self.clock.now_ns() + self.transit_ns))

    # -- one step ----------------------------------------------------------------
    def next_event_ns(self) -> int:
        now = self.clock.now_ns()
        if len(self.inbox):
            return now
        t, h = self._next_tick_ns, self._next_health_ns  # the earliest of these that is set, else now
        if h is not None and (t is None or h < t):
            t = h
        if self._pending:
            p = self._pending[0][0]
            if t is None or p < t:
                t = p
        return now if t is None else t

    def step(self) -> None:
        now = self.clock.now_ns()
        for key, payload, recv_ns in self.inbox.drain():
            if payload is ALIVE or payload is GONE:  # presence events bypass the links and the codec
                if self.io_log is not None:
                    self.io_log("alive" if payload is ALIVE else "gone", key, b"", now)
                self.core.on_alive(key, payload is ALIVE, now)
                continue
            if payload is OVERSIZE:
                self.rejected["oversize"] += 1
                continue
            times = self.links.deliveries(key, recv_ns)
            if not times:
                self.dropped_by_link += 1
            for due in times:
                if len(self._pending) >= self.limits.max_pending:
                    self.rejected["link_queue_full"] += 1
                    continue
                self._n += 1
                heapq.heappush(self._pending, (due, self._n, key, payload, recv_ns))
        tick_at = self._next_tick_ns
        while self._pending and self._pending[0][0] <= now:
            _, _, key, payload, recv_ns = heapq.heappop(self._pending)
            self._deliver(key, payload, now, recv_ns)
            if tick_at is not None and now < tick_at <= self.clock.now_ns():
                # live, behind a backlog: the tick that fell due meanwhile runs now, the rest of the
                # backlog after it (virtual time never gets here: its clock stands still in a step)
                now = self.clock.now_ns()
                break
        if self._next_tick_ns is None:
            self._next_tick_ns = self._first_tick(now)
            self._next_health_ns = now + HEALTH_PERIOD_NS
        event = False
        if now < self._next_tick_ns:
            wants = self._wants_tick  # optional: an event-driven core
            event = bool(wants and wants(now))
        if now >= self._next_tick_ns or event:
            start = getattr(self.core, "t0_ns", None)
            if now >= self._next_tick_ns and (start is None or self._next_tick_ns >= start):
                late = now - self._next_tick_ns
                self.tick_late_ms_max = max(self.tick_late_ms_max, late / 1e6)
                self.ticks_late += late > self.core.tick_period_ns // 4
            t0 = self.clock.now_ns()
            out = self.core.tick(now)
            for key, msg in out:
                self.publish(key, msg, now)
            self.tick_ms.append((self.clock.now_ns() - t0) / 1e6)
            if self._event_driven:
                # event-driven: the clock is only the fallback, later than the next event is due
                self._next_tick_ns = now + int(1.5 * self.core.tick_period_ns)
            else:  # keep the schedule, but never try to catch up more than one period
                period = self.core.tick_period_ns
                late = now - period // 2
                # after a stall, a core on a grid skips to its grid's next instant: it stays in phase
                self._next_tick_ns = max(self._next_tick_ns + period,
                                         late if getattr(self.core, "tick_align_ns", None) is None
                                         else self._on_grid(late))
        if now >= self._next_health_ns:
            self.publish(keys.health(self.core.site, self.core.role, self.core.agent_id), self.health(now), now)
            self._next_health_ns += HEALTH_PERIOD_NS

    def _first_tick(self, now: int) -> int:
        """Now, or for a core with ``tick_align_ns`` the next instant of its tick grid
        (a synchronised sensor samples on a shared clock grid, e.g. every 100 ms from t0)."""
        return now if getattr(self.core, "tick_align_ns", None) is None else self._on_grid(now)

    def _on_grid(self, t: int) -> int:
        """The first instant of the core's tick grid at or after ``t``."""
        align, period = self.core.tick_align_ns, self.core.tick_period_ns
        return align + -(-(t - align) // period) * period

    def _deliver(self, key: str, payload: bytes, now: int, recv_ns: int | None = None) -> None:
        # before decoding, so a flood costs little; on the time the message arrived, not the time a
        # backlog lets it through (in a backlog, a publisher within its rate would look like a burst)
        if self.rate is not None and not self.rate.allow(key, now if recv_ns is None else recv_ns):
            self.rejected["rate_limited"] += 1
            return
        expect = keys.schema_for_key(key)
        try:
            if expect is ObjectList and len(payload) > self._objects_bound:
                _refuse_too_many_objects(payload, self.limits.max_objects)  # before building any of them
            msg = decode(payload, expect=expect)
            objects = getattr(msg, "objects", None)
            if objects is not None and len(objects) > self.limits.max_objects:
                raise DecodeError(f"{len(objects)} objects exceed {self.limits.max_objects}", field="objects",
                                  reason="oversize")
        except DecodeError as exc:
            self.rejected[exc.reason] += 1
            more = self._log_limit.allow(exc.reason, now)
            if more is not None:
                log.warning("%s/%s rejected a message on %s: %s%s", self.core.role, self.core.agent_id, key, exc,
                            f" ({more} more rejected for {exc.reason} since the last one logged)" if more else "")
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

    def publish(self, key: str, msg: Message, now: int) -> None:
        msg = dataclasses.replace(msg, source=self.core.agent_id, seq=self._seq[key], sent_ns=self.clock.now_ns())
        self._seq[key] += 1
        payload = msg.encode()
        self.bus.publish(key, payload)
        self.sent[key] += 1
        if self.on_publish is not None:
            self.on_publish(key, payload, now)
        if self.io_log is not None:
            self.io_log("out", key, payload, now)

    def health(self, now: int) -> Health:
        counters = {f"sent:{k}": v for k, v in self.sent.items()}
        counters.update({f"received:{k}": v for k, v in self.received.items()})
        counters.update({f"rejected:{k}": v for k, v in self.rejected.items()})
        counters["inbox_overflow"] = self.inbox.overflow
        counters["link_dropped"] = self.dropped_by_link
        extra = getattr(self.core, "health_counters", None)
        if extra is not None:
            counters.update(extra())
        values = {}
        for name, st in self.links.stats().items():
            for k in ("offered", "delivered", "dropped_loss", "dropped_outage", "duplicated"):
                counters[f"link:{name}:{k}"] = st[k]
            for k in ("delay_p50_ms", "delay_p90_ms", "delay_max_ms"):
                if k in st:
                    values[f"link:{name}:{k}"] = st[k]
        if self.tick_ms:
            values["tick_ms_p50"] = percentile(self.tick_ms, 50)
            values["tick_ms_max"] = max(self.tick_ms)
        values["tick_late_ms_max"] = round(self.tick_late_ms_max, 3)
        return Health(role=self.core.role, counters=counters, values=values, stamp_ns=now)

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
        }

    # -- live loop ---------------------------------------------------------------
    def run_live(self, stop: threading.Event, until_ns: int | None = None) -> None:
        """Run on the wall clock until ``stop`` is set or ``until_ns`` passes."""
        self.start()
        try:
            while not stop.is_set():
                now = self.clock.now_ns()
                if until_ns is not None and now >= until_ns:
                    break
                self.step()
                wait_ns = self.next_event_ns() - self.clock.now_ns()
                if until_ns is not None:
                    wait_ns = min(wait_ns, until_ns - self.clock.now_ns())
                if wait_ns > 0:
                    self.inbox.wait(min(wait_ns / 1e9, 0.1))
        finally:
            self.stop()


class Simulator:
    """Discrete-event run of several runners on one VirtualBus and VirtualClock."""

    def __init__(self, clock: VirtualClock, runners: list[AgentRunner]):
        self.clock = clock
        self.runners = runners

    def run_until(self, t_end_ns: int) -> None:
        for r in self.runners:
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
                    if r.next_event_ns() <= now:
                        r.step()
        finally:
            for r in self.runners:
                r.stop()
