"""``vrc``: one entry point for every tool and agent.

    vrc launch [SCENARIO]    the whole system as separate processes, recorded
    vrc sim [SCENARIO]       the same cores in virtual time, in one process
    vrc router               an embedded zenoh router
    vrc gateway etsi         ETSI CPM/CAM over UDP <-> our ObjectList/VehicleState on zenoh
    vrc record -o FILE       record key expressions to MCAP
    vrc info FILE            what a recording holds: per topic count, rate, gaps, latency; modes
    vrc recover BROKEN OUT   rescue every complete record of a truncated MCAP file
    vrc replay FILE          publish a recording with its timing (--verify cloud: regression check)
    vrc render FILE          bird's-eye view of a recording: --at T -o frame.png, --video out.gif
    vrc export --foxglove|--ros2 FILE OUT   the recording for Foxglove, or as a ROS 2 bag
    vrc foxglove --site SITE  serve a live site to Foxglove over WebSocket (vrc launch --foxglove)
    vrc bench WHAT           benchmarks (bus, e2e, planners, risk)
    vrc experiment WHAT      experiments (max-safe-speed, scan, scenario)
    vrc import FORMAT DIR    a recorded dataset's scene as a scenario (v2x-seq-tfd)
    vrc roadside|cloud|vehicle   one agent (same as roadside-agent, cloud-agent, vehicle-agent)
    vrc referee              scores every vehicle against the scenario's truth (collisions, gaps)
"""

from __future__ import annotations

import sys

from vrc import roster

COMMANDS = {
    "launch": ("vrc.launch", "run a scenario as separate processes, recorded to MCAP"),
    "sim": ("vrc.simcli", "run a scenario in virtual time in one process"),
    "router": ("vrc.router", "run an embedded zenoh router"),
    "gateway": ("gateway.main", "gateway etsi: ETSI CPM/CAM datagrams (UDP) <-> ObjectList/VehicleState (zenoh)"),
    "record": ("vrc.tools.record", "record key expressions to an MCAP file"),
    "info": ("vrc.tools.info", "summarise an MCAP recording: topics, rates, seq gaps, latency, modes"),
    "recover": ("vrc.tools.recover", "rescue a truncated MCAP file into a valid, indexed one"),
    "replay": ("vrc.tools.replay", "publish a recording with its timing; --verify cloud re-runs the cloud on it"),
    "render": ("vrc.tools.render", "draw a recording: a frame (--at T -o PNG) or a GIF (--video)"),
    "export": ("vrc.tools.export", "export a recording: --foxglove (Foxglove well-known schemas), --ros2 (a bag)"),
    "foxglove": ("vrc.interop.live", "serve a live site to Foxglove over WebSocket (foxglove-sdk)"),
    "bench": ("vrc.bench", "benchmarks: bus, e2e, planners, risk, load, replay (print figures, write JSON)"),
    "import": ("vrc.importers", "turn a recorded dataset's scene into a scenario: v2x-seq-tfd"),
    "deploy": ("vrc.deploy", "a corridor on N hosts: a router config and start script per site and the backbone"),
    "experiment": ("vrc.experiment",
                   "experiments: max-safe-speed (the paper's three schemes over latency), scan, scenario"),
}


def commands() -> dict[str, tuple[str, str]]:
    """The tools, then one command per agent role of the roster (``vrc roadside``, ...)."""
    return {**COMMANDS, **{role.command: (role.main, role.help) for role in roster.agents()}}


def usage() -> str:
    rows = "\n".join(f"  {name:<12}{help_}" for name, (_, help_) in commands().items())
    return f"usage: vrc COMMAND [ARGS]  (vrc COMMAND --help for its flags)\n\ncommands:\n{rows}\n"


def main(argv: list[str] | None = None) -> int:
    from runtime.lifeline import watch_parent

    watch_parent()  # started by vrc launch or a benchmark: stop if it is gone
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(), end="")
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    table = commands()
    if cmd not in table:
        print(f"Error: unknown command {cmd!r}\n{usage()}", file=sys.stderr, end="")
        return 2
    import importlib

    mod = importlib.import_module(table[cmd][0])
    return mod.main(rest)


if __name__ == "__main__":
    sys.exit(main())
