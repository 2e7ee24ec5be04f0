"""Resource limits of an agent's receive path, and the per-publisher rate limiter.

Every limit is counted where it bites (``rejected:<reason>`` in Health and in the
agent summary); nothing is dropped silently. The queues and their policies:

==================  =====================================  ==========================
queue               bound                                  when full
==================  =====================================  ==========================
runner inbox        ``inbox`` entries (4096)               oldest dropped, newest wins
                                                           (``inbox_overflow``)
link delay queue    ``max_pending`` payloads (65,536)      the new payload is dropped
                                                           (``rejected:link_queue_full``)
rate limiter        ``max_publishers`` keys (1024)         least recently seen key forgotten
cloud inputs        ``max_sources`` per kind (256)         a new source is refused
                                                           (``rejected:too_many_sources``)
recorder queue      100,000 samples                        new sample dropped (``queue_dropped``)
==================  =====================================  ==========================

A payload longer than ``max_payload_bytes`` is refused in the bus callback before
it is queued (``rejected:oversize``); an ObjectList with more than ``max_objects``
detections is refused after decoding (``rejected:oversize``). ``rate_hz`` (with a
bucket of ``rate_burst``) limits each publisher key, on the times the messages arrived
(a receiver working off a backlog must not see a well-behaved publisher as a burst);
beyond it a message is refused before decoding (``rejected:rate_limited``).
``rate_hz = 0`` turns the limiter off. An ObjectList payload long enough to hold more
than ``max_objects`` detections is counted before it is decoded, so such a flood costs
a walk over the msgpack structure, not building a thousand detections each time.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

from common.config import Spec, check_fields, from_table

DEFAULT_MAX_PAYLOAD_BYTES = 1024 * 1024
DEFAULT_MAX_OBJECTS = 1000
DEFAULT_INBOX = 4096
DEFAULT_MAX_PENDING = 65_536
DEFAULT_RATE_HZ = 0.0  # off; the cloud turns it on (see cloud_agent.core.DEFAULT_LIMITS)
DEFAULT_RATE_BURST = 20
DEFAULT_MAX_PUBLISHERS = 1024
DEFAULT_MAX_SOURCES = 256


_POSITIVE_INT = Spec("int", lo=1)
_LIMITS_SPECS = {  # Limits' checks (common.config)
    "max_payload_bytes": _POSITIVE_INT, "max_objects": _POSITIVE_INT, "inbox": _POSITIVE_INT,
    "max_pending": _POSITIVE_INT, "rate_hz": Spec("float", lo=0.0, unit="Hz"), "rate_burst": _POSITIVE_INT,
    "max_publishers": _POSITIVE_INT, "max_sources": _POSITIVE_INT,
}


@dataclass(frozen=True)
class Limits:
    max_payload_bytes: int = DEFAULT_MAX_PAYLOAD_BYTES
    max_objects: int = DEFAULT_MAX_OBJECTS
    inbox: int = DEFAULT_INBOX
    max_pending: int = DEFAULT_MAX_PENDING
    rate_hz: float = DEFAULT_RATE_HZ  # per publisher key; 0 = no limit
    rate_burst: int = DEFAULT_RATE_BURST
    max_publishers: int = DEFAULT_MAX_PUBLISHERS
    max_sources: int = DEFAULT_MAX_SOURCES

    def __post_init__(self):
        check_fields(self, "limits", _LIMITS_SPECS)

    @classmethod
    def from_dict(cls, d, where: str = "limits", base: Limits | None = None) -> Limits:
        """Build from a TOML table; keys not given keep ``base``'s values."""
        if base is not None and isinstance(d, dict):
            d = {**{k: getattr(base, k) for k in cls.__dataclass_fields__}, **d}
        return from_table(cls, d, where)


class RateLimiter:
    """A token bucket per key (``rate_hz`` tokens a second, at most ``burst``),
    in the caller's time (``now_ns``), for at most ``max_keys`` keys (LRU)."""

    def __init__(self, rate_hz: float, burst: int, max_keys: int = DEFAULT_MAX_PUBLISHERS):
        self.rate = rate_hz / 1e9
        self.burst = float(burst)
        self.max_keys = max_keys
        self._b: collections.OrderedDict[str, list[float]] = collections.OrderedDict()  # key -> [tokens, t_ns]
        self.forgotten = 0

    def allow(self, key: str, now_ns: int) -> bool:
        b = self._b.get(key)
        if b is None:
            if len(self._b) >= self.max_keys:
                self._b.popitem(last=False)
                self.forgotten += 1
            b = self._b[key] = [self.burst, now_ns]
        else:
            self._b.move_to_end(key)
            b[0] = min(self.burst, b[0] + max(0, now_ns - b[1]) * self.rate)
            b[1] = now_ns
        if b[0] >= 1.0:
            b[0] -= 1.0
            return True
        return False


class LogLimiter:
    """Which of many like events to log: per kind, the first ``burst`` in each
    ``period_ns`` window; the rest are only counted (a flood of bad messages must not
    turn into a flood of log lines, which costs more than refusing them).

    :meth:`allow` returns None (do not log) or how many of that kind went unlogged
    since the last one logged."""

    def __init__(self, burst: int = 5, period_ns: int = 1_000_000_000):
        self.burst = burst
        self.period_ns = period_ns
        self._w: dict[str, list[int]] = {}  # kind -> [window start, logged in window, skipped since]

    def allow(self, kind: str, now_ns: int) -> int | None:
        w = self._w.get(kind)
        if w is None or now_ns - w[0] >= self.period_ns or now_ns < w[0]:
            skipped = 0 if w is None else w[2]
            self._w[kind] = [now_ns, 1, 0]
            return skipped
        if w[1] < self.burst:
            w[1] += 1
            skipped, w[2] = w[2], 0
            return skipped
        w[2] += 1
        return None
