"""The Bus contract, the same tests over the in-process bus and over real zenoh
(a router in its own process, clients in this one)."""

from __future__ import annotations

import threading
import time

import pytest

from runtime.bus import VirtualBus, ZenohBus
from runtime.net import free_port
from runtime.runner import EVENTFD, EventInbox
from tests.conftest import wait_for


@pytest.fixture(scope="module")
def router(tmp_path_factory):
    from tests.conftest import Procs

    tmp = tmp_path_factory.mktemp("router")
    pr = Procs(tmp)
    port = free_port()
    ready = tmp / "ready"
    pr.start("router", "--listen", f"tcp/127.0.0.1:{port}", "--ready-file", str(ready))
    wait_for(ready.exists, 30, "the router")
    yield f"tcp/127.0.0.1:{port}"
    pr.stop_all()


@pytest.fixture(params=["virtual", "zenoh"])
def two_buses(request):
    """(publisher side, subscriber side): the same bus twice, or two zenoh sessions."""
    if request.param == "virtual":
        b = VirtualBus()
        yield b, b
        b.close()
    else:
        ep = request.getfixturevalue("router")
        with ZenohBus.connect([ep]) as a, ZenohBus.connect([ep]) as b:
            yield a, b


def test_publish_reaches_matching_subscribers_only(two_buses):
    a, b = two_buses
    got, lock = [], threading.Lock()

    def cb(key, payload):
        with lock:
            got.append((key, payload))

    sub = b.subscribe("vrc/x1/rsu/*/objects", cb)
    wait_for(lambda: (a.publish("vrc/x1/rsu/probe/objects", b"p") or True) and got, 10, "subscription to be active",
             period=0.1)
    for i in range(50):
        a.publish("vrc/x1/rsu/rsu-1/objects", bytes([i]))
        a.publish("vrc/x1/veh/icv-1/state", b"not for this subscriber")
    real = lambda: [(k, p) for k, p in got if "probe" not in k]  # noqa: E731
    wait_for(lambda: len(real()) >= 50, 10, "50 samples")
    assert [p for _, p in real()] == [bytes([i]) for i in range(50)]  # in order, nothing else
    assert {k for k, _ in got} <= {"vrc/x1/rsu/rsu-1/objects", "vrc/x1/rsu/probe/objects"}
    sub.close()
    sub.close()  # closing twice is fine


def test_query_reaches_the_queryable(two_buses):
    a, b = two_buses
    q = a.serve("vrc/x1/map", lambda key: b"the map")
    replies = wait_for(lambda: b.query("vrc/x1/map", timeout_s=1.0), 10, "a reply")
    assert replies == [("vrc/x1/map", b"the map")]
    q.close()


def test_liveliness_appears_and_disappears(two_buses):
    a, b = two_buses
    seen, lock = {}, threading.Lock()

    def cb(key, alive):
        with lock:
            seen[key] = alive

    w = b.watch_alive("vrc/x1/alive/**", cb)
    tok = a.declare_alive("vrc/x1/alive/rsu/rsu-1")
    wait_for(lambda: seen.get("vrc/x1/alive/rsu/rsu-1") is True, 10, "token to appear")
    tok.close()
    wait_for(lambda: seen.get("vrc/x1/alive/rsu/rsu-1") is False, 10, "token to disappear")
    w.close()


def test_a_held_callback_holds_up_only_its_own_subscriber(router):
    """zenoh-python calls each subscriber back on a thread of its own: while one subscriber's
    callback is held (samples queued behind it), another subscriber's samples still arrive
    (docs/architecture.md, "Cores and the runner")."""
    with ZenohBus.connect([router]) as a, ZenohBus.connect([router]) as b:
        release, held = threading.Event(), threading.Event()
        in_slow, arrived_while = [False], []

        def slow(key, payload):
            if payload == b"hold":
                in_slow[0] = True
                held.set()
                release.wait(30)
                in_slow[0] = False

        def fast(key, payload):
            arrived_while.append(in_slow[0])

        b.subscribe("vrc/x1/slow", slow)
        b.subscribe("vrc/x1/fast", fast)
        wait_for(lambda: (a.publish("vrc/x1/fast", b"probe") or True) and arrived_while, 10, "the subscriptions",
                 period=0.1)
        try:
            wait_for(lambda: (a.publish("vrc/x1/slow", b"hold") or True) and held.is_set(), 10, "the held callback",
                     period=0.2)
            for _ in range(100):  # queued behind the held callback
                a.publish("vrc/x1/slow", b"more")
            arrived_while.clear()
            wait_for(lambda: (a.publish("vrc/x1/fast", b"x") or True) and arrived_while, 10,
                     "the other subscriber's sample while the first callback is held", period=0.1)
            assert arrived_while[0] is True  # it came while the slow callback was still held
        finally:
            release.set()


# --------------------------------------------------------------------------- the eventfd hand-over
needs_eventfd = pytest.mark.skipif(not EVENTFD, reason="os.eventfd is Linux only")


@needs_eventfd
def test_event_inbox_wait_returns_at_once_on_what_waits_or_a_pending_wake_and_times_out_else():
    box = EventInbox()
    box.put("a")
    t = time.monotonic()
    box.wait(5.0)  # something waits: at once
    assert box.drain() == ["a"]
    box.wake()  # a wake-up with nothing queued: the next wait ends at once, the one after waits
    box.wait(5.0)
    assert time.monotonic() - t < 1.0
    t = time.monotonic()
    box.wait(0.05)
    assert time.monotonic() - t >= 0.04
    box.wake_at = 3  # batched: fewer entries than that do not end a wait
    box.put(1)
    box.put(2)
    assert not box.pressing()
    box.put(3)
    assert box.pressing()
    box.close()


@needs_eventfd
def test_event_inbox_a_put_from_another_thread_wakes_a_waiting_loop():
    box = EventInbox()
    got = []

    def loop():
        while not got:
            box.wait(5.0)
            got.extend(box.drain())

    th = threading.Thread(target=loop)
    th.start()
    time.sleep(0.05)
    t = time.monotonic()
    box.put("x")
    th.join(5.0)
    assert got == ["x"] and time.monotonic() - t < 1.0
    box.close()
