"""The cloud's compiled kernels (numba), loaded off the start path, numpy until then.

The planner's path finish (way points, smoothing, spline, each point's nearest node, speed
limits) and preview, the risk's probe points and anchor-probe pairs, the RiskMap's bytes
and fusion's near pairs and walk over the tracks are hundreds of numpy calls (or Python
loops) on tens to thousands of values; :mod:`cloud_agent._jit` does the same operations
value by value, compiled, and gives the same values to the last bit. Nothing here is
imported or compiled when the cloud's modules are: :func:`get` is None (callers take their
numpy code) until :func:`load` (at once, for a benchmark) or :func:`warm_up` (in a thread
of its own, for a running agent) has brought the kernels in. Numba compiles them the
first time on a machine (about 7 s of CPU on a fast one) and keeps them in its cache;
later processes load them from there (numba's import and the load, about 0.3-0.5 s).

``VRC_JIT=0`` in the environment: never loaded, numpy throughout (the same results)."""

from __future__ import annotations

import gc
import importlib.util
import os
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

ENV = "VRC_JIT"
ASIDE_ENV = "VRC_JIT_ASIDE"  # set in the process aside: it compiles in itself

_compiled = None  # cloud_agent._jit once loaded
_lock = threading.Lock()
_thread: threading.Thread | None = None
status: dict = {"state": "not loaded", "load_s": None, "error": None, "rss_kb": None}


def _rss_kb() -> int | None:
    """This process's resident memory [kB] (Linux), else None."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024
    except (OSError, ValueError, IndexError):
        return None


def get():
    """The compiled kernels (the module :mod:`cloud_agent._jit`), or None: use numpy."""
    return _compiled


def available() -> bool:
    """Whether the kernels may be loaded here: numba installed and ``VRC_JIT`` not 0."""
    return os.environ.get(ENV, "1").strip() != "0" and importlib.util.find_spec("numba") is not None


def _compile_aside() -> None:
    """Compile the kernels into numba's cache in a process of its own, at the lowest
    priority, and wait for it: a machine's first run compiles for seconds, and in this
    process that would hold the interpreter's lock from the agent's ticks; after it, or
    with the cache already there (the process then only loads it), :func:`load` here only
    reads the cache."""
    import subprocess  # here: only a machine's first run needs it, and every cloud would import it at start

    code = "from cloud_agent import kernels; kernels.load()"
    try:  # no preexec_fn: this process has threads (zenoh's), and a fork of it must only exec
        proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, env=dict(os.environ, **{ASIDE_ENV: "1"}))
    except OSError:
        return  # load() compiles here then, as it would have
    try:
        os.setpriority(os.PRIO_PROCESS, proc.pid, 19)
    except (OSError, AttributeError):
        pass
    try:
        proc.wait(COMPILE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


COMPILE_TIMEOUT_S = 600.0
# what the callers call
KERNELS = ("spline_a", "spline_b", "line_path", "preview_risk", "hazard_risk", "risk_bytes", "groups",
           "near_pairs")


@contextmanager
def _one_compiler():
    """Hold a lock beside the cache while the kernels come in: processes that start at once
    on a fresh machine (test workers, a launch's agents) compile them once, the others wait
    and read the cache. Without the lock (no such folder, not writable) each goes on alone."""
    try:
        import fcntl

        folder = Path(__file__).with_name("__pycache__")
        folder.mkdir(exist_ok=True)
        fh = open(folder / "_jit.lock", "a+b")  # held across the yield
    except (ImportError, OSError):
        yield
        return
    try:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield
    finally:
        fh.close()  # the lock goes with it


def _cached() -> bool:
    """Whether numba's cache beside :mod:`cloud_agent._jit` has every kernel, written after the
    source last changed (a guess from the files' times: numba itself checks the source's stamp)."""
    src = Path(__file__).with_name("_jit.py")
    try:
        stamp = src.stat().st_mtime
        return all(any(p.stat().st_mtime >= stamp for p in (src.parent / "__pycache__").glob(f"_jit.{name}-*.nbi"))
                   for name in KERNELS)
    except OSError:
        return False


def load(freeze: bool = False):
    """Bring the kernels in now (compiled, or from numba's cache) and return them; None
    when they are not available or fail to compile (said in :data:`status`).

    Numba brings some 80,000 objects that Python's collector would walk in every full
    collection from then on (tens of ms each): the collector waits while they come in, and
    with ``freeze`` (a process that runs on, as an agent) everything held by then is left
    out of its collections (``gc.freeze``: the site, the imports, the kernels)."""
    global _compiled
    with _lock:
        if _compiled is not None or status["state"] in ("off", "failed"):
            return _compiled
        if not available():
            status["state"] = "off"
            return None
        t = time.perf_counter()
        rss0 = _rss_kb()
        if os.environ.get(ASIDE_ENV) != "1" and not _cached():
            # a machine's first run: compiled at the lowest priority, whoever asks (a bench, a test
            # worker), so the compile takes only what the host's other work leaves (7 s of CPU here,
            # tens of seconds on a slow host, where at normal priority it starved the live runs)
            _compile_aside()
        collecting = gc.isenabled()
        gc.disable()
        try:
            with _one_compiler():
                from cloud_agent import _jit
                _jit.warm()
        except Exception as exc:  # numba missing a feature, a compiler error: numpy stays
            status.update(state="failed", error=f"{type(exc).__name__}: {exc}")
            return None
        finally:
            if freeze:
                gc.freeze()
            if collecting:
                gc.enable()
        rss1 = _rss_kb()  # what numba, LLVM and the kernels hold (about 40-70 MB)
        status.update(state="ready", load_s=time.perf_counter() - t,
                      rss_kb=rss1 - rss0 if rss0 is not None and rss1 is not None else None)
        _compiled = _jit
        return _compiled


def warm_up() -> None:
    """:func:`load` in a thread of its own (once per process; it compiles aside first where
    the cache looks stale), frozen after: the caller goes on with
    numpy until the kernels are in. A daemon: an agent told to stop meanwhile does not wait
    for a compile (on a slow machine's first run tens of seconds); the process aside goes
    on and fills the cache for the next."""
    global _thread
    if _thread is not None or _compiled is not None or not available():
        return

    _thread = threading.Thread(target=load, kwargs={"freeze": True}, name="vrc-jit-load", daemon=True)
    _thread.start()


@contextmanager
def using(kernels):
    """Within the block, :func:`get` gives ``kernels`` (None: numpy), for tests that compare the two."""
    global _compiled
    held = _compiled
    _compiled = kernels
    try:
        yield
    finally:
        _compiled = held
