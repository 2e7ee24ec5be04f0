"""The fork server (runtime/forkserver.py): each child a real process of its own, with
what a fresh interpreter would have; and ``vrc launch`` through it: SIGTERM flushes every
summary and the recording, a killed and restarted agent is a new fork, and a SIGKILLed
launcher leaves neither an agent nor the fork server behind.

Run as ``python -m tests.test_forkserver CODE [sleep]`` this file is the probe a fork runs:
it prints what it sees as JSON and exits with CODE (after sleeping until a signal)."""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from runtime.forkserver import ForkServer, take_niceness
from runtime.lifeline import ENV, child_env
from runtime.net import free_port
from tests.conftest import REPO, wait_for

PROBE = "tests.test_forkserver"
PR_SET_CHILD_SUBREAPER = 36
AGENTS = ("recorder/recorder", "rsu/rsu-1", "rsu/rsu-2", "cloud/cloud", "veh/icv-1", "referee/referee")


def probe() -> None:
    import logging
    import random

    import numpy as np

    from runtime.lifeline import watch_parent

    fds = {}
    for fd in sorted(os.listdir("/proc/self/fd"), key=int):
        try:
            fds[fd] = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            pass  # the listing's own descriptor
    print(json.dumps({
        "pid": os.getpid(), "ppid": os.getppid(), "sid": os.getsid(0), "pgid": os.getpgid(0), "cwd": os.getcwd(),
        "argv": sys.argv, "name": __name__, "env": os.environ.get("PROBE_VALUE"), "parent_env": os.environ.get(ENV),
        "fds": fds, "random": random.random(), "np_random": float(np.random.random()),
        "sigint_default": signal.getsignal(signal.SIGINT) is signal.default_int_handler,
        "sigterm": int(signal.getsignal(signal.SIGTERM)), "sigpipe": int(signal.getsignal(signal.SIGPIPE)),
        "blocked": sorted(int(s) for s in signal.pthread_sigmask(signal.SIG_BLOCK, [])),
        "log_handlers": len(logging.getLogger().handlers),
        "cmdline": open("/proc/self/cmdline", "rb").read().rstrip(b"\0").decode().split("\0"),  # what ps shows
        "netns": os.readlink("/proc/self/ns/net"), "nice": os.getpriority(os.PRIO_PROCESS, 0),
    }), flush=True)
    watch_parent()  # as vrc's entry point: a probe left sleeping ends with its server
    if "sleep" in sys.argv[2:]:
        while True:
            time.sleep(1)
    sys.exit(int(sys.argv[1]))


def _env(**extra: str) -> dict[str, str]:
    return child_env(dict(os.environ, PYTHONUNBUFFERED="1", **extra))


def _seen(log: Path) -> dict:
    return json.loads(log.read_text().splitlines()[-1])


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """One server (its imports are 0.6 s of CPU) for the tests of what its forks are: each asks it for
    children of its own, and a server that has served the others must serve the same again."""
    fs = ForkServer(tmp_path_factory.mktemp("forkserver") / "forkserver.log", dict(os.environ, PYTHONUNBUFFERED="1"))
    yield fs
    assert fs.close() == 0


# the tests of the module's server go to one xdist worker: each worker that ran one would start one
SHARES_SERVER = pytest.mark.xdist_group("forkserver-server")


