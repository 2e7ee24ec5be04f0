"""The ETSI gateway without I/O: what one bus payload or one datagram turns into.

Zenoh -> UDP (:meth:`EtsiGateway.from_bus`): an ObjectList on ``vrc/<site>/rsu/<id>/objects``
becomes its CPM(s), a VehicleState on ``vrc/<site>/veh/<id>/state`` a CAM, and the CPMs of a
roadside unit on ``--wire etsi`` (``vrc/<site>/rsu/<id>/cpm``) go out as they are. Each
agent's station id is :func:`convert.station_id` of its role and id.

UDP -> zenoh (:meth:`EtsiGateway.from_udp`): a CPM becomes an ObjectList on the key of the
roadside unit whose station id it carries, a CAM a VehicleState on the vehicle's key; a
station that is none of the scenario's is published as ``etsi-<station id>``. The segments of
one CPM (one station, one reference time) are put back together into one ObjectList; a set
that stays incomplete is published with what came when the station's next CPM begins or
after :data:`SEGMENT_WAIT_NS` (:meth:`EtsiGateway.expire`), counted ``incomplete_segments``.

Split horizon: what the gateway publishes carries ``source = "etsi:<station id>"``, and a
message whose source starts with ``etsi:`` is never sent back out to UDP (two gateways on
one zenoh network would otherwise pass every message between them for ever).

Every input is counted once: a datagram as ``udp:cpm``, ``udp:cam`` or ``udp_rejected:<reason>``;
a bus payload as ``bus:<kind>``, ``bus_skipped:from_etsi`` or ``bus_rejected:<reason>``. Nothing
raises out of the two entry points.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

from common import keys
from common.errors import DecodeError
from common.messages import MAX_PDU_BYTES, EtsiPdu, Message, ObjectList, decode
from gateway.etsi import convert
from gateway.etsi.convert import EtsiError

SEGMENT_WAIT_NS = 1_000_000_000  # an incomplete set of CPM segments is published after this
MAX_STATIONS = 4096  # stations whose newest reference time is remembered (hostile input stays bounded)
MAX_PENDING = 256  # segment sets waiting at once
SEND_KINDS = ("objects", "cpm", "state")
ETSI_SOURCE = "etsi:"


@dataclasses.dataclass
class _Segments:
    total: int
    first_ns: int
    parts: dict = dataclasses.field(default_factory=dict)  # thisMsgNo -> ObjectList


class EtsiGateway:
    """One gateway's conversions. ``names``: station id -> (role, agent id) of the agents it
    knows (the scenario's roadside units and vehicles); ``send``: the kinds of bus payloads it
    sends to UDP; ``variant``: the CPM ASN.1 set (``cpm``, or ``cpm-asn1c`` for asn1c peers)."""

    def __init__(self, site: str, names: dict[int, tuple[str, str]] | None = None,
                 send: tuple[str, ...] = SEND_KINDS, variant: str = "cpm"):
        unknown = set(send) - set(SEND_KINDS)
        if unknown:
            raise ValueError(f"cannot send {', '.join(sorted(unknown))} (can: {', '.join(SEND_KINDS)})")
        self.site = site
        self.names = dict(names or {})
        self.send = tuple(send)
        self.variant = variant
        self.stats: Counter = Counter()
        self._pending: dict[tuple[int, int], _Segments] = {}
        self._latest_ref: dict[int, int] = {}  # station -> the reference time of its newest CPM

    @classmethod
    def for_scenario(cls, sc, **kw) -> EtsiGateway:
        names = {convert.station_id("rsu", r.id): ("rsu", r.id) for r in sc.rsus}
        names.update({convert.station_id("veh", v.id): ("veh", v.id) for v in sc.icvs})
        return cls(sc.site_id, names, **kw)

    def subscriptions(self) -> list[str]:
        """The key expressions whose payloads :meth:`from_bus` takes."""
        by_kind = {"objects": keys.all_rsu_objects, "cpm": keys.all_rsu_cpms, "state": keys.all_veh_states}
        return [by_kind[k](self.site) for k in self.send]

    # -- zenoh -> UDP -----------------------------------------------------------------
    def from_bus(self, key: str, payload: bytes, now_ns: int) -> list[bytes]:
        """One payload received on the bus -> the datagrams to send (maybe none)."""
        k = keys.parse(key)
        if k is None or k.kind not in self.send or k.site != self.site:
            self.stats["bus_rejected:foreign_key"] += 1
            return []
        try:
            msg = decode(payload, expect=k.schema)
        except DecodeError as exc:
            self.stats[f"bus_rejected:{exc.reason}"] += 1
            return []
        if msg.source.startswith(ETSI_SOURCE):
            self.stats["bus_skipped:from_etsi"] += 1
            return []
        try:
            if k.kind == "objects":
                out = convert.encode_cpm(msg, convert.station_id("rsu", k.id), self.stats, variant=self.variant)
            elif k.kind == "state":
                out = [convert.encode_cam(msg, convert.station_id("veh", k.id), self.stats)]
            else:  # a CPM already: as long as it is one
                if convert.message_id(msg.pdu) != convert.MSG_CPM:
                    self.stats["bus_rejected:not_cpm"] += 1
                    return []
                out = [msg.pdu]
        except Exception:  # a value the conversion did not foresee: counted, the gateway goes on
            self.stats["bus_rejected:encode_error"] += 1
            return []
        self.stats[f"bus:{k.kind}"] += 1
        self.stats["udp_out"] += len(out)
        return out

    # -- UDP -> zenoh -----------------------------------------------------------------
    def from_udp(self, data: bytes, now_ns: int) -> list[tuple[str, Message]]:
        """One datagram -> the messages to publish (maybe none: a segment waits for the rest)."""
        try:
            if len(data) > MAX_PDU_BYTES:
                raise EtsiError(f"datagram of {len(data)} bytes over {MAX_PDU_BYTES}", reason="oversize")
            mid = convert.message_id(data)
            if mid == convert.MSG_CPM:
                out = self._cpm(data, now_ns)
                self.stats["udp:cpm"] += 1
            elif mid == convert.MSG_CAM:
                out = self._cam(data, now_ns)
                self.stats["udp:cam"] += 1
            else:
                raise EtsiError(f"message id {mid} is neither a CAM nor a CPM", reason="unsupported")
        except EtsiError as exc:
            self.stats[f"udp_rejected:{exc.reason}"] += 1
            return []
        except Exception:  # anything the decoders let through: counted, never fatal
            self.stats["udp_rejected:decode_error"] += 1
            return []
        return out

    def _name(self, station: int, role: str) -> str:
        got = self.names.get(station)
        if got is not None and got[0] == role:
            return got[1]
        return convert.unknown_station_name(station)

    def _cam(self, data: bytes, now_ns: int) -> list[tuple[str, Message]]:
        st, station = convert.cam_to_state(convert.decode_cam_value(data), now_ns, self.stats)
        st = dataclasses.replace(st, source=f"{ETSI_SOURCE}{station}")
        return [(keys.veh_state(self.site, self._name(station, "veh")), st)]

    def _cpm(self, data: bytes, now_ns: int) -> list[tuple[str, Message]]:
        value = convert.decode_cpm_value(data, self.variant)
        ol, station, seg = convert.cpm_to_objects(value, self.stats)
        ol = dataclasses.replace(ol, source=f"{ETSI_SOURCE}{station}")
        ref = value["payload"]["managementContainer"]["referenceTime"]
        out = []
        newest = self._latest_ref.get(station)
        if newest is None or ref > newest:
            if newest is None and len(self._latest_ref) >= MAX_STATIONS:
                self._latest_ref.pop(next(iter(self._latest_ref)))
            self._latest_ref[station] = ref
            for (s, r) in [k for k in self._pending if k[0] == station and k[1] < ref]:
                out += self._flush((s, r))  # its next CPM began: the older set will not complete
        if seg is None or seg[0] == 1:
            return out + [self._publish(station, ol)]
        total, this = seg
        if this > total:
            raise EtsiError(f"CPM segment {this} of {total}", reason="bad_segment")
        if (station, ref) not in self._pending and len(self._pending) >= MAX_PENDING:
            out += self._flush(next(iter(self._pending)))
        pend = self._pending.setdefault((station, ref), _Segments(total, now_ns))
        if pend.total != total or this in pend.parts:
            self.stats["duplicate_segments" if this in pend.parts else "inconsistent_segments"] += 1
            return out
        pend.parts[this] = ol
        if len(pend.parts) == total:
            out += self._flush((station, ref), complete=True)
        return out

    def _flush(self, key: tuple[int, int], complete: bool = False) -> list[tuple[str, Message]]:
        pend = self._pending.pop(key)
        if not complete:
            self.stats["incomplete_segments"] += 1
        parts = [pend.parts[i] for i in sorted(pend.parts)]
        first = parts[0]
        merged = dataclasses.replace(first, objects=[o for p in parts for o in p.objects])
        self.stats["reassembled"] += complete
        return [self._publish(key[0], merged)]

    def _publish(self, station: int, ol: ObjectList) -> tuple[str, Message]:
        return keys.rsu_objects(self.site, self._name(station, "rsu")), ol

    def expire(self, now_ns: int) -> list[tuple[str, Message]]:
        """Publish the segment sets that waited too long, with what they have."""
        out = []
        for key in [k for k, p in self._pending.items() if now_ns - p.first_ns >= SEGMENT_WAIT_NS]:
            out += self._flush(key)
        return out


def wire_pdus(ol: ObjectList, rsu_id: str, stats: Counter | None = None, variant: str = "cpm") -> list[EtsiPdu]:
    """A roadside unit's ObjectList as what it puts on ``--wire etsi``: one EtsiPdu per CPM."""
    return [EtsiPdu(pdu=b, stamp_ns=ol.stamp_ns)
            for b in convert.encode_cpm(ol, convert.station_id("rsu", rsu_id), stats, variant=variant)]

