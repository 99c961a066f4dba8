"""Pose tracking around the timed plan: equalised wheels, the expected pose, Kanayama feedback.

Pure numpy/scipy (no rclpy).  The plan's wheel references (eqs. 1-5) stay the
feedforward.  Three things close the loop on the pose:

* **Equalise the wheels.**  The two PIP loops answer differently (the paper's
  right wheel settles in 104 samples, the left in 28), which turns the rover at
  every change of speed.  The faster wheel's reference goes through
  ``G_slow / G_fast``, the ratio of the two closed-loop transfer functions
  (reference to speed, from :func:`pip_rover_control.tdc.closed_loop_tf`), so
  that both wheels answer like the slower one.
* **Track the expected pose.**  The error is taken against the pose that the
  equalised wheels are expected to produce: the plan's wheel speeds through
  ``G_slow``, then the exact arcs.  So the feedback acts only on what the model
  does not predict, and not on the loops' known lag.
* **Kanayama's law** (Kanayama, Kimura, Miyazaki, Noguchi, "A stable tracking
  control method for an autonomous mobile robot", ICRA 1990): with the error
  ``(e_x, e_y, e_theta)`` in the rover's frame,
  ``v = v_r cos e_theta + k_x e_x``, ``omega = omega_r + v_r (k_y e_y + k_theta sin e_theta)``,
  asymptotically stable for ``k_x, k_y, k_theta > 0`` on the ideal unicycle.
  Here ``(v_r, omega_r)`` are the plan's speeds and the terms beyond them are the
  correction; ``v_r`` in the gains is the expected speed at the error's instant.

The gains come from a specification (:func:`gains_from_spec`), and
:func:`cascade_check` checks them on the linearised error dynamics *with* the
wheel loops' transfer functions and the pose's latency in the loop, which is
what the ideal-unicycle result leaves out.

Why hand-written: no library does tracking control of a unicycle over
identified discrete wheel loops; the filtering is ``scipy.signal.lfilter`` and
the realisations are ``scipy.signal.tf2ss``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from pip_rover_common import validate as v
from pip_rover_common.kinematics import (
    DriveGeometry,
    Pose2D,
    advance_wheels,
    body_velocity,
    wheels_from_twist,
    wrap_angle,
)

from .planner import Plan

MODES = ('closed_loop', 'open_loop')
SIDES = ('left', 'right')


class TrackingError(ValueError):
    """A tracking design that cannot be made or would not be stable; the message says why."""


# --- the wheel loops ----------------------------------------------------------------------
@dataclass(frozen=True)
class WheelLoop:
    """A wheel's closed loop, reference to speed: ``num(z^-1) / den(z^-1)``, ``den[0] = 1``."""

    num: NDArray[np.float64]
    den: NDArray[np.float64]
    sample_time_s: float

    def __post_init__(self) -> None:
        num = v.real_vector('closed-loop numerator', self.num, min_length=1)
        den = v.real_vector('closed-loop denominator', self.den, min_length=1)
        if den[0] == 0.0:
            raise TrackingError('closed-loop denominator must start with a non-zero coefficient')
        v.real_scalar('sample_time_s', self.sample_time_s, positive=True)
        with np.errstate(over='ignore'):
            num, den = num / den[0], den / den[0]
        if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
            raise TrackingError(f'closed-loop coefficients overflow once divided by the leading '
                                f'denominator coefficient {self.den[0]:g}')
        # Equal lengths (so the arrays read alike in z^-1 and in descending powers of z, as
        # scipy.signal.tf2ss reads them), and rounding residues of ss2tf cleared.
        size = max(num.size, den.size)
        num, den = np.pad(num, (0, size - num.size)), np.pad(den, (0, size - den.size))
        num[np.abs(num) < 1e-12 * np.abs(num).max()] = 0.0
        if np.any(np.abs(np.roots(den)) >= 1.0):
            raise TrackingError('a wheel\'s closed loop is unstable: tracking needs stable loops')
        if not np.any(num):
            raise TrackingError('a wheel\'s closed loop has a zero numerator')
        object.__setattr__(self, 'num', num)
        object.__setattr__(self, 'den', den)

    @property
    def delay(self) -> int:
        """Leading zero coefficients of the numerator (samples of pure delay)."""
        return int(np.argmax(np.abs(self.num) > 0.0))

    @property
    def dc_gain(self) -> float:
        return float(np.sum(self.num) / np.sum(self.den))

    def step(self, samples: int) -> NDArray[np.float64]:
        return scipy.signal.lfilter(self.num, self.den, np.ones(samples))

    def settling_samples(self, band: float = 0.02) -> int:
        y = self.step(4000)
        outside = np.nonzero(np.abs(y - self.dc_gain) > band * abs(self.dc_gain))[0]
        return int(outside[-1] + 1) if outside.size else 0

    def bandwidth_rad_s(self) -> float:
        """The -3 dB frequency of ``|G(e^{j w T})|`` against its DC gain (``scipy.signal.freqz``)."""
        nyquist = math.pi / self.sample_time_s
        w, h = scipy.signal.freqz(self.num, self.den, worN=np.linspace(1e-4, nyquist, 20000),
                                  fs=2 * math.pi / self.sample_time_s)
        below = np.nonzero(np.abs(h) < abs(self.dc_gain) / math.sqrt(2.0))[0]
        return float(w[below[0]]) if below.size else nyquist


