"""The RiskOcc risk model against hand-computed numbers (docs/method.md, "The risk of one frame")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cloud_agent.risk import (
    DEFAULT_CLASS_WEIGHTS,
    DEFAULT_STATIC_WEIGHTS,
    AnchorIndex,
    Hazard,
    RiskConfig,
    compute_risk,
    dyn_risk,
    eta_to_uint8,
    object_points,
    static_layer,
    to_uint8,
)
from common.errors import ConfigError
from common.sitemap import SiteParams, StaticFactor, build_site


def poly(eta: float) -> float:
    """The paper's Eq. 2 written out again, independently of the module."""
    return 0.0667 * eta**3 - 0.3 * eta**2 + 0.0333 * eta + 1


def ped(x, y, yaw=0.0, v=0.0):
    return Hazard(x, y, yaw, v, 0.6, 0.6, "pedestrian")


def risk_at(points, hazards, cfg=None, static=None):
    risk, eta = compute_risk(np.array(points, dtype=float).reshape(-1, 2), hazards, static, cfg or RiskConfig())
    return risk, eta


@pytest.fixture(scope="module")
def site():
    return build_site(SiteParams("x1", 31.23, 121.47))


# --------------------------------------------------------------------------- formula
def test_formula_values_paper():
    eta = np.array([0.0, 1.0, 2.0, 3.0, 3.0001, 4.0, 100.0, np.inf])
    expected = [1.0, 0.8, 0.4002, 0.2008, 0.5, 0.5, 0.5, 0.5]
    np.testing.assert_allclose(dyn_risk(eta, np.ones_like(eta), "paper"), expected, atol=1e-12)


def test_formula_values_monotone():
    eta = np.array([0.0, 1.0, 3.0, 3.5, 50.0, 50.0, 0.0])
    speed = np.array([5.0, 5.0, 5.0, 5.0, 5.0, 0.4, 0.0])
    expected = [1.0, 0.8, 0.2008, 0.2008, 0.2008, 0.5, 0.5]
    np.testing.assert_allclose(dyn_risk(eta, speed, "monotone"), expected, atol=1e-12)


# --------------------------------------------------------------------------- dynamic
def test_probe_radius_inclusive_two_metres():
    h = [ped(0.0, 0.0, yaw=0.0, v=1.0)]  # probe (0, 0) -> (3, 0)
    risk, eta = risk_at([[1.5, 2.1], [1.5, 1.9], [1.5, 2.0], [1.5, -1.9]], h)
    d = math.hypot(1.5, 1.9)
    assert risk[0] == 0.0 and eta[0] == np.inf
    assert risk[1] == pytest.approx(poly(d / 1.01), abs=1e-12)
    assert eta[1] == pytest.approx(d / 1.01, abs=1e-12)
    assert risk[2] == pytest.approx(poly(2.5 / 1.01), abs=1e-12)  # exactly 2.0 m: counts
    assert risk[3] == pytest.approx(risk[1], abs=1e-12)


def test_probe_is_a_segment_not_a_line():
    h = [ped(0.0, 0.0, yaw=0.0, v=1.0)]  # probe ends at (3, 0)
    risk, _ = risk_at([[4.9, 0.0], [5.1, 0.0], [-1.9, 0.0], [-2.1, 0.0], [4.0, 1.8]], h)
    assert risk[0] == pytest.approx(0.5)  # ETA 4.9/1.01 > 3: the paper's 0.5 branch
    assert risk[1] == 0.0
    assert risk[2] == pytest.approx(poly(1.9 / 1.01))  # behind p0 but within 2 m of it
    assert risk[3] == 0.0
    assert risk[4] == 0.0  # hypot(1, 1.8) = 2.06 from the end point


