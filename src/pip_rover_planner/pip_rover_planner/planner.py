"""Obstacle-avoidance path planning: lines and circular arcs, timed, as wheel references.

Pure numpy (no rclpy).  The manoeuvre is the lane change of the paper's
Figure 1: leave the original line with an S-curve of two arcs, pass the
obstacle on a parallel line, return with a mirrored S-curve, and go on to the
goal on the original line and heading.

Geometry is worked in the *path frame*: x along the original line from the
start, y to its left.  The obstacle is a footprint polygon (a cube of side s is
an axis-aligned square); what counts is its extent in that frame, so any
footprint orientation is handled conservatively.

Collision freedom by construction: the rover's centre keeps a distance
``w`` (:attr:`PlannerConfig.corridor_m`: half the rover's width, the clearance,
the tracking budget and the stream's sampling margin) from the footprint's
bounding box.  The
outgoing S-curve ends ``w`` before the obstacle's near face and the return one
starts ``w`` after its far face, so every point of the S-curves is at least
``w`` away along x, and the passing line is ``w`` away along y.  The clearance
actually achieved is then measured on the sampled path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from pip_rover_common import validate as v
from pip_rover_common.params import (MAX_WHEEL_SPEED_RAD_S, SAMPLE_RATE_HZ, WHEEL_RADIUS_STD_REL,
                                     check, setting, shared)
from pip_rover_common.kinematics import DriveGeometry, Pose2D, integrate_poses, wheels_from_twist

MAX_OBSTACLE_SIDE_M = 3.0       # the paper: the cube's side does not exceed 3 m


class PlanningError(ValueError):
    """The obstacle cannot be avoided; the plan that comes with it stops the rover before it."""

    def __init__(self, message: str, stop_plan: 'Plan') -> None:
        super().__init__(message)
        self.stop_plan = stop_plan


@dataclass(frozen=True)
class Obstacle:
    """A footprint polygon in the world frame (at least 3 vertices)."""

    vertices: tuple[tuple[float, float], ...]

    @classmethod
    def cube(cls, x: float, y: float, side: float) -> 'Obstacle':
        v.real_scalar('obstacle.size', side, positive=True)
        h = side / 2.0
        return cls(((x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h)))

    def __post_init__(self) -> None:
        if len(self.vertices) < 3:
            raise ValueError(f'an obstacle footprint needs at least 3 vertices, found {len(self.vertices)}')
        if not all(math.isfinite(c) for v in self.vertices for c in v):
            raise ValueError('obstacle vertices must be finite')

    @property
    def array(self) -> NDArray[np.float64]:
        return np.asarray(self.vertices, dtype=float)

    def distance(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Distance from each point (N x 2) to the polygon (0 inside)."""
        P = np.atleast_2d(points)
        V = self.array
        x, y = P[:, 0], P[:, 1]
        # The nearest point of each edge, and the least squared distance to one: the
        # square root once, of the least (it is monotonic, so the same values as the
        # least of the norms), in columns (each plan asks this of every sample).
        d2 = np.full(P.shape[0], np.inf)
        for a, b in zip(V, np.roll(V, -1, axis=0), strict=False):
            ab = b - a
            t = ((P - a) @ ab) / max(ab @ ab, 1e-300)
            np.clip(t, 0.0, 1.0, out=t)
            dx, dy = x - (a[0] + t * ab[0]), y - (a[1] + t * ab[1])
            np.minimum(d2, dx * dx + dy * dy, out=d2)
        d = np.sqrt(d2)
        d[_inside(P, V)] = 0.0
        return d


def _inside(P: NDArray, V: NDArray) -> NDArray:
    x, y = P[:, 0], P[:, 1]
    inside = np.zeros(P.shape[0], dtype=bool)
    for (x1, y1), (x2, y2) in zip(V, np.roll(V, -1, axis=0), strict=False):
        cond = (y1 > y) != (y2 > y)
        with np.errstate(divide='ignore', invalid='ignore'):
            xint = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= cond & (x < xint)
    return inside


#: The longest plan, in s (72 000 samples at 20 Hz).
MAX_PLAN_S = 3600.0


