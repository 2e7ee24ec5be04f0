"""Vehicles that face a red signal, predicted to stop at its stop line (pure, no I/O).

The risk model sweeps every hazard straight on at its speed for the horizon (``horizon_s``).
A car driving up to a red light would so sweep through the junction it is about to stop
before, and hold a crossing ICV on a green for nothing. The cloud knows which signals are
red (SignalState from the roadside units), so a vehicle whose front's sweep crosses a red
stop line is given the speed that ends that sweep on the line: it is predicted to stop
there (the risk up to the line stays; a vehicle that runs the red is mispredicted, as a
driver who runs one surprises everyone). A vehicle whose front is past the line already is
left as it is: it clears the junction. For the planner's give-way (traffic at constant
velocity over its own horizon) such a vehicle stands: it does not come into the junction.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cloud_agent.risk import Hazard, HazardColumns

HELD_CLASSES = frozenset({"car", "truck", "bus", "cyclist"})  # what a signal holds (a pedestrian has its own)


def _segments(lines: Sequence[np.ndarray]) -> np.ndarray:
    """(S, 4) x0, y0, x1, y1 of every segment of the stop lines."""
    out = [np.concatenate([ln[:-1], ln[1:]], axis=1) for ln in (np.asarray(x, dtype=np.float64).reshape(-1, 2)
                                                                 for x in lines) if len(ln) >= 2]
    return np.concatenate(out) if out else np.zeros((0, 4))


def held_at_red(hazards, lines: Sequence[np.ndarray], horizon_s: float):
    """(swept, standing): ``hazards`` (a list of Hazard or HazardColumns) with every vehicle
    whose front's sweep (``horizon_s`` at its speed) crosses one of the red stop ``lines``
    slowed so that the sweep ends on the nearest such line (for the risk), and with those
    vehicles standing (speed 0, for the planner's give-way); ``(hazards, hazards)`` when
    none is."""
    seg = _segments(lines)
    n = len(hazards)
    if not n or not len(seg) or horizon_s <= 0:
        return hazards, hazards
    if isinstance(hazards, HazardColumns):
        x, y, yaw, v, length = hazards.x_m, hazards.y_m, hazards.yaw_rad, hazards.speed_mps, hazards.length_m
        cls = hazards.cls
    else:
        x, y, yaw, v, length = (np.array([getattr(h, f) for h in hazards], dtype=np.float64)
                                for f in ("x_m", "y_m", "yaw_rad", "speed_mps", "length_m"))
        cls = [h.cls for h in hazards]
    ux, uy = np.cos(yaw), np.sin(yaw)
    px, py = x + ux * length / 2, y + uy * length / 2  # the front
    dx, dy = ux * v * horizon_s, uy * v * horizon_s  # its sweep
    ex, ey = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    # p + t d = a + s e for every hazard x segment: t, s in [0, 1] is a crossing
    den = dx[:, None] * ey[None, :] - dy[:, None] * ex[None, :]
    ax, ay = seg[None, :, 0] - px[:, None], seg[None, :, 1] - py[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax * ey[None, :] - ay * ex[None, :]) / den
        s = (ax * dy[:, None] - ay * dx[:, None]) / den
    hit = (np.abs(den) > 1e-12) & (t >= 0.0) & (t <= 1.0) & (s >= 0.0) & (s <= 1.0)
    hit &= np.array([c in HELD_CLASSES for c in cls])[:, None] & (v > 0.0)[:, None]
    if not hit.any():
        return hazards, hazards
    held = hit.any(axis=1)
    frac = np.where(hit, t, 1.0).min(axis=1)
    return _with_speed(hazards, held, v * frac), _with_speed(hazards, held, np.zeros(n))


def _with_speed(hazards, held: np.ndarray, speed: np.ndarray):
    """``hazards`` with the speed of the ``held`` ones ``speed``."""
    if isinstance(hazards, HazardColumns):
        return HazardColumns(hazards.x_m, hazards.y_m, hazards.yaw_rad, np.where(held, speed, hazards.speed_mps),
                             hazards.length_m, hazards.width_m, list(hazards.cls))
    return [Hazard(x_m=h.x_m, y_m=h.y_m, yaw_rad=h.yaw_rad, speed_mps=float(nv), length_m=h.length_m,
                   width_m=h.width_m, cls=h.cls) if hd else h for h, hd, nv in zip(hazards, held, speed)]
