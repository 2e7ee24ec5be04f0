"""Receiver-side link impairment: delay, loss, outages, duplication, reordering;
seeded and counted.

A link is what one receiver sees of one sender role (``veh->cloud``, ``cloud->veh``,
``rsu->cloud``, ...). The same code runs in live zenoh runs and in virtual time:
:meth:`Link.deliveries` takes the receive time and returns the delivery times (none
when the message is lost, two when it is duplicated).

Models
------
Delay (``lo_ns``/``hi_ns`` mean different things per model):

=========  ==========================  ============================================
``fixed``  ``fixed(D)``                always D (lo = hi = D)
``uniform`` ``uniform(A,B)``           uniform on [A, B] (lo = A, hi = B)
``normal`` ``normal(M,S)``             normal, mean M, sd S, truncated at 0 (lo = M, hi = S)
``gamma``  ``gamma(MIN,MEAN)``         MIN + Gamma(shape 2, scale (MEAN-MIN)/2), mean MEAN;
                                       Eclipse MOSAIC's GammaRandomDelay (lo = MIN, hi = MEAN)
=========  ==========================  ============================================

``corr=C`` correlates each delay with the previous one as netem does: the uniform
random number that drives the model is ``(1-C)*u + C*previous``. (As in netem, this
also narrows the spread of the delays; the mean stays.)

Loss: ``loss=P`` independent; ``loss=ge(p,r[,loss_bad[,loss_good]])`` Gilbert-Elliott
(p: good->bad, r: bad->good per message; loss probability in each state, defaults 1
and 0); ``outage=8s-11s[,15s-16s]`` windows of scenario time in which the link
carries nothing. ``dup=P`` delivers a second copy (its own delay). ``fifo=false``
lets later messages overtake earlier ones; by default a link is FIFO.

Spec syntax, one token per setting::

    delay=uniform(50ms,500ms) corr=0.25 loss=ge(0.05,0.5) outage=8s-11s dup=0.01 fifo=true

Between sites
-------------
On a corridor of sites a message may also cross the backbone, from one site to another: the
link ``site->ROLE`` (sender :data:`SITE`) applies, after the sender role's own link, to every
message the receiver's core says came from another site than the one it is in
(``Core.crossed``): a vehicle's from a site it is not in, a cloud's from a vehicle in
another site. ``vrc launch --site-latency 50ms`` is ``site->veh`` and ``site->cloud`` with
that fixed delay.
"""

from __future__ import annotations

import dataclasses
import math
import random
import re
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from common.config import Spec, check_fields, fail
from common.errors import ConfigError
from common.keys import sender_role  # a receiver's link is picked by the sender's role
from common.stats import percentile_sorted

SITE = "site"  # the sender of a site link: whatever crossed the backbone from another site
KEPT_DELAYS = 100_000  # a link's delay percentiles are over its first this many deliveries
_DUR = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*(ns|us|ms|s)?\s*$")
_UNIT_NS = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000}
_STD_NORMAL = statistics.NormalDist()


def _gammaincinv():
    """scipy.special.gammaincinv, imported only where the gamma delay model is used: scipy.special alone
    adds about half a second to an agent's start-up on a slow host."""
    from scipy.special import gammaincinv

    return gammaincinv


# --------------------------------------------------------------------------- delay models
@dataclass(frozen=True)
class DelayModel:
    """One delay model of a spec's ``delay=NAME(A[,B])``: ``arity`` durations (1: lo = hi = A; 2: lo = A,
    hi = B), and ``draw(u, lo_ns, hi_ns)``, the delay [ns] for the uniform random number ``u`` in [0, 1)
    (already correlated by ``corr``). ``random=False``: no random number is drawn (u is 0). ``order``: the
    error's wording when hi < lo is invalid (None: any order). ``prepare``: called when a link is set up."""

    arity: int
    draw: Callable[[float, int, int], int]
    random: bool = True
    order: str | None = None
    prepare: Callable[[], object] | None = None


