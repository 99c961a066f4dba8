"""The pose loop's design: Kanayama's gains from a specification, checked on the cascade.

Pure numpy/scipy (no rclpy).  Kanayama's law (Kanayama, Kimura, Miyazaki,
Noguchi, "A stable tracking control method for an autonomous mobile robot", ICRA
1990): with the error ``(e_x, e_y, e_theta)`` in the rover's frame,
``v = v_r cos e_theta + k_x e_x``, ``omega = omega_r + v_r (k_y e_y + k_theta sin e_theta)``,
asymptotically stable for ``k_x, k_y, k_theta > 0`` on the ideal unicycle.  The
gains come from a specification (:func:`gains_from_spec`), and
:func:`cascade_check` checks them on the linearised error dynamics *with* the
wheel loops' transfer functions and the pose's latency in the loop, which is what
the ideal-unicycle result leaves out.  :func:`design_tracking` puts the equaliser
and the gains together for a pair of wheel loops.

Why hand-written: no library designs tracking control of a unicycle over
identified discrete wheel loops; the realisations are ``scipy.signal.tf2ss``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal
from numpy.typing import NDArray

from pip_rover_common import validate as v
from pip_rover_common.params import MIN_WHEEL_SPEED_RAD_S, check, setting, shared

from .wheel_loops import SIDES, TrackingError, WheelLoop, equalising_prefilters


MODES = ('closed_loop', 'open_loop')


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
    ago (the pose of the previous sample, as the graph runs), pass through ``loop`` to the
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

    mode: str = setting('closed_loop', 'closed_loop: track the pose; open_loop: the plan\'s '
                        'references alone (the paper)', choices=MODES)
    equalise: bool = setting(True, 'pass the faster wheel\'s reference through G_slow/G_fast')
    preview: bool = setting(True, 'the references lead the plan by the slower wheel loop\'s '
                            'mean delay, so that the rover drives the plan on time')
    bandwidth_rad_s: float = setting(0.0, 'the pose loop\'s bandwidth (0: half the slower '
                                     'wheel loop\'s)', unit='rad/s', range=(0.0, 100.0))
    damping: float = setting(1.0, 'the lateral error\'s damping ratio', range=(0.05, 10.0))
    blend_s: float = setting(1.0, 'fade time of a mode switch or a lost pose', unit='s',
                             range=(0.05, 60.0))
    xy_goal_tolerance_m: float = setting(0.05, 'goal reached within this distance', unit='m',
                                         range=(1e-4, 100.0))
    yaw_goal_tolerance_rad: float = setting(0.00873, 'goal reached within this heading '
                                            '(0.5 deg)', unit='rad', range=(1e-5, 3.2))
    max_cross_track_m: float = setting(0.2, 'cross-track error budgeted in the corridor; '
                                       'beyond it the plan is made anew from the rover\'s pose',
                                       unit='m', range=(0.001, 10.0))
    max_replans: int = setting(3, 'replans for the cross-track error; one more stops the rover',
                               range=(0, 1000))
    max_pose_age_s: float = setting(0.25, 'wall time a sample\'s pose may come after its joint '
                                    'states; later, the sample is answered without it (open '
                                    'loop)', unit='s', range=(0.001, 60.0))
    approach_timeout_s: float = setting(20.0, 'after the plan, time to settle on the goal '
                                        'before stopping short', unit='s', range=(0.05, 3600.0))
    goal_settle_s: float = setting(2.0, 'the final approach holds within half the goal '
                                   'tolerances this long before it ends', unit='s',
                                   range=(0.0, 600.0))
    min_wheel_speed_rad_s: float = shared(MIN_WHEEL_SPEED_RAD_S)

    def __post_init__(self) -> None:
        check(self, 'tracking.')


AUTO_BANDWIDTH_FRACTION = 0.5
#: Samples between a pose and the references made from it: the planner answers sample k
#: with the references of sample k+1 (:mod:`.session`), in real time and lock step alike.
POSE_LATENCY_SAMPLES = 1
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
    #: How many samples ahead of the plan the references are taken (``preview``: the
    #: slower loop's mean delay, rounded; else 0).
    preview_samples: int = 0
    #: The speed the gains are designed for (the cruise speed).
    speed_m_s: float = 0.0

    def gains_at(self, speed_m_s: float) -> tuple[float, float]:
        """``(k_y, k_theta)`` scheduled for a reference speed below the design speed: the
        gains :func:`gains_from_spec` gives at that speed, so that the linearised lateral
        error has the same poles in time at any speed (with ``e_y / V`` for ``e_y`` the
        cascade's matrix is the design speed's), and decays over a quarter of the
        distance at a quarter of the speed.  At or above the design speed, the gains.
        Held at a floor speed ``f`` below it (:meth:`.tracking.PlanTracker._track`), they
        are at a speed ``V < f`` the design's gains at ``V V_d / f`` (the same change of
        variable), a speed the design's check covers."""
        g = self.gains
        if not 0.0 < speed_m_s < self.speed_m_s:
            return g.k_y, g.k_theta
        f = self.speed_m_s / speed_m_s
        return g.k_y * f * f, g.k_theta * f

    def describe(self) -> str:
        g = self.gains
        return (f'tracking: both wheels as the {self.slow} loop '
                f'({self.loops[self.slow].settling_samples()} samples to settle), bandwidth '
                f'{self.bandwidth_rad_s:.3g} rad/s, k_x {g.k_x:.4g} 1/s, k_y {g.k_y:.4g} 1/m^2, '
                f'k_theta {g.k_theta:.4g} 1/m, cascade spectral radius {self.spectral_radius:.4f}'
                + (f', references {self.preview_samples} samples ahead of the plan'
                   if self.preview_samples else ''))


def design_tracking(loops: dict[str, WheelLoop], config: TrackingConfig,
                    speed_m_s: float) -> TrackingDesign:
    """The prefilters and gains for a pair of wheel loops; raises TrackingError if unstable."""
    if set(loops) != set(SIDES):
        raise TrackingError(f'tracking needs both wheel loops, found {sorted(loops)}')
    T = {loops[s].sample_time_s for s in SIDES}
    if len(T) != 1:
        raise TrackingError(f'the wheel loops have different sample times {sorted(T)}')
    slow, prefilters = equalising_prefilters(loops, config.equalise)
    target = loops[slow]
    bw = config.bandwidth_rad_s or AUTO_BANDWIDTH_FRACTION * target.bandwidth_rad_s()
    gains = gains_from_spec(bw, config.damping, speed_m_s)
    rho = cascade_check(gains, target, speed_m_s, POSE_LATENCY_SAMPLES)
    preview = int(round(target.mean_delay_samples())) if config.preview else 0
    return TrackingDesign(loops=dict(loops), slow=slow, prefilters=prefilters, gains=gains,
                          bandwidth_rad_s=bw, spectral_radius=rho, preview_samples=max(0, preview),
                          speed_m_s=speed_m_s)
