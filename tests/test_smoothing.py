"""The planner's numpy Gaussian filter and spline give scipy's results."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import make_interp_spline as scipy_spline
from scipy.ndimage import gaussian_filter1d as scipy_gaussian

from cloud_agent import smoothing


def _way(rng, n):
    return np.cumsum(rng.normal(size=(n, 2)) * rng.uniform(0.1, 5.0), axis=0)


@pytest.mark.parametrize("sigma", [0.3, 0.5, 1.0, 1.5, 2.0, 3.7])
def test_gaussian_filter_is_scipys_to_the_bit(sigma):
    rng = np.random.default_rng(int(sigma * 10))
    for n in (2, 3, 5, 8, 20, 57):
        way = _way(rng, n)
        np.testing.assert_array_equal(smoothing.gaussian_filter1d(way, sigma, axis=0, mode="nearest"),
                                      scipy_gaussian(way, sigma, axis=0, mode="nearest"))


@pytest.mark.parametrize("n", [2, 3, 4, 5, 9, 40])
def test_spline_is_scipys(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        y = _way(rng, n)
        t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.05, 3.0, size=n - 1))])
        k = min(3, n - 1)
        bc = "natural" if k == 3 else None
        ours, ref = smoothing.make_interp_spline(t, y, k=k, bc_type=bc), scipy_spline(t, y, k=k, bc_type=bc)
        s = np.append(np.arange(0.0, t[-1], 0.3), t[-1])
        for nu in range(3 if k > 1 else 2):
            want = ref(s, nu=nu)
            np.testing.assert_allclose(ours(s, nu=nu), want, rtol=0, atol=1e-11 * (1.0 + np.abs(want).max()))


def test_spline_refuses_what_it_does_not_implement():
    t, y = np.arange(5.0), np.zeros((5, 2))
    with pytest.raises(ValueError):
        smoothing.make_interp_spline(t, y, k=3, bc_type=None)
    with pytest.raises(ValueError):
        smoothing.make_interp_spline(np.array([0.0, 1.0, 1.0, 2.0]), np.zeros((4, 2)), k=3, bc_type="natural")
    with pytest.raises(ValueError):
        smoothing.gaussian_filter1d(y, 1.0, mode="reflect")


@pytest.mark.parametrize("way", [[[0.0, 0.0], [3.7, -1.2]], [[5.0, 5.0], [5.0, 5.3]], [[-2.0, 1.0], [-40.0, 9.5]]])
def test_a_two_point_path_is_the_line_spline_itself(way):
    """smooth_path takes a straight line without the spline: the same points, to the bit, as
    the degree-1 spline evaluated at the same arc lengths, and no curvature."""
    from cloud_agent.planner import smooth_path

    way = np.array(way)
    pts, curvature = smooth_path(way, 1.0, 0.5)
    length = float(np.sqrt(((way[1] - way[0]) ** 2).sum()))
    s = np.arange(0.0, length, 0.5)
    s = np.concatenate([s[length - s > 1e-6 * 0.5], [length]])
    want = smoothing.make_interp_spline(np.array([0.0, length]), way, k=1)(s)
    want[0], want[-1] = way[0], way[-1]
    assert np.array_equal(pts, want) and not curvature.any()
