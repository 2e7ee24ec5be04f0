"""``roadside-agent`` / ``vrc roadside``: one roadside unit as its own process."""

from __future__ import annotations

import sys

from roadside_agent.core import RoadsideCore
from runtime.agentmain import agent_parser, guard, run_agent


def make_core(sc, agent_id: str, t0_ns: int, seed: int, wire: str = "msgpack", **_options):
    """The core of one roadside unit (the roster's factory: ``vrc sim`` builds it so too).
    ``wire="etsi"``: its ObjectLists leave as CPMs on ``vrc/<site>/rsu/<id>/cpm`` instead.
    On a corridor it runs on the site it stands in."""
    sc = sc.part(agent_id).without_truth("roadside unit")  # it senses the world's truth
    core = RoadsideCore(sc, agent_id, t0_ns, seed)
    if wire == "etsi":
        from gateway.etsi.wire import EtsiWireCore

        return EtsiWireCore(core)
    return core


def main(argv: list[str] | None = None) -> int:
    p = agent_parser("roadside-agent", "A roadside unit: senses the scenario at its rate (range, field of view, "
                     "occlusion, noise, misses) and publishes ObjectList on vrc/<site>/rsu/<id>/objects.",
                     "roadside unit id, as listed in the scenario's [[rsus]]")
    p.add_argument("--wire", choices=("msgpack", "etsi"), default="msgpack",
                   help="msgpack: ObjectList on .../objects; etsi: only CPMs (UPER) on .../cpm, for a gateway "
                        "(vrc gateway etsi) to put on UDP")
    args = p.parse_args(argv)
    return guard(lambda: run_agent(args, lambda sc: make_core(sc, args.id, args.t0_ns, args.seed, wire=args.wire)))


if __name__ == "__main__":
    sys.exit(main())