def equaliser(slow: WheelLoop, fast: WheelLoop) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``G_slow / G_fast`` as ``(num, den)`` in z^-1: the fast wheel's reference prefilter.

    Needs the fast loop's zeros inside the unit circle (it is inverted) and the slow
    loop's delay at least the fast one's (the ratio must be causal).
    """
    d = slow.delay - fast.delay
    if d < 0:
        raise TrackingError(f'the slower wheel loop has less delay ({slow.delay}) than the faster '
                            f'({fast.delay}): it cannot be matched by a causal prefilter')
    fast_b = np.trim_zeros(fast.num, 'f')
    zeros = np.roots(fast_b) if fast_b.size > 1 else np.zeros(0)
    if np.any(np.abs(zeros) >= 1.0):
        raise TrackingError('the faster wheel loop has a zero on or outside the unit circle, so '
                            'it cannot be inverted to equalise the wheels: track without '
                            'equalising (tracking.equalise false)')
    num = np.convolve(np.concatenate([np.zeros(d), np.trim_zeros(slow.num, 'f')]), fast.den)
    den = np.convolve(slow.den, fast_b)
    return num / den[0], den / den[0]


class StreamFilter:
    """``scipy.signal.lfilter`` one sample at a time, its state carried between calls."""

    def __init__(self, num: ArrayLike, den: ArrayLike, initial: float = 0.0) -> None:
        self.num = np.asarray(num, dtype=float)
        self.den = np.asarray(den, dtype=float)
        self.reset(initial)

    def reset(self, value: float = 0.0) -> None:
        """Start at rest at the steady state of a constant input ``value``."""
        n = max(self.num.size, self.den.size) - 1
        self._zi = (scipy.signal.lfilter_zi(self.num, self.den) * value if n > 0
                    else np.zeros(0))

    def __call__(self, x: float) -> float:
        if self._zi.size == 0:
            return float(self.num[0] / self.den[0] * x)
        y, self._zi = scipy.signal.lfilter(self.num, self.den, [x], zi=self._zi)
        return float(y[0])


# --- gains from a specification, and the cascade check ------------------------------------
@dataclass(frozen=True)
class TrackingGains:
    """Kanayama's ``k_x`` (1/s), ``k_y`` (1/m^2) and ``k_theta`` (1/m)."""

    k_x: float
    k_y: float
    k_theta: float

    def __post_init__(self) -> None:
        for name in ('k_x', 'k_y', 'k_theta'):
            v.real_scalar(name, getattr(self, name), nonnegative=True)


def gains_from_spec(bandwidth_rad_s: float, damping: float, speed_m_s: float) -> TrackingGains:
    """Gains that give the linearised errors on a straight line at ``speed_m_s`` these poles.

    Linearised about a straight line at speed V, Kanayama's law gives
    ``e_x' = -k_x e_x`` and ``e_y'' + V k_theta e_y' + V^2 k_y e_y = 0``: so
    ``k_x = w_n``, ``k_y = (w_n / V)^2`` and ``k_theta = 2 zeta w_n / V``.  In space,
    the lateral error decays over a fixed distance, whatever the speed.
    """
    v.real_scalar('tracking bandwidth', bandwidth_rad_s, positive=True)
    v.real_scalar('tracking damping', damping, positive=True)
    v.real_scalar('design speed', speed_m_s, positive=True)
    wn = bandwidth_rad_s
    return TrackingGains(k_x=wn, k_y=(wn / speed_m_s) ** 2, k_theta=2.0 * damping * wn / speed_m_s)


