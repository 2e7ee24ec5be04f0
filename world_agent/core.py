"""The world agent's core: owns the scenario's world clock for the actors that are not
ICVs, and publishes their ground truth on ``vrc/<site>/world/truth``.

The world steps its engine (:class:`world_agent.sumo.SumoEngine`: Eclipse SUMO) in
lockstep with the shared time grid (``t0 + k * 0.1 s``). At the tick of instant k it
moves every ICV it has heard of into the engine at the pose its latest VehicleState gives,
predicted to instant k+1 (so SUMO traffic follows, brakes for and yields to it), steps the
engine to k+1 and publishes the truth of k+1, stamped so: it is out before a roadside unit
samples at k+1, live and in virtual time alike. The ICVs are not in the truth (their truth
is their own state, which every unit and the referee hear). The truth holds the engine's
traffic lights too, one signal per lane into a light (its stop line and state): the world
is the signal controller, and a roadside unit relays what it says to the cloud as SPaT.

A scripted scenario's world is its playback (:class:`world_agent.script.ScriptEngine`): the
actors do not react, so the world hears no states, and it plays every site of a corridor (one
engine per site, each truth on its site's key). A scripted actor's state is exact at any
instant, so the playback publishes the truth of every instant at which a consumer samples
(``grids``: every roadside unit's and vehicle's sampling grid): a unit or a vehicle senses the
exact scripted state at its instant, as if it played the script itself. It ticks
``PLAY_LEAD_NS`` (2 ms) before each instant of the grid and publishes the sampling instants of
the grid period ahead (from the last it published): each truth is out before it is used, a
unit's by 2 ms, the vehicle's (45 and 95 ms after the grid) by more. ``vrc sim`` starts its
clock that much earlier, so that the units' very first sample has its truth too. Live
(``vrc world``) it ticks every ``LIVE_PERIOD_NS`` (200 ms: a wake-up costs more than the
playback), ``LIVE_LEAD_NS`` (50 ms) ahead of the grid, and publishes the units' instants only: a
live vehicle ticks when its process wakes, never exactly on its grid, and takes the newest
truth up to 100 ms ahead of its instant, moved there at each actor's speed, as it does in a
SUMO world.
Before t0 as well: the units sample the scene (as it is at t0) to warm the cloud up.

The engine is handed in (the factory, :func:`world_agent.main.make_core`, starts SUMO or the
playback); the core reads no clock, sleeps not and touches no bus.
"""

from __future__ import annotations

import math

from common import keys
from common.geo import LocalFrame, heading_to_yaw
from common.messages import Message, SignalInfo, TruthActor, VehicleState, WorldTruth, pack_f32
from common.scenario import Scenario
from runtime.core import Core

GRID_NS = 100_000_000  # the time grid every agent samples on
PLAY_LEAD_NS = 2_000_000  # a playback ticks this long before the grid: a unit's truth is out before its sample
LIVE_LEAD_NS = 50_000_000  # live, that long (a process wakes up late by a few ms)
LIVE_PERIOD_NS = 200_000_000  # live, a playback ticks this often (each wake-up of a process costs)
MAX_PREDICT_S = 1.0  # an ICV state older than this is not predicted further
CLOCK_SKEW_NS = 500_000_000  # states stamped further in the future are ignored
MADE_KEPT = 256  # a playback's rows whose TruthActor it keeps


def truth_actors(rows: list[tuple]) -> list[TruthActor]:
    """An engine's actors (id, cls, x, y, yaw, speed, length, width) as the truth has them."""
    return [TruthActor(id=a[0][:256], cls=a[1], x_m=float(a[2]), y_m=float(a[3]), yaw_rad=float(a[4]),
                       speed_mps=min(float(a[5]), 100.0), length_m=min(float(a[6]), 50.0),
                       width_m=min(float(a[7]), 10.0)) for a in rows]


def script_truth(actors, t0_ns: int, stamp_ns: int) -> WorldTruth:
    """The truth a scripted world publishes for ``stamp_ns``: ``actors`` (a scenario's) played
    back to that instant (for a consumer's core driven directly, without a world)."""
    from world_agent.script import ScriptEngine

    engine = ScriptEngine(actors)
    engine.step_to((stamp_ns - t0_ns) / 1e9)
    return WorldTruth(actors=truth_actors(engine.actors()), stamp_ns=stamp_ns)