@dataclass(frozen=True)
class PlannerConfig:
    """Everything the planner needs besides the start and the obstacle."""

    geometry: DriveGeometry = field(default_factory=DriveGeometry)
    cruise_speed_m_s: float = setting(0.4, 'cruise speed V', unit='m/s', range=(0.001, 10.0))
    max_wheel_speed_rad_s: float = shared(MAX_WHEEL_SPEED_RAD_S)
    min_turn_radius_m: float = setting(1.0, 'smallest turn radius', unit='m',
                                       range=(0.0, 1000.0))
    max_arc_angle_deg: float = setting(45.0, 'largest angle of each arc of an S-curve',
                                       unit='deg', range=(1.0, 90.0))
    max_accel_m_s2: float = setting(0.2, 'start and stop ramps', unit='m/s^2',
                                    range=(0.001, 100.0))
    goal_distance_m: float = setting(20.0, 'goal distance along the start heading', unit='m',
                                     range=(0.01, 1e6))
    clearance_m: float = setting(0.3, 'gap kept between the rover\'s side and the obstacle',
                                 unit='m', range=(0.0, 100.0))
    rover_half_width_m: float = setting(0.3, 'half the rover\'s width', unit='m',
                                        range=(0.01, 10.0))
    #: The loop's sample time (from ``sample_rate_hz``).
    sample_time_s: float = 1.0 / SAMPLE_RATE_HZ.default
    #: The cross-track error the corridor allows for (``tracking.max_cross_track_m``).
    tracking_budget_m: float = 0.0
    clearance_sigmas: float = setting(
        3.0, 'the pass also keeps this many standard deviations of the lateral position '
        'the pose estimate expects to have beside the obstacle (0: none)', range=(0.0, 10.0))
    #: How well the wheel radius is known: the margin covers what it can do by the pass.
    wheel_radius_std_rel: float = shared(WHEEL_RADIUS_STD_REL)
    final_approach_m: float = setting(
        0.0, 'the plan\'s last metres are driven at final_approach_speed_m_s, and tracked with '
        'the gains scheduled on the speed: the lateral error then decays over a shorter '
        'distance and more fixes see it (0: none)', unit='m', range=(0.0, 100.0))
    final_approach_speed_m_s: float = setting(
        0.1, 'speed of the final approach (at most cruise_speed_m_s)', unit='m/s',
        range=(0.001, 10.0))
    #: ``clearance_sigmas`` standard deviations, in m (the plan session sets it from the
    #: pose covariance, :func:`.odometry.lateral_variance_ahead`).
    uncertainty_margin_m: float = 0.0

    def __post_init__(self) -> None:
        check(self)
        v.real_scalar('sample_time_s', self.sample_time_s, positive=True)
        v.real_scalar('tracking_budget_m', self.tracking_budget_m, nonnegative=True)
        v.real_scalar('uncertainty_margin_m', self.uncertainty_margin_m, nonnegative=True)
        if self.final_approach_m > 0.0 and self.final_approach_speed_m_s > self.cruise_speed_m_s:
            raise ValueError(f'final_approach_speed_m_s {self.final_approach_speed_m_s} is above '
                             f'cruise_speed_m_s {self.cruise_speed_m_s}: lower it')
        top = self.cruise_speed_m_s / self.geometry.wheel_radius_m
        if top > self.max_wheel_speed_rad_s:
            raise ValueError(f'cruise speed {self.cruise_speed_m_s} m/s needs {top:.3f} rad/s at '
                             f'the wheels, above max_wheel_speed_rad_s {self.max_wheel_speed_rad_s}')
        # A plan is sampled (and replanned, and tracked) whole: bound its size. The detour
        # round an obstacle adds at most half the distance again.
        duration = (1.5 * self.goal_distance_m / self.cruise_speed_m_s
                    + self.cruise_speed_m_s / self.max_accel_m_s2)
        if self.final_approach_m > 0.0:
            duration += self.final_approach_m / self.final_approach_speed_m_s
        if duration > MAX_PLAN_S:
            raise ValueError(f'a plan of goal_distance_m {self.goal_distance_m:g} m at '
                             f'cruise_speed_m_s {self.cruise_speed_m_s:g} m/s could last '
                             f'{duration:.0f} s; plans are limited to {MAX_PLAN_S:.0f} s '
                             f'({MAX_PLAN_S / self.sample_time_s:.0f} samples): set a nearer goal '
                             f'or a higher cruise speed')

    @property
    def corridor_m(self) -> float:
        """``w``: the distance the planned centre line keeps from the obstacle.

        Half the rover's width and the clearance, plus ``tracking_budget_m`` (the
        cross-track error the rover is allowed off the plan, so that the clearance
        holds for the rover, not only for its plan), plus ``uncertainty_margin_m`` (how
        far the pose estimate itself may be off, so that it holds in truth, not only
        for the estimate), plus :attr:`stream_margin_m`.
        """
        return (self.rover_half_width_m + self.clearance_m + self.tracking_budget_m
                + self.uncertainty_margin_m + self.stream_margin_m)

    @property
    def stream_margin_m(self) -> float:
        """How far the sampled stream can cut inside the lines and arcs: a sample that
        straddles two segments moves along one arc of their blended curvature, off the
        two by at most ``ds^2 |dk| / 8`` with ``ds = V T`` and ``|dk| <= 2 / R_min``."""
        ds = self.cruise_speed_m_s * self.sample_time_s
        return ds * ds / (4.0 * self.min_arc_radius_m())

    def min_arc_radius_m(self) -> float:
        """Smallest radius with both wheels in [0, omega_max] at cruise speed."""
        r, H = self.geometry.wheel_radius_m, self.geometry.track_m
        ratio = self.max_wheel_speed_rad_s * r / self.cruise_speed_m_s - 1.0
        wheel_limit = math.inf if ratio <= 0 else H / (2.0 * ratio)
        return max(self.min_turn_radius_m, H / 2.0, wheel_limit)


