"""MCAP logging of everything on the wire, and reading it back.

One MCAP channel per key expression (topic = the key, ``message_encoding``
``"msgpack"``); one schema per message type (name = the message's ``SCHEMA``,
encoding ``"jsonschema"``, data = :func:`json_schema` of the class). Keys that
:func:`common.keys.schema_for_key` does not know get a channel with schema id 0.
Payloads are stored exactly as they were received, never re-encoded.

Times are UTC nanoseconds: ``log_time_ns`` when the recorder received a sample,
``publish_time_ns`` when it was sent (the message's ``sent_ns`` if known).

mcap's own exceptions (and I/O errors) are converted at this boundary into a
one-line :class:`~common.errors.ConfigError` that names the file.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import os
import struct
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, BinaryIO

import msgpack
import zstandard
from mcap.exceptions import McapError
from mcap.reader import McapReader, make_reader
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from common.errors import ConfigError
from common.keys import schema_for_key
from common.messages import INT64_MAX, MAX_STR, Spec

PROFILE = "vrc"
MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
UINT64_MAX = 2**64 - 1
DEFAULT_FLUSH_PERIOD_S = 1.0

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE, "": CompressionType.NONE}

# Everything mcap, the OS or a decompressor may raise on a missing, truncated or corrupt file.
_READ_ERRORS = (McapError, OSError, EOFError, ValueError, KeyError, IndexError, struct.error, zstandard.ZstdError)

# --------------------------------------------------------------------------- JSON Schema
_HEADER_DESCRIPTIONS = {
    "schema": "message schema name",
    "v": "schema version",
    "source": "id of the publishing agent",
    "seq": "per-publisher sequence number",
    "stamp_ns": "measurement time [UTC ns]",
    "sent_ns": "time the message was sent [UTC ns]",
}

# Layout of the packed (msgpack bin) fields, keyed by (class name, field name).
_PACKED = {
    ("RiskMap", "risk"): "packed uint8 (N,): risk * 255 per anchor of layout_id",
    ("RiskMap", "eta"): "packed uint8 (N,): smallest ETA per anchor in 0.1 s units, 255 = none (empty = not sent)",
    ("PlannedPath", "points"): "packed little-endian float32 (P,2): east/north [m] in the site frame",
    ("PlannedPath", "speed_limit_mps"): "packed little-endian float32 (P,): speed limit per point [m/s]",
    ("SiteMap", "anchors"): "packed little-endian float32 (N,2): anchor east/north [m] in the site frame",
    ("RouteInfo", "nodes"): "packed little-endian int32 (rows,cols): anchor ids, -1 = none",
    ("RouteInfo", "preset"): "packed uint8 (rows,cols): 1 where traffic rules allow the node",
    ("StaticInfo", "points"): "packed little-endian float32 (K,2): east/north [m] in the site frame",
}

# Unit suffixes of field names (longest first, so "_mps2" wins over "_s").
_UNITS = (
    ("_mps2", "[m/s^2]"),
    ("_mps", "[m/s]"),
    ("_deg", "[deg]"),
    ("_ns", "[UTC ns]"),
    ("_m", "[m]"),
    ("_s", "[s]"),
)


def json_schema(cls: type) -> dict:
    """A JSON Schema (draft 2020-12) document for a message dataclass.

    Built from each field's :class:`~common.messages.Spec` (``metadata["spec"]``):
    types, numeric ranges, enum choices, string/list/map size limits and nested
    list item schemas. Top-level messages get the header fields ``schema`` and
    ``v`` as constants. ``required`` lists what :func:`common.messages.decode`
    requires (fields without a default). Binary fields are msgpack ``bin``; in
    the JSON data model they are shown as base64 strings and their byte layout
    is in the field's description.
    """
    doc = _object_schema(cls)
    name = getattr(cls, "SCHEMA", "") or cls.__name__
    return {"$schema": JSON_SCHEMA_DIALECT, "title": name, **doc}


def _object_schema(cls: type) -> dict:
    """The object schema of one dataclass (a message or a list item)."""
    properties: dict[str, Any] = {}
    required: list[str] = []
    if getattr(cls, "SCHEMA", ""):
        properties["schema"] = {"const": cls.SCHEMA, "description": _HEADER_DESCRIPTIONS["schema"]}
        properties["v"] = {"const": cls.VERSION, "description": _HEADER_DESCRIPTIONS["v"]}
        required += ["schema", "v"]
    for fl in dataclasses.fields(cls):
        properties[fl.name] = _field_schema(cls, fl)
        if fl.default is dataclasses.MISSING and fl.default_factory is dataclasses.MISSING:
            required.append(fl.name)
    return {
        "description": inspect.cleandoc(cls.__doc__ or cls.__name__),
        "type": "object",
        "properties": properties,
        "required": required,
    }


def _field_schema(cls: type, fl: dataclasses.Field) -> dict:
    """Schema of one field: its spec's constraints, a description and its default."""
    spec: Spec = fl.metadata["spec"]
    out = _spec_schema(spec)
    description = _describe(cls.__name__, fl.name, spec)
    if description:
        out["description"] = description
    default = _default_of(fl)
    if default is not dataclasses.MISSING and not isinstance(default, bytes):
        out["default"] = default
    return out


