"""The transport seam. Agents receive a :class:`Bus`; they never build one.

Two implementations:

* :class:`ZenohBus`: a zenoh client session (or peer) connected to a router.
  Callbacks run on zenoh's threads and must only hand the sample over.
* :class:`VirtualBus`: in-process, synchronous delivery, for virtual-time runs and
  unit tests (link delays are applied by the runner in virtual time, not here).

Callbacks get ``(key: str, payload: bytes)``; liveliness watchers get
``(key: str, alive: bool)``; queryable handlers get ``key`` and return bytes or None.
"""

from __future__ import annotations

import functools
import json
import os
import sys
import threading
from collections.abc import Callable
from typing import Protocol

import zenoh

from common.errors import BusError, ConfigError

Callback = Callable[[str, bytes], None]
AliveCallback = Callable[[str, bool], None]
Handler = Callable[[str], "bytes | None"]

DEFAULT_PORT = 7447
# a zenoh config file every client session starts from when no file is given (the secure
# profile's credentials: ``vrc launch --secure`` sets it per child process)
CONFIG_ENV = "VRC_ZENOH_CONFIG"


class Closeable(Protocol):
    def close(self) -> None: ...


class Bus(Protocol):
    def publish(self, key: str, payload: bytes) -> None: ...
    def subscribe(self, keyexpr: str, callback: Callback) -> Closeable: ...
    def serve(self, keyexpr: str, handler: Handler) -> Closeable: ...
    def query(self, keyexpr: str, timeout_s: float = 2.0) -> list[tuple[str, bytes]]: ...
    def declare_alive(self, keyexpr: str) -> Closeable: ...
    def watch_alive(self, keyexpr: str, callback: AliveCallback) -> Closeable: ...
    def close(self) -> None: ...


def check_endpoint(ep: str) -> str:
    """'tcp/HOST:PORT' (also tls/, udp/, quic/); raises ConfigError otherwise."""
    proto, sep, rest = ep.partition("/")
    host, colon, port = rest.rpartition(":")
    port_ok = port.isdigit() and 0 < int(port) < 65536
    if not sep or proto not in ("tcp", "udp", "tls", "quic") or not colon or not host or not port_ok:
        raise ConfigError(f"endpoint {ep!r} is not of the form tcp/HOST:PORT")
    return ep


