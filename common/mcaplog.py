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
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        metadata: dict[str, dict[str, str]] | None = None,
        chunk_size: int = 256 * 1024,
        compression: str = "zstd",
    ):
        self.path = os.fspath(path)
        self.counts: dict[str, int] = {}
        self.bytes_written = 0
        self.late_writes = 0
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
    ) -> None:
        """Log one sample received on ``key``.

        ``log_time_ns``/``publish_time_ns`` are UTC ns (publish defaults to log
        time). ``sequence`` is stored modulo 2**32 (MCAP's field is uint32).
        """
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        _check_time("log_time_ns", log_time_ns)
        _check_time("publish_time_ns", publish)
        data = bytes(payload)
        with self._lock:
            if self._closed:
                self.late_writes += 1
                return
            channel_id = self._channel_for(key)
            self._call("write to", self._writer.add_message, channel_id, log_time_ns, data, publish, int(sequence) & 0xFFFFFFFF)
            self.counts[key] = self.counts.get(key, 0) + 1
            self.bytes_written += len(data)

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
    def _channel_for(self, key: str) -> int:
        channel_id = self._channels.get(key)
        if channel_id is None:
            cls = schema_for_key(key)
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


def read_messages(path: str | os.PathLike, topics: Iterable[str] | None = None) -> Iterator[LoggedMessage]:
    """Messages of ``path`` in log-time order, optionally only those of ``topics`` (exact keys;
    a single string is one topic).

    The file is checked before this returns, so a missing or invalid file raises
    :class:`ConfigError` here, not at the first ``next()``.
    """
    path = os.fspath(path)
    wanted = None if topics is None else [topics] if isinstance(topics, str) else list(topics)
    with _reading(path) as reader:
        reader.get_summary()
    return _iter_messages(path, wanted)


def _iter_messages(path: str, topics: list[str] | None) -> Iterator[LoggedMessage]:
    with _reading(path) as reader:
        for schema, channel, message in _guarded(path, reader.iter_messages(topics=topics, log_time_order=True)):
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