def _spec_schema(spec: Spec) -> dict:
    """The type and constraint keywords of one spec (no description)."""
    k = spec.kind
    if k == "str":
        return _with_limit({"type": "string"}, "maxLength", spec.max_len)
    if k == "enum":
        return {"type": "string", "enum": list(spec.choices)}
    if k == "bool":
        return {"type": "boolean"}
    if k in ("int", "float"):
        out: dict[str, Any] = {"type": "integer" if k == "int" else "number"}
        if spec.lo is not None:
            out["minimum"] = spec.lo
        if spec.hi is not None:
            out["maximum"] = spec.hi
        return out
    if k == "bytes":
        return {"type": "string", "contentEncoding": "base64", "contentMediaType": "application/octet-stream"}
    if k == "list":
        return _with_limit({"type": "array", "items": _object_schema(spec.item)}, "maxItems", spec.max_len)
    if k == "list_str":
        return _with_limit({"type": "array", "items": {"type": "string", "maxLength": MAX_STR}}, "maxItems", spec.max_len)
    if k in ("map_int", "map_float"):
        value = {"type": "integer", "minimum": -INT64_MAX, "maximum": INT64_MAX} if k == "map_int" else {"type": "number"}
        out = {"type": "object", "propertyNames": {"maxLength": MAX_STR}, "additionalProperties": value}
        return _with_limit(out, "maxProperties", spec.max_len)
    raise AssertionError(f"unknown spec kind {k}")  # a programming error, not input


def _with_limit(schema: dict, keyword: str, limit: int | None) -> dict:
    if limit is not None:
        schema[keyword] = limit
    return schema


def _describe(cls_name: str, name: str, spec: Spec) -> str:
    """Human description: header meaning, packed layout or unit from the name suffix."""
    if spec.kind == "bytes":
        layout = _PACKED.get((cls_name, name), "packed bytes")
        limits = f"at most {spec.max_len} bytes" if spec.max_len is not None else "unbounded"
        if spec.multiple_of > 1:
            limits += f", length a multiple of {spec.multiple_of}"
        return f"{layout}; msgpack bin, {limits}"
    if name in _HEADER_DESCRIPTIONS:
        return _HEADER_DESCRIPTIONS[name]
    if spec.kind == "map_int":
        return "map of string to integer"
    if spec.kind == "map_float":
        return "map of string to number"
    for suffix, unit in _UNITS:
        if name.endswith(suffix):
            return unit
    return ""


def _default_of(fl: dataclasses.Field) -> Any:
    if fl.default is not dataclasses.MISSING:
        return fl.default
    if fl.default_factory is not dataclasses.MISSING:
        return fl.default_factory()
    return dataclasses.MISSING


def _schema_text(cls: type) -> bytes:
    return json.dumps(json_schema(cls), indent=1, sort_keys=False).encode()