@dataclass(frozen=True)
class Segment:
    """A straight line (``curvature`` 0) or an arc of signed curvature (> 0 turns left)."""

    length_m: float
    curvature: float = 0.0


@dataclass(frozen=True)
class Plan:
    """A timed path and its wheel-speed references.

    ``poses`` and the reference arrays are per sample (``t_k = k T``); the last
    sample is the end pose at rest.  ``status`` is ``'straight'``, ``'avoid'``
    or ``'stop'`` (a plan that stops before an unavoidable obstacle).
    """

    start: Pose2D
    segments: tuple[Segment, ...]
    t: NDArray[np.float64]
    s: NDArray[np.float64]
    v: NDArray[np.float64]
    poses: NDArray[np.float64]          # N x 3: x, y, yaw (world frame)
    omega_left: NDArray[np.float64]
    omega_right: NDArray[np.float64]
    min_clearance_m: float
    status: str
    message: str = ''
    #: The speed of the plan's final approach (``final_approach_m``), 0 if it has none.
    approach_speed_m_s: float = 0.0

    @cached_property
    def per_sample(self) -> tuple[list, list, list, list]:
        """``(poses, v, omega_left, omega_right)`` per sample as lists of Python floats, for
        the tracker and the session to read a sample a tick: indexing a numpy array and
        its scalars' arithmetic cost several times a list's and a float's (the same
        values)."""
        return (self.poses.tolist(), self.v.tolist(), self.omega_left.tolist(),
                self.omega_right.tolist())

    @property
    def end_pose(self) -> Pose2D:
        x, y, yaw = self.poses[-1]
        return Pose2D(float(x), float(y), float(yaw))

    @property
    def length_m(self) -> float:
        return float(sum(seg.length_m for seg in self.segments))

    def segment_at(self, s: float) -> tuple[int, Segment]:
        """The segment under arc length ``s`` and its index; a plan with no segments (a
        stop plan made at the stop point) is one straight of length 0, index -1."""
        if not self.segments:
            return -1, Segment(0.0)
        acc = 0.0
        for i, seg in enumerate(self.segments):
            acc += seg.length_m
            if s < acc - 1e-12:
                return i, seg
        return len(self.segments) - 1, self.segments[-1]


