"""Shared fixtures: free ports, child processes cleaned up by pid, polling waits."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from runtime.forkserver import WARM, ForkServer, take_niceness, turned_off
from runtime.lifeline import child_env
from runtime.net import free_port

REPO = Path(__file__).resolve().parents[1]


def pytest_addoption(parser):
    parser.addoption("--long", action="store_true",
                     help="also run the tests marked long (live runs that need more of a host than a slow "
                          "2-core machine has beside the rest of the suite)")


# ------------------------------------------------------------------ how the suite shares the host
UNIT_NICE = 10  # the niceness of a worker's unit tests: a live run's processes come first
PROJECT_PACKAGES = ("cloud_agent", "common", "gateway", "roadside_agent", "runtime", "vehicle_agent", "vrc",
                    "world_agent")


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: a worker per core for the unit tests, and one more, which the whole-system
    live runs (one group, below) take: those mostly wait on the scenario's clock, so with a
    worker per core the unit tests would have one core only while they run."""
    return len(os.sched_getaffinity(0)) + 1


def pytest_configure(config):
    """Compile the project's bytecode once (a no-op where it is up to date). Where the environment
    says PYTHONDONTWRITEBYTECODE no interpreter writes it, and each fresh one the suite starts (the
    agents' fork servers, the launchers, the workers) would compile the project from source again."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        import compileall
        import tempfile

        for name in PROJECT_PACKAGES:
            compileall.compile_dir(str(REPO / name), quiet=1)
        # the benchmarks the suite runs (twenty-odd) measure the machine's speed once between them
        # (vrc/bench/calibration.py), not most of a second of CPU each
        global _calibration_dir
        _calibration_dir = tempfile.mkdtemp(prefix="vrc-calibration-")
        os.environ.setdefault("VRC_CALIBRATION_FILE", os.path.join(_calibration_dir, "calibration.json"))


_calibration_dir = None


def pytest_unconfigure(config):
    if _calibration_dir is not None:
        import shutil

        shutil.rmtree(_calibration_dir, ignore_errors=True)


def _whole_system(item) -> bool:
    mark = item.get_closest_marker("live")
    return mark is not None and not mark.kwargs.get("shares_host")


def pytest_runtest_setup(item):
    """Under xdist a unit test runs at a lower priority (UNIT_NICE) and a live test at the normal
    one, so a live run's agents get the CPU before the unit tests of the other workers, which take
    what is left: the live runs see a host as busy as the one a user has, not one this suite's own
    unit tests fill. The whole-system live runs go to one worker as one group, first in its queue;
    a light live test (``shares_host``) runs on any worker. Going back to the normal priority needs
    the privilege to (root, as CI runs): without it a worker stays at the lower one once it has
    run a unit test, and its light live tests with it. A fork of the fork server takes the
    priority of whoever asked for it (runtime/forkserver.py), as a fresh interpreter would."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        take_niceness(0 if item.get_closest_marker("live") is not None else UNIT_NICE)


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``-n N --dist loadgroup``, as CI runs the suite) every live run of a whole
    system goes to one worker, one after another: two at once would each be a busy host for the
    other. The other workers (a worker per core) take the unit tests meanwhile at a lower priority
    (:func:`pytest_runtest_setup`): they fill the cores where a live run waits on its clock, and
    give way where it needs them. A live test marked
    ``live(shares_host=True)`` (a router and one or two processes, a fraction of a core: lighter
    than the unit test it replaces beside a system run) is scheduled like a unit test."""
    skip_long = pytest.mark.skip(reason="a long live run: --long runs it")
    for item in items:
        if item.get_closest_marker("long") is not None and not config.getoption("--long"):
            item.add_marker(skip_long)
        if _whole_system(item):
            other = sorted({str(m.args[0] if m.args else m.kwargs.get("name"))
                            for m in item.iter_markers("xdist_group")})
            if other:  # xdist would join the names into a group of its own, run beside the live runs
                raise pytest.UsageError(f"{item.nodeid}: a whole-system live run goes in the live group only, "
                                        f"not also in {', '.join(other)}")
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
    """Starts `python -m vrc.cli ...` children and makes sure they are gone afterwards. Each is a
    fork of the test worker's fork server (runtime/forkserver.py, as ``vrc launch`` starts its
    agents: the imports made once, not once a child) where it serves, else a fresh interpreter."""

    def __init__(self, tmp: Path, server: ForkServer | None = None):
        self.tmp = tmp
        self.server = server
        self.children: list = []
        self._runs = 0

    def _fork(self, args: tuple[str, ...], env: dict[str, str], log: Path, err: Path | None = None,
              netns: str | None = None):
        if self.server is None:
            return None
        for path in (log, err):  # a fresh file, as Popen's stdout opened for writing gives
            if path is not None:
                path.write_bytes(b"")
        return self.server.spawn("vrc.cli", list(args), env, log, cwd=str(REPO), err=err,
                                 netns=None if netns is None else f"/run/netns/{netns}")

    def start(self, *args: str, log: str | None = None, netns: str | None = None):
        """``vrc ARGS`` in the background, its output in ``log``; with ``netns``, in that network
        namespace (``ip netns``'s name), which a fork enters itself, as ``ip netns exec`` would."""
        path = self.tmp / (log or f"proc-{len(self.children)}.log")
        env = child_env(dict(os.environ, PYTHONUNBUFFERED="1"))
        p = self._fork(args, env, path, netns=netns)
        if p is None:
            where = [] if netns is None else ["ip", "netns", "exec", netns]
            with open(path, "wb") as out:
                p = subprocess.Popen([*where, sys.executable, "-m", "vrc.cli", *args], stdout=out,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=REPO,
                                     start_new_session=True, env=env)
        self.children.append(p)
        return p

    def run(self, *args: str, env: dict | None = None, timeout: float = 120.0) -> subprocess.CompletedProcess:
        """``vrc ARGS`` to its end, with ``env`` added to the environment; its exit code and output."""
        self._runs += 1
        out, err = self.tmp / f"run-{self._runs}.out", self.tmp / f"run-{self._runs}.err"
        full = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        p = self._fork(args, full, out, err)
        if p is None:
            return subprocess.run([sys.executable, "-m", "vrc.cli", *args], capture_output=True, text=True,
                                  timeout=timeout, cwd=REPO, stdin=subprocess.DEVNULL, env=full)
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)
            raise
        text = lambda path: path.read_text(errors="replace") if path.exists() else ""  # noqa: E731
        return subprocess.CompletedProcess(p.args, p.returncode, text(out), text(err))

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


@pytest.fixture(scope="session")
def fork_server(tmp_path_factory):
    """One fork server per test worker, for :class:`Procs` (None with VRC_NO_FORK_SERVER=1)."""
    if turned_off(os.environ):
        yield None
        return
    server = ForkServer(tmp_path_factory.mktemp("forkserver") / "server.log",
                        dict(os.environ, PYTHONUNBUFFERED="1"), warm=(*WARM, "vrc.cli", "vrc.launch"))
    yield server if server.ready() else None
    server.close()


@pytest.fixture
def procs(tmp_path, fork_server):
    pr = Procs(tmp_path, fork_server)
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
