"""WGS84 <-> site metres (common/geo.py), checked against pyproj.Geod geodesics and
hand-written angle conversions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pyproj import Geod

from common.errors import ConfigError
from common.geo import LocalFrame, heading_to_yaw, wrap_angle, yaw_to_heading

GEOD = Geod(ellps="WGS84")

ORIGINS = [
    (31.2304, 121.4737),    # the built-in site (Shanghai)
    (-33.8688, 151.2093),   # southern hemisphere
    (40.7128, -74.0060),    # western hemisphere
    (-22.9068, -43.1729),   # south-west
    (0.0, 0.0),
    (64.1466, -21.9426),    # high latitude
    (-41.2865, 179.9990),   # next to the antimeridian
]

# a 1 km site: -500..500 m in both axes
_g = np.linspace(-500.0, 500.0, 11)
GX, GY = (a.ravel() for a in np.meshgrid(_g, _g))


@pytest.mark.parametrize("lat0,lon0", ORIGINS)
def test_local_wgs84_local_round_trip(lat0, lon0):
    fr = LocalFrame(lat0, lon0)
    lat, lon = fr.to_wgs84(GX, GY)
    x, y = fr.to_local(lat, lon)
    err = np.hypot(np.asarray(x) - GX, np.asarray(y) - GY)
    assert err.max() < 0.01


@pytest.mark.parametrize("lat0,lon0", ORIGINS)
def test_wgs84_local_wgs84_round_trip(lat0, lon0):
    fr = LocalFrame(lat0, lon0)
    # WGS84 points spread over ~1 km around the origin, laid out with Geod (not the frame)
    az = np.degrees(np.arctan2(GX, GY))
    dist = np.hypot(GX, GY)
    lon, lat, _ = GEOD.fwd(np.full_like(dist, lon0), np.full_like(dist, lat0), az, dist)
    x, y = fr.to_local(lat, lon)
    lat2, lon2 = fr.to_wgs84(x, y)
    _, _, d = GEOD.inv(lon, lat, np.asarray(lon2), np.asarray(lat2))
    assert np.max(d) < 0.01


@pytest.mark.parametrize("lat0,lon0", ORIGINS)
def test_origin_maps_to_zero(lat0, lon0):
    fr = LocalFrame(lat0, lon0)
    x, y = fr.to_local(lat0, lon0)
    assert abs(x) < 1e-6 and abs(y) < 1e-6


@pytest.mark.parametrize("lat0,lon0", ORIGINS)
def test_100m_east_and_north(lat0, lon0):
    fr = LocalFrame(lat0, lon0)
    lat, lon = fr.to_wgs84(100.0, 0.0)
    az, _, d = GEOD.inv(lon0, lat0, lon, lat)
    assert d == pytest.approx(100.0, abs=1e-3)
    assert az == pytest.approx(90.0, abs=1e-3)
    lat, lon = fr.to_wgs84(0.0, 100.0)
    az, _, d = GEOD.inv(lon0, lat0, lon, lat)
    assert d == pytest.approx(100.0, abs=1e-3)
    assert az == pytest.approx(0.0, abs=1e-3)
    lat, lon = fr.to_wgs84(-100.0, -100.0)
    az, _, d = GEOD.inv(lon0, lat0, lon, lat)
    assert d == pytest.approx(100.0 * math.sqrt(2), abs=2e-3)
    assert az == pytest.approx(-135.0, abs=0.01)


def test_geodesic_from_origin_lands_at_local_point():
    lat0, lon0 = ORIGINS[0]
    fr = LocalFrame(lat0, lon0)
    lon, lat, _ = GEOD.fwd(lon0, lat0, 90.0, 250.0)  # 250 m due east
    x, y = fr.to_local(lat, lon)
    assert x == pytest.approx(250.0, abs=2e-3)
    assert abs(y) < 0.01  # a geodesic curves off the parallel by only millimetres here


@pytest.mark.parametrize("lat0,lon0", ORIGINS[:4])
def test_local_distances_match_geodesics(lat0, lon0):
    fr = LocalFrame(lat0, lon0)
    rng = np.random.default_rng(1)
    a = rng.uniform(-500, 500, size=(50, 2))
    b = rng.uniform(-500, 500, size=(50, 2))
    la, oa = fr.to_wgs84(a[:, 0], a[:, 1])
    lb, ob = fr.to_wgs84(b[:, 0], b[:, 1])
    _, _, d = GEOD.inv(np.asarray(oa), np.asarray(la), np.asarray(ob), np.asarray(lb))
    np.testing.assert_allclose(d, np.linalg.norm(a - b, axis=1), atol=5e-3)


def test_scalar_and_array_inputs_agree():
    fr = LocalFrame(*ORIGINS[0])
    lat, lon = fr.to_wgs84(np.array([12.5, -40.0]), np.array([3.0, 99.0]))
    lat1, lon1 = fr.to_wgs84(-40.0, 99.0)
    assert float(lat[1]) == pytest.approx(lat1, abs=1e-12)
    assert float(lon[1]) == pytest.approx(lon1, abs=1e-12)


@pytest.mark.parametrize("lat0, lon0", ORIGINS)
def test_pipelines_give_what_from_crs_gives(lat0, lon0):
    """The frame builds its transformers from explicit PROJ pipelines (fast to make);
    they must give the same floats as the CRS-to-CRS transformers PROJ would choose."""
    from pyproj import CRS, Transformer

    local = CRS.from_proj4(f"+proj=tmerc +lat_0={lat0!r} +lon_0={lon0!r} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m")
    fwd = Transformer.from_crs(CRS.from_epsg(4326), local, always_xy=True)
    inv = Transformer.from_crs(local, CRS.from_epsg(4326), always_xy=True)
    rng = np.random.default_rng(3)
    lat, lon = lat0 + rng.uniform(-0.02, 0.02, 500), lon0 + rng.uniform(-0.02, 0.02, 500)
    x, y = rng.uniform(-2000.0, 2000.0, 500), rng.uniform(-2000.0, 2000.0, 500)
    frame = LocalFrame(lat0, lon0)
    assert np.array_equal(np.array(frame.to_local(lat, lon)), np.array(fwd.transform(lon, lat)))
    assert np.array_equal(np.array(frame.to_wgs84(x, y)), np.array(inv.transform(x, y))[::-1])


# --------------------------------------------------------------------------- headings
@pytest.mark.parametrize("heading,yaw", [(0.0, math.pi / 2), (90.0, 0.0), (180.0, -math.pi / 2),
                                         (270.0, -math.pi), (45.0, math.pi / 4), (200.0, math.radians(-110.0))])
def test_heading_to_yaw(heading, yaw):
    got = heading_to_yaw(heading)
    assert float(wrap_angle(got - yaw)) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("yaw,heading", [(math.pi / 2, 0.0), (0.0, 90.0), (-math.pi / 2, 180.0), (math.pi, 270.0),
                                         (-math.pi, 270.0), (3 * math.pi, 270.0), (-5 * math.pi / 2, 180.0),
                                         (math.pi / 4, 45.0), (2 * math.pi + 0.0, 90.0), (math.radians(100.0), 350.0)])
def test_yaw_to_heading(yaw, heading):
    assert yaw_to_heading(yaw) == pytest.approx(heading, abs=1e-9)


def test_yaw_to_heading_wraps_into_0_360():
    rng = np.random.default_rng(3)
    yaws = list(rng.uniform(-20, 20, 2000)) + [math.pi / 2 + k * 1e-16 for k in range(-50, 50)]
    yaws += [math.pi / 2 + 2 * math.pi * k for k in range(-5, 6)]
    for yaw in yaws:
        h = yaw_to_heading(yaw)
        assert 0.0 <= h < 360.0, (yaw, h)
        # the same direction as the yaw, by unit vectors (east = sin h, north = cos h)
        assert math.sin(math.radians(h)) == pytest.approx(math.cos(yaw), abs=1e-9)
        assert math.cos(math.radians(h)) == pytest.approx(math.sin(yaw), abs=1e-9)


def test_heading_yaw_round_trip():
    for h in np.linspace(0.0, 359.9, 500):
        assert yaw_to_heading(heading_to_yaw(float(h))) == pytest.approx(float(h), abs=1e-9)


def test_wrap_angle_range():
    a = np.linspace(-20, 20, 1001)
    w = wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi + 1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)


# --------------------------------------------------------------------------- bad origins
@pytest.mark.parametrize("lat0,lon0", [(91.0, 0.0), (-90.0, 0.0), (89.0, 10.0), (0.0, 180.5), (0.0, -181.0),
                                       (math.nan, 0.0), (0.0, math.nan), (math.inf, 0.0)])
def test_invalid_origin(lat0, lon0):
    with pytest.raises(ConfigError):
        LocalFrame(lat0, lon0)


def test_wrap_angle_documented_interval():
    assert float(wrap_angle(math.pi)) == pytest.approx(-math.pi)
    assert float(wrap_angle(-math.pi)) == pytest.approx(-math.pi)
    assert float(wrap_angle(3 * math.pi / 2)) == pytest.approx(-math.pi / 2)


# --------------------------------------------------------------------------- lazy transformers
def test_a_lazy_frames_transformers_come_at_its_first_conversion_in_a_fresh_interpreter():
    """A lazy frame is made without pyproj (an agent's start does not wait for its import);
    the first conversion brings it in, and gives what a frame made at once gives."""
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys; from common.geo import LocalFrame; f = LocalFrame(31.2304, 121.4737, lazy=True); "
            "print('pyproj' in sys.modules, end=' '); xy = f.to_local(31.231, 121.474); "
            "print('pyproj' in sys.modules, xy == LocalFrame(31.2304, 121.4737).to_local(31.231, 121.474))")
    res = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1], capture_output=True,
                         text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["False", "True", "True"]


def test_warm_in_background_makes_the_transformers_of_the_frame():
    assert "_fwd" in vars(LocalFrame(*ORIGINS[1]))  # not lazy: made at once
    fr = LocalFrame(*ORIGINS[1], lazy=True)
    assert "_fwd" not in vars(fr)
    fr.warm_in_background().join(60)
    assert {"_fwd", "_inv", "_recent"} <= set(vars(fr))
    cold = LocalFrame(*ORIGINS[1])
    assert fr.to_wgs84(12.5, -40.0) == cold.to_wgs84(12.5, -40.0)
    assert fr.to_local(-33.87, 151.21) == cold.to_local(-33.87, 151.21)


def test_a_frame_without_its_origin_has_no_transformers():
    """What __getattr__ makes is only the transformers, and only of a frame with its origin
    (a copy being unpickled has none yet); anything else missing is an AttributeError."""
    fr = LocalFrame.__new__(LocalFrame)
    with pytest.raises(AttributeError):
        fr._fwd  # noqa: B018
    with pytest.raises(AttributeError, match="nothing"):
        LocalFrame(*ORIGINS[0]).nothing  # noqa: B018