# --- geometry in the path frame ---------------------------------------------------------------
def _s_curve(dy: float, radius: float) -> tuple[Segment, Segment, float]:
    """Two arcs moving the path sideways by ``dy`` (left if > 0); returns them and their x length."""
    theta = math.acos(1.0 - abs(dy) / (2.0 * radius))
    sign = 1.0 if dy > 0 else -1.0
    arc = radius * theta
    return (Segment(arc, sign / radius), Segment(arc, -sign / radius),
            2.0 * radius * math.sin(theta))


def _s_curve_radius(dy: float, cfg: PlannerConfig) -> float:
    """The smallest allowed radius whose S-curve for ``dy`` stays within the arc-angle limit."""
    theta_max = math.radians(cfg.max_arc_angle_deg)
    need = abs(dy) / (2.0 * (1.0 - math.cos(theta_max)))
    return max(cfg.min_arc_radius_m(), need)


def _path_frame(start: Pose2D, points: NDArray) -> NDArray:
    c, s = math.cos(start.yaw), math.sin(start.yaw)
    d = points - np.array([start.x, start.y])
    return np.column_stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c])


def _lane_segments(x_from: float, y_from: float, x_to: float, y_to: float,
                   cfg: PlannerConfig, *, curve_first: bool = False) -> list[Segment] | None:
    """An S-curve from lateral ``y_from`` to ``y_to`` and a straight, between ``x_from`` and ``x_to``.

    The straight comes first (the curve ends at ``x_to``) unless ``curve_first``.
    None when the S-curve does not fit.
    """
    if abs(y_to - y_from) < 1e-9:
        return [Segment(x_to - x_from)] if x_to >= x_from else None
    a1, a2, dx = _s_curve(y_to - y_from, _s_curve_radius(y_to - y_from, cfg))
    straight = x_to - x_from - dx
    if straight < -1e-9:
        return None
    line = [Segment(straight)] if straight > 1e-9 else []
    return [a1, a2] + line if curve_first else line + [a1, a2]


def plan_path(start: Pose2D, obstacle: Obstacle | None, cfg: PlannerConfig, *,
              start_offset_m: float = 0.0, start_speed_m_s: float = 0.0,
              line_origin: Pose2D | None = None, end_trim_m: float = 0.0) -> Plan:
    """Plan from ``start`` to the goal ``goal_distance_m`` along the original line.

    Parameters
    ----------
    start : Pose2D
        Where the rover is.  Its heading must be parallel to the original line.
    obstacle : Obstacle or None
    cfg : PlannerConfig
    start_offset_m : float
        Replanning: the rover's lateral offset from the original line.
    start_speed_m_s : float
        Replanning: its current speed (the profile starts there).
    line_origin : Pose2D, optional
        Replanning: the original line's start pose (its heading is the line's);
        default ``start``.
    end_trim_m : float
        Shorten the final straight by this much (:func:`.expected_path.lag_trimmed_plan`:
        the wheel loops' lag, which rounds the S-curves, carries the rover that
        much further along the line).  Ignored if the plan ends on an arc.

    Raises
    ------
    PlanningError
        The obstacle is larger than 3 m, or too close to pass; its
        ``stop_plan`` stops the rover ``w`` before the obstacle.
    """
    origin = line_origin or start
    x0 = float(_path_frame(origin, np.array([[start.x, start.y]]))[0, 0])
    D = cfg.goal_distance_m
    w = cfg.corridor_m
    segs: list[Segment]
    status = 'straight'
    message = ''
    if obstacle is not None:
        pf = _path_frame(origin, obstacle.array)
        xmin, xmax = float(pf[:, 0].min()), float(pf[:, 0].max())
        ymin, ymax = float(pf[:, 1].min()), float(pf[:, 1].max())
        side = max(xmax - xmin, ymax - ymin)
        in_way = xmax > x0 - w and xmin < D + w and ymin < w and ymax > -w
        if in_way:
            if side > MAX_OBSTACLE_SIDE_M + 1e-9:
                raise PlanningError(f'obstacle of {side:.2f} m is larger than the {MAX_OBSTACLE_SIDE_M} m '
                                    'the manoeuvre is made for; stopping before it',
                                    _stop_plan(start, x0, xmin - w, start_speed_m_s, cfg,
                                               obstacle, end_trim_m))
            # Pass on the side that needs the smaller offset (left on a tie).
            y_left, y_right = ymax + w, ymin - w
            y_pass = y_left if abs(y_left) <= abs(y_right) else y_right
            out = _lane_segments(x0, start_offset_m, xmin - w, y_pass, cfg)
            back = _lane_segments(xmax + w, y_pass, D, 0.0, cfg, curve_first=True)
            if out is None or back is None:
                where = 'too close to the rover' if out is None else 'too close to the goal'
                raise PlanningError(f'obstacle at x = {xmin:.2f}..{xmax:.2f} m along the path is {where} '
                                    'to pass with the turn-radius and wheel limits; stopping before it',
                                    _stop_plan(start, x0, xmin - w, start_speed_m_s, cfg,
                                               obstacle, end_trim_m))
            segs = out + [Segment(xmax + w - (xmin - w))] + back
            status = 'avoid'
    if status == 'straight':
        back = _lane_segments(x0, start_offset_m, D, 0.0, cfg, curve_first=True)
        if back is None:
            raise PlanningError('the goal is too close to return to the original line',
                                _stop_plan(start, x0, D, start_speed_m_s, cfg, obstacle,
                                           end_trim_m))
        segs = back
        if obstacle is not None:
            message = 'obstacle not in the way: no manoeuvre'
    if end_trim_m and segs and segs[-1].curvature == 0.0 and segs[-1].length_m > end_trim_m:
        segs[-1] = Segment(segs[-1].length_m - end_trim_m)
    return _timed(start, tuple(s for s in segs if s.length_m > 1e-12), start_speed_m_s, cfg,
                  obstacle, status, message)


