"""The playback of a scripted scenario: the world agent's engine when the scenario has no
simulator (``world = "script"``, the default).

A scripted actor (:class:`common.scenario.ActorSpec`, or a recorded track of an imported
scene, :class:`common.replay.TrackActor`) is a function of time: its state at an instant is
exact, whatever the instant. :class:`ScriptEngine` has :class:`world_agent.sumo.SumoEngine`'s
interface: ``step_to`` sets the time, ``actors()`` gives every actor's state then (id, cls, x,
y, yaw, speed, length, width, in the scenario's order) and ``move_icv`` accepts an ICV and
ignores it (a scripted actor does not react to anything). Before scenario time 0 the scene
is as it is at 0 (the units sample it before t0 so, to warm the cloud's tracks up).

An actor that never moves is evaluated once.
"""

from __future__ import annotations

from common.truth import scripted_state

IN_WORLD_M = 100_000.0  # an actor farther than this from the site's origin is not in the world (the truth's range)


def _row(s) -> tuple:
    return s.id, s.cls, s.x, s.y, s.yaw, s.speed, s.length, s.width


class ScriptEngine:
    """The scripted actors of one site (in that site's frame), played back."""

    backend = "script"
    reacts = False  # ICVs need not be moved into it (move_icv ignores them): the world subscribes to nothing

    def __init__(self, actors):
        self._actors = list(actors)
        self.time_s = 0.0
        self.persons_seen: set[str] = set()
        standing = [not any(getattr(getattr(a, "profile", None), "v", (1.0,))) for a in self._actors]
        self._rows: list = [_row(a.state_at(0.0)) if still else None for a, still in zip(self._actors, standing)]

    def step_to(self, t_s: float) -> None:
        """Play the script to scenario time ``t_s`` (any instant, earlier ones too)."""
        self.time_s = t_s

    def actors(self) -> list[tuple]:
        """Every actor now but those off stage (a recorded actor before its first or after its
        last pose stands far outside every site: it is not in the world then)."""
        t = max(0.0, self.time_s)
        rows = [row or _row(scripted_state(a, t)) for a, row in zip(self._actors, self._rows)]
        return [r for r in rows if abs(r[2]) < IN_WORLD_M and abs(r[3]) < IN_WORLD_M]

    def move_icv(self, vid: str, x: float, y: float, yaw: float, speed: float, length: float, width: float) -> bool:
        return True  # scripted actors do not react to it

    def close(self) -> None:
        pass
