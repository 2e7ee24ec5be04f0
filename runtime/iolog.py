"""An agent's own I/O log (``--log-io FILE``): what it received after impairment and
what it sent, with the times its runner saw, so that the run can be replayed into
the same core exactly (:mod:`vrc.tools.verify`).

An MCAP file (written by :class:`~runtime.recording.McapLog`, flushed every second) with
topics ``in/<key>`` (a payload as it was handed to the core: after the
receive-side link, the decoder and the runner's limits; what they rejected is
counted in the agent's summary, not logged), ``out/<key>`` (as published) and
``alive/<key>`` / ``gone/<key>`` (presence events as the core saw them, empty
payload). ``log_time`` is the runner's ``now`` [UTC ns] at that step (wall clock
live, virtual in ``vrc sim``). Metadata record ``io``: role, id, site, ``t0_ns``,
seed and the agent's arguments that decide what its core computes (``ARG_KEYS``)
as JSON; the scenario file is attached as
``scenario.toml``. An existing file is not overwritten: the log goes to
``<stem>.2<suffix>`` (then ``.3``, ...), so a restarted agent keeps both.
"""

from __future__ import annotations

import json
import os
from typing import Any

from runtime.recording import McapLog

DIRECTIONS = ("in", "out", "alive", "gone")
# the arguments that decide what a core computes (no host paths, endpoints or file names)
ARG_KEYS = ("id", "site", "t0_ns", "duration", "latency", "drop", "link", "outage", "seed", "cycle")


class IoLog:
    """Callable as the runner's ``io_log(direction, key, payload, now_ns)``."""

    def __init__(self, path: str | os.PathLike, *, role: str, agent_id: str, site: str, t0_ns: int, seed: int,
                 args: dict[str, Any] | None = None, scenario_path: str | None = None):
        path = free_path(path)
        self.path = path
        kept = {k: v for k, v in (args or {}).items() if k in ARG_KEYS}
        meta = {"io": {"role": role, "id": agent_id, "site": site, "t0_ns": str(t0_ns), "seed": str(seed),
                       "args": json.dumps(kept, default=str, sort_keys=True)}}
        self.log = McapLog(path, metadata=meta)
        if scenario_path:
            with open(scenario_path, "rb") as fh:
                self.log.add_attachment("scenario.toml", fh.read(), "application/toml", log_time_ns=max(t0_ns, 0))
        self.counts = {d: 0 for d in DIRECTIONS}

    def __call__(self, direction: str, key: str, payload: bytes, now_ns: int) -> None:
        self.counts[direction] += 1
        self.log.write(f"{direction}/{key}", payload, log_time_ns=now_ns, schema_key=key)

    def close(self) -> None:
        self.log.close()

    def __enter__(self) -> IoLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def free_path(path: str | os.PathLike) -> str:
    """``path``, or ``<stem>.2<suffix>``, ``.3``, ... if it exists: a restarted agent
    (``vrc launch --fault start:...``) keeps the log of the instance before it."""
    path = os.fspath(path)
    if not os.path.exists(path):
        return path
    root, ext = os.path.splitext(path)
    n = 2
    while os.path.exists(f"{root}.{n}{ext}"):
        n += 1
    return f"{root}.{n}{ext}"


def split_topic(topic: str) -> tuple[str, str]:
    """``("in", "vrc/x1/rsu/rsu-1/objects")`` from ``"in/vrc/x1/rsu/rsu-1/objects"``."""
    direction, _, key = topic.partition("/")
    return direction, key