def test_heading_is_ccw_from_east():
    h = [ped(0.0, 0.0, yaw=math.pi / 2, v=2.0)]  # walks north, probe to (0, 6)
    risk, _ = risk_at([[0.0, 5.0], [5.0, 0.0]], h)
    assert risk[0] == pytest.approx(poly(5.0 / 2.01))
    assert risk[1] == 0.0


def test_stationary_single_point_object_gives_half_w_class():
    for cls, length in (("pedestrian", 0.6), ("cyclist", 1.8), ("unknown", 1.0), ("car", 1.5)):
        h = [Hazard(10.0, 5.0, 0.3, 0.0, length, 0.6, cls)]
        assert len(object_points(h)[0]) == 1
        risk, eta = risk_at([[10.0, 6.0]], h)
        assert risk[0] == pytest.approx(0.5 * DEFAULT_CLASS_WEIGHTS[cls], abs=1e-12)
        assert eta[0] == pytest.approx(1.0 / 0.01)


def test_stationary_car_gives_half_of_0_8_per_point():
    car = [Hazard(10.0, 5.0, 0.0, 0.0, 4.5, 1.8, "car")]  # points at x = 8.5, 10, 11.5
    xy, speed, yaw, w = object_points(car)
    np.testing.assert_allclose(xy, [[8.5, 5.0], [10.0, 5.0], [11.5, 5.0]], atol=1e-12)
    np.testing.assert_allclose(w, 0.8)
    # anchor A sees only the front point (1.12 m; the centre is 2.55 m away),
    # anchor B the front and centre points (0.81 m each; the rear is 2.27 m away)
    risk, _ = risk_at([[12.5, 5.5], [10.75, 5.3]], car)
    assert risk[0] == pytest.approx(0.4, abs=1e-12)
    assert risk[1] == pytest.approx(0.8, abs=1e-12)


def test_paper_profile_artefact_right_at_a_stationary_object():
    """ETA = d / 0.01 is <= 3 s within 3 cm of a stationary object: the paper's
    polynomial then applies (1.0 at d = 0); the monotone profile gives 0.5."""
    h = [ped(0.0, 0.0)]
    assert risk_at([[0.0, 0.0]], h)[0][0] == pytest.approx(1.0)
    assert risk_at([[0.0, 0.0]], h, RiskConfig(profile="monotone"))[0][0] == pytest.approx(0.5)


def test_ten_metre_truck_yields_two_rows_of_points():
    truck = Hazard(0.0, 0.0, math.radians(30), 0.0, 10.0, 2.5, "truck")
    xy, speed, yaw, w = object_points([truck])
    assert len(xy) == 12  # ceil(10 / 1.9) along x ceil(2.5 / 1.9) across
    along = xy @ np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    across = xy @ np.array([-math.sin(math.radians(30)), math.cos(math.radians(30))])
    np.testing.assert_allclose(sorted(set(np.round(across, 9))), [-0.625, 0.625])
    np.testing.assert_allclose(sorted(set(np.round(along, 9))), (np.arange(6) + 0.5) * 10 / 6 - 5.0)
    np.testing.assert_allclose(w, 0.9)
    np.testing.assert_allclose(yaw, math.radians(30))


def test_car_is_one_row_of_three_points():
    car = Hazard(1.0, 2.0, 0.0, 0.0, 4.5, 1.8, "car")
    xy = object_points([car])[0]
    np.testing.assert_allclose(xy, [[-0.5, 2.0], [1.0, 2.0], [2.5, 2.0]])


def test_wide_object_points_cover_its_width():
    h = Hazard(0.0, 0.0, 0.0, 0.0, 2.0, 6.0, "unknown")
    xy = object_points([h])[0]
    np.testing.assert_allclose(sorted(set(np.round(xy[:, 0], 9))), [-0.5, 0.5])
    assert len(xy) == 8 and np.ptp(xy[:, 1]) >= 6.0 - 1.9


