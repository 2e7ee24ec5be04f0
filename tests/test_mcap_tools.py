"""The MCAP toolchain without processes: bounded-loss flushing, rotation, seq gaps,
``vrc info``, ``vrc recover`` on files cut at random offsets, the replay scheduler
and ``vrc replay --verify cloud`` on the golden run.

The golden files in tests/data/ are one short live run (``vrc launch --duration 3
--lead 6 --log-io``): ``golden-traffic.mcap`` is its recording, ``golden-cloud-io.mcap``
the cloud agent's I/O log. When the cloud's output changes on purpose, regenerate
them with that command (``traffic.mcap`` and ``io/cloud-cloud.mcap`` of the run folder).
"""

from __future__ import annotations

import io
import json
import random
import shutil
from contextlib import redirect_stdout
from pathlib import Path

import pytest
from mcap.reader import make_reader

from cloud_agent.core import CloudConfig, CloudCore
from common.errors import ConfigError, RecordingError
from common.messages import VehicleState, decode
from runtime.bus import VirtualBus
from runtime.recording import (
    McapLog,
    RotatingMcapLog,
    SeqTracker,
    file_summary,
    read_attachments,
    read_messages,
    read_metadata,
    topic_counts,
)
from vrc.tools import export as export_mod
from vrc.tools import info as info_mod
from vrc.tools import recover as recover_mod
from vrc.tools import render as render_mod
from vrc.tools import replay as replay_mod
from vrc.tools import verify as verify_mod
from vrc.tools.record import Recorder, versions

DATA = Path(__file__).parent / "data"
TRAFFIC = DATA / "golden-traffic.mcap"
CLOUD_IO = DATA / "golden-cloud-io.mcap"
T0 = 1_700_000_000_000_000_000


def state(seq: int, source: str = "icv-1", mode: str = "cooperative", stamp_ns: int = T0) -> bytes:
    return VehicleState(lat_deg=31.0, lon_deg=121.0, heading_deg=0.0, speed_mps=1.0, mode=mode, source=source,
                        seq=seq, stamp_ns=stamp_ns).encode()


