"""The fast risk model (cloud_agent.risk) against the literal Algorithm 1 in
tests/reference_risk.py, on randomised scenes: anchors, objects of every class at
every speed (0 included), static factors of every type, and objects placed right at
the 2.0 m (dynamic, inclusive) and 1.0 m (static, strict) boundaries."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference_risk import poly, reference_risk

from cloud_agent.risk import (
    DEFAULT_CLASS_WEIGHTS,
    DEFAULT_STATIC_WEIGHTS,
    AnchorIndex,
    Hazard,
    RiskConfig,
    compute_risk,
    static_layer,
)
from common.sitemap import SiteParams, StaticFactor, build_site

CLASSES = sorted(DEFAULT_CLASS_WEIGHTS)
STATIC_TYPES = sorted(DEFAULT_STATIC_WEIGHTS)
SIZES = {"pedestrian": (0.6, 0.6), "cyclist": (1.8, 0.6), "car": (4.5, 1.8), "truck": (10.0, 2.5),
         "bus": (12.0, 2.5), "unknown": (1.0, 1.0)}
SPEEDS = (0.0, 0.0, 0.3, 0.49, 0.5, 1.4, 5.0, 8.0, 14.0)


def fast(anchors, hazards, statics, cfg):
    index = AnchorIndex(anchors)
    layer = static_layer(index, statics, cfg) if statics else None
    return compute_risk(index, hazards, layer, cfg)


def oracle(anchors, hazards, statics, cfg):
    r, e = reference_risk(anchors.tolist(), hazards, statics, class_weights=cfg.class_weights,
                          static_weights=cfg.static_weights, profile=cfg.profile, dyn_radius=cfg.dyn_radius_m,
                          static_radius=cfg.static_radius_m, horizon=cfg.horizon_s, spacing=cfg.point_spacing_m)
    return np.array(r), np.array(e)


def assert_same(anchors, hazards, statics, cfg):
    risk, eta = fast(anchors, hazards, statics, cfg)
    ref_risk, ref_eta = oracle(anchors, hazards, statics, cfg)
    np.testing.assert_allclose(risk, ref_risk, rtol=0, atol=1e-9)
    assert np.array_equal(np.isinf(eta), np.isinf(ref_eta))
    fin = np.isfinite(ref_eta)
    np.testing.assert_allclose(eta[fin], ref_eta[fin], rtol=0, atol=1e-9)
    return risk, ref_risk


def random_scene(rng, n_anchors=300, n_obj=25, n_static=8, span=30.0):
    anchors = rng.uniform(-span, span, (n_anchors, 2))
    hazards = []
    for _ in range(n_obj):
        cls = CLASSES[rng.integers(len(CLASSES))]
        length, width = SIZES[cls]
        if rng.random() < 0.3:  # odd sizes too: zero, thin, wide
            length, width = float(rng.choice([0.0, 0.2, 3.8, 7.6])), float(rng.choice([0.0, 1.9, 4.0]))
        hazards.append(Hazard(*rng.uniform(-span, span, 2), float(rng.uniform(-math.pi, math.pi)),
                              float(rng.choice(SPEEDS)), length, width, cls))
    statics = []
    for k in range(n_static):
        typ = STATIC_TYPES[k % len(STATIC_TYPES)]
        n_pts = 1 if rng.random() < 0.4 else int(rng.integers(2, 6))
        start = rng.uniform(-span, span, 2)
        statics.append(StaticFactor(typ, start + np.cumsum(rng.uniform(-8, 8, (n_pts, 2)), axis=0)))
    return anchors, hazards, statics


@pytest.mark.parametrize("profile", ["paper", "monotone"])
@pytest.mark.parametrize("seed", range(6))
def test_random_scenes_equal_the_reference(seed, profile):
    rng = np.random.default_rng(seed)
    anchors, hazards, statics = random_scene(rng)
    cfg = RiskConfig(profile=profile)
    risk, _ = assert_same(anchors, hazards, statics, cfg)
    assert (risk > 0).sum() > 30  # the scene exercised the model


def test_dense_scene_with_clipping():
    rng = np.random.default_rng(99)
    anchors, hazards, statics = random_scene(rng, n_anchors=300, n_obj=40, n_static=12, span=16.0)
    risk, _ = assert_same(anchors, hazards, statics, RiskConfig())
    assert (risk == 1.0).sum() > 10 and ((risk > 0) & (risk < 1)).sum() > 10


def test_other_parameters_equal_the_reference():
    rng = np.random.default_rng(5)
    anchors, hazards, statics = random_scene(rng, n_anchors=200)
    cfg = RiskConfig(dyn_radius_m=3.1, static_radius_m=0.4, horizon_s=2.0, point_spacing_m=1.0,
                     class_weights={"car": 0.55, "pedestrian": 0.7}, static_weights={"curb": 0.35})
    assert_same(anchors, hazards, statics, cfg)


def boundary_scene(rng, n=40):
    """Anchors exactly 2.0 m (and a hair more or less) beside a probe or past its end,
    and exactly 1.0 m from a static point or line; coordinates chosen so that the
    distances are exact in binary floating point."""
    anchors, hazards, statics = [], [], []
    for k in range(n):
        ox, oy = float(rng.integers(-40, 40)) * 4.0, float(rng.integers(-40, 40)) * 4.0
        yaw = float(rng.choice([0.0, math.pi / 2, math.pi, -math.pi / 2]))
        v = float(rng.choice([0.0, 0.5, 1.0, 2.0]))
        cls = CLASSES[k % len(CLASSES)]
        hazards.append(Hazard(ox, oy, yaw, v, 0.0, 0.0, cls))  # a single point
        ux, uy = round(math.cos(yaw)), round(math.sin(yaw))
        L = 3.0 * v
        for eps in (0.0, 2.0**-40, -(2.0**-40)):
            r = 2.0 + eps
            for along in (0.0, 0.5 * L, L):  # beside the probe
                anchors.append((ox + along * ux - r * uy, oy + along * uy + r * ux))
            anchors.append((ox + (L + r) * ux, oy + (L + r) * uy))  # past its end
            anchors.append((ox - r * ux, oy - r * uy))  # behind its start
        sx, sy = ox + 0.25, oy + 50.0
        typ = STATIC_TYPES[k % len(STATIC_TYPES)]
        statics.append(StaticFactor(typ, np.array([[sx, sy]])))
        statics.append(StaticFactor(typ, np.array([[sx + 10.0, sy], [sx + 20.0, sy]])))
        for eps in (0.0, 2.0**-40, -(2.0**-40)):
            anchors += [(sx + 1.0 + eps, sy), (sx, sy - 1.0 - eps), (sx + 15.0, sy + 1.0 + eps), (sx + 21.0 + eps, sy)]
    return np.array(anchors), hazards, statics


@pytest.mark.parametrize("profile", ["paper", "monotone"])
def test_boundaries_equal_the_reference(profile):
    anchors, hazards, statics = boundary_scene(np.random.default_rng(1))
    cfg = RiskConfig(profile=profile)
    _, ref = assert_same(anchors, hazards, statics, cfg)
    assert np.unique(np.round(ref, 6)).size > 5


def test_boundary_rules_by_hand():
    """A pedestrian at rest at the origin: 2.0 m counts, a hair more does not; a cone
    exactly 1.0 m away does not count, a hair less does (Algorithm 1's <= and <)."""
    hz = [Hazard(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, "pedestrian")]
    cone = [StaticFactor("cone", np.array([[10.0, 0.0]]))]
    anchors = np.array([[2.0, 0.0], [2.0 + 2.0**-40, 0.0], [11.0, 0.0], [11.0 - 2.0**-40, 0.0]])
    risk, _ = fast(anchors, hz, cone, RiskConfig())
    np.testing.assert_allclose(risk, [0.5, 0.0, 0.0, 0.8])
    ref, _ = oracle(anchors, hz, cone, RiskConfig())
    np.testing.assert_allclose(ref, [0.5, 0.0, 0.0, 0.8])


def test_the_built_in_site_equals_the_reference():
    site = build_site(SiteParams("x1", 31.23, 121.47))
    rng = np.random.default_rng(8)
    hazards = [Hazard(*rng.uniform(-40, 40, 2), float(rng.uniform(-3, 3)), float(rng.choice(SPEEDS)),
                      *SIZES[c], c) for c in CLASSES * 2]
    risk, _ = assert_same(site.anchors, hazards, site.static, RiskConfig())
    assert (risk > 0).sum() > 100


def test_reference_numbers_by_hand():
    """The oracle itself against numbers worked out on paper."""
    car = Hazard(0.0, 0.0, 0.0, 2.0, 0.0, 0.0, "car")  # one point, probe (0,0)->(6,0)
    r, e = reference_risk([(3.0, 1.0), (7.9, 0.0), (8.1, 0.0)], [car], [],
                          class_weights=DEFAULT_CLASS_WEIGHTS, static_weights=DEFAULT_STATIC_WEIGHTS)
    d = math.hypot(3.0, 1.0)
    assert r[0] == pytest.approx(0.8 * poly(d / 2.01)) and e[0] == pytest.approx(d / 2.01)
    assert r[1] == pytest.approx(0.8 * 0.5)  # ETA 7.9 / 2.01 = 3.93 s > 3
    assert r[2] == 0.0 and e[2] == math.inf


coord = st.floats(-12.0, 12.0, allow_nan=False)
hazard_st = st.builds(Hazard, coord, coord, st.floats(-math.pi, math.pi), st.sampled_from(SPEEDS),
                      st.sampled_from([0.0, 0.6, 1.8, 4.5, 10.0]), st.sampled_from([0.0, 0.6, 1.8, 2.5]),
                      st.sampled_from(CLASSES))
static_st = st.builds(StaticFactor, st.sampled_from(STATIC_TYPES),
                      st.lists(st.tuples(coord, coord), min_size=1, max_size=4).map(np.array))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(anchors=st.lists(st.tuples(coord, coord), min_size=1, max_size=40),
       hazards=st.lists(hazard_st, max_size=6), statics=st.lists(static_st, max_size=4),
       profile=st.sampled_from(["paper", "monotone"]))
def test_hypothesis_scenes_equal_the_reference(anchors, hazards, statics, profile):
    assert_same(np.array(anchors, dtype=float), hazards, statics, RiskConfig(profile=profile))
