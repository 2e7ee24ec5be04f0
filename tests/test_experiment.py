"""vrc/experiment.py and the vehicle's ``scheme``: the bisection, the scenario made for
each point, each scheme's behaviour in virtual time (each run takes about a second),
and the outputs."""

from __future__ import annotations

import csv
import math
import tomllib

import pytest

from common import keys
from common.errors import ConfigError
from common.geo import LocalFrame
from common.messages import Intention, PlannedPath, decode
from common.scenario import parse_scenario
from vehicle_agent.core import VehicleConfig, VehicleCore
from vrc import experiment as E
from vrc.sim import T0_NS, run_virtual

BASE = E.load_base()


# ----------------------------------------------------------------------------- bisection
@pytest.mark.parametrize("threshold", [2.0, 2.01, 5.4321, 13.0, 19.99])
def test_bisection_finds_the_threshold_to_tol(threshold):
    b = E.bisect_max_safe(lambda v: v <= threshold, 2.0, 20.0, 0.05)
    assert b.max_safe is not None and b.min_unsafe is not None
    assert b.max_safe <= threshold < b.min_unsafe
    assert b.min_unsafe - b.max_safe <= 0.05 + 1e-9
    assert b.evaluations[:2] == ((2.0, True), (20.0, False))  # the ends first
    assert len(b.evaluations) == 2 + math.ceil(math.log2(18.0 / 0.05))
    assert b.censored == ""


def test_bisection_reports_a_censored_range():
    top = E.bisect_max_safe(lambda v: True, 2.0, 20.0)
    assert (top.max_safe, top.min_unsafe, top.censored) == (20.0, None, "at or above range")
    bottom = E.bisect_max_safe(lambda v: False, 2.0, 20.0)
    assert (bottom.max_safe, bottom.min_unsafe, bottom.censored) == (None, 2.0, "below range")
    assert len(bottom.evaluations) == 1


@pytest.mark.parametrize("lo, hi, tol", [(5.0, 5.0, 0.05), (6.0, 5.0, 0.05), (2.0, 20.0, 0.0)])
def test_bisection_rejects_a_bad_range(lo, hi, tol):
    with pytest.raises(ConfigError):
        E.bisect_max_safe(lambda v: True, lo, hi, tol)


FAR = 10.0  # a min gap [m] well over FINE_GAP_M: the scan keeps its coarse step


@pytest.mark.parametrize("threshold", [2.2, 5.4321, 13.0, 19.99])
def test_scan_then_bisection_finds_the_threshold_to_tol(threshold):
    b = E.search_max_safe(lambda v: (v <= threshold, FAR), 2.0, 20.0, 0.05, scan=0.5)
    assert b.max_safe <= threshold < b.min_unsafe
    assert b.min_unsafe - b.max_safe <= 0.05 + 1e-9
    tried = [v for v, _ in b.evaluations]
    n_scan = math.floor((threshold - 2.0) / 0.5) + 2  # lo, the safe steps, the first unsafe one
    assert tried[:n_scan] == pytest.approx([2.0 + 0.5 * k for k in range(n_scan)])
    assert len(tried) == n_scan + math.ceil(math.log2(0.5 / 0.05))


def test_scan_stops_at_the_first_unsafe_band_where_bisection_lands_on_an_island():
    # safe up to 9, unsafe from 9 to 11, an isolated safe band 11 to 11.3, unsafe above
    def safe(v):
        return v <= 9.0 or 11.0 <= v <= 11.3

    scanned = E.search_max_safe(lambda v: (safe(v), FAR), 2.0, 20.0, 0.05, scan=0.5)
    assert 8.95 <= scanned.max_safe <= 9.0 < scanned.min_unsafe <= 9.05
    bisected = E.bisect_max_safe(safe, 2.0, 20.0, 0.05)  # 11, then 11.25 are safe: it ends on the island
    assert 11.0 <= bisected.max_safe <= 11.3


