"""The world agent (world_agent): SUMO stepped on the time grid, its truth, the ICVs in it,
the built-in sumo-crossing in virtual time, and the errors of a SUMO scenario."""

from __future__ import annotations

import os
import subprocess
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("sumolib")
pytest.importorskip("sumo")

from common import keys  # noqa: E402
from common.geo import LocalFrame, yaw_to_heading  # noqa: E402
from common.messages import TruthActor, VehicleState, WorldTruth, decode, encode  # noqa: E402
from common.scenario import load_scenario, resolve  # noqa: E402
from common.truth import FAR, TruthHistory  # noqa: E402
from world_agent.main import make_core  # noqa: E402

T0 = 1_700_000_000 * 1_000_000_000
GRID = 100_000_000
PLAIN = resolve("sumo-crossing").parent / "sumo-crossing"  # the built-in's plain XML stem


def scenario_file(tmp_path: Path, body: str, name: str = "case.toml") -> Path:
    """A SUMO scenario on the built-in junction's plain XML; ``body`` adds its [sumo] and the rest."""
    p = tmp_path / name
    p.write_text(textwrap.dedent(f"""\
        name = "case"
        duration_s = 20.0
        seed = 3
        world = "sumo"
        [site]
        id = "x2"
        plain = "{PLAIN}"
        [site.origin]
        lat_deg = 31.2304
        lon_deg = 121.4737
        """) + textwrap.dedent(body), encoding="utf-8")
    return p


def run_world(core, seconds: float, states=None):
    """Tick the world on the grid for ``seconds``; ``states(k)`` gives (vid, VehicleState)s to
    hand it before tick k. The truths it publishes, decoded from the wire."""
    out = []
    for k in range(int(round(seconds * 10))):
        now = T0 + k * GRID
        for vid, st in (states(k) if states else []):
            core.on_message(keys.veh_state(core.site, vid), st, now)
        for key, msg in core.tick(now):
            assert key == keys.world_truth(core.site)
            out.append(decode(encode(msg)))
    return out


def test_truth_moves_sumo_vehicles_over_time():
    sc = load_scenario("sumo-crossing")
    core = make_core(sc, "world", T0, sc.seed)
    try:
        truths = run_world(core, 8.0)
    finally:
        core.engine.close()
    assert len(truths) == 80 and all(isinstance(t, WorldTruth) for t in truths)
    assert [t.stamp_ns for t in truths] == [T0 + (k + 1) * GRID for k in range(80)]  # the next instant's truth
    first: dict[str, TruthActor] = {}
    moved = 0
    for t in truths:
        for a in t.actors:
            if a.id in first and a.speed_mps > 1.0:
                b = first[a.id]
                moved = max(moved, ((a.x_m - b.x_m) ** 2 + (a.y_m - b.y_m) ** 2) ** 0.5)
            first.setdefault(a.id, a)
    assert len(first) >= 5, sorted(first)
    assert moved > 30.0  # some vehicle drove on at least 30 m
    assert {a.cls for t in truths for a in t.actors} >= {"car", "pedestrian"}
    # every vehicle is on the site's roads: within the arms' band around the junction's axes
    for a in truths[-1].actors:
        if a.cls != "pedestrian":
            assert min(abs(a.x_m), abs(a.y_m)) < 14.0, a
    assert core.summary()["steps"] == 80


def _stopped_icv(frame: LocalFrame, x: float, y: float, stamp_ns: int) -> VehicleState:
    lat, lon = frame.to_wgs84(x, y)
    return VehicleState(lat_deg=float(lat), lon_deg=float(lon), heading_deg=yaw_to_heading(0.0), speed_mps=0.0,
                        length_m=4.5, width_m=1.8, stamp_ns=stamp_ns)


