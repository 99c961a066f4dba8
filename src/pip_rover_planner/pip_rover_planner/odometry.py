"""Wheel odometry: the forward kinematics of eqs. (3)-(4) integrated along exact arcs.

Pure numpy (no rclpy).  Between two samples the wheel speeds are taken at
their interval mean (trapezoid) and the pose moves along the arc of that
(V, Omega), which is exact for a constant twist, not an Euler step.  The
pose covariance is propagated from a per-wheel speed noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pip_rover_common import validate as v
from pip_rover_common.params import SAMPLE_RATE_HZ, Param, check, setting, shared
from pip_rover_common.kinematics import DriveGeometry, Pose2D, body_velocity, integrate_pose

#: The per-wheel speed noise the covariances assume (the odometry's and the fusion's).
WHEEL_SPEED_NOISE = Param('wheel_speed_noise_std_rad_s', 0.05, 'per-wheel speed noise '
                          'standard deviation, for the covariance', (0.0, 100.0), fixed=True,
                          unit='rad/s')
#: Variance given to the directions a planar differential drive cannot move in.
PLANAR_VARIANCE = 1e-9


@dataclass(frozen=True)
class OdometryConfig:
    geometry: DriveGeometry = field(default_factory=DriveGeometry)
    wheel_speed_noise_std_rad_s: float = shared(WHEEL_SPEED_NOISE)
    max_dt_s: float = 1.0
    reject_wheel_speed_rad_s: float = setting(
        20.0, 'a wheel speed beyond this (no motor turns so fast: a corrupt reading) is '
        'rejected and counted', unit='rad/s', range=(0.01, 1e4), fixed=True)
    sample_time_s: float = 1.0 / SAMPLE_RATE_HZ.default   # gaps are counted against it

    def __post_init__(self) -> None:
        check(self)
        v.real_scalar('sample_time_s', self.sample_time_s, positive=True)
        v.real_scalar('max_dt_s', self.max_dt_s, positive=True)


class OdometryIntegrator:
    """Integrates wheel-speed samples into a pose with covariance."""

    def __init__(self, config: OdometryConfig, pose: Pose2D | None = None) -> None:
        self.config = config
        self.reset(pose or Pose2D())

    def reset(self, pose: Pose2D | None = None) -> None:
        self.pose = pose or Pose2D()
        self.P = np.zeros((3, 3))            # x, y, yaw
        self.v = 0.0
        self.w = 0.0
        self.distance_m = 0.0
        self._last: tuple[float, float, float] | None = None
        self.skipped = 0
        self.rejected = 0
        self.missed = 0                      # samples missing between two that came

    def twist_variance(self) -> tuple[float, float]:
        """(var V, var Omega) from the per-wheel speed noise."""
        r, H = self.config.geometry.wheel_radius_m, self.config.geometry.track_m
        s2 = self.config.wheel_speed_noise_std_rad_s ** 2
        return r * r * s2 / 2.0, 2.0 * r * r * s2 / (H * H)

    def update(self, omega_l: float, omega_r: float, t_s: float) -> Pose2D:
        """Add the sample taken at ``t_s``; the first sample (and any after a gap) only starts.

        A sample that is not finite, or whose speed is beyond ``reject_wheel_speed_rad_s``
        (no motor turns that fast: a corrupt reading), is counted in ``rejected`` and
        left out: the next good one integrates from the last good one, or, after more
        than ``max_dt_s`` or out of order, starts afresh (counted in ``skipped``).  Samples
        missing between two that came (a spacing of more than 1.5 sample times) are
        counted in ``missed``: the pose is integrated across the gap from its two ends'
        speeds, which is all there is, and so less sure than it says.
        """
        top = self.config.reject_wheel_speed_rad_s
        if not (math.isfinite(omega_l) and math.isfinite(omega_r) and math.isfinite(t_s)
                and abs(omega_l) <= top and abs(omega_r) <= top):
            self.rejected += 1
            return self.pose
        g = self.config.geometry
        if self._last is not None:
            t0, wl0, wr0 = self._last
            dt = t_s - t0
            if dt <= 0 or dt > self.config.max_dt_s:
                self.skipped += 1          # out of order or a gap: restart from here
            else:
                T = self.config.sample_time_s
                if dt > 1.5 * T:
                    self.missed += int(round(dt / T)) - 1
                v, w = body_velocity(0.5 * (wl0 + omega_l), 0.5 * (wr0 + omega_r), g)
                yaw = self.pose.yaw
                self.pose = integrate_pose(self.pose, v, w, dt)
                self.distance_m += abs(v) * dt
                ds = v * dt
                F = np.array([[1.0, 0.0, -ds * math.sin(yaw)], [0.0, 1.0, ds * math.cos(yaw)],
                              [0.0, 0.0, 1.0]])
                G = np.array([[dt * math.cos(yaw), 0.0], [dt * math.sin(yaw), 0.0], [0.0, dt]])
                self.P = F @ self.P @ F.T + G @ np.diag(self.twist_variance()) @ G.T
        self.v, self.w = body_velocity(omega_l, omega_r, g)
        self._last = (t_s, omega_l, omega_r)
        return self.pose

    def pose_covariance(self) -> NDArray[np.float64]:
        """Row-major 6x6 of (x, y, z, roll, pitch, yaw), as nav_msgs/Odometry wants it."""
        C = np.diag([0.0, 0.0, PLANAR_VARIANCE, PLANAR_VARIANCE, PLANAR_VARIANCE, 0.0])
        idx = [0, 1, 5]
        for i, a in enumerate(idx):
            for j, b in enumerate(idx):
                C[a, b] = self.P[i, j]
        return C.ravel()

    def twist_covariance(self) -> NDArray[np.float64]:
        var_v, var_w = self.twist_variance()
        return np.diag([var_v, PLANAR_VARIANCE, PLANAR_VARIANCE, PLANAR_VARIANCE,
                        PLANAR_VARIANCE, var_w]).ravel()


class RestDetector:
    """Wheels that have had no drive for ``rest_after_s`` are at rest.

    A motor left at exactly 0 % decays to rest within its settling time, but its
    tachometer still reads noise (and bias), which odometry would integrate into a
    random walk of the pose of a rover that stands still.  So, with the drive each
    sample reports (JointState ``effort``: what the motors got over the period),
    a wheel whose drive has been exactly 0 for ``rest_after_s`` reads 0.  Nothing
    changes while there is drive, or without the drive reported.
    """

    def __init__(self, rest_after_s: float, sample_time_s: float) -> None:
        v.real_scalar('rest_after_s', rest_after_s, nonnegative=True)
        self.samples = int(math.ceil(rest_after_s / sample_time_s)) if rest_after_s > 0 else 0
        self._idle = [0, 0]
        self.rest_samples = 0

    def __call__(self, omega_l: float, omega_r: float,
                 drive: tuple[float, float] | None) -> tuple[float, float]:
        if not self.samples or drive is None:
            return omega_l, omega_r
        self._idle = [n + 1 if d == 0.0 else 0 for n, d in zip(self._idle, drive, strict=True)]
        if min(self._idle) >= self.samples:
            self.rest_samples += 1
            return 0.0, 0.0
        return omega_l, omega_r