@pytest.mark.live(shares_host=True)
@SHARES_SERVER
def test_each_fork_is_a_process_of_its_own_as_a_fresh_interpreter_would_be(server, tmp_path):
    assert server.ready(), server.error
    (tmp_path / "work").mkdir()
    logs = [tmp_path / "a.log", tmp_path / "b.log"]
    procs = [server.spawn(PROBE, [code], _env(PROBE_VALUE=f"v{code}"), log, cwd=str(tmp_path / "work"))
             for code, log in zip(("0", "3"), logs, strict=True)]
    assert all(procs), server.refused
    assert [p.wait(60) for p in procs] == [0, 3]  # each one's own exit status
    seen = [_seen(log) for log in logs]
    pids = {s["pid"] for s in seen}
    assert pids == {p.pid for p in procs} and len(pids) == 2 and server.pid not in pids and os.getpid() not in pids
    for s, code in zip(seen, ("0", "3"), strict=True):
        assert s["ppid"] == server.pid and s["parent_env"] == str(server.pid)  # the lifeline watches the server
        assert s["sid"] == s["pid"] and s["pgid"] == s["pid"]  # a session of its own, as start_new_session
        assert s["cwd"] == str(tmp_path / "work") and s["env"] == f"v{code}"
        assert s["name"] == "__main__" and s["argv"][1:] == [code] and s["argv"][0].endswith("test_forkserver.py")
        assert s["cmdline"] == [sys.executable, "-m", PROBE, code]
        assert s["fds"]["0"] == os.devnull
        assert s["fds"]["1"] == s["fds"]["2"] == str(logs[int(code) // 3])  # its own log, nobody else's
        assert not [t for t in s["fds"].values() if t.startswith("pipe:")]  # not the server's request pipe
        assert not [t for t in s["fds"].values() if t.endswith((".log", ".log)")) and t != s["fds"]["1"]]
        assert s["sigint_default"] and s["sigterm"] == signal.SIG_DFL and s["sigpipe"] == signal.SIG_IGN
        assert s["blocked"] == [] and s["log_handlers"] == 0
    # fresh entropy in each: not the server's generators copied
    assert seen[0]["random"] != seen[1]["random"] and seen[0]["np_random"] != seen[1]["np_random"]


@pytest.mark.live(shares_host=True)
@SHARES_SERVER
def test_a_fork_is_signalled_and_waited_as_popen_is(server, tmp_path):
    p = server.spawn(PROBE, ["0", "sleep"], _env(), tmp_path / "s.log")
    assert p is not None, server.error
    log = tmp_path / "s.log"
    try:
        wait_for(lambda: log.exists() and log.read_text().strip(), 60, "the probe's line")
        assert p.poll() is None
        with pytest.raises(subprocess.TimeoutExpired):
            p.wait(0.2)
        p.terminate()
        assert p.wait(30) == -signal.SIGTERM and p.returncode == -signal.SIGTERM
    finally:
        p.kill()  # gone by now: nothing to signal, as Popen
    bad = server.spawn("vrc.cli", ["nosuch"], _env(), tmp_path / "bad.log")
    assert bad.wait(60) == 2
    assert (tmp_path / "bad.log").read_text().startswith("Error: unknown command 'nosuch'")


@pytest.mark.live(shares_host=True)
@SHARES_SERVER
def test_a_request_it_cannot_serve_is_refused_and_a_dead_server_serves_none(server, tmp_path, monkeypatch):
    # what an interpreter reads at its start must be the server's: else a fresh interpreter is needed
    assert server.spawn(PROBE, ["0"], _env(PYTHONHASHSEED="123"), tmp_path / "x.log") is None
    assert "PYTHONHASHSEED" in server.refused[-1] and server.error is None
    python = sys.executable
    told = []
    monkeypatch.setattr(sys, "executable", "/bin/false")  # a server that exits at once
    dead = ForkServer(tmp_path / "dead.log", dict(os.environ), on_error=told.append)
    monkeypatch.setattr(sys, "executable", python)
    assert dead.spawn(PROBE, ["0"], _env(), tmp_path / "y.log") is None
    assert told == [dead.error] and "exited with code 1" in dead.error
    # the launcher's child then starts as a fresh interpreter
    from vrc.launch import Child

    c = Child("x/x", "x", "x", [python, "-m", "vrc.cli", "nosuch"], tmp_path / "z.log", None, forks=dead)
    c.start(dict(os.environ))
    assert c.forked == [False] and isinstance(c.proc, subprocess.Popen)
    assert c.reap(60) == 2
    dead.close()


@pytest.mark.live(shares_host=True)
def test_a_lost_server_takes_its_children_and_serves_no_more(tmp_path):
    told = []
    # warmed with what the probe imports only: a server of its own, to be killed, for what its loss does
    fs = ForkServer(tmp_path / "forkserver.log", dict(os.environ, PYTHONUNBUFFERED="1"), on_error=told.append,
                    warm=("numpy", "runtime.lifeline"))
    log = tmp_path / "s.log"
    p = fs.spawn(PROBE, ["0", "sleep"], _env(), log)
    assert p is not None, fs.error
    try:
        wait_for(lambda: log.exists() and log.read_text().strip(), 60, "the probe's line")
        os.kill(fs.pid, signal.SIGKILL)  # nobody reports the probe's end now: its lifeline ends it
        assert p.wait(30) == 255  # gone, with an exit status nobody could read
        assert fs.spawn(PROBE, ["0"], _env(), tmp_path / "t.log") is None
        assert told == [fs.error] and "exited with code -9" in fs.error
    finally:
        p.kill()
        fs.close()


# -- vrc launch through the fork server ---------------------------------------------------
def _wait_t0(endpoint: str, launcher: subprocess.Popen, timeout: float = 120.0) -> int:
    """t0 once the launcher hands it out, i.e. once every agent is ready."""
    from common import keys
    from runtime.agentmain import decode_t0
    from runtime.bus import ZenohBus, client_config

    with ZenohBus(client_config([endpoint])) as bus:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert launcher.poll() is None, f"the launch ended early with code {launcher.returncode}"
            for _k, payload in bus.query(keys.run("x1"), timeout_s=1.0):
                return decode_t0(payload)
            time.sleep(0.1)
    raise AssertionError("no t0 handed out")


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None, reason="needs root and iproute2 (ip netns)")
@SHARES_SERVER
def test_a_fork_runs_in_the_network_namespace_it_is_given_and_a_missing_one_is_its_error(server, tmp_path):
    name = f"vrcfs{os.getpid() % 100000}"
    if subprocess.run(["ip", "netns", "add", name], capture_output=True).returncode != 0:
        pytest.skip("ip netns add failed here")
    try:
        path = f"/run/netns/{name}"
        log = tmp_path / "in.log"
        p = server.spawn(PROBE, ["0"], _env(), log, cwd=str(REPO), netns=path)
        assert p is not None and p.wait(30) == 0, log.read_text()
        seen = _seen(log)
        assert seen["netns"] == f"net:[{os.stat(path).st_ino}]"  # the namespace's own inode, not ours
        assert seen["netns"] != os.readlink("/proc/self/ns/net")
        bad = tmp_path / "bad.log"
        q = server.spawn(PROBE, ["0"], _env(), bad, cwd=str(REPO), netns=f"/run/netns/{name}-none")
        assert q is not None and q.wait(30) == 1
        assert "no network namespace" in bad.read_text()
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


@pytest.mark.live(shares_host=True)
@SHARES_SERVER
def test_a_fork_runs_at_its_requesters_niceness_not_the_servers(server, tmp_path):
    """As a fresh interpreter started by the requester would: the suite's unit tests ask at a
    lower priority than its live runs, through the same server."""
    assert server.ready(), server.error
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    servers = os.getpriority(os.PRIO_PROCESS, server.pid)
    try:
        for nice in (mine, min(mine + 3, 19)):
            os.setpriority(os.PRIO_PROCESS, 0, nice)
            log = tmp_path / f"n{nice}.log"
            p = server.spawn(PROBE, ["0"], _env(), log, cwd=str(REPO))
            assert p is not None and p.wait(30) == 0, log.read_text()
            assert _seen(log)["nice"] == nice
        assert os.getpriority(os.PRIO_PROCESS, server.pid) == servers  # the server's own is unchanged
    finally:
        take_niceness(mine)  # back where it was, where this process may raise it again


def test_a_starter_without_the_room_of_a_fork_starts_a_fresh_server(tmp_path):
    # a test worker is an interpreter started from a command line (no fork server's blank room): here=True
    # must fall back to a fresh interpreter, which serves as ever
    fs = ForkServer(tmp_path / "forkserver.log", dict(os.environ, PYTHONUNBUFFERED="1"), here=True)
    try:
        assert fs.here is False and fs.describe()["started"] == "a fresh interpreter"
        log = tmp_path / "p.log"
        p = fs.spawn(PROBE, ["3"], _env(), log, cwd=str(REPO))
        assert p is not None and p.wait(30) == 3
    finally:
        assert fs.close() == 0


def _start_launch(tmp_path: Path, *args: str) -> tuple[subprocess.Popen, Path, str]:
    out = tmp_path / "run"
    port = free_port()
    p = subprocess.Popen([sys.executable, "-m", "vrc.cli", "launch", "occluded-pedestrian", "--no-picture",
                          "--port", str(port), "--out", str(out), *args], cwd=REPO, stdin=subprocess.DEVNULL,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return p, out, f"tcp/127.0.0.1:{port}"


@pytest.fixture(scope="module")
def stopped_run(tmp_path_factory):
    """A launch with a kill and start of the cloud and a restart of a unit, stopped by SIGTERM
    4.5 s into the scenario."""
    tmp = tmp_path_factory.mktemp("forked")
    p, out, ep = _start_launch(tmp, "--duration", "60", "--fault", "kill:cloud@1s", "--fault", "start:cloud@2s",
                               "--fault", "restart:rsu-1@2.5s")
    try:
        t0 = _wait_t0(ep, p)
        time.sleep(max(0.0, (t0 - time.time_ns()) / 1e9 + 4.5))
        p.send_signal(signal.SIGTERM)
        stdout, _ = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    return p.returncode, stdout, json.loads((out / "summary.json").read_text()), out


@pytest.mark.live
def test_sigterm_of_a_launch_flushes_every_forked_agents_summary_and_the_recording(stopped_run):
    code, stdout, s, out = stopped_run
    assert code == 130 and s["failures"] == ["interrupted"], stdout
    fs = s["fork_server"]
    agents = [n for n in s["agents"] if not n.startswith("router/")]
    assert set(AGENTS) <= set(agents)
    assert fs["error"] is None and fs["refused"] == [] and fs["forked"] == 1 + len(agents) + 2  # router, +2 restarts
    assert fs["started"] == "a fresh interpreter"  # a launcher started from a shell (the tests' own: forked from it)
    pids = set()
    for name in agents:
        a = s["agents"][name]
        assert all(a["forked"]), name
        assert a["exit_codes"][-1] == 0 and a["summary"] is not None, name  # its own SIGTERM path ran
        assert a["summary"].get("pid", a["pids"][-1]) == a["pids"][-1]
        pids |= set(a["pids"])
        assert (out / "logs" / f"{name.replace('/', '-')}.log").exists()
    assert len(pids) == len(agents) + 2 and fs["pid"] not in pids  # a process each (the two restarts new ones)
    assert s["mcap"]["complete"] and s["mcap"]["messages"] > 100, s["mcap"]["lost"]
    assert "listening on" in (out / "logs" / "router-router.log").read_text()


@pytest.mark.live
def test_a_killed_and_restarted_agent_is_a_new_fork(stopped_run):
    _code, stdout, s, _out = stopped_run
    for name in ("cloud/cloud", "rsu/rsu-1"):
        a = s["agents"][name]
        assert a["instances"] == 2 and a["forked"] == [True, True], (name, a["events"])
        assert a["exit_codes"] == [-signal.SIGKILL, 0], (name, stdout)  # the kill, then SIGTERM at the end
        assert len(a["summaries"]) == 1 and a["summaries"][0]["t0_ns"] == s["t0_ns"]  # joined the same run
        assert a["summaries"][0]["started_ns"] > s["t0_ns"]
    assert s["agents"]["cloud/cloud"]["summary"]["sent"]  # the new cloud ran and sent


def _descendants(root: int) -> set[int]:
    parents = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat", "rb") as fh:
                    parents[int(d)] = int(fh.read().rpartition(b")")[2].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    found, frontier = set(), {root}
    while frontier:
        frontier = {pid for pid, pp in parents.items() if pp in frontier} - found
        found |= frontier
    return found


@pytest.mark.live
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the subreaper is Linux's")
def test_a_sigkilled_launcher_leaves_no_agent_and_no_fork_server(tmp_path):
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
        pytest.skip("prctl(PR_SET_CHILD_SUBREAPER) is not available here")
    p, out, ep = _start_launch(tmp_path, "--duration", "60")
    try:
        _wait_t0(ep, p)
        left = _descendants(p.pid)  # the fork server, and the router, recorder and agents it forked
        assert len(left) >= 1 + 1 + len(AGENTS), left
    finally:
        p.kill()
        p.wait(10)
    codes = {}
    deadline = time.monotonic() + 30
    while left - set(codes) and time.monotonic() < deadline:  # each orphan is handed to this process
        for pid in left - set(codes):
            try:
                done, status = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                continue  # not handed over yet
            if done:
                codes[pid] = os.waitstatus_to_exitcode(status)
        time.sleep(0.05)
    for pid in left - set(codes):
        os.kill(pid, signal.SIGKILL)
    assert not left - set(codes), f"outlived the launcher by 30 s: {sorted(left - set(codes))}"
    # each stopped through its own SIGTERM path (the lifeline), the server at the end of its request pipe
    assert set(codes.values()) == {0}, codes
    written = {f.name for f in (out / "agents").glob("*.json")}
    assert {"cloud-cloud.json", "veh-icv-1.json", "recorder-recorder.json"} <= written, written


if __name__ == "__main__":
    probe()
