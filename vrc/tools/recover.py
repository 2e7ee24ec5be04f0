"""``vrc recover BROKEN OUT``: rescue a truncated MCAP file (a recorder killed mid-write).

The data section is walked record by record (opcode, length, body) up to the last
complete one; schemas, channels, messages (from every complete chunk), metadata and
attachments are kept with their ids' meaning, times and sequence numbers. A chunk cut
off at the end is not given up: its compressed prefix is decompressed as far as it
goes and every message record complete in it is rescued too. OUT is a new, valid,
indexed MCAP (zstd chunks, summary and statistics) that any reader opens. The report
says what was rescued and what was lost: the file's bytes that could not be used and,
from the cut chunk's header, the log-time span whose messages are gone.

A file that is already complete is copied record by record the same way (nothing lost).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import struct
import sys
from dataclasses import dataclass, field
from typing import Any

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from common.errors import ConfigError, RecordingError
from runtime.agentmain import ArgParser, guard
from runtime.recording.errors import open_for_reading, open_for_writing, reading, writing

MAGIC = b"\x89MCAP0\r\n"
_REC_HEAD = struct.Struct("<BQ")  # opcode, length
_CHUNK_HEAD = struct.Struct("<QQQI")  # message start, message end, uncompressed size, crc


@dataclass
class Recovery:
    """What was found in a broken file and what made it into the output."""

    input_bytes: int = 0
    used_bytes: int = 0  # the prefix of the input whose records were all read
    complete: bool = False  # the input had its footer: nothing was lost
    messages: dict[str, int] = field(default_factory=dict)  # per topic
    from_partial_chunk: int = 0  # messages rescued from the cut-off chunk
    schemas: int = 0
    channels: int = 0
    metadata: int = 0
    attachments: int = 0
    last_log_time_ns: int | None = None
    lost_span_ns: tuple[int, int] | None = None  # log-time span of the cut chunk after what was rescued
    lost_uncompressed_bytes: int = 0  # of the cut chunk's records
    stop_reason: str = ""

    @property
    def lost_bytes(self) -> int:
        return self.input_bytes - self.used_bytes

    def to_dict(self) -> dict[str, Any]:
        return {"input_bytes": self.input_bytes, "used_bytes": self.used_bytes, "lost_bytes": self.lost_bytes,
                "complete": self.complete, "messages": dict(sorted(self.messages.items())),
                "messages_total": sum(self.messages.values()), "from_partial_chunk": self.from_partial_chunk,
                "schemas": self.schemas, "channels": self.channels, "metadata": self.metadata,
                "attachments": self.attachments, "last_log_time_ns": self.last_log_time_ns,
                "lost_span_ns": list(self.lost_span_ns) if self.lost_span_ns else None,
                "lost_uncompressed_bytes": self.lost_uncompressed_bytes, "stop_reason": self.stop_reason}


class _Out:
    """The output writer; maps the input's schema and channel ids to the output's."""

    def __init__(self, stream: io.BufferedWriter, rec: Recovery):
        self.writer = Writer(stream, compression=CompressionType.ZSTD, chunk_size=1024 * 1024)
        self.rec = rec
        self.started = False
        self.schemas: dict[int, int] = {0: 0}
        self.channels: dict[int, tuple[int, str]] = {}
        self.schema_keys: dict[tuple, int] = {}
        self.channel_keys: dict[tuple, int] = {}

    def header(self, h: Header | None) -> None:
        if not self.started:
            self.writer.start(profile=h.profile if h else "", library=(h.library if h else "") + " (recovered)")
            self.started = True

    def take(self, record: Any, partial: bool = False) -> None:
        self.header(None)
        if isinstance(record, Schema):
            key = (record.name, record.encoding, bytes(record.data))
            if record.id not in self.schemas:
                if key not in self.schema_keys:
                    self.schema_keys[key] = self.writer.register_schema(record.name, record.encoding,
                                                                        bytes(record.data))
                    self.rec.schemas += 1
                self.schemas[record.id] = self.schema_keys[key]
        elif isinstance(record, Channel):
            if record.id not in self.channels:
                key = (record.topic, record.message_encoding, self.schemas.get(record.schema_id, 0),
                       tuple(sorted(record.metadata.items())))
                if key not in self.channel_keys:
                    self.channel_keys[key] = self.writer.register_channel(
                        record.topic, record.message_encoding, self.schemas.get(record.schema_id, 0),
                        dict(record.metadata))
                    self.rec.channels += 1
                self.channels[record.id] = (self.channel_keys[key], record.topic)
        elif isinstance(record, Message):
            if record.channel_id not in self.channels:
                return  # its channel record was lost: it cannot be written meaningfully
            cid, topic = self.channels[record.channel_id]
            self.writer.add_message(cid, record.log_time, bytes(record.data), record.publish_time, record.sequence)
            self.rec.messages[topic] = self.rec.messages.get(topic, 0) + 1
            self.rec.from_partial_chunk += int(partial)
            last = self.rec.last_log_time_ns
            self.rec.last_log_time_ns = record.log_time if last is None else max(last, record.log_time)
        elif isinstance(record, Metadata):
            self.writer.add_metadata(record.name, dict(record.metadata))
            self.rec.metadata += 1
        elif isinstance(record, Attachment):
            self.writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                       bytes(record.data))
            self.rec.attachments += 1

    def finish(self) -> None:
        self.header(None)
        self.writer.finish()


_READERS = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.METADATA: Metadata,
            Opcode.ATTACHMENT: Attachment, Opcode.HEADER: Header}


def _parse(opcode: int, body: bytes) -> Any:
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.MESSAGE:
        return Message.read(stream, len(body))
    if opcode == Opcode.CHUNK:
        return Chunk.read(stream)
    cls = _READERS.get(opcode)
    return cls.read(stream) if cls is not None else None


def _inner_records(data: bytes) -> tuple[list[Any], int]:
    """Complete records (schema, channel, message) in a chunk's uncompressed bytes, and
    how many bytes they took."""
    out, pos = [], 0
    while pos + _REC_HEAD.size <= len(data):
        opcode, length = _REC_HEAD.unpack_from(data, pos)
        end = pos + _REC_HEAD.size + length
        if end > len(data):
            break
        if opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            try:
                out.append(_parse(opcode, data[pos + _REC_HEAD.size:end]))
            except Exception:  # a record the writer did not finish is as good as absent
                break
        pos = end
    return out, pos


def _decompress(compression: str, data: bytes, size: int, partial: bool) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        if not partial:
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        return zstandard.ZstdDecompressor().decompressobj().decompress(data)  # as far as it goes
    if compression == "lz4":
        if not partial:
            return lz4.frame.decompress(data)
        return lz4.frame.LZ4FrameDecompressor().decompress(data)
    raise RecordingError(f"unsupported chunk compression {compression!r}", reason="corrupt")


def _partial_chunk(body: bytes, out: _Out, rec: Recovery) -> None:
    """Rescue what a chunk cut off at ``len(body)`` still holds."""
    if len(body) < _CHUNK_HEAD.size + 4:
        return
    start, end, size, _crc = _CHUNK_HEAD.unpack_from(body, 0)
    pos = _CHUNK_HEAD.size
    (clen,) = struct.unpack_from("<I", body, pos)
    pos += 4
    if pos + clen + 8 > len(body):
        rec.lost_span_ns, rec.lost_uncompressed_bytes = (start, end), size
        return
    compression = body[pos:pos + clen].decode("utf-8", "replace")
    pos += clen + 8  # the records' length
    try:
        data = _decompress(compression, body[pos:], size, partial=True)
    except Exception:
        data = b""
    records, used = _inner_records(data)
    for r in records:
        out.take(r, partial=True)
    rec.lost_uncompressed_bytes = max(0, size - used)
    first = rec.last_log_time_ns if rec.last_log_time_ns is not None and rec.last_log_time_ns >= start else start
    if rec.lost_uncompressed_bytes:
        rec.lost_span_ns = (first, end)


def recover(src: str | os.PathLike, dst: str | os.PathLike) -> Recovery:
    """Write every complete record of ``src`` (possibly truncated) into a valid MCAP ``dst``."""
    src, dst = os.fspath(src), os.fspath(dst)
    with open_for_reading(src) as fh, reading(src):
        data = fh.read()
    if not data.startswith(MAGIC[:min(len(data), len(MAGIC))]) or len(data) == 0:
        raise RecordingError(f"{src} is not an MCAP file (no MCAP magic at its start)", path=src, reason="corrupt")
    if os.path.abspath(src) == os.path.abspath(dst):
        raise ConfigError("BROKEN and OUT must be different files")
    rec = Recovery(input_bytes=len(data))
    with open_for_writing(dst) as stream, writing(dst, "write the rescued records to"):
        out = _Out(stream, rec)
        pos = len(MAGIC)
        rec.used_bytes = min(pos, len(data))
        rec.stop_reason = "truncated in the magic" if len(data) < len(MAGIC) else ""
        while not rec.stop_reason:
            if pos + _REC_HEAD.size > len(data):
                rec.stop_reason = "end of file" if pos == len(data) else "truncated in a record header"
                break
            opcode, length = _REC_HEAD.unpack_from(data, pos)
            body_start = pos + _REC_HEAD.size
            end = body_start + length
            if end > len(data):
                rec.stop_reason = f"truncated in a {_name(opcode)} record"
                if opcode == Opcode.CHUNK:
                    _partial_chunk(data[body_start:], out, rec)
                break
            body = data[body_start:end]
            if opcode == Opcode.DATA_END or opcode == Opcode.FOOTER:
                rec.complete = opcode == Opcode.FOOTER or _has_footer(data)
                rec.used_bytes = len(data) if rec.complete else end
                rec.stop_reason = "complete file" if rec.complete else "summary section truncated"
                break
            try:
                record = _parse(opcode, body)
                if isinstance(record, Header):
                    out.header(record)
                elif isinstance(record, Chunk):
                    inner = _decompress(record.compression, bytes(record.data), record.uncompressed_size, False)
                    records, _ = _inner_records(inner)
                    for r in records:
                        out.take(r)
                elif record is not None:
                    out.take(record)
            except Exception as exc:  # a corrupt record: keep what came before it
                rec.stop_reason = f"unreadable {_name(opcode)} record at byte {pos}: {type(exc).__name__}"
                break
            pos = end
            rec.used_bytes = pos
        out.finish()
    return rec


def _has_footer(data: bytes) -> bool:
    return len(data) >= 2 * len(MAGIC) and data.endswith(MAGIC)


def _name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"unknown (opcode {opcode:#x})"


def render(rec: Recovery, src: str, dst: str) -> str:
    total = sum(rec.messages.values())
    lines = [f"{src}: {rec.input_bytes} bytes, {rec.stop_reason}"]
    lines.append(f"rescued {total} messages on {len(rec.messages)} topics "
                 f"({rec.from_partial_chunk} from the cut chunk),"
                 f" {rec.schemas} schemas, {rec.channels} channels, {rec.metadata} metadata records, "
                 f"{rec.attachments} attachments -> {dst}")
    if rec.complete:
        lines.append("lost: nothing (the file was complete)")
    else:
        lost = f"lost: {rec.lost_bytes} bytes of the file ({100 * rec.lost_bytes / max(rec.input_bytes, 1):.1f} %)"
        if rec.lost_span_ns:
            a, b = rec.lost_span_ns
            lost += (f"; the cut chunk's messages logged in the last {(b - a) / 1e9:.3f} s "
                     f"({rec.lost_uncompressed_bytes} uncompressed bytes)")
        lines.append(lost + "; and the summary section (rebuilt)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc recover", description="Rescue every complete record of a truncated MCAP file (e.g. "
                  "from a killed recorder) into a valid, indexed MCAP, and say how much was lost.",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("broken", help="the truncated MCAP file")
    p.add_argument("out", help="the MCAP file to write")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    args = p.parse_args(argv)

    def body() -> int:
        rec = recover(args.broken, args.out)
        print(json.dumps(rec.to_dict(), indent=2) if args.json else render(rec, args.broken, args.out))
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
