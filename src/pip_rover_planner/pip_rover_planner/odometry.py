"""Wheel odometry: the forward kinematics of eqs. (3)-(4) integrated along exact arcs.

Pure numpy (no rclpy).  Between two samples the wheel speeds are taken at
their interval mean (trapezoid) and the pose moves along the arc of that
(V, Omega), which is exact for a constant twist, not an Euler step.  The
pose covariance is propagated from a per-wheel speed noise, and considers how well
the geometry is known (``wheel_radius_std_rel``, ``track_std_rel``): a radius or a track
off by a fraction is an error no reading shows, which grows with the distance driven.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pip_rover_common import validate as v
from pip_rover_common.params import (SAMPLE_RATE_HZ, WHEEL_RADIUS_STD_REL, Param, check,
                                     setting, shared)
from pip_rover_common.kinematics import DriveGeometry, Pose2D, body_velocity, integrate_pose

#: The per-wheel speed noise the covariances assume (the odometry's and the fusion's).
WHEEL_SPEED_NOISE = Param('wheel_speed_noise_std_rad_s', 0.05, 'per-wheel speed noise '
                          'standard deviation the covariance takes until the wheel\'s '
                          'controller reports the noise it measures (wheel/<side>/closed_loop)',
                          (0.0, 100.0), fixed=True, unit='rad/s')
#: Variance given to the directions a planar differential drive cannot move in.
PLANAR_VARIANCE = 1e-9
#: Where (x, y, yaw)'s 3 x 3 block lies in nav_msgs' row-major 6 x 6 covariance of
#: (x, y, z, roll, pitch, yaw): rows and columns 0, 1 and 5, row by row.
PLANAR_INDEX = np.array([0, 1, 5, 6, 7, 11, 30, 31, 35])
_POSE_BASE = np.diag([0.0, 0.0, PLANAR_VARIANCE, PLANAR_VARIANCE, PLANAR_VARIANCE, 0.0]).ravel()
_TWIST_BASE = np.diag([0.0, *(PLANAR_VARIANCE,) * 4, 0.0]).ravel()


def planar_pose_covariance(P: ArrayLike) -> NDArray[np.float64]:
    """The row-major 6 x 6 covariance nav_msgs/Odometry wants of (x, y, z, roll, pitch,
    yaw), from the 3 x 3 of (x, y, yaw) at the top left of ``P``."""
    C = _POSE_BASE.copy()
    C[PLANAR_INDEX] = np.asarray(P, dtype=float)[:3, :3].ravel()
    return C


def planar_block(covariance: ArrayLike) -> NDArray[np.float64]:
    """The 3 x 3 of (x, y, yaw) in a row-major 6 x 6 pose covariance (a copy); ValueError
    for one that is not 36 values."""
    return np.asarray(covariance, dtype=float).reshape(36)[PLANAR_INDEX].reshape(3, 3)


#: A wheel's noise report applies this many samples after its stamp.  In the graph the
#: report (the controller's ClosedLoop) and the sim's next joint states reach odometry on
#: two topics from two writers, which DDS does not order: applied from the next sample, a
#: report that came late moved the covariance (and so the planner's margin) a sample
#: later in one run of many.  Ten samples is ten lock-step rounds of every node's
#: messages, which no report takes; the headless loop applies the same rule, so the two
#: agree to the byte.  Half a second matters little to a covariance that is scaled to
#: the first report anyway (:meth:`WheelNoise.take_rescale`).
NOISE_REPORT_DELAY_SAMPLES = 10


class WheelNoise:
    """Each wheel's speed noise (standard deviation, rad/s), as the covariances take it:
    ``default`` (``wheel_speed_noise_std_rad_s``) until the wheel's controller reports
    what it measures (``ClosedLoop.speed_noise_std_rad_s``), then that, from
    :data:`NOISE_REPORT_DELAY_SAMPLES` samples after the report's stamp on (so that the
    graph and the headless loop agree whichever of the report and a sample comes first).
    The odometry's integrator and its fusion share one.

    A wheel's first report measures the noise its samples had all along, so the
    integrator's covariance so far, which is proportional to ``sigma_L^2 + sigma_R^2``
    for a noise that does not change, is scaled to it (:meth:`take_rescale`): the pose is
    then as uncertain as the noise made it, not as the default said, from the first
    seconds on."""

    def __init__(self, default: float,
                 sample_time_s: float = 1.0 / SAMPLE_RATE_HZ.default) -> None:
        self.default = float(default)
        # A report stamped s applies to the samples after s + (delay - 1/2) T: the half
        # sample keeps the rule on the sample grid whatever the stamps' rounding.
        self._after_s = (NOISE_REPORT_DELAY_SAMPLES - 0.5) * float(sample_time_s)
        self._std = {'left': self.default, 'right': self.default}
        self._pending: list[tuple[float, str, float]] = []     # (from t, side, std)
        self._reported: set[str] = set()
        self._rescale = 1.0

    def report(self, side: str, std_rad_s: float, stamp_s: float) -> None:
        """``side``'s controller measures ``std_rad_s`` at its sample ``stamp_s`` (NaN:
        nothing measured yet, ignored)."""
        if side not in self._std:
            raise ValueError(f'side must be left or right, found {side!r}')
        if math.isfinite(std_rad_s) and std_rad_s >= 0.0:
            self._pending.append((float(stamp_s), side, float(std_rad_s)))

    def at(self, t_s: float) -> tuple[float, float]:
        """(left, right) for the sample at ``t_s``: the reports stamped at least
        :data:`NOISE_REPORT_DELAY_SAMPLES` samples before it apply."""
        if self._pending:
            keep = []
            for item in self._pending:
                if item[0] + self._after_s < t_s:
                    side, std = item[1], item[2]
                    if side not in self._reported:
                        self._reported.add(side)
                        old = sum(x * x for x in self._std.values())
                        self._std[side] = std
                        new = sum(x * x for x in self._std.values())
                        self._rescale *= new / old if old > 0.0 else 1.0
                    self._std[side] = std
                else:
                    keep.append(item)
            self._pending = keep
        return self._std['left'], self._std['right']

    @property
    def stds(self) -> tuple[float, float]:
        return self._std['left'], self._std['right']

    def take_rescale(self) -> float:
        """The factor the covariance integrated so far takes for the first reports applied
        since the last call (1: none)."""
        f, self._rescale = self._rescale, 1.0
        return f


@dataclass(frozen=True)
class OdometryConfig:
    geometry: DriveGeometry = field(default_factory=DriveGeometry)
    wheel_speed_noise_std_rad_s: float = shared(WHEEL_SPEED_NOISE)
    wheel_radius_std_rel: float = shared(WHEEL_RADIUS_STD_REL)
    track_std_rel: float = setting(0.0, 'relative standard deviation of the true track about '
                                   'track_m, which odometry\'s covariance considers (0: track_m '
                                   'is exact)', range=(0.0, 0.2), fixed=True)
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
    """Integrates wheel-speed samples into a pose with covariance.

    The covariance has two parts.  ``P`` is what the wheels' speed noise makes of the pose
    (white noise, integrated).  The geometry's error is a consider parameter, as in a
    Schmidt filter: the relative errors ``c = (e_L, e_R, e_H)`` of the two radii and the
    track are constant over a run, unknown, and not estimated (only fixes could tell
    them: :mod:`.fusion` does).  Their effect on the pose is linear, ``S c``, with the
    sensitivity ``S`` integrated along the path (:func:`_sensitivity`), so that the pose's
    covariance is ``P + S diag(s_r^2, s_r^2, s_H^2) S^T`` (:meth:`covariance`), the two
    independent.  Without a tolerance (the defaults) ``S`` is not kept.
    """

    def __init__(self, config: OdometryConfig, pose: Pose2D | None = None,
                 noise: WheelNoise | None = None) -> None:
        self.config = config
        self.noise = noise or WheelNoise(config.wheel_speed_noise_std_rad_s, config.sample_time_s)
        self.reset(pose or Pose2D())

    def reset(self, pose: Pose2D | None = None) -> None:
        self.pose = pose or Pose2D()
        self.P = np.zeros((3, 3))            # x, y, yaw: from the speed noise
        cfg = self.config
        self._tolerance = np.array([cfg.wheel_radius_std_rel, cfg.wheel_radius_std_rel,
                                    cfg.track_std_rel]) ** 2
        # The pose's sensitivity to (e_L, e_R, e_H), row by row; None: the geometry is exact.
        self.S: tuple[float, ...] | None = (0.0,) * 9 if self._tolerance.any() else None
        self.v = 0.0
        self.w = 0.0
        self.distance_m = 0.0
        self._last: tuple[float, float, float] | None = None
        self.skipped = 0
        self.rejected = 0
        self.missed = 0                      # samples missing between two that came

    def twist_variance(self) -> tuple[float, float]:
        """(var V, var Omega) from the wheels' speed noise in force (:class:`WheelNoise`)."""
        r, H = self.config.geometry.wheel_radius_m, self.config.geometry.track_m
        sl, sr = self.noise.stds
        s2 = sl * sl + sr * sr
        return r * r * s2 / 4.0, r * r * s2 / (H * H)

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
        self.noise.at(t_s)
        rescale = self.noise.take_rescale()
        if rescale != 1.0:
            self.P *= rescale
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
                self.P = _propagate(self.P, v * dt, yaw, dt, *self.twist_variance())
                if self.S is not None:
                    r = g.wheel_radius_m
                    self.S = _sensitivity(self.S, v * dt, yaw, dt, r * 0.5 * (wl0 + omega_l),
                                          r * 0.5 * (wr0 + omega_r), w, g.track_m)
        self.v, self.w = body_velocity(omega_l, omega_r, g)
        self._last = (t_s, omega_l, omega_r)
        return self.pose

    def covariance(self) -> NDArray[np.float64]:
        """The 3 x 3 of (x, y, yaw): the speed noise's, and the geometry's it considers."""
        if self.S is None:
            return self.P
        S = np.array(self.S).reshape(3, 3)
        return self.P + (S * self._tolerance) @ S.T

    def pose_covariance(self) -> NDArray[np.float64]:
        """Row-major 6x6 of (x, y, z, roll, pitch, yaw), as nav_msgs/Odometry wants it."""
        return planar_pose_covariance(self.covariance())

    def twist_covariance(self) -> NDArray[np.float64]:
        """Row-major 6x6 of (vx, vy, vz, wx, wy, wz), as nav_msgs/Odometry wants it."""
        C = _TWIST_BASE.copy()
        C[0], C[35] = self.twist_variance()
        return C