def test_every_point_of_a_moving_truck_has_its_own_probe():
    truck = [Hazard(0.0, 0.0, 0.0, 2.0, 10.0, 1.8, "truck")]  # one row; rear point at x = -5 + 10/12
    risk, eta = risk_at([[-4.6, 0.0]], truck)
    d = abs(-4.6 - (-5.0 + 10.0 / 12))  # 0.43 m from the rear point; the next is 2.1 m away
    assert risk[0] == pytest.approx(0.9 * poly(d / 2.01), abs=1e-12)
    assert eta[0] == pytest.approx(d / 2.01, abs=1e-12)


def test_sum_clips_at_one():
    crowd = [ped(0.3 * k, 0.0) for k in range(6)]  # 6 x 0.5 = 3.0 at (0.75, 1.0)
    risk, _ = risk_at([[0.75, 1.0]], crowd, static=np.array([0.6]))
    assert risk[0] == 1.0


def test_monotone_differs_from_paper_just_past_the_probe_end():
    bike = [Hazard(0.0, 0.0, 0.0, 5.0, 1.8, 0.6, "cyclist")]  # probe (0, 0) -> (15, 0)
    pts = [[16.0, 0.0], [10.0, 0.0]]
    paper, _ = risk_at(pts, bike)
    mono, _ = risk_at(pts, bike, RiskConfig(profile="monotone"))
    assert paper[0] == pytest.approx(0.5)  # ETA 16 / 5.01 = 3.19 s > 3
    assert mono[0] == pytest.approx(poly(3.0))
    assert paper[1] == pytest.approx(poly(10.0 / 5.01)) == pytest.approx(mono[1])


def test_eta_layer_is_the_minimum():
    h = [ped(-6.0, 0.0, yaw=0.0, v=2.0), ped(0.0, 3.0, yaw=-math.pi / 2, v=1.0)]
    risk, eta = risk_at([[0.0, 0.0], [50.0, 50.0]], h)
    assert eta[0] == pytest.approx(min(6.0 / 2.01, 3.0 / 1.01))
    assert risk[0] == pytest.approx(poly(6.0 / 2.01) + poly(3.0 / 1.01))
    assert eta[1] == np.inf and risk[1] == 0.0


def test_empty_inputs():
    r, e = compute_risk(np.zeros((0, 2)), [ped(0, 0)], None, RiskConfig())
    assert r.shape == (0,) and e.shape == (0,)
    r, e = compute_risk(np.array([[0.0, 0.0], [1.0, 1.0]]), [], np.array([0.3, 0.0]), RiskConfig())
    np.testing.assert_allclose(r, [0.3, 0.0])
    assert np.all(np.isinf(e))
    xy, speed, yaw, w = object_points([])
    assert xy.shape == (0, 2) and speed.shape == yaw.shape == w.shape == (0,)


def test_default_weights_are_the_method_numbers():
    """docs/method.md, "The risk of one frame", written out here independently of the module."""
    assert DEFAULT_CLASS_WEIGHTS == {"pedestrian": 1.0, "cyclist": 1.0, "truck": 0.9, "bus": 0.9, "car": 0.8,
                                     "unknown": 0.9}
    assert DEFAULT_STATIC_WEIGHTS == {"curb": 0.6, "guardrail": 0.6, "roadblock": 0.8, "cone": 0.8, "debris": 0.8,
                                      "solid_line": 0.3, "dashed_line": 0.1, "pothole": 0.2}
    cfg = RiskConfig()
    assert (cfg.profile, cfg.dyn_radius_m, cfg.static_radius_m, cfg.horizon_s) == ("paper", 2.0, 1.0, 3.0)


def test_anchor_index_gives_the_same_frame_as_the_array():
    rng = np.random.default_rng(4)
    anchors = rng.uniform(-30, 30, (500, 2))
    hazards = [ped(*rng.uniform(-30, 30, 2), yaw=rng.uniform(-3, 3), v=rng.choice([0.0, 2.0, 9.0])) for _ in range(20)]
    r1, e1 = compute_risk(anchors, hazards, None, RiskConfig())
    r2, e2 = compute_risk(AnchorIndex(anchors), hazards, None, RiskConfig())
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(e1, e2)
    assert (r1 > 0).sum() > 20


