"""The referee as its own process (vrc referee), judging a vehicle process through a
real router: it gets every state, scores it against the truth, and a malformed state
is counted without stopping it."""

from __future__ import annotations

import json
import time

import pytest

from common import keys
from runtime.agentmain import encode_t0
from runtime.bus import ZenohBus
from tests.conftest import wait_for

pytestmark = pytest.mark.live


@pytest.mark.live(shares_host=True)
def test_referee_process_scores_a_vehicle_process(procs, router, tmp_path):
    seen: dict = {}
    with ZenohBus.connect([router]) as bus:
        # both wait at the start barrier, as under vrc launch; t0 is handed out once both are ready
        bus.watch_alive("vrc/**", lambda k, a: seen.__setitem__(k, a))
        common = ["--connect", router, "--await-t0", "--duration", "4"]
        ref = procs.start("referee", *common, "--summary", str(tmp_path / "referee.json"), log="referee.log")
        veh = procs.start("vehicle", "--id", "icv-1", *common, "--summary", str(tmp_path / "veh.json"),
                          log="veh.log")
        tokens = (keys.alive("x1", "referee", "referee"), keys.alive("x1", "veh", "icv-1"))
        wait_for(lambda: all(seen.get(k) for k in tokens), 60, "both agents' liveliness tokens")
        t0 = time.time_ns() + 1_000_000_000
        bus.serve(keys.run("x1"), lambda _k: encode_t0(t0))
        wait_for(lambda: time.time_ns() > t0 + 1_000_000_000, 30, "the scene to start")
        bus.publish("vrc/x1/veh/icv-9/state", b"\x93not a state")
        assert veh.wait(timeout=60) == 0 and ref.wait(timeout=60) == 0
    summ = json.loads((tmp_path / "referee.json").read_text())
    vehicle = json.loads((tmp_path / "veh.json").read_text())
    assert summ["role"] == "referee" and summ["id"] == "referee"
    core = summ["core"]
    sent = vehicle["sent"]["vrc/x1/veh/icv-1/state"]
    assert summ["received"]["vrc/x1/veh/icv-1/state"] >= sent - 2  # the last may be in flight at the stop
    # 4 s of scene at 20 Hz, less what the vehicle missed if a slow host handed it t0 after t0 had
    # passed (it joins the scene where it finds it, and that is not the referee's to judge)
    late_s = max(0.0, (vehicle["started_ns"] - t0) / 1e9)
    assert 70 - 20 * late_s <= core["states"]["icv-1"] <= 80, (late_s, core["states"])
    v = core["vehicles"]["icv-1"]
    assert set(v["min_gap_m"]) == {"truck-1", "crash-1", "crash-2", "ped-1", "car-1"}
    assert v["collided"] is False and set(v["min_gap_pedestrians_m"]) == {"ped-1"}
    assert sum(summ["rejected"].values()) == 1  # the malformed one, counted
    assert "collided" not in vehicle["core"]  # the vehicle does not judge itself
