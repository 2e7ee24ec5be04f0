"""``vrc bench bus``: raw and ours take turns in blocks, and ``--steps`` times ours' steps
at the echo (a smoke run; no timing asserted)."""

from __future__ import annotations

import json

import pytest

from vrc.bench import bus


def test_the_cases_take_turns_in_blocks_and_the_warmup_is_left_out():
    order: list[str] = []

    def case(name: str) -> tuple:
        return (lambda: order.append(name), lambda: True)

    raw, ours = bus._loops([case("raw"), case("ours")], n=70, warmup=40)
    assert len(raw) == len(ours) == 70 and (raw >= 0).all() and (ours >= 0).all()
    assert order == ["raw"] * 50 + ["ours"] * 50 + ["raw"] * 50 + ["ours"] * 50 + ["raw"] * 10 + ["ours"] * 10


def test_a_lost_echo_stops_the_run():
    with pytest.raises(RuntimeError, match="did not come back"):
        bus._loops([(lambda: None, lambda: False)], n=10, warmup=0)


@pytest.mark.live
def test_bench_bus_steps_smoke(procs, tmp_path):
    out = tmp_path / "bus.json"
    res = procs.run("bench", "bus", "-n", "20", "--warmup", "5", "--shm", "off", "--steps", "--out", str(out),
                    timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    data = json.loads(out.read_text())
    assert data["interleaved"].startswith("raw and ours in turns of")
    for r in data["rows"]:
        steps = r["echo_steps_p50_us"]
        assert set(steps) == {f"{name}_us" for name in bus.STEPS} | {"raw_put_us"}
        assert all(v > 0 for v in steps.values())
    assert "at the echo, p50 [us]: handover" in res.stderr