def _sensitivity(S: tuple[float, ...], ds: float, yaw: float, dt: float, v_l: float,
                 v_r: float, w: float, track_m: float) -> tuple[float, ...]:
    """``F S + G M``: the pose's sensitivity to the geometry's relative errors
    ``(e_L, e_R, e_H)`` one step on, with :func:`_propagate`'s ``F`` and ``G``.  A true
    radius ``r (1 + e)`` makes its wheel's ground speed ``v (1 + e)``, and a true track
    ``H (1 + e_H)`` the turn rate ``Omega (1 - e_H)``, so the twist's error is ``M c``
    with ``M = [[v_L/2, v_R/2, 0], [-v_L/H, v_R/H, -Omega]]`` (eqs. 3-4 differentiated;
    ``v_L, v_R`` the wheels' ground speeds over the step)."""
    a, b = -ds * math.sin(yaw), ds * math.cos(yaw)
    c, s = dt * math.cos(yaw), dt * math.sin(yaw)
    s00, s01, s02, s10, s11, s12, s20, s21, s22 = S
    hl, hr = 0.5 * v_l, 0.5 * v_r
    return (s00 + a * s20 + c * hl, s01 + a * s21 + c * hr, s02 + a * s22,
            s10 + b * s20 + s * hl, s11 + b * s21 + s * hr, s12 + b * s22,
            s20 - dt * v_l / track_m, s21 + dt * v_r / track_m, s22 - dt * w)


