"""The three-scheme experiment on SUMO's crossing (sumo-crossing-safe-speed): the hazard is a
SUMO person (``[[sumo.persons]]``) whose departure the experiment moves with the ICV's speed."""

from __future__ import annotations

import tomllib

import pytest

pytest.importorskip("sumolib")
pytest.importorskip("libsumo")

from common.errors import ConfigError  # noqa: E402
from common.scenario import parse_scenario  # noqa: E402
from vrc import experiment as E  # noqa: E402

BASE = "sumo-crossing-safe-speed"


def test_the_sumo_base_times_its_person_to_the_icv():
    base = E.load_base(BASE)
    d = E.arrival_distance_m(base)
    assert 65.0 < d < 71.0  # 50 m to the stop line, the left turn, to the east crossing
    depart = next(p for p in base["sumo"]["persons"] if p["id"] == "ped-1")["depart_s"]
    for v in (4.0, 8.0, 16.0):
        t = E.point_table(base, 3, v)
        got = next(p for p in t["sumo"]["persons"] if p["id"] == "ped-1")["depart_s"]
        assert got == pytest.approx(depart + d / v - d / 8.0, abs=1e-5)
        assert t["duration_s"] == pytest.approx(d / v + E.TAIL_S, abs=1e-3)
        sc = parse_scenario(tomllib.loads(E.scenario_toml(base, 3, v)))  # the point as TOML parses
        assert sc.world.persons[0].depart_s == pytest.approx(got, abs=1e-5) and sc.vehicle["scheme"] == 3
    with pytest.raises(ConfigError, match="before t=0"):
        E.point_table(base, 1, 60.0)


def test_a_missing_person_is_named():
    with pytest.raises(ConfigError, match=r"no \[\[sumo.persons\]\] 'nobody'.*ped-1"):
        E.load_base(BASE, pedestrian="nobody")


def test_one_point_runs_and_scores_the_person():
    out = E.run_point(E.load_base(BASE), 1, 8.0)
    assert out.safe and out.passed  # scheme 1 sees them with its own sensor and lets them cross
    assert 0.5 < out.min_gap_pedestrian_m < 10.0 and out.mean_accel_mps2 < 0.0
