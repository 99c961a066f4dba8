"""The path the equalised wheels are expected to drive, and the plan trimmed for their lag.

Pure numpy/scipy (no rclpy).  The error is taken against the pose the equalised
wheels are expected to produce: the references the tracker sends through
``G_slow``, then the exact arcs (:class:`ExpectedPath`).  So the feedback acts only
on what the model does not predict, and not on the loops' known lag.  The references
lead the plan by the slower loop's mean delay (:func:`led_samples`), so the lagging
wheels drive the plan about on time.  What lag is left carries the rover further along
the line at the S-curves, and the lead's build-up skips a little of the start ramp:
:func:`lag_trimmed_plan` shortens or lengthens the final straight so that the expected
path ends at the goal.

Why hand-written: no library predicts a differential drive over identified wheel
loops; the filtering is ``scipy.signal.lfilter``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Callable

import numpy as np
import scipy.signal
from numpy.typing import NDArray

from pip_rover_common.kinematics import (
    DriveGeometry,
    Pose2D,
    body_velocity,
    integrate_poses,
    wrap_angle,
)

from .planner import Plan
from .wheel_loops import WheelLoop


# --- the references' lead on the plan ---------------------------------------------------------
def straight_samples(plan: Plan) -> NDArray[np.bool_]:
    """Per sample of ``plan``, whether it drives straight (both wheel references equal):
    the samples a lead may skip without losing a turn."""
    return plan.omega_left == plan.omega_right


def led_samples(plan: Plan, preview: int, ticks: int) -> NDArray[np.int64]:
    """The plan's sample whose references each of ``ticks`` ticks sends: up to ``preview``
    samples ahead (the slower wheel loop's mean delay), so that the lagging wheels drive
    the plan about on time rather than a lagged copy of it; past the plan's end, its
    last sample (at rest).

    Every plan starts without a lead (its first references are its sample 0's, so a
    replan's continue the old plan's), and the lead grows by one sample a tick, up to
    ``preview``, by skipping samples on straights only.  A skipped sample's turn would
    be lost from the heading; a skipped straight sample only moves the rover along
    sooner, and the expected path, made from the same references, knows it."""
    n = plan.t.size
    straight = straight_samples(plan)
    out = np.empty(ticks, dtype=np.int64)
    j, ahead, k = 0, 0, 0
    while k < ticks and ahead < preview and j < n - 1:        # the lead's build-up
        out[k] = j
        j, k = j + 1, k + 1
        if straight[j] and j < n - 1:
            j, ahead = j + 1, ahead + 1
    out[k:] = np.minimum(np.arange(j, j + ticks - k), n - 1)  # then one sample a tick
    return out


# --- the expected motion of a plan ------------------------------------------------------------
@dataclass(frozen=True)
class ExpectedPath:
    """The plan as the equalised wheels are expected to drive it, per sample from the plan's
    tick 0: wheel speeds (``target`` loop applied to the references the tracker sends, up
    to ``preview`` samples ahead of the plan (:func:`led_samples`), started in the steady
    state of ``initial``), body speed and poses (exact arcs of the trapezoid, as the plant
    and the odometry integrate)."""

    omega_left: NDArray[np.float64]
    omega_right: NDArray[np.float64]
    v: NDArray[np.float64]
    poses: NDArray[np.float64]
    sample_time_s: float
    preview: int = 0                    # the references' lead it was made with

    @cached_property
    def _lists(self) -> tuple[list, list]:
        """The poses and speeds as lists of Python floats, for :meth:`at` (a sample a tick:
        a list's items and a float's arithmetic cost a fraction of numpy's scalars'), made
        when first asked (a lag-trimmed plan's trial paths never are)."""
        return self.poses.tolist(), self.v.tolist()

    @classmethod
    def of(cls, plan: Plan, target: WheelLoop, geometry: DriveGeometry,
           initial: tuple[float, float] = (0.0, 0.0), preview: int = 0) -> 'ExpectedPath':
        settle = target.settling_samples(band=1e-4)
        led = led_samples(plan, preview, plan.t.size + settle + 1)
        refs = {}
        for side, r, r0 in (('left', plan.omega_left, initial[0]),
                            ('right', plan.omega_right, initial[1])):
            x = r[led]
            zi = scipy.signal.lfilter_zi(target.num, target.den) * r0
            refs[side], _ = scipy.signal.lfilter(target.num, target.den, x, zi=zi)
        wl, wr = refs['left'], refs['right']
        T = plan.t[1] - plan.t[0] if plan.t.size > 1 else target.sample_time_s
        # advance_wheels over each sample: the interval means' twist, then the exact arc.
        v, w = body_velocity(0.5 * (wl[:-1] + wl[1:]), 0.5 * (wr[:-1] + wr[1:]), geometry)
        poses = integrate_poses(plan.start, v, w, float(T))
        speed = body_velocity(wl, wr, geometry)[0]
        return cls(omega_left=wl, omega_right=wr, v=speed, poses=poses, sample_time_s=float(T),
                   preview=preview)

    @property
    def samples(self) -> int:
        return int(self.v.size)

    def at(self, j: float) -> tuple[Pose2D, float]:
        """Pose and speed at the (fractional) sample ``j``, linear between samples; before
        sample 0 (the pose a replan's first sample brings is one sample older than the
        plan) the rover drives into the plan along its start heading at its first speed."""
        rows, v = self._lists
        n = len(v)
        if j < 0.0:
            x, y, yaw = rows[0]
            back = j * v[0] * self.sample_time_s
            return Pose2D(x + back * math.cos(yaw), y + back * math.sin(yaw), yaw), v[0]
        j = min(j, n - 1.0)
        i = min(int(math.floor(j)), n - 2) if n > 1 else 0
        f = j - i if n > 1 else 0.0
        x0, y0, yaw0 = rows[i]
        i1 = min(i + 1, n - 1)
        x1, y1, yaw1 = rows[i1]
        yaw = yaw0 + f * wrap_angle(yaw1 - yaw0)
        return Pose2D(x0 + f * (x1 - x0), y0 + f * (y1 - y0), yaw), v[i] + f * (v[i1] - v[i])


def lag_trimmed_plan(make_plan: Callable[[float], Plan], goal: Pose2D, target: WheelLoop,
                     geometry: DriveGeometry, initial: tuple[float, float] = (0.0, 0.0),
                     iterations: int = 4, preview: int = 0,
                     untrimmed: Plan | None = None) -> tuple[Plan, ExpectedPath]:
    """The plan whose *expected* path ends at ``goal``, and that path.

    The wheel loops' lag acts on V and Omega alike, so it rounds the heading of every
    S-curve: the lateral offset is kept (the lag keeps the integral of the heading)
    but less of the path goes sideways, and the rover ends further along the line
    (10 cm for the paper's default mission and right wheel).  The references' lead
    (``preview``) takes most of that lag away, but its build-up skips every other
    sample of the start ramp, which the rover then never drives (0.36 m for the paper's
    right wheel), so there the trim comes out below 0: the plan runs 0.25 m past the
    goal.  ``make_plan(trim)`` plans with the final straight shortened by ``trim``; a
    few fixed-point steps on the along-line miss make it vanish.  ``untrimmed``: what
    ``make_plan(0.0)`` returns, if the caller has made it already (the first step's).
    """
    trim = 0.0
    c, s = math.cos(goal.yaw), math.sin(goal.yaw)
    for i in range(iterations):
        plan = untrimmed if i == 0 and untrimmed is not None else make_plan(trim)
        expected = ExpectedPath.of(plan, target, geometry, initial, preview)
        x, y, _ = expected.poses[-1]
        miss = c * (x - goal.x) + s * (y - goal.y)
        if abs(miss) < 1e-5:
            break
        trim += miss
    return plan, expected
