"""Shared fixtures: free ports, child processes cleaned up by pid, polling waits."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from runtime.lifeline import child_env
from runtime.net import free_port

REPO = Path(__file__).resolve().parents[1]


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``-n N --dist loadgroup``, as CI runs the suite) every live run of a whole
    system goes to one worker, one after another: two at once would each be a busy host for the
    other. The other workers take the unit tests meanwhile, so each live run shares the machine with
    one busy core, which is the condition the live tests must pass under anyway. A live test marked
    ``live(shares_host=True)`` (a router and one or two processes, a fraction of a core: lighter
    than the unit test it replaces beside a system run) is scheduled like a unit test."""
    for item in items:
        mark = item.get_closest_marker("live")
        if mark is not None and not mark.kwargs.get("shares_host"):
            item.add_marker(pytest.mark.xdist_group("live"))


def wait_for(cond, timeout: float, what: str, period: float = 0.02):
    """Poll ``cond`` until it returns a truthy value or ``timeout`` passes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(period)
    raise AssertionError(f"timed out after {timeout:.0f}s waiting for {what}")


class Procs:
    """Starts `python -m vrc.cli ...` children and makes sure they are gone afterwards."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.children: list[subprocess.Popen] = []

    def start(self, *args: str, log: str | None = None) -> subprocess.Popen:
        out = open(self.tmp / (log or f"proc-{len(self.children)}.log"), "wb")
        p = subprocess.Popen([sys.executable, "-m", "vrc.cli", *args], stdout=out, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, cwd=REPO, start_new_session=True,
                             env=child_env(dict(os.environ, PYTHONUNBUFFERED="1")))
        self.children.append(p)
        return p

    def run(self, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "vrc.cli", *args], capture_output=True, text=True,
                              timeout=timeout, cwd=REPO, stdin=subprocess.DEVNULL)

    def stop_all(self) -> None:
        for p in self.children:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.children:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


@pytest.fixture
def procs(tmp_path):
    pr = Procs(tmp_path)
    yield pr
    pr.stop_all()


@pytest.fixture
def router(procs, tmp_path):
    """A router process on a free loopback port; its endpoint."""
    port = free_port()
    ready = tmp_path / "router.ready"
    procs.start("router", "--listen", f"tcp/127.0.0.1:{port}", "--ready-file", str(ready), log="router.log")
    wait_for(ready.exists, 30, "the router")
    return f"tcp/127.0.0.1:{port}"
