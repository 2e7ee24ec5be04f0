"""Receiver-side link impairment: delay, drop, FIFO, seeded and counted.

A link is what one receiver sees of one sender role (``veh->cloud``, ``cloud->veh``,
``rsu->cloud``, ...). The same code runs in live zenoh runs and in virtual time:
:meth:`Link.admit` takes the receive time and returns the delivery time, or ``None``
when the message is dropped.

Spec syntax (one token per setting)::

    delay=fixed(100ms)  delay=uniform(50ms,500ms)  delay=100ms  delay=50-500ms
    loss=0.05           fifo=true
"""

from __future__ import annotations

import random
import re
from dataclasses import dataclass, field

import numpy as np

from common.errors import ConfigError

_DUR = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*(ns|us|ms|s)?\s*$")
_UNIT_NS = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000}


def parse_duration_ns(text: str, *, default_unit: str = "ms", what: str = "duration") -> int:
    """'100ms', '0.5s', '250' (default unit) -> nanoseconds."""
    m = _DUR.match(str(text))
    if not m:
        raise ConfigError(f"{what}: {text!r} is not a duration like 100ms or 0.5s")
    return int(round(float(m.group(1)) * _UNIT_NS[m.group(2) or default_unit]))


@dataclass(frozen=True)
class LinkSpec:
    """Delay model ``fixed`` (lo_ns) or ``uniform`` (lo_ns..hi_ns), drop probability, FIFO."""

    delay: str = "fixed"
    lo_ns: int = 0
    hi_ns: int = 0
    loss: float = 0.0
    fifo: bool = True

    def __post_init__(self):
        if self.delay not in ("fixed", "uniform"):
            raise ConfigError(f"link delay model {self.delay!r} is not one of fixed, uniform")
        if self.lo_ns < 0 or self.hi_ns < self.lo_ns:
            raise ConfigError(f"link delay range {self.lo_ns}..{self.hi_ns} ns is not valid")
        if not (0.0 <= self.loss <= 1.0):
            raise ConfigError(f"link loss {self.loss} must be within [0, 1]")

    @property
    def is_ideal(self) -> bool:
        return self.hi_ns == 0 and self.loss == 0.0

    def describe(self) -> str:
        d = (f"fixed({self.lo_ns / 1e6:g}ms)" if self.delay == "fixed"
             else f"uniform({self.lo_ns / 1e6:g}ms,{self.hi_ns / 1e6:g}ms)")
        return f"delay={d} loss={self.loss:g}" + ("" if self.fifo else " fifo=false")


def parse_latency(text: str) -> LinkSpec:
    """``--latency`` value: '100ms' (fixed) or '50-500ms' (uniform)."""
    t = str(text).strip()
    if "-" in t:
        a, _, b = t.partition("-")
        unit = re.sub(r"[\d.\s]", "", b) or "ms"
        try:
            lo = parse_duration_ns(a if re.search(r"[a-z]", a) else a + unit, what="--latency")
            hi = parse_duration_ns(b, what="--latency")
        except ConfigError as exc:
            raise ConfigError(f"--latency: {text!r} is not a range like 50-500ms") from exc
        if hi < lo:
            raise ConfigError(f"--latency: range {text!r} goes backwards")
        return LinkSpec("uniform", lo, hi)
    lo = parse_duration_ns(t, what="--latency")
    return LinkSpec("fixed", lo, lo)


def parse_link_spec(text: str) -> LinkSpec:
    """Parse 'delay=uniform(50ms,500ms) loss=0.05 fifo=true'."""
    kw: dict = {}
    for tok in str(text).split():
        name, eq, value = tok.partition("=")
        if not eq:
            raise ConfigError(f"link spec: token {tok!r} is not name=value")
        if name == "delay":
            m = re.match(r"^(fixed|uniform)\((.*)\)$", value)
            if m:
                args = [a for a in m.group(2).split(",") if a.strip()]
                ns = [parse_duration_ns(a, what=f"link spec token {tok!r}") for a in args]
                if m.group(1) == "fixed" and len(ns) == 1:
                    kw.update(delay="fixed", lo_ns=ns[0], hi_ns=ns[0])
                elif m.group(1) == "uniform" and len(ns) == 2:
                    kw.update(delay="uniform", lo_ns=ns[0], hi_ns=ns[1])
                else:
                    raise ConfigError(f"link spec: token {tok!r} has the wrong number of arguments")
            else:
                try:
                    s = parse_latency(value)
                except ConfigError as exc:
                    raise ConfigError(f"link spec: token {tok!r}: expected fixed(D), uniform(A,B), D or A-B "
                                      f"with durations like 100ms") from exc
                kw.update(delay=s.delay, lo_ns=s.lo_ns, hi_ns=s.hi_ns)
        elif name == "loss":
            try:
                kw["loss"] = float(value)
            except ValueError as exc:
                raise ConfigError(f"link spec: token {tok!r}: loss must be a probability") from exc
        elif name == "fifo":
            if value not in ("true", "false"):
                raise ConfigError(f"link spec: token {tok!r}: fifo must be true or false")
            kw["fifo"] = value == "true"
        else:
            raise ConfigError(f"link spec: unknown setting {name!r} in token {tok!r} (delay, loss, fifo)")
        try:
            LinkSpec(**kw)
        except ConfigError as exc:
            raise ConfigError(f"link spec: token {tok!r}: {exc}") from exc
    return LinkSpec(**kw)


