"""``vehicle-agent`` / ``vrc vehicle``: one ICV as its own process."""

from __future__ import annotations

import sys

from runtime.agentmain import agent_parser, guard, run_agent
from vehicle_agent.core import VehicleConfig, VehicleCore


def make_core(sc, agent_id: str, t0_ns: int, seed: int, *, vehicle: dict | None = None, **_options) -> VehicleCore:
    """The core of one ICV (the roster's factory: ``vrc sim`` builds it so too); ``vehicle``
    overrides keys of the scenario's ``[vehicle]`` table. On a corridor (``[[sites]]``) it is one
    leg per site it drives through (:mod:`vehicle_agent.corridor`)."""
    sc = sc.without_truth("vehicle")  # its own configuration; its sensor senses the world's truth
    if sc.sites:
        from vehicle_agent.corridor import CorridorVehicleCore

        return CorridorVehicleCore(sc, agent_id, t0_ns, VehicleConfig.from_dict({**sc.vehicle, **(vehicle or {})}),
                                   seed=seed)
    return VehicleCore(sc, agent_id, t0_ns, VehicleConfig.from_dict({**sc.vehicle, **(vehicle or {})}), seed=seed)


def main(argv: list[str] | None = None) -> int:
    p = agent_parser("vehicle-agent", "An intelligent connected vehicle: publishes its state and intention, "
                     "follows the cloud's path and falls back on its own (modes cooperative, degraded, "
                     "minimal_risk) when the cloud's data is late or missing.",
                     "vehicle id, as listed in the scenario's [[icvs]]")
    args = p.parse_args(argv)

    def core(sc):
        c = make_core(sc, args.id, args.t0_ns, args.seed)
        if isinstance(c, VehicleCore):  # its first conversion is its first state, at t0: pyproj is in by then
            c.frame.warm_in_background()  # (a corridor's legs convert as they are built)
        return c

    return guard(lambda: run_agent(args, core))


if __name__ == "__main__":
    sys.exit(main())
