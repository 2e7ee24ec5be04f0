"""The time per stage of each core's tick: every core has a StageTimes, a live runner times
it, and the p50/p99 of each stage over the last second go into the agent's Health, the run
summary (the launch report) and ``vrc info``. No speed is asserted: only that the stages
are there and add up as measured."""

from __future__ import annotations

import itertools
import json
import threading
from pathlib import Path

import msgpack
import pytest

from common import keys
from common.clock import VirtualClock, WallClock
from common.link import LinkTable
from common.messages import Health, decode
from common.scenario import load_scenario
from common.stats import StageTimes
from runtime.bus import VirtualBus
from runtime.core import Core
from runtime.recording import McapLog, read_messages
from runtime.runner import AgentRunner, Simulator
from vrc import roster
from vrc.launch import render_report
from vrc.sim import T0_NS
from vrc.tools import info as info_mod

DATA = Path(__file__).parent / "data"
CORE_STAGES = {"cloud": {"to_site_frame", "associate", "remove_egos", "risk", "plan_all"},
               "rsu": {"sense", "detections"}, "veh": {"mode", "drive", "messages"}}


def fake_timer(step_s: float = 0.001):
    """A timer that advances ``step_s`` at every read: each stage takes exactly that."""
    counter = itertools.count()
    return lambda: next(counter) * step_s


def test_stage_times_keep_the_last_second_and_summarise_it():
    st = StageTimes()
    st.start(0)
    st.lap("a")  # off without a timer: nothing kept
    assert st.last_second_ms() == {} and st.summary_ms() == {}
    st.timer = fake_timer()
    for k in range(20):  # 20 ticks 0.1 s apart: only the last 10 are within the second that ends at the last
        st.start(k * 100_000_000)
        st.lap("a")
        st.lap("b")
    assert len(st.last_second_ms()["a"]) == 10
    assert st.summary_ms() == {"a:p50": 1.0, "a:p99": 1.0, "b:p50": 1.0, "b:p99": 1.0}
    assert st.summary_ms(now_ns=1_900_000_000 + 600_000_000) == {  # 0.6 s after the last: 4 ticks left
        "a:p50": 1.0, "a:p99": 1.0, "b:p50": 1.0, "b:p99": 1.0}
    assert len(st.last_second_ms(now_ns=2_500_000_000)["a"]) == 4
    assert st.summary_ms(now_ns=10**10) == {}  # nothing in the window: no stage


def test_every_core_has_its_own_stages():
    class Plain(Core):
        role, agent_id, site, tick_period_ns = "rsu", "a", "x", 10**8

    one, two = Plain(), Plain()
    assert isinstance(one.stages, StageTimes) and one.stages is one.stages and one.stages is not two.stages
    assert one.stages.timer is None  # off until a runner hands it a timer


def _sim(duration_s: float, timed: bool) -> dict[str, AgentRunner]:
    sc = load_scenario("occluded-pedestrian")
    clock, bus = VirtualClock(T0_NS - 10**9), VirtualBus()
    runners = {}
    for role in roster.agents():
        for agent_id in role.ids(sc):
            core = role.build(sc, agent_id, T0_NS, sc.seed, vehicle={})
            if timed:
                core.stages.timer = fake_timer()
            runners[roster.unit(role.name, agent_id)] = AgentRunner(
                core, bus, clock, LinkTable(role.name, None, sc.seed, T0_NS), queryables=keys.queryables(core),
                transit_ns=1_000_000)
    Simulator(clock, list(runners.values())).run_until(T0_NS + int(duration_s * 1e9))
    return runners


def test_the_cores_mark_their_stages_and_health_carries_p50_p99():
    runners = _sim(3.0, timed=True)
    now = T0_NS + 3 * 10**9
    seen = set()
    for r in runners.values():
        want = CORE_STAGES.get(r.core.role)
        if want is None:
            continue
        seen.add(r.core.role)
        h = decode(r.health(now).encode(), expect=Health)  # through the wire
        assert set(h.stage_ms) == {f"{s}:{q}" for s in want for q in ("p50", "p99")}, r.core.role
        assert all(v == 1.0 for v in h.stage_ms.values())  # one timer step per stage
        assert set(r.counts()["stage_ms"]) == set(h.stage_ms)
    assert seen == set(CORE_STAGES)


