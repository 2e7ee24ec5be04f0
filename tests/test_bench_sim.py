"""vrc bench sim runs and writes what it claims (one run; no timing asserted)."""

from __future__ import annotations

import json

from tests.test_bench_calibration import check_calibration
from vrc.bench import main as bench_main


def test_bench_sim_prints_and_writes_its_figures(tmp_path, capsys):
    out = tmp_path / "sim.json"
    assert bench_main(["sim", "--runs", "1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["bench"] == "sim" and data["machine"]["loop_s"] > 0 and len(data["runs"]) == 1
    assert set(data["ticks"]) == {"vehicle tick", "roadside tick", "cloud tick", "referee per state"}
    veh = data["ticks"]["vehicle tick"]
    assert veh["n"] == 420 and 0 < veh["p50_ms"] <= veh["p90_ms"] <= veh["max_ms"] and veh["cpu_p50_ms"] > 0
    assert data["runs"][0]["collided"] is False and data["wall_s"] > 0
    assert set(data["goals"]) == {"vehicle_tick_cpu_p50_ms", "sim_wall_s"}
    check_calibration(data)
    for phrase in ("3 million additions", "vehicle tick", "wall", "budget vehicle_tick_cpu_p50_ms", str(out)):
        assert phrase in text


def test_bench_sim_rejects_bad_input(tmp_path, capsys):
    assert bench_main(["sim", "--runs", "0", "--out", str(tmp_path / "x.json")]) == 2
    assert capsys.readouterr().err.startswith("Error: ")
