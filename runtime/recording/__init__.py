"""Recordings: everything on the wire logged to MCAP, and read back.

=============  ==============================================================
``schema``     the JSON Schema of each message type (the files' schema records)
``writer``     :class:`McapLog` (one file, flushed every period), :class:`RotatingMcapLog`
``decoder``    :class:`MessageDecoderFactory`: our msgpack messages for any mcap reader
``reader``     :func:`read_messages`, :func:`read_decoded`, metadata, attachments, summary
``sequence``   :class:`SeqTracker`: per-publisher ``seq`` gaps
``errors``     where mcap's and the OS's exceptions become a ``RecordingError``
=============  ==============================================================

The wire format: one channel per key (topic = the key, message encoding
``msgpack``), one schema per message type (name = its ``SCHEMA``, encoding
``jsonschema``), profile ``vrc``; times are UTC ns. Only mcap's public API is used.
"""

from runtime.recording.decoder import MessageDecoderFactory, message_header
from runtime.recording.reader import (
    DecodedMessage,
    LoggedMessage,
    file_summary,
    read_attachments,
    read_decoded,
    read_messages,
    read_metadata,
    topic_counts,
)
from runtime.recording.schema import MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING, json_schema
from runtime.recording.sequence import SeqTracker
from runtime.recording.writer import DEFAULT_FLUSH_PERIOD_S, McapLog, RotatingMcapLog

__all__ = [
    "DEFAULT_FLUSH_PERIOD_S",
    "MESSAGE_ENCODING",
    "PROFILE",
    "SCHEMA_ENCODING",
    "DecodedMessage",
    "LoggedMessage",
    "McapLog",
    "MessageDecoderFactory",
    "RotatingMcapLog",
    "SeqTracker",
    "file_summary",
    "json_schema",
    "message_header",
    "read_attachments",
    "read_decoded",
    "read_messages",
    "read_metadata",
    "topic_counts",
]