def test_virtual_time_times_nothing():
    """Without a timer (virtual time, a test) the cores' stages stay off: Health has none."""
    for r in _sim(1.0, timed=False).values():
        assert r.health(T0_NS + 10**9).stage_ms == {} and r.counts()["stage_ms"] == {}


def test_a_live_runner_times_the_stages():
    class Worker(Core):
        role, agent_id, site, tick_period_ns = "rsu", "w", "x", 20_000_000

        def tick(self, now_ns):
            self.stages.start(now_ns)
            sum(range(2000))
            self.stages.lap("work")
            return []

    core = Worker()
    clock = WallClock()
    runner = AgentRunner(core, VirtualBus(), clock, declare_alive=False)
    runner.run_live(threading.Event(), until_ns=clock.now_ns() + 300_000_000)
    stage_ms = runner.health(clock.now_ns()).stage_ms
    assert set(stage_ms) == {"work:p50", "work:p99"} and 0 < stage_ms["work:p50"] <= stage_ms["work:p99"]


def test_health_without_stage_ms_still_decodes():
    """An older agent's Health (no ``stage_ms`` key) and the golden recording's decode; an
    older decoder ignores the key it does not know."""
    old = msgpack.packb({"schema": "Health", "v": 1, "role": "cloud", "counters": {"a": 1}, "values": {},
                         "source": "cloud", "seq": 0, "stamp_ns": 1, "sent_ns": 1})
    assert decode(old, expect=Health).stage_ms == {}
    healths = [m for m in read_messages(DATA / "golden-traffic.mcap") if "/health/" in m.topic]
    assert healths and all(isinstance(decode(m.payload, expect=Health).stage_ms, dict) for m in healths)
    with pytest.raises(Exception) as exc:
        decode(msgpack.packb({**msgpack.unpackb(old), "stage_ms": {"a:p50": "slow"}}), expect=Health)
    assert getattr(exc.value, "reason", None) == "wrong_type"


def test_info_shows_each_agents_stages(tmp_path):
    path = tmp_path / "h.mcap"
    topic = keys.health("x1", "cloud", "cloud")
    with McapLog(path) as log:
        for s, (p50, p99) in enumerate([(1.0, 2.0), (3.0, 9.0), (2.0, 4.0)]):
            h = Health(role="cloud", stage_ms={"risk:p50": p50, "risk:p99": p99, "plan_all:p50": 0.5,
                                               "plan_all:p99": 0.75}, source="cloud", seq=s, stamp_ns=T0_NS + s)
            log.write(topic, h.encode(), log_time_ns=T0_NS + s * 10**9)
    inf = info_mod.file_info(path)
    assert inf["stages_ms"] == {"cloud/cloud": {"risk": {"p50_ms": 2.0, "p99_ms": 9.0, "seconds": 3},
                                                "plan_all": {"p50_ms": 0.5, "p99_ms": 0.75, "seconds": 3}}}
    table = info_mod.render_table(inf)
    assert "cloud/cloud stages, ms p50 / p99: risk 2.00 / 9.00, plan_all 0.50 / 0.75" in table
    json.dumps(inf)


def test_launch_report_has_a_line_per_timed_agent():
    sm = {"role": "cloud", "sent_total": 1, "received_total": 2, "rejected_total": 0, "cpu_s": 1.0,
          "stage_ms": {"risk:p50": 1.5, "risk:p99": 3.25, "plan_all:p50": 0.5, "plan_all:p99": 0.75}}
    s = {"run_folder": "r", "scenario": "s", "seed": 1, "duration_s": 5.0, "links": {}, "vehicles": {}, "faults": [],
         "mcap": {"path": None, "messages": 0, "topics": {}, "complete": False, "lost": {}}, "ok": True, "failures": [],
         "agents": {"cloud/cloud": {"summaries": [sm], "exit_codes": [0], "exit_code": 0, "events": [],
                                    "startup_s": [1.0]},
                    "rsu/rsu-1": {"summaries": [{**sm, "stage_ms": {}}], "exit_codes": [0], "exit_code": 0,
                                  "events": [], "startup_s": [1.0]}}}
    lines = render_report(s).splitlines()
    at = lines.index("stages of the tick over each agent's last second, ms p50 / p99:")
    assert lines[at + 1] == "  cloud/cloud: risk 1.50 / 3.25, plan_all 0.50 / 0.75"
    assert not any(line.startswith("  rsu/rsu-1:") for line in lines)