def cascade_matrix(gains: TrackingGains, loop: WheelLoop, speed_m_s: float,
                   latency_samples: int = 1) -> NDArray[np.float64]:
    """The transition matrix of the linearised, sampled error dynamics with the wheel loops.

    About a straight line at speed V, with both wheels answering like ``loop`` (as
    equalised): the commanded corrections ``c_v = k_x e_x`` and
    ``c_w = V (k_y e_y + k_theta e_theta)`` use the errors of ``latency_samples``
    ago (the pose of the previous sample, in lock step), pass through ``loop`` to the
    actual speed deviations ``dv``, ``dw``, and the errors move by the trapezoid of
    the arcs: ``e_x' = -dv``, ``e_y' = V e_theta``, ``e_theta' = -dw``.
    """
    T = loop.sample_time_s
    # In descending powers of z (equal lengths), leading zeros of the numerator are only
    # zero high-order terms: dropped here, as scipy would, with a warning.
    Ag, Bg, Cg, Dg = scipy.signal.tf2ss(np.trim_zeros(loop.num, 'f'), loop.den)
    if np.any(np.abs(Dg) > 1e-12):
        raise TrackingError('a wheel loop with direct feedthrough (no delay) is not a sampled loop')
    ng = Ag.shape[0]
    L = int(latency_samples)
    ne = 3 * (L + 1)                      # e_k, e_(k-1), ..., e_(k-L)
    N = ne + 2 * ng
    A = np.zeros((N, N))
    iv, iw = ne, ne + ng                  # wheel-loop states of the two channels
    # Commands from the delayed errors.
    d = 3 * L
    cmd = np.zeros((2, N))
    cmd[0, d + 0] = gains.k_x
    cmd[1, d + 1] = speed_m_s * gains.k_y
    cmd[1, d + 2] = speed_m_s * gains.k_theta
    # Wheel-loop states: x' = Ag x + Bg c.
    A[iv:iv + ng, iv:iv + ng] = Ag
    A[iw:iw + ng, iw:iw + ng] = Ag
    A[iv:iv + ng, :] += np.outer(Bg[:, 0], cmd[0])
    A[iw:iw + ng, :] += np.outer(Bg[:, 0], cmd[1])
    # Speed deviations now (Cg x) and next (Cg x'), for the trapezoid.
    dv_now = np.zeros(N)
    dv_now[iv:iv + ng] = Cg[0]
    dw_now = np.zeros(N)
    dw_now[iw:iw + ng] = Cg[0]
    dv_next = Cg[0] @ A[iv:iv + ng, :]
    dw_next = Cg[0] @ A[iw:iw + ng, :]
    A[0, 0] = 1.0
    A[0, :] -= 0.5 * T * (dv_now + dv_next)
    A[1, 1] = 1.0
    A[1, 2] = speed_m_s * T
    A[2, 2] = 1.0
    A[2, :] -= 0.5 * T * (dw_now + dw_next)
    # The delay line of the errors.
    for i in range(1, L + 1):
        A[3 * i:3 * i + 3, 3 * (i - 1):3 * i] = np.eye(3)
    return A


def cascade_check(gains: TrackingGains, loop: WheelLoop, speed_m_s: float,
                  latency_samples: int = 1) -> float:
    """The spectral radius of the cascade at speeds up to ``speed_m_s``; raises if >= 1."""
    worst = 0.0
    for frac in (0.1, 0.25, 0.5, 0.75, 1.0):
        A = cascade_matrix(gains, loop, frac * speed_m_s, latency_samples)
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        if rho >= 1.0:
            raise TrackingError(
                f'the pose loop would be unstable over these wheel loops: spectral radius '
                f'{rho:.4f} at {frac * speed_m_s:.3g} m/s with k_x {gains.k_x:.4g}, k_y '
                f'{gains.k_y:.4g}, k_theta {gains.k_theta:.4g}; lower tracking.bandwidth_rad_s '
                f'(the slower wheel loop\'s bandwidth is {loop.bandwidth_rad_s():.3g} rad/s)')
        worst = max(worst, rho)
    return worst


