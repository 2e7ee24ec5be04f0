"""What a recording says about the messages it did not get: per-publisher ``seq`` gaps.

Pure bookkeeping, no I/O: the recorder feeds it as samples arrive (its report goes
into the file's ``seq_gaps`` metadata), ``vrc info`` as it reads a file.
"""

from __future__ import annotations

import json
from typing import Any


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