def test_array_changed_in_place_is_not_served_from_a_stale_index():
    anchors = np.array([[0.0, 1.0], [50.0, 50.0]])
    h = [ped(0.0, 0.0)]
    assert compute_risk(anchors, h, None, RiskConfig())[0].tolist() == [0.5, 0.0]
    anchors[1] = [0.0, -1.5]  # the same array object, new values
    assert compute_risk(anchors, h, None, RiskConfig())[0].tolist() == [0.5, 0.5]


def test_anchor_index_is_a_private_read_only_copy():
    a = np.array([[0.0, 0.0], [1.0, 1.0]])
    idx = AnchorIndex(a)
    a[0] = [9.0, 9.0]
    np.testing.assert_array_equal(idx.xy, [[0.0, 0.0], [1.0, 1.0]])
    with pytest.raises(ValueError):
        idx.xy[0, 0] = 1.0
    with pytest.raises(ValueError, match="finite"):
        AnchorIndex(np.array([[np.nan, 0.0]]))


def test_objects_far_outside_the_anchors_reach_nothing():
    risk, eta = risk_at([[0.0, 0.0], [10.0, 10.0]], [ped(1e12, -1e12, v=14.0), ped(-500.0, 3.0, v=0.0)])
    assert risk.tolist() == [0.0, 0.0] and np.isinf(eta).all()


# --------------------------------------------------------------------------- static
def test_static_point_counts_within_one_metre_only():
    cone = [StaticFactor("cone", np.array([[0.0, 0.0]]))]
    layer = static_layer(np.array([[0.99, 0.0], [1.01, 0.0], [1.0, 0.0], [0.0, -0.5]]), cone, RiskConfig())
    np.testing.assert_allclose(layer, [0.8, 0.0, 0.0, 0.8])


def test_static_polyline_uses_segment_distance_and_counts_once():
    line = StaticFactor("solid_line", np.array([[-10.0, 0.0], [10.0, 0.0]]))
    curb = StaticFactor("curb", np.array([[0.0, 20.0], [5.0, 20.0], [5.0, 25.0]]))  # an L
    anchors = np.array([
        [3.0, 0.99], [3.0, -1.01], [10.99, 0.0], [10.5, 0.9],  # line: yes, no, yes (end), no (1.03 m)
        [4.5, 20.5],  # near both legs of the L: once
        [2.0, 20.0], [5.0, 26.1],
    ])
    layer = static_layer(anchors, [line, curb], RiskConfig())
    np.testing.assert_allclose(layer, [0.3, 0.0, 0.3, 0.0, 0.6, 0.6, 0.0])


def test_static_layer_sums_factors_and_compute_risk_adds_it():
    f = [StaticFactor("solid_line", np.array([[0.0, 0.0], [10.0, 0.0]])),
         StaticFactor("pothole", np.array([[5.0, 0.5]]))]
    anchors = np.array([[5.0, 0.2], [1.0, 0.0]])
    layer = static_layer(anchors, f, RiskConfig())
    np.testing.assert_allclose(layer, [0.5, 0.3])
    risk, _ = compute_risk(anchors, [ped(1.0, 1.0)], layer, RiskConfig())
    np.testing.assert_allclose(risk, [0.5, 0.8])


def test_static_weights_are_configurable():
    cfg = RiskConfig(static_weights={"cone": 0.25})
    layer = static_layer(np.array([[0.0, 0.0]]), [StaticFactor("cone", np.array([[0.1, 0.0]]))], cfg)
    assert layer[0] == pytest.approx(0.25)
    assert cfg.static_weights["curb"] == DEFAULT_STATIC_WEIGHTS["curb"]


