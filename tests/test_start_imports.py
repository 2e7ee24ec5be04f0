"""What an agent's start (its main module imported, its command line parsed, its scenario
loaded and its core built, in a fresh interpreter) leaves out: modules a running agent
needs only later, if at all, brought in off the start path (``vrc bench startup`` times it)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from vrc.bench.startup import agent_args

# pyproj: the local frame's transformers come at its first conversion (common.geo), made in a
# thread once the agent's core is built; numba: the cloud's kernels (cloud_agent.kernels)
LATER = ("pyproj", "scipy", "numba", "llvmlite", "mcap", "matplotlib", "importlib.resources")

_CHILD = r"""
import importlib, json, sys
LATER = %r
from common.geo import LocalFrame
from runtime import agentmain
warmed = []
LocalFrame.warm_in_background = lambda self: warmed.append(self.lat0_deg)  # not here: it would import pyproj
mod = importlib.import_module(sys.argv[1])
def built(args, make_core, *a, **kw):
    make_core(agentmain.load_for_agent(args))
    return 0
mod.run_agent = built
rc = mod.main(sys.argv[2:])
print(json.dumps({"rc": rc, "modules": sorted(m for m in LATER if m in sys.modules),
                  "warmed": len(warmed)}))
""" % (LATER,)


def _start(main: str, role: str) -> dict:
    args = [*agent_args(role, "occluded-pedestrian"), "--t0-ns", "1"]
    res = subprocess.run([sys.executable, "-c", _CHILD, main, *args], cwd=Path(__file__).resolve().parents[1],
                         capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_the_cloud_starts_without_what_it_needs_later():
    got = _start("cloud_agent.main", "cloud")
    assert got == {"rc": 0, "modules": [], "warmed": 1}  # and its frame is made ready in a thread of its own


def test_a_vehicle_starts_without_what_it_needs_later():
    got = _start("vehicle_agent.main", "vehicle")
    assert got == {"rc": 0, "modules": [], "warmed": 1}
