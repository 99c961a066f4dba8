"""The pose tracker: each tick's wheel references, from the plan, the pose and the design.

Pure numpy/scipy (no rclpy).  The plan's wheel references (eqs. 1-5) stay the
feedforward.  :class:`PlanTracker` corrects them from the pose with Kanayama's law
(its gains and the equaliser come from :mod:`.cascade`, designed on the wheel
loops of :mod:`.wheel_loops`), taking the error against the pose the equalised
wheels are expected to reach (:mod:`.expected_path`), keeps both wheels within
their limits (:func:`limit_twist`), fades between open and closed loop when the
mode changes or the pose goes bad (:func:`pose_problem`), settles on the goal
after the plan, and says when the plan should be made anew or the rover stopped.

Why hand-written: no library tracks a timed plan over identified wheel loops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from pip_rover_common import validate as v
from pip_rover_common.kinematics import (
    DriveGeometry,
    Pose2D,
    body_velocity,
    wheels_from_twist,
    wrap_angle,
)

from .cascade import APPROACH_AIM, APPROACH_SPEED_FRACTION, TrackingConfig, TrackingDesign
from .expected_path import ExpectedPath, led_samples, straight_samples
from .planner import Plan
from .wheel_loops import SIDES, StreamFilter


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


class PoseSample(NamedTuple):
    """A pose of the rover at the (fractional) plan sample ``j``, with the wheel-speed
    noise its estimate was made with (rad/s; 0: none stated).  A NamedTuple: one is made
    every sample, in half the time of a frozen dataclass."""

    pose: Pose2D
    j: float
    wheel_noise_rad_s: float = 0.0


def pose_problem(pose: Pose2D, covariance: ArrayLike | None, frame: str, want_frame: str,
                 age_s: float, max_age_s: float) -> str:
    """Why a pose cannot be tracked ('' if it can): not finite (or beyond the magnitude
    the maths can square), a covariance that is not finite, another frame, or too old."""
    # In plain floats: the planner asks this of every sample's pose, and numpy's
    # isfinite().all() on a 3 x 3 costs more than the test of its nine floats.
    if not (math.isfinite(pose.x) and math.isfinite(pose.y) and math.isfinite(pose.yaw)):
        return 'pose is not finite'
    if max(abs(pose.x), abs(pose.y)) > v.MAX_MAGNITUDE:
        return f'pose is beyond +-{v.MAX_MAGNITUDE:g} m'
    if covariance is not None and not all(
            map(math.isfinite, np.asarray(covariance, dtype=float).ravel().tolist())):
        return 'pose covariance is not finite'
    if frame and frame != want_frame:
        return f'pose in frame {frame!r}, expected {want_frame!r}'
    if age_s > max_age_s:
        return f'pose is {age_s:.3g} s old (more than tracking.max_pose_age_s {max_age_s:g})'
    return ''


#: Which wheels' references are stops, (left, right): none, or both.
NO_STOP, BOTH_STOP = (False, False), (True, True)


@dataclass
class TrackerOutput:
    """One tick's references; ``finished``: 0 for good; ``replan``: why the plan should be
    made anew from the pose just tracked ('' if not); ``stop``: which wheels' references
    are stops, (left, right) (each 0, on which its controller drives 0 at once)."""

    omega_left: float
    omega_right: float
    finished: bool
    replan: str = ''
    stop: tuple[bool, bool] = NO_STOP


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
        self._preview = 0                          # the plan's lead, fixed when it starts
        self._led: list[int] = []                  # the plan's sample each tick sends
        self._straight = np.zeros(0, dtype=bool)   # the plan's samples on a straight
        self._goal = Pose2D()
        self._correction = (0.0, 0.0)
        self._stop_from: tuple[float, float] | None = None
        self._last_cmd = (0.0, 0.0)                # the twist commanded last
        self._stopped = self._halted = False
        self._settled = 0
        self._creep: bool = True                   # the final approach's two corrections
        self._turn: float | None = None
        self._coast = 0.0                           # a turn past its aim, coasting on (_settle)
        self._past_goal = False                    # the expected motion cut short at the goal
        self._stop_at_cut = False                  # ... on this tick: a stop goes out

    def reconfigure(self, design: TrackingDesign | None, config: TrackingConfig) -> None:
        """New gains or settings.  A prefilter that changes (new wheel loops: a live
        redesign of a controller) is replaced bumplessly: the new one starts where the
        old one's output was, so the references do not step."""
        if design is not None:
            self._filters = {
                s: (f if self.design is not None
                    and np.array_equal(design.prefilters[s][0], self.design.prefilters[s][0])
                    and np.array_equal(design.prefilters[s][1], self.design.prefilters[s][1])
                    else f.replaced_by(*design.prefilters[s]))
                for s, f in self._filters.items()}
        self.design = design
        self.config = config
        self.status.mode = config.mode
        if self.plan is not None and design is not None:
            self.expected = ExpectedPath.of(self.plan, design.loops[design.slow], self.geometry,
                                            self._initial, self._preview)

    def set_limits(self, max_wheel_speed_rad_s: float, max_accel_m_s2: float | None = None,
                   geometry: DriveGeometry | None = None) -> None:
        """The wheel-speed limit, the ramps' acceleration and the geometry in force from
        the next tick (None: kept)."""
        self.hi = max_wheel_speed_rad_s
        if max_accel_m_s2 is not None:
            self.max_accel = max_accel_m_s2
        if geometry is not None:
            self.geometry = geometry

    @property
    def preview(self) -> int:
        """The samples by which a plan started now leads its references: the design's
        ``preview_samples`` in closed loop, 0 in open loop (the paper's law).  A plan keeps
        the lead it started with (a new design or mode makes the plan anew)."""
        if self.design is None or self.config.mode != 'closed_loop':
            return 0
        return self.design.preview_samples

    def led_sample(self, k: int) -> int:
        """The plan's sample whose references tick ``k`` sends (its last past the end)."""
        return self._led[k] if 0 <= k < len(self._led) else self.plan.t.size - 1

    def straight_ahead(self, k: int) -> bool:
        """Whether every sample from the plan's ``k`` up to the one tick ``k`` sends is on a
        straight: the wheels have been told no turn that the rover has not yet begun."""
        j = self.led_sample(k)
        k = min(max(k, 0), self.plan.t.size - 1)
        return bool(np.all(self._straight[k:j + 1]))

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
        self._preview = self.preview
        self._led = [int(j) for j in led_samples(plan, self._preview, plan.t.size)]
        self._straight = straight_samples(plan)
        if expected is not None and expected.preview != self._preview:
            raise ValueError(f'the expected path leads the plan by {expected.preview} samples, '
                             f'the tracker by {self._preview}')
        if expected is None and self.design is not None:
            expected = ExpectedPath.of(plan, self.design.loops[self.design.slow], self.geometry,
                                       initial, self._preview)
        self.expected = expected
        if self.status.phase in ('done', 'stopped'):
            for s, w in zip(SIDES, initial, strict=True):
                self._filters[s].reset(w)
        self.status.phase = 'plan'
        self._settled = 0
        self._creep, self._turn, self._coast = True, None, 0.0
        self._past_goal = self._stop_at_cut = False
        self.status.goal_reached = None
        self.status.stop_reason = ''
        self._stop_from = None
        self._stopped = self._halted = False

    @property
    def goal(self) -> Pose2D:
        return self._goal

    def _target_weight(self, pose_ok: bool) -> float:
        return 1.0 if (self.config.mode == 'closed_loop' and pose_ok and self.design is not None
                       and self.status.phase in ('plan', 'approach')) else 0.0

    def step(self, k: int, pose: PoseSample | None, problem: str = '') -> TrackerOutput:
        """References for the plan's tick ``k`` from the newest pose (None, or ``problem``
        set, if there is none usable), in four phases: the plan's feedforward, the
        correction from the pose (tracking the expected path, or settling on the goal
        once it is over) with its cross-track check, the end rule, and the blended,
        limited and equalised output."""
        st = self.status
        if self._stop_from is not None:
            return self._stopping()
        in_plan, v_p, wl_p, wr_p = self._feedforward(k)
        w_p = body_velocity(wl_p, wr_p, self.geometry)[1]
        st.pose_ok = pose is not None and not problem and self.expected is not None
        st.pose_problem = '' if st.pose_ok else (problem or ('no pose yet' if pose is None
                                                             else 'no wheel-loop design yet'))
        if not in_plan and st.phase == 'plan':
            st.phase = 'approach'
        settle_k = (self.expected.samples if self.expected is not None else self.plan.t.size)
        if (st.phase == 'approach' and k < settle_k and st.pose_ok and st.weight > 0.0
                and not self._past_goal and pose_error(self.goal, pose.pose)[0] <= 0.0):
            self._cut_at_goal()
        final = st.phase == 'approach' and (k >= settle_k or self._past_goal)
        replan = ''
        if st.pose_ok:
            ex, ey, eth = self._settle(pose) if final else self._track(pose)
            self._record(ex, ey, eth)
            if not final:
                why = self._cross_track_problem(ey)
                if why and st.replans >= self.config.max_replans:
                    return self._start_stop(f'{why}, after {st.replans} replans')
                if why:
                    st.replans += 1
                    replan = why
        if final:
            self._end_rule(k, pose, settle_k)
        return self._output(v_p, w_p, wl_p, wr_p, replan)

    def _cut_at_goal(self) -> None:
        """The plan is over and the pose is at or past the goal along the track while the
        wheel loops' tail is still expected to move it: the tail is dropped (the
        references go to 0 at once) and the rover settles where it is.  Without noise
        the tail ends at the goal and this does not happen before it; with noise the
        tail's speeds sink below the tachometer noise, and what the loops make of them
        (the noise rectified by the clip at 0) would carry the rover past the goal,
        which wheels that do not reverse cannot undo.

        On that tick each wheel whose reference is 0 gets it as a stop, on which its
        controller drives 0 at once: a zero reference alone is tracked down through the
        closed loop, and the paper's right loop takes 5 s to settle, over which a wheel
        still turning at the goal carries the rover centimetres past it (a motor with a
        dead zone, left at its speed by a model gain too high).  A zero reference then
        holds the wheel at standstill.  The outer wheel of a turn on the spot keeps its
        loop's state: started from rest, a turn slow enough for the loops' lag waits on
        a motor's dead zone for as long as the integral takes to cross it (20 s for
        3.8 %).  That wheel may still run at the tail's speed, so the turn, which coasts
        on from its aim, is stopped the same way where it passes the goal heading
        (:meth:`_settle` calls this again): both references 0, as stops."""
        self._past_goal = self._stop_at_cut = True
        for f in self._filters.values():
            f.reset(0.0)

    def _feedforward(self, k: int) -> tuple[bool, float, float, float]:
        """Whether tick ``k`` is in the plan, and the plan's speed and wheel references up
        to ``preview`` samples ahead of it (:func:`.expected_path.led_samples`)."""
        plan = self.plan
        if k < plan.t.size:
            j = self._led[k]
            _, v, wl, wr = plan.per_sample
            return True, v[j], wl[j], wr[j]
        return False, 0.0, 0.0, 0.0

    def _track(self, pose: PoseSample) -> tuple[float, float, float]:
        """Kanayama's correction against the expected pose; returns the error.  A plan
        with a final approach is tracked with the gains scheduled on the reference speed
        (:meth:`.cascade.TrackingDesign.gains_at`, never beyond the approach speed's), so
        that at the approach's speed its lateral error decays over a fraction of the
        distance; without one, with the design's gains throughout."""
        g = self.design.gains
        exp_pose, v_r = self.expected.at(pose.j)
        ex, ey, eth = pose_error(exp_pose, pose.pose)
        floor = self.plan.approach_speed_m_s
        if floor:
            k_y, k_theta = self.design.gains_at(max(v_r, floor))
        else:
            k_y, k_theta = g.k_y, g.k_theta
        self._correction = (v_r * (math.cos(eth) - 1.0) + g.k_x * ex,
                            v_r * (k_y * ey + k_theta * math.sin(eth)))
        return ex, ey, eth

    def _settle(self, pose: PoseSample) -> tuple[float, float, float]:
        """The expected motion is over: settle on the goal itself, with one correction of
        each kind that never turns back (chasing a pose estimate that wanders at rest would
        walk the rover off).  First creep forward (the wheels do not reverse) while beyond
        the position tolerance and short of the goal, steering with Kanayama's law toward
        the goal's line and heading at the creep's speed; then turn on the spot (Kanayama's
        heading term fades with the speed) until within half the heading tolerance or past
        the goal heading.  Returns the error against the goal.

        At rest a heading error is not turned for when the turn would ask the outer wheel
        (the inner one stands: the wheels do not reverse) for less than the wheel-speed
        noise: the loops deliver such a speed only as noise rectified by the clip at 0,
        which creeps the rover forward more than it turns it.  After a tail cut at the
        goal the inner wheel stands at a stop instead, its controller driving 0 whatever
        its tachometer says, and the turn is stopped where it passes the goal heading
        (:meth:`_cut_at_goal`), so it is made for any error beyond the aim: with 2 Hz
        fixes the true heading then ends near the fused estimate's own error.
        """
        cfg, g = self.config, self.design.gains
        ex, ey, eth = pose_error(self.goal, pose.pose)
        cap = APPROACH_SPEED_FRACTION * float(np.max(np.abs(self.plan.v)))
        if self._creep and not (math.hypot(ex, ey) > cfg.xy_goal_tolerance_m and ex > 0):
            self._creep = False
        if self._creep:
            v = min(g.k_x * ex, cap)
            self._correction = (v, v * (g.k_y * ey + g.k_theta * math.sin(eth)))
            return ex, ey, eth
        if self._turn is None:
            self._turn = math.copysign(1.0, eth)
        # The smallest turn whose outer wheel (omega H / r on a pivot) reaches the noise.
        noisy = math.asin(min(1.0, pose.wheel_noise_rad_s * self.geometry.wheel_radius_m
                              / (self.geometry.track_m * self.design.bandwidth_rad_s)))
        aim = max(APPROACH_AIM * cfg.yaw_goal_tolerance_rad, 0.0 if self._past_goal else noisy)
        if self._turn and (abs(eth) <= aim or math.copysign(1.0, eth) != self._turn):
            passed = math.copysign(1.0, eth) != self._turn
            # After a cut tail the outer wheel may still run at the tail's speed: from its
            # aim the turn coasts on toward the goal heading, and is stopped where it
            # passes it, as the tail was (_cut_at_goal).
            self._coast = self._turn if self._past_goal and not passed else 0.0
            self._turn = 0.0
            if self._past_goal and passed:
                self._cut_at_goal()
        elif self._coast and math.copysign(1.0, eth) != self._coast:
            self._coast = 0.0
            self._cut_at_goal()
        self._correction = (0.0, self.design.bandwidth_rad_s * math.sin(eth) if self._turn else 0.0)
        return ex, ey, eth

    def _cross_track_problem(self, ey: float) -> str:
        """Why the plan should be made anew ('' if it need not): a cross-track error beyond
        the corridor's budget while the correction is in force."""
        st, cfg = self.status, self.config
        if abs(ey) > cfg.max_cross_track_m and st.weight > 0.0 and st.phase in ('plan', 'approach'):
            return (f'cross-track error {ey:+.3f} m beyond tracking.max_cross_track_m '
                    f'{cfg.max_cross_track_m:g}')
        return ''

    def _end_rule(self, k: int, pose: PoseSample | None, settle_k: int) -> None:
        """Done once nothing has been left to correct for goal_settle_s (a fused pose keeps
        improving at rest and may show that the rover is not there yet), or at the timeout;
        the goal counts as reached within the tolerances then."""
        st, cfg = self.status, self.config
        idle = st.pose_ok and self._correction == (0.0, 0.0)
        self._settled = self._settled + 1 if idle else 0
        if (self._settled * self.T >= cfg.goal_settle_s or st.weight == 0.0
                or k >= settle_k + cfg.approach_timeout_s / self.T):
            st.phase = 'done'
            st.goal_reached = self._goal_check(pose)

    def _output(self, v_p: float, w_p: float, wl_p: float, wr_p: float,
                replan: str) -> TrackerOutput:
        """The plan's twist plus the correction, within the wheel limits, equalised, and
        blended with the plan's own references by the weight of the closed loop."""
        st, cfg = self.status, self.config
        target = self._target_weight(st.pose_ok)
        step = self.T / cfg.blend_s
        st.weight = min(target, st.weight + step) if target > st.weight else max(target, st.weight - step)
        dv, dw = self._correction
        if st.phase == 'done':
            dv = dw = 0.0
        v_c, w_c, limited = limit_twist(v_p + dv, w_p + dw, self.geometry,
                                        cfg.min_wheel_speed_rad_s, self.hi)
        st.limited_ticks += int(limited)
        self._last_cmd = (v_c, w_c)
        wl_c, wr_c = wheels_from_twist(v_c, w_c, self.geometry)
        eq = {'left': self._filters['left'](wl_c), 'right': self._filters['right'](wr_c)}
        w = st.weight
        out_l = w * eq['left'] + (1.0 - w) * wl_p
        out_r = w * eq['right'] + (1.0 - w) * wr_p
        if st.phase == 'done' and w == 0.0:
            out_l = out_r = 0.0
        lo = cfg.min_wheel_speed_rad_s
        out_l, out_r = min(max(out_l, lo), self.hi), min(max(out_r, lo), self.hi)
        stop = NO_STOP
        if self._stop_at_cut:                      # the tail cut at the goal (_cut_at_goal)
            self._stop_at_cut = False
            stop = (out_l == 0.0, out_r == 0.0)
        return TrackerOutput(out_l, out_r, finished=st.phase == 'done' and out_l == out_r == 0.0,
                             replan=replan, stop=stop)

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

    def stop(self, reason: str, at_once: bool = False) -> None:
        """Brake from the motion commanded last (the next :meth:`step` starts it); with
        ``at_once``, no braking: from the next step the references are stops."""
        st = self.status
        st.phase, st.stop_reason, st.goal_reached = 'stopped', reason, False
        self._stop_from = self._last_cmd
        self._stopped = self._halted = at_once
        if at_once:
            for f in self._filters.values():
                f.reset(0.0)

    def _start_stop(self, reason: str) -> TrackerOutput:
        self.stop(reason)
        return self._stopping()

    def _stopping(self) -> TrackerOutput:
        """Brake at the plan's deceleration along the curvature commanded last, through the
        equalising prefilters (unequal wheels braking apart would turn the rover), then
        hold exactly 0 once both references are below 1e-4 rad/s."""
        self.status.weight = 0.0
        if self._stopped:
            return TrackerOutput(0.0, 0.0, finished=True,
                                 stop=BOTH_STOP if self._halted else NO_STOP)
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
