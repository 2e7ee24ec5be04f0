"""The benchmarks run and write what they claim (a tiny smoke run; no timing asserted)."""

from __future__ import annotations

import json
import warnings

import pytest

from tests.test_bench_calibration import check_calibration
from tests.test_corridor_live import StarvedHost

pytestmark = pytest.mark.live


def test_bench_bus_smoke(procs, tmp_path):
    out = tmp_path / "bus.json"
    res = procs.run("bench", "bus", "-n", "20", "--warmup", "5", "--shm", "off", "--out", str(out), timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    data = json.loads(out.read_text())
    assert {r["payload"] for r in data["rows"]} == {"riskmap_4kB", "objectlist_20"}
    for r in data["rows"]:
        assert r["n"] == 20 and r["shared_memory"] is False
        assert 0 < r["raw_p50_ms"] <= r["raw_p90_ms"] and 0 < r["ours_p50_ms"] <= r["ours_p90_ms"]
        assert r["ratio_p50"] == pytest.approx(r["ours_p50_ms"] / r["raw_p50_ms"], rel=0.01)
        assert 0 < r["codec_p50_ms"] <= r["codec_p90_ms"]  # the codec alone, in raw's callbacks
        assert r["ratio_codec_p50"] == pytest.approx(r["codec_p50_ms"] / r["raw_p50_ms"], rel=0.01)
    assert "| riskmap_4kB |" in res.stdout
    check_calibration(data)


def test_bench_rejects_unknown(procs):
    res = procs.run("bench", "nonsense")
    assert res.returncode == 2 and "unknown benchmark" in res.stderr


def test_event_driven_cloud_removes_the_wait(procs, tmp_path):
    """The same short live run twice: the cloud on its clock, then event-driven. The
    measured split must add up, and the event-driven wait must be the smaller one. Two
    scenario seconds a run: with the launch's 3 s lead the agents run about 5 s on their
    clocks, some 80-100 paths timed (4 s gave 115-140 and the same verdicts, quiet and at a
    third of a core, for about 1.3 s more CPU and 4 s more wall)."""
    out = tmp_path / "e2e.json"
    res = procs.run("bench", "e2e", "--duration", "2", "--out", str(out), timeout=240)
    assert res.returncode == 0, res.stdout + res.stderr
    data = json.loads(out.read_text())
    check_calibration(data)
    rows = {r["cycle"]: r for r in data["rows"]}
    assert set(rows) == {"periodic", "event"}
    for r in rows.values():
        assert r["n"] > 20 and r["e2e_p50_ms"] > 0
        # about 10 Hz; a starved host's cloud skips a late periodic tick, and an event-driven one whose
        # frames come late falls back to its clock 1.5 periods on (6.7 Hz): 7.1 Hz at a third of a core
        assert 6.0 <= r["cloud_rate_hz"] <= 11.0
    shares = [r[f"{who}_ticks_late_share"] for r in rows.values() for who in ("units", "vehicles")]
    assert all(v is not None and 0.0 <= v <= 1.0 for v in shares), shares
    late = max(shares)
    if late < 0.1:
        assert rows["event"]["wait_p50_ms"] < rows["periodic"]["wait_p50_ms"]
    else:  # a starved host: the units' frames came late, or the host stalled every process now and then
        # (the vehicles' ticks show it), and the waits are the host's, not the cycles'
        warnings.warn(f"the roadside units or the vehicles ran up to {late:.0%} of their ticks a quarter period "
                      f"late or more: the event-driven wait ({rows['event']['wait_p50_ms']} ms at p50, periodic "
                      f"{rows['periodic']['wait_p50_ms']}) is not compared", StarvedHost, stacklevel=1)


def test_bench_startup_smoke(procs, tmp_path):
    out = tmp_path / "startup.json"
    res = procs.run("bench", "startup", "--agents", "roadside,cloud", "--repeat", "1", "--out", str(out), timeout=240)
    assert res.returncode == 0, res.stdout + res.stderr
    data = json.loads(out.read_text())
    assert data["loop_3m_additions_s"]["mean"] > 0
    check_calibration(data)
    assert set(data["agents"]) == {"roadside", "cloud"}
    for a in data["agents"].values():
        parts = sum(a[p]["median_s"] for p in ("python", "imports", "scenario", "core"))
        assert a["start"]["median_s"] == pytest.approx(parts, abs=2e-3)
        assert a["ready"]["median_s"] > 0 and len(a["ready"]["samples_s"]) == 1
    assert "| cloud |" in res.stdout
    bad = procs.run("bench", "startup", "--agents", "nobody")
    assert bad.returncode == 2 and bad.stderr.startswith("Error:")
