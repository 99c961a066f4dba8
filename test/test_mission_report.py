"""The mission report's own arithmetic, against plain closed forms (no DDS)."""

import math

import numpy as np

from pip_rover_sim.mission_report import cross_track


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
