"""A process started by vrc launch or a benchmark stops when its starter is killed
outright (runtime/lifeline.py): the starter is SIGKILLed here, and the child, a real
``vrc router`` process, must then stop on its own, through its SIGTERM path."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time

import pytest

from runtime.lifeline import ENV, child_env, watch_parent
from runtime.net import free_port
from tests.conftest import wait_for

PR_SET_CHILD_SUBREAPER = 36

# the starter: starts a router as vrc launch does (its own session, the lifeline in its
# environment), says the router's pid, then waits to be killed
STARTER = """
import subprocess, sys, time
from runtime.lifeline import child_env
p = subprocess.Popen([sys.executable, "-m", "vrc.cli", "router", "--listen", sys.argv[1], "--ready-file", sys.argv[2]],
                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
                     env=child_env(), start_new_session=True)
print(p.pid, flush=True)
time.sleep(120)
"""


def _become_subreaper() -> None:
    """Orphans of this test's children are handed to this process (not to init), so it
    can reap them and see how they ended."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
        pytest.skip("prctl(PR_SET_CHILD_SUBREAPER) is not available here")


@pytest.mark.live(shares_host=True)
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the subreaper is Linux's")
def test_a_router_stops_when_its_starter_is_killed(tmp_path):
    _become_subreaper()
    ready = tmp_path / "router.ready"
    starter = subprocess.Popen([sys.executable, "-c", STARTER, f"tcp/127.0.0.1:{free_port()}", str(ready)],
                               stdout=subprocess.PIPE, text=True)
    router_pid = int(starter.stdout.readline())
    # the router is up and watching (it has imported, set its handlers and listens): on a slow
    # host that took over the second this test once slept, and the starter's death then came first
    wait_for(ready.exists, 60, "the router's ready file")
    os.kill(router_pid, 0)  # alive (raises if not)
    starter.kill()
    starter.wait(5)
    deadline = time.monotonic() + 15
    status = None
    while time.monotonic() < deadline:  # the orphaned router is now this process's child
        try:
            pid, status = os.waitpid(router_pid, os.WNOHANG)
        except ChildProcessError:
            time.sleep(0.1)  # not handed over yet
            continue
        if pid:
            break
        time.sleep(0.1)
    else:
        os.kill(router_pid, signal.SIGKILL)
        pytest.fail("the router outlived its killed starter by 15 s")
    # it stopped through its own SIGTERM handling: a clean exit, not killed by the signal
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, status


def test_child_env_names_this_process_and_watch_takes_it_out(monkeypatch):
    assert child_env({"A": "1"}) == {"A": "1", ENV: str(os.getpid())}
    monkeypatch.delenv(ENV, raising=False)
    assert watch_parent() is False  # started by hand: nothing to watch
    monkeypatch.setenv(ENV, str(os.getppid()))
    assert watch_parent(period_s=60.0) is True  # our real parent, alive: a quiet daemon thread
    assert ENV not in os.environ  # not passed on to this process's own children
