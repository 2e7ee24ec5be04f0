"""A fork server: the heavy imports of an agent done once, each agent a fork of them.

Every agent ``vrc launch`` starts is ``python -m vrc.cli ROLE ...``: a fresh interpreter
that imports numpy, pyproj, zenoh, msgspec, msgpack and our packages before it does
anything (about 0.2 s of CPU each on a fast host, several times that on a slow one, and
a launch starts six or seven of them). The fork server is one helper process that does
those imports once (:data:`WARM`) and then, on request, forks a child per agent that runs
exactly what ``python -m MODULE ARGV`` would run, the way Android's zygote or
multiprocessing's forkserver start their workers. Each agent is still a process of its
own, with its own pid, session, zenoh session, log file and environment.

The server opens no zenoh session, starts no thread of its own and configures no
logging: a fork copies only the thread that forks, so nothing the child needs may live
in another thread (numpy's BLAS pool, started by its import, is rebuilt after a fork).

What a child gets, as a fresh interpreter started by ``subprocess.Popen`` would:

* its own session (``setsid``), stdin ``/dev/null``, stdout and stderr its log file;
* the request's environment, working directory and ``sys.argv``; ``VRC_PARENT_PID``
  (runtime/lifeline.py) names the fork server, its parent, which exits as soon as its
  starter is gone (the request pipe's end of file), so the child's lifeline fires then;
* every signal handler back to the interpreter's start (SIGINT raises
  KeyboardInterrupt, SIGPIPE and SIGXFSZ ignored, the rest default), no signal blocked;
* fresh entropy: ``random`` reseeds itself after a fork, numpy's global generator is
  reseeded here (else every agent would draw the same numbers);
* none of the server's descriptors but the ones every process has (the request and
  answer pipes and the other children's are closed);
* the module run by ``runpy`` as ``__main__``; the child then leaves through the
  interpreter's own exit (non-daemon threads joined, atexit handlers, buffers flushed),
  so its exit status is what the same command would have returned.

Variables read when an interpreter or a library starts (``PYTHON*``, ``LD_*``, the BLAS
thread counts, PROJ's) must be the server's own: a request that differs in one of them
is refused, and the starter runs that command as a fresh interpreter instead.

The protocol, one JSON object per line. Requests: ``{"module", "argv", "env", "cwd",
"log"}`` (and ``"err"``, a file for stderr alone, where a caller reads the two apart).
Answers: ``{"ready": pid}`` once the imports are done, then per request ``{"pid": pid}``
or ``{"error": text}``, and whenever a child ends ``{"exit": pid, "code": code}`` (``code``
as ``Popen.returncode``: negative for a signal).

:class:`ForkServer` is the starter's side: :meth:`ForkServer.spawn` returns a
:class:`ForkedProc` with ``Popen``'s interface (pid, poll, wait, send_signal, terminate,
kill, returncode), or None when the server cannot serve (the caller then uses Popen).
"""

from __future__ import annotations

import gc
import importlib
import json
import os
import queue
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

# what every agent, the router and the recorder import before they do anything (what one
# imports later, lazily, each child imports for itself)
WARM = ("numpy", "pyproj", "zenoh", "msgspec", "msgpack", "mcap.writer",
        "vrc.roster", "vrc.router", "vrc.tools.record", "vrc.referee",
        "runtime.agentmain", "runtime.bus", "runtime.runner", "runtime.lifeline", "runtime.recording",
        "roadside_agent.main", "cloud_agent.main", "vehicle_agent.main", "world_agent.main")
# environment read when the interpreter or a library is loaded: a child with other values needs a fresh interpreter
STARTUP_ENV_PREFIXES = ("PYTHON", "LD_", "OPENBLAS", "OMP_", "MKL_", "GOTO", "PROJ", "PYPROJ", "MALLOC")
READY_TIMEOUT_S = 120.0  # imports on a slow, busy host; past this the starter gives up on the server
ANSWER_TIMEOUT_S = 30.0
UNKNOWN_EXIT = 255  # a child's exit status once the server that would have reported it is gone
PARENT_ENV = "VRC_PARENT_PID"  # runtime.lifeline.ENV, spelled out: this module imports nothing of ours at the top
CMDLINE_ROOM = 4096  # bytes of the server's own command line, blank, that a child writes its command line into


OFF_ENV = "VRC_NO_FORK_SERVER"  # set (to anything but 0): every process a fresh interpreter


def turned_off(env) -> bool:
    """Whether ``env`` (os.environ or a copy) turns the fork server off."""
    return env.get(OFF_ENV, "") not in ("", "0")


