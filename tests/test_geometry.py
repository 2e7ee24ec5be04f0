"""Plane geometry (common/geometry.py): the batched forms against the one-at-a-time ones."""

from __future__ import annotations

import numpy as np
import pytest

from common.geometry import Polyline, box_corners, boxes_corners, convex_distances, polygon_distance


def _lines(rng):
    yield Polyline([[3.0, 4.0]])  # a single point
    yield Polyline([[0.0, 0.0], [10.0, 0.0]])
    yield Polyline([[0.0, 0.0], [0.0, 0.0], [5.0, 5.0], [5.0, 5.0], [9.0, 1.0]])  # duplicates removed
    for m in (3, 9, 17, 40, 230):
        yield Polyline(rng.uniform(-20, 20, (m, 2)))  # zig-zags: many near ties
        yield Polyline(np.cumsum(rng.uniform(-1.0, 1.5, (m, 2)), axis=0))  # a path-like walk


def test_project_many_equals_project_point_by_point():
    rng = np.random.default_rng(4)
    for line in _lines(rng):
        for n in (1, 5, 60, 400):
            pts = rng.uniform(-30, 30, (n, 2))
            pts[: min(n, len(line.xy))] = line.xy[: min(n, len(line.xy))]  # on vertices: equal distances
            s, lat = line.project_many(pts)
            ref = np.array([line.project(p) for p in pts])
            assert s.shape == lat.shape == (n,)
            assert np.array_equal(s, ref[:, 0]) and np.array_equal(lat, ref[:, 1]), (len(line.xy), n)


def test_project_many_of_no_points():
    s, lat = Polyline([[0, 0], [1, 0]]).project_many(np.zeros((0, 2)))
    assert s.shape == lat.shape == (0,)


def test_boxes_corners_equal_box_corners():
    rng = np.random.default_rng(5)
    b = rng.uniform([-50, -50, -4, 0.2, 0.2], [50, 50, 4, 12, 4], (200, 5))
    many = boxes_corners(*b.T)
    assert many.shape == (200, 4, 2)
    for row, got in zip(b, many):
        assert np.allclose(got, box_corners(*row), rtol=0, atol=1e-12)
    assert np.allclose(boxes_corners(*b[0]), box_corners(*b[0]), rtol=0, atol=1e-12)


def test_convex_distances_equal_polygon_distance_over_random_boxes():
    rng = np.random.default_rng(6)
    lo, hi = [-6, -6, -4, 0.2, 0.2], [6, 6, 4, 8, 3]
    a, b = rng.uniform(lo, hi, (3000, 5)), rng.uniform(lo, hi, (3000, 5))
    got = convex_distances(boxes_corners(*a.T), boxes_corners(*b.T))
    ref = np.array([polygon_distance(box_corners(*p), box_corners(*q)) for p, q in zip(a, b)])
    assert (ref == 0).sum() > 300 and (ref > 0).sum() > 300  # both kinds well represented
    assert np.array_equal(got == 0, ref == 0)
    assert np.abs(got - ref).max() < 1e-9


@pytest.mark.parametrize("dx, gap", [(3.0, 1.0), (2.0, 0.0), (1.0, 0.0), (0.0, 0.0), (-5.5, 3.5)])
def test_convex_distances_of_one_box_against_many(dx, gap):
    me = box_corners(0.0, 0.0, 0.0, 2.0, 2.0)  # x -1..1
    others = boxes_corners(np.array([dx, 0.0]), np.array([0.0, 50.0]), 0.0, 2.0, 2.0)
    d = convex_distances(me, others)
    assert d[0] == pytest.approx(gap, abs=1e-12) and d[1] == pytest.approx(48.0)


def test_near_keeps_every_point_within_the_distance():
    rng = np.random.default_rng(7)
    for line in _lines(rng):
        pts = rng.uniform(-30, 30, (500, 2))
        _, lat = line.project_many(pts)
        for dist in (0.5, 1.3, 4.0):
            near = line.near(pts, dist)
            assert near[np.abs(lat) <= dist].all()  # never drops a point that is within
            if len(line.xy) == 1:
                assert np.array_equal(near, np.abs(lat) <= dist)
        assert line.near(pts, 1.0).sum() < len(pts)  # and does drop some


def test_point_and_yaw_along_a_line():
    line = Polyline([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]])
    assert line.length == 7.0
    for s, xy, yaw in ((-1.0, (0, 0), 0.0), (2.0, (2, 0), 0.0), (4.0, (4, 0), np.pi / 2), (5.5, (4, 1.5), np.pi / 2),
                       (9.0, (4, 3), np.pi / 2)):
        assert np.allclose(line.point_at(s), xy) and line.yaw_at(s) == pytest.approx(yaw)
    assert not line.xy.flags.writeable  # what is derived from it is cached


def test_polyline_arc_lengths_are_numpys_norms():
    """Polyline keeps the points numpy's norm keeps and sums its norms' floats, over random lines
    with repeated points (dropped), near-repeats either side of the threshold, float32 paths (a
    PlannedPath's) and lines of every scale."""
    rng = np.random.default_rng(5)
    for k in range(400):
        m = int(rng.integers(1, 60))
        pts = rng.standard_normal((m, 2)) * 10.0 ** rng.integers(-4, 5)
        if k % 2:
            pts = pts.astype(np.float32).astype(np.float64)
        if m > 2 and k % 3 == 0:  # repeats and near-repeats
            i = rng.integers(1, m, size=m // 3)
            pts[i] = pts[i - 1] + rng.choice([0.0, 5e-10, 2e-9], size=(len(i), 1))
        keep = np.ones(m, dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9
        xy = pts[keep]
        want = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        line = Polyline(pts)
        assert np.array_equal(line.xy, xy) and np.array_equal(line.s, want) and line.length == float(want[-1])
        assert not np.shares_memory(line.xy, pts)  # its own copy: the caller's array stays writable