def test_icv_stopped_in_a_lane_makes_sumo_traffic_stop_behind_it(tmp_path):
    """Two ICVs stand still side by side in both lanes of the west approach; dense SUMO
    traffic from the west stops behind them, with a gap, and none gets past."""
    sc = load_scenario(str(scenario_file(tmp_path, """\
        [[sumo.flows]]
        id = "W-E"
        from = "W_in"
        to = "E_out"
        per_hour = 1800
        """)))
    core = make_core(sc, "world", T0, 3)
    frame = LocalFrame(31.2304, 121.4737)
    icv_x = -35.0
    lanes = {"icv-a": -1.75, "icv-b": -5.25}  # W_in runs east on the south side of the axis
    try:
        truths = run_world(core, 16.0, lambda k: [(v, _stopped_icv(frame, icv_x, y, T0 + k * GRID))
                                                  for v, y in lanes.items()])
    finally:
        core.engine.close()
    assert core.icv_misses == 0 and core.icv_moves > 0
    last = truths[-1].actors
    assert not any(a.id in lanes for t in truths for a in t.actors)  # the ICVs are not in the truth
    for t in truths:  # nobody ever passes them
        for a in t.actors:
            assert not (icv_x < a.x_m < 10.0 and -7.0 < a.y_m < 0.0), (t.stamp_ns, a)
    for _vid, y in lanes.items():
        behind = sorted((a for a in last if abs(a.y_m - y) < 1.0 and a.x_m < icv_x), key=lambda a: -a.x_m)
        assert behind, f"no follower in the lane at y={y}"
        lead = behind[0]
        gap = (icv_x - 4.5 / 2) - (lead.x_m + lead.length_m / 2)
        assert 0.5 < gap < 6.0, (lead, gap)  # stopped close behind, not touching
        assert lead.speed_mps < 0.5, lead


def test_traci_runs_the_same_world_as_libsumo(monkeypatch):
    """Over TraCI (a sumo child process) the world is SUMO's same simulation: the same truth."""
    from world_agent.sumo import sumo_binary

    sc = load_scenario("sumo-crossing")
    runs = {}
    for backend in ("libsumo", "traci"):
        if backend == "traci":
            monkeypatch.setenv("VRC_SUMO_BINARY", sumo_binary())
        core = make_core(sc, "world", T0, sc.seed)
        try:
            runs[backend] = run_world(core, 5.0)
        finally:
            core.engine.close()
        assert core.engine.backend == backend
        assert core.engine.proc is None or core.engine.proc.poll() is not None  # the child is gone
    assert runs["traci"] == runs["libsumo"] and any(t.actors for t in runs["libsumo"])


def test_truth_history_interpolates_and_hides_actors_not_in_the_world():
    h = TruthHistory(T0)

    def frame(k, *actors):
        return WorldTruth(actors=[TruthActor(id=i, cls="car", x_m=x, y_m=0.0, yaw_rad=0.0, speed_mps=10.0,
                                             length_m=4.5, width_m=1.8) for i, x in actors], stamp_ns=T0 + k * GRID)

    new = h.add(frame(1, ("a", 0.0)))
    assert [t.id for t in new] == ["a"]
    assert h.add(frame(2, ("a", 1.0), ("b", 50.0)))[0].id == "b"
    a, b = h.tracks["a"], h.tracks["b"]
    assert a.state_at(0.15).x == pytest.approx(0.5)
    assert b.state_at(0.05).x == FAR  # before it appeared
    assert a.state_at(0.25).x == pytest.approx(1.5)  # on at its speed past the newest frame
    h.add(frame(3, ("b", 51.0)))
    assert a.state_at(0.3).x == FAR  # gone from a newer frame: left the world
    assert h.add(frame(2, ("c", 0.0))) == [] and h.stale == 1