def test_unknown_static_type_is_a_config_error():
    with pytest.raises(ConfigError, match="zebra"):
        static_layer(np.zeros((1, 2)), [StaticFactor("zebra", np.zeros((1, 2)))], RiskConfig())


def test_site_static_layer_marks_lane_lines(site):
    """The west arm: x < -B, inbound lanes south of the centre line (y = -lat).
    Lane lines: centre line y = 0 (solid), inbound divider y = -3.5 (solid within
    20 m of the stop line, dashed beyond), outbound divider y = +3.5 (dashed). Lane-
    centre anchors (y = +-1.75, +-5.25) are 1.75 m from any line or curb (y = +-7)."""
    p = site.params
    B = p.box_half_m
    layer = static_layer(site.anchors, site.static, RiskConfig())
    x, y = site.anchors[:, 0], site.anchors[:, 1]
    d = -x - B  # distance past the box edge on the west arm

    def on(lat_y, d0, d1):
        m = (x < -B) & np.isclose(y, lat_y) & (d > d0) & (d < d1)
        assert m.sum() >= 5
        return layer[m]

    far = p.arm_length_m
    np.testing.assert_allclose(on(0.0, 0.0, far), 0.3)
    np.testing.assert_allclose(on(-3.5, 1.5, 18.5), 0.3)
    np.testing.assert_allclose(on(-3.5, 21.5, far), 0.1)
    np.testing.assert_allclose(on(3.5, 0.0, far), 0.1)
    for lane_y in (-5.25, -1.75, 1.75, 5.25):
        np.testing.assert_allclose(on(lane_y, 0.0, far), 0.0)


# --------------------------------------------------------------------------- wire
def test_to_uint8():
    assert to_uint8(np.array([0.0, 0.2, 1.0, 0.9])) == bytes([0, 51, 255, 230])
    assert to_uint8(np.array([])) == b""


def test_eta_to_uint8():
    eta = np.array([0.0, 1.23, 2.96, 25.4, 25.49, 25.5, 30.0, np.inf])
    assert eta_to_uint8(eta) == bytes([0, 12, 30, 254, 254, 255, 255, 255])


# --------------------------------------------------------------------------- config
@pytest.mark.parametrize("kwargs, field", [
    ({"profile": "linear"}, "profile"),
    ({"dyn_radius_m": -1.0}, "dyn_radius_m"),
    ({"static_radius_m": -0.1}, "static_radius_m"),
    ({"horizon_s": float("nan")}, "horizon_s"),
    ({"point_spacing_m": 0.0}, "point_spacing_m"),
    ({"class_weights": {"tank": 0.5}}, "class_weights"),
    ({"class_weights": {"car": 1.5}}, "class_weights.car"),
    ({"static_weights": {"curb": -0.1}}, "static_weights.curb"),
    ({"static_weights": {"lava": 0.5}}, "static_weights"),
])
def test_config_validation_names_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        RiskConfig(**kwargs)


def test_config_from_dict():
    cfg = RiskConfig.from_dict({"profile": "monotone", "dyn_radius_m": 2.5, "class_weights": {"car": 0.7}})
    assert cfg.profile == "monotone" and cfg.dyn_radius_m == 2.5
    assert cfg.class_weights == {**DEFAULT_CLASS_WEIGHTS, "car": 0.7}
    assert RiskConfig().class_weights is not DEFAULT_CLASS_WEIGHTS
    with pytest.raises(ConfigError, match="radius_m_typo"):
        RiskConfig.from_dict({"radius_m_typo": 1.0})
    with pytest.raises(ConfigError, match="cloud.risk: expected a table"):
        RiskConfig.from_dict([("profile", "paper")])


def test_hazard_rejects_unknown_class():
    with pytest.raises(ValueError, match="tank"):
        Hazard(0, 0, 0, 0, 1, 1, "tank")