def _normal_ns(u: float, mu: int, sd: int) -> int:
    if sd == 0:
        return mu
    p0 = _STD_NORMAL.cdf(-mu / sd)  # inverse transform of the normal truncated at 0
    q = min(max(p0 + u * (1.0 - p0), 1e-12), 1.0 - 1e-12)
    return max(0, int(mu + sd * _STD_NORMAL.inv_cdf(q)))


def _gamma_ns(u: float, lo: int, hi: int) -> int:
    scale = (hi - lo) / 2.0  # shape 2, so the mean is MIN + 2 * scale
    return int(lo + scale * float(_gammaincinv()(2.0, min(u, 1.0 - 1e-12))))


# name -> model; a new model is one entry here (docs/extending.md, "A new impairment model")
DELAY_MODELS: dict[str, DelayModel] = {
    "fixed": DelayModel(1, lambda u, lo, hi: lo, random=False, order="delay"),
    "uniform": DelayModel(2, lambda u, lo, hi: int(lo + u * (hi - lo)), order="range"),
    "normal": DelayModel(2, _normal_ns),
    "gamma": DelayModel(2, _gamma_ns, order="mean below its minimum", prepare=_gammaincinv),
}


def parse_duration_ns(text: str, *, default_unit: str = "ms", what: str = "duration") -> int:
    """'100ms', '0.5s', '250' (default unit) -> nanoseconds."""
    m = _DUR.match(str(text))
    if not m:
        raise ConfigError(f"{what}: {text!r} is not a duration like 100ms or 0.5s")
    return int(round(float(m.group(1)) * _UNIT_NS[m.group(2) or default_unit]))


def _prob(v: float) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and 0.0 <= v <= 1.0


_PROB = Spec("float", lo=0.0, hi=1.0)
_LINK_SPECS = {  # LinkSpec's checks (common.config) besides its model's; corr 1 would repeat the first delay forever
    "lo_ns": Spec("int", lo=0, unit="ns"), "hi_ns": Spec("int", lo=0, unit="ns"),
    "loss": _PROB, "fifo": Spec("bool"), "corr": Spec("float", lo=0.0, hi=1.0, hi_open=True), "dup": _PROB,
}


@dataclass(frozen=True)
class LinkSpec:
    """One link's impairment (see the module docstring for the models)."""

    delay: str = "fixed"
    lo_ns: int = 0
    hi_ns: int = 0
    loss: float = 0.0
    fifo: bool = True
    corr: float = 0.0
    ge: tuple[float, float, float, float] | None = None  # (p, r, loss_bad, loss_good)
    outages: tuple[tuple[float, float], ...] = ()  # scenario seconds [start, end)
    dup: float = 0.0

    def __post_init__(self):
        model = DELAY_MODELS.get(self.delay) if isinstance(self.delay, str) else None
        if model is None:  # the registry as it is now: a model added to it is known at once
            fail("link.delay", f"one of {', '.join(DELAY_MODELS)}", self.delay)
        check_fields(self, "link", _LINK_SPECS)
        if model.order is not None and self.hi_ns < self.lo_ns:
            fail("link.hi_ns", f"hi_ns >= lo_ns for the {self.delay} model",
                 got=f"the {model.order} {self.lo_ns / 1e6:g}..{self.hi_ns / 1e6:g} ms")
        if self.ge is not None and (len(self.ge) != 4 or not all(_prob(v) for v in self.ge)):
            fail("link.ge", "probabilities (p, r, loss_bad, loss_good) in [0, 1]", self.ge)
        for a, b in self.outages:
            if not (0 <= a < b):
                fail("link.outages", "windows that start at or after 0 s and end after they start",
                     got=f"{a:g}s-{b:g}s")

    @property
    def is_ideal(self) -> bool:
        return (self.hi_ns == 0 and self.lo_ns == 0 and self.loss == 0.0 and self.ge is None
                and not self.outages and self.dup == 0.0)

    def describe(self) -> str:
        ms = lambda ns: f"{ns / 1e6:g}ms"  # noqa: E731
        args = (self.lo_ns,) if DELAY_MODELS[self.delay].arity == 1 else (self.lo_ns, self.hi_ns)
        parts = [f"delay={self.delay}(" + ",".join(ms(a) for a in args) + ")"]
        if self.corr:
            parts.append(f"corr={self.corr:g}")
        if self.ge is not None:
            parts.append("loss=ge(" + ",".join(f"{v:g}" for v in self.ge) + ")")
        else:
            parts.append(f"loss={self.loss:g}")
        if self.outages:
            parts.append("outage=" + ",".join(f"{a:g}s-{b:g}s" for a, b in self.outages))
        if self.dup:
            parts.append(f"dup={self.dup:g}")
        if not self.fifo:
            parts.append("fifo=false")
        return " ".join(parts)