# --- the configuration ---------------------------------------------------------------------
@dataclass(frozen=True)
class TrackingConfig:
    """How the planner closes the loop on the pose.

    ``bandwidth_rad_s`` 0 means: :data:`AUTO_BANDWIDTH_FRACTION` of the slower
    wheel loop's bandwidth.  ``max_cross_track_m`` is both the error the plan's
    corridor allows for and the bound beyond which the plan is made anew from
    the rover's pose (``max_replans`` times at most; then the rover is stopped).
    """

    mode: str = 'closed_loop'
    equalise: bool = True
    bandwidth_rad_s: float = 0.0
    damping: float = 1.0
    latency_samples: int = 1
    blend_s: float = 1.0
    xy_goal_tolerance_m: float = 0.05
    yaw_goal_tolerance_rad: float = math.radians(0.5)
    max_cross_track_m: float = 0.2
    max_replans: int = 3
    max_pose_age_s: float = 0.25
    approach_timeout_s: float = 20.0
    goal_settle_s: float = 2.0
    min_wheel_speed_rad_s: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f'tracking.mode must be one of {list(MODES)}, found {self.mode!r}')
        v.real_scalar('tracking.bandwidth_rad_s', self.bandwidth_rad_s, nonnegative=True)
        for name in ('damping', 'blend_s', 'xy_goal_tolerance_m', 'yaw_goal_tolerance_rad',
                     'max_cross_track_m', 'max_pose_age_s', 'approach_timeout_s'):
            v.real_scalar(f'tracking.{name}', getattr(self, name), positive=True)
        v.real_scalar('tracking.goal_settle_s', self.goal_settle_s, nonnegative=True)
        v.integer('tracking.latency_samples', self.latency_samples, minimum=0)
        v.integer('tracking.max_replans', self.max_replans, minimum=0)
        v.real_scalar('tracking.min_wheel_speed_rad_s', self.min_wheel_speed_rad_s)


AUTO_BANDWIDTH_FRACTION = 0.5
#: The final approach's speed limit, as a fraction of the plan's top speed.
APPROACH_SPEED_FRACTION = 0.1
#: The final approach ends within this fraction of the goal tolerances.
APPROACH_AIM = 0.5


@dataclass(frozen=True)
class TrackingDesign:
    """What the planner tracks with: the slower loop, the prefilters and the gains."""

    loops: dict[str, WheelLoop]
    slow: str
    prefilters: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]
    gains: TrackingGains
    bandwidth_rad_s: float
    spectral_radius: float

    def describe(self) -> str:
        g = self.gains
        return (f'tracking: both wheels as the {self.slow} loop '
                f'({self.loops[self.slow].settling_samples()} samples to settle), bandwidth '
                f'{self.bandwidth_rad_s:.3g} rad/s, k_x {g.k_x:.4g} 1/s, k_y {g.k_y:.4g} 1/m^2, '
                f'k_theta {g.k_theta:.4g} 1/m, cascade spectral radius {self.spectral_radius:.4f}')


def design_tracking(loops: dict[str, WheelLoop], config: TrackingConfig,
                    speed_m_s: float) -> TrackingDesign:
    """The prefilters and gains for a pair of wheel loops; raises TrackingError if unstable."""
    if set(loops) != set(SIDES):
        raise TrackingError(f'tracking needs both wheel loops, found {sorted(loops)}')
    T = {loops[s].sample_time_s for s in SIDES}
    if len(T) != 1:
        raise TrackingError(f'the wheel loops have different sample times {sorted(T)}')
    slow = max(SIDES, key=lambda s: (loops[s].settling_samples(), s == 'right'))
    fast = 'left' if slow == 'right' else 'right'
    if config.equalise:
        prefilters = {slow: (np.array([1.0]), np.array([1.0])),
                      fast: equaliser(loops[slow], loops[fast])}
        target = loops[slow]
    else:
        prefilters = {s: (np.array([1.0]), np.array([1.0])) for s in SIDES}
        target = loops[slow]
    bw = config.bandwidth_rad_s or AUTO_BANDWIDTH_FRACTION * target.bandwidth_rad_s()
    gains = gains_from_spec(bw, config.damping, speed_m_s)
    rho = cascade_check(gains, target, speed_m_s, config.latency_samples)
    return TrackingDesign(loops=dict(loops), slow=slow, prefilters=prefilters, gains=gains,
                          bandwidth_rad_s=bw, spectral_radius=rho)