def test_sim_sumo_crossing_runs_without_collision_and_the_icv_waits_for_the_green():
    """The ICV arrives at the north stop line on SUMO's red (the light's program starts 84 s
    into its cycle: red until 6 s): the roadside unit relays the world's signal, the cloud's
    stop line holds the ICV before the line, and on the green it turns left."""
    from vrc.sim import T0_NS, run_virtual

    sc = load_scenario("sumo-crossing")
    res = run_virtual(sc, record=True)
    frame = LocalFrame(sc.site_params.origin_lat_deg, sc.site_params.origin_lon_deg)
    north, front = [], []  # (t, state) of the north approach's signals; (t, front y, speed) of the ICV
    for _now, key, payload in res.published:
        msg = decode(payload)
        t = (msg.stamp_ns - T0_NS) / 1e9
        if key == keys.rsu_signal("x2", "rsu-1"):
            states = {s.id: s.state for s in msg.signals}
            assert {"C:N_in_1", "C:N_in_2"} <= set(states)  # rsu-1 is the unit nearest the north stop line
            north.append((t, states["C:N_in_2"]))
        elif key == keys.rsu_signal("x2", "rsu-2"):
            assert not any(s.id.startswith("C:N_in") for s in msg.signals)  # each signal relayed once
        elif key == keys.veh_state("x2", "icv-1") and t >= 0:
            _x, y = frame.to_local(msg.lat_deg, msg.lon_deg)
            front.append((t, float(y) - 4.5 / 2, msg.speed_mps))
    green_at = min(t for t, st in north if st == "green")
    assert all(st == "red" for t, st in north if t < green_at) and 5.5 < green_at < 6.5  # SUMO's program
    stop_y = 13.0  # the north stop line (the arm's start)
    red = [(y, v) for t, y, v in front if t < green_at]
    assert min(y for y, _ in red) > stop_y and min(v for _, v in red) < 0.3  # stood before the line on the red
    assert min(y for t, y, _ in front if t > green_at) < 0.0  # and went on on the green
    assert res.runners["cloud/cloud"].core.counters["signal_changes"] >= 2  # the red set changed with SUMO's
    world = res.runners["world/world"].core.summary()
    assert world["steps"] >= 200 and world["actors_seen"] >= 10 and world["icv_misses"] == 0
    assert world["persons_seen"] >= 1
    v = res.vehicle("icv-1")
    assert v["collided"] is False, v["collisions"]
    sumo_ids = set(res.runners["referee/referee"].core.ids)
    assert len(sumo_ids) >= 10 and set(v["min_gap_m"]) <= sumo_ids  # measured against the world's actors
    assert min(v["min_gap_m"].values()) > 0.5
    assert v["final_xy_m"][0] > 20.0  # it turned left into the east arm and left the junction
    rsu = res.runners["rsu/rsu-1"].core.summary()
    assert rsu["detections"] > 100  # the units sense the world's traffic


def test_scripted_scenarios_have_a_playback_world():
    from vrc import roster

    sc = load_scenario("occluded-pedestrian")
    assert sc.world is None and roster.get("world").ids(sc) == ["world"]
    core = make_core(sc, "world", T0, 7)
    assert core.engine.backend == "script" and core.subscriptions() == []  # it hears no states


# -- errors: one line, exit 2, nothing left running ---------------------------------------
@pytest.fixture
def vrc(procs):
    """``vrc ARGS`` to its end (``procs.run``: a fork of the worker's fork server, else a fresh
    interpreter), with ``env`` added to the environment; its exit code and output."""
    return procs.run


