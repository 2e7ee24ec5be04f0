"""Reading a recording back: its messages raw (:func:`read_messages`) or decoded by
our mcap decoder (:func:`read_decoded`), its metadata, attachments and summary.

Each function opens the file, reads what it needs and closes it. A file that cannot
be opened, or that is not a readable MCAP file (truncated, corrupt), raises a
one-line :class:`~common.errors.RecordingError` naming it (see
:mod:`runtime.recording.errors`); a payload that does not decode never does.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from mcap.decoder import DecoderFactory
from mcap.reader import McapReader, make_reader

from common.errors import DecodeError
from runtime.recording.decoder import decoder_factories
from runtime.recording.errors import open_for_reading, reading


@dataclass(frozen=True, slots=True)
class LoggedMessage:
    """One logged sample: its key (topic), schema name ("" if none), times [UTC ns] and raw payload."""

    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class DecodedMessage:
    """A :class:`LoggedMessage` with what our decoder made of its payload: ``message``
    (the :class:`~common.messages.Message`, or the header dict with ``headers_only``;
    None when the payload was rejected) and ``error`` (the
    :class:`~common.errors.DecodeError` that rejected it, else None)."""

    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    payload: bytes
    message: Any
    error: DecodeError | None


@contextmanager
def open_reader(path: str | os.PathLike, factories: Iterable[DecoderFactory] = ()) -> Iterator[McapReader]:
    """An mcap reader over ``path`` (closed on exit); reader errors inside the block
    become a :class:`~common.errors.RecordingError`."""
    path = os.fspath(path)
    with open_for_reading(path) as stream, reading(path):
        yield make_reader(stream, decoder_factories=factories)


def _topics(topics: Iterable[str] | str | None) -> list[str] | None:
    return None if topics is None else [topics] if isinstance(topics, str) else list(topics)


def read_messages(path: str | os.PathLike, topics: Iterable[str] | str | None = None, *,
                  log_time_order: bool = True) -> Iterator[LoggedMessage]:
    """Messages of ``path`` in log-time order (or, with ``log_time_order=False``, in the
    order they were written), optionally only those of ``topics`` (exact keys; a single
    string is one topic).

    The file is checked before this returns, so a missing or invalid file raises
    here, not at the first ``next()``.
    """
    path, wanted = os.fspath(path), _topics(topics)
    _check(path)
    return _iter_messages(path, wanted, log_time_order)


def _iter_messages(path: str, topics: list[str] | None, log_time_order: bool) -> Iterator[LoggedMessage]:
    with open_reader(path) as reader:
        for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=log_time_order):
            yield LoggedMessage(channel.topic, schema.name if schema is not None else "", message.log_time,
                                message.publish_time, message.sequence, bytes(message.data))


def read_decoded(path: str | os.PathLike, topics: Iterable[str] | str | None = None, *,
                 log_time_order: bool = True, headers_only: bool = False) -> Iterator[DecodedMessage]:
    """As :func:`read_messages`, each message decoded by
    :class:`~runtime.recording.decoder.MessageDecoderFactory` through mcap's
    ``iter_decoded_messages``: as the message type its channel's schema names (what an
    agent would accept on that key), or with ``headers_only`` to its header fields."""
    path, wanted = os.fspath(path), _topics(topics)
    _check(path)
    return _iter_decoded(path, wanted, log_time_order, headers_only)


def _iter_decoded(path: str, topics: list[str] | None, log_time_order: bool,
                  headers_only: bool) -> Iterator[DecodedMessage]:
    with open_reader(path, decoder_factories(headers_only=headers_only)) as reader:
        for schema, channel, message, value in reader.iter_decoded_messages(topics=topics,
                                                                            log_time_order=log_time_order):
            error = value if isinstance(value, DecodeError) else None
            yield DecodedMessage(channel.topic, schema.name if schema is not None else "", message.log_time,
                                 message.publish_time, message.sequence, bytes(message.data),
                                 None if error is not None else value, error)


def _check(path: str) -> None:
    with open_reader(path) as reader:
        reader.get_summary()


def topic_counts(path: str | os.PathLike) -> dict[str, int]:
    """Messages per topic, from the summary statistics when present, else by reading every message."""
    path = os.fspath(path)
    with open_reader(path) as reader:
        summary = reader.get_summary()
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
    with open_reader(path) as reader:
        summary = reader.get_summary()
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
    with open_reader(path) as reader:
        return {a.name: bytes(a.data) for a in reader.iter_attachments()}


def read_metadata(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """All metadata records (name -> {key: value}); records sharing a name are merged, later wins."""
    out: dict[str, dict[str, str]] = {}
    with open_reader(path) as reader:
        for record in reader.iter_metadata():
            out.setdefault(record.name, {}).update(record.metadata)
    return out
