"""A roadside unit on ``--wire etsi``: its core as it is, its ObjectLists sent as CPMs.

:class:`EtsiWireCore` wraps a roadside core (no I/O either): every ObjectList its ``tick``
returns leaves as the CPM(s) that carry it, each an :class:`~common.messages.EtsiPdu` on
``vrc/<site>/rsu/<id>/cpm``, and no ObjectList goes out. A gateway (``vrc gateway etsi``)
puts those CPMs on UDP; a gateway at the other end turns them back into ObjectLists for the
cloud, so a run can go roadside unit -> gateway -> UDP -> gateway -> cloud.
"""

from __future__ import annotations

from collections import Counter

from common import keys
from common.messages import ObjectList
from gateway.etsi.core import wire_pdus
from runtime.core import Core


class EtsiWireCore(Core):
    # what it publishes instead of its inner core's declaration (vrc.roster and the router's rules read it)
    instead = {"objects": keys.Topic("cpm", keys.SELF)}

    def __init__(self, inner: Core, variant: str = "cpm"):
        self.inner = inner
        self.publishes = tuple(self.instead.get(t.kind, t) for t in inner.publishes)
        self.role, self.agent_id, self.site = inner.role, inner.agent_id, inner.site
        self.tick_period_ns = inner.tick_period_ns
        self.tick_align_ns = inner.tick_align_ns
        self.t0_ns = inner.t0_ns
        self.limits = inner.limits
        self.subscribes = inner.subscribes
        self.stages = inner.stages  # the inner core's stages are the tick's (the CPM encoding is outside them)
        self.variant = variant
        self.stats: Counter = Counter()

    def on_message(self, key, msg, now_ns):
        return self.inner.on_message(key, msg, now_ns)

    def tick(self, now_ns):
        out = []
        for key, msg in self.inner.tick(now_ns):
            if isinstance(msg, ObjectList):
                pdus = wire_pdus(msg, self.agent_id, self.stats, self.variant)
                self.stats["cpm"] += len(pdus)
                out += [(keys.rsu_cpm(self.site, self.agent_id), p) for p in pdus]
            else:
                out.append((key, msg))
        return out

    def health_counters(self):
        return {**self.inner.health_counters(), **{f"etsi:{k}": v for k, v in self.stats.items()}}

    def summary(self):
        return {**(self.inner.summary() or {}), "etsi": dict(self.stats)}
