"""The SUMO world over real processes: ``vrc launch sumo-crossing``, the world agent its own
process started before t0 behind the start barrier like every other agent."""

from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader

pytest.importorskip("sumolib")
pytest.importorskip("libsumo")

from common.messages import WorldTruth, decode  # noqa: E402

pytestmark = pytest.mark.live


def test_launch_sumo_crossing(procs, tmp_path):
    out = tmp_path / "run"
    res = procs.run("launch", "sumo-crossing", "--latency", "100ms", "--out", str(out), timeout=240)
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"], summary["failures"]
    world = summary["agents"]["world/world"]
    assert world["exit_code"] == 0
    core = world["summary"]["core"]
    assert core["backend"] == "libsumo" and core["steps"] >= 195 and core["actors_seen"] >= 10
    assert world["summary"]["t0_source"] == "launcher" and world["summary"]["ready_ns"] < world["summary"]["t0_ns"]
    veh = summary["vehicles"]["veh/icv-1"]
    assert veh["collided"] is False, veh["collisions"]
    assert min(veh["min_gap_m"].values()) > 0.5 and len(veh["min_gap_m"]) >= 10  # against SUMO's actors
    assert veh["final_xy_m"][0] > 20.0  # turned left into the east arm
    for rsu in ("rsu/rsu-1", "rsu/rsu-2"):
        got = summary["agents"][rsu]["summary"]["received"]
        assert got.get("vrc/x2/world/truth", 0) >= 150, got
        assert summary["agents"][rsu]["summary"]["core"]["detections"] > 100
    # the truth is on the wire and in the recording, moving
    xs: dict[str, list[float]] = {}
    with open(out / "traffic.mcap", "rb") as fh:
        for _schema, _channel, message in make_reader(fh).iter_messages(topics=["vrc/x2/world/truth"]):
            msg = decode(message.data)
            assert isinstance(msg, WorldTruth)
            for a in msg.actors:
                xs.setdefault(a.id, []).append(a.x_m)
    assert len(xs) >= 10
    assert max(max(v) - min(v) for v in xs.values()) > 30.0
    assert "world/world" in res.stdout and "result: ok" in res.stdout
