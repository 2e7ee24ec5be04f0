"""The SUMO world over real processes: ``vrc launch sumo-crossing``, the world agent its own
process started before t0 behind the start barrier like every other agent; its first 15 s:
the ICV waits at SUMO's red (relayed by a roadside unit) and goes on the green. Virtual time
(``vrc sim``) on the same seed gives the same traffic: SUMO's actors, nearly all where they were live."""

from __future__ import annotations

import json
import math

import pytest
from mcap.reader import make_reader

pytest.importorskip("sumolib")
pytest.importorskip("libsumo")

from common.geo import LocalFrame  # noqa: E402
from common.link import resolve_links  # noqa: E402
from common.messages import SignalState, VehicleState, WorldTruth, decode  # noqa: E402
from common.scenario import load_scenario  # noqa: E402
from vrc.sim import T0_NS, run_virtual  # noqa: E402

pytestmark = pytest.mark.live


def test_launch_sumo_crossing(procs, tmp_path):
    out = tmp_path / "run"
    res = procs.run("launch", "sumo-crossing", "--no-picture", "--latency", "100ms", "--duration", "15",
                    "--out", str(out), timeout=240)
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"], summary["failures"]
    world = summary["agents"]["world/world"]
    assert world["exit_code"] == 0
    core = world["summary"]["core"]
    # 15 s on the 0.1 s grid is 150 steps; a stalled host skips the grid instants it missed (a
    # third of a core ran 133), and the world ran the scene throughout either way
    assert core["backend"] == "libsumo" and core["steps"] >= 100 and core["actors_seen"] >= 10
    assert world["summary"]["t0_source"] == "launcher" and world["summary"]["ready_ns"] < world["summary"]["t0_ns"]
    veh = summary["vehicles"]["veh/icv-1"]
    assert veh["collided"] is False, veh["collisions"]
    assert min(veh["min_gap_m"].values()) > 0.5 and len(veh["min_gap_m"]) >= 10  # against SUMO's actors
    for rsu in ("rsu/rsu-1", "rsu/rsu-2"):
        got = summary["agents"][rsu]["summary"]["received"]
        assert got.get("vrc/x2/world/truth", 0) >= 90, got
        assert summary["agents"][rsu]["summary"]["core"]["detections"] > 100
    # the truth is on the wire and in the recording, moving
    xs: dict[str, list[float]] = {}
    live: dict[int, dict[str, tuple[float, float]]] = {}  # grid instant -> SUMO's actors there
    north, front = [], []  # the north approach's relayed signal; the ICV's front (t, y, speed)
    sc = load_scenario("sumo-crossing")
    frame = LocalFrame(sc.site_params.origin_lat_deg, sc.site_params.origin_lon_deg)
    t0 = world["summary"]["t0_ns"]
    topics = ["vrc/x2/world/truth", "vrc/x2/rsu/rsu-1/signal", "vrc/x2/veh/icv-1/state"]
    with open(out / "traffic.mcap", "rb") as fh:
        for _schema, _channel, message in make_reader(fh).iter_messages(topics=topics):
            msg = decode(message.data)
            t = (msg.stamp_ns - t0) / 1e9
            if isinstance(msg, WorldTruth):
                live[round(t * 10)] = {a.id: (a.x_m, a.y_m) for a in msg.actors}
                for a in msg.actors:
                    xs.setdefault(a.id, []).append(a.x_m)
            elif isinstance(msg, SignalState):
                north.append((t, {s.id: s.state for s in msg.signals}["C:N_in_2"]))
            elif isinstance(msg, VehicleState) and t >= 0:
                front.append((t, float(frame.to_local(msg.lat_deg, msg.lon_deg)[1]) - 4.5 / 2, msg.speed_mps))
    assert len(xs) >= 10
    assert max(max(v) - min(v) for v in xs.values()) > 30.0
    green_at = min(t for t, st in north if st == "green")  # SUMO's program: red until 6 s
    assert 5.5 < green_at < 6.5 and all(st == "red" for t, st in north if t < green_at)
    red = [(y, v) for t, y, v in front if t < green_at]
    assert min(y for y, _ in red) > 13.0 and min(v for _, v in red) < 0.3  # stood before the stop line
    assert min(y for t, y, _ in front if t > green_at) < 12.0  # and went on on the green
    assert "world/world" in res.stdout and "result: ok" in res.stdout
    # virtual time on the same seed: the same actors at the grid instants both have, where they were
    # live. SUMO's own traffic is the same to the millimetre; what reacts to the ICV moves with the
    # ICV's live timing: within 3 mm on a quiet host, at a third of a core up to 0.64 m with a tenth of
    # the actor-instants more than 0.15 m off. Another seed: other actors, the rest metres off
    virt = run_virtual(sc, links=resolve_links(sc.links, "100ms", 0.0, [], []), duration_s=15.0, record=True)
    assert virt.vehicle("icv-1")["collided"] is False
    truths = [decode(p) for _, key, p in virt.published if key == "vrc/x2/world/truth"]
    virtual = {round((m.stamp_ns - T0_NS) / 1e8): {a.id: (a.x_m, a.y_m) for a in m.actors} for m in truths}
    both = sorted(set(live) & set(virtual))
    assert len(both) >= 100  # a stalled host skips grid instants live
    same_set = [k for k in both if set(live[k]) == set(virtual[k])]
    assert len(same_set) >= 0.9 * len(both), sorted(set(both) - set(same_set))
    off = sorted(math.dist(p, virtual[k][i]) for k in same_set for i, p in live[k].items())
    assert len(off) > 1000 and off[len(off) // 2] < 0.01 and off[int(0.9 * len(off))] < 1.0, off[-10:]
