"""``vrc world``: the world agent (a SUMO simulation or a scripted playback) as its own process."""

from __future__ import annotations

import sys

from runtime.agentmain import agent_parser, guard, run_agent
from world_agent.core import GRID_NS, LIVE_LEAD_NS, LIVE_PERIOD_NS, PLAY_LEAD_NS, WorldCore


def sample_grids(sc, t0_ns: int, vehicle: dict | None = None, vehicles: bool = True) -> tuple:
    """(align_ns, period_ns) of every grid the scenario's consumers of the truth sample on:
    each roadside unit's (from t0 at its rate) and, with ``vehicles``, the vehicles' (their
    control loop's rate and offset, ``[vehicle]`` with ``vehicle`` over it, as their factory
    reads it)."""
    grids = {(t0_ns, int(1e9 / r.rate_hz)) for r in sc.rsus if r.replay is None}
    if vehicles and any(v.onboard is None and v.loop != "open" for v in sc.icvs):
        from vehicle_agent.core import VehicleConfig  # its defaults: the vehicle's own configuration

        cfg = VehicleConfig.from_dict({**sc.vehicle, **(vehicle or {})})
        grids.add((t0_ns + round(cfg.tick_offset_s * 1e9), int(1e9 / cfg.rate_hz)))
    return tuple(sorted(grids))


def make_core(sc, agent_id: str, t0_ns: int, seed: int, *, vehicle: dict | None = None, live: bool = False,
              **_options) -> WorldCore:
    """The world's core (the roster's factory: ``vrc sim`` builds it so too): with SUMO started
    on the scenario's net and traffic, or, in a scripted scenario, the playback of its actors
    (every site's, on a corridor) with a truth at every instant a roadside unit or a vehicle
    samples (``vehicle``: overrides of the ``[vehicle]`` table, as the vehicles get them);
    ``live`` (``vrc world``): the units' instants only, 50 ms ahead (:mod:`world_agent.core`)."""
    if sc.world is None:
        from world_agent.script import ScriptEngine

        parts = [(p.site_id, ScriptEngine(p.actors)) for p in sc.sites] or [(sc.site_id, ScriptEngine(sc.actors))]
        return WorldCore(sc, t0_ns, parts[0][1], agent_id=agent_id, parts=parts,
                         grids=sample_grids(sc, t0_ns, vehicle, vehicles=not live),
                         lead_ns=LIVE_LEAD_NS if live else PLAY_LEAD_NS, period_ns=LIVE_PERIOD_NS if live else GRID_NS)
    from world_agent.sumo import SumoEngine

    engine = SumoEngine(sc.world, getattr(sc.site, "net_centre", (0.0, 0.0)), seed=seed)
    return WorldCore(sc, t0_ns, engine, agent_id=agent_id)


def main(argv: list[str] | None = None) -> int:
    p = agent_parser("vrc world", "The world agent: runs Eclipse SUMO on a SUMO scenario's net and traffic in "
                     "lockstep with the 0.1 s time grid, moving every ICV into it at its published state, or plays a "
                     "scripted scenario's actors back; publishes the ground truth on vrc/<site>/world/truth.",
                     "world id", default_id="world")
    args = p.parse_args(argv)
    return guard(lambda: run_agent(args, lambda sc: make_core(sc, args.id, args.t0_ns, args.seed, live=True)))


if __name__ == "__main__":
    sys.exit(main())
