"""The one place where mcap's, the OS's and the decompressors' exceptions become ours.

Every file of a recording is opened through :func:`open_for_reading` or
:func:`open_for_writing`, and every call into mcap runs inside :func:`reading` or
:func:`writing`; what they let through is a one-line
:class:`~common.errors.RecordingError` that names the file, with the library's
exception as its cause (``raise ... from exc``). Its ``reason``: ``unreadable`` (the
file cannot be opened), ``corrupt`` (not MCAP, truncated, a damaged record or chunk),
``write`` (creating or writing failed).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from typing import BinaryIO

import zstandard
from mcap.exceptions import McapError

from common.errors import RecordingError

# Everything mcap, the OS or a decompressor may raise on a missing, truncated or corrupt file.
READ_ERRORS = (McapError, OSError, EOFError, ValueError, KeyError, IndexError, struct.error, zstandard.ZstdError)
# ... and on a file being written (a full disk, a closed stream, a value mcap cannot pack).
WRITE_ERRORS = (McapError, OSError, struct.error)


def open_for_reading(path: str) -> BinaryIO:
    try:
        return open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"cannot open MCAP file {path}: {exc.strerror or exc}", path=path,
                             reason="unreadable") from exc


def open_for_writing(path: str) -> BinaryIO:
    try:
        return open(path, "wb")
    except OSError as exc:
        raise RecordingError(f"cannot create MCAP log {path}: {exc.strerror or exc}", path=path,
                             reason="write") from exc


@contextmanager
def reading(path: str | os.PathLike) -> Iterator[None]:
    """Reader errors raised inside become ``RecordingError(reason="corrupt")``."""
    try:
        yield
    except RecordingError:
        raise
    except READ_ERRORS as exc:
        raise RecordingError(f"{os.fspath(path)} is not a readable MCAP file: {_first_line(exc)}",
                             path=os.fspath(path), reason="corrupt") from exc


@contextmanager
def writing(path: str | os.PathLike, what: str) -> Iterator[None]:
    """Writer errors raised inside become ``RecordingError(reason="write")``: "cannot <what> MCAP log <path>"."""
    try:
        yield
    except RecordingError:
        raise
    except WRITE_ERRORS as exc:
        raise RecordingError(f"cannot {what} MCAP log {os.fspath(path)}: {_first_line(exc)}", path=os.fspath(path),
                             reason="write") from exc


def _first_line(exc: BaseException) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
