"""Traffic signals that change during a scene: the roadside unit sends their states, the
cloud makes a red one's stop line a roadblock and drops it when it turns green, and the
vehicle stops at the red and goes on the green."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from cloud_agent.core import CloudCore
from common import keys
from common.errors import ConfigError
from common.geo import LocalFrame
from common.messages import SignalInfo, SignalState, VehicleState, decode, pack_f32
from common.scenario import parse_scenario
from roadside_agent.core import RoadsideCore
from vrc.sim import T0_NS, run_virtual

STOP_Y = -13.5  # the south approach's stop line, across its two inbound lanes
GREEN_AT_S = 9.0
SCENE = f"""
name = "red-light"
duration_s = 14.0
seed = 7

[site]
id = "x1"

[site.origin]
lat_deg = 31.2304
lon_deg = 121.4737

[[rsus]]
id = "rsu-1"
x_m = -16.0
y_m = -10.0
heading_deg = 60.0

[[actors]]
id = "car-parked"
class = "car"
length_m = 4.5
width_m = 1.8
pose = [-30.0, 30.0, 0.0]

[[icvs]]
id = "icv-1"
approach = "S"
maneuver = "straight"
start_distance_m = 30.0
speed_mps = 8.0
cruise_speed_mps = 8.0

[[signals]]
id = "s-south"
stop_line = [[0.0, {STOP_Y}], [7.0, {STOP_Y}]]
states = [[0.0, "red"], [{GREEN_AT_S}, "green"]]
"""


def scene(text: str = SCENE):
    return parse_scenario(tomllib.loads(text), where="red.toml")


def signal(state: str, stamp_ns: int) -> SignalState:
    line = np.array([[0.0, STOP_Y], [7.0, STOP_Y]])
    return SignalState(signals=[SignalInfo(id="s-south", state=state, stop_line=pack_f32(line))], stamp_ns=stamp_ns)


def test_the_roadside_unit_sends_each_samples_signal_states():
    sc = scene()
    core = RoadsideCore(sc, "rsu-1", T0_NS)
    got = {}
    for t in (0.0, 8.9, 9.0, 12.0):
        out = dict(core.tick(T0_NS + int(t * 1e9)))
        got[t] = out[keys.rsu_signal("x1", "rsu-1")].signals[0]
    assert [got[t].state for t in got] == ["red", "red", "green", "green"]
    assert got[0.0].remain_s == pytest.approx(GREEN_AT_S) and got[12.0].remain_s == -1.0
    assert np.allclose(got[0.0].stop_line_array(), [[0.0, STOP_Y], [7.0, STOP_Y]])


def test_a_light_turning_red_adds_the_stop_line_and_green_removes_it():
    sc = scene()
    core = CloudCore(sc, t0_ns=T0_NS)
    base = core.static.copy()
    anchors = core.map.anchors
    on_line = (np.abs(anchors[:, 1] - STOP_Y) < 1.0) & (anchors[:, 0] > 0.0) & (anchors[:, 0] < 7.0)
    assert on_line.any() and np.all(base[on_line] < 0.5)  # the lane is open without the signal
    key = keys.rsu_signal("x1", "rsu-1")
    steps = [("green", 1), ("red", 2), ("red", 3), ("green", 4)]
    seen = []
    for state, k in steps:
        now = T0_NS + k * 100_000_000
        assert core.on_message(key, signal(state, now), now) is None
        core.tick(now)
        seen.append(core.static.copy())
    assert np.array_equal(seen[0], base)
    assert np.all(seen[1][on_line] >= 0.8) and np.all(seen[1] >= base)  # red: a roadblock on the line
    assert np.array_equal(seen[2], seen[1]) and np.array_equal(seen[3], base)
    assert core.counters["signal_changes"] == 2  # to red and back: the layer is rebuilt only on a change
    # an older state than the one held does not bring the red back
    assert core.on_message(key, signal("red", T0_NS + 300_000_000), T0_NS + 500_000_000) == "out_of_order"


def test_the_vehicle_stops_at_the_red_and_goes_on_the_green():
    sc = scene()
    res = run_virtual(sc, record=True)
    frame = LocalFrame(sc.site_params.origin_lat_deg, sc.site_params.origin_lon_deg)
    icv = sc.icvs[0]
    front = []
    for _now, key, payload in res.published:
        if key == keys.veh_state("x1", "icv-1"):
            m = decode(payload, expect=VehicleState)
            _x, y = frame.to_local(m.lat_deg, m.lon_deg)
            front.append(((m.stamp_ns - T0_NS) / 1e9, float(y) + icv.length_m / 2, m.speed_mps))
    red = [f for f in front if 0.0 <= f[0] < GREEN_AT_S]
    assert max(y for _, y, _ in red) < STOP_Y  # never past the line while it is red
    assert min(v for t, _, v in red if t > GREEN_AT_S - 1.0) < 0.1  # standing at it
    assert max(y for t, y, _ in front if t >= GREEN_AT_S) > STOP_Y + 5.0  # and on through on the green
    assert not res.vehicle("icv-1")["collided"]


@pytest.mark.parametrize("edit,needle", [
    ('states = [[0.0, "red"], [9.0, "green"]]', None),
    ('states = [[0.0, "red"], [9.0, "blue"]]', "signals[0].states"),
    ('states = [[5.0, "red"], [2.0, "green"]]', "signals[0].states"),
    ('states = []', "signals[0].states"),
    ('states = [[0.0, "red"]]\nrsu = "rsu-9"', "signals[0].rsu"),
])
def test_a_bad_signal_table_names_its_field(edit, needle):
    text = SCENE.replace(f'states = [[0.0, "red"], [{GREEN_AT_S}, "green"]]', edit)
    if needle is None:
        assert scene(text).signals[0].state_at(10.0) == ("green", -1.0)
        return
    with pytest.raises(ConfigError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        scene(text)
