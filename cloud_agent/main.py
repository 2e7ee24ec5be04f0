"""``cloud-agent`` / ``vrc cloud``: the cloud agent of one site as its own process."""

from __future__ import annotations

import sys

from cloud_agent.core import CloudCore
from common import keys
from common.agentmain import agent_parser, guard, run_agent


def main(argv: list[str] | None = None) -> int:
    p = agent_parser("cloud-agent", "The cloud agent: fuses roadside detections, computes the RiskOcc map "
                     "and plans a path per ICV at 10 Hz; answers the SiteMap query on vrc/<site>/map.",
                     "cloud agent id", default_id="cloud")
    args = p.parse_args(argv)
    return guard(lambda: run_agent(args, lambda sc: CloudCore(sc, args.id),
                                   queryables=lambda core: {keys.site_map(core.site): core.site_map}))


if __name__ == "__main__":
    sys.exit(main())
