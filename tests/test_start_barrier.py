"""The start barrier's t0 hand-out, without processes: the launcher's answer on
``vrc/<site>/run`` and an agent's wait for it, over the in-process bus (the live
launches are in test_launch_live.py)."""

from __future__ import annotations

import argparse
import threading

import pytest

from common import keys
from common.errors import DecodeError
from runtime.agentmain import await_t0, decode_t0, encode_t0
from runtime.bus import VirtualBus
from vrc.launch import Child, Launch, render_report

T0 = 1_800_000_000_000_000_000


def test_t0_round_trips_and_a_bad_answer_is_a_decode_error():
    assert decode_t0(encode_t0(T0)) == T0
    for bad in (b"", b"not json", b"[1]", b'{"t0": 1}', b'{"t0_ns": "1"}', b'{"t0_ns": -5}', b'{"t0_ns": true}',
                b'{"t0_ns": 1.5}', b"\xff\xfe"):
        with pytest.raises(DecodeError):
            decode_t0(bad)


def test_agent_waits_until_the_launcher_answers_t0():
    bus = VirtualBus()
    answer: dict = {"t0": None}
    asked = threading.Event()

    def serve(_key):
        asked.set()
        return None if answer["t0"] is None else encode_t0(answer["t0"])

    bus.serve(keys.run("x1"), serve)
    got: dict = {}
    counts: dict = {}
    agent = threading.Thread(target=lambda: got.setdefault("t0", await_t0(bus, "x1", threading.Event(), counts,
                                                                           poll_s=0.01)))
    agent.start()
    assert asked.wait(10)
    agent.join(0.2)
    assert agent.is_alive(), "the agent went on without t0"
    answer["t0"] = T0
    agent.join(10)
    assert got["t0"] == T0
    assert counts["queries"] >= 2 and counts["rejected"] == 0


def test_bad_answers_are_counted_and_never_stop_the_wait():
    bus = VirtualBus()
    answers = iter([b"garbage", b'{"t0_ns": 0}', encode_t0(T0)])
    bus.serve(keys.run("x1"), lambda _k: next(answers))
    counts: dict = {}
    assert await_t0(bus, "x1", threading.Event(), counts, poll_s=0.0) == T0
    assert counts == {"queries": 3, "rejected": 2}


def test_a_stop_ends_the_wait_without_t0():
    bus = VirtualBus()  # nobody answers (no launcher)
    stop = threading.Event()
    threading.Timer(0.05, stop.set).start()
    assert await_t0(bus, "x1", stop, poll_s=0.01) is None


def _launch_args(**kw) -> argparse.Namespace:
    base = dict(scenario="occluded-pedestrian", seed=None, duration=None, latency=None, drop=0.0, link=[], outage=[],
                fault=[], port=1, out=None, lead=2.0, secure=False, auth="mtls", cloud_cycle=None, no_record=True,
                log_io=False, quiet=True)
    return argparse.Namespace(**{**base, **kw})


def test_launcher_answers_only_once_t0_is_picked_and_marks_who_is_ready(tmp_path):
    la = Launch(_launch_args(out=str(tmp_path)))
    bus = VirtualBus()
    bus.serve(keys.run(la.sc.site_id), la._on_run_query)
    assert bus.query(keys.run(la.sc.site_id)) == []
    c = Child("rsu/rsu-1", "rsu", "rsu-1", [], tmp_path / "x.log", None, started_ns=[T0 - 3_000_000_000],
              ready_ns=[None])
    la.children.append(c)
    la._on_alive(keys.alive(la.sc.site_id, "rsu", "rsu-1"), True)
    assert c.ready_ns[0] is not None and c.startup_s()[0] is not None
    la.t0_ns = T0
    assert [decode_t0(p) for _, p in bus.query(keys.run(la.sc.site_id))] == [T0]


def test_a_bad_lead_is_a_config_error():
    from common.errors import ConfigError

    with pytest.raises(ConfigError, match="--lead"):
        Launch(_launch_args(lead=0.0))


def test_report_shows_cpu_and_start_up_per_agent():
    sm = {"role": "rsu", "sent_total": 10, "received_total": 20, "rejected_total": 0, "cpu_s": 1.234}
    s = {"run_folder": "r", "scenario": "s", "seed": 1, "duration_s": 5.0, "links": {}, "vehicles": {}, "faults": [],
         "mcap": {"path": None, "messages": 0, "topics": {}, "complete": False, "lost": {}}, "ok": True, "failures": [],
         "agents": {"rsu/rsu-1": {"summaries": [sm, {**sm, "cpu_s": 0.5}], "exit_codes": [-9, 0], "exit_code": 0,
                                  "events": ["restart at t=2.000s"], "startup_s": [1.5, 0.75]}},
         "startup": {"lead_s": 2.0, "all_ready_s": 1.51, "t0_handed_out_s": 1.51,
                     "agents": {"rsu/rsu-1": {"startup_s": 1.5}}}}
    text = render_report(s)
    row = next(line for line in text.splitlines() if line.startswith("rsu/rsu-1"))
    assert row.split()[1:7] == ["20", "40", "0", "1.7", "1.50,0.75", "-9,0"], row
    assert "every agent ready 1.51s after they were started (slowest rsu/rsu-1 1.50s); t0 handed out at 1.51s" in text


def test_launch_compiles_the_agents_modules_for_their_start(tmp_path, monkeypatch):
    """warm_bytecode leaves an up-to-date bytecode file beside every agent module, so an agent
    started where imports write no bytecode does not compile its modules itself."""
    import importlib.util
    from pathlib import Path

    import vrc.launch as launch

    root = tmp_path / "tree"
    (root / "vrc").mkdir(parents=True)
    (root / "vrc" / "launch.py").write_text("")
    for pkg in launch.AGENT_PACKAGES:
        (root / pkg).mkdir(exist_ok=True)
        (root / pkg / "mod.py").write_text("X = 1\n")
    monkeypatch.setattr(launch, "__file__", str(root / "vrc" / "launch.py"))
    launch.warm_bytecode()
    for pkg in launch.AGENT_PACKAGES:
        src = root / pkg / "mod.py"
        pyc = Path(importlib.util.cache_from_source(str(src)))
        assert pyc.exists(), pkg
        assert pyc.stat().st_mtime >= src.stat().st_mtime