def test_scan_takes_fine_steps_where_the_vehicle_passes_close():
    # an unsafe pocket 9.62-9.78 m/s, narrower than the coarse step, in a band of small gaps from 8 m/s
    def probe(v):
        return not (9.62 <= v <= 9.78 or v > 12.0), (0.05 if v >= 8.0 else 2.0)

    b = E.search_max_safe(probe, 2.0, 20.0, 0.05, scan=0.5, fine=0.1, fine_gap_m=0.5)
    assert 9.55 <= b.max_safe < 9.62 <= b.min_unsafe <= 9.7
    steps = [round(y - x, 6) for (x, _), (y, _) in zip(b.evaluations, b.evaluations[1:])]
    assert steps[:12] == [0.5] * 12 and steps[12] == 0.1  # coarse up to 8.0, fine from there
    coarse = E.search_max_safe(lambda v: (probe(v)[0], FAR), 2.0, 20.0, 0.05, scan=0.5)
    assert coarse.max_safe > 11.9  # the same pocket, stepped over


def test_scan_reports_a_censored_range_and_rejects_a_bad_step():
    top = E.search_max_safe(lambda v: (True, FAR), 2.0, 20.0, scan=0.7)
    assert (top.max_safe, top.min_unsafe, top.censored) == (20.0, None, "at or above range")
    assert top.evaluations[-1] == (20.0, True)  # the last step is clipped to hi
    bottom = E.search_max_safe(lambda v: (False, 0.0), 2.0, 20.0)
    assert (bottom.max_safe, bottom.min_unsafe, len(bottom.evaluations)) == (None, 2.0, 1)
    for bad in ({"scan": 0.0}, {"fine": -0.1}):
        with pytest.raises(ConfigError):
            E.search_max_safe(lambda v: (True, FAR), 2.0, 20.0, **bad)


# ----------------------------------------------------------------------------- the point's scenario
@pytest.mark.parametrize("speed", [2.0, 8.0, 13.3, 20.0])
def test_point_scenario_times_the_pedestrian_to_the_icvs_arrival(speed):
    d = E.arrival_distance_m(BASE)
    assert d == pytest.approx(30.0)
    sc = parse_scenario(E.point_table(BASE, 2, speed))
    icv = sc.icvs[0]
    assert icv.speed_mps == icv.cruise_speed_mps == speed
    assert sc.vehicle["scheme"] == 2
    assert sc.duration_s == pytest.approx(d / speed + E.TAIL_S, abs=1e-3)
    ped = next(a for a in sc.actors if a.id == E.PEDESTRIAN_ID)
    lane_y = sc.icv_start(icv)[1]
    t_arrive = d / speed
    # in the middle of the ICV's lane when its front, driving on at its speed, reaches their path
    assert ped.state_at(t_arrive).y == pytest.approx(lane_y, abs=1e-6)
    assert ped.state_at(0.0).speed == 0.0  # standing at t0 (the scene holds still before it)
    assert ped.state_at(t_arrive - 0.5).y < lane_y - 1.0


def test_point_scenario_refuses_a_speed_the_pedestrian_cannot_be_timed_for():
    with pytest.raises(ConfigError, match="before t=0"):
        E.point_table(BASE, 1, 40.0)
    with pytest.raises(ConfigError):
        E.point_table(BASE, 4, 8.0)
    with pytest.raises(ConfigError):
        E.point_table(BASE, 1, 0.0)


def test_scenario_toml_round_trips_and_loads():
    table = E.point_table(BASE, 3, 9.5)
    text = E.scenario_toml(BASE, 3, 9.5)
    assert tomllib.loads(text) == table
    parse_scenario(tomllib.loads(text))  # a valid scenario for vrc launch


def test_scheme_is_validated_and_defaults_to_today():
    assert VehicleConfig().scheme == 3
    for bad in (0, 4, True, 2.5):
        with pytest.raises(ConfigError, match="scheme"):
            VehicleConfig(scheme=bad)


# ----------------------------------------------------------------------------- schemes in virtual time
def _run(scheme: int, speed: float, **kw):
    sc = parse_scenario(E.point_table(BASE, scheme, speed))
    res = run_virtual(sc, links=E.links_for(kw.pop("latency_ms", 0.0), 0.0), lead_s=E.LEAD_S, record=True, **kw)
    return sc, res


def _states(res) -> list:
    return [(decode(p), now) for now, k, p in res.published if k == keys.veh_state("x1", "icv-1")]


