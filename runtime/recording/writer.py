"""Writing what was on the wire to MCAP: one file (:class:`McapLog`) or a series of
splits (:class:`RotatingMcapLog`).

One MCAP channel per key expression (topic = the key, message encoding ``msgpack``);
one schema per message type (:mod:`runtime.recording.schema`). Keys that
:func:`common.keys.schema_for_key` does not know get a channel with schema id 0.
Payloads are stored exactly as they were received, never re-encoded.

Times are UTC nanoseconds: ``log_time_ns`` when the recorder received a sample,
``publish_time_ns`` when it was sent (the message's ``sent_ns`` if known). A failure
of the file or of mcap is a :class:`~common.errors.RecordingError` (``reason``
``write``); a bad argument a :class:`~common.errors.ConfigError`.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from common.errors import ConfigError, RecordingError
from common.keys import schema_for_key
from runtime.recording.errors import open_for_writing, writing
from runtime.recording.schema import MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING, schema_text

UINT64_MAX = 2**64 - 1
DEFAULT_FLUSH_PERIOD_S = 1.0

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE,
                "": CompressionType.NONE}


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
        if compression not in _COMPRESSION:
            raise ConfigError(f"MCAP compression {compression!r} is not one of zstd, lz4, none")
        self._stream = open_for_writing(self.path)
        try:
            with writing(self.path, "start"):
                self._writer = Writer(self._stream, chunk_size=chunk_size, compression=_COMPRESSION[compression])
                self._writer.start(profile=PROFILE, library=f"riskocc-vrc ({LIBRARY_IDENTIFIER})")
        except BaseException:
            self._stream.close()
            raise
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)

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
            self._call("write to", self._writer.add_message, channel_id, log_time_ns, data, publish,
                       int(sequence) & 0xFFFFFFFF)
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
        self._call("flush", self._writer.flush)  # the chunk in progress, then the stream (mcap >= 1.5)
        self._last_flush_ns = self._clock_ns()
        self._dirty = False
        self.flushes += 1
        self.flushed_messages = self._n

    def _channel_for(self, key: str, schema_key: str) -> int:
        channel_id = self._channels.get(key)
        if channel_id is None:
            cls = schema_for_key(schema_key)
            schema_id = 0 if cls is None else self._schema_for(cls)
            channel_id = self._call("register a channel in", self._writer.register_channel, key, MESSAGE_ENCODING,
                                    schema_id, {})
            self._channels[key] = channel_id
        return channel_id

    def _schema_for(self, cls: type) -> int:
        schema_id = self._schemas.get(cls)
        if schema_id is None:
            schema_id = self._call("register a schema in", self._writer.register_schema, cls.SCHEMA, SCHEMA_ENCODING,
                                   schema_text(cls))
            self._schemas[cls] = schema_id
        return schema_id

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise RecordingError(f"cannot {what} MCAP log {self.path}: it is closed", path=self.path, reason="write")

    def _call(self, what: str, fn: Any, *args: Any) -> Any:
        with writing(self.path, what):
            return fn(*args)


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


def _check_time(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= UINT64_MAX:
        raise ConfigError(f"{name} must be an integer in [0, 2**64) ns, got {value!r}")
