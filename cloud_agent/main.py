"""``cloud-agent`` / ``vrc cloud``: the cloud agent of one site as its own process."""

from __future__ import annotations

import dataclasses
import sys

from cloud_agent.core import CloudConfig, CloudCore
from common import keys
from runtime.agentmain import agent_parser, guard, run_agent


def main(argv: list[str] | None = None) -> int:
    p = agent_parser("cloud-agent", "The cloud agent: fuses roadside detections, computes the RiskOcc map "
                     "and plans a path per ICV at 10 Hz; answers the SiteMap query on vrc/<site>/map.",
                     "cloud agent id", default_id="cloud")
    p.add_argument("--cycle", choices=["periodic", "event"], default=None,
                   help="when the cloud computes: on its 10 Hz clock, or as soon as every live roadside unit's new "
                        "frame is in (rate-capped; the clock stays as the fallback). Default: the scenario's [cloud]")
    args = p.parse_args(argv)

    def make(sc):
        cfg = CloudConfig.from_dict(sc.cloud)
        if args.cycle:
            cfg = dataclasses.replace(cfg, cycle=args.cycle)
        return CloudCore(sc, args.id, cfg, t0_ns=args.t0_ns)

    return guard(lambda: run_agent(args, make,
                                   queryables=lambda core: {keys.site_map(core.site): core.site_map}))


if __name__ == "__main__":
    sys.exit(main())