# --------------------------------------------------------------------------- writer
class McapLog:
    """Writes wire samples to one MCAP file (profile ``"vrc"``). Thread-safe.

    ``metadata`` is written as MCAP metadata records (name -> {str: str}) right
    after the header. ``chunk_size`` [bytes] is the uncompressed size at which a
    chunk is closed; ``compression`` is ``"zstd"``, ``"lz4"`` or ``"none"``.

    ``counts`` holds messages written per topic; ``bytes_written`` the payload
    bytes handed to :meth:`write` (not the compressed file size). Writes that
    arrive after :meth:`close` (a late subscriber callback) are dropped and
    counted in ``late_writes``.

    Bounded loss on a crash: with ``flush_period_s`` (default 1 s) the chunk in
    progress is closed and handed to the OS at the first write (or
    :meth:`maybe_flush` call) at least that long after the previous flush, so a
    SIGKILLed writer loses at most the last period; :mod:`vrc.tools.recover` rescues
    the rest. ``None`` flushes only when a chunk is full. ``clock_ns`` is the
    monotonic clock the period is measured on (a parameter for tests).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        metadata: dict[str, dict[str, str]] | None = None,
        chunk_size: int = 256 * 1024,
        compression: str = "zstd",
        flush_period_s: float | None = DEFAULT_FLUSH_PERIOD_S,
        clock_ns: Any = time.monotonic_ns,
    ):
        self.path = os.fspath(path)
        self.counts: dict[str, int] = {}
        self.bytes_written = 0
        self.late_writes = 0
        self.flushes = 0
        self.flushed_messages = 0  # messages handed to the OS: what a SIGKILL from now on cannot take
        self._n = 0
        self._clock_ns = clock_ns
        if flush_period_s is not None and not (isinstance(flush_period_s, int | float) and flush_period_s > 0):
            raise ConfigError(f"flush period must be a positive number of seconds, got {flush_period_s!r}")
        self._flush_period_ns = None if flush_period_s is None else int(flush_period_s * 1e9)
        self._last_flush_ns = clock_ns()
        self._dirty = False
        self._lock = threading.Lock()
        self._channels: dict[str, int] = {}
        self._schemas: dict[type, int] = {}
        self._closed = False
        self._stream = self._open(compression)
        try:
            self._writer = Writer(self._stream, chunk_size=chunk_size, compression=_COMPRESSION[compression])
            self._writer.start(profile=PROFILE, library=f"riskocc-vrc ({LIBRARY_IDENTIFIER})")
        except (McapError, OSError) as exc:
            self._stream.close()
            raise ConfigError(f"cannot start MCAP log {self.path}: {exc}") from exc
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)

    def _open(self, compression: str) -> BinaryIO:
        if compression not in _COMPRESSION:
            raise ConfigError(f"MCAP compression {compression!r} is not one of zstd, lz4, none")
        try:
            return open(self.path, "wb")
        except OSError as exc:
            raise ConfigError(f"cannot create MCAP log {self.path}: {exc.strerror or exc}") from exc

    def write(
        self,
        key: str,
        payload: bytes,
        *,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int = 0,
        schema_key: str | None = None,
    ) -> None:
        """Log one sample received on ``key``.

        ``log_time_ns``/``publish_time_ns`` are UTC ns (publish defaults to log
        time). ``sequence`` is stored modulo 2**32 (MCAP's field is uint32).
        ``schema_key`` is the key whose message type the channel's schema is (default
        ``key``; an agent's I/O log uses topics ``in/<key>`` and ``out/<key>``).
        """
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        _check_time("log_time_ns", log_time_ns)
        _check_time("publish_time_ns", publish)
        data = bytes(payload)
        with self._lock:
            if self._closed:
                self.late_writes += 1
                return
            channel_id = self._channel_for(key, schema_key or key)
            self._call("write to", self._writer.add_message, channel_id, log_time_ns, data, publish, int(sequence) & 0xFFFFFFFF)
            self.counts[key] = self.counts.get(key, 0) + 1
            self.bytes_written += len(data)
            self._n += 1
            self._dirty = True
            self._maybe_flush_locked()

    def flush(self) -> None:
        """Close the chunk in progress and hand everything written so far to the OS
        (not an fsync: it survives the process being killed, not a power cut)."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def maybe_flush(self) -> None:
        """Flush if something was written and the flush period has passed (call it when idle)."""
        with self._lock:
            if not self._closed:
                self._maybe_flush_locked()

    def flush_due_in_s(self) -> float | None:
        """Seconds until what was written is due to reach the OS (0: now); None when
        nothing waits for a flush or there is no flush period."""
        with self._lock:
            if self._closed or self._flush_period_ns is None or not self._dirty:
                return None
            return max(0.0, (self._last_flush_ns + self._flush_period_ns - self._clock_ns()) / 1e9)

    def file_size(self) -> int:
        """Bytes in the file so far (flushed chunks; the chunk in progress is not counted)."""
        with self._lock:
            return self._stream.tell() if not self._stream.closed else os.path.getsize(self.path)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Add one MCAP metadata record (string keys and values only)."""
        if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise ConfigError(f"MCAP metadata {name!r} must map strings to strings")
        with self._lock:
            self._check_open("add metadata to")
            self._call("write metadata to", self._writer.add_metadata, name, dict(data))

    def add_attachment(
        self,
        name: str,
        data: bytes,
        media_type: str = "application/octet-stream",
        *,
        log_time_ns: int | None = None,
    ) -> None:
        """Attach a file (e.g. the scenario TOML); ``log_time_ns`` defaults to now [UTC ns]."""
        t_ns = time.time_ns() if log_time_ns is None else log_time_ns
        _check_time("log_time_ns", t_ns)
        with self._lock:
            self._check_open("add an attachment to")
            self._call("write an attachment to", self._writer.add_attachment, t_ns, t_ns, name, media_type, bytes(data))

    def close(self) -> None:
        """Write the summary section and close the file. A second call does nothing."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._call("finish", self._writer.finish)
            finally:
                self._stream.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- internals (called with the lock held)
    def _maybe_flush_locked(self) -> None:
        if self._flush_period_ns is None or not self._dirty:
            return
        if self._clock_ns() - self._last_flush_ns >= self._flush_period_ns:
            self._flush_locked()

    def _flush_locked(self) -> None:
        flush = getattr(self._writer, "flush", None)
        if flush is None:  # mcap before 1.3 has no Writer.flush: finish the chunk by hand
            flush = self._legacy_flush
        self._call("flush", flush)
        self._last_flush_ns = self._clock_ns()
        self._dirty = False
        self.flushes += 1
        self.flushed_messages = self._n

    def _legacy_flush(self) -> None:
        self._writer._Writer__finalize_chunk()  # noqa: SLF001 - the same steps as Writer.flush in mcap >= 1.3
        self._stream.flush()

    def _channel_for(self, key: str, schema_key: str) -> int:
        channel_id = self._channels.get(key)
        if channel_id is None:
            cls = schema_for_key(schema_key)
            schema_id = 0 if cls is None else self._schema_for(cls)
            channel_id = self._call("register a channel in", self._writer.register_channel, key, MESSAGE_ENCODING, schema_id, {})
            self._channels[key] = channel_id
        return channel_id

    def _schema_for(self, cls: type) -> int:
        schema_id = self._schemas.get(cls)
        if schema_id is None:
            schema_id = self._call("register a schema in", self._writer.register_schema, cls.SCHEMA, SCHEMA_ENCODING, _schema_text(cls))
            self._schemas[cls] = schema_id
        return schema_id

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise ConfigError(f"cannot {what} MCAP log {self.path}: it is closed")

    def _call(self, what: str, fn: Any, *args: Any) -> Any:
        try:
            return fn(*args)
        except (McapError, OSError, struct.error) as exc:
            raise ConfigError(f"cannot {what} MCAP log {self.path}: {exc}") from exc


class RotatingMcapLog:
    """An :class:`McapLog` that moves on to a new file when the current one reaches
    ``max_bytes`` (flushed bytes) or spans ``max_duration_s`` of log time.

    Without a limit it writes ``path`` itself. With one, the files are
    ``<stem>_0<suffix>``, ``<stem>_1<suffix>``, ... (as rosbag2 names its splits);
    each is a complete, indexed MCAP with the same metadata plus a ``split`` record
    (``index``, ``base``). ``before_close(log)`` is called with each file just before
    it is closed (the recorder adds its per-topic seq gaps there). ``counts`` and
    ``bytes_written`` add up over every file; ``paths`` lists them in order.
    """

    def __init__(self, path: str | os.PathLike, *, metadata: dict[str, dict[str, str]] | None = None,
                 max_bytes: int | None = None, max_duration_s: float | None = None,
                 before_close: Any = None, **log_kwargs: Any):
        for name, v in (("max_bytes", max_bytes), ("max_duration_s", max_duration_s)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float) or v <= 0):
                raise ConfigError(f"rotation {name} must be a positive number, got {v!r}")
        self.base = os.fspath(path)
        self.max_bytes = max_bytes
        self.max_duration_ns = None if max_duration_s is None else int(max_duration_s * 1e9)
        self.metadata = dict(metadata or {})
        self.before_close = before_close
        self._kwargs = log_kwargs
        self._lock = threading.RLock()
        self.paths: list[str] = []
        self._done_counts: dict[str, int] = {}
        self._done_bytes = 0
        self._done_late = 0
        self._first_log_ns: int | None = None
        self._closed = False
        self._attachments: list[tuple[tuple, dict]] = []
        self.log = self._open_next()

    @property
    def rotating(self) -> bool:
        return self.max_bytes is not None or self.max_duration_ns is not None

    def _open_next(self) -> McapLog:
        index = len(self.paths)
        if self.rotating:
            root, ext = os.path.splitext(self.base)
            path = f"{root}_{index}{ext or '.mcap'}"
            meta = {**self.metadata, "split": {"index": str(index), "base": os.path.basename(self.base)}}
        else:
            path, meta = self.base, self.metadata
        log = McapLog(path, metadata=meta, **self._kwargs)
        for args, kwargs in self._attachments:  # every split carries the attachments (the scenario)
            log.add_attachment(*args, **kwargs)
        self.paths.append(path)
        self._first_log_ns = None
        return log

    @property
    def counts(self) -> dict[str, int]:
        with self._lock:
            out = dict(self._done_counts)
            if self._closed:  # the current file's counts are in _done_counts already
                return out
            for k, v in self.log.counts.items():
                out[k] = out.get(k, 0) + v
            return out

    @property
    def bytes_written(self) -> int:
        return self._done_bytes + (0 if self._closed else self.log.bytes_written)

    @property
    def late_writes(self) -> int:
        return self._done_late + self.log.late_writes

    @property
    def flushed_messages(self) -> int:
        """Messages in closed files plus those flushed in the current one."""
        return sum(self._done_counts.values()) + (0 if self._closed else self.log.flushed_messages)

    @property
    def closed(self) -> bool:
        return self._closed

    def flush_due_in_s(self) -> float | None:
        with self._lock:
            return None if self._closed else self.log.flush_due_in_s()

    def write(self, key: str, payload: bytes, *, log_time_ns: int, **kwargs: Any) -> None:
        with self._lock:
            if self._closed:
                self.log.write(key, payload, log_time_ns=log_time_ns, **kwargs)  # counted as late
                return
            if self.rotating and self._due(log_time_ns):
                self._rotate()
            if self._first_log_ns is None:
                self._first_log_ns = log_time_ns
            self.log.write(key, payload, log_time_ns=log_time_ns, **kwargs)

    def _due(self, log_time_ns: int) -> bool:
        if not self.log.counts:
            return False
        if self.max_duration_ns is not None and self._first_log_ns is not None and \
                log_time_ns - self._first_log_ns >= self.max_duration_ns:
            return True
        return self.max_bytes is not None and self.log.file_size() >= self.max_bytes

    def _rotate(self) -> None:
        self._close_current()
        self.log = self._open_next()

    def _close_current(self) -> None:
        if self.before_close is not None:
            self.before_close(self.log)
        self.log.close()
        for k, v in self.log.counts.items():
            self._done_counts[k] = self._done_counts.get(k, 0) + v
        self._done_bytes += self.log.bytes_written
        self._done_late += self.log.late_writes

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        with self._lock:
            self.log.add_metadata(name, data)

    def add_attachment(self, *args: Any, **kwargs: Any) -> None:
        with self._lock:
            self.log.add_attachment(*args, **kwargs)
            self._attachments.append((args, kwargs))

    def flush(self) -> None:
        self.log.flush()

    def maybe_flush(self) -> None:
        self.log.maybe_flush()

    def close(self) -> None:
        """Close the current file (``before_close`` first). A second call does nothing."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._close_current()

    def __enter__(self) -> RotatingMcapLog:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class SeqTracker:
    """Per-publisher ``seq`` bookkeeping per topic: what was never seen.

    Each publisher (``source``) numbers its messages on each key from 0. A seq
    more than one past the last is a gap (``missing`` counts the numbers
    skipped); one at or below the last is ``out_of_order`` (a duplicate or a
    late delivery), except a drop back to 0, which is a ``restart`` (a new
    instance of the agent). Pure bookkeeping, no I/O.
    """

    MAX_GAPS = 50  # gap ranges kept per topic (all are counted)

    def __init__(self) -> None:
        self._last: dict[tuple[str, str], int] = {}
        self.stats: dict[str, dict[str, Any]] = {}

    def observe(self, topic: str, source: str, seq: int) -> None:
        st = self.stats.get(topic)
        if st is None:
            st = self.stats[topic] = {"messages": 0, "publishers": 0, "missing": 0, "gaps": 0, "out_of_order": 0,
                                      "restarts": 0, "gap_ranges": []}
        st["messages"] += 1
        key = (topic, source)
        last = self._last.get(key)
        if last is None:
            st["publishers"] += 1
            if seq > 0:  # the publisher's first messages were never seen
                self._gap(st, source, 0, seq - 1)
            self._last[key] = seq
            return
        if seq == last + 1:
            self._last[key] = seq
        elif seq > last + 1:
            self._gap(st, source, last + 1, seq - 1)
            self._last[key] = seq
        elif seq == 0:
            st["restarts"] += 1
            self._last[key] = 0
        else:
            st["out_of_order"] += 1

    def _gap(self, st: dict, source: str, first: int, last: int) -> None:
        st["missing"] += last - first + 1
        st["gaps"] += 1
        if len(st["gap_ranges"]) < self.MAX_GAPS:
            st["gap_ranges"].append([source, first, last])

    def missing_total(self) -> int:
        return sum(st["missing"] for st in self.stats.values())

    def as_metadata(self) -> dict[str, str]:
        """Per topic its stats as a JSON string (MCAP metadata values are strings)."""
        return {topic: json.dumps(st, separators=(",", ":")) for topic, st in sorted(self.stats.items())}


def message_header(payload: bytes) -> dict[str, Any]:
    """The header fields (source, seq, stamp_ns, sent_ns, schema) of one of our payloads;
    missing or malformed fields are left out (never raises)."""
    try:
        d = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception:
        return {}
    if not isinstance(d, dict):
        return {}
    out: dict[str, Any] = {}
    for name in ("seq", "stamp_ns", "sent_ns"):
        v = d.get(name)
        if isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= INT64_MAX:
            out[name] = v
    for name in ("source", "schema", "mode"):
        v = d.get(name)
        if isinstance(v, str):
            out[name] = v
    return out


def _check_time(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= UINT64_MAX:
        raise ConfigError(f"{name} must be an integer in [0, 2**64) ns, got {value!r}")


# --------------------------------------------------------------------------- reading
@dataclass(frozen=True, slots=True)
class LoggedMessage:
    """One logged sample: its key (topic), schema name ("" if none), times [UTC ns] and raw payload."""

    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    payload: bytes


def read_messages(path: str | os.PathLike, topics: Iterable[str] | None = None, *,
                  log_time_order: bool = True) -> Iterator[LoggedMessage]:
    """Messages of ``path`` in log-time order (or, with ``log_time_order=False``, in the
    order they were written), optionally only those of ``topics`` (exact keys; a single
    string is one topic).

    The file is checked before this returns, so a missing or invalid file raises
    :class:`ConfigError` here, not at the first ``next()``.
    """
    path = os.fspath(path)
    wanted = None if topics is None else [topics] if isinstance(topics, str) else list(topics)
    with _reading(path) as reader:
        reader.get_summary()
    return _iter_messages(path, wanted, log_time_order)


def _iter_messages(path: str, topics: list[str] | None, log_time_order: bool = True) -> Iterator[LoggedMessage]:
    with _reading(path) as reader:
        for schema, channel, message in _guarded(path, reader.iter_messages(topics=topics,
                                                                            log_time_order=log_time_order)):
            yield LoggedMessage(
                topic=channel.topic,
                schema_name=schema.name if schema is not None else "",
                log_time_ns=message.log_time,
                publish_time_ns=message.publish_time,
                sequence=message.sequence,
                payload=bytes(message.data),
            )


def topic_counts(path: str | os.PathLike) -> dict[str, int]:
    """Messages per topic, from the summary statistics when present, else by reading every message."""
    path = os.fspath(path)
    with _reading(path) as reader:
        summary = _call_reader(path, reader.get_summary)
        if summary is not None and summary.statistics is not None:
            counts: dict[str, int] = {}
            for channel_id, n in summary.statistics.channel_message_counts.items():
                topic = summary.channels[channel_id].topic if channel_id in summary.channels else f"#{channel_id}"
                counts[topic] = counts.get(topic, 0) + n
            return counts
    counts = {}
    for msg in read_messages(path):
        counts[msg.topic] = counts.get(msg.topic, 0) + 1
    return counts


def file_summary(path: str | os.PathLike) -> dict[str, Any]:
    """The file's summary section in brief: ``chunks``, ``compression`` (sorted names),
    ``attachments`` (names), ``indexed`` (false when the summary is missing),
    ``start_ns``/``end_ns`` (log times of the first and last message, None if unknown)."""
    path = os.fspath(path)
    with _reading(path) as reader:
        summary = _call_reader(path, reader.get_summary)
    if summary is None:
        return {"chunks": 0, "compression": [], "attachments": [], "indexed": False, "start_ns": None, "end_ns": None}
    stats = summary.statistics
    return {"start_ns": stats.message_start_time if stats and stats.message_count else None,
            "end_ns": stats.message_end_time if stats and stats.message_count else None,
            "chunks": len(summary.chunk_indexes),
            "compression": sorted({c.compression or "none" for c in summary.chunk_indexes}),
            "attachments": [a.name for a in summary.attachment_indexes], "indexed": True}


def read_attachments(path: str | os.PathLike) -> dict[str, bytes]:
    """Attachment name -> data."""
    path = os.fspath(path)
    with _reading(path) as reader:
        return {a.name: bytes(a.data) for a in _guarded(path, reader.iter_attachments())}


def read_metadata(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """All metadata records (name -> {key: value}); records sharing a name are merged, later wins."""
    path = os.fspath(path)
    out: dict[str, dict[str, str]] = {}
    with _reading(path) as reader:
        for record in _guarded(path, reader.iter_metadata()):
            out.setdefault(record.name, {}).update(record.metadata)
    return out


class _reading:
    """Context manager: an open file and its mcap reader, errors turned into ConfigError."""

    def __init__(self, path: str):
        self.path = path
        self._stream: BinaryIO | None = None

    def __enter__(self) -> McapReader:
        try:
            self._stream = open(self.path, "rb")
        except OSError as exc:
            raise ConfigError(f"cannot open MCAP file {self.path}: {exc.strerror or exc}") from exc
        try:
            return make_reader(self._stream)
        except _READ_ERRORS as exc:
            self._stream.close()
            raise _invalid(self.path, exc) from exc

    def __exit__(self, exc_type: object, exc: BaseException | None, tb: object) -> None:
        if self._stream is not None:
            self._stream.close()
        if isinstance(exc, _READ_ERRORS) and not isinstance(exc, ConfigError):
            raise _invalid(self.path, exc) from exc


def _guarded(path: str, items: Iterator[Any]) -> Iterator[Any]:
    """Re-raise reader errors during iteration as ConfigError."""
    try:
        yield from items
    except _READ_ERRORS as exc:
        raise _invalid(path, exc) from exc


def _call_reader(path: str, fn: Any) -> Any:
    try:
        return fn()
    except _READ_ERRORS as exc:
        raise _invalid(path, exc) from exc


def _invalid(path: str, exc: BaseException) -> ConfigError:
    detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return ConfigError(f"{path} is not a readable MCAP file: {detail}")
