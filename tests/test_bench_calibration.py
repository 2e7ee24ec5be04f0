"""Every benchmark states the machine's speed (a pure-Python and a numpy workload) beside
its figures, so figures from two machines compare. No speed is asserted."""

from __future__ import annotations

import importlib
import inspect
import json

import pytest

from vrc.bench import BENCHES, calibration


def check_calibration(data: dict) -> None:
    """What every benchmark's JSON carries under ``"calibration"``."""
    cal = data["calibration"]
    for f in calibration.FIELDS:
        assert isinstance(cal[f], float) and cal[f] > 0, f
    assert cal["numpy"] and cal["cpus"] >= 1 and "3 million" in cal["python_workload"]


def test_measure_gives_both_workloads_and_a_line():
    cal = calibration.measure()
    check_calibration({"calibration": cal})
    text = calibration.line(cal)
    assert "python loop" in text and "numpy workload" in text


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
    out = tmp_path / "replay.json"
    res = procs.run("bench", "replay", "--duration", "1", "--out", str(out), timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    check_calibration(json.loads(out.read_text()))
    assert "machine speed:" in res.stdout
