"""Every benchmark states the machine's speed (a pure-Python and a numpy workload) beside
its figures, so figures from two machines compare. No speed is asserted."""

from __future__ import annotations

import importlib
import inspect
import json
import os

import pytest

from vrc.bench import BENCHES, calibration


def check_calibration(data: dict) -> None:
    """What every benchmark's JSON carries under ``"calibration"``."""
    cal = data["calibration"]
    for f in calibration.FIELDS:
        assert isinstance(cal[f], float) and cal[f] > 0, f
    assert cal["numpy"] and cal["cpus"] >= 1 and "3 million" in cal["python_workload"]


def test_measure_gives_both_workloads_and_a_line():
    """Both workloads really run (two fresh interpreters): here, or by the first benchmark of
    the suite's run, whose measurement this one then takes from the suite's shared file (most
    of a second of CPU not spent twice on the same figures; that a fresh measurement is not
    marked reused is the next test's)."""
    cal = calibration.measure()
    check_calibration({"calibration": cal})
    shared = os.environ.get(calibration.SHARED_FILE_ENV)
    assert cal["measured_utc"] and cal.get("reused_from", shared) == shared  # made here, or the run's shared one
    text = calibration.line(cal)
    assert "python loop" in text and "numpy workload" in text


def test_a_shared_measurement_is_reused_while_fresh_and_whole(tmp_path, monkeypatch):
    """With VRC_CALIBRATION_FILE the first measure() writes it and the next ones take it; a stale,
    damaged or partial file is measured anew. (The workloads are counted, not run: what is
    tested is who measures.)"""
    runs = []

    def loop():
        runs.append("loop")
        return 0.2 + len(runs), 0.2

    monkeypatch.setattr(calibration, "loop_cpu_seconds", loop)
    monkeypatch.setattr(calibration, "numpy_cpu_seconds", lambda: (0.5, 0.5, "2.0"))
    shared = tmp_path / "cal.json"
    monkeypatch.setenv(calibration.SHARED_FILE_ENV, str(shared))
    first = calibration.measure()
    assert len(runs) == 1 and "reused_from" not in first and shared.exists()
    again = calibration.measure()
    assert len(runs) == 1 and again["reused_from"] == str(shared)
    assert {k: v for k, v in again.items() if k != "reused_from"} == first
    check_calibration({"calibration": again})
    old = shared.stat().st_mtime - calibration.REUSE_S - 1
    os.utime(shared, (old, old))
    assert "reused_from" not in calibration.measure() and len(runs) == 2  # stale
    shared.write_text('{"python_loop_s": 0.2')  # cut short
    assert "reused_from" not in calibration.measure() and len(runs) == 3
    shared.write_text(json.dumps({"python_loop_s": 0.2}))  # not every figure
    assert "reused_from" not in calibration.measure() and len(runs) == 4
    assert calibration.measure()["reused_from"] == str(shared) and len(runs) == 4


def test_the_suite_shares_one_measurement():
    """The suite sets VRC_CALIBRATION_FILE for every worker and child (tests/conftest.py): its
    twenty-odd benchmark runs measure the machine once a run, not once each."""
    assert os.environ.get(calibration.SHARED_FILE_ENV)


def test_every_bench_measures_writes_and_prints_it():
    """Each module behind ``vrc bench`` calls the one helper, puts the dict in its JSON and
    prints the line (the runs below and the live smoke tests check the JSON itself)."""
    for name, modname in BENCHES.items():
        src = inspect.getsource(importlib.import_module(modname))
        assert "calibration.measure()" in src, name
        assert '"calibration"' in src, name
        assert "calibration.report(" in src or "calibration.line(" in src, name


@pytest.mark.live(shares_host=True)
def test_bench_replay_carries_the_calibration(procs, tmp_path):
    """A whole replay bench (a second replayed through a router); the sleeps timed for scale
    cut from 5 s to a fifth of one: what is checked here is what the JSON and the output carry."""
    out = tmp_path / "replay.json"
    res = procs.run("bench", "replay", "--duration", "1", "--baseline-s", "0.2", "--out", str(out), timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    data = json.loads(out.read_text())
    check_calibration(data)
    assert "machine speed:" in res.stdout
    assert data["baseline_s"] == 0.2 and data["sleep_baseline"]["n"] > 0
    bad = procs.run("bench", "replay", "--baseline-s", "0")
    assert bad.returncode == 2 and "--baseline-s" in bad.stderr
