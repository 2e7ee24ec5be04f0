"""The safety experiment on scenarios with data files (an imported scene, a recorded
pedestrian): their names are relative to the scenario's file, wherever it is run from."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

import vrc.experiment as E
from common.errors import ConfigError
from common.geometry import Polyline
from common.scenario import parse_scenario
from vrc.cli import main as vrc_main

SAMPLE = Path(__file__).parent / "data" / "v2x-seq-tfd-sample"


def recorded_pedestrian_scene(folder: Path) -> Path:
    """The shipped experiment scene with its pedestrian as a recorded track (its scripted
    states at 10 Hz in a data file beside the TOML)."""
    base = E.load_base()
    ped = next(a for a in parse_scenario(copy.deepcopy(base)).actors if a.id == E.PEDESTRIAN_ID)
    ts = np.round(np.arange(0.0, base["duration_s"] + 1e-9, 0.1), 6)
    st = [ped.state_at(float(t)) for t in ts]
    p = "track/ped-1/"
    np.savez(folder / "ped.npz", **{"format": np.array(1), p + "t": ts, p + "x": np.array([s.x for s in st]),
                                    p + "y": np.array([s.y for s in st]), p + "yaw": np.array([s.yaw for s in st]),
                                    p + "speed": np.array([s.speed for s in st])})
    t = copy.deepcopy(dict(base))
    i = next(i for i, a in enumerate(t["actors"]) if a["id"] == E.PEDESTRIAN_ID)
    a = t["actors"][i]
    t["actors"][i] = {"id": a["id"], "class": a["class"], "length_m": a["length_m"], "width_m": a["width_m"],
                      "track": "ped.npz"}
    (folder / "scene.toml").write_text(E.dump_toml(t))
    return folder / "scene.toml"


def test_a_recorded_pedestrian_in_a_data_file_gives_the_scripted_ones_results(tmp_path, monkeypatch, capsys):
    (tmp_path / "sub").mkdir()
    recorded_pedestrian_scene(tmp_path / "sub")
    monkeypatch.chdir(tmp_path)  # the data file is found beside the TOML, not in the working folder
    assert vrc_main(["experiment", "scan", "--scenario", "sub/scene.toml", "--scheme", "2", "--from", "8", "--to",
                     "10", "--step", "2"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[1:]]
    scripted = E.load_base()
    for speed, row in zip((8.0, 10.0), rows, strict=True):
        o = E.run_point(scripted, 2, speed)
        assert float(row[0]) == speed and (row[1] == "yes") == o.safe
        assert abs(float(row[2]) - o.min_gap_pedestrian_m) < 0.02, (row, o)


def test_a_recorded_pedestrian_is_retimed_to_each_variants_crossing(tmp_path):
    base = E.load_base(str(recorded_pedestrian_scene(tmp_path)))
    d, tau = E._crossing(base)
    assert tau is not None and d > 0
    v = E.Variant(0, 7.0, 0.4, 1.2, 1)
    sc = parse_scenario(E.variant_table(base, 3, v))
    icv = sc.icvs[0]
    route = sc.site.route(icv.approach, icv.maneuver)
    line = Polyline(route.centreline(route.lane_centre_col(icv.lane)))
    ped = next(a for a in sc.actors if a.id == E.PEDESTRIAN_ID)
    t_cross = d / v.icv_speed_mps + v.ped_shift_s
    at = ped.state_at(t_cross)
    assert abs(line.project((at.x, at.y))[1]) < 0.05  # on the ICV's lane centre then
    rec = ped.track.pose(tau)
    assert at.speed == pytest.approx(rec[3] * v.ped_speed_factor)


def test_an_imported_scene_loads_and_names_its_pedestrians(tmp_path, capsys):
    out = tmp_path / "s1001.toml"
    assert vrc_main(["import", "v2x-seq-tfd", str(SAMPLE), "--scene", "1001", "-o", str(tmp_path / "open.toml")]) == 0
    with pytest.raises(ConfigError, match="its ICV is open loop; the experiment drives it"):
        E.load_base(str(tmp_path / "open.toml"))
    assert vrc_main(["import", "v2x-seq-tfd", str(SAMPLE), "--scene", "1001", "-o", str(out), "--loop", "closed"]) == 0
    capsys.readouterr()
    with pytest.raises(ConfigError, match=r"no actor 'ped-1' \(--pedestrian ID .*inf-200008"):
        E.load_base(str(out))  # its data files load; the sample has no ped-1
    with pytest.raises(ConfigError, match="inf-200008's path does not cross the ICV's route"):
        E.load_base(str(out), "inf-200008")  # no walker of the sample crosses the ego's route
    assert vrc_main(["experiment", "collision-probability", "--scenario", str(out), "--pedestrian", "nobody",
                     "--quick"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("Error: scenario s1001.toml: no actor 'nobody'") and err.count("\n") == 1


def test_a_retimed_recorded_actor_is_retimed_in_the_replayed_views_too(tmp_path, capsys):
    """What the roadside unit replays of a recorded pedestrian moves with them: at every frame it
    reports them where the retimed truth has them (else the cloud would see them at their
    recorded times while the referee measures the retimed ones)."""
    import tomllib

    out = tmp_path / "s1001.toml"
    assert vrc_main(["import", "v2x-seq-tfd", str(SAMPLE), "--scene", "1001", "-o", str(out)]) == 0
    capsys.readouterr()
    table = tomllib.loads(out.read_text())
    ped = next(a for a in table["actors"] if a["id"] == "inf-200008")
    ped["track_rate"], ped["track_offset_s"] = 1.5, 0.7
    sc = parse_scenario(table, where="s.toml", base=tmp_path)
    plain = parse_scenario(tomllib.loads(out.read_text()), where="s.toml", base=tmp_path)
    actor = next(a for a in sc.actors if a.id == "inf-200008")
    moved, before = sc.rsus[0].replay, plain.rsus[0].replay
    seen = 0
    for k in range(0, 100, 2):  # tau = 0.15 k + 0.7 s: a recorded frame (1.5 k + 7) at every even k
        mine = [s for s in moved.states(k) if s.id == "obj-200008"]
        was = [s for s in before.states(int(1.5 * k + 7)) if s.id == "obj-200008"]
        assert len(mine) == len(was)
        if mine:
            seen += 1
            truth = actor.state_at(k / 10)
            assert (mine[0].x, mine[0].y) == pytest.approx((was[0].x, was[0].y))
            assert (truth.x, truth.y) == pytest.approx((mine[0].x, mine[0].y), abs=1e-6)
            assert mine[0].speed == pytest.approx(was[0].speed * 1.5)
        others = sorted(s.id for s in moved.states(k) if s.id != "obj-200008")
        assert others == sorted(s.id for s in before.states(k) if s.id != "obj-200008")
    assert seen >= 5


def test_every_data_file_key_is_made_absolute(tmp_path):
    from common.scenario import with_absolute_data_files

    table = {"site": {"data": "a.npz", "net": "n.net.xml", "plain": "stem"}, "sumo": {"routes": "r.rou.xml"},
             "rsus": [{"replay": "a.npz"}], "actors": [{"track": "a.npz"}, {"pose": [0, 0, 0]}],
             "icvs": [{"track": "a.npz", "onboard": str(tmp_path / "b.npz")}], "signals": [{"data": "s.npz"}]}
    out = with_absolute_data_files(table, tmp_path / "sub")
    names = [out["site"]["data"], out["site"]["net"], out["site"]["plain"], out["sumo"]["routes"],
             out["rsus"][0]["replay"], out["actors"][0]["track"], out["icvs"][0]["track"], out["signals"][0]["data"]]
    assert all(Path(n).is_absolute() and Path(n).parent == (tmp_path / "sub").resolve() for n in names)
    assert out["icvs"][0]["onboard"] == str(tmp_path / "b.npz") and out["actors"][1] == {"pose": [0, 0, 0]}
    assert table["site"]["data"] == "a.npz"  # a copy: the table given is unchanged