def _stop_plan(start: Pose2D, x0: float, x_stop: float, v0: float, cfg: PlannerConfig,
               obstacle: Obstacle | None, end_trim_m: float = 0.0) -> Plan:
    """Straight ahead, stopping by ``x_stop`` (at once if already past it); its
    references end ``end_trim_m`` short of it, as a plan's final straight does, so that
    the wheel loops' lag brings the rover to the stop and not beyond (a trim below 0
    never moves the stop toward the obstacle)."""
    length = max(0.0, x_stop - max(0.0, end_trim_m) - x0)
    return _timed(start, (Segment(length),) if length > 0 else (), v0, cfg, obstacle, 'stop',
                  'stopping before an obstacle that cannot be avoided', stop_within=True)


# --- timing ----------------------------------------------------------------------------
def speed_profile(length: float, v0: float, v_max: float, a_max: float,
                  dt: float, final_m: float = 0.0, final_v: float = 0.0) -> tuple[NDArray, NDArray]:
    """Arc length and speed per sample: from ``v0`` up to ``v_max`` and down to rest at ``length``.

    ``v_k`` is held over ``[t_k, t_k+1)`` and ``s_(k+1) = s_k + v_k dt``; consecutive
    speeds differ by at most ``a_max dt``, the last speed is 0 and ``s`` ends at
    ``length``.  The braking bound is the discrete one: from speed v, stepping
    down by ``a dt`` each sample covers ``v^2/(2a) + v dt/2``.  With ``final_m`` the
    last ``final_m`` are driven at ``final_v`` at most, and the braking bound before them
    is the one down to ``final_v``: stepping from v to ``final_v`` covers
    ``(v^2 - final_v^2)/(2a) + (v - final_v) dt/2``.
    """
    if length <= 0:
        return np.array([0.0]), np.array([0.0])
    dv = a_max * dt
    s, v = [0.0], []
    pos, prev = 0.0, max(0.0, v0)
    # The recursion sample by sample, with comparisons in place of min() and max() (the
    # same values: it runs for every sample of every plan).
    sqrt, half_dt, quarter_dt2 = math.sqrt, -dt / 2.0, dt * dt / 4.0
    while length - pos > 1e-9:
        rem = length - pos
        vel = a_max * (half_dt + sqrt(quarter_dt2 + 2.0 * rem / a_max))     # braking bound
        if prev + dv < vel:
            vel = prev + dv
        if v_max < vel:
            vel = v_max
        if final_m > 0.0:
            if rem <= final_m:
                cap = final_v
            else:
                cap = -a_max * dt / 2.0 + sqrt(a_max * a_max * quarter_dt2 + final_v * final_v
                                              + a_max * dt * final_v + 2.0 * a_max * (rem - final_m))
            # The approach's speed is kept as the ramps allow: a plan that starts too fast
            # for it (a replan near the goal) brakes into it, never faster than a_max (the
            # bound above is the ramp's own, to rounding, on the way into the approach).
            if cap < prev - dv - 1e-9:
                cap = prev - dv
            if cap < vel:
                vel = cap
        least = rem / dt if rem / dt < dv else dv   # never crawl forever at the end
        if vel < least:
            vel = least
        step = vel * dt if vel * dt < rem else rem
        v.append(step / dt)
        pos += step
        s.append(pos)
        prev = vel
        if len(s) > 10_000_000:
            raise RuntimeError('speed profile does not terminate')
    v.append(0.0)
    return np.array(s), np.array(v)


