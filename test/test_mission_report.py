"""The mission report's own arithmetic, against plain closed forms (no DDS)."""

import math

import numpy as np

from pip_rover_sim.mission_report import _squares_to_segments, cross_track


def _distance_to_polyline(p, path):
    """The point's distance to the nearest of the polyline's segments, one at a time."""
    best = math.inf
    for (ax, ay), (bx, by) in zip(path[:-1], path[1:], strict=True):
        dx, dy = bx - ax, by - ay
        t = 0.0 if dx == dy == 0.0 else ((p[0] - ax) * dx + (p[1] - ay) * dy) / (dx * dx + dy * dy)
        t = min(max(t, 0.0), 1.0)
        best = min(best, math.hypot(p[0] - (ax + t * dx), p[1] - (ay + t * dy)))
    return best


def test_cross_track_is_each_points_distance_to_the_nearest_segment():
    rng = np.random.default_rng(3)
    path = np.cumsum(rng.normal(size=(60, 2)), axis=0)
    path[10] = path[9]                           # a segment of length 0: a point
    points = rng.normal(size=(1100, 2)) * 4      # more than one block of 512
    got = cross_track(points, path)
    want = [_distance_to_polyline(p, path) for p in points]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert cross_track(path, path).max() == 0.0  # on the path: 0 exactly


def test_cross_track_measures_only_the_segments_that_can_be_nearest_and_misses_none():
    """The segments near each point give the least of every segment's distance, to the
    bit: against all pairs' same arithmetic, near the path, far from it (where most
    segments are candidates) and with a segment of length 0."""
    rng = np.random.default_rng(8)
    path = np.cumsum(rng.normal(size=(300, 2)) * [0.05, 0.01], axis=0)
    path[40] = path[39]
    ax, ay = path[:-1, 0], path[:-1, 1]
    bx, by = path[1:, 0] - ax, path[1:, 1] - ay
    denom = np.maximum(bx * bx + by * by, 1e-300)
    for spread in (0.001, 0.1, 10.0, 1e4):
        points = path[rng.integers(0, 300, 700)] + rng.normal(size=(700, 2)) * spread
        of, seg = np.divmod(np.arange(700 * 299), 299)
        every = _squares_to_segments(points, of, seg, ax, ay, bx, by, denom).reshape(700, 299)
        assert np.array_equal(cross_track(points, path), np.sqrt(every.min(axis=1))), spread