def _propagate(P: NDArray[np.float64], ds: float, yaw: float, dt: float, var_v: float,
               var_w: float) -> NDArray[np.float64]:
    """``F P F^T + G Q G^T`` for a step of ``ds`` along heading ``yaw`` in ``dt``, with
    ``F = [[1, 0, -ds sin], [0, 1, ds cos], [0, 0, 1]]``, ``G = [[dt cos, 0], [dt sin, 0],
    [0, dt]]`` and ``Q = diag(var_v, var_w)``.

    Written out in floats rather than as numpy's 3 x 3 products: F is the identity but for
    its yaw column, and G Q G^T has four non-zero terms, so this takes a fraction of the
    time of the products (which ran every sample), and gives the same on every host (a
    product takes the BLAS kernel the CPU offers, with fused multiply-adds or without)."""
    a, b = -ds * math.sin(yaw), ds * math.cos(yaw)
    c, s = dt * math.cos(yaw), dt * math.sin(yaw)
    (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = P.tolist()
    # F P: rows 0 and 1 gain a and b times row 2; then (F P) F^T: columns 0 and 1 gain a
    # and b times column 2.
    r00, r01, r02 = p00 + a * p20, p01 + a * p21, p02 + a * p22
    r10, r11, r12 = p10 + b * p20, p11 + b * p21, p12 + b * p22
    cs = c * s * var_v
    return np.array([[r00 + a * r02 + c * c * var_v, r01 + b * r02 + cs, r02],
                     [r10 + a * r12 + cs, r11 + b * r12 + s * s * var_v, r12],
                     [p20 + a * p22, p21 + b * p22, p22 + dt * dt * var_w]])


def lateral_variance_ahead(P: NDArray[np.float64], line_yaw: float, var_w: float,
                           distance_m: float, speed_m_s: float, dt_s: float,
                           radius_std_rel: float = 0.0, track_m: float = 1.0) -> float:
    """The variance of the position across a line of heading ``line_yaw`` that
    :class:`OdometryIntegrator` will have after driving ``distance_m`` along it at
    ``speed_m_s``, from the covariance ``P`` (x, y, yaw) it has now, with the turn-rate
    variance ``var_w`` of its twist (:meth:`OdometryIntegrator.twist_variance`).

    Along the line the integrator's recursion, in the line's frame (along, across, yaw),
    is ``P_ll += 2 s P_lt + s^2 P_tt``, ``P_lt += s P_tt``, ``P_tt += a`` per sample, with
    ``s = V dt`` and ``a = var_w dt^2`` (the speed noise moves the rover along the line,
    not across it).  Summed over ``n = distance / s`` samples that is the closed form
    below, so that the planner can ask it every sample; a test checks it against the
    integrator itself.

    With a radius tolerance ``radius_std_rel`` (:data:`WHEEL_RADIUS_STD_REL`, the track
    ``track_m``) the radii's difference ``e_R - e_L`` also turns the heading by ``(e_R -
    e_L) s / H`` per sample, which moves the rover ``(e_R - e_L) s^2 n (n - 1) / (2 H)``
    across the line over the ``n`` samples (the track's error acts only in turns).  That
    error is the one the covariance ``P`` already considers, so the two are correlated in
    a way ``P`` alone does not tell: their standard deviations are added, a bound that
    holds whatever the correlation, and the speed noise still to come is independent of
    both."""
    if distance_m <= 0.0 or speed_m_s <= 0.0:
        n = 0.0
    else:
        n = math.ceil(distance_m / (speed_m_s * dt_s) - 1e-9)
    c, sn = math.cos(line_yaw), math.sin(line_yaw)
    across = np.array([-sn, c])
    l0 = float(across @ P[:2, :2] @ across)
    c0 = float(across @ P[:2, 2])
    t0 = float(P[2, 2])
    s = speed_m_s * dt_s
    a = var_w * dt_s * dt_s
    sum_t = n * t0 + a * n * (n - 1) / 2.0                 # sum of P_tt(k), k < n
    sum_c = n * c0 + s * (t0 * n * (n - 1) / 2.0 + a * n * (n - 1) * (n - 2) / 6.0)
    if radius_std_rel == 0.0:
        return l0 + 2.0 * s * sum_c + s * s * sum_t
    # The same sum split into the error there is, carried on, and the noise to come (the
    # form above is kept where there is no tolerance: its last bits are the margins'
    # every noisy study was measured with).
    d = n * s
    now = max(l0 + 2.0 * d * c0 + d * d * t0, 0.0)       # the error there is, carried on
    noise = s * s * a * (n * (n - 1) * (n - 2) / 3.0 + n * (n - 1) / 2.0)
    geometry = math.sqrt(2.0) * radius_std_rel * s * s * n * (n - 1) / (2.0 * track_m)
    return (math.sqrt(now) + geometry) ** 2 + noise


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