def startup_env(env: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in env.items() if k.startswith(STARTUP_ENV_PREFIXES)}


# -- the server ------------------------------------------------------------------------
def _send(fd: int, obj: dict) -> None:
    data = (json.dumps(obj) + "\n").encode()
    while data:
        data = data[os.write(fd, data):]


def serve(req_fd: int, ans_fd: int, warm: tuple[str, ...] = WARM) -> dict | None:
    """The server's loop. Returns None in the server once its starter is gone (end of
    file on ``req_fd``, or its end of ``ans_fd`` closed); returns a request in each forked
    child, which runs it."""
    try:
        return _serve(req_fd, ans_fd, warm)
    except BrokenPipeError:
        return None


def _serve(req_fd: int, ans_fd: int, warm: tuple[str, ...]) -> dict | None:
    for name in warm:
        try:
            importlib.import_module(name)
        except Exception as exc:  # the child imports it again and fails where it would have
            print(f"fork server: import {name} failed: {type(exc).__name__}: {exc}", file=sys.stderr)
    own_startup = startup_env(dict(os.environ))
    gc.collect()
    gc.freeze()  # what is imported now stays: the collector of a child never writes to (and so copies) its pages
    sys.stdout.flush()
    sys.stderr.flush()
    _send(ans_fd, {"ready": os.getpid()})
    children: dict[int, int | None] = {}  # pid -> its pidfd (None: polled)
    buf = b""
    while True:
        fds = [req_fd, *(fd for fd in children.values() if fd is not None)]
        polled = any(fd is None for fd in children.values())
        readable, _, _ = select.select(fds, [], [], 0.05 if polled else None)
        for pid in list(children):
            fd = children[pid]
            if fd is not None and fd not in readable and not polled:
                continue
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                if fd is not None:
                    os.close(fd)
                del children[pid]
                _send(ans_fd, {"exit": pid, "code": os.waitstatus_to_exitcode(status)})
        if req_fd not in readable:
            continue
        chunk = os.read(req_fd, 1 << 16)
        if not chunk:
            return None  # the starter is gone (or done): so is the server, and the children's lifeline fires
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            try:
                req = json.loads(line)
                module, argv, env, cwd, log = req["module"], list(req["argv"]), dict(req["env"]), req["cwd"], req["log"]
            except (ValueError, KeyError, TypeError) as exc:
                _send(ans_fd, {"error": f"malformed request: {exc}"})
                continue
            if startup_env(env) != own_startup:
                differ = sorted(set(startup_env(env).items()) ^ set(own_startup.items()))
                _send(ans_fd, {"error": "the environment differs in what an interpreter reads at start: "
                                        + ", ".join(sorted({k for k, _ in differ}))})
                continue
            sys.stdout.flush()
            sys.stderr.flush()
            try:
                pid = os.fork()
            except OSError as exc:
                _send(ans_fd, {"error": f"fork failed: {exc}"})
                continue
            if pid == 0:  # the child: drop the server's descriptors, then run the request
                for fd in (req_fd, ans_fd, *(fd for fd in children.values() if fd is not None)):
                    os.close(fd)
                err = req.get("err")  # stderr to a file of its own (default: the log, with stdout)
                netns = req.get("netns")  # a network namespace to run in (``ip netns``'s file of it)
                nice = req.get("nice")  # the requester's niceness
                return {"module": module, "argv": argv, "env": env, "cwd": cwd, "log": log,
                        "err": err if isinstance(err, str) else None,
                        "netns": netns if isinstance(netns, str) else None,
                        "nice": nice if isinstance(nice, int) and not isinstance(nice, bool) else None}
            try:
                children[pid] = os.pidfd_open(pid)
            except (AttributeError, OSError):
                children[pid] = None  # no pidfd here: the loop polls every 50 ms
            _send(ans_fd, {"pid": pid})


def _reset_signals() -> None:
    """Handlers and mask as a fresh interpreter has them."""
    signal.pthread_sigmask(signal.SIG_SETMASK, set())
    for sig in signal.valid_signals():
        if sig in (signal.SIGKILL, signal.SIGSTOP):
            continue
        try:
            signal.signal(sig, signal.SIG_DFL)
        except (OSError, ValueError, RuntimeError):
            pass
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for name in ("SIGPIPE", "SIGXFSZ"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_IGN)


