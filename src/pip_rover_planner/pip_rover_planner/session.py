"""The path planner's policy, one sample at a time: a plan session (pure Python, no rclpy).

A :class:`PlanSession` holds the plan and its tracker, and decides everything the
``path_planner`` node does not merely carry:

* **the clock**: :meth:`PlanSession.on_sample` takes sample k (its stamp, and the pose
  of that sample or why there is none) and returns the references for sample k+1,
  stamped with k+1's stamp.  The I/O node's sampling instants are the only clock; the
  one sample of latency the pose loop is designed for (:mod:`.cascade`) is what the
  graph does, in real time and in lock step alike;
* **where a plan starts**: the first sample's pose, if it is away from ``initial_pose.*`` (a
  planner restarted in a running graph plans from where the rover is), else
  ``initial_pose.*``; a replan starts from the newest usable pose, parallel to the original
  line, at the plan's speed (or at rest, when the planner is enabled again);
* **when to replan**: a new obstacle or planning parameter (during a turn: at the next
  straight), new wheel loops, or a cross-track error beyond the corridor's budget
  (:class:`~.tracking.PlanTracker` says so) from within :data:`REPLAN_MAX_HEADING_RAD`
  of the line; from farther off, the rover is stopped instead;
* **the end rule**: the references are 0 for good, and then the plan is finished once
  both wheels' loops say standstill;
* **the phase** and what is worth saying: :meth:`PlanSession.take_news` hands the node
  the log lines and what to publish (a new plan, a status, finished).

The node (:mod:`.planner_node`) turns messages into these calls and the results into
messages, and nothing more.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from pip_rover_common.kinematics import Pose2D, body_velocity, wrap_angle
from pip_rover_common.lines import ERROR, INFO, WARN

from .cascade import TrackingConfig, TrackingDesign, design_tracking
from .expected_path import lag_trimmed_plan
from .odometry import lateral_variance_ahead, planar_block
from .planner import Obstacle, Plan, PlannerConfig, PlanningError, plan_path
from .tracking import BOTH_STOP, NO_STOP, PlanTracker, PoseSample
from .wheel_loops import SIDES, TrackingError, WheelLoop

#: Where a plan's start came from (the values of PlanStatus.start_source).
START_PARAMETERS, START_POSE, START_REPLAN = 'parameters', 'pose', 'replan'
#: The newest stamp a message carries (builtin_interfaces/Time: int32 seconds).
MAX_STAMP_NS = (2 ** 31 - 1) * 1_000_000_000 + 999_999_999
#: The pass is made anew for the pose's uncertainty when the margin it needs grows by
#: more than this (m), or by this share of the margin in force, whichever is more ...
MARGIN_STEP_M = 0.05
MARGIN_STEP_SHARE = 0.25
#: ... or falls below this share of it (and by more than MARGIN_STEP_M): a replan costs
#: the goal some precision (0.14 deg of heading on the default job), so a narrower pass
#: is only worth one when the fixes have made the pose much surer.
MARGIN_SHRINK_SHARE = 0.5
#: The reason a commanded stop (the node's ``~/stop`` service) gives.
COMMANDED_STOP = 'stop commanded (~/stop)'
#: A status goes out once this many samples (a second at 20 Hz), besides every change.
STATUS_EVERY_SAMPLES = 20
#: The planner's wheel-speed limit stays within this share of what the drive reaches ...
REACH_HEADROOM = 0.9
#: ... and its cruise speed within this share of that limit.
CRUISE_HEADROOM = 0.8
#: A cross-track replan starts parallel to the original line: only from within this heading.
REPLAN_MAX_HEADING_RAD = math.radians(10.0)
#: A replan from within this of the original line (m) plans along the line itself, and the
#: pose loop takes the offset out: an S-curve back for a few millimetres is two arcs at the
#: smallest radius, which step the wheel references for a sample or two (a new wheel loop
#: replans with the rover on its line).
ON_LINE_M = 0.02


def within_reach(cfg: PlannerConfig, reachable: dict[str, float]) -> PlannerConfig:
    """``cfg`` with its wheel-speed limit no higher than :data:`REACH_HEADROOM` of what the
    controllers' drive limits reach (``reachable``, rad/s per wheel), and its cruise speed
    no higher than :data:`CRUISE_HEADROOM` of that limit (room for the arcs' outer wheel
    and the tracking's corrections): a plan the wheels cannot drive is not made."""
    if set(reachable) != set(SIDES):
        return cfg
    top = min(cfg.max_wheel_speed_rad_s, REACH_HEADROOM * min(reachable.values()))
    cruise = min(cfg.cruise_speed_m_s, CRUISE_HEADROOM * top * cfg.geometry.wheel_radius_m)
    return replace(cfg, max_wheel_speed_rad_s=top, cruise_speed_m_s=cruise)


def problem_kind(problem: str) -> str:
    """A pose problem without its numbers (``pose is # s old ...``): what changes state."""
    return re.sub(r'[-+]?\d+(\.\d*)?(e[-+]?\d+)?', '#', problem)


@dataclass(frozen=True)
class PoseUncertainty:
    """What a pose message says of its own uncertainty: the covariance ``P`` of (x, y,
    yaw) and the variance of the turn rate ``var_w`` its twist covariance gives."""

    P: np.ndarray
    var_w: float

    @classmethod
    def of(cls, pose_covariance, twist_covariance) -> 'PoseUncertainty':
        """From nav_msgs/Odometry's two row-major 6 x 6 covariances (x, y and yaw are
        rows and columns 0, 1 and 5)."""
        return cls(planar_block(pose_covariance), float(twist_covariance[35]))


class References(NamedTuple):
    """The wheel references for the sample stamped ``stamp_ns`` (rad/s), and the plan at
    that sample: ``plan`` is ``(x, y, yaw, v, w)``, its pose (m, rad) and its body twist
    (m/s, rad/s) there (:meth:`PlanSession.plan_at`).  A NamedTuple: one is made every
    sample, in half the time of a frozen dataclass."""

    stamp_ns: int
    omega_left: float
    omega_right: float
    plan: tuple[float, float, float, float, float]
    #: Which wheels' references are stops, (left, right): each 0, on which its
    #: controller drives 0 at once (both: the planner disabled while driving, or a
    #: commanded stop; one: the wheel loops' tail cut at the goal, PlanTracker).
    stop: tuple[bool, bool] = NO_STOP


@dataclass
class News:
    """What happened since the node last asked: log lines ``(level, text)``, and whether
    to publish the plan (a new one), its status, or ``plan/finished``."""

    log: list[tuple[str, str]] = field(default_factory=list)
    plan: bool = False
    status: bool = False
    finished: bool = False


@dataclass(frozen=True)
class Change:
    """A checked parameter change (:meth:`PlanSession.check`), applied whole or not at all."""

    planning: PlannerConfig
    origin: Pose2D
    obstacle: Obstacle | None
    tracking: TrackingConfig
    design: TrackingDesign | None


class PlanSession:
    """The planner's policy (see the module docstring).

    ``planning`` is the configuration asked for (the one in force, :attr:`cfg`, is kept
    within the wheels' reach); ``origin`` is ``initial_pose.*``, whose heading is the original
    line's; ``obstacle`` None: none.
    """

    def __init__(self, planning: PlannerConfig, origin: Pose2D, obstacle: Obstacle | None,
                 tracking: TrackingConfig) -> None:
        self.asked = planning
        self.origin = origin
        self.obstacle = obstacle
        self._far_side: tuple[Obstacle, Pose2D, float] | None = None
        self.tracking = tracking
        self.reachable: dict[str, float] = {}
        self.cfg = planning
        self._reach = planning                   # the asked, within the wheels' reach
        #: The pass's margin for the pose's uncertainty, in force (m).
        self.margin_m = 0.0
        self._variance: float | None = None      # the pose's position variance, last sample
        self._shrinks: list[int] = []            # the samples it fell at (fixes), newest last
        self.period_ns = int(round(planning.sample_time_s * 1e9))
        self.loops: dict[str, WheelLoop] = {}
        self._loop_data: dict[str, tuple] = {}
        self.design: TrackingDesign | None = None
        self._clearance: tuple | None = None      # (expected path, obstacle, width), value
        self.tracker = PlanTracker(None, tracking, planning.geometry, planning.sample_time_s,
                                   planning.max_wheel_speed_rad_s, planning.max_accel_m_s2)
        self.enabled = True
        self.plan_id = 0
        self.plan: Plan
        self.start_source = ''               # where the first plan started from ('': not yet)
        self.replanned = False               # the plan in force is a replan
        self.started = False                 # its references have begun
        self.odom_pose: Pose2D | None = None  # the newest usable pose
        self.pose_timeouts = 0               # samples answered without their own pose
        self.bad_stamps = 0                  # samples ignored for their stamp
        self.obstacles_ignored = 0           # obstacle messages that could not be used
        self.obstacle_problem = ''           # why the last one could not ('' if it could)
        self.stamp_ns = 0                    # the newest references' sample (0: none yet)
        self.finished = False
        self.finished_ns = 0                 # the sample at which it finished
        self._t0_ns: int | None = None       # plan sample 0's stamp (None: the next one)
        self._k = 0
        self._last_sample_ns: int | None = None
        self._replan_pending = False
        self._stop_owed = False                # disabled while driving: a stop is owed
        self._refs_over_ns: int | None = None  # references 0 for good since
        self._standstill: dict[str, int | None] = {}   # side: since which sample (None: not)
        self._reported_problem = ''
        self._phase = ''
        self._news = News()
        self._set_cfg()
        self._start_plan(self.origin, 0.0, 0.0)

    # --- what the node reads ------------------------------------------------
    @property
    def status(self):
        """The tracking's :class:`~.tracking.TrackingStatus`."""
        return self.tracker.status

    @property
    def goal(self) -> Pose2D:
        return self.tracker.goal

    @property
    def expected_path(self) -> np.ndarray:
        """Rows (x, y, yaw) of the path the rover is meant to drive: with the wheel loops
        known, the one they are expected to drive (the plan rounded by their lag), else
        the plan's own."""
        e = self.tracker.expected
        return e.poses if e is not None else self.plan.poses

    @property
    def expected_min_clearance_m(self) -> float | None:
        """The clearance of the path the wheels are expected to drive (None: no obstacle
        or no wheel loops)."""
        e = self.tracker.expected
        if e is None or self.obstacle is None:
            return None
        key = (e, self.obstacle, self.cfg.rover_half_width_m)
        cached = self._clearance
        if cached is None or cached[0][0] is not e or cached[0][1:] != key[1:]:
            # Once per expected path: every status reports it.
            self._clearance = cached = (key, float(np.min(self.obstacle.distance(e.poses[:, :2])))
                                        - self.cfg.rover_half_width_m)
        return cached[1]

    @property
    def plan_start_source(self) -> str:
        return START_REPLAN if self.replanned else self.start_source

    @property
    def pose_problem(self) -> str:
        """Why the closed loop runs without a pose ('' if it has one, or is not asked for)."""
        return self._reported_problem

    def needs(self) -> list[str]:
        """What the session waits for before its first sample: both wheel loops, in
        either mode, so that every run starts with the same plan (lag-trimmed for them, and
        in closed loop the pose loop designed on them)."""
        if set(self.loops) != set(SIDES):
            return ['both wheel loops (wheel/<side>/closed_loop)']
        return []

    def take_news(self) -> News:
        news, self._news = self._news, News()
        return news

    def _say(self, level: str, text: str) -> None:
        self._news.log.append((level, text))

    # --- the sample clock ------------------------------------------------------
    def on_sample(self, stamp_ns: int, pose: Pose2D | None, problem: str = '',
                  uncertainty: PoseUncertainty | None = None) -> References | None:
        """Sample ``stamp_ns`` with its pose (None, or ``problem`` set: none usable) and
        what the pose message says of its uncertainty: the references for the next
        sample, stamped for it.  None when disabled, or for a
        sample not newer than the last one taken (each sample is answered once), stamped 0
        or before (typed by hand, not a sample), or too late for the next one to be stamped."""
        if self._last_sample_ns is not None and stamp_ns <= self._last_sample_ns:
            return None
        if not 0 < stamp_ns <= MAX_STAMP_NS - self.period_ns:
            self.bad_stamps += 1
            return None
        self._last_sample_ns = stamp_ns
        usable = pose is not None and not problem
        if usable:
            self.odom_pose = pose            # disabled too: enabled, it plans from here
        elif pose is None and not problem:
            problem = 'no pose'
        if not self.enabled:
            if not self._stop_owed:
                return None
            self._stop_owed = False              # one stop, then silent
            self.stamp_ns = stamp_ns + self.period_ns
            return References(self.stamp_ns, 0.0, 0.0, self.plan_at(self._k), stop=BOTH_STOP)
        if usable and uncertainty is not None:
            self._note_variance(stamp_ns, uncertainty)
        if not self.start_source:
            if usable and uncertainty is not None:
                self._set_margin(pose, uncertainty)
            self._decide_start(pose if usable else None)
        out_ns = stamp_ns + self.period_ns
        if self._t0_ns is None:
            self._t0_ns = out_ns
            self.started = True
            self._news.plan = True          # again, stamped with the sample it starts at
        self._k = int(round((out_ns - self._t0_ns) / self.period_ns))
        if self._replan_pending and self._on_straight():
            self._replan_pending = False
            self._replan_now(ahead=1)
            self._t0_ns, self._k = out_ns, 0
        elif usable and uncertainty is not None and self._margin_moved(pose, uncertainty):
            self._replan_now(ahead=1)
            self._t0_ns, self._k = out_ns, 0
        sample = (PoseSample(pose, (stamp_ns - self._t0_ns) / self.period_ns,
                             self._wheel_noise(uncertainty)) if usable else None)
        out = self.tracker.step(self._k, sample, problem)
        self.stamp_ns = out_ns
        refs = References(out_ns, out.omega_left, out.omega_right, self.plan_at(self._k),
                          stop=out.stop)
        if out.replan and self._cross_track_replan(out.replan, pose):
            self._t0_ns = out_ns + self.period_ns      # the new plan's sample 0: the next
            return refs
        self._note_problem(problem)
        st = self.status
        if st.phase != self._phase:
            self._note_phase()
        elif self._k % STATUS_EVERY_SAMPLES == 0:
            self._news.status = True
        if out.finished and self._refs_over_ns is None:
            self._refs_over_ns = out_ns
        self._check_finished()
        return refs

    def plan_at(self, k: int) -> tuple[float, float, float, float, float]:
        """The plan in force at its sample ``k``: ``(x, y, yaw, v, w)``, its pose and its
        body twist (from the plan's own wheel references, eqs. 3-4), before any
        correction; past its end, the end pose at rest."""
        poses, _, wl, wr = self.plan.per_sample
        if not 0 <= k < len(poses):
            x, y, yaw = poses[0 if k < 0 else -1]
            return x, y, yaw, 0.0, 0.0
        x, y, yaw = poses[k]
        v, w = body_velocity(wl[k], wr[k], self.cfg.geometry)
        return x, y, yaw, v, w

    @property
    def closed_loop(self) -> bool:
        """The pose is tracked (``tracking.mode`` closed_loop).  In open loop the plan is
        the paper's exactly: no lag trim, no tracking budget and no margin for the pose's
        uncertainty, which open loop never looks at."""
        return self.tracking.mode == 'closed_loop'

    def _wheel_noise(self, uncertainty: PoseUncertainty | None) -> float:
        """The wheel-speed noise (rad/s) the pose message's turn-rate variance stands for:
        var Omega = 2 (r s)^2 / H^2 (eqs. 3-4, both wheels alike); 0 if it says none."""
        if uncertainty is None or not uncertainty.var_w > 0.0:
            return 0.0
        g = self.cfg.geometry
        return math.sqrt(uncertainty.var_w / 2.0) * g.track_m / g.wheel_radius_m

    # --- the margin for the pose's uncertainty --------------------------------------
    def required_margin_m(self, pose: Pose2D, uncertainty: PoseUncertainty) -> float | None:
        """``clearance_sigmas`` standard deviations of the position across the original
        line that the pose estimate expects to have at the end of the pass (the
        obstacle's far side plus the corridor, without this margin), driving there at cruise speed from
        ``pose`` with ``uncertainty`` and the radius tolerance
        (:func:`.odometry.lateral_variance_ahead`), or for
        :meth:`fix_horizon_s` if that is sooner; 0 without an obstacle, None once the
        rover is past it."""
        cfg, ob, o = self.cfg, self.obstacle, self.origin
        if ob is None or cfg.clearance_sigmas == 0.0 or not self.closed_loop:
            return 0.0
        c, sn = math.cos(o.yaw), math.sin(o.yaw)
        # The far side along the line, kept for its obstacle and origin (asked each sample).
        if self._far_side is None or self._far_side[:2] != (ob, o):
            along = (ob.array[:, 0] - o.x) * c + (ob.array[:, 1] - o.y) * sn
            self._far_side = (ob, o, float(along.max()))
        # To the end of the pass without this margin: the margin does not feed itself.
        distance = (self._far_side[2] + cfg.corridor_m - cfg.uncertainty_margin_m
                    - ((pose.x - o.x) * c + (pose.y - o.y) * sn))
        if distance <= 0.0:
            return None
        horizon = self.fix_horizon_s()
        distance = min(distance, horizon * cfg.cruise_speed_m_s)
        var = lateral_variance_ahead(uncertainty.P, o.yaw, uncertainty.var_w, distance,
                                     cfg.cruise_speed_m_s, cfg.sample_time_s,
                                     cfg.wheel_radius_std_rel, cfg.geometry.track_m)
        return cfg.clearance_sigmas * math.sqrt(max(var, 0.0))

    def _note_variance(self, stamp_ns: int, uncertainty: PoseUncertainty) -> None:
        """A pose whose position variance fell since the last sample took a fix."""
        var = float(uncertainty.P[0, 0] + uncertainty.P[1, 1])
        if self._variance is not None and var < self._variance:
            self._shrinks = (self._shrinks + [stamp_ns])[-2:]
        self._variance = var

    def fix_horizon_s(self) -> float:
        """How long the pose's uncertainty is expected to grow unchecked: for ever (inf)
        from odometry alone; while fixes come (the pose's variance falls at each), twice
        the time between the last two, so that a fused pose's margin is what the fixes
        leave it, not what the wheels alone would; inf again once none has come for
        three such intervals."""
        if len(self._shrinks) < 2 or self._last_sample_ns is None:
            return math.inf
        gap = self._shrinks[1] - self._shrinks[0]
        if self._last_sample_ns - self._shrinks[1] > 3 * gap:
            return math.inf
        return 2.0 * gap * 1e-9

    def _set_margin(self, pose: Pose2D, uncertainty: PoseUncertainty) -> None:
        """Before the first plan starts: its margin, from the first sample's pose."""
        need = self.required_margin_m(pose, uncertainty)
        if need is None or need == self.margin_m:
            return
        self.margin_m = need
        self._set_cfg()
        self._start_plan(self.origin, 0.0, 0.0)

    def _margin_moved(self, pose: Pose2D, uncertainty: PoseUncertainty) -> bool:
        """Whether the pass is to be made anew for the margin the pose's uncertainty needs
        now (it grew by more than :data:`MARGIN_STEP_M` and :data:`MARGIN_STEP_SHARE`, or
        fell below :data:`MARGIN_SHRINK_SHARE`), and if so the new margin in force.  Only on the plan's first straight, before its
        lane change has begun, while the plan is followed."""
        if self.tracker.status.phase != 'plan' or not self.closed_loop:
            return False
        # The references the wheels have been sent lead the plan: judge by the last of them.
        k = self.tracker.led_sample(self._k)
        i, seg = self.plan.segment_at(float(self.plan.s[k]))
        if i > 0 or seg.curvature != 0.0:
            return False
        need = self.required_margin_m(pose, uncertainty)
        m = self.margin_m
        if need is None:
            return False
        grows = need > m + max(MARGIN_STEP_M, MARGIN_STEP_SHARE * m)
        shrinks = need < min(m - MARGIN_STEP_M, MARGIN_SHRINK_SHARE * m)
        if not (grows or shrinks):
            return False
        self._say(INFO, f'the pose\'s uncertainty across the line at the end of the pass is '
                  f'{need / self.cfg.clearance_sigmas:.3f} m (1 sigma): planning the pass with a '
                  f'margin of {need:.2f} m ({self.cfg.clearance_sigmas:g} sigma) for it, from '
                  f'{self.margin_m:.2f} m')
        self.margin_m = need
        self._set_cfg()
        return True

    def pose_timed_out(self) -> None:
        """The node answers a sample without its pose, which came too late."""
        self.pose_timeouts += 1

    def _decide_start(self, pose: Pose2D | None) -> None:
        """Where the first plan starts: the first sample's pose if it is away from
        ``initial_pose.*`` (beyond the goal tolerances), else ``initial_pose.*``."""
        o, cfg = self.origin, self.tracking
        given = f'initial_pose.* ({o.x:.2f}, {o.y:.2f}, {math.degrees(o.yaw):.1f} deg)'
        if pose is None:
            self._say(WARN, f'no pose at the first sample: planning from {given} as given, the '
                            'rover assumed there')
            self.start_source = START_PARAMETERS
            return
        far = (math.hypot(pose.x - o.x, pose.y - o.y) > cfg.xy_goal_tolerance_m
               or abs(wrap_angle(pose.yaw - o.yaw)) > cfg.yaw_goal_tolerance_rad)
        self.start_source = START_POSE if far else START_PARAMETERS
        if far:
            self._say(WARN, f'the rover is at ({pose.x:.2f}, {pose.y:.2f}, '
                            f'{math.degrees(pose.yaw):.1f} deg), not at {given}: planning from '
                            'its pose')
            self.origin = Pose2D(pose.x, pose.y, pose.yaw)
            self._start_plan(self.origin, 0.0, 0.0)

    def _cross_track_replan(self, why: str, pose: Pose2D) -> bool:
        """The tracker asks for a replan from ``pose``: replan (True), or, from a heading
        too far off the line, stop the rover (False)."""
        off = wrap_angle(pose.yaw - self.origin.yaw)
        if abs(off) > REPLAN_MAX_HEADING_RAD:
            # A plan starts parallel to the original line: from a heading this far off it
            # would begin with an error as large as the one it is meant to remove.
            self.tracker.stop(f'{why}, heading {math.degrees(off):+.1f} deg off the line: too '
                              'far to replan from')
            return False
        self._say(WARN, f'{why}: replanning from the pose ({pose.x:.2f}, {pose.y:.2f}) '
                        f'[{self.status.replans} of {self.tracking.max_replans}]')
        self._replan_now(pose)
        return True

    def _note_problem(self, problem: str) -> None:
        """Say when the closed loop loses or regains its pose: once per change of the kind
        of problem, not per sample (a pose that is too old says how old, a new number each
        time)."""
        st = self.status
        wanted = (st.pose_problem if self.tracking.mode == 'closed_loop'
                  and st.phase in ('plan', 'approach') else '')
        if (wanted != self._reported_problem
                and problem_kind(wanted) != problem_kind(self._reported_problem)):
            if wanted:
                self._say(WARN, f'tracking falls back to open loop: {wanted}')
            elif self._reported_problem:
                self._say(INFO, 'tracking: pose usable again, closing the loop')
        self._reported_problem = wanted

    def _note_phase(self) -> None:
        st = self.status
        if st.phase == 'stopped':
            # Asked for (disabled, ~/stop) it is news; forced (the tracking's limits) an error.
            self._say(INFO if self._stop_asked() else ERROR, f'stopping the rover: {st.stop_reason}')
        elif st.phase == 'done':
            self._say(INFO, 'goal reached within tolerance' if st.goal_reached else
                      'plan over, goal not reached within tolerance' if st.goal_reached is False
                      else 'plan over (no pose to check the goal with)')
        self._phase = st.phase
        self._news.status = True

    # --- the end rule ------------------------------------------------------------
    def set_standstill(self, side: str, standstill: bool, stamp_ns: int) -> None:
        """A wheel's loop enters (or leaves) standstill at its sample ``stamp_ns``."""
        self._standstill[side] = stamp_ns if standstill else None
        self._check_finished()

    def _check_finished(self) -> None:
        """Finished: the references 0 for good, and both wheels at standstill since; at
        the later of the two samples."""
        if self.finished or self._refs_over_ns is None:
            return
        since = [self._standstill.get(s) for s in SIDES]
        if any(t is None for t in since):
            return
        self.finished = True
        self.finished_ns = max(self._refs_over_ns, *since)
        self._news.status = self._news.finished = True
        self._say(INFO, 'plan finished: references 0 and both wheels at standstill')

    # --- plans -------------------------------------------------------------------
    def _start_plan(self, start: Pose2D, offset: float, v0: float,
                    initial: tuple[float, float] = (0.0, 0.0), *, replan: bool = False) -> None:
        """Plan from ``start`` and hand it to the tracker; with the wheel loops known, the
        final straight is trimmed so that the expected path ends at the goal."""
        def make(trim: float) -> Plan:
            try:
                return plan_path(start, self.obstacle, self.cfg, start_offset_m=offset,
                                 start_speed_m_s=v0, line_origin=self.origin, end_trim_m=trim)
            except PlanningError as exc:            # said with the plan, below
                why = str(exc) + (f' (its pass {self.margin_m:.2f} m wider for the pose\'s '
                                  'uncertainty)' if self.margin_m >= 0.005 else '')
                return replace(exc.stop_plan, message=why)
        plan = make(0.0)
        goal = plan.end_pose
        expected = None
        if self.design is not None and self.closed_loop:      # open loop: the paper's plan
            plan, expected = lag_trimmed_plan(make, goal, self.design.loops[self.design.slow],
                                              self.cfg.geometry, initial,
                                              preview=self.tracker.preview, untrimmed=plan)
        self.plan = plan
        self.plan_id += 1
        self.replanned = replan
        self.tracker.set_plan(plan, initial, goal, expected)
        self.finished = False
        self._refs_over_ns = None
        self._news.plan = self._news.status = self._news.finished = True
        end = plan.end_pose
        short = (goal.x - end.x) * math.cos(goal.yaw) + (goal.y - end.y) * math.sin(goal.yaw)
        self._say(ERROR if plan.status == 'stop' else INFO,
                  f'plan: {plan.status}, {plan.length_m:.2f} m in {plan.t[-1]:.1f} s, goal '
                  f'({goal.x:.2f}, {goal.y:.2f}, {math.degrees(goal.yaw):.1f} deg)'
                  + ('' if expected is None else
                     f', references end {short:.3f} m short of it for the wheel loops\' lag'
                     if short >= 0.0 else
                     f', references end {-short:.3f} m past it for the samples their lead skips')
                  + (f', min clearance {plan.min_clearance_m:.2f} m'
                     if math.isfinite(plan.min_clearance_m) else '')
                  + (f' with {self.margin_m:.2f} m of it for the pose\'s uncertainty'
                     if self.margin_m and math.isfinite(plan.min_clearance_m) else '')
                  + (f'; {plan.message}' if plan.message else ''))

    def _replan_now(self, pose: Pose2D | None = None, v0: float | None = None, *,
                    ahead: int = 2) -> None:
        """Plan anew from ``pose`` (default: the newest usable pose, else the plan's own) at
        the speed ``v0`` (default: the plan's at this sample).  The plan's sample 0 comes
        ``ahead`` samples after the pose's (2 from between samples or from a sample's own
        cross-track replan, 1 from a sample's pending replan), so it starts where the rover
        will be by then, ``v0`` further along the line: started at the pose itself, the
        pose loop would see the rover that far behind and pull its speed down."""
        k = min(self._k, len(self.plan.t) - 1)
        if v0 is None:
            # The speed the references are at (they lead the plan), so that the new
            # plan's, which start without a lead, continue them.
            v0 = float(self.plan.v[self.tracker.led_sample(self._k)])
            initial = self.tracker.expected_wheels(self._k)
        else:
            initial = (v0 / self.cfg.geometry.wheel_radius_m,) * 2
        pose = pose or self.odom_pose or Pose2D(*self.plan.poses[k])
        # Lateral offset from the original line; the heading is taken as the line's.
        c, s = math.cos(self.origin.yaw), math.sin(self.origin.yaw)
        offset = -(pose.x - self.origin.x) * s + (pose.y - self.origin.y) * c
        run = v0 * ahead * self.cfg.sample_time_s
        x, y = pose.x + run * c, pose.y + run * s
        if abs(offset) < ON_LINE_M:            # on the line: start on it (see ON_LINE_M)
            x, y, offset = x + offset * s, y - offset * c, 0.0
        self._start_plan(Pose2D(x, y, self.origin.yaw), offset, v0, initial, replan=True)
        self._t0_ns = None
        self._k = 0

    def _on_straight(self) -> bool:
        """On a straight, with no turn in the references already sent (they lead the plan)."""
        k = min(self._k, len(self.plan.t) - 1)
        _, seg = self.plan.segment_at(float(self.plan.s[k]))
        return k >= len(self.plan.t) - 1 or (seg.curvature == 0.0
                                              and self.tracker.straight_ahead(self._k))

    def _request_replan(self) -> None:
        """Replan now, or during a turn at the next straight (a lane change assumes a
        heading parallel to the original line)."""
        if not self._on_straight():
            self._say(INFO, 'replan requested during a turn: waiting for the next straight')
            self._replan_pending = True
            return
        self._replan_pending = False
        self._replan_now()

    def set_obstacle(self, obstacle: Obstacle | None) -> None:
        """A new obstacle to plan around (the same one again: the plan stands)."""
        if obstacle == self.obstacle:
            return
        self.obstacle = obstacle
        self._request_replan()

    def obstacle_message(self, frame: str, want_frame: str, points) -> None:
        """An obstacle footprint as a message gives it (``points``: (x, y) pairs, in
        ``frame``; '' is ``want_frame``): planned around, or ignored with a reason, said
        once per change of reason and counted in ``obstacles_ignored``."""
        problem, obstacle = '', None
        if frame and frame != want_frame:
            problem = f'frame {frame!r}, expected {want_frame!r} (no TF here)'
        else:
            try:
                obstacle = Obstacle(tuple((float(x), float(y)) for x, y in points))
            except ValueError as exc:
                problem = str(exc)
        if problem:
            self.obstacles_ignored += 1
            if problem != self.obstacle_problem:
                self._say(WARN, f'obstacle messages ignored: {problem} (said once until it '
                                'changes; counted as obstacles_ignored on diagnostics)')
                self.obstacle_problem = problem
            return
        if self.obstacle_problem:
            self._say(INFO, f'obstacle messages usable again ({self.obstacles_ignored} ignored '
                            'so far)')
            self.obstacle_problem = ''
        self.set_obstacle(obstacle)

    def state(self) -> tuple[str, str]:
        """The level (INFO: all well, WARN, ERROR) and message of the planner's state,
        without numbers (those are values: a new number is not a new state)."""
        st = self.status
        if not self.enabled:
            return INFO, 'disabled: stopping' if self._stop_owed else 'disabled'
        if self.pose_problem:
            return WARN, f'open loop: {problem_kind(self.pose_problem)}'
        if st.phase == 'stopped':
            return INFO if self._stop_asked() else ERROR, f'stopped: {st.stop_reason}'
        if self.obstacle_problem:
            return WARN, 'obstacle messages ignored'
        return INFO, f'tracking {st.mode}, {st.phase}'

    def stop(self, reason: str, at_once: bool = False) -> None:
        """Brake to rest from the motion commanded last (from the next sample on); with
        ``at_once`` (a commanded stop), the references are stops from the next sample on,
        on which the controllers drive 0 at once.  Enabled again, or given a new plan, the
        session plans anew from the rover's pose."""
        self.tracker.stop(reason, at_once)

    def _stop_asked(self) -> bool:
        return not self.enabled or self.status.stop_reason == COMMANDED_STOP

    def commanded_stop(self) -> tuple[bool, str]:
        """A stop asked for (the node's ``~/stop``): whether it was taken, and what to
        answer.  Taken while the session drives: the references are stops from the next
        sample on, and the plan ends there as stopped, with that reason."""
        if not self.enabled:
            return False, 'disabled: the planner is not driving'
        if self.finished:
            return True, 'the plan is finished: the rover is at rest already'
        if self.status.phase == 'stopped':
            self.stop(self.status.stop_reason or COMMANDED_STOP, at_once=True)
            return True, f'stopping now (stopped already: {self.status.stop_reason})'
        self.stop(COMMANDED_STOP, at_once=True)
        self._note_phase()
        return True, ('stopping now: the references are stops from the next sample; set '
                      'enabled false and true, or change a planning parameter, to plan anew')

    # --- the wheel loops and the tracking design -------------------------------------
    def _set_cfg(self) -> None:
        """The configuration in force: the one asked for, within the wheels' reach."""
        cfg = within_reach(self.asked, self.reachable)
        if cfg != self.asked and cfg != self._reach:
            self._say(WARN,
                      f'the drive limits reach {min(self.reachable.values()):.3f} rad/s at the '
                      f'slower wheel: planning with wheel speeds up to '
                      f'{cfg.max_wheel_speed_rad_s:.3f} rad/s and a cruise speed of '
                      f'{cfg.cruise_speed_m_s:.3f} m/s (asked: '
                      f'{self.asked.max_wheel_speed_rad_s:g} rad/s, '
                      f'{self.asked.cruise_speed_m_s:g} m/s)')
        self._reach = cfg
        self.cfg = replace(cfg, uncertainty_margin_m=self.margin_m if self.closed_loop else 0.0)

    def set_wheel_loop(self, side: str, num, den, sample_time_s: float,
                       max_speed_rad_s: float) -> None:
        """A wheel's closed loop as its controller publishes it (inf: no finite limit); the
        same loop again changes nothing.  With both known, the pose loop is designed on
        them and the plan made anew for them."""
        data = (tuple(num), tuple(den), float(sample_time_s), float(max_speed_rad_s))
        if self._loop_data.get(side) == data:
            return
        self._loop_data[side] = data
        try:
            self.loops[side] = WheelLoop(np.asarray(num, float), np.asarray(den, float),
                                         sample_time_s)
        except ValueError as exc:
            self._say(WARN, f'wheel/{side}/closed_loop ignored: {exc}')
            return
        if math.isfinite(max_speed_rad_s):
            self.reachable[side] = float(max_speed_rad_s)
        else:
            self.reachable.pop(side, None)
        self._set_cfg()
        self.tracker.set_limits(self.cfg.max_wheel_speed_rad_s)
        if set(self.loops) == set(SIDES):
            try:
                design = self.design_for(self.tracking, self.loops)
            except ValueError as exc:
                self._say(ERROR, f'{exc}: running open loop')
                design = None
            self._set_design(design)

    def design_for(self, cfg: TrackingConfig, loops: dict[str, WheelLoop],
                   planning: PlannerConfig | None = None) -> TrackingDesign | None:
        """The tracking design for ``loops`` at ``planning``'s cruise speed (default the
        configuration in force); ValueError if it cannot be made."""
        planning = within_reach(planning, self.reachable) if planning else self.cfg
        if set(loops) != set(SIDES):
            return None
        if any(not math.isclose(loops[s].sample_time_s, planning.sample_time_s) for s in SIDES):
            raise TrackingError('the wheel loops\' sample time is not the planner\'s '
                                f'({planning.sample_time_s:g} s)')
        return design_tracking(loops, cfg, planning.cruise_speed_m_s)

    def _set_design(self, design: TrackingDesign | None) -> None:
        self.design = design
        self.tracker.reconfigure(design, self.tracking)
        if design is not None:
            self._say(INFO, design.describe())
        if not self.started:
            self._start_plan(self.origin, 0.0, 0.0)     # trimmed for these loops
        else:
            self._request_replan()                      # from here, for the new loops

    # --- parameters ------------------------------------------------------------------
    def check(self, planning: PlannerConfig, origin: Pose2D, obstacle: Obstacle | None,
              tracking: TrackingConfig) -> Change:
        """A parameter change checked off the running state: the tracking design on the
        wheel loops known now (ValueError if it cannot be made, as for an unstable one)."""
        return Change(planning, origin, obstacle, tracking,
                      self.design_for(tracking, self.loops, planning))

    def apply(self, change: Change, *, start_changed: bool, replan: bool) -> None:
        """Apply a checked change: a new ``initial_pose.*`` if ``start_changed``; a new plan from
        the rover's pose if ``replan`` (parameters of the plan, not only the tracking)."""
        self.asked, self.obstacle, self.tracking = change.planning, change.obstacle, change.tracking
        self._set_cfg()
        if start_changed:
            self.origin = change.origin
        self.tracker.set_limits(self.cfg.max_wheel_speed_rad_s, self.cfg.max_accel_m_s2,
                                self.cfg.geometry)
        self.design = change.design
        self.tracker.reconfigure(change.design, change.tracking)
        if replan:
            self._request_replan()
        else:
            self._say(INFO, f'tracking {self.tracking.mode}'
                      + (f'; {change.design.describe()}' if change.design else ''))
            self._news.status = True

    def set_enabled(self, enabled: bool) -> None:
        """Disabled while driving, the session answers the next sample with a stop (both
        references 0, on which the controllers drive 0 at once), then no sample; enabled
        again, it plans anew from the rover's pose, at rest."""
        if enabled and not self.enabled:
            self._say(INFO, 'enabled: planning anew from the rover\'s pose, at rest')
            self.enabled, self._stop_owed = True, False
            self._replan_now(v0=0.0)
        elif not enabled and self.enabled:
            self.enabled = False
            if self.started and self._refs_over_ns is None:
                self._stop_owed = True
                self._say(INFO, 'disabled: a stop, then no wheel references')
            else:
                self._say(INFO, 'disabled: no wheel references from here on')
