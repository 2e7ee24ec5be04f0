"""The reference association: every group scanned for every track (O(n^2)).

``cloud_agent.fusion.associate`` finds candidate groups through a grid index; a test
checks that it gives exactly this scan's result."""

from __future__ import annotations

import math

from cloud_agent.fusion import _GROUP, DEFAULT_GATE_M, Track, _mean


def associate_bruteforce(tracks: list[Track], gate_m: float = DEFAULT_GATE_M) -> list[Track]:
    """Tracks in source order; each joins the nearest compatible group within ``gate_m`` that
    holds none of its sources (ties to the later group), else starts a group."""
    merged: list[list[Track]] = []
    for t in sorted(tracks, key=lambda t: t.sources):
        best, best_d = None, gate_m
        for group in merged:
            g = group[0]
            if _GROUP.get(g.cls) != _GROUP.get(t.cls) or any(s in t.sources for m in group for s in m.sources):
                continue
            d = math.hypot(g.x - t.x, g.y - t.y)
            if d <= best_d:
                best, best_d = group, d
        if best is None:
            merged.append([t])
        else:
            best.append(t)
    return [_mean(g) for g in merged]