def client_config(connect: list[str], *, mode: str = "client", listen: list[str] | None = None,
                  config_file: str | None = None, retry_ms: tuple[int, int] = (100, 500)) -> zenoh.Config:
    """A zenoh config for an agent: connect to routers, no multicast scouting, and
    keep retrying (an agent may start before its router). Without ``config_file`` the
    file named by ``$VRC_ZENOH_CONFIG`` (TLS certificates, user/password) is the base."""
    config_file = config_file or os.environ.get(CONFIG_ENV) or None
    try:
        conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    except Exception as exc:
        raise ConfigError(f"zenoh config {config_file!r}: {exc}") from exc
    conf.insert_json5("mode", json.dumps(mode))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in connect]))
        conf.insert_json5("connect/timeout_ms", "-1")
        retry = {"period_init_ms": retry_ms[0], "period_max_ms": retry_ms[1], "period_increase_factor": 2}
        conf.insert_json5("connect/retry", json.dumps(retry))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([check_endpoint(e) for e in listen]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def authenticated(conf: zenoh.Config) -> bool:
    """Whether a session config carries credentials (a client certificate or a user)."""
    try:
        return conf.get_json("transport/link/tls/enable_mtls") == "true" or \
            conf.get_json("transport/auth/usrpwd/user") not in ("null", '""')
    except Exception:
        return False


class _Handle:
    def __init__(self, undeclare: Callable[[], None]):
        self._undeclare = undeclare
        self._closed = False

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self._undeclare()
            except Exception:  # the session may already be closed
                pass


class Stopped(BusError):
    """The session was still waiting for a router when ``stop`` was set (a signal)."""


def open_session(conf: zenoh.Config, stop: threading.Event | None = None) -> zenoh.Session:
    """``zenoh.open(conf)``, from a helper thread while this one waits on it a tenth of a
    second at a time: an agent waits for a router that is not up yet (``connect/timeout_ms``
    -1), and a signal must still reach its handler then. Python runs handlers on the main
    thread only between bytecodes, which a blocking ``open()`` on that thread never
    reaches, so a waiting agent would not stop on SIGTERM. With ``stop`` set while it
    waits: :class:`Stopped` (the helper thread is a daemon and goes with the process)."""
    box: dict = {}

    def target() -> None:
        try:
            box["session"] = zenoh.open(conf)
        except Exception as exc:  # handed to the waiting thread
            box["error"] = exc

    opener = threading.Thread(target=target, name="zenoh-open", daemon=True)
    opener.start()
    while opener.is_alive():
        opener.join(0.1)
        if stop is not None and stop.is_set() and opener.is_alive():
            raise Stopped("stopped while waiting for a zenoh router")
    if "error" in box:
        raise BusError(f"cannot open zenoh session: {box['error']}") from box["error"]
    return box["session"]


def stdout_for_data_only() -> None:
    """For a command whose standard output is data (``--json``): zenoh writes its own log lines
    (Rust's logger, ``RUST_LOG``; a starved host's shared-memory watchdog errors among them) to
    file descriptor 1, which would mix them into the data. Descriptor 1 becomes standard error, and
    ``sys.stdout`` writes to the original output through a copy of it. Call it before the first
    session; once per process."""
    sys.stdout.flush()
    data = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = os.fdopen(data, "w", buffering=1, encoding=sys.stdout.encoding, errors=sys.stdout.errors)


class ZenohBus:
    """A zenoh session behind the Bus protocol. Use as a context manager. With ``stop``
    (an event a signal handler sets), waiting for a router ends when it is set
    (:func:`open_session`)."""

    def __init__(self, conf: zenoh.Config, *, stop: threading.Event | None = None):
        zenoh.init_log_from_env_or("error")
        self.session = open_session(conf, stop)
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()
        # an authenticated session (mutual TLS or user/password) puts without declared publishers:
        # a zenoh 1.10 router's access control lets only the first put of a declared publisher
        # through (its later puts are judged by a cached key prefix and dropped without a word)
        self.declare_publishers = not authenticated(conf)
        self._closed = False

    @classmethod
    def connect(cls, endpoints: list[str], **kw) -> ZenohBus:
        return cls(client_config(endpoints, **kw))

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)  # a key published before: its publisher, without the lock
        if pub is None:
            if not self.declare_publishers:
                self.session.put(key, payload)
                return
            with self._lock:
                pub = self._pubs.get(key)
                if pub is None:
                    pub = self._pubs[key] = self.session.declare_publisher(key)
        pub.put(payload)

    def subscribe(self, keyexpr: str, callback: Callback) -> Closeable:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                callback(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:  # a callback must never raise into zenoh
                pass

        sub = self.session.declare_subscriber(keyexpr, on_sample)
        return _Handle(sub.undeclare)

    def serve(self, keyexpr: str, handler: Handler) -> Closeable:
        def on_query(query: zenoh.Query) -> None:
            try:
                payload = handler(str(query.key_expr))
                if payload is not None:
                    query.reply(keyexpr, payload)
            except Exception:
                pass

        q = self.session.declare_queryable(keyexpr, on_query)
        return _Handle(q.undeclare)

    def query(self, keyexpr: str, timeout_s: float = 2.0) -> list[tuple[str, bytes]]:
        out = []
        for reply in self.session.get(keyexpr, timeout=timeout_s):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return out

    def declare_alive(self, keyexpr: str) -> Closeable:
        tok = self.session.liveliness().declare_token(keyexpr)
        return _Handle(tok.undeclare)

    def watch_alive(self, keyexpr: str, callback: AliveCallback) -> Closeable:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                pass

        sub = self.session.liveliness().declare_subscriber(keyexpr, on_sample, history=True)
        return _Handle(sub.undeclare)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with self._lock:
            pubs, self._pubs = list(self._pubs.values()), {}
        for p in pubs:
            try:
                p.undeclare()
            except Exception:
                pass
        self.session.close()

    def __enter__(self) -> ZenohBus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@functools.lru_cache(maxsize=4096)  # a run uses a handful of keys, each published thousands of times
def _matches(keyexpr: str, key: str) -> bool:
    return zenoh.KeyExpr(keyexpr).intersects(zenoh.KeyExpr(key))


class VirtualBus:
    """In-process bus: ``publish`` calls every matching subscriber at once, in order."""

    def __init__(self):
        self._subs: list[tuple[str, Callback]] = []
        self._serve: list[tuple[str, Handler]] = []
        self._alive: set[str] = set()
        self._watch: list[tuple[str, AliveCallback]] = []
        self._route: dict[str, list[Callback]] = {}  # key -> its subscribers, in order (until they change)
        self.published = 0

    def publish(self, key: str, payload: bytes) -> None:
        self.published += 1
        cbs = self._route.get(key)
        if cbs is None:
            cbs = self._route[key] = [cb for ke, cb in self._subs if _matches(ke, key)]
        for cb in cbs:  # a list of its own: a subscription made or closed meanwhile counts from the next one
            cb(key, payload)

    def heard(self, key: str) -> bool:
        """Whether a publish on ``key`` now would reach a subscriber."""
        cbs = self._route.get(key)
        if cbs is None:
            cbs = self._route[key] = [cb for ke, cb in self._subs if _matches(ke, key)]
        return bool(cbs)

    def unheard(self, key: str) -> None:
        """Count a publish on ``key`` that no subscriber would receive (:meth:`heard` False),
        without its payload: the sender did not build it."""
        self.published += 1

    def subscribe(self, keyexpr: str, callback: Callback) -> Closeable:
        entry = (keyexpr, callback)
        self._subs.append(entry)
        self._route = {}

        def close():
            self._subs.remove(entry)
            self._route = {}

        return _Handle(close)

    def serve(self, keyexpr: str, handler: Handler) -> Closeable:
        entry = (keyexpr, handler)
        self._serve.append(entry)
        return _Handle(lambda: self._serve.remove(entry))

    def query(self, keyexpr: str, timeout_s: float = 2.0) -> list[tuple[str, bytes]]:
        out = []
        for ke, h in list(self._serve):
            if _matches(keyexpr, ke):
                payload = h(ke)
                if payload is not None:
                    out.append((ke, payload))
        return out

    def declare_alive(self, keyexpr: str) -> Closeable:
        self._alive.add(keyexpr)
        for ke, cb in list(self._watch):
            if _matches(ke, keyexpr):
                cb(keyexpr, True)

        def drop():
            self._alive.discard(keyexpr)
            for ke, cb in list(self._watch):
                if _matches(ke, keyexpr):
                    cb(keyexpr, False)

        return _Handle(drop)

    def watch_alive(self, keyexpr: str, callback: AliveCallback) -> Closeable:
        entry = (keyexpr, callback)
        self._watch.append(entry)
        for k in sorted(self._alive):
            if _matches(keyexpr, k):
                callback(k, True)
        return _Handle(lambda: self._watch.remove(entry))

    def close(self) -> None:
        self._subs.clear()
        self._route = {}
        self._serve.clear()
        self._watch.clear()

    def __enter__(self) -> VirtualBus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
