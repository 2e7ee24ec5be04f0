"""One error tree for the whole project.

::

    VrcError                      base: the CLI catches it, prints "Error: ..." and exits 2
    +-- ConfigError               a bad CLI argument, config or scenario file (names the field)
    +-- DecodeError               a message that cannot be accepted (``reason`` is a short tag)
    |   +-- MalformedError        not msgpack, not a map, or an absurd size
    |   +-- SchemaError           unknown schema name or version, or schema/key mismatch
    |   +-- FieldError            a missing field, a wrong type, NaN/inf, out-of-range value
    +-- BusError                  the transport failed (zenoh open, connect)
    +-- RecordingError            an MCAP recording cannot be read or written (``reason`` is a short tag)

Library exceptions are converted at the boundary with ``raise ... from exc``. Values are
checked against declarative specs by :mod:`common.config`, which words every failure
the same way: ``<where>.<field>: expected <what>, got <value>``.
"""

from __future__ import annotations


class VrcError(Exception):
    """Base of every error this project raises on purpose."""


class ConfigError(VrcError):
    """A configuration, scenario or command-line value is wrong.

    ``field`` names the offending key's path (``cloud.planner.threshold``) where there is
    one, ``reason`` is the same kind of tag a :class:`DecodeError` carries."""

    reason = "config"

    def __init__(self, message: str, *, field: str | None = None, reason: str | None = None):
        super().__init__(message)
        self.field = field
        if reason is not None:
            self.reason = reason


class BusError(VrcError):
    """The message bus could not be opened or used."""


class RecordingError(VrcError):
    """An MCAP recording could not be read or written.

    ``reason`` is a stable short tag: ``unreadable`` (the file cannot be opened),
    ``corrupt`` (not MCAP, truncated, or a damaged record or chunk) or ``write``
    (creating or writing a recording failed); ``path`` names the file.
    """

    reason = "recording"

    def __init__(self, message: str, *, path: str | None = None, reason: str | None = None):
        super().__init__(message)
        self.path = path
        if reason is not None:
            self.reason = reason


class DecodeError(VrcError):
    """A received payload was rejected.

    ``reason`` is a stable short tag that receivers count by (``malformed``,
    ``schema``, ``missing_field``, ``wrong_type``, ``not_finite``, ``out_of_range``,
    ``oversize``); ``field`` names the offending field where there is one.
    """

    reason = "decode"

    def __init__(self, message: str, *, field: str | None = None, reason: str | None = None):
        super().__init__(message)
        self.field = field
        if reason is not None:
            self.reason = reason


class MalformedError(DecodeError):
    reason = "malformed"


class SchemaError(DecodeError):
    reason = "schema"


class FieldError(DecodeError):
    reason = "field"
