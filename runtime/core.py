"""The contract between an agent core and the runner that drives it.

A *core* is plain Python without I/O: it reads no clock, sleeps not, opens no
socket. Time comes in as ``now_ns`` arguments, messages as decoded objects, and what
it sends goes out as the return value of :meth:`Core.tick`. The runner
(:mod:`runtime.runner`) binds it to a bus and a clock, live or in virtual time.

Subclass :class:`Core`, set the four required attributes and override
:meth:`Core.tick`; everything else is optional and does nothing (or holds ``None``)
until a core overrides it. The runner calls every hook directly.

Required:

``role``, ``agent_id``, ``site``
    who the agent is; its keys (Health, liveliness) are built from them.
``tick_period_ns``
    how often :meth:`tick` runs.
:meth:`tick`
    one cycle: returns ``(key, message)`` pairs; the runner fills their header
    (source, per-key seq from 0, sent_ns) and publishes them.

Declared (class attributes, :class:`common.keys.Topic` values; ``vrc.roster`` reads
them and the router's access rules are written from them, so declare what you use):

``publishes = ()``
    what :meth:`tick` returns keys of (its Health and liveliness token go without saying).
``subscribes = ()``
    what it receives, at the most; :meth:`subscriptions` spells these by default.
``watches = ()``
    liveliness it watches (set ``alive_watch`` from it).
``serves = {}``
    queryables it answers: Topic -> the name of the method that answers (``now_ns`` in,
    a message out).

Optional, with what the default means:

``limits = None``
    the receive path's :class:`~common.limits.Limits` (payload size, queues, rate
    per publisher, items per list); None: the runner's defaults.
``t0_ns = None``
    scenario start: lateness of ticks is counted from here on (None: from the first).
``tick_align_ns = None``
    tick on the grid ``tick_align_ns + k * tick_period_ns`` instead of from the
    first step (a synchronised sensor samples on a shared clock grid).
``event_driven = False``
    True: :meth:`wants_tick` decides when to tick, the periodic tick is only a
    fallback 1.5 periods after the last one, and a live runner steps at every
    message. False: a live runner hands the messages over in batches at the core's
    scheduled instants (ticks, Health), each with the instant it arrived or its link
    let it through as ``now_ns``: the same calls in the same order as one step per
    message, without waking the process for each (virtual time steps at each).
``alive_watch = None``
    a key expression of liveliness tokens whose appearing and going
    :meth:`on_alive` hears.
``stages``
    a :class:`~common.stats.StageTimes` of its own (made at first use): a core marks
    its tick's stages in it (``stages.start(now_ns)``, then ``stages.lap(name)`` after
    each); they are timed only once the runner hands it a timer (a live runner does), and
    the agent's Health carries each stage's p50/p99 over the last second.
:meth:`subscriptions`
    key expressions to receive (those of ``subscribes``).
:meth:`on_message`
    one received, decoded and validated message; may return a reason string to
    refuse it (counted as ``rejected:<reason>``).
:meth:`wants_tick`
    True to tick now, ahead of the schedule (never); asked at every step, so live
    only at the scheduled instants unless ``event_driven``.
:meth:`on_alive`
    a liveliness token of ``alive_watch`` appeared or went (ignored).
:meth:`crossed`
    whether a message on a key came over the backbone from another site than the one the
    agent is in, asked as it arrives (never): the ``site->ROLE`` link delays those
    (:mod:`common.link`).
:meth:`health_counters`
    more counters for Health (none).
:meth:`summary`
    what the agent reports when it stops (nothing).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING

from common import keys
from common.keys import Topic
from common.stats import StageTimes

if TYPE_CHECKING:  # annotations only: a core needs neither at run time
    from common.limits import Limits
    from common.messages import Message


class Core:
    """Base class of every agent core; see the module docstring for the contract."""

    role: str
    agent_id: str
    site: str
    tick_period_ns: int

    limits: Limits | None = None
    t0_ns: int | None = None
    tick_align_ns: int | None = None
    event_driven: bool = False
    alive_watch: str | None = None

    publishes: tuple[Topic, ...] = ()
    subscribes: tuple[Topic, ...] = ()
    watches: tuple[Topic, ...] = ()
    serves: Mapping[Topic, str] = MappingProxyType({})

    @functools.cached_property
    def stages(self) -> StageTimes:
        """The time per stage of this core's ticks (off until given a timer)."""
        return StageTimes()

    def subscriptions(self) -> list[str]:
        """Key expressions the runner subscribes to for this core (its ``subscribes``)."""
        return keys.exprs(self.subscribes, self.site, self.agent_id, self.role)

    def on_message(self, key: str, msg: Message, now_ns: int) -> str | None:
        """Take one message received on ``key``; a reason string refuses it."""
        return None

    def tick(self, now_ns: int) -> list[tuple[str, Message]]:
        """One cycle at ``now_ns``: the messages to publish, by key."""
        raise NotImplementedError(f"{type(self).__name__} must define tick()")

    def wants_tick(self, now_ns: int) -> bool:
        """True to tick now, before the periodic schedule says so."""
        return False

    def tick_wanted_at(self, now_ns: int) -> int | None:
        """Event-driven: the instant, if any, at which :meth:`wants_tick` turns true with no new
        message (a minimum interval between cycles ending); the runner ticks the core then,
        rather than at the next message or the fallback tick. Asked after a step that did not tick."""
        return None

    def on_alive(self, key: str, alive: bool, now_ns: int) -> None:
        """The liveliness token ``key`` (matching ``alive_watch``) appeared or went."""

    def crossed(self, key: str) -> bool:
        """True if a message on ``key`` came from another site than the one this agent is in."""
        return False

    def health_counters(self) -> dict[str, int]:
        """Counters of the core's own to add to Health."""
        return {}

    def summary(self) -> dict:
        """What the agent reports when it stops."""
        return {}