def _cmdline_span() -> tuple[int, int]:
    """Where this process's command line memory starts and how many bytes it has; (0, 0) if unknown."""
    try:
        with open("/proc/self/stat", "rb") as fh:
            fields = fh.read().rpartition(b")")[2].split()
        start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end: fields 48 and 49 of stat(5)
    except (OSError, ValueError, IndexError):
        return 0, 0
    return start, end - start


def set_cmdline(argv: list[str]) -> bool:
    """What ``ps``, ``pgrep -f`` and ``/proc/PID/cmdline`` show for this process: ``argv``,
    written over the memory of this process's own command line (the server's, which ends in
    :data:`CMDLINE_ROOM` blanks for it), cut to fit. Only that memory is written: the
    environment after it stays. Linux only; False where it cannot be done."""
    import ctypes

    start, room = _cmdline_span()
    if room < 2:
        return False
    data = b"\0".join(a.encode(errors="replace") for a in argv)[:room - 1]
    ctypes.memmove(start, data.ljust(room, b"\0"), room)  # ends in NUL: the kernel shows [start, end)
    return True


CLONE_NEWNET = 0x40000000


def take_niceness(nice: int | None) -> None:
    """Run at the niceness ``nice`` (the requester's): a fork has the priority a fresh interpreter
    its requester started would have, not the server's. Raising the priority back needs the
    privilege to; without it the fork keeps the server's."""
    if nice is None:
        return
    try:
        if os.getpriority(os.PRIO_PROCESS, 0) != nice:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError:
        pass


def enter_netns(path: str) -> None:
    """Move this process into the network namespace at ``path`` (``/run/netns/NAME``), as
    ``ip netns exec NAME`` puts the command it runs (setns(2); root only). SystemExit if it cannot."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as exc:
        raise SystemExit(f"fork server: no network namespace {path}: {exc.strerror}") from None
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            raise SystemExit(f"fork server: cannot enter the network namespace {path}: "
                             f"{os.strerror(ctypes.get_errno())}")
    finally:
        os.close(fd)


def become(req: dict) -> None:
    """In a forked child: turn into ``python -m MODULE ARGV`` (its exit ends the process), in the
    request's network namespace if it names one, at the requester's niceness."""
    os.setsid()
    _reset_signals()
    take_niceness(req.get("nice"))
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    out = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o666)
    os.dup2(out, 1)
    if req.get("err"):
        err = os.open(req["err"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o666)
        os.dup2(err, 2)
        os.close(err)
    else:
        os.dup2(out, 2)
    os.close(out)
    os.chdir(req["cwd"])
    if req.get("netns"):
        enter_netns(req["netns"])  # before the module opens any socket
    set_cmdline([sys.executable, "-m", req["module"], *req["argv"]])
    env = dict(req["env"])
    if PARENT_ENV in env:  # the lifeline watches the parent this process really has: the server
        env[PARENT_ENV] = str(os.getppid())
    os.environ.clear()
    os.environ.update(env)
    np = sys.modules.get("numpy")
    if np is not None:
        np.random.seed()  # the legacy global generator: fresh entropy, not the server's copy
    import runpy

    sys.argv = [req["module"], *req["argv"]]  # [0] becomes the module's file, as with -m
    sys.modules.pop(req["module"], None)  # run afresh as __main__, as -m does (not the copy someone imported)
    runpy.run_module(req["module"], run_name="__main__", alter_sys=True)


def main(argv: list[str] | None = None) -> int:
    """``python -m runtime.forkserver REQ_FD ANS_FD [MODULE,...]`` (the modules to warm; default :data:`WARM`)."""
    args = sys.argv[1:] if argv is None else argv
    req_fd, ans_fd = int(args[0]), int(args[1])
    warm = tuple(m for m in args[2].split(",") if m) if len(args) > 2 and args[2].strip() != "-" else WARM
    req = serve(req_fd, ans_fd, warm)
    if req is None:
        return 0
    become(req)  # the child's module exits through SystemExit, up to the interpreter's top
    return 0


def cmdline_room() -> int:
    """Bytes of this process's command line memory (what :func:`set_cmdline` can write); 0 if unknown."""
    return _cmdline_span()[1]


def can_serve_here() -> bool:
    """Whether this process may fork the server from itself (``ForkServer(here=True)``): its command
    line has the server's room for the children's (it is itself a fork server's child, so it is
    warm too) and it runs one Python thread only (a fork copies only the thread that forks)."""
    return cmdline_room() >= CMDLINE_ROOM and threading.active_count() == 1


