"""``vrc router``: a zenoh router inside a small Python process (no zenohd binary).

Agents connect to it as clients. ``--connect`` links it to other routers (several
sites or hosts). Runs until Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading

import zenoh

from common.errors import BusError, ConfigError
from runtime.agentmain import ArgParser, guard
from runtime.bus import DEFAULT_PORT, check_endpoint


def router_config(listen: list[str] | None, connect: list[str] | None = None,
                  config_file: str | None = None) -> zenoh.Config:
    try:
        conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    except Exception as exc:
        raise ConfigError(f"zenoh config {config_file!r}: {exc}") from exc
    conf.insert_json5("mode", '"router"')
    if listen or not config_file:  # the file's own listen endpoints stand unless --listen is given
        listen = listen or [f"tcp/127.0.0.1:{DEFAULT_PORT}"]
        conf.insert_json5("listen/endpoints", json.dumps([check_endpoint(e) for e in listen]))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in connect]))
    if not config_file:
        conf.insert_json5("scouting/multicast/enabled", "false")
    # zenoh's open() waits scouting/delay (500 ms unless set) for the peers multicast scouting would
    # find; with it off there are none, and every router start (each launch, each of a corridor's
    # routers) waited the half second out. It listens before that wait: the ready file means the same.
    # A config file that sets the delay keeps its own.
    if json.loads(conf.get_json("scouting/delay")) is None and json.loads(
            conf.get_json("scouting/multicast/enabled")) is False:
        conf.insert_json5("scouting/delay", "0")
    return conf


CLOSE_TIMEOUT_S = 5.0


def close_within(session, timeout_s: float) -> None:
    """Close the router's session, but never wait on it longer than ``timeout_s``: a
    router asked to stop must stop (once, on a loaded host, its close took more than
    15 s and the launcher had to kill it). A close that takes longer is said on stderr
    and the process leaves at once; a router has nothing of its own to flush."""
    closer = threading.Thread(target=session.close, name="router-close", daemon=True)
    closer.start()
    closer.join(timeout_s)
    if closer.is_alive():
        print(f"router: closing the session took over {timeout_s:g} s; exiting without waiting for it",
              file=sys.stderr, flush=True)
        os._exit(0)


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc router", description="Run a zenoh router (embedded, no separate binary) until "
                  "Ctrl-C or SIGTERM.", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default: the --config file's, else "
                        f"tcp/127.0.0.1:{DEFAULT_PORT}; use tcp/0.0.0.0:PORT to accept other hosts)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="another router to link to")
    p.add_argument("--config", default=None, metavar="FILE", help="a zenoh json5 router config to start from")
    p.add_argument("--ready-file", default=None, metavar="FILE", help="write this file once the router listens")
    args = p.parse_args(argv)

    def body() -> int:
        conf = router_config(args.listen, args.connect, args.config)
        stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        zenoh.init_log_from_env_or("error")
        try:
            session = zenoh.open(conf)
        except Exception as exc:
            raise BusError(f"cannot start the router on {', '.join(args.listen or [])}: {exc}") from exc
        try:
            if args.ready_file:
                with open(args.ready_file, "w") as fh:
                    fh.write(str(session.zid()))
            print(f"router {session.zid()} listening on {', '.join(args.listen or ['(see config)'])}",
                  file=sys.stderr, flush=True)
            while not stop.wait(0.5):
                pass
        finally:
            close_within(session, CLOSE_TIMEOUT_S)
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
