"""Our messages as an mcap decoder: one :class:`mcap.decoder.DecoderFactory` for every reader.

Any mcap reader decodes a recording of ours with it::

    reader = make_reader(stream, decoder_factories=[MessageDecoderFactory()])
    for schema, channel, message, decoded in reader.iter_decoded_messages():
        ...

A channel of ours has message encoding ``msgpack`` and a schema named after a message
type (``RiskMap``, ...). Its payloads are decoded and validated by
:func:`common.messages.decode` as that type, exactly as an agent accepts them on that
key. A payload that an agent would reject does not stop the iteration: it decodes to
the :class:`~common.errors.DecodeError` that says why. With ``headers_only`` a payload
decodes to its header fields alone (:func:`message_header`, never an error), for
tools that count every message that was on the wire, good or bad.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import msgpack
from mcap.decoder import DecoderFactory
from mcap.records import Schema

from common.errors import DecodeError, MalformedError, SchemaError
from common.messages import INT64_MAX, SCHEMAS, Message, decode
from runtime.recording.schema import MESSAGE_ENCODING


class MessageDecoderFactory(DecoderFactory):
    """Decodes the ``msgpack`` channels of a recording to message dataclasses (or, with
    ``headers_only``, to header dicts). Other message encodings are not ours: ``None``."""

    def __init__(self, *, headers_only: bool = False):
        self.headers_only = headers_only

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != MESSAGE_ENCODING:
            return None
        if self.headers_only:
            return message_header
        cls = SCHEMAS.get(schema.name) if schema is not None else None
        if cls is None:
            what = "no schema" if schema is None else f"schema {schema.name!r}, not a message type of ours,"
            return functools.partial(_refuse, SchemaError, f"the channel has {what} to decode it as")
        return functools.partial(_decode, cls)


class ForeignDecoderFactory(DecoderFactory):
    """The fallback after :class:`MessageDecoderFactory`: a channel in any other encoding
    (a file another tool wrote) decodes to a :class:`MalformedError` (or, with
    ``headers_only``, to no header) instead of ending the iteration."""

    def __init__(self, *, headers_only: bool = False):
        self.headers_only = headers_only

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if self.headers_only:
            return _no_header
        return functools.partial(_refuse, MalformedError, f"message encoding {message_encoding!r}, not msgpack")


def decoder_factories(*, headers_only: bool = False) -> list[DecoderFactory]:
    """What :mod:`runtime.recording.reader` hands mcap's reader: ours, then the fallback."""
    return [MessageDecoderFactory(headers_only=headers_only), ForeignDecoderFactory(headers_only=headers_only)]


def _decode(cls: type, data: bytes) -> Message | DecodeError:
    try:
        return decode(bytes(data), expect=cls)
    except DecodeError as exc:
        return exc


def _refuse(kind: type[DecodeError], text: str, data: bytes) -> DecodeError:
    return kind(text)


def _no_header(data: bytes) -> dict[str, Any]:
    return {}


def message_header(payload: bytes) -> dict[str, Any]:
    """The header fields (source, seq, stamp_ns, sent_ns, schema) of one of our payloads
    and a VehicleState's ``mode``; missing or malformed fields are left out (never raises)."""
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
