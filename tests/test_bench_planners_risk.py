"""Smoke runs of ``vrc bench planners`` and ``vrc bench risk`` (a few frames, tiny
scenes): they finish, and the JSON holds every field the tables of docs/results.md are made of.
No figure is checked: speed belongs in the benchmarks themselves."""

from __future__ import annotations

import json

from tests.test_bench_calibration import check_calibration
from vrc.bench import planners as bench_planners
from vrc.bench import risk as bench_risk

PLANNERS = ("riskocc", "riskocc-paper", "riskocc-global", "astar", "dijkstra", "arastar", "lpastar",
            "astar-graph", "dijkstra-graph", "arastar-graph", "lpastar-graph")
PLANNER_FIELDS = ("path_length_m_mean", "risk_sum_mean", "risk_max_max", "clearance_m_min", "success_rate",
                  "search_ms_median", "search_ms_p90", "search_fps", "pipeline_ms_median", "pipeline_ms_p90",
                  "pipeline_fps")


def test_bench_planners_smoke(tmp_path, capsys):
    out = tmp_path / "planners.json"
    assert bench_planners.main(["--frames", "3", "--repeat", "1", "--no-pin", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["frames"] == 3 and d["anchors"] > 1000
    assert set(d["planners"]) == set(PLANNERS)
    for name in PLANNERS:
        for f in PLANNER_FIELDS:
            assert isinstance(d["planners"][name][f], float), (name, f)
        assert 0.0 <= d["planners"][name]["success_rate"] <= 1.0
    assert {"tick_ms_median", "hz", "goal_met"} <= set(d["cloud_cycle"])
    assert {"cloud_cycle_hz", "riskocc_faster_than_astar", "fast_risk_over_literal"} <= set(d["goals"])
    lit = d["risk_vs_literal"]  # the literal Algorithm 1 timed on the first of the three frames
    assert lit["frames"] == 1 and lit["literal_ms_median"] > 0 and lit["speedup_min"] == lit["speedup_median"] > 0
    assert d["paper"]["riskocc"]["path_length_m"] == 38.51
    check_calibration(d)
    assert "| A* (full graph) |" in d["markdown"] and "| A* (full graph) |" in capsys.readouterr().out


def test_bench_risk_smoke(tmp_path):
    out = tmp_path / "risk.json"
    # the built-in site at one time of its scenario (the default takes three: the literal reference twice each)
    assert bench_risk.main(["--anchors", "400", "--objects", "5", "--repeat", "1", "--no-pin", "--ref-budget-s", "5",
                            "--site-times", "6.3", "--out", str(out), "--png", str(tmp_path / "risk.png")]) == 0
    d = json.loads(out.read_text())
    (row,) = d["scaling"]
    assert row["anchors"] == 400 and row["objects"] == 5 and row["fast_ms"] > 0
    assert row["reference_ms"] > 0  # the source tree has the reference
    assert d["builtin_site"]["anchors"] > 1000 and d["builtin_site"]["speedup_min"] > 0
    (frame,) = d["builtin_site"]["frames"]
    assert frame["t_s"] == 6.3 and frame["objects"] >= 1 and frame["reference_with_static_ms"] > 0
    assert {"1e6_anchors_1e3_objects_ms", "speedup_on_builtin_site"} <= set(d["goals"])
    assert "| 400 |" in d["markdown"]
    check_calibration(d)


def test_bench_bad_arguments_are_one_line_errors(capsys):
    assert bench_risk.main(["--anchors", "ten"]) == 2
    assert "Error: --anchors" in capsys.readouterr().err
    assert bench_risk.main(["--site-times", "2,soon"]) == 2
    assert "Error: --site-times" in capsys.readouterr().err
    assert bench_planners.main(["--frames", "0"]) == 2
    assert "Error: --frames" in capsys.readouterr().err