class WorldCore(Core):
    role = "world"
    publishes = (keys.Topic("truth"),)
    subscribes = (keys.Topic("state"),)

    def __init__(self, scenario: Scenario, t0_ns: int, engine, agent_id: str = "world", *,
                 grids: tuple = (), parts: list | None = None, lead_ns: int = PLAY_LEAD_NS,
                 period_ns: int = GRID_NS):
        self.scenario = scenario
        self.engine = engine
        self.parts = parts or [(scenario.site_id, engine)]  # (site, engine): a scripted corridor plays each site
        self.reacts = getattr(engine, "reacts", True)  # False: a playback (ICVs change nothing in it)
        self.grids = tuple(grids)  # (align_ns, period_ns) of the consumers' sampling: a truth at each instant
        self.agent_id = keys.check_id(agent_id, "world id")
        self.site = scenario.site_id
        self.t0_ns = t0_ns
        self.tick_period_ns = GRID_NS if self.reacts else period_ns  # a playback's: the truths of a period a tick
        self.tick_align_ns = t0_ns if self.reacts else t0_ns - lead_ns
        self.played_ns: int | None = None  # a playback: the last instant it has published the truth of
        self.frame = LocalFrame(scenario.site_params.origin_lat_deg, scenario.site_params.origin_lon_deg)
        self.icvs: dict[str, tuple[VehicleState, float, float]] = {}
        self.last_k: int | None = None
        self.steps = 0
        self.truths = 0
        self.max_actors = 0
        self.actor_ids: set[str] = set()
        self.icv_moves = 0
        self.icv_misses = 0
        self.rejected_future = 0
        self._lines: dict[str, bytes] = {}  # a signal's stop line, packed (it does not move)
        self.signal_changes = 0
        self._signal_states: dict[str, str] = {}
        self._made: dict[int, tuple[tuple, TruthActor]] = {}  # a playback: id(row) -> (row, its TruthActor)

    def on_message(self, key: str, msg: Message, now_ns: int) -> str | None:
        if not isinstance(msg, VehicleState):
            return "not_a_state"
        if msg.stamp_ns > now_ns + CLOCK_SKEW_NS:
            self.rejected_future += 1
            return "future"
        vid = keys.id_from_key(key)
        old = self.icvs.get(vid)
        if old is not None and msg.stamp_ns <= old[0].stamp_ns:
            return "out_of_order"
        x, y = self.frame.to_local(msg.lat_deg, msg.lon_deg)
        self.icvs[vid] = (msg, float(x), float(y))
        return None

    def subscriptions(self) -> list[str]:
        return super().subscriptions() if self.reacts else []  # a playback needs no ICV states

    def instants(self, lo_ns: int, hi_ns: int) -> list[int]:
        """The instants in (lo_ns, hi_ns] at which a consumer samples (``grids``), in order."""
        out = set()
        for align, period in self.grids:
            t = align + -(-(lo_ns + 1 - align) // period) * period  # the grid's first instant after lo
            while t <= hi_ns:
                out.add(t)
                t += period
        return sorted(out)

    def tick(self, now_ns: int) -> list[tuple[str, Message]]:
        if not self.reacts:
            return self._play(now_ns)
        k = (now_ns - self.t0_ns) // GRID_NS
        if k < 0 or (self.last_k is not None and k <= self.last_k):
            return []  # before t0 (the simulator starts at t0), or that instant is done
        self.last_k = k
        target_ns = self.t0_ns + (k + 1) * GRID_NS
        self.stages.start(now_ns)
        for vid, (st, x, y) in self.icvs.items():
            dt = max(0.0, min((target_ns - st.stamp_ns) / 1e9, MAX_PREDICT_S))
            yaw = heading_to_yaw(st.heading_deg)
            ahead = st.speed_mps * dt
            if self.engine.move_icv(vid, x + ahead * math.cos(yaw), y + ahead * math.sin(yaw), yaw, st.speed_mps,
                                    st.length_m, st.width_m):
                self.icv_moves += 1
            else:
                self.icv_misses += 1
        self.stages.lap("icvs")
        self.engine.step_to((k + 1) * GRID_NS / 1e9)
        self.steps += 1
        self.stages.lap("step")
        actors = self._truth_actors(self.engine.actors())
        signals = []
        for sid, state, line, remain in getattr(self.engine, "signals", list)():
            packed = self._lines.get(sid)
            if packed is None:
                packed = self._lines[sid] = pack_f32(line)
            if self._signal_states.get(sid, state) != state:
                self.signal_changes += 1
            self._signal_states[sid] = state
            signals.append(SignalInfo(id=sid[:256], state=state, stop_line=packed,
                                      remain_s=-1.0 if remain < 0 else round(min(remain, 86400.0), 3)))
        self.truths += 1
        self.stages.lap("truth")
        return [(keys.world_truth(self.site), WorldTruth(actors=actors, signals=signals, stamp_ns=target_ns))]

    def _truth_actors(self, rows: list[tuple]) -> list[TruthActor]:
        if self.reacts:
            actors = truth_actors(rows)
        else:  # a playback gives a standing actor's row as the same tuple every time: its TruthActor is made once
            made = self._made
            actors = []
            for row in rows:
                hit = made.get(id(row))
                if hit is None or hit[0] is not row:
                    if len(made) >= MADE_KEPT:  # the moving actors' rows, new each time, do not pile up
                        made.clear()
                    hit = made[id(row)] = (row, truth_actors([row])[0])
                actors.append(hit[1])
        self.max_actors = max(self.max_actors, len(actors))
        self.actor_ids.update(a.id for a in actors)
        return actors

    def _play(self, now_ns: int) -> list[tuple[str, Message]]:
        """A playback's tick: the truth of every site at every sampling instant from now (the
        first tick) or from the last one published to a grid period ahead."""
        hi = now_ns + self.tick_period_ns
        lo = now_ns - 1 if self.played_ns is None else self.played_ns
        if hi <= lo:
            return []
        self.played_ns = hi
        self.stages.start(now_ns)
        out: list[tuple[str, Message]] = []
        instants = self.instants(lo, hi)
        for site, engine in self.parts:
            key = keys.world_truth(site)
            for at_ns in instants:
                engine.step_to((at_ns - self.t0_ns) / 1e9)
                out.append((key, WorldTruth(actors=self._truth_actors(engine.actors()), stamp_ns=at_ns)))
        self.steps += 1
        self.truths += len(out)
        self.stages.lap("truth")
        return out

    def health_counters(self) -> dict[str, int]:
        return {"world_steps": self.steps, "world_actors_max": self.max_actors, "icv_misses": self.icv_misses}

    def summary(self) -> dict:
        return {"backend": self.engine.backend, "steps": self.steps, "truths": self.truths,
                "actors_seen": len(self.actor_ids), "max_actors": self.max_actors,
                "persons_seen": len(getattr(self.engine, "persons_seen", ())),
                "icv_moves": self.icv_moves, "icv_misses": self.icv_misses, "rejected_future": self.rejected_future,
                "signals": len(self._signal_states), "signal_changes": self.signal_changes}