def _timed(start: Pose2D, segments: tuple[Segment, ...], v0: float, cfg: PlannerConfig,
           obstacle: Obstacle | None, status: str, message: str, stop_within: bool = False) -> Plan:
    total = sum(seg.length_m for seg in segments)
    longest = MAX_PLAN_S * cfg.cruise_speed_m_s
    if total > longest:
        # From a pose far off the mission (a replan from a corrupt or distant pose): no
        # plan of millions of samples; the rover stops where it is.
        raise PlanningError(f'a plan of {total:.4g} m is beyond what one plan covers ({longest:.0f} m: '
                            f'{MAX_PLAN_S:.0f} s at the cruise speed); stopping',
                            _timed(start, (), v0, cfg, obstacle, 'stop', 'the plan would be too long',
                                   stop_within=True))
    dt = cfg.sample_time_s
    # A plan to the goal ends with its final approach; a stop before an obstacle does not.
    final = (cfg.final_approach_m, cfg.final_approach_speed_m_s) if not stop_within else (0.0, 0.0)
    s, v = speed_profile(total, v0, cfg.cruise_speed_m_s, cfg.max_accel_m_s2, dt, *final)
    ends = np.cumsum([seg.length_m for seg in segments]) if segments else np.zeros(0)
    # The heading the geometry has at each sample's arc length, exactly along lines and
    # arcs: each segment adds its curvature times the arc length of it behind the sample
    # (up to the first segment the sample has not reached).
    yaw_geo = np.full(s.size, start.yaw)
    done, reached = np.zeros(s.size), np.ones(s.size, dtype=bool)
    for seg, end in zip(segments, ends, strict=False):
        ds = np.minimum(s, end) - done
        reached &= ds > 0
        yaw_geo = np.where(reached, yaw_geo + seg.curvature * ds, yaw_geo)
        done = np.where(reached, done + ds, done)
    # Each sample holds (V, Omega) constant, as the wheel loop holds its references: Omega
    # turns exactly the heading the geometry turns over the sample (a sample that straddles
    # two segments gets their blend), and the poses are the references' own integral, so
    # the stream ends where the plan says it does.
    omega = np.zeros(s.size)
    omega[:-1] = np.diff(yaw_geo) / dt
    poses = integrate_poses(start, v[:-1], omega[:-1], dt)
    # Wheel references from eqs. (3)-(5).
    wl, wr = wheels_from_twist(v, omega, cfg.geometry)
    clearance = math.inf
    if obstacle is not None:
        clearance = float(np.min(obstacle.distance(poses[:, :2]))) - cfg.rover_half_width_m
    return Plan(start=start, segments=segments, t=np.arange(s.size) * dt, s=s, v=v, poses=poses,
                omega_left=wl, omega_right=wr, min_clearance_m=clearance, status=status,
                message=message, approach_speed_m_s=final[1] if final[0] > 0.0 else 0.0)