def test_scheme1_uses_no_cloud_data_and_keeps_its_speed_until_it_sees_the_pedestrian():
    _sc, res = _run(1, 12.0)
    core: VehicleCore = res.runners["veh/icv-1"].core
    assert core.subscriptions() == [keys.world_truth("x1")]  # no cloud data: only the world, for its own sensor
    assert core.risk_msg is None and core.path_msg is None and core.modes.transitions == []
    assert not any(k.endswith("/intent") for _, k, _ in res.published)  # asks for no path
    assert res.runners["cloud/cloud"].core.counters["plans"] == 0
    v = [(m.stamp_ns - T0_NS) / 1e9 for m, _ in _states(res) if m.speed_mps == pytest.approx(12.0)]
    assert max(v) > 1.0  # no 5 m/s cap: at its cruise speed well into the run
    assert {m.mode for m, _ in _states(res)} == {"onboard"}  # not "degraded", whose 5 m/s cap it does not have
    s = res.vehicle("icv-1")
    assert s["collided"] and set(s["collisions"]) == {E.PEDESTRIAN_ID}  # sees them too late
    assert s["max_decel_mps2"] <= 4.0 + 1e-9


def test_scheme1_is_safe_when_slow_enough():
    _, res = _run(1, 6.0)
    assert res.vehicle("icv-1")["collided"] is False


def test_scheme2_stops_for_the_riskmap_on_its_own_route_where_scheme1_collides():
    speed = 10.0
    _, r1 = _run(1, speed)
    sc, r2 = _run(2, speed)
    assert r1.vehicle("icv-1")["collided"] is True
    s2 = r2.vehicle("icv-1")
    assert s2["collided"] is False
    core: VehicleCore = r2.runners["veh/icv-1"].core
    assert core.subscriptions() == [keys.cloud_risk("x1"), keys.world_truth("x1")]  # the RiskMap, and what it senses
    assert core.path_msg is None and core.risk_msg is not None
    assert core.modes.mode == "cooperative"
    assert not any(isinstance(decode(p), (PlannedPath, Intention)) for _, _, p in r2.published)
    assert r2.runners["cloud/cloud"].core.counters["plans"] == 0
    # its own lane: the lane centre all along
    frame = LocalFrame(sc.site_params.origin_lat_deg, sc.site_params.origin_lon_deg)
    ys = [frame.to_local(m.lat_deg, m.lon_deg)[1] for m, _ in _states(r2)]
    assert ys and all(abs(y - sc.icv_start(sc.icvs[0])[1]) < 0.05 for y in ys)


def test_scheme3_follows_the_cloud_path_and_is_safe_where_scheme2_is_not():
    speed = 10.75
    _, r2 = _run(2, speed)
    _, r3 = _run(3, speed)
    assert r2.vehicle("icv-1")["collided"] is True
    s3 = r3.vehicle("icv-1")
    assert s3["collided"] is False
    core: VehicleCore = r3.runners["veh/icv-1"].core
    assert core.path_msg is not None and core.modes.mode == "cooperative"
    assert r3.runners["cloud/cloud"].core.counters["plans"] > 0


def test_scheme2_keeps_the_fallback_when_the_cloud_dies():
    sc = parse_scenario(E.point_table(BASE, 2, 6.0))
    res = run_virtual(sc, links=E.links_for(100.0, 0.0), lead_s=E.LEAD_S, kill_cloud_at_s=1.0)
    core: VehicleCore = res.runners["veh/icv-1"].core
    modes = [(round((ns - T0_NS) / 1e9, 2), m) for ns, m, _ in core.modes.transitions]
    assert [m for _, m in modes] == ["cooperative", "degraded", "minimal_risk"], modes
    cfg = VehicleConfig()
    last_risk_s = (core.risk_msg.stamp_ns - T0_NS) / 1e9  # its newest (and only) cloud data
    assert last_risk_s <= 1.0
    assert last_risk_s + cfg.degrade_after_s < modes[1][0] <= last_risk_s + cfg.degrade_after_s + 1 / cfg.rate_hz + 1e-6
    s = res.vehicle("icv-1")
    assert s["final_speed_mps"] == 0.0 and s["collided"] is False


def test_run_point_measures_safety_and_mean_acceleration():
    o = E.run_point(BASE, 3, E.ACCEL_AT_MPS)
    assert o.safe and o.passed and o.collisions == {}
    assert -4.0 <= o.mean_accel_mps2 < 0.0  # it slowed for the pedestrian, within the braking limit
    assert o.min_gap_pedestrian_m > 0.0


