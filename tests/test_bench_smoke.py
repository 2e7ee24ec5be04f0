"""The benchmarks run and write what they claim (a tiny smoke run; no timing asserted)."""

from __future__ import annotations

import json

import pytest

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
    assert "| riskmap_4kB |" in res.stdout


def test_bench_rejects_unknown(procs):
    res = procs.run("bench", "nonsense")
    assert res.returncode == 2 and "unknown benchmark" in res.stderr