# --- the expected motion of a plan ------------------------------------------------------------
@dataclass(frozen=True)
class ExpectedPath:
    """The plan as the equalised wheels are expected to drive it, per sample from the plan's
    tick 0: wheel speeds (``target`` loop applied to the plan's references, started in the
    steady state of the first one), body speed and poses (exact arcs of the trapezoid, as
    the plant and the odometry integrate)."""

    omega_left: NDArray[np.float64]
    omega_right: NDArray[np.float64]
    v: NDArray[np.float64]
    poses: NDArray[np.float64]

    @classmethod
    def of(cls, plan: Plan, target: WheelLoop, geometry: DriveGeometry,
           initial: tuple[float, float] = (0.0, 0.0)) -> 'ExpectedPath':
        settle = target.settling_samples(band=1e-4)
        refs = {}
        for side, r, r0 in (('left', plan.omega_left, initial[0]),
                            ('right', plan.omega_right, initial[1])):
            x = np.concatenate([r, np.full(settle + 1, r[-1])])
            zi = scipy.signal.lfilter_zi(target.num, target.den) * r0
            refs[side], _ = scipy.signal.lfilter(target.num, target.den, x, zi=zi)
        wl, wr = refs['left'], refs['right']
        poses = np.empty((wl.size, 3))
        pose = plan.start
        poses[0] = (pose.x, pose.y, pose.yaw)
        T = plan.t[1] - plan.t[0] if plan.t.size > 1 else target.sample_time_s
        for k in range(wl.size - 1):
            pose = advance_wheels(pose, (wl[k], wl[k + 1]), (wr[k], wr[k + 1]), T, geometry)
            poses[k + 1] = (pose.x, pose.y, pose.yaw)
        speed = np.array([body_velocity(a, b, geometry)[0] for a, b in zip(wl, wr, strict=True)])
        return cls(omega_left=wl, omega_right=wr, v=speed, poses=poses)

    @property
    def samples(self) -> int:
        return int(self.v.size)

    def at(self, j: float) -> tuple[Pose2D, float]:
        """Pose and speed at the (fractional) sample ``j``, linear between samples."""
        j = min(max(j, 0.0), self.samples - 1.0)
        i = min(int(math.floor(j)), self.samples - 2) if self.samples > 1 else 0
        f = j - i if self.samples > 1 else 0.0
        p0 = self.poses[i]
        p1 = self.poses[min(i + 1, self.samples - 1)]
        yaw = p0[2] + f * wrap_angle(p1[2] - p0[2])
        return (Pose2D(p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1]), yaw),
                float(self.v[i] + f * (self.v[min(i + 1, self.samples - 1)] - self.v[i])))


def lag_trimmed_plan(make_plan: Callable[[float], Plan], goal: Pose2D, target: WheelLoop,
                     geometry: DriveGeometry, initial: tuple[float, float] = (0.0, 0.0),
                     iterations: int = 4) -> tuple[Plan, ExpectedPath]:
    """The plan whose *expected* path ends at ``goal``, and that path.

    The wheel loops' lag acts on V and Omega alike, so it rounds the heading of every
    S-curve: the lateral offset is kept (the lag keeps the integral of the heading)
    but less of the path goes sideways, and the rover ends further along the line
    (10 cm for the paper's default mission and right wheel).  ``make_plan(trim)``
    plans with the final straight shortened by ``trim``; a few fixed-point steps on
    the along-line miss make it vanish.
    """
    trim = 0.0
    c, s = math.cos(goal.yaw), math.sin(goal.yaw)
    for _ in range(iterations):
        plan = make_plan(trim)
        expected = ExpectedPath.of(plan, target, geometry, initial)
        x, y, _ = expected.poses[-1]
        miss = c * (x - goal.x) + s * (y - goal.y)
        if abs(miss) < 1e-5:
            break
        trim += miss
    return plan, expected


def pose_error(expected: Pose2D, actual: Pose2D) -> tuple[float, float, float]:
    """``(e_x, e_y, e_theta)``: the expected pose seen from the actual one, in its frame."""
    dx, dy = expected.x - actual.x, expected.y - actual.y
    c, s = math.cos(actual.yaw), math.sin(actual.yaw)
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(expected.yaw - actual.yaw)


def limit_twist(v_m_s: float, w_rad_s: float, geometry: DriveGeometry, lo: float,
                hi: float) -> tuple[float, float, bool]:
    """Keep both wheels within ``[lo, hi]`` rad/s.

    Above ``hi``: V and Omega scaled together, so the curvature (the path) stays.
    Below ``lo`` (wheels that cannot reverse): no scaling changes a wheel's sign, so
    the turn is kept and V raised until the inner wheel sits at ``lo``: the rover
    pivots on it (this happens only at low speed, where a heading correction asks
    for a tighter turn than ``H / 2``).
    """
    limited = False
    r, half = geometry.wheel_radius_m, geometry.track_m / 2.0
    wl, wr = wheels_from_twist(v_m_s, w_rad_s, geometry)
    if min(wl, wr) < lo:
        limited = True
        v_m_s = lo * r + abs(w_rad_s) * half
        wl, wr = wheels_from_twist(v_m_s, w_rad_s, geometry)
    top = max(wl, wr)
    if top > hi:
        scale = hi / top
        v_m_s, w_rad_s, limited = v_m_s * scale, w_rad_s * scale, True
    return v_m_s, w_rad_s, limited