def run_main(main, argv: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    with redirect_stdout(out):
        code = main(argv)
    return code, out.getvalue()


# --------------------------------------------------------------------------- writer
def test_flush_period_bounds_what_a_kill_loses(tmp_path):
    """With a fake clock: nothing reaches the file before the period, everything at it;
    a copy of the open file (what a SIGKILL leaves) recovers to exactly the flushed messages."""
    now = [0]
    path = tmp_path / "open.mcap"
    log = McapLog(path, flush_period_s=1.0, clock_ns=lambda: now[0])
    for i in range(10):
        now[0] = i * 90_000_000  # 0 .. 0.81 s
        log.write("vrc/x1/veh/icv-1/state", state(i), log_time_ns=T0 + now[0])
    assert log.flushes == 0 and log.flushed_messages == 0
    now[0] = 1_000_000_000
    log.write("vrc/x1/veh/icv-1/state", state(10), log_time_ns=T0 + now[0])  # at the period: flushed
    assert log.flushes == 1 and log.flushed_messages == 11
    log.write("vrc/x1/veh/icv-1/state", state(11), log_time_ns=T0 + now[0] + 1)  # in the next chunk, not flushed
    killed = tmp_path / "killed.mcap"
    shutil.copy(path, killed)
    rec = recover_mod.recover(killed, tmp_path / "rescued.mcap")
    seqs = [decode(m.payload).seq for m in read_messages(tmp_path / "rescued.mcap")]
    assert seqs == list(range(11)) and not rec.complete
    now[0] = 1_500_000_000
    log.maybe_flush()  # idle, within the period: nothing
    assert log.flushes == 1
    now[0] = 2_000_000_000
    log.maybe_flush()
    assert log.flushes == 2 and log.flushed_messages == 12
    log.close()
    assert topic_counts(path) == {"vrc/x1/veh/icv-1/state": 12}


def test_rotation_by_size_gives_complete_files_with_the_metadata(tmp_path):
    base = tmp_path / "rec.mcap"
    log = RotatingMcapLog(base, metadata={"run": {"seed": "7"}}, max_bytes=5_000, flush_period_s=None,
                          chunk_size=4096)
    log.add_attachment("scenario.toml", b"name = 'x'\n", "application/toml", log_time_ns=T0)
    for i in range(600):
        log.write("vrc/x1/veh/icv-1/state", state(i), log_time_ns=T0 + i * 50_000_000)
    log.close()
    assert len(log.paths) >= 3 and [Path(p).name for p in log.paths[:2]] == ["rec_0.mcap", "rec_1.mcap"]
    total, seqs = 0, []
    for i, p in enumerate(log.paths):
        fs = file_summary(p)
        assert fs["indexed"] and fs["compression"] == ["zstd"]
        meta = read_metadata(p)
        assert meta["run"] == {"seed": "7"} and meta["split"]["index"] == str(i)
        assert read_attachments(p) == {"scenario.toml": b"name = 'x'\n"}
        total += topic_counts(p)["vrc/x1/veh/icv-1/state"]
        seqs += [decode(m.payload).seq for m in read_messages(p)]
    assert total == 600 and seqs == list(range(600)) and log.counts == {"vrc/x1/veh/icv-1/state": 600}


def test_rotation_by_duration_uses_log_time(tmp_path):
    log = RotatingMcapLog(tmp_path / "d.mcap", max_duration_s=3.0)
    for i in range(100):  # 10 s of log time at 10 Hz
        log.write("vrc/x1/veh/icv-1/state", state(i), log_time_ns=T0 + i * 100_000_000)
    log.close()
    per_file = [topic_counts(p)["vrc/x1/veh/icv-1/state"] for p in log.paths]
    assert per_file == [30, 30, 30, 10]


def test_rotation_rejects_bad_limits(tmp_path):
    with pytest.raises(ConfigError, match="max_bytes"):
        RotatingMcapLog(tmp_path / "x.mcap", max_bytes=0)
    with pytest.raises(ConfigError, match="flush period"):
        McapLog(tmp_path / "y.mcap", flush_period_s=-1)


def test_seq_tracker_gaps_restarts_and_reordering():
    t = SeqTracker()
    for s in (0, 1, 2, 5, 6, 4, 9):  # 3 and 4 missing (4 comes late), 7 and 8 missing
        t.observe("a", "p1", s)
    for s in (3, 4, 0, 1):  # joined late (0-2 never seen), then restarted
        t.observe("a", "p2", s)
    st = t.stats["a"]
    assert st["publishers"] == 2 and st["messages"] == 11
    assert st["gap_ranges"] == [["p1", 3, 4], ["p1", 7, 8], ["p2", 0, 2]]
    assert st["missing"] == 7 and st["gaps"] == 3 and st["out_of_order"] == 1 and st["restarts"] == 1
    assert json.loads(t.as_metadata()["a"])["missing"] == 7


def test_recorder_reports_seq_gaps_in_summary_and_file(tmp_path):
    """A publisher's lost messages are named per topic in the recorder's stats and in the file."""
    bus = VirtualBus()
    log = RotatingMcapLog(tmp_path / "r.mcap", metadata={"versions": versions()})
    rec = Recorder(bus, log, ["vrc/x1/**"])
    rec.start()
    for s in (0, 1, 2, 6, 7):
        bus.publish("vrc/x1/veh/icv-1/state", state(s))
    for s in range(5):
        bus.publish("vrc/x1/veh/icv-2/state", state(s, source="icv-2"))
    bus.publish("vrc/x1/rsu/evil/objects", b"\xff not ours")  # recorded, no seq to track
    rec.stop()
    assert rec.seqs.stats["vrc/x1/veh/icv-1/state"]["gap_ranges"] == [["icv-1", 3, 5]]
    assert rec.seqs.missing_total() == 3
    meta = read_metadata(tmp_path / "r.mcap")
    assert json.loads(meta["seq_gaps"]["vrc/x1/veh/icv-1/state"])["missing"] == 3
    assert json.loads(meta["seq_gaps"]["vrc/x1/veh/icv-2/state"])["missing"] == 0
    assert meta["recorder"]["seq_missing"] == "3" and meta["versions"]["mcap"] != "unknown"
    assert topic_counts(tmp_path / "r.mcap") == {"vrc/x1/veh/icv-1/state": 5, "vrc/x1/veh/icv-2/state": 5,
                                                 "vrc/x1/rsu/evil/objects": 1}


# --------------------------------------------------------------------------- info
def test_info_on_the_golden_run_matches_the_file():
    inf = info_mod.file_info(TRAFFIC)
    counts = topic_counts(TRAFFIC)
    assert {t: v["count"] for t, v in inf["topics"].items()} == counts
    assert inf["messages"] == sum(counts.values())
    risk = inf["topics"]["vrc/x1/cloud/risk"]
    assert risk["schema"] == "RiskMap" and 9.0 <= risk["rate_hz"] <= 11.0  # the cloud's 10 Hz, from the data
    assert risk["seq"]["missing"] == 0 and risk["seq"]["publishers"] == 1
    lat = inf["topics"]["vrc/x1/rsu/rsu-1/objects"]["latency_ms"]
    assert 0 <= lat["p50"] <= lat["p90"] <= lat["max"]
    assert sum(v["bytes"] for v in inf["topics"].values()) > 0
    modes = [e["mode"] for e in inf["modes"]["icv-1"]]
    assert modes and modes[-1] == "cooperative"
    assert inf["metadata"]["run"]["scenario"] == "occluded-pedestrian"
    assert inf["metadata"]["run"]["origin_lat_deg"] == "31.2304" and "versions" in inf["metadata"]
    assert inf["attachments"] == ["scenario.toml"]


def test_info_counts_gaps_and_mode_changes(tmp_path):
    path = tmp_path / "g.mcap"
    with McapLog(path) as log:
        modes = ["cooperative"] * 3 + ["degraded"] * 2 + ["minimal_risk", "cooperative"]
        for s, mode in zip((0, 1, 2, 4, 5, 9, 10), modes, strict=False):
            log.write("vrc/x1/veh/icv-1/state", state(s, mode=mode, stamp_ns=T0 + s * 10**8),
                      log_time_ns=T0 + s * 10**8 + 5_000_000)
    code, out = run_main(info_mod.main, [str(path), "--json"])
    assert code == 0
    inf = json.loads(out)
    t = inf["topics"]["vrc/x1/veh/icv-1/state"]
    assert t["seq"]["missing"] == 4 and t["seq"]["gap_ranges"] == [["icv-1", 3, 3], ["icv-1", 6, 8]]
    assert t["latency_ms"] == {"p50": 5.0, "p90": 5.0, "max": 5.0}
    assert [(e["t_s"], e["mode"]) for e in inf["modes"]["icv-1"]] == [
        (0.0, "cooperative"), (0.4, "degraded"), (0.9, "minimal_risk"), (1.0, "cooperative")]
    code, table = run_main(info_mod.main, [str(path)])
    assert code == 0 and "4 messages never recorded" in table and "icv-1 3, icv-1 6-8" in table
    assert "0.40s degraded" in table


def test_info_bad_file_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap at all")
    assert info_mod.main([str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("Error: ") and err.count("\n") == 1


def _damaged(tmp_path: Path) -> list[Path]:
    """A file that is no MCAP, a recording cut before its end, and a path with no file."""
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not an mcap file at all" * 10)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(TRAFFIC.read_bytes()[:-100])
    return [garbage, cut, tmp_path / "missing.mcap"]


TOOLS = {  # tool -> (its main, its arguments around the recording)
    "info": (info_mod.main, []),
    "render": (render_mod.main, ["-o", "frame.png"]),
    "export": (export_mod.main, ["--foxglove", "FILE", "out.mcap"]),
    "replay": (replay_mod.main, []),
    "verify": (replay_mod.main, ["--verify", "cloud"]),
    "recover": (recover_mod.main, ["FILE", "out.mcap"]),
}


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_a_damaged_recording_is_one_line_exit_2_for_every_tool(tmp_path, capsys, tool):
    main, extra = TOOLS[tool]
    files = _damaged(tmp_path)
    if tool == "recover":  # it rescues a cut file: only what is no MCAP at all, or missing, fails
        files = [files[0], files[2]]
    for f in files:
        args = [str(f) if a == "FILE" else str(tmp_path / a) if a.endswith((".png", ".mcap")) else a for a in extra]
        argv = args if "FILE" in extra else [str(f), *args]
        assert main(argv) == 2, f"{tool} {f.name}"
    err = capsys.readouterr().err.splitlines()
    assert len(err) == len(files) and all(e.startswith("Error: ") for e in err), err


def test_a_damaged_recording_raises_recording_error_not_config_error(tmp_path):
    garbage, cut, missing = _damaged(tmp_path)
    calls = [lambda f: info_mod.file_info(f), lambda f: render_mod.load(str(f)),
             lambda f: export_mod.export_foxglove(f, tmp_path / "o.mcap"), lambda f: verify_mod.verify_cloud(f),
             lambda f: list(replay_mod.selected(str(f), replay_mod.TopicFilter(), replay_mod.Window()))]
    for call in calls:
        for f, reason in ((garbage, "corrupt"), (cut, "corrupt"), (missing, "unreadable")):
            with pytest.raises(RecordingError) as info:
                call(f)
            assert info.value.reason == reason and not isinstance(info.value, ConfigError)
            assert str(f) in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(RecordingError, match="no MCAP magic"):
        recover_mod.recover(garbage, tmp_path / "o.mcap")


# --------------------------------------------------------------------------- recover
def _chunks_before(path: Path, cut: int) -> int:
    """Messages in the chunks that lie wholly before byte ``cut``."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
        return sum(_chunk_messages(fh, ci) for ci in summary.chunk_indexes
                   if ci.chunk_start_offset + ci.chunk_length <= cut)


def _chunk_messages(fh, ci) -> int:
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk
    from mcap.stream_reader import breakup_chunk

    fh.seek(ci.chunk_start_offset + 9)
    return sum(1 for r in breakup_chunk(Chunk.read(ReadDataStream(fh))) if type(r).__name__ == "Message")


def test_recover_files_cut_at_random_offsets(tmp_path):
    data = TRAFFIC.read_bytes()
    original = [(m.topic, m.log_time_ns, m.payload) for m in read_messages(TRAFFIC, log_time_order=False)]
    rng = random.Random(5)
    cuts = sorted({9, 40, 300} | {rng.randrange(len(data)) for _ in range(22)})
    for cut in cuts:
        broken, out = tmp_path / "broken.mcap", tmp_path / "out.mcap"
        broken.write_bytes(data[:cut])
        rec = recover_mod.recover(broken, out)
        with open(out, "rb") as fh:  # a valid, indexed file for mcap's own reader
            reader = make_reader(fh)
            assert reader.get_summary() is not None
            got = [(ch.topic, m.log_time, bytes(m.data)) for _, ch, m in reader.iter_messages(log_time_order=False)]
        assert got == original[:len(got)], f"cut at {cut}: rescued messages are not the file's prefix"
        assert len(got) >= _chunks_before(TRAFFIC, cut), f"cut at {cut}: a complete chunk was lost"
        assert sum(rec.messages.values()) == len(got) and rec.lost_bytes == cut - rec.used_bytes > 0
        assert not rec.complete
        if got:
            assert read_metadata(out)["run"]["scenario"] == "occluded-pedestrian"


def test_recover_complete_file_loses_nothing(tmp_path):
    code, out = run_main(recover_mod.main, [str(TRAFFIC), str(tmp_path / "copy.mcap"), "--json"])
    rep = json.loads(out)
    assert code == 0 and rep["complete"] and rep["lost_bytes"] == 0
    assert topic_counts(tmp_path / "copy.mcap") == topic_counts(TRAFFIC)
    assert read_attachments(tmp_path / "copy.mcap") == read_attachments(TRAFFIC)


def test_recover_rescues_records_of_a_cut_uncompressed_chunk(tmp_path):
    path = tmp_path / "raw.mcap"
    log = McapLog(path, compression="none", chunk_size=10**7, flush_period_s=None)
    for i in range(200):
        log.write("vrc/x1/veh/icv-1/state", state(i), log_time_ns=T0 + i)
    log.close()
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[:len(data) // 2])
    rec = recover_mod.recover(tmp_path / "cut.mcap", tmp_path / "out.mcap")
    seqs = [decode(m.payload).seq for m in read_messages(tmp_path / "out.mcap")]
    assert 50 < len(seqs) < 200 and seqs == list(range(len(seqs))) and rec.from_partial_chunk == len(seqs)
    assert rec.lost_span_ns is not None and rec.lost_span_ns[1] == T0 + 199


def test_recover_bad_input(tmp_path, capsys):
    (tmp_path / "x.bin").write_bytes(b"hello world, no magic")
    assert recover_mod.main([str(tmp_path / "x.bin"), str(tmp_path / "o.mcap")]) == 2
    assert recover_mod.main([str(tmp_path / "missing.mcap"), str(tmp_path / "o.mcap")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all(e.startswith("Error: ") for e in err)


# --------------------------------------------------------------------------- replay (scheduler)
class FakeTime:
    def __init__(self):
        self.t = 5_000_000_000

    def now(self) -> int:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(1, int(s * 1e9))


def test_player_keeps_the_recorded_schedule_at_any_rate():
    msgs = list(replay_mod.selected(str(TRAFFIC), replay_mod.TopicFilter(), replay_mod.Window()))
    for rate in (1.0, 4.0):
        ft = FakeTime()
        sent = []
        p = replay_mod.Player(lambda k, pl: sent.append((k, ft.now())), rate=rate, now_ns=ft.now, sleep=ft.sleep)
        start = ft.now()
        p.play(iter(msgs))
        assert [k for k, _ in sent] == [m.topic for m in msgs]
        expected = [start + int((m.log_time_ns - msgs[0].log_time_ns) / rate) for m in msgs]
        assert [t for _, t in sent] == expected
        assert p.stats.summary()["schedule_error_ms"]["max"] == 0.0


def test_player_pause_and_step():
    msgs = list(replay_mod.selected(str(TRAFFIC), replay_mod.TopicFilter(["vrc/*/cloud/risk"]),
                                    replay_mod.Window()))[:5]
    ft = FakeTime()
    sent = []
    p = replay_mod.Player(lambda k, pl: sent.append(ft.now()), now_ns=ft.now)
    steps = iter(range(1000))

    def sleep(s):
        ft.sleep(s)
        n = next(steps)
        if n == 20:
            p.step_once.set()  # one message while paused
        if n == 40:
            p.paused.clear()  # resume

    p.sleep = sleep
    p.paused.set()
    p.play(iter(msgs))
    assert len(sent) == 5
    gaps = [b - a for a, b in zip(sent, sent[1:], strict=False)]
    recorded = [b.log_time_ns - a.log_time_ns for a, b in zip(msgs, msgs[1:], strict=False)]
    assert sent[1] - sent[0] > recorded[0]  # the second waited for the resume
    assert gaps[1:] == recorded[1:]  # after the resume, the recorded spacing again


def test_topic_filter_window_and_restamp(tmp_path):
    f = replay_mod.TopicFilter(["vrc/*/veh/**"], ["vrc/*/veh/*/intent"])
    assert f("vrc/x1/veh/icv-1/state") and not f("vrc/x1/veh/icv-1/intent") and not f("vrc/x1/cloud/risk")
    assert replay_mod.TopicFilter()("not a/key//expr")
    with pytest.raises(ConfigError):
        replay_mod.TopicFilter(["vrc/**/"])
    w = replay_mod.window_for(str(TRAFFIC), "1s", "1500ms")
    first = file_summary(TRAFFIC)["start_ns"]
    assert (w.start_ns, w.end_ns) == (first + 10**9, first + 15 * 10**8)
    got = list(replay_mod.selected(str(TRAFFIC), replay_mod.TopicFilter(), w))
    assert got and all(first + 10**9 <= m.log_time_ns <= first + 15 * 10**8 for m in got)
    assert replay_mod.parse_when(str(T0), "--start") == ("abs", T0)
    with pytest.raises(ConfigError):
        replay_mod.window_for(str(TRAFFIC), "3s", "1s")
    risk = next(m for m in read_messages(TRAFFIC, "vrc/x1/cloud/risk"))
    before = decode(risk.payload)
    after = decode(replay_mod.restamp(risk.payload, 10**9))
    assert after.stamp_ns == before.stamp_ns + 10**9 and after.sent_ns == before.sent_ns + 10**9
    assert after.input_stamps == {k: v + 10**9 for k, v in before.input_stamps.items()}
    assert after.risk == before.risk and after.seq == before.seq
    assert replay_mod.restamp(b"\xff garbage", 5) == b"\xff garbage"


def test_replay_bad_arguments_exit_2(capsys):
    assert replay_mod.main([str(TRAFFIC), "--rate", "0"]) == 2
    assert replay_mod.main([str(TRAFFIC), "--start", "soon"]) == 2
    assert replay_mod.main([str(TRAFFIC), "--verify", "cloud"]) == 2  # a recording, not an I/O log
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3 and all(e.startswith("Error: ") for e in err)


# --------------------------------------------------------------------------- verify
def test_verify_golden_cloud_run_is_identical():
    res = verify_mod.verify_cloud(CLOUD_IO)
    assert res.divergence is None, res.divergence.describe()
    assert res.identical and res.frames == res.risk_maps > 50 and res.paths > 40 and res.inputs > 200
    code, out = run_main(replay_mod.main, [str(CLOUD_IO), "--verify", "cloud"])
    assert code == 0 and "identical" in out


def test_verify_catches_a_changed_risk_weight(tmp_path):
    sc = (tmp_path / "sc.toml")
    sc.write_bytes(read_attachments(CLOUD_IO)["scenario.toml"] + b"\n[cloud.risk]\nclass_weights = { truck = 0.7 }\n")
    res = verify_mod.verify_cloud(CLOUD_IO, scenario=str(sc))
    d = res.divergence
    assert d is not None and d.key == "vrc/x1/cloud/risk" and d.field == "risk" and d.frame == 0
    assert d.index is not None and d.recorded != d.replayed
    code, out = run_main(replay_mod.main, [str(CLOUD_IO), "--verify", "cloud", "--scenario", str(sc)])
    assert code == 1 and f"anchor {d.index}" in out and "DIVERGED" in out


def test_verify_catches_a_perturbed_planner():
    core, meta = verify_mod.build_core(str(CLOUD_IO))
    cfg = core.cfg
    perturbed = CloudCore(core.scenario, core.agent_id,
                          CloudConfig(**{**cfg.__dict__, "planner": type(cfg.planner)(**{**cfg.planner.__dict__,
                                                                                          "smooth_sigma_nodes": 2.0})}),
                          t0_ns=int(meta["t0_ns"]))
    res = verify_mod.verify_cloud(CLOUD_IO, core=perturbed)
    d = res.divergence
    assert d is not None and d.key == "vrc/x1/veh/icv-1/path" and d.field in ("points", "speed_limit_mps")
    assert d.index is not None and res.risk_maps >= 1


def test_verify_rejects_other_logs(tmp_path):
    with pytest.raises(ConfigError, match="not an agent's I/O log"):
        verify_mod.verify_cloud(TRAFFIC)
    other = tmp_path / "veh.mcap"
    with McapLog(other, metadata={"io": {"role": "veh", "t0_ns": "0"}}) as log:
        log.write("in/vrc/x1/cloud/risk", b"", log_time_ns=1)
    with pytest.raises(ConfigError, match="not of the cloud"):
        verify_mod.verify_cloud(other)


def test_io_log_hook_records_what_the_core_saw(tmp_path):
    """A virtual-time cloud with the I/O hook verifies against itself (and shows the log's shape)."""
    from common.clock import VirtualClock
    from common.link import LinkTable
    from common.scenario import load_scenario
    from roadside_agent.core import RoadsideCore
    from runtime.iolog import IoLog
    from runtime.runner import AgentRunner, Simulator

    sc = load_scenario("occluded-pedestrian")
    t0 = T0
    clock, bus = VirtualClock(t0 - 500_000_000), VirtualBus()
    path = tmp_path / "cloud-io.mcap"
    io_log = IoLog(path, role="cloud", agent_id="cloud", site=sc.site_id, t0_ns=t0, seed=sc.seed,
                   args={"id": "cloud", "summary": "/not/kept"}, scenario_path=sc.source)
    runners = [AgentRunner(RoadsideCore(sc, r.id, t0, sc.seed), bus, clock, LinkTable("rsu")) for r in sc.rsus]
    runners.append(AgentRunner(CloudCore(sc, t0_ns=t0), bus, clock, LinkTable("cloud"), io_log=io_log))
    Simulator(clock, runners).run_until(t0 + 1_000_000_000)
    io_log.close()
    counts = topic_counts(path)
    assert counts["out/vrc/x1/cloud/risk"] == runners[-1].sent["vrc/x1/cloud/risk"]
    handed = sum(v for k, v in counts.items() if k.startswith("in/"))  # received, plus what the core refused
    assert handed >= sum(runners[-1].received.values()) > 0
    assert json.loads(read_metadata(path)["io"]["args"]) == {"id": "cloud"}
    res = verify_mod.verify_cloud(path)
    assert res.identical and res.frames == counts["out/vrc/x1/cloud/risk"]
    assert read_attachments(path)["scenario.toml"] == Path(sc.source).read_bytes()


def test_io_log_never_overwrites_an_earlier_instance(tmp_path):
    from runtime.iolog import IoLog

    paths = []
    for _ in range(3):
        with IoLog(tmp_path / "cloud.mcap", role="cloud", agent_id="cloud", site="x1", t0_ns=T0, seed=1) as log:
            log("out", "vrc/x1/cloud/risk", b"\x80", T0)
            paths.append(Path(log.path).name)
    assert paths == ["cloud.mcap", "cloud.2.mcap", "cloud.3.mcap"]
    assert all(topic_counts(tmp_path / p) == {"out/vrc/x1/cloud/risk": 1} for p in paths)


def test_info_reads_the_splits_of_a_rotated_recording_as_one(tmp_path):
    log = RotatingMcapLog(tmp_path / "rot.mcap", max_duration_s=1.0)
    for s in list(range(5)) + list(range(7, 30)):  # 5 and 6 lost, across a split
        log.write("vrc/x1/veh/icv-1/state", state(s), log_time_ns=T0 + s * 100_000_000)
    log.close()
    assert len(log.paths) == 3
    code, out = run_main(info_mod.main, [*log.paths, "--json"])
    inf = json.loads(out)
    t = inf["topics"]["vrc/x1/veh/icv-1/state"]
    assert code == 0 and t["count"] == 28 and t["seq"]["gap_ranges"] == [["icv-1", 5, 6]]
    assert inf["path"] == log.paths and inf["chunks"] >= 3
