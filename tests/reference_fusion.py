"""The reference association and ego removal: every group scanned for every track,
every track for every ICV (O(n^2)).

``cloud_agent.fusion.associate`` and ``remove_egos`` look only at the pairs near
enough to matter; tests check that they give exactly these scans' results."""

from __future__ import annotations

import math

from cloud_agent.fusion import _GROUP, DEFAULT_EGO_GATE_M, DEFAULT_GATE_M, Track, _mean, could_be_ego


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


def remove_egos_scan(tracks: list[Track], egos: list[Track], gate_m: float = DEFAULT_EGO_GATE_M,
                     ages_s: list[float] | None = None) -> tuple[list[Track], int]:
    """Every track that could be an ICV within ``gate_m`` of it goes; then each ICV that
    matched none takes the nearest candidate left within ``gate_m + 0.5 * speed * age``."""
    ages = [max(ages_s[i] if ages_s else 0.0, 0.0) for i in range(len(egos))]
    out, removed, matched = [], 0, set()
    for t in tracks:
        hit = [i for i, e in enumerate(egos)
               if math.hypot(t.x - e.x, t.y - e.y) <= gate_m and could_be_ego(t, e, ages[i])]
        if hit:
            removed += 1
            matched.update(hit)
        else:
            out.append(t)
    for i, e in enumerate(egos):
        if i in matched:
            continue
        grown = gate_m + 0.5 * e.speed * ages[i]
        near = [(math.hypot(t.x - e.x, t.y - e.y), j) for j, t in enumerate(out) if could_be_ego(t, e, ages[i])]
        near = [(d, j) for d, j in near if d <= grown]
        if near:
            out.pop(min(near)[1])
            removed += 1
    return out, removed