# --------------------------------------------------------------------------- parsing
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


def _call(value: str, tok: str) -> tuple[str, list[str]] | None:
    m = re.match(r"^([a-z]+)\((.*)\)$", value)
    if not m:
        return None
    return m.group(1), [a.strip() for a in m.group(2).split(",") if a.strip()]


def _number(text: str, tok: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError as exc:
        raise ConfigError(f"link spec: token {tok!r}: {what} {text!r} is not a number") from exc
    if not math.isfinite(v):
        raise ConfigError(f"link spec: token {tok!r}: {what} must be finite")
    return v


def parse_outages(text: str, where: str) -> tuple[tuple[float, float], ...]:
    """'8s-11s,15s-16.5s' -> ((8.0, 11.0), (15.0, 16.5)) scenario seconds."""
    out = []
    for part in str(text).split(","):
        a, sep, b = part.strip().partition("-")
        if not sep:
            raise ConfigError(f"{where}: {part.strip()!r} is not a window like 8s-11s")
        lo = parse_duration_ns(a, default_unit="s", what=where) / 1e9
        hi = parse_duration_ns(b, default_unit="s", what=where) / 1e9
        if hi <= lo:
            raise ConfigError(f"{where}: window {part.strip()!r} ends before it starts")
        out.append((lo, hi))
    return tuple(out)


def _parse_delay(value: str, tok: str) -> dict:
    call = _call(value, tok)
    if call is None:
        try:
            s = parse_latency(value)
        except ConfigError as exc:
            raise ConfigError(f"link spec: token {tok!r}: expected fixed(D), uniform(A,B), normal(M,S), "
                              f"gamma(MIN,MEAN), D or A-B with durations like 100ms") from exc
        return dict(delay=s.delay, lo_ns=s.lo_ns, hi_ns=s.hi_ns)
    name, args = call
    model = DELAY_MODELS.get(name)
    if model is None:
        raise ConfigError(f"link spec: token {tok!r}: unknown delay model {name!r} ({', '.join(DELAY_MODELS)})")
    if len(args) != model.arity:
        raise ConfigError(f"link spec: token {tok!r}: {name} takes {model.arity} duration(s)")
    ns = [parse_duration_ns(a, what=f"link spec token {tok!r}") for a in args]
    return dict(delay=name, lo_ns=ns[0], hi_ns=ns[-1])


def _parse_loss(value: str, tok: str) -> dict:
    call = _call(value, tok)
    if call is None:
        return dict(loss=_number(value, tok, "loss"), ge=None)
    name, args = call
    if name != "ge" or not 2 <= len(args) <= 4:
        raise ConfigError(f"link spec: token {tok!r}: expected a probability or ge(p,r[,loss_bad[,loss_good]])")
    v = [_number(a, tok, "ge argument") for a in args] + [1.0, 0.0][len(args) - 2:]
    return dict(ge=tuple(v), loss=0.0)


def parse_link_spec(text: str) -> LinkSpec:
    """Parse 'delay=uniform(50ms,500ms) loss=ge(0.05,0.5) outage=8s-11s fifo=true'."""
    kw: dict = {}
    for tok in str(text).split():
        name, eq, value = tok.partition("=")
        if not eq:
            raise ConfigError(f"link spec: token {tok!r} is not name=value")
        if name == "delay":
            kw.update(_parse_delay(value, tok))
        elif name == "loss":
            kw.update(_parse_loss(value, tok))
        elif name in ("corr", "dup"):
            kw[name] = _number(value, tok, name)
        elif name == "outage":
            kw["outages"] = kw.get("outages", ()) + parse_outages(value, f"link spec token {tok!r}")
        elif name == "fifo":
            if value not in ("true", "false"):
                raise ConfigError(f"link spec: token {tok!r}: fifo must be true or false")
            kw["fifo"] = value == "true"
        else:
            raise ConfigError(f"link spec: unknown setting {name!r} in token {tok!r} "
                              f"(delay, corr, loss, outage, dup, fifo)")
        try:
            LinkSpec(**kw)
        except ConfigError as exc:
            raise ConfigError(f"link spec: token {tok!r}: {exc}") from exc
    return LinkSpec(**kw)


def parse_link_arg(text: str) -> tuple[str, LinkSpec]:
    """``--link 'veh->cloud: delay=100ms'`` -> ('veh->cloud', spec)."""
    name, colon, spec = str(text).partition(":")
    name = name.strip().replace(" ", "")
    snd, arrow, rcv = name.partition("->")
    if not colon or not arrow or not snd or not rcv:
        raise ConfigError(f"--link {text!r}: expected 'SENDER->RECEIVER: SPEC', e.g. 'veh->cloud: delay=100ms'")
    return name, parse_link_spec(spec)


def parse_outage_arg(text: str) -> tuple[str, tuple[tuple[float, float], ...]]:
    """``--outage 'cloud->veh: 8s-11s'`` -> ('cloud->veh', ((8.0, 11.0),))."""
    name, colon, windows = str(text).partition(":")
    name = name.strip().replace(" ", "")
    if not colon or "->" not in name:
        raise ConfigError(f"--outage {text!r}: expected 'SENDER->RECEIVER: 8s-11s'")
    return name, parse_outages(windows, f"--outage {text!r}")


# --------------------------------------------------------------------------- the link
@dataclass
class Link:
    """One impaired link at one receiver. Deterministic for a given seed.

    ``t0_ns`` is the scenario start, for outage windows."""

    name: str
    spec: LinkSpec
    seed: int = 0
    t0_ns: int = 0
    offered: int = 0
    delivered: int = 0
    dropped_loss: int = 0
    dropped_outage: int = 0
    duplicated: int = 0
    # delays [ns] recorded since stats() last took them in; it keeps the window's delays sorted
    # [ms] in _kept_ms and their percentiles in _delay_stats (worked out again only when new came)
    _delays_ns: list = field(default_factory=list)
    _kept_ms: np.ndarray = field(default_factory=lambda: np.empty(0), repr=False, compare=False)
    _delay_stats: dict = field(default_factory=dict, repr=False, compare=False)
    _last_ns: int = 0
    _last_u: float | None = None
    _bad: bool = False

    def __post_init__(self):
        self._rng = random.Random(f"{self.seed}:{self.name}")
        prepare = DELAY_MODELS[self.spec.delay].prepare
        if prepare is not None:
            prepare()  # e.g. an import, while the link is set up, not on its first message
        # the spec if it changes nothing and draws no random number (the fixed model at 0, no
        # loss, outage or duplicate): deliveries() then takes its short way (the same result and
        # counts, without the draws the general way makes to find a delay of 0); kept as the spec
        # itself, so that a spec set on the link later is judged anew
        self._plain = self.spec if self.spec.is_ideal and not DELAY_MODELS[self.spec.delay].random else None

    @property
    def dropped(self) -> int:
        return self.dropped_loss + self.dropped_outage

    def _lost(self) -> bool:
        s = self.spec
        if s.ge is not None:
            p, r, loss_bad, loss_good = s.ge
            self._bad = (self._rng.random() >= r) if self._bad else (self._rng.random() < p)
            return self._rng.random() < (loss_bad if self._bad else loss_good)
        return s.loss > 0.0 and self._rng.random() < s.loss

    def draw_delay_ns(self) -> int:
        """One delay from the model (correlated with the previous one if corr > 0)."""
        s = self.spec
        model = DELAY_MODELS[s.delay]
        if not model.random:
            return model.draw(0.0, s.lo_ns, s.hi_ns)
        u = self._rng.random()
        if s.corr and self._last_u is not None:
            u = (1.0 - s.corr) * u + s.corr * self._last_u
        self._last_u = u
        return model.draw(u, s.lo_ns, s.hi_ns)

    def deliveries(self, recv_ns: int) -> list[int]:
        """Delivery times [ns] of a message received at ``recv_ns`` ([] = dropped)."""
        self.offered += 1
        s = self.spec
        if s is self._plain:  # an ideal link (see __post_init__): at once, or after the one before if FIFO
            t = recv_ns
            if s.fifo:
                if t < self._last_ns:
                    t = self._last_ns
                self._last_ns = t
            self.delivered += 1
            if len(self._delays_ns) < KEPT_DELAYS:
                self._delays_ns.append(t - recv_ns)
            return [t]
        if s.outages:
            t = (recv_ns - self.t0_ns) / 1e9
            if any(a <= t < b for a, b in s.outages):
                self.dropped_outage += 1
                return []
        if self._lost():
            self.dropped_loss += 1
            return []
        copies = 2 if s.dup > 0.0 and self._rng.random() < s.dup else 1
        self.duplicated += copies - 1
        out = []
        for _ in range(copies):
            t = recv_ns + self.draw_delay_ns()
            if s.fifo:
                t = max(t, self._last_ns)
                self._last_ns = t
            out.append(t)
            self.delivered += 1
            if len(self._delays_ns) < KEPT_DELAYS:
                self._delays_ns.append(t - recv_ns)
        return out

    def admit(self, recv_ns: int) -> int | None:
        """The first delivery time, or None when dropped (see :meth:`deliveries`)."""
        d = self.deliveries(recv_ns)
        return d[0] if d else None

    def stats(self) -> dict:
        """The counts, and the delay percentiles (p50, p90, p99, max [ms]) over the link's first
        :data:`KEPT_DELAYS` deliveries, as :func:`common.stats.percentile` gives them."""
        self._take_delays()
        out = {"spec": self.spec.describe(), "offered": self.offered, "delivered": self.delivered,
               "dropped": self.dropped, "dropped_loss": self.dropped_loss, "dropped_outage": self.dropped_outage,
               "duplicated": self.duplicated}
        out.update(self._delay_stats)
        return out

    def _take_delays(self) -> None:
        """Merge the delays recorded since the last call into the sorted window (those past its
        end are not kept) and work out its percentiles again. An agent's Health asks every second:
        what it costs is sorting that second's delays and one copy of the window, not converting
        and partitioning every kept delay; once the window is full, nothing."""
        new = self._delays_ns
        n = len(new)
        if not n:
            return
        room = KEPT_DELAYS - len(self._kept_ms)
        ms = np.sort(np.asarray(new[:min(n, room)], dtype=np.float64) / 1e6)
        del new[:n]  # in place: the list is the one deliveries() appends to
        if not len(ms):
            return
        kept = self._kept_ms = np.insert(self._kept_ms, np.searchsorted(self._kept_ms, ms), ms)
        self._delay_stats = {"delay_p50_ms": percentile_sorted(kept, 50), "delay_p90_ms": percentile_sorted(kept, 90),
                             "delay_p99_ms": percentile_sorted(kept, 99), "delay_max_ms": float(kept[-1])}


class LinkTable:
    """The links of one receiver, by sender role. Unlisted senders get an ideal link."""

    def __init__(self, receiver_role: str, specs: dict[str, LinkSpec] | None = None, seed: int = 0, t0_ns: int = 0,
                 keep_ideal: bool = False, crossed: Callable[[str], bool] | None = None):
        """``keep_ideal`` keeps links that change nothing (a benchmark measures their cost).
        ``crossed(key)``: whether a message on ``key`` came from another site (the receiver's
        core knows, ``Core.crossed``); the ``site->ROLE`` link delays those, after their own."""
        self.receiver = receiver_role
        self.seed = seed
        self.links: dict[str, Link] = {}
        for name, spec in (specs or {}).items():
            snd, _, rcv = name.partition("->")
            if rcv == receiver_role and (keep_ideal or not spec.is_ideal):
                self.links[snd] = Link(name, spec, seed, t0_ns)
        self.site_link = self.links.get(SITE) if crossed is not None else None
        self.crossed = crossed

    def deliveries(self, key: str, recv_ns: int) -> list[int]:
        if not self.links:  # no link kept (every one ideal): at once (no site link either)
            return [recv_ns]
        link = self.links.get(sender_role(key))  # (keys.parse, under sender_role, keeps each key's parts)
        times = [recv_ns] if link is None else link.deliveries(recv_ns)
        if self.site_link is not None and times and self.crossed(key):  # then over the backbone
            times = [t for first in times for t in self.site_link.deliveries(first)]
        return times

    def admit(self, key: str, recv_ns: int) -> int | None:
        d = self.deliveries(key, recv_ns)
        return d[0] if d else None

    def stats(self) -> dict:
        return {link.name: link.stats() for link in self.links.values()}


def vehicle_cloud_links(latency: LinkSpec | None, drop: float = 0.0,
                        rsu_delay: LinkSpec | None = None) -> dict[str, LinkSpec]:
    """The launcher's link set: the same latency/drop on both vehicle-cloud directions."""
    specs: dict[str, LinkSpec] = {}
    if latency is not None or drop:
        s = dataclasses.replace(latency or LinkSpec(), loss=drop)
        specs["veh->cloud"] = s
        specs["cloud->veh"] = s
    if rsu_delay is not None:
        specs["rsu->cloud"] = rsu_delay
    return specs


def merge_links(base: dict[str, LinkSpec], links: list[str], outages: list[str]) -> dict[str, LinkSpec]:
    """Apply ``--link`` (replaces that link) then ``--outage`` (adds windows) to ``base``."""
    out = dict(base)
    for text in links:
        name, spec = parse_link_arg(text)
        out[name] = spec
    for text in outages:
        name, windows = parse_outage_arg(text)
        cur = out.get(name, LinkSpec())
        out[name] = dataclasses.replace(cur, outages=cur.outages + windows)
    return out


def resolve_links(scenario_links: dict[str, LinkSpec] | None, latency: str | None = None, drop: float = 0.0,
                  links: list[str] | None = None, outages: list[str] | None = None) -> dict[str, LinkSpec]:
    """Every link of a run, in order of precedence: the scenario's ``[links]`` table,
    then ``--latency``/``--drop`` (both vehicle-cloud directions), then each
    ``--link`` (replaces that link), then each ``--outage`` (adds windows)."""
    if not _prob(drop):
        raise ConfigError(f"--drop: {drop} is not a probability in [0, 1]")
    out = dict(scenario_links or {})
    lat = None if latency in (None, "none") else parse_latency(latency)
    out.update(vehicle_cloud_links(lat, drop))
    return merge_links(out, list(links or []), list(outages or []))
