"""A whole scenario in virtual time, in one process: the same cores, the same link
impairment and the same runner as a live run, on an in-process bus, with the
referee (``vrc.referee``) scoring every vehicle against the truth. Exactly
repeatable for a given seed, and much faster than real time.

Use it for experiments and unit tests; it is never a stand-in for the distributed
system in a test that claims to test that.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from common import keys
from common.clock import VirtualClock
from common.link import LinkSpec, LinkTable
from common.scenario import Scenario
from runtime.bus import VirtualBus
from runtime.runner import AgentRunner, Simulator
from vrc import roster
from world_agent.core import PLAY_LEAD_NS

T0_NS = 1_700_000_000 * 1_000_000_000  # an arbitrary fixed epoch: runs are repeatable
# every message reaches its receiver this long after it was sent: the sender's processing
# and one hop through the router take about that long live (``vrc bench e2e``), and it
# keeps a message sent on a tick of the shared grid from being used at that same instant,
# which a live receiver on the grid never does
TRANSIT_MS = 1.0


@dataclass
class SimResult:
    runners: dict[str, AgentRunner]
    published: list[tuple[int, str, bytes]] = field(default_factory=list)

    def vehicle(self, vid: str) -> dict:
        """The vehicle's own summary with the referee's verdict on it (collided,
        collisions, min_gap_m, min_gap_pedestrians_m)."""
        summ = self.runners[roster.unit("veh", vid)].core.summary()
        referee = self.runners.get(roster.unit("referee", "referee"))
        return {**summ, **referee.core.verdict(vid)} if referee is not None else summ


def run_virtual(sc: Scenario, *, links: dict[str, LinkSpec] | None = None, seed: int | None = None,
                duration_s: float | None = None, kill_cloud_at_s: float | None = None,
                lead_s: float = 1.0, record: bool = False, vehicle_overrides: dict | None = None,
                transit_ms: float = TRANSIT_MS, kill_cloud: str | None = None) -> SimResult:
    """Run ``sc`` in virtual time. ``vehicle_overrides`` sets keys of the scenario's
    ``[vehicle]`` table for every vehicle (e.g. ``{"scheme": 1}``); ``transit_ms`` is
    the time from sending to receiving, before any link impairment; ``kill_cloud`` the id of
    the cloud ``kill_cloud_at_s`` removes (a corridor's site id; default: the last one)."""
    seed = sc.seed if seed is None else seed
    # a scripted world (its playback) ticks PLAY_LEAD_NS (2 ms) before the grid; the clock starts
    # that much earlier, so that its first truth is out before the units' first sample (every other
    # periodic core ticks on its grid, none of which has an instant in those 2 ms: nothing else moves)
    world = roster.ROLES.get("world")
    early = PLAY_LEAD_NS if sc.world is None and world is not None and world.ids(sc) else 0
    clock = VirtualClock(T0_NS - int(lead_s * 1e9) - early)
    bus = VirtualBus()
    result = SimResult(runners={})
    on_pub = (lambda key, payload, now: result.published.append((now, key, payload))) if record else None
    cloud = None
    for role in roster.agents():  # every agent of every role, in the roster's order
        for agent_id in role.ids(sc):
            core = role.build(sc, agent_id, T0_NS, seed, vehicle=vehicle_overrides or {})
            table = LinkTable(role.name, links if role.impaired else None, seed, T0_NS,
                              crossed=getattr(core, "crossed", None))
            r = AgentRunner(core, bus, clock, table,
                            queryables=keys.queryables(core), on_publish=on_pub, transit_ns=int(transit_ms * 1e6))
            result.runners[roster.unit(role.name, agent_id)] = r
            cloud = r if role.name == "cloud" and kill_cloud in (None, agent_id) else cloud
    end_ns = T0_NS + int((duration_s if duration_s is not None else sc.duration_s) * 1e9)
    sim = Simulator(clock, list(result.runners.values()))
    if kill_cloud_at_s is None:
        sim.run_until(end_ns)
    else:
        sim.run_until(T0_NS + int(kill_cloud_at_s * 1e9))  # it stops every runner at the end
        cloud.stop()
        rest = [r for r in result.runners.values() if r is not cloud]
        Simulator(clock, rest).run_until(end_ns)  # it starts the rest again (each subscribed once)
    return result