# --- the tracker ------------------------------------------------------------------------------
@dataclass
class TrackingStatus:
    """What the planner reports on ``plan/status`` (errors in m and rad)."""

    mode: str = 'closed_loop'
    weight: float = 0.0                 # 1: closed loop in force, 0: open loop
    pose_ok: bool = False
    pose_problem: str = 'no pose yet'
    along_track_m: float = math.nan
    cross_track_m: float = math.nan
    heading_rad: float = math.nan
    max_along_track_m: float = 0.0
    max_cross_track_m: float = 0.0
    max_heading_rad: float = 0.0
    phase: str = 'plan'                 # plan, approach, done, stopped
    goal_reached: bool | None = None
    goal_error_m: float = math.nan
    goal_heading_error_rad: float = math.nan
    limited_ticks: int = 0
    replans: int = 0
    stop_reason: str = ''

    def to_dict(self) -> dict:
        def num(x):
            return None if isinstance(x, float) and not math.isfinite(x) else x
        return {k: num(getattr(self, k)) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class PoseSample:
    """A pose of the rover at the (fractional) plan sample ``j``."""

    pose: Pose2D
    j: float


def pose_problem(pose: Pose2D, covariance: ArrayLike | None, frame: str, want_frame: str,
                 age_s: float, max_age_s: float) -> str:
    """Why a pose cannot be tracked ('' if it can): not finite (or beyond the magnitude
    the maths can square), a covariance that is not finite, another frame, or too old."""
    if not all(math.isfinite(x) for x in (pose.x, pose.y, pose.yaw)):
        return 'pose is not finite'
    if max(abs(pose.x), abs(pose.y)) > v.MAX_MAGNITUDE:
        return f'pose is beyond +-{v.MAX_MAGNITUDE:g} m'
    if covariance is not None and not np.all(np.isfinite(np.asarray(covariance, dtype=float))):
        return 'pose covariance is not finite'
    if frame and frame != want_frame:
        return f'pose in frame {frame!r}, expected {want_frame!r}'
    if age_s > max_age_s:
        return f'pose is {age_s:.3g} s old (more than tracking.max_pose_age_s {max_age_s:g})'
    return ''


@dataclass
class TrackerOutput:
    """One tick's references; ``finished``: 0 for good; ``replan``: why the plan should be
    made anew from the pose just tracked ('' if not)."""

    omega_left: float
    omega_right: float
    finished: bool
    replan: str = ''


class PlanTracker:
    """Wheel references per tick: the plan's, corrected from the pose and equalised.

    One per planner; :meth:`set_plan` starts a plan (a replan keeps the prefilters'
    state, so the references stay continuous), :meth:`step` gives tick ``k``'s
    references from the newest valid pose.  Switching mode, or losing the pose,
    fades the correction in or out over ``blend_s`` (no jump): the output is
    ``w * closed + (1 - w) * open``, with ``w`` moving toward 1 (closed loop with a
    valid pose) or 0 at ``T / blend_s`` per tick.
    """

    def __init__(self, design: TrackingDesign | None, config: TrackingConfig,
                 geometry: DriveGeometry, sample_time_s: float, max_wheel_speed_rad_s: float,
                 max_accel_m_s2: float) -> None:
        self.geometry = geometry
        self.T = sample_time_s
        self.hi = max_wheel_speed_rad_s
        self.max_accel = max_accel_m_s2
        self.design = design
        self.config = config
        self._filters = {s: StreamFilter(*(design.prefilters[s] if design else ([1.0], [1.0])))
                         for s in SIDES}
        self.status = TrackingStatus(mode=config.mode)
        self.plan: Plan | None = None
        self.expected: ExpectedPath | None = None
        self._initial = (0.0, 0.0)
        self._goal = Pose2D()
        self._correction = (0.0, 0.0)
        self._stop_from: tuple[float, float] | None = None
        self._last_cmd = (0.0, 0.0)                # the twist commanded last
        self._stopped = False
        self._settled = 0
        self._creep: bool = True                   # the final approach's two corrections
        self._turn: float | None = None

    def reconfigure(self, design: TrackingDesign | None, config: TrackingConfig) -> None:
        """New gains or settings; the prefilters restart only if they changed (bumpless
        otherwise, and a new prefilter starts in the steady state of its last input)."""
        if design is not None and (self.design is None or any(
                not (np.array_equal(design.prefilters[s][0], self.design.prefilters[s][0])
                     and np.array_equal(design.prefilters[s][1], self.design.prefilters[s][1]))
                for s in SIDES)):
            self._filters = {s: StreamFilter(*design.prefilters[s]) for s in SIDES}
        self.design = design
        self.config = config
        self.status.mode = config.mode
        if self.plan is not None and design is not None:
            self.expected = ExpectedPath.of(self.plan, design.loops[design.slow], self.geometry,
                                            self._initial)

    def expected_wheels(self, k: int) -> tuple[float, float]:
        """The wheel speeds expected at the plan's sample ``k`` (0, 0 without a design)."""
        if self.expected is None:
            return (0.0, 0.0)
        i = min(max(k, 0), self.expected.samples - 1)
        return float(self.expected.omega_left[i]), float(self.expected.omega_right[i])

    def set_plan(self, plan: Plan, initial: tuple[float, float] = (0.0, 0.0),
                 goal: Pose2D | None = None, expected: ExpectedPath | None = None) -> None:
        """Start ``plan`` with the wheels expected at ``initial`` (rad/s): at rest for the
        first plan, :meth:`expected_wheels` of the old plan's tick for a replan.  ``goal``
        is where the plan is meant to end (default its end pose; a lag-trimmed plan's
        references end short of it), ``expected`` its expected path if already made."""
        self.plan = plan
        self._goal = goal or plan.end_pose
        self._initial = initial
        if expected is None and self.design is not None:
            expected = ExpectedPath.of(plan, self.design.loops[self.design.slow], self.geometry,
                                       initial)
        self.expected = expected
        if self.status.phase in ('done', 'stopped'):
            for s, w in zip(SIDES, initial, strict=True):
                self._filters[s].reset(w)
        self.status.phase = 'plan'
        self._settled = 0
        self._creep, self._turn = True, None
        self.status.goal_reached = None
        self.status.stop_reason = ''
        self._stop_from = None
        self._stopped = False

    @property
    def goal(self) -> Pose2D:
        return self._goal

    def _target_weight(self, pose_ok: bool) -> float:
        return 1.0 if (self.config.mode == 'closed_loop' and pose_ok and self.design is not None
                       and self.status.phase in ('plan', 'approach')) else 0.0

    def step(self, k: int, pose: PoseSample | None, problem: str = '') -> TrackerOutput:
        """References for the plan's tick ``k`` from the newest pose (None, or ``problem``
        set, if there is none usable)."""
        plan, st, cfg = self.plan, self.status, self.config
        n = plan.t.size
        if self._stop_from is not None:
            return self._stopping()
        in_plan = k < n
        v_p = float(plan.v[k]) if in_plan else 0.0
        wl_p, wr_p = ((float(plan.omega_left[k]), float(plan.omega_right[k])) if in_plan
                      else (0.0, 0.0))
        w_p = body_velocity(wl_p, wr_p, self.geometry)[1]
        replan = ''
        st.pose_ok = pose is not None and not problem and self.expected is not None
        st.pose_problem = '' if st.pose_ok else (problem or ('no pose yet' if pose is None
                                                             else 'no wheel-loop design yet'))
        if not in_plan and st.phase == 'plan':
            st.phase = 'approach'
        settle_k = (self.expected.samples if self.expected is not None else n)
        final = st.phase == 'approach' and k >= settle_k
        if st.pose_ok:
            g = self.design.gains
            if final:
                # The expected motion is over: settle on the goal itself, with one
                # correction of each kind that never turns back (chasing a pose estimate
                # that wanders at rest would walk the rover off): creep forward (the
                # wheels do not reverse) while beyond the position tolerance and short of
                # the goal; turn on the spot (Kanayama's heading term fades with the
                # speed) until within half the heading tolerance or past the goal heading.
                ex, ey, eth = pose_error(self.goal, pose.pose)
                cap = APPROACH_SPEED_FRACTION * float(np.max(np.abs(plan.v)))
                if self._creep and not (math.hypot(ex, ey) > cfg.xy_goal_tolerance_m and ex > 0):
                    self._creep = False
                if self._turn is None:
                    self._turn = math.copysign(1.0, eth)
                if self._turn and (abs(eth) <= APPROACH_AIM * cfg.yaw_goal_tolerance_rad
                                   or math.copysign(1.0, eth) != self._turn):
                    self._turn = 0.0
                dv = min(g.k_x * ex, cap) if self._creep else 0.0
                dw = self.design.bandwidth_rad_s * math.sin(eth) if self._turn else 0.0
            else:
                exp_pose, v_r = self.expected.at(pose.j)
                ex, ey, eth = pose_error(exp_pose, pose.pose)
                dv = v_r * (math.cos(eth) - 1.0) + g.k_x * ex
                dw = v_r * (g.k_y * ey + g.k_theta * math.sin(eth))
            self._record(ex, ey, eth)
            self._correction = (dv, dw)
            if (abs(ey) > cfg.max_cross_track_m and st.weight > 0.0 and not final
                    and st.phase in ('plan', 'approach')):
                why = (f'cross-track error {ey:+.3f} m beyond tracking.max_cross_track_m '
                       f'{cfg.max_cross_track_m:g}')
                if st.replans >= cfg.max_replans:
                    return self._start_stop(f'{why}, after {st.replans} replans')
                st.replans += 1
                replan = why
        if final:
            # Done once nothing has been left to correct for goal_settle_s (a fused pose
            # keeps improving at rest and may show that the rover is not there yet), or
            # at the timeout; the goal counts as reached within the tolerances then.
            idle = st.pose_ok and self._correction == (0.0, 0.0)
            self._settled = self._settled + 1 if idle else 0
            if (self._settled * self.T >= cfg.goal_settle_s or st.weight == 0.0
                    or k >= settle_k + cfg.approach_timeout_s / self.T):
                st.phase = 'done'
                st.goal_reached = self._goal_check(pose)
        target = self._target_weight(st.pose_ok)
        step = self.T / cfg.blend_s
        st.weight = min(target, st.weight + step) if target > st.weight else max(target, st.weight - step)
        dv, dw = self._correction
        if st.phase == 'done':
            dv = dw = 0.0
        v_c, w_c, limited = limit_twist(v_p + dv, w_p + dw, self.geometry,
                                        self.config.min_wheel_speed_rad_s, self.hi)
        st.limited_ticks += int(limited)
        self._last_cmd = (v_c, w_c)
        wl_c, wr_c = wheels_from_twist(v_c, w_c, self.geometry)
        eq = {'left': self._filters['left'](wl_c), 'right': self._filters['right'](wr_c)}
        w = st.weight
        out_l = w * eq['left'] + (1.0 - w) * wl_p
        out_r = w * eq['right'] + (1.0 - w) * wr_p
        if st.phase == 'done' and w == 0.0:
            out_l = out_r = 0.0
        lo = self.config.min_wheel_speed_rad_s
        out_l, out_r = min(max(out_l, lo), self.hi), min(max(out_r, lo), self.hi)
        return TrackerOutput(out_l, out_r, finished=st.phase == 'done' and out_l == out_r == 0.0,
                             replan=replan)

    def _goal_check(self, pose: PoseSample | None, fraction: float = 1.0) -> bool | None:
        """Within ``fraction`` of the goal tolerances (None: no pose to tell)."""
        st = self.status
        if pose is None or not st.pose_ok:
            return None
        goal = self.goal
        st.goal_error_m = math.hypot(goal.x - pose.pose.x, goal.y - pose.pose.y)
        st.goal_heading_error_rad = wrap_angle(goal.yaw - pose.pose.yaw)
        return (st.goal_error_m <= fraction * self.config.xy_goal_tolerance_m
                and abs(st.goal_heading_error_rad) <= fraction * self.config.yaw_goal_tolerance_rad)

    def _record(self, ex: float, ey: float, eth: float) -> None:
        st = self.status
        st.along_track_m, st.cross_track_m, st.heading_rad = ex, ey, eth
        st.max_along_track_m = max(st.max_along_track_m, abs(ex))
        st.max_cross_track_m = max(st.max_cross_track_m, abs(ey))
        st.max_heading_rad = max(st.max_heading_rad, abs(eth))

    def stop(self, reason: str) -> None:
        """Brake from the motion commanded last (the next :meth:`step` starts it)."""
        st = self.status
        st.phase, st.stop_reason, st.goal_reached = 'stopped', reason, False
        self._stop_from = self._last_cmd
        self._stopped = False

    def _start_stop(self, reason: str) -> TrackerOutput:
        self.stop(reason)
        return self._stopping()

    def _stopping(self) -> TrackerOutput:
        """Brake at the plan's deceleration along the curvature commanded last, through the
        equalising prefilters (unequal wheels braking apart would turn the rover), then
        hold exactly 0 once both references are below 1e-4 rad/s."""
        self.status.weight = 0.0
        if self._stopped:
            return TrackerOutput(0.0, 0.0, finished=True)
        v0, w0 = self._stop_from
        v1 = max(0.0, v0 - self.max_accel * self.T)
        w1 = w0 * (v1 / v0) if v0 > 0 else 0.0
        self._stop_from = (v1, w1)
        wl, wr = wheels_from_twist(v1, w1, self.geometry)
        if self.design is not None:
            wl, wr = self._filters['left'](wl), self._filters['right'](wr)
        if v1 == 0.0 and max(abs(wl), abs(wr)) < 1e-4:
            self._stopped = True
            return TrackerOutput(0.0, 0.0, finished=True)
        lo = self.config.min_wheel_speed_rad_s
        wl, wr = min(max(wl, lo), self.hi), min(max(wr, lo), self.hi)
        return TrackerOutput(wl, wr, finished=False)