@dataclass
class Link:
    """One impaired link at one receiver. Deterministic for a given seed."""

    name: str
    spec: LinkSpec
    seed: int = 0
    offered: int = 0
    delivered: int = 0
    dropped: int = 0
    _delays_ns: list = field(default_factory=list)
    _last_ns: int = 0

    def __post_init__(self):
        self._rng = random.Random(f"{self.seed}:{self.name}")

    def admit(self, recv_ns: int) -> int | None:
        """Delivery time for a message received at ``recv_ns``, or None if dropped."""
        self.offered += 1
        s = self.spec
        if s.loss > 0.0 and self._rng.random() < s.loss:
            self.dropped += 1
            return None
        d = s.lo_ns if s.delay == "fixed" else int(self._rng.uniform(s.lo_ns, s.hi_ns))
        t = recv_ns + d
        if s.fifo:
            t = max(t, self._last_ns)
            self._last_ns = t
        self.delivered += 1
        if len(self._delays_ns) < 100_000:
            self._delays_ns.append(t - recv_ns)
        return t

    def stats(self) -> dict:
        arr = np.asarray(self._delays_ns, dtype=np.float64) / 1e6
        out = {"spec": self.spec.describe(), "offered": self.offered, "delivered": self.delivered, "dropped": self.dropped}
        if len(arr):
            out.update(delay_p50_ms=float(np.percentile(arr, 50)), delay_p99_ms=float(np.percentile(arr, 99)),
                       delay_max_ms=float(arr.max()))
        return out


def sender_role(key: str) -> str:
    """Which role sends on a key: rsu, veh or cloud (health keys: their role chunk)."""
    parts = key.split("/")
    if len(parts) >= 3:
        if parts[2] == "rsu":
            return "rsu"
        if parts[2] == "veh":
            return "cloud" if parts[-1] == "path" else "veh"
        if parts[2] in ("cloud", "map"):
            return "cloud"
        if parts[2] == "health" and len(parts) >= 4:
            return parts[3]
    return "other"


class LinkTable:
    """The links of one receiver, by sender role. Unlisted senders get an ideal link."""

    def __init__(self, receiver_role: str, specs: dict[str, LinkSpec] | None = None, seed: int = 0):
        self.receiver = receiver_role
        self.seed = seed
        self.links: dict[str, Link] = {}
        for name, spec in (specs or {}).items():
            snd, _, rcv = name.partition("->")
            if rcv == receiver_role and not spec.is_ideal:
                self.links[snd] = Link(name, spec, seed)

    def admit(self, key: str, recv_ns: int) -> int | None:
        link = self.links.get(sender_role(key))
        return recv_ns if link is None else link.admit(recv_ns)

    def stats(self) -> dict:
        return {link.name: link.stats() for link in self.links.values()}


def vehicle_cloud_links(latency: LinkSpec | None, drop: float = 0.0, rsu_delay: LinkSpec | None = None) -> dict[str, LinkSpec]:
    """The launcher's link set: the same latency/drop on both vehicle-cloud directions."""
    specs: dict[str, LinkSpec] = {}
    if latency is not None or drop:
        base = latency or LinkSpec()
        s = LinkSpec(base.delay, base.lo_ns, base.hi_ns, drop, base.fifo)
        specs["veh->cloud"] = s
        specs["cloud->veh"] = s
    if rsu_delay is not None:
        specs["rsu->cloud"] = rsu_delay
    return specs
