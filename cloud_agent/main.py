"""``cloud-agent`` / ``vrc cloud``: the cloud agent of one site as its own process."""

from __future__ import annotations

import dataclasses
import sys

from cloud_agent.core import CloudConfig, CloudCore
from common import keys
from runtime.agentmain import agent_parser, guard, run_agent


def make_core(sc, agent_id: str, t0_ns: int, seed: int, *, cycle: str | None = None, **_options) -> CloudCore:
    """The cloud's core (the roster's factory: ``vrc sim`` builds it so too); ``cycle``
    replaces the scenario's ``[cloud] cycle``. On a corridor the id is the site's."""
    sc = sc.part(agent_id).without_truth("cloud")  # it knows its site, and what the units report
    cfg = CloudConfig.from_dict(sc.cloud)
    if cycle:
        cfg = dataclasses.replace(cfg, cycle=cycle)
    return CloudCore(sc, agent_id, cfg, t0_ns=t0_ns)


def main(argv: list[str] | None = None) -> int:
    p = agent_parser("cloud-agent", "The cloud agent: fuses roadside detections, computes the RiskOcc map "
                     "and plans a path per ICV at 10 Hz; answers the SiteMap query on vrc/<site>/map.",
                     "cloud agent id", default_id="cloud")
    p.add_argument("--cycle", choices=["periodic", "event"], default=None,
                   help="when the cloud computes: on its 10 Hz clock, or as soon as every live roadside unit's new "
                        "frame is in (rate-capped; the clock stays as the fallback). Default: the scenario's [cloud]")
    args = p.parse_args(argv)

    def core(sc) -> CloudCore:
        c = make_core(sc, args.id, args.t0_ns, args.seed, cycle=args.cycle)
        c.warm_kernels = True  # a process that runs on: its compiled kernels, brought in from its first tick on
        c.frame.warm_in_background()  # its first conversion is of its first input, after t0: pyproj is in by then
        return c

    return guard(lambda: run_agent(args, core, queryables=keys.queryables))


if __name__ == "__main__":
    sys.exit(main())
