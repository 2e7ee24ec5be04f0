"""The world's ground truth over time, as actors a consumer can ask at any instant.

A world agent (``world_agent``) publishes :class:`~common.messages.WorldTruth` frames on the
time grid; :class:`TruthHistory` keeps the last few seconds of them and gives one
:class:`TruthTrack` per actor it has seen, with ``state_at(t)`` like a scripted actor's
(:class:`common.scenario.ActorSpec`): linear between two frames, moved on at its speed for
a short while past the newest one, and far away (:data:`FAR`) before the actor appeared and
after it left the world, so that nothing stands where it is not.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

from common.messages import WorldTruth
from common.scenario import ActorState

FAR = 1.0e6  # where an actor is while it is not in the world [m]
KEEP_S = 5.0  # frames older than this (before the newest) are forgotten
MAX_AHEAD_S = 1.0  # past its newest frame an actor is moved on at its speed this long at most
MAX_GAP_S = 0.25  # two frames of an actor further apart than this are not interpolated
RECENT_INSTANTS = 16  # scripted_state: instants remembered per actor
RECENT_ACTORS = 256  # scripted_state: actors remembered (the oldest first forgotten)

_recent: dict[int, tuple[object, dict[float, ActorState]]] = {}  # id(actor) -> (actor, t -> state)


def scripted_state(actor, t: float) -> ActorState:
    """``actor.state_at(t)`` of a scripted actor (:class:`common.scenario.ActorSpec`,
    :class:`common.replay.TrackActor`: a pure function of ``t``), remembered for the last
    ``RECENT_INSTANTS`` instants asked of that actor in this process. In virtual time the
    world's playback and the referee ask for the same instants (the vehicles' sampling
    grid) of the same actors, one after the other: the second gets the state the first
    computed. Never for an actor whose state depends on anything but ``t`` (a
    :class:`TruthTrack`)."""
    if not t or t != t:  # 0.0 and -0.0 are one key, NaN none: asked as they are
        return actor.state_at(t)
    entry = _recent.get(id(actor))
    if entry is None or entry[0] is not actor:  # (the id of an actor gone may be reused)
        if len(_recent) >= RECENT_ACTORS:
            del _recent[next(iter(_recent))]
        entry = _recent[id(actor)] = (actor, {})
    memo = entry[1]
    state = memo.get(t)
    if state is None:
        state = actor.state_at(t)
        if len(memo) >= RECENT_INSTANTS:
            del memo[next(iter(memo))]
        memo[t] = state
    return state


@dataclass
class TruthTrack:
    """One actor of the world: its frames (scenario time [s], x, y, yaw, speed)."""

    id: str
    cls: str
    length_m: float
    width_m: float
    history: TruthHistory
    ts: list = field(default_factory=list)
    rows: list = field(default_factory=list)

    def state_at(self, t: float) -> ActorState:
        ts, rows = self.ts, self.rows
        i = bisect.bisect_right(ts, t)
        if i == 0:
            if not ts or ts[0] - t > self.history.step_s + 1e-9:
                return self._far()
            return self._moved(rows[0], t - ts[0])
        if i == len(ts):
            newest = self.history.newest_s
            if newest is not None and newest > ts[-1] + 1e-9 and t > ts[-1] + 1e-9:
                return self._far()  # a newer frame lacks it: it left the world
            return self._moved(rows[-1], min(t - ts[-1], MAX_AHEAD_S))
        t_a, t_b = ts[i - 1], ts[i]
        a, b = rows[i - 1], rows[i]
        if t_b - t_a > MAX_GAP_S:
            return self._moved(a, min(t - t_a, MAX_AHEAD_S))
        f = (t - t_a) / (t_b - t_a)
        dyaw = math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
        return ActorState(self.id, self.cls, a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * dyaw,
                          a[3] + f * (b[3] - a[3]), self.length_m, self.width_m)

    def _moved(self, row: tuple, dt: float) -> ActorState:
        x, y, yaw, v = row
        return ActorState(self.id, self.cls, x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw), yaw, v,
                          self.length_m, self.width_m)

    def _far(self) -> ActorState:
        return ActorState(self.id, self.cls, FAR, FAR, 0.0, 0.0, self.length_m, self.width_m)


class TruthHistory:
    """The world's truth frames, received in any order; ``t0_ns`` is scenario time 0."""

    def __init__(self, t0_ns: int, step_s: float = 0.1):
        self.t0_ns = t0_ns
        self.step_s = step_s
        self.tracks: dict[str, TruthTrack] = {}
        self.newest_s: float | None = None
        self.frames = 0
        self.stale = 0  # frames older than the newest: the newer one stands

    def add(self, msg: WorldTruth) -> list[TruthTrack]:
        """Take one frame; the tracks of the actors it shows for the first time."""
        t = (msg.stamp_ns - self.t0_ns) / 1e9
        if self.newest_s is not None and t <= self.newest_s:
            self.stale += 1
            return []
        self.newest_s = t
        self.frames += 1
        new = []
        for a in msg.actors:
            tr = self.tracks.get(a.id)
            if tr is None:
                tr = self.tracks[a.id] = TruthTrack(a.id, a.cls, a.length_m, a.width_m, self)
                new.append(tr)
            tr.ts.append(t)
            tr.rows.append((a.x_m, a.y_m, a.yaw_rad, a.speed_mps))
            if tr.ts[0] < t - KEEP_S:
                k = bisect.bisect_left(tr.ts, t - KEEP_S)
                del tr.ts[:k], tr.rows[:k]
        return new
