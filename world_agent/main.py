"""``vrc world``: the world agent of a SUMO scenario as its own process."""

from __future__ import annotations

import sys

from common.errors import ConfigError
from runtime.agentmain import agent_parser, guard, run_agent
from world_agent.core import WorldCore


def make_core(sc, agent_id: str, t0_ns: int, seed: int, **_options) -> WorldCore:
    """The world's core with SUMO started on the scenario's net and traffic (the roster's
    factory: ``vrc sim`` builds it so too)."""
    if sc.world is None:
        raise ConfigError(f"scenario {sc.name!r} has no world to run (world = \"sumo\" and a [sumo] table)",
                          field="world")
    from world_agent.sumo import SumoEngine

    engine = SumoEngine(sc.world, getattr(sc.site, "net_centre", (0.0, 0.0)), seed=seed)
    return WorldCore(sc, t0_ns, engine, agent_id=agent_id)


def main(argv: list[str] | None = None) -> int:
    p = agent_parser("vrc world", "The world agent of a SUMO scenario: runs Eclipse SUMO on the scenario's net and "
                     "traffic in lockstep with the 0.1 s time grid, moves every ICV into it at its published state, "
                     "and publishes the ground truth on vrc/<site>/world/truth.", "world id", default_id="world")
    args = p.parse_args(argv)
    return guard(lambda: run_agent(args, lambda sc: make_core(sc, args.id, args.t0_ns, args.seed)))


if __name__ == "__main__":
    sys.exit(main())
