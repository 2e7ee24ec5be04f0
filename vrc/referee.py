"""``vrc referee``: scores every vehicle against the scenario's truth.

A vehicle only knows what it senses; whether it touched anything, and how close it
came, is for an observer that knows where every scripted actor really was. The
referee subscribes to every vehicle's state and, for each state, measures the
footprint-to-footprint gap from that vehicle to every actor at the state's scenario
time ``(stamp_ns - t0_ns) / 1e9``, with the pose the state reports (WGS84 position
in the site's local frame, heading, length and width).

Between two consecutive states of a vehicle it checks for contact as well: at 10 m/s
a vehicle moves half a metre per 50 ms state, so a pedestrian could pass its corner
between two samples. Where the two samples cannot rule contact out (the gaps at both
ends are within how far the two boxes can have moved), the vehicle's pose is
interpolated linearly and the actors' states are the scenario's, in 5 ms sub-steps.
Two states further apart than ``MAX_BETWEEN_S`` (a killed or restarted vehicle, lost
states) are not interpolated: what the vehicle did in between is unknown.

A vehicle's states are scored in batches of ``BATCH_STATES`` (and whatever waits when
a verdict or the summary is asked for): the gaps of a batch's states to every actor
in one vectorised call, then each state in order as it came. With a handful of boxes
the cost of a call is in numpy's per-call overhead, not in the boxes; the actors'
poses are taken when a state comes, so the result is the same as scoring each at once.

It runs as its own process in live runs (``vrc referee``, the usual agent flags) and
in-process in ``vrc sim``; it publishes nothing but its liveliness and Health.
In a scenario with a world (``world = "sumo"``) the actors are the world's: each actor
of its truth (``vrc/<site>/world/truth``) joins when it first appears, and its pose at
any instant is the truth's (:class:`common.truth.TruthHistory`).

Its summary, per vehicle: ``min_gap_m`` and ``min_gap_pedestrians_m`` (actor id ->
metres), ``collided`` and ``collisions`` (actor id -> scenario time of the first
contact).
"""

from __future__ import annotations

import math
import sys

import numpy as np

from common import keys
from common.geo import LocalFrame, heading_to_yaw
from common.geometry import boxes_corners, convex_distances
from common.messages import Message, VehicleState, WorldTruth
from common.scenario import Scenario
from common.truth import scripted_state
from runtime.core import Core

SUBSTEP_S = 0.005  # contact check between two states: sub-step [s]
MAX_BETWEEN_S = 0.25  # states further apart than this are not interpolated [s]
BATCH_STATES = 20  # a vehicle's states scored together (1 s of them at 20 Hz)


class _Track:
    """What the referee knows of one vehicle."""

    def __init__(self, n_actors: int):
        self.last_stamp_ns: int | None = None
        self.last: tuple | None = None  # (t, (x, y, yaw, length, width), actor poses (A, 3), gaps (A,))
        self.min_gap = np.full(n_actors, math.inf)
        self.collisions: dict[str, float] = {}  # actor -> first scenario time of contact
        self.states = 0  # states measured (at t >= 0)
        self.not_interpolated = 0  # consecutive states too far apart to interpolate
        self.pending: list[tuple] = []  # (t, (x, y, yaw, length, width), actor poses (A, 3)) not yet scored


