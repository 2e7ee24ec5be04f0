"""A whole scenario in virtual time, in one process: the same cores, the same link
impairment and the same runner as a live run, on an in-process bus, with the
referee (``vrc.referee``) scoring every vehicle against the truth. Exactly
repeatable for a given seed, and much faster than real time.

Use it for experiments and unit tests; it is never a stand-in for the distributed
system in a test that claims to test that.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from cloud_agent.core import CloudCore
from common import keys
from runtime.bus import VirtualBus
from common.clock import VirtualClock
from common.link import LinkSpec, LinkTable
from runtime.runner import AgentRunner, Simulator
from common.scenario import Scenario
from roadside_agent.core import RoadsideCore
from vehicle_agent.core import VehicleConfig, VehicleCore
from vrc.referee import RefereeCore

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
        summ = self.runners[f"veh/{vid}"].core.summary()
        referee = self.runners.get("referee/referee")
        return {**summ, **referee.core.verdict(vid)} if referee is not None else summ


def run_virtual(sc: Scenario, *, links: dict[str, LinkSpec] | None = None, seed: int | None = None,
                duration_s: float | None = None, kill_cloud_at_s: float | None = None,
                lead_s: float = 1.0, record: bool = False, vehicle_overrides: dict | None = None,
                transit_ms: float = TRANSIT_MS) -> SimResult:
    """Run ``sc`` in virtual time. ``vehicle_overrides`` sets keys of the scenario's
    ``[vehicle]`` table for every vehicle (e.g. ``{"scheme": 1}``); ``transit_ms`` is
    the time from sending to receiving, before any link impairment."""
    seed = sc.seed if seed is None else seed
    vcfg = VehicleConfig.from_dict({**sc.vehicle, **(vehicle_overrides or {})})
    clock = VirtualClock(T0_NS - int(lead_s * 1e9))
    bus = VirtualBus()
    result = SimResult(runners={})
    on_pub = (lambda key, payload, now: result.published.append((now, key, payload))) if record else None

    def add(core, impaired: bool = True) -> AgentRunner:
        q = {keys.site_map(core.site): core.site_map} if isinstance(core, CloudCore) else None
        r = AgentRunner(core, bus, clock, LinkTable(core.role, links if impaired else None, seed, T0_NS), queryables=q,
                        on_publish=on_pub, transit_ns=int(transit_ms * 1e6))
        result.runners[f"{core.role}/{core.agent_id}"] = r
        return r

    for rsu in sc.rsus:
        add(RoadsideCore(sc, rsu.id, T0_NS, seed))
    cloud = add(CloudCore(sc, t0_ns=T0_NS))
    for icv in sc.icvs:
        add(VehicleCore(sc, icv.id, T0_NS, vcfg, seed=seed))
    add(RefereeCore(sc, T0_NS), impaired=False)  # it sees every state as sent: it judges, it is not judged
    end_ns = T0_NS + int((duration_s if duration_s is not None else sc.duration_s) * 1e9)
    sim = Simulator(clock, list(result.runners.values()))
    if kill_cloud_at_s is None:
        sim.run_until(end_ns)
    else:
        sim.run_until(T0_NS + int(kill_cloud_at_s * 1e9))
        cloud.stop()
        rest = [r for r in result.runners.values() if r is not cloud]
        for r in rest:  # the Simulator stopped them; re-subscribe without the cloud
            r.start()
        Simulator(clock, rest).run_until(end_ns)
    return result