# ----------------------------------------------------------------------------- outputs
def _rows() -> list[E.Row]:
    rows = [E.Row(1, 0.0, 0.0, 8.7, 8.75, "", 12, -1.1, True, 0.3, 1.0)]
    for lat in (0.0, 100.0):
        for s, v in ((2, 11.0 - lat / 100), (3, 12.5 - lat / 100)):
            rows.append(E.Row(s, lat, 0.0, v, v + 0.05, "", 12, -1.2, True, 0.5, 1.0))
    rows.append(E.Row(3, 0.0, 0.1, 20.0, None, "at or above range", 2, -1.0, True, 0.5, 1.0))
    return rows


def test_table_and_csv_hold_ours_beside_the_papers(tmp_path):
    rows = _rows()
    meta = {"scenario": "s", "seed": 7, "lo": 2.0, "hi": 20.0, "tol": 0.05, "jobs": 2, "runs": 50, "wall_s": 12.0}
    table = E.render_table(rows, meta)
    for text in ("5.42 m/s", "8.875 m/s", "9 m/s", "-0.634", "-0.536", "-0.507", "12.50 m/s", "+56.",
                 "| 3 | 0 % | 12.50 | 11.50 |", ">= 20"):
        assert text in table, text
    E.write_csv(rows, tmp_path / "out.csv")
    with open(tmp_path / "out.csv") as fh:
        got = list(csv.DictReader(fh))
    assert len(got) == len(rows)
    assert got[0]["scheme"] == "1" and got[0]["max_safe_mps"] == "8.7"
    assert next(r for r in got if r["censored"])["min_unsafe_mps"] == ""
    def key(r):
        return (r.scheme, r.loss, r.latency_ms)
    assert sorted(E.read_csv(tmp_path / "out.csv"), key=key) == sorted(rows, key=key)


def test_plot_writes_a_png(tmp_path):
    pytest.importorskip("matplotlib")
    E.plot(_rows(), tmp_path / "p.png", {"scenario": "s"})
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_rejects_bad_arguments(capsys):
    assert E.main(["max-safe-speed", "--jobs", "0"]) == 2
    assert "Error:" in capsys.readouterr().err
    assert E.main(["max-safe-speed", "--lo", "9", "--hi", "8"]) == 2
    assert E.main(["max-safe-speed", "--hi", "40"]) == 2  # the pedestrian cannot be timed for 40 m/s
    assert E.main(["max-safe-speed", "--scenario", "no-such-scenario"]) == 2
    with pytest.raises(SystemExit) as exc:
        E.main(["no-such-experiment"])
    assert exc.value.code == 2


def test_scan_prints_and_writes_one_row_per_speed(tmp_path, capsys):
    out = tmp_path / "scan.csv"
    assert E.main(["scan", "--scheme", "1", "--from", "8.0", "--to", "12.0", "--step", "4.0", "--csv", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and "8.00  yes" in lines[1] and "12.00  NO" in lines[2]
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    direct = E.run_point(BASE, 1, 12.0, seed=7)
    assert [r["safe"] for r in rows] == ["True", "False"]
    assert float(rows[1]["collision_s"]) == direct.collisions[E.PEDESTRIAN_ID]


def test_scenario_writes_the_points_toml(tmp_path):
    out = tmp_path / "p.toml"
    assert E.main(["scenario", "--scheme", "2", "--speed", "9.5", "--out", str(out)]) == 0
    assert tomllib.loads(out.read_text()) == E.point_table(BASE, 2, 9.5)


@pytest.mark.parametrize("argv", [
    ["scan", "--scheme", "2", "--from", "9", "--to", "8"],
    ["scan", "--scheme", "2", "--from", "8", "--to", "9", "--step", "0"],
    ["scan", "--scheme", "2", "--from", "8", "--to", "9", "--loss", "1.5"],
    ["scan", "--scheme", "4", "--from", "8", "--to", "9"],
    ["scenario", "--scheme", "2", "--speed", "-1", "--out", "x.toml"],
])
def test_scan_and_scenario_reject_bad_arguments(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    try:
        rc = E.main(argv)
    except SystemExit as exc:  # argparse's own errors (a bad choice) exit from the parser
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("Error:")
    assert not (tmp_path / "x.toml").exists()
