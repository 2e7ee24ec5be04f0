"""``vrc bench WHAT``: benchmarks that print figures and write JSON (never run as timed tests).

    vrc bench bus        our bus against raw zenoh-python, one hop through the router
    vrc bench e2e        detection-to-vehicle latency, the cloud periodic and event-driven
    vrc bench load       one cloud agent under 8 RSUs x 200 objects and 50 ICVs at 10 Hz
    vrc bench planners   RiskOcc against A*, Dijkstra, ARA*, LPA* on the same frames
    vrc bench risk       risk evaluation time against anchors and objects
    vrc bench replay     replay schedule error and drift over a 60 s recording, through a router
    vrc bench startup    each agent's start-up: interpreter, imports, scenario and site, until ready
    vrc bench sim        vrc sim's wall time and each agent's tick in it (the vehicle's), beside the machine's speed
    vrc bench world      the world agent's tick (one SUMO step and its truth) under SUMO traffic, against 100 ms
    vrc bench scale      a corridor of 1, 2, 4, 8 sites in virtual time: each site's cloud cycle, CPU and bytes
"""

from __future__ import annotations

import importlib
import sys

BENCHES = {
    "bus": "vrc.bench.bus",
    "e2e": "vrc.bench.e2e",
    "load": "vrc.bench.load",
    "planners": "vrc.bench.planners",
    "risk": "vrc.bench.risk",
    "replay": "vrc.bench.replay",
    "startup": "vrc.bench.startup",
    "sim": "vrc.bench.sim",
    "world": "vrc.bench.world",
    "scale": "vrc.bench.scale",
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in BENCHES:
        print(f"Error: unknown benchmark {name!r} (have: {', '.join(BENCHES)})", file=sys.stderr)
        return 2
    try:
        mod = importlib.import_module(BENCHES[name])
    except ModuleNotFoundError:
        print(f"Error: benchmark {name!r} is not available in this build", file=sys.stderr)
        return 2
    return mod.main(rest)


if __name__ == "__main__":
    sys.exit(main())