class RefereeCore(Core):
    role = "referee"
    publishes = ()  # nothing but its Health (vrc.roster reads these declarations)
    subscribes = (keys.Topic("state"), keys.Topic("truth"))

    def __init__(self, scenario: Scenario, t0_ns: int, agent_id: str = "referee"):
        self.scenario = scenario
        self.agent_id = keys.check_id(agent_id, "referee id")
        self.site = scenario.site_id
        self.t0_ns = t0_ns
        self.tick_period_ns = 1_000_000_000  # it acts on states; the tick only keeps the runner's Health going
        self.frame = LocalFrame(scenario.site_params.origin_lat_deg, scenario.site_params.origin_lon_deg)
        self.actors = list(scenario.actors)
        self.ids = [a.id for a in self.actors]
        self.size = np.array([(a.length_m, a.width_m) for a in self.actors], dtype=np.float64).reshape(-1, 2)
        self.pedestrians = {a.id for a in self.actors if a.cls == "pedestrian"}
        self._moving = [i for i, a in enumerate(self.actors) if any(a.profile.v)]  # the others stand: once
        self._scripted = len(self.actors)  # these are the scenario's (a pure function of time); a world's join after
        self._standing = np.array([(s.x, s.y, s.yaw) for s in (a.state_at(0.0) for a in self.actors)],
                                  dtype=np.float64).reshape(-1, 3)
        self.tracks: dict[str, _Track] = {}
        self.world = None  # the world's truth (a SUMO scenario): its actors join as they appear
        if getattr(scenario, "world", None) is not None:
            from common.truth import TruthHistory

            self.world = TruthHistory(t0_ns)

    # -- inputs -------------------------------------------------------------------
    def on_message(self, key: str, msg: Message, now_ns: int) -> str | None:
        if isinstance(msg, WorldTruth) and self.world is not None:
            for actor in self.world.add(msg):
                self.add_actor(actor)
            return None
        if not isinstance(msg, VehicleState):
            return "not_a_state"
        vid = keys.id_from_key(key)
        track = self._track(vid)
        if track.last_stamp_ns is not None and msg.stamp_ns <= track.last_stamp_ns:
            if msg.stamp_ns == track.last_stamp_ns and self.scenario.sites:
                return None  # a corridor's vehicle sends its state to two sites near a boundary: measured once
            return "out_of_order"  # a late duplicate or an older state: the newer one was measured
        track.last_stamp_ns = msg.stamp_ns
        t = (msg.stamp_ns - self.t0_ns) / 1e9
        if t < 0:
            return None  # the scene starts at t0
        x, y = self.frame.to_local(msg.lat_deg, msg.lon_deg)
        me = (float(x), float(y), heading_to_yaw(msg.heading_deg), msg.length_m, msg.width_m)
        track.pending.append((t, me, self._poses(t)))
        if len(track.pending) >= BATCH_STATES:
            self._score(track)
        return None

    def subscriptions(self) -> list[str]:
        """Its topics at its site, or at every site of a corridor (its frame is the first's)."""
        sites = [s.site_id for s in getattr(self.scenario, "sites", ())] or [self.site]
        # a scripted world's truth is the scenario's own actors, which the referee plays itself at every state
        topics = [t for t in self.subscribes if t.kind != "truth" or self.world is not None]
        return [e for s in sites for e in keys.exprs(topics, s, self.agent_id, self.role)]

    def tick(self, now_ns: int) -> list:
        return []

    def add_actor(self, actor) -> None:
        """One more actor to measure against (``state_at(t)``, ``id``, ``cls``, ``length_m``,
        ``width_m``): from now on, and in every vehicle's last state (as not touching it)."""
        for track in self.tracks.values():  # the states waiting were taken with the actors before it
            self._score(track)
        self.actors.append(actor)
        self.ids.append(actor.id)
        self.size = np.vstack([self.size, [(actor.length_m, actor.width_m)]])
        if actor.cls == "pedestrian":
            self.pedestrians.add(actor.id)
        self._moving.append(len(self.actors) - 1)
        self._standing = np.vstack([self._standing, [(0.0, 0.0, 0.0)]])
        for track in self.tracks.values():
            track.min_gap = np.append(track.min_gap, math.inf)
            if track.last is not None:
                t, me, poses, gaps = track.last
                s = actor.state_at(t)
                track.last = (t, me, np.vstack([poses, [(s.x, s.y, s.yaw)]]), np.append(gaps, math.inf))

    # -- the measurement ----------------------------------------------------------
    def _track(self, vid: str) -> _Track:
        if vid not in self.tracks:
            self.tracks[vid] = _Track(len(self.actors))
        return self.tracks[vid]

    def measure(self, vid: str, t: float, x: float, y: float, yaw: float, length: float, width: float) -> None:
        """Vehicle ``vid`` at pose (x, y [m], yaw [rad]) at scenario time ``t``, scored now
        (after any of its states still waiting): its gap to every actor then and, where
        contact since its previous state is possible, in between."""
        track = self._track(vid)
        track.pending.append((t, (x, y, yaw, length, width), self._poses(t)))
        self._score(track)

    def _score(self, track: _Track) -> None:
        """Score the track's waiting states, in order: the gaps of all of them to every actor
        at once, then each against the state before it (how far the boxes can have moved
        between the two for all of them at once, the sub-steps only where contact is not
        ruled out)."""
        states, track.pending = track.pending, []
        if not states:
            return
        me = np.array([m for _, m, _ in states], dtype=np.float64)  # (B, 5)
        poses = np.array([p for *_, p in states], dtype=np.float64)  # (B, A, 3)
        mine = boxes_corners(me[:, 0], me[:, 1], me[:, 2], me[:, 3], me[:, 4])  # (B, 4, 2)
        theirs = self._corners(poses)  # (B, A, 4, 2)
        n_actors = poses.shape[1]
        gaps = np.zeros((len(states), 0)) if n_actors == 0 else convex_distances(
            np.repeat(mine, n_actors, axis=0), theirs.reshape(-1, 4, 2)).reshape(len(states), n_actors)
        best = gaps.copy()  # each state's gaps, less where it may have touched an actor since the state before
        hit_at: dict[tuple[int, int], float] = {}  # (state, actor) -> the first contact between it and the one before
        before = [track.last] + [(t, m, p, g) for (t, m, p), g in zip(states[:-1], gaps[:-1], strict=True)]
        follow = []  # the states measured against the one before them
        for b, ((t, _, _), prev) in enumerate(zip(states, before, strict=True)):
            if prev is not None and t - prev[0] > MAX_BETWEEN_S:
                track.not_interpolated += 1
            elif prev is not None and t > prev[0]:
                follow.append(b)
        if follow:
            now = [states[b] for b in follow]
            prev = [before[b] for b in follow]
            # how far any point of the vehicle's box and of each actor's can have moved from one to the other
            reach = _displacement(np.array([p[1][:3] for p in prev]), np.array([m[:3] for _, m, _ in now]),
                                  np.array([m[3] for _, m, _ in now]), np.array([m[4] for _, m, _ in now]))[:, None] \
                + _displacement(np.array([p[2] for p in prev]), np.array([q for *_, q in now]),
                                self.size[:, 0], self.size[:, 1])
            g_now = gaps[follow]
            maybe = (g_now > 0.0) & (np.array([p[3] for p in prev]) + g_now <= reach + 1e-6)  # contact not ruled out
            for k in np.flatnonzero(maybe.any(axis=1)):
                b, (t_p, me_p, _, _) = follow[k], prev[k]
                which = np.flatnonzero(maybe[k])
                low, first = self._between(t_p, me_p, states[b][0], states[b][1], which)
                for j, i in enumerate(which):
                    best[b, i] = min(best[b, i], low[j])
                    if first[j] is not None:
                        best[b, i] = 0.0
                        hit_at[b, i] = first[j]
        track.states += len(states)
        track.last = (*states[-1], gaps[-1])
        track.min_gap = np.minimum(track.min_gap, best.min(axis=0)) if n_actors else track.min_gap
        contact = best <= 0.0
        for b in np.flatnonzero(contact.any(axis=1)):  # in order: each actor's first contact
            for i in np.flatnonzero(contact[b]):
                if self.ids[i] not in track.collisions:
                    track.collisions[self.ids[i]] = hit_at.get((b, i), states[b][0])

    def _poses(self, t: float) -> np.ndarray:
        """(A, 3) every actor's x, y, yaw at scenario time ``t``."""
        poses = self._standing.copy()
        for i in self._moving:
            a = self.actors[i]
            # a scripted actor's state at an instant the world's playback (in this process) has played
            # already is the one it computed
            s = scripted_state(a, t) if i < self._scripted else a.state_at(t)
            poses[i] = (s.x, s.y, s.yaw)
        return poses

    def _corners(self, poses: np.ndarray, idx=slice(None)) -> np.ndarray:
        size = self.size[idx]
        return boxes_corners(poses[..., 0], poses[..., 1], poses[..., 2], size[..., 0], size[..., 1])

    def _between(self, t0: float, me0: tuple, t1: float, me1: tuple, idx: np.ndarray):
        """For actors ``idx``: the smallest gap over the sub-steps in (t0, t1) and the
        time of the first contact there (None if none)."""
        n = max(2, math.ceil((t1 - t0) / SUBSTEP_S))
        f = np.arange(1, n) / n  # (K,)
        tk = t0 + f * (t1 - t0)
        dyaw = math.atan2(math.sin(me1[2] - me0[2]), math.cos(me1[2] - me0[2]))
        mine = boxes_corners(me0[0] + f * (me1[0] - me0[0]), me0[1] + f * (me1[1] - me0[1]), me0[2] + f * dyaw,
                             me1[3], me1[4])  # (K, 4, 2)
        poses = np.array([[(s.x, s.y, s.yaw) for s in (self.actors[i].state_at(float(tt)) for tt in tk)]
                          for i in idx], dtype=np.float64)  # (C, K, 3)
        theirs = self._corners(poses, idx[:, None])  # (C, K, 4, 2)
        g = convex_distances(np.broadcast_to(mine, theirs.shape).reshape(-1, 4, 2),
                             theirs.reshape(-1, 4, 2)).reshape(len(idx), len(f))
        contact = g <= 0.0
        first = [float(tk[int(np.argmax(c))]) if c.any() else None for c in contact]
        return g.min(axis=1), first

    # -- outputs ------------------------------------------------------------------
    def verdict(self, vid: str) -> dict:
        """One vehicle's scores (empty, and no collision, for a vehicle never seen)."""
        track = self.tracks.get(vid)
        if track is not None:
            self._score(track)
        gaps = {} if track is None else \
            {aid: round(float(g), 3) for aid, g in zip(self.ids, track.min_gap, strict=False) if g < math.inf}
        collisions = {} if track is None else {k: round(v, 3) for k, v in track.collisions.items()}
        return {
            "min_gap_m": gaps,
            "min_gap_pedestrians_m": {k: v for k, v in gaps.items() if k in self.pedestrians},
            "collided": bool(collisions),
            "collisions": collisions,
        }

    def summary(self) -> dict:
        for track in self.tracks.values():
            self._score(track)
        vids = [v.id for v in self.scenario.icvs] + sorted(set(self.tracks) - {v.id for v in self.scenario.icvs})
        return {
            "vehicles": {vid: self.verdict(vid) for vid in vids},
            "states": {vid: t.states for vid, t in self.tracks.items()},
            "not_interpolated": {vid: t.not_interpolated for vid, t in self.tracks.items()},
        }


