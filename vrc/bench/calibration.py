"""The machine's speed, stated beside every benchmark's figures.

Two fixed workloads, each in a fresh interpreter, so figures measured on two machines
can be compared (divide each by its machine's figure):

* ``python``: a CPython loop of 3 million additions at a script's top level (0.2 s on a
  fast machine, about 1 s on a slow one): what our pure-Python code runs at;
* ``numpy``: a fixed numpy workload on one thread (BLAS threads capped at one): 40
  products of two 256 x 256 float64 matrices, 4 sorts of a million float64 and 10
  element-wise passes (exp, multiply, add) over them, from a fixed seed: what our
  array code runs at.

Each is given as wall and CPU seconds; on a machine others share, the CPU seconds are
the steadier figure. Every ``vrc bench`` writes :func:`measure`'s dict under
``"calibration"`` in its JSON and prints :func:`line`.

A batch of benchmarks run together (a script, the test suite) can share one measurement:
with ``VRC_CALIBRATION_FILE`` set, the first :func:`measure` writes its dict there and the
others within :data:`REUSE_S` take it from there (their dict says ``"reused_from"``),
instead of each spending most of a second of CPU on the same two workloads.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

FIELDS = ("python_loop_s", "python_loop_cpu_s", "numpy_s", "numpy_cpu_s")

_LOOP = """import time
t, c = time.perf_counter(), time.process_time()
s = 0
for i in range(3_000_000):
    s += i
print(time.perf_counter() - t, time.process_time() - c)
"""

_NUMPY = """import time
import numpy as np
rng = np.random.default_rng(0)
a = rng.standard_normal((256, 256))
b = rng.standard_normal((256, 256))
x = rng.standard_normal(1_000_000)
t, c = time.perf_counter(), time.process_time()
for _ in range(40):
    a @ b
for _ in range(4):
    np.sort(x)
for _ in range(10):
    np.exp(x) * x + x
print(time.perf_counter() - t, time.process_time() - c, np.__version__)
"""

NUMPY_WORKLOAD = ("40 x (256x256 @ 256x256 float64), 4 x sort of 1e6 float64, "
                  "10 x exp*x+x over 1e6 float64; one thread")

_ONE_THREAD = {k: "1" for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                                "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")}


def _run(script: str, env: dict[str, str] | None = None) -> list[str]:
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True,
                         env=env)
    return res.stdout.split()


def loop_cpu_seconds() -> tuple[float, float]:
    """Wall and CPU seconds of a CPython loop of 3 million additions at a script's top
    level, in a fresh interpreter: the machine's speed for Python (0.2 s on a fast
    machine, 1 s on a slow one)."""
    wall, cpu = _run(_LOOP)
    return float(wall), float(cpu)


def numpy_cpu_seconds() -> tuple[float, float, str]:
    """Wall and CPU seconds of the fixed numpy workload on one thread, in a fresh
    interpreter, and numpy's version."""
    wall, cpu, version = _run(_NUMPY, env={**os.environ, **_ONE_THREAD})
    return float(wall), float(cpu), version


SHARED_FILE_ENV = "VRC_CALIBRATION_FILE"
REUSE_S = 900.0  # a shared measurement is taken for this long after it was made


def measure() -> dict:
    """Both workloads, once: the dict every benchmark writes under ``"calibration"``; or the
    one a benchmark of the same batch measured a moment ago (``VRC_CALIBRATION_FILE``)."""
    shared = os.environ.get(SHARED_FILE_ENV)
    if shared:
        hit = _shared(Path(shared))
        if hit is not None:
            return hit
    loop_s, loop_cpu_s = loop_cpu_seconds()
    np_s, np_cpu_s, np_version = numpy_cpu_seconds()
    cal = {"python_loop_s": round(loop_s, 4), "python_loop_cpu_s": round(loop_cpu_s, 4),
           "numpy_s": round(np_s, 4), "numpy_cpu_s": round(np_cpu_s, 4),
           "python_workload": "a CPython loop of 3 million additions at top level",
           "numpy_workload": NUMPY_WORKLOAD, "python": sys.version.split()[0], "numpy": np_version,
           "cpus": os.cpu_count(), "load_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
           "measured_utc": datetime.now(UTC).isoformat(timespec="seconds")}
    if shared:
        tmp = Path(f"{shared}.{os.getpid()}.tmp")
        try:
            tmp.write_text(json.dumps(cal))
            os.replace(tmp, shared)  # whole or not at all, for a reader in another process
        except OSError:
            tmp.unlink(missing_ok=True)
    return cal


def _shared(path: Path) -> dict | None:
    """The measurement in ``path`` if one is there, whole, and made within REUSE_S."""
    try:
        if time.time() - path.stat().st_mtime > REUSE_S:
            return None
        cal = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(cal, dict) or not all(isinstance(cal.get(f), float) for f in FIELDS):
        return None
    return {**cal, "reused_from": str(path)}


def line(cal: dict) -> str:
    """One printed line with the machine's speed."""
    return (f"machine speed: python loop {cal['python_loop_cpu_s']:.3f} s CPU ({cal['python_loop_s']:.3f} s wall), "
            f"numpy workload {cal['numpy_cpu_s']:.3f} s CPU ({cal['numpy_s']:.3f} s wall); "
            f"{cal['cpus']} CPUs, load {cal['load_1min']}")


def out_path(out: str | None, bench: str) -> Path:
    """Where a bench writes its JSON: ``--out``, or ``runs/bench-<bench>-<UTC time>.json``; its folder made."""
    path = Path(out) if out else Path("runs") / f"bench-{bench}-{datetime.now(UTC):%Y%m%dT%H%M%SZ}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def report(cal: dict, path: Path | str) -> None:
    """A bench's last two lines: the machine's speed, and where its JSON went."""
    print(line(cal))
    print(f"wrote {path}")
