"""A child process that stops when the process that started it is gone.

``vrc launch`` and the benchmarks start routers and agents in their own sessions (so
that Ctrl-C reaches the launcher, which then stops them in order). If the launcher
is killed outright (SIGKILL, a crashed CI job) nothing would stop them: a router would
hold its port and an agent would run on, and on a small host either one slows
whatever runs next. A starter passes its pid in ``VRC_PARENT_PID``
(:func:`child_env`); the child (:func:`watch_parent`, called by ``vrc``'s entry point)
checks twice a second that it still has that parent and, once it has not, sends
itself SIGTERM, so it stops as on any other SIGTERM (logs flushed, summary written).

The kernel's parent-death signal (``PR_SET_PDEATHSIG``) is not used: it fires when the
*thread* that started the child ends, and the launcher restarts agents from worker
threads. A process started by hand (no ``VRC_PARENT_PID``) is not watched.

A process forked by the fork server (``runtime.forkserver``) watches the server, its real
parent (the server rewrites the variable): the server exits as soon as its own starter is
gone, so the chain launcher -> server -> agent holds the same way.
"""

from __future__ import annotations

import os
import signal
import threading
import time

ENV = "VRC_PARENT_PID"
PERIOD_S = 0.5


def child_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """``env`` (default: this process's environment) plus this process as the parent to watch."""
    return {**(os.environ if env is None else env), ENV: str(os.getpid())}


def watch_parent(period_s: float = PERIOD_S) -> bool:
    """If started with ``VRC_PARENT_PID``, watch that parent from a daemon thread and
    SIGTERM this process when it is gone. The variable is taken out of the environment
    (this process's own children get their own, if it sets one). True if watching."""
    raw = os.environ.pop(ENV, None)
    if not raw:
        return False
    try:
        parent = int(raw)
    except ValueError:
        return False  # not ours to judge: a malformed value only means no watch

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(period_s)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="lifeline", daemon=True).start()
    return True
