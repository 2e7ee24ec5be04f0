"""End-to-end timing of the cloud's paths as the vehicle receives them.

For every roadside frame a path used, the path carries the frame's measurement stamp,
when the cloud received it and when the cloud's cycle started; its header has when it
was sent. With the time the vehicle held the path, that splits the detection-to-
vehicle latency into: ``hop_rsu_cloud`` (roadside sensing, encoding and the first
hop), ``wait`` (until the cloud's next cycle), ``cycle`` (fusion, risk, planning,
encoding) and ``hop_cloud_veh`` (the second hop, plus any injected latency).
Clocks of one host agree; across hosts this needs synchronised clocks.
"""

from __future__ import annotations

import collections

import numpy as np

from common.messages import PlannedPath
from common.stats import percentile

PARTS = ("e2e", "hop_rsu_cloud", "wait", "cycle", "hop_cloud_veh")


class PathTiming:
    def __init__(self, keep: int = 10_000):
        self.rows: collections.deque = collections.deque(maxlen=keep)

    def add(self, path: PlannedPath, held_ns: int) -> None:
        if not path.cycle_start_ns:
            return
        for src, stamp in path.input_stamps.items():
            recv = path.input_recv_ns.get(src)
            if not src.startswith("rsu/") or recv is None:
                continue
            self.rows.append(((held_ns - stamp) / 1e6, (recv - stamp) / 1e6, (path.cycle_start_ns - recv) / 1e6,
                              (path.sent_ns - path.cycle_start_ns) / 1e6, (held_ns - path.sent_ns) / 1e6))

    def summary(self) -> dict:
        if not self.rows:
            return {"n": 0}
        arr = np.asarray(self.rows)
        out = {"n": len(arr)}
        for i, name in enumerate(PARTS):
            out[f"{name}_p50_ms"] = round(percentile(arr[:, i], 50), 3)
            out[f"{name}_p90_ms"] = round(percentile(arr[:, i], 90), 3)
        return out