def _displacement(p: np.ndarray, q: np.ndarray, length, width):
    """An upper bound on how far any point of a box moved from pose ``p`` to ``q``
    (x, y, yaw in the last axis)."""
    dyaw = np.abs(np.arctan2(np.sin(q[..., 2] - p[..., 2]), np.cos(q[..., 2] - p[..., 2])))
    return np.hypot(q[..., 0] - p[..., 0], q[..., 1] - p[..., 1]) + dyaw * np.hypot(length, width) / 2


def make_core(sc, agent_id: str, t0_ns: int, seed: int, **_options) -> RefereeCore:
    """The referee's core (the roster's factory)."""
    return RefereeCore(sc, t0_ns, agent_id=agent_id)


def main(argv: list[str] | None = None) -> int:
    from runtime.agentmain import agent_parser, guard, run_agent

    p = agent_parser("vrc referee", "The referee: watches every vehicle's state and measures, against the "
                     "scenario's truth, its collisions and its smallest gap to every actor (summary: per vehicle "
                     "min_gap_m, min_gap_pedestrians_m, collided, collisions).", "referee id", default_id="referee")
    args = p.parse_args(argv)
    return guard(lambda: run_agent(args, lambda sc: make_core(sc, args.id, args.t0_ns, args.seed)))


if __name__ == "__main__":
    sys.exit(main())
