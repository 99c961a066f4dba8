"""Absolute pose fixes fused with wheel odometry: an extended Kalman filter (numpy only).

The state is the pose in the ``map`` frame, ``[x, y, theta]``, and, with
``calibrate``, the wheel radii and the track ``[r_l, r_r, H]`` as slow random
walks: the calibration diff_drive_controller users make by hand with
``wheel_radius_multiplier``, estimated from the fixes.

* **Predict** with each wheel sample, as the odometry integrates it: the
  interval's mean wheel speeds (trapezoid) give ``V = (r_l w_l + r_r w_r) / 2``
  and ``Omega = (r_r w_r - r_l w_l) / H``, and the pose moves along the
  midpoint-heading chord.  The wheel-speed noise enters through the input
  Jacobian, with the per-wheel variance the odometry uses for its covariance.
* **Update** with a fix at the fix's own stamp, not at its arrival: the filter
  keeps its recent history (state, covariance and wheel samples), goes back to
  the fix's instant (splitting the sample interval it falls in), updates there
  and re-predicts to the newest sample.  A fix newer than the newest sample
  waits for it; one older than the history, or than a fix already applied, is
  counted and dropped.
* **Gate**: an innovation whose squared Mahalanobis distance exceeds the
  chi-square quantile ``gate_probability`` (scipy.stats.chi2) is an outlier:
  counted and reported, never applied.  Gating every fix is itself a fault: the
  span of the current run of outliers (:meth:`PoseFusion.gated_for_s`) is what
  the odometry node reports as WARN beyond :data:`GATED_WARN_S` and ERROR beyond
  :data:`GATED_ERROR_S`.
* **Refused**: a fix that is not finite, or whose covariance is not symmetric
  positive semi-definite (a negative variance would pass the gate with a negative
  distance and throw the pose away), is a ValueError at construction.
* **Reset** (``reset(pose, known=False)``, odometry's ``~/reset``): the pose is
  set with a wide prior (:data:`RESET_POSITION_STD_M`, :data:`RESET_HEADING_STD_RAD`)
  and the calibration kept, so that the next fix, wherever the rover is, corrects
  it instead of being gated.

This is what robot_localization's EKF does for a planar robot; it is written
here because that package is C++ and not on the PyPI path, and because the
calibration states are specific to a differential drive.  The update uses the
Joseph form, so the covariance stays symmetric and positive definite.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.stats
from numpy.typing import ArrayLike, NDArray

from pip_rover_common import validate as v
from pip_rover_common.kinematics import NO_HEADING_VARIANCE, DriveGeometry, Pose2D, wrap_angle
from pip_rover_common.params import check, setting, shared

from .odometry import WHEEL_SPEED_NOISE, WheelNoise, planar_block, planar_pose_covariance


@functools.lru_cache(maxsize=16)
def gate_threshold(probability: float, dof: int) -> float:
    """The chi-square quantile of ``probability`` for ``dof`` degrees of freedom: the
    gate on a fix's squared Mahalanobis distance.  Kept once computed: scipy's quantile
    takes about 0.1 ms a call, and every fix of a kind asks for the same one."""
    return float(scipy.stats.chi2.ppf(probability, dof))


#: A run of gated fixes spanning this long (s of fix time) is reported as WARN ...
GATED_WARN_S = 5.0
#: ... and this long as ERROR: the filter has locked itself out.
GATED_ERROR_S = 15.0
#: The prior of a pose reset without knowing where the rover is (the next fix decides).
RESET_POSITION_STD_M = 1e3
RESET_HEADING_STD_RAD = math.pi


@dataclass(frozen=True)
class FusionConfig:
    geometry: DriveGeometry = field(default_factory=DriveGeometry)
    wheel_speed_noise_std_rad_s: float = shared(WHEEL_SPEED_NOISE)
    calibrate: bool = setting(True, 'estimate the wheel radii and the track from the fixes',
                              fixed=True)
    initial_pose_std_m: float = 0.01
    initial_heading_std_rad: float = 0.01
    initial_radius_std_rel: float = 0.02
    initial_radius_difference_std_rel: float = 0.02
    initial_track_std_rel: float = 0.02
    calibration_walk_rel: float = 1e-5        # relative random walk of r and H, per sqrt(s)
    gate_probability: float = setting(0.999, 'a fix whose innovation lies beyond this '
                                      'chi-square quantile is an outlier',
                                      range=(0.6, 1.0 - 1e-12), fixed=True)
    history_s: float = setting(5.0, 'how late a fix may come (its stamp against the newest '
                               'sample)', unit='s', range=(0.1, 120.0), fixed=True)
    max_dt_s: float = 1.0

    def __post_init__(self) -> None:
        check(self, 'fusion.')
        for name in ('initial_pose_std_m', 'initial_heading_std_rad', 'initial_radius_std_rel',
                     'initial_radius_difference_std_rel', 'initial_track_std_rel',
                     'calibration_walk_rel'):
            v.real_scalar(name, getattr(self, name), nonnegative=True)
        v.real_scalar('max_dt_s', self.max_dt_s, positive=True)


@dataclass(frozen=True)
class Fix:
    """An absolute pose fix: position, optional heading, and their covariance."""

    t_s: float
    x: float
    y: float
    yaw: float | None
    covariance: NDArray[np.float64]           # 2x2, or 3x3 with the heading

    def __post_init__(self) -> None:
        values = (self.t_s, self.x, self.y) + (() if self.yaw is None else (self.yaw,))
        if not all(math.isfinite(x) for x in values):
            raise ValueError('fix is not finite')
        if max(abs(self.x), abs(self.y)) > v.MAX_MAGNITUDE:
            raise ValueError(f'fix is beyond +-{v.MAX_MAGNITUDE:g} m')
        C = np.asarray(self.covariance, dtype=float)
        m = 2 if self.yaw is None else 3
        if C.shape != (m, m):
            raise ValueError(f'fix covariance must be {m}x{m}, found {C.shape}')
        if not np.all(np.isfinite(C)):
            raise ValueError('fix covariance is not finite')
        if np.max(np.abs(C)) > v.MAX_MAGNITUDE:
            raise ValueError(f'fix covariance is beyond +-{v.MAX_MAGNITUDE:g}')
        scale = max(1.0, float(np.max(np.abs(C))))
        if np.max(np.abs(C - C.T)) > 1e-9 * scale:
            raise ValueError('fix covariance is not symmetric')
        if np.min(np.diag(C)) < 0 or np.min(np.linalg.eigvalsh(0.5 * (C + C.T))) < -1e-12 * scale:
            raise ValueError('fix covariance is not positive semi-definite')

    @classmethod
    def from_pose_covariance(cls, t_s: float, pose: Pose2D, cov6: ArrayLike) -> 'Fix':
        """From a geometry_msgs PoseWithCovariance (row-major 6x6 of x y z roll pitch yaw);
        a heading variance of :data:`NO_HEADING_VARIANCE` or more, or below 0 (the
        ROS convention for a value not given), means no heading.  ValueError for a fix
        that is not finite or whose covariance is not positive semi-definite."""
        C = planar_block(cov6)
        if not np.all(np.isfinite(C)):
            raise ValueError('fix covariance is not finite')
        if C[2, 2] >= NO_HEADING_VARIANCE or C[2, 2] < 0:
            return cls(t_s, pose.x, pose.y, None, C[:2, :2].copy())
        return cls(t_s, pose.x, pose.y, pose.yaw, C)


@dataclass
class FusionStats:
    fixes: int = 0
    applied: int = 0
    outliers: int = 0
    too_old: int = 0
    last_nis: float = math.nan                # the last innovation's squared Mahalanobis distance
    gated_from_s: float | None = None         # the first fix of the current run of outliers
    gated_to_s: float = math.nan              # ... and its newest


@dataclass
class _Entry:
    t: float
    wl: float
    wr: float
    s: NDArray[np.float64]
    P: NDArray[np.float64]


class PoseFusion:
    """The EKF over wheel samples and fixes (see the module docstring)."""

    def __init__(self, config: FusionConfig, pose: Pose2D | None = None,
                 noise: WheelNoise | None = None) -> None:
        self.config = config
        #: The wheels' speed noise in force (shared with the odometry's integrator).
        self.noise = noise or WheelNoise(config.wheel_speed_noise_std_rad_s)
        self.stats = FusionStats()
        self.reset(pose or Pose2D())

    @property
    def size(self) -> int:
        return 6 if self.config.calibrate else 3

    def reset(self, pose: Pose2D, *, known: bool = True) -> None:
        """Start again at ``pose``, with the initial prior if the rover is ``known`` to
        be there; else (a reset while it may be anywhere) with a wide prior for the pose
        and the calibration estimated so far kept, so that the next fix corrects it."""
        c, g = self.config, self.config.geometry
        s = [pose.x, pose.y, pose.yaw]
        P = np.diag([c.initial_pose_std_m ** 2] * 2 + [c.initial_heading_std_rad ** 2])
        if not known:
            P = np.diag([RESET_POSITION_STD_M ** 2] * 2 + [RESET_HEADING_STD_RAD ** 2])
            if c.calibrate:
                self.s = np.r_[s, self.s[3:]]
                self.P = scipy.linalg.block_diag(P, self.P[3:, 3:])
            else:
                self.s, self.P = np.array(s, dtype=float), P
            self._restart()
            return
        if c.calibrate:
            # The radii as r (1 + a -+ d / 2): a common scale a (how well the nominal radius
            # is known) and a difference d (how alike two wheels of one make are, far
            # better known, and what turns odometry's heading).
            s += [g.wheel_radius_m, g.wheel_radius_m, g.track_m]
            r2 = g.wheel_radius_m ** 2
            va, vd = c.initial_radius_std_rel ** 2, c.initial_radius_difference_std_rel ** 2 / 4
            P = scipy.linalg.block_diag(P, r2 * np.array([[va + vd, va - vd], [va - vd, va + vd]]),
                                        [[(c.initial_track_std_rel * g.track_m) ** 2]])
        self.s = np.array(s, dtype=float)
        self.P = P
        self._restart()

    def _restart(self) -> None:
        self._history: deque[_Entry] = deque()
        self._pending: list[Fix] = []
        self._last_fix_t = -math.inf
        self.stats.gated_from_s = None

    def gated_for_s(self) -> float:
        """How long (in fix time) every fix has been gated as an outlier: 0 unless the
        newest fix was one."""
        st = self.stats
        return 0.0 if st.gated_from_s is None else st.gated_to_s - st.gated_from_s

    # --- the model -------------------------------------------------------
    def _params(self, s: NDArray) -> tuple[float, float, float]:
        if self.config.calibrate:
            return float(s[3]), float(s[4]), float(s[5])
        g = self.config.geometry
        return g.wheel_radius_m, g.wheel_radius_m, g.track_m

    def _propagate(self, s: NDArray, P: NDArray, wl: float, wr: float,
                   dt: float) -> tuple[NDArray, NDArray]:
        """One interval at the mean wheel speeds (wl, wr) for ``dt``."""
        rl, rr, H = self._params(s)
        V = 0.5 * (rl * wl + rr * wr)
        W = (rr * wr - rl * wl) / H
        th = s[2] + 0.5 * W * dt
        c, sn = math.cos(th), math.sin(th)
        n = s.size
        s1 = s.copy()
        s1[0] += V * dt * c
        s1[1] += V * dt * sn
        s1[2] += W * dt
        F = np.eye(n)
        F[0, 2] = -V * dt * sn
        F[1, 2] = V * dt * c

        def pose_rows(dV: float, dW: float) -> NDArray:
            """d(x, y, theta) for a change dV of V and dW of Omega."""
            return np.array([dt * c * dV - V * dt * sn * 0.5 * dt * dW,
                             dt * sn * dV + V * dt * c * 0.5 * dt * dW,
                             dt * dW])
        if self.config.calibrate:
            F[:3, 3] = pose_rows(0.5 * wl, -wl / H)
            F[:3, 4] = pose_rows(0.5 * wr, wr / H)
            F[:3, 5] = pose_rows(0.0, -W / H)
        J = np.zeros((n, 2))                      # input Jacobian: d/d(wl, wr)
        J[:3, 0] = pose_rows(0.5 * rl, -rl / H)
        J[:3, 1] = pose_rows(0.5 * rr, rr / H)
        sl, sr = self.noise.stds
        Q = (J * np.array([sl * sl, sr * sr])) @ J.T
        if self.config.calibrate:
            g = self.config.geometry
            walk = self.config.calibration_walk_rel ** 2 * dt
            Q[3:, 3:] += np.diag([walk * g.wheel_radius_m ** 2] * 2 + [walk * g.track_m ** 2])
        return s1, F @ P @ F.T + Q

    # --- samples and fixes ---------------------------------------------------
    def predict(self, t_s: float, wl: float, wr: float) -> None:
        """Add the wheel sample taken at ``t_s`` (rad/s); the first only starts."""
        if not (math.isfinite(wl) and math.isfinite(wr) and math.isfinite(t_s)):
            return
        self.noise.at(t_s)
        h = self._history
        if h:
            last = h[-1]
            dt = t_s - last.t
            if dt <= 0:
                return                            # out of order: ignored
            if dt <= self.config.max_dt_s:
                self.s, self.P = self._propagate(self.s, self.P, 0.5 * (last.wl + wl),
                                                 0.5 * (last.wr + wr), dt)
            else:
                h.clear()                         # a gap: restart from here
        h.append(_Entry(t_s, wl, wr, self.s.copy(), self.P.copy()))
        while h and h[0].t < t_s - self.config.history_s:
            h.popleft()
        if self._pending:
            ready = [f for f in self._pending if f.t_s <= t_s]
            self._pending = [f for f in self._pending if f.t_s > t_s]
            for f in sorted(ready, key=lambda f: f.t_s):
                self._apply(f)

    def add_fix(self, fix: Fix) -> str:
        """Take a fix (at its own stamp).  Returns 'applied', 'outlier', 'too old' or
        'pending' (newer than the newest wheel sample: applied when that comes)."""
        self.stats.fixes += 1
        h = self._history
        if not h or fix.t_s > h[-1].t:
            self._pending.append(fix)
            return 'pending'
        return self._apply(fix)

    def _apply(self, fix: Fix) -> str:
        h = self._history
        # Older than the history, or than a fix already applied (whose effect on the
        # re-predicted history a re-run from before it would lose): dropped.
        if not h or fix.t_s < h[0].t or fix.t_s < self._last_fix_t:
            self.stats.too_old += 1
            return 'too old'
        entries = list(h)
        i = max(j for j, e in enumerate(entries) if e.t <= fix.t_s)
        e = entries[i]
        s, P = e.s.copy(), e.P.copy()
        nxt = entries[i + 1] if i + 1 < len(entries) else None
        wl = 0.5 * (e.wl + nxt.wl) if nxt else e.wl
        wr = 0.5 * (e.wr + nxt.wr) if nxt else e.wr
        if fix.t_s > e.t:
            s, P = self._propagate(s, P, wl, wr, fix.t_s - e.t)
        result = self._update(s, P, fix)
        if result is None:
            self.stats.outliers += 1
            if self.stats.gated_from_s is None:
                self.stats.gated_from_s = fix.t_s
            self.stats.gated_to_s = fix.t_s
            return 'outlier'
        s, P = result
        self.stats.applied += 1
        self.stats.gated_from_s = None
        self._last_fix_t = fix.t_s
        # Re-predict to the newest sample, rewriting the history after the fix.
        if nxt is None:
            e.s, e.P = s, P
            entries[i] = e
        else:
            s, P = self._propagate(s, P, wl, wr, nxt.t - fix.t_s)
            nxt.s, nxt.P = s, P
            for a, b in zip(entries[i + 1:], entries[i + 2:], strict=False):
                b.s, b.P = self._propagate(a.s, a.P, 0.5 * (a.wl + b.wl), 0.5 * (a.wr + b.wr),
                                           b.t - a.t)
        self.s, self.P = entries[-1].s.copy(), entries[-1].P.copy()
        return 'applied'

    def _update(self, s: NDArray, P: NDArray,
                fix: Fix) -> tuple[NDArray, NDArray] | None:
        m = 2 if fix.yaw is None else 3
        Hm = np.zeros((m, s.size))
        Hm[0, 0] = Hm[1, 1] = 1.0
        nu = np.array([fix.x - s[0], fix.y - s[1]])
        if m == 3:
            Hm[2, 2] = 1.0
            nu = np.r_[nu, wrap_angle(fix.yaw - s[2])]
        S = Hm @ P @ Hm.T + fix.covariance
        nis = float(nu @ np.linalg.solve(S, nu))
        self.stats.last_nis = nis
        if nis > gate_threshold(self.config.gate_probability, m):
            return None
        K = np.linalg.solve(S, Hm @ P).T          # P H' S^-1 (S symmetric)
        s1 = s + K @ nu
        s1[2] = wrap_angle(s1[2])
        IKH = np.eye(s.size) - K @ Hm
        P1 = IKH @ P @ IKH.T + K @ fix.covariance @ K.T
        return s1, 0.5 * (P1 + P1.T)

    # --- results -------------------------------------------------------------
    @property
    def pose(self) -> Pose2D:
        return Pose2D(float(self.s[0]), float(self.s[1]), float(self.s[2]))

    def calibration(self) -> dict[str, tuple[float, float]] | None:
        """``{'left_radius_m': (estimate, std), 'right_radius_m': ..., 'track_m': ...}``."""
        if not self.config.calibrate:
            return None
        std = np.sqrt(np.diag(self.P)[3:])
        return {'left_radius_m': (float(self.s[3]), float(std[0])),
                'right_radius_m': (float(self.s[4]), float(std[1])),
                'track_m': (float(self.s[5]), float(std[2]))}

    def pose_covariance(self) -> NDArray[np.float64]:
        """Row-major 6x6 of (x, y, z, roll, pitch, yaw), as nav_msgs/Odometry wants it."""
        return planar_pose_covariance(self.P)