def _exit_as_interpreter(run: Callable[[], None]) -> None:
    """Run ``run`` in a forked process, then leave as the interpreter would at its top:
    non-daemon threads joined, atexit handlers run, buffers flushed, the same exit status.
    Never returns, so nothing of the process it was forked from unwinds here."""
    code = 0
    try:
        run()
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    except KeyboardInterrupt:
        import traceback

        traceback.print_exc()
        code = -signal.SIGINT
    except BaseException:  # noqa: BLE001 (what the interpreter prints for an uncaught exception)
        import traceback

        traceback.print_exc()
        code = 1
    try:
        threading._shutdown()
        import atexit

        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        if code < 0:  # ended by a signal, as the interpreter ends on an uncaught KeyboardInterrupt
            signal.signal(-code, signal.SIG_DFL)
            os.kill(os.getpid(), -code)
        os._exit(code & 0xFF)


class _ServerProc:
    """The server forked from the starter itself: the part of ``Popen`` that :class:`ForkServer` uses."""

    def __init__(self, pid: int):
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            done, status = os.waitpid(self.pid, os.WNOHANG)
            if done:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(["fork server"], timeout)
            time.sleep(0.01)
        return self.returncode

    def kill(self) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


# -- the starter's side -----------------------------------------------------------------
class ForkedProc:
    """A child of the fork server, as ``subprocess.Popen`` shows a child."""

    def __init__(self, pid: int, args: list[str], server: ForkServer):
        self.pid = pid
        self.args = args
        self.returncode: int | None = None
        self._server = server
        self._done = threading.Event()

    def _exited(self, code: int) -> None:
        self.returncode = code
        self._done.set()

    def poll(self) -> int | None:
        if self.returncode is None and self._server.lost:
            self._check_lost()
        return self.returncode

    def _check_lost(self) -> None:
        """The server is gone: the child, no longer reported on, is judged by whether it still runs."""
        try:
            with open(f"/proc/{self.pid}/stat", "rb") as fh:
                state = fh.read().rpartition(b")")[2].split()[0]
            if state not in (b"Z", b"X"):
                return
        except (OSError, IndexError):
            pass
        self._exited(UNKNOWN_EXIT)

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(self.args, timeout)
            self._done.wait(0.05 if left is None else min(left, 0.05))
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """Starts the server (its output to ``log_path``) and forks children through it.
    ``env`` is the server's environment (the children's startup variables must match it)."""

    def __init__(self, log_path: Path, env: dict[str, str], warm: tuple[str, ...] | None = None,
                 on_error: Callable[[str], None] | None = None, here: bool = False):
        """``here``: fork the server from this process rather than start an interpreter for it,
        where :func:`can_serve_here` allows (the caller vouches that nothing it set up must not
        be copied: no zenoh session, no open file it still writes); else as without it."""
        self.log_path = Path(log_path)
        self._on_error = on_error  # told once, when it first cannot serve
        self.env = {k: v for k, v in env.items() if k != PARENT_ENV}
        self.error: str | None = None  # why it does not serve, once it does not
        self.lost = False
        self.forked = 0
        self.refused: list[str] = []
        self._ready = threading.Event()
        self._answers: queue.Queue = queue.Queue()
        self._procs: dict[int, ForkedProc] = {}
        self._lock = threading.Lock()
        self._spawn_lock = threading.Lock()
        self._closing = False
        self._pending_args: list[str] = []
        req_r, self._req_w = os.pipe()
        ans_r, ans_w = os.pipe()
        argv = [sys.executable, "-m", "runtime.forkserver", str(req_r), str(ans_w),
                "-" if warm is None else ",".join(warm), " " * CMDLINE_ROOM]  # the room for set_cmdline
        self.here = here and can_serve_here()
        try:
            if self.here:
                self.proc = self._fork_here(req_r, ans_w, warm or WARM, argv)
            else:
                with open(self.log_path, "ab") as log:
                    self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                                 pass_fds=(req_r, ans_w), env=self.env, start_new_session=True)
        except OSError as exc:
            self.proc = None
            self._fail(f"could not start: {exc}")
            os.close(self._req_w)
            os.close(ans_r)
            self._req_w = -1
        finally:
            os.close(req_r)
            os.close(ans_w)
        self._ans = None if self.proc is None else os.fdopen(ans_r, "rb")
        if self._ans is not None:
            self._reader = threading.Thread(target=self._read, name="forkserver", daemon=True)
            self._reader.start()

    def _fork_here(self, req_r: int, ans_w: int, warm: tuple[str, ...], argv: list[str]) -> _ServerProc:
        """The server as a fork of this (warm) process, set up as the interpreter ``argv`` would
        start: its own session, stdin /dev/null, stdout and stderr the log, only its two pipes
        besides, the server's environment, signals as at an interpreter's start, no exit handler
        of this process (a child's exit must not run what this process registered)."""
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid:
            return _ServerProc(pid)

        def serve_here() -> None:
            os.setsid()
            _reset_signals()
            import atexit
            import logging

            atexit._clear()
            atexit.register(logging.shutdown)  # what a fresh interpreter has registered once logging is imported
            null = os.open(os.devnull, os.O_RDONLY)
            os.dup2(null, 0)
            os.close(null)
            out = os.open(str(self.log_path), os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o666)
            os.dup2(out, 1)
            os.dup2(out, 2)
            os.close(out)
            for name in os.listdir("/proc/self/fd"):
                fd = int(name)
                if fd > 2 and fd not in (req_r, ans_w):
                    try:
                        os.close(fd)
                    except OSError:
                        pass  # the directory's own descriptor, already closed
            os.environ.clear()
            os.environ.update(self.env)
            set_cmdline(argv)
            req = serve(req_r, ans_w, warm)
            if req is not None:
                become(req)

        _exit_as_interpreter(serve_here)
        raise AssertionError("unreachable")  # _exit_as_interpreter never returns

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def _read(self) -> None:
        for line in self._ans:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if "ready" in msg:
                self._ready.set()
            elif "exit" in msg:
                with self._lock:
                    p = self._procs.pop(msg["exit"], None)
                if p is not None:
                    p._exited(int(msg["code"]))
            elif "pid" in msg:  # registered here, before its exit can be read
                p = ForkedProc(int(msg["pid"]), self._pending_args, self)
                with self._lock:
                    self._procs[p.pid] = p
                self._answers.put(p)
            else:
                self._answers.put(msg.get("error", "no answer"))
        self.lost = True  # end of file: the server is gone
        if not self._closing:
            try:
                code = self.proc.wait(1) if self.proc is not None else None
            except subprocess.TimeoutExpired:
                code = None
            self._fail(f"the fork server exited with code {code} (see {self.log_path.name})")
        self._ready.set()
        self._answers.put(self.error)

    def ready(self, timeout: float = READY_TIMEOUT_S) -> bool:
        """Wait until it serves; False (and :attr:`error` says why) if it never will."""
        if self.proc is None:
            return False
        if not self._ready.wait(timeout):
            self._fail(f"not ready within {timeout:.0f}s")
            return False
        return not self.lost

    def spawn(self, module: str, argv: list[str], env: dict[str, str], log: Path,
              cwd: str | None = None, err: Path | None = None, netns: str | None = None) -> ForkedProc | None:
        """``python -m MODULE ARGV`` as a fork, writing to ``log`` (its stderr to ``err`` if given),
        in the network namespace ``netns`` (its file, ``/run/netns/NAME``) if given; None if the
        server cannot serve this one (:attr:`refused` and :attr:`error` say why)."""
        if not self.ready():
            return None
        req = {"module": module, "argv": list(argv), "env": dict(env), "cwd": cwd or os.getcwd(),
               "log": str(Path(log).resolve()), "nice": os.getpriority(os.PRIO_PROCESS, 0)}
        if err is not None:
            req["err"] = str(Path(err).resolve())
        if netns is not None:
            req["netns"] = netns
        try:
            with self._spawn_lock:  # one request at a time: the next answer is this one's
                self._pending_args = [sys.executable, "-m", module, *argv]
                _send(self._req_w, req)
                ans = self._answers.get(timeout=ANSWER_TIMEOUT_S)
        except (OSError, queue.Empty) as exc:
            self._fail(f"no answer to a request: {exc or 'timed out'}")
            return None
        if isinstance(ans, ForkedProc):
            self.forked += 1
            return ans
        self.refused.append(f"{module} {' '.join(argv[:1])}: {ans}")
        return None

    def _fail(self, why: str) -> None:
        if self.error is not None:
            return
        self.error = why
        if self._on_error is not None:
            self._on_error(why)

    def close(self, timeout: float = 10.0) -> int | None:
        """End the server (its request pipe closed) and wait for it; its exit code."""
        self._closing = True
        if self._req_w >= 0:
            os.close(self._req_w)
            self._req_w = -1
        if self.proc is None:
            return None
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(5)
        self._reader.join(5)
        return code

    def describe(self) -> dict:
        return {"pid": self.pid, "forked": self.forked, "error": self.error, "refused": self.refused,
                "started": "forked from the starter" if self.here else "a fresh interpreter"}


if __name__ == "__main__":
    sys.exit(main())