def one_error(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: "), res.stderr
    return lines[0]


def test_bad_net_is_one_error_line(tmp_path, vrc):
    (tmp_path / "bad.net.xml").write_text("<net><edge", encoding="utf-8")
    p = scenario_file(tmp_path, "")
    p.write_text(p.read_text().replace(f'plain = "{PLAIN}"', 'net = "bad.net.xml"'), encoding="utf-8")
    line = one_error(vrc("sim", str(p), "--duration", "1"))
    assert "site.net" in line and "bad.net.xml" in line


def test_flow_on_a_missing_edge_is_one_error_line(tmp_path, vrc):
    p = scenario_file(tmp_path, """\
        [[sumo.flows]]
        id = "f"
        from = "W_in"
        to = "Q_out"
        per_hour = 100
        """)
    line = one_error(vrc("sim", str(p), "--duration", "1"))
    assert "sumo.flows[0].to" in line and "Q_out" in line


def test_routes_file_on_a_missing_edge_is_one_error_line(tmp_path, vrc):
    (tmp_path / "extra.rou.xml").write_text(
        '<routes><vehicle id="v" depart="0"><route edges="W_in nowhere"/></vehicle></routes>\n', encoding="utf-8")
    p = scenario_file(tmp_path, """\
        [sumo]
        routes = "extra.rou.xml"
        """)
    line = one_error(vrc("sim", str(p), "--duration", "1"))
    assert "SUMO failed to start" in line and "nowhere" in line


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.parametrize("hang", [False, True])
def test_sumo_that_fails_to_start_is_one_error_line_and_no_orphan(tmp_path, vrc, hang):
    """Over TraCI (a sumo binary named by VRC_SUMO_BINARY): one that exits with an error, and
    one that never answers; both are one error line, and the process is gone after."""
    pid_file = tmp_path / "sumo.pid"
    fake = tmp_path / "sumo"
    fake.write_text("#!/bin/sh\n"
                    f"echo $$ > {pid_file}\n"
                    + ("exec sleep 60\n" if hang else "echo 'Error: cannot load the network' >&2\nexit 1\n"),
                    encoding="utf-8")
    fake.chmod(0o755)
    env = {"VRC_SUMO_BINARY": str(fake), "VRC_SUMO_START_TIMEOUT_S": "1.5"}
    line = one_error(vrc("sim", "sumo-crossing", "--duration", "1", env=env))
    assert "SUMO failed to start" in line
    if not hang:
        assert "cannot load the network" in line
    pid = int(pid_file.read_text())
    assert not _alive(pid), f"sumo {pid} left running"


def test_bench_world_writes_its_figures(tmp_path, vrc):
    """The bench on its own grid (its net made from the plain XML, its persons from its routes
    file), 2 s of it with the flows scaled: the figures, the stages and the most vehicles and
    persons at once, each counted by kind."""
    out = tmp_path / "bench.json"
    res = vrc("bench", "world", "--scenario", "sumo-bench-grid", "--seconds", "2", "--warmup", "1",
              "--per-hour", "1300", "--out", str(out))
    assert res.returncode == 0, res.stderr
    import json

    d = json.loads(out.read_text())
    assert d["scenario"] == "sumo-bench-grid" and d["ticks_measured"] == 10 and d["backend"] == "libsumo"
    veh, per = d["vehicles_at_once"], d["persons_at_once"]
    assert veh["max"] >= veh["min_measured"] >= 1 and per["max"] >= 1
    assert d["max_actors"] <= veh["max"] + per["max"] and d["persons_seen"] >= per["max"]
    assert d["tick_wall_ms"]["p50"] > 0 and d["tick_cpu_ms"]["max"] >= d["tick_cpu_ms"]["p50"] > 0
    assert set(d["stage_cpu_ms"]) == {"icvs", "sumo_step", "sumo_read", "truth_build"}
    assert d["stage_cpu_ms"]["sumo_read"]["mean"] > 0 and d["over_budget_ticks"] >= 0
    assert "python_loop_cpu_s" in d["calibration"] and "wrote" in res.stdout


@pytest.mark.parametrize("role", ["world", "rsu", "referee", "veh"])
def test_sumo_scenario_cores_survive_hostile_input(role):
    """The world, a roadside unit sensing the truth, a vehicle whose sensor senses it and the
    referee scoring against it, each on the runner's whole receive path, with valid,
    hostile-in-content and broken states and truths: nothing raises, every payload is received
    or rejected by reason, and the core goes on."""
    import random

    from common.clock import VirtualClock
    from runtime.bus import VirtualBus
    from runtime.runner import AgentRunner
    from tests.test_fuzz import _stream
    from vrc import roster

    sc = load_scenario("sumo-crossing")
    agent_id = {"world": "world", "rsu": "rsu-1", "referee": "referee", "veh": "icv-1"}[role]
    core = roster.get(role).build(sc, agent_id, T0, 7)
    clock = VirtualClock(T0 - 10**9)
    bus = VirtualBus()
    runner = AgentRunner(core, bus, clock)
    runner.start()
    subscribed = [keys.veh_state(sc.site_id, "icv-1"), keys.veh_state(sc.site_id, "ghost")] if role != "veh" else []
    if role != "world":  # the world publishes the truth; the others take it
        subscribed.append(keys.world_truth(sc.site_id))
    rng = random.Random(5)
    offered = 0
    try:
        for i in range(600):
            key = rng.choice(subscribed)
            bus.publish(key, _stream(rng, key, keys.schema_for_key(key), clock.now_ns()))
            offered += 1
            if i % 10 == 9:
                clock.advance_to(clock.now_ns() + 50_000_000)
                runner.step()
        runner.step()
    finally:
        runner.stop()
        if role == "world":
            core.engine.close()
    counts = runner.counts()
    assert counts["received_total"] + counts["rejected_total"] == offered
    assert "handler_error" not in counts["rejected"], counts["rejected"]
    assert counts["received_total"] > 0 and counts["rejected_total"] > 0
    if role == "world":
        assert core.steps > 10  # it kept stepping SUMO
    if role == "rsu":
        assert core.frames > 10
    if role == "veh":  # its onboard sensor senses the truths it took
        assert core.world_truth is not None and core.last_tick_ns is not None


def test_a_lanes_signal_is_its_most_restrictive_link():
    from common.world import lane_signal_state

    assert lane_signal_state("GgrG", (0, 1)) == "green"
    assert lane_signal_state("GgrG", (1, 2)) == "red"  # a red link stops the lane (its stop line is one)
    assert lane_signal_state("yGu", (0, 1)) == "yellow" and lane_signal_state("yGu", (2,)) == "red"
    assert lane_signal_state("Go", (0, 1)) == "unknown" and lane_signal_state("G", (3,)) == "unknown"


def test_truth_carries_sumos_lights_per_lane_with_their_stop_lines_and_time_left():
    import numpy as np

    sc = load_scenario("sumo-crossing")
    core = make_core(sc, "world", T0, sc.seed)
    try:
        truths = run_world(core, 7.0)
    finally:
        core.engine.close()
    first = {s.id: s for s in truths[0].signals}
    assert sorted(first) == sorted(f"C:{a}_in_{i}" for a in "NESW" for i in (1, 2))  # vehicle lanes, no sidewalk
    line = first["C:N_in_2"].stop_line_array()  # across the left lane where it meets the junction
    assert np.allclose(sorted(line[:, 0]), [-3.5, 0.0], atol=0.05) and np.allclose(line[:, 1], 13.0, atol=0.05)
    # 84 s into the 90 s cycle: west green until 3 s, yellow to 6 s, then north green for 18 s
    assert first["C:W_in_1"].state == "green" and first["C:W_in_1"].remain_s == pytest.approx(2.9, abs=0.11)
    assert first["C:N_in_2"].state == "red" and first["C:N_in_2"].remain_s == pytest.approx(5.9, abs=0.11)
    at = {round((t.stamp_ns - T0) / 1e9, 1): {s.id: s for s in t.signals} for t in truths}
    assert at[6.1]["C:N_in_2"].state == "green" and at[6.1]["C:N_in_2"].remain_s == pytest.approx(17.9, abs=0.11)
    assert at[4.0]["C:W_in_2"].state == "yellow" and at[4.0]["C:E_in_1"].state == "red"


def test_cloud_predicts_a_car_driving_up_to_a_red_line_to_stop_there():
    import numpy as np

    from cloud_agent.risk import Hazard
    from cloud_agent.signals import held_at_red

    line = np.array([[0.0, -13.0], [7.0, -13.0]])
    up = Hazard(x_m=3.5, y_m=-30.0, yaw_rad=np.pi / 2, speed_mps=10.0, length_m=4.5, width_m=1.8, cls="car")
    past = Hazard(x_m=3.5, y_m=-10.0, yaw_rad=np.pi / 2, speed_mps=10.0, length_m=4.5, width_m=1.8, cls="car")
    walker = Hazard(x_m=3.5, y_m=-16.0, yaw_rad=np.pi / 2, speed_mps=1.4, length_m=0.5, width_m=0.5,
                    cls="pedestrian")
    swept, standing = held_at_red([up, past, walker], [line], horizon_s=3.0)
    # the front (y = -27.75) sweeps 3 s at 10 m/s: 30 m, of which 14.75 m to the line
    assert swept[0].speed_mps == pytest.approx(10.0 * 14.75 / 30.0) and standing[0].speed_mps == 0.0
    assert swept[1] is past and standing[1] is past and swept[2] is walker  # past the line; not held by it
    assert held_at_red([up], [], 3.0) == ([up], [up])


def test_sim_sumo_arterial_two_junctions_a_bus_stop_and_three_icvs():
    """sumo-arterial: SUMO runs both junctions; the site is J1's; J2's lights reach the cloud
    through the nearest unit; the bus stands at its stop; three ICVs cross J1 without a collision."""
    from vrc.sim import run_virtual

    sc = load_scenario("sumo-arterial")
    assert sc.world.additional is not None and sc.world.routes is not None
    assert {"sumo-arterial.add.xml", "sumo-arterial.rou.xml"} <= set(sc.data_files)  # copied by vrc launch
    res = run_virtual(sc, record=True)
    bus_still, lights = 0, set()
    for _now, key, payload in res.published:
        msg = decode(payload)
        if isinstance(msg, WorldTruth):
            lights |= {s.id.split(":")[0] for s in msg.signals}
            bus_still += sum(1 for a in msg.actors if a.cls == "bus" and a.speed_mps < 0.1 and 220 < a.x_m < 260)
        elif key == keys.rsu_signal("x3", "rsu-2"):
            assert any(s.id.startswith("J2:") for s in msg.signals)  # J2's lights: rsu-2 is nearer
    assert lights == {"J1", "J2"} and bus_still >= 50  # at its stop for 5 s and more
    for vid in ("icv-1", "icv-2", "icv-3"):
        v = res.vehicle(vid)
        assert v["collided"] is False, (vid, v["collisions"])
        assert min(v["min_gap_m"].values()) > 0.5
        assert abs(v["final_xy_m"][0]) > 20 or abs(v["final_xy_m"][1]) > 20  # through J1 and out of it
