"""``vrc bench bus``: raw, ours, raw over a FIFO channel and the codec alone take turns in blocks, ours is an
agent's runner at each end, and ``--steps`` times ours' steps at the echo (a smoke run; no
timing asserted)."""

from __future__ import annotations

import json

import pytest

from common.messages import decode
from runtime.bus import VirtualBus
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
    assert data["interleaved"].startswith("raw, ours, raw over a FIFO channel and the codec alone in turns of")
    for r in data["rows"]:
        assert 0 < r["raw_fifo_p50_ms"] <= r["raw_fifo_p90_ms"] and r["ratio_fifo_p50"] > 0
        steps = r["echo_steps_p50_us"]
        assert set(steps) == {f"{name}_us" for name in bus.STEPS} | {"raw_put_us"}
        assert all(v > 0 for v in steps.values())
    assert "at the echo, p50 [us]: handover" in res.stderr


def test_ours_is_an_agents_runner_that_echoes_each_message_with_its_own_header():
    """What the bench's echo runs, on an in-process bus: the runner takes the ping through its
    kept link and codec to the echo core, whose tick sends it back on the pong key, the header
    the runner's; the sender's runner hands the echo to its core."""
    vbus = VirtualBus()
    echo = bus.runner_for(bus.EchoCore(), vbus, "lock")
    echo.start()
    for kind, (ping, pong) in bus.KEYS.items():
        sender = bus.runner_for(bus.PongCore(kind, pong), vbus, "lock")
        sender.start()
        msg = decode(bus.sample_messages()[kind])
        for seq in range(2):
            sender.publish(ping, msg, 1)
            echo.step()
            sender.step()
            assert sender.core.got == seq + 1
        assert echo.sent[pong] == 2 and echo.received[ping] == 2 and sender.received[pong] == 2
        link = echo.links.stats()[f"{'cloud' if 'risk' in ping else 'rsu'}->cloud"]
        assert link["offered"] == link["delivered"] == 2
        sender.stop()
    back: list = []
    vbus.subscribe(bus.KEYS["riskmap_4kB"][1], lambda k, p: back.append(decode(p)))
    sender = bus.runner_for(bus.PongCore("riskmap_4kB", "unused"), vbus, "lock")
    sender.publish(bus.KEYS["riskmap_4kB"][0], decode(bus.sample_messages()["riskmap_4kB"]), 1)
    echo.step()
    assert back[0].source == "bench-echo" and back[0].seq == 2 and back[0].risk == decode(
        bus.sample_messages()["riskmap_4kB"]).risk
