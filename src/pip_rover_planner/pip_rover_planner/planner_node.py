"""``path_planner``: plans around the obstacle and streams the wheel-speed references.

* pub ``wheel/left/reference``, ``wheel/right/reference`` (sensor_msgs/JointState,
  one joint, ``velocity`` in rad/s, stamped with the tick it is for) once per
  sample: on a 20 Hz timer, or with ``use_sim_time`` once per ``/clock`` tick of
  the lock-step sim.  The plan starts at the first tick at which every listener
  (``wait_for_nodes``) is matched; until then no reference goes out, so the
  controllers hold the wheels at rest and a lock-step sim waits for tick 0's;
* pub ``planned_path`` (nav_msgs/Path, transient local: late subscribers get it):
  with the wheel loops known, the path they are expected to drive, which the
  tracking follows; else the plan's lines and arcs;
* pub ``obstacle/current`` (geometry_msgs/PolygonStamped, transient local): the
  obstacle planned around (no points: none);
* pub ``plan/markers`` (visualization_msgs/MarkerArray, transient local): the
  obstacle as a box and its outline, the planned path and the goal, for rviz2 or
  Foxglove;
* pub ``plan/status`` (pip_rover_interfaces/PlanStatus, transient local): the plan
  (its id, kind, start and where it came from, goal, length, clearance), the
  tracking (mode, phase, the along-track, cross-track and heading errors and their
  maxima, replans, whether the goal was reached within tolerance, why it stopped),
  whether the plan is finished, and the pose loop's design; on a new plan, once a
  second of ticks and at every change of phase;
* pub ``plan/finished`` (std_msgs/Bool, transient local): true once the
  references are 0 for good (the plan and its approach are over) *and* both
  wheels' ``closed_loop`` say standstill;
* pub ``plan/wheel_reference`` (sensor_msgs/JointState): the same references,
  stamped (velocity = [left, right]), for recorders;
* pub ``diagnostics``: the tracking state, WARN while a closed loop has no usable
  pose (it then runs open loop);
* sub ``obstacle`` (geometry_msgs/PolygonStamped, the footprint): replan;
* sub ``pose_topic`` (nav_msgs/Odometry, ``odom`` by default): the pose tracked,
  and the state to replan from;
* sub ``wheel/<side>/closed_loop`` (pip_rover_interfaces/ClosedLoop, from the
  controllers): the wheel loops the pose loop is designed on (:mod:`.tracking`),
  and the wheels' standstill, for ``plan/finished``.

Tracking (``tracking.mode``): ``closed_loop`` (default) equalises the wheels,
tracks the pose the equalised wheels are expected to reach with Kanayama's law
and stops the rover if the cross-track error passes ``tracking.max_cross_track_m``
(which the plan's corridor budgets for); ``open_loop`` streams the plan's
references alone, as the paper does.  A switch, or a pose that goes bad (not
finite, covariance not finite, another frame, too old), fades over
``tracking.blend_s``.  With ``lock_step`` (under a lock-step sim) tick k waits for
the pose of sample ``k - tracking.latency_samples``, so the run stays
deterministic.

Replanning (a new ``obstacle`` message, or ``ros2 param set /path_planner
obstacle.x 6.0``) starts from the rover's current position and lateral offset
(odometry) and the current reference speed.  The lane change assumes a heading
parallel to the original line, so a replan asked for during a turn waits until
the plan is on its next straight segment.
"""

from __future__ import annotations

import math
import re
import time
from collections import deque
from dataclasses import replace
from typing import Any, Sequence

import numpy as np
from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Odometry, Path
from pip_rover_interfaces.msg import ClosedLoop, PlanStatus
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from visualization_msgs.msg import MarkerArray

from pip_rover_common import msgs
from pip_rover_common import ros_util as ru
from pip_rover_common.kinematics import DriveGeometry, Pose2D, wrap_angle

from .cascade import TrackingConfig, TrackingDesign, design_tracking
from .expected_path import lag_trimmed_plan
from .messages import plan_status
from .planner import Obstacle, Plan, PlannerConfig, PlanningError, plan_path
from .tracking import PlanTracker, PoseSample, pose_problem
from .wheel_loops import SIDES, TrackingError, WheelLoop

P = ru.Param
#: The node's one parameter spec.
PARAMETERS: list[ru.Param] = [
    P('enabled', True, 'publish wheel references (exactly one of path_planner and '
      'twist_to_wheels may be enabled); enabled again, it plans anew from the rover\'s pose'),
    P('obstacle.enabled', True, 'plan around the obstacle below'),
    P('obstacle.x', 10.0, 'obstacle centre x in m (odom frame)', (-1e6, 1e6)),
    P('obstacle.y', 0.3, 'obstacle centre y in m', (-1e6, 1e6)),
    P('obstacle.size', 2.0, 'cube side in m (at most 3)', (0.01, 100.0)),
    P('clearance_m', 0.3, 'gap kept between the rover\'s side and the obstacle', (0.0, 100.0)),
    P('rover_half_width_m', 0.3, 'half the rover\'s width', (0.01, 10.0)),
    P('cruise_speed_m_s', 0.4, 'cruise speed V', (0.001, 10.0)),
    P('max_accel_m_s2', 0.2, 'start and stop ramps', (0.001, 100.0)),
    P('wheel_radius_m', 0.1, 'wheel radius r', (1e-3, 10.0)),
    P('track_m', 0.5, 'track H', (1e-3, 100.0)),
    P('max_wheel_speed_rad_s', 5.76, 'wheel-speed limit (55 rpm in the paper)', (0.01, 1000.0)),
    P('min_turn_radius_m', 1.0, 'smallest turn radius', (0.0, 1000.0)),
    P('max_arc_angle_deg', 45.0, 'largest angle of each arc of an S-curve', (1.0, 90.0)),
    P('start.x', 0.0, 'start x in m', (-1e6, 1e6)),
    P('start.y', 0.0, 'start y in m', (-1e6, 1e6)),
    P('start.yaw', 0.0, 'start heading (the direction of travel) in rad', (-10.0, 10.0)),
    P('goal_distance_m', 20.0, 'goal distance along the start heading', (0.01, 1e6)),
    P('start_pose_wait_s', 2.0, 'on start, wall time to wait for a fresh pose on pose_topic: '
      'one away from start.* becomes the start (a restarted planner plans from where the rover '
      'is); none by then: plan from start.*, with a warning (lock step: no wait)', (0.0, 60.0),
      fixed=True),
    P('sample_rate_hz', 20.0, 'reference rate', (1.0, 1000.0), fixed=True),
    P('frame_id', 'odom', 'frame of the planned path', fixed=True),
    P('joint_names', ['left_wheel_joint', 'right_wheel_joint'],
     'JointState names of the left and right wheel', fixed=True),
    P('wait_for_nodes', [], 'start the plan only once these nodes (the controllers, a recorder) '
      'subscribe to the references', fixed=True, empty_type=Parameter.Type.STRING_ARRAY),
    P('lock_step', False, 'under a lock-step sim (needs use_sim_time): tick k waits for the '
      'pose of sample k - tracking.latency_samples', fixed=True),
    P('pose_topic', 'odom', 'the pose tracked (nav_msgs/Odometry), in frame frame_id', fixed=True),
    P('pose_wait_s', 2.0, 'lock step: wall time a tick waits for its pose before it goes on '
      'without', (0.001, 60.0), fixed=True),
    P('tracking.mode', 'closed_loop', 'closed_loop: track the pose; open_loop: the plan\'s '
      'references alone (the paper)'),
    P('tracking.equalise', True, 'pass the faster wheel\'s reference through G_slow/G_fast'),
    P('tracking.bandwidth_rad_s', 0.0, 'the pose loop\'s bandwidth (0: half the slower wheel '
      'loop\'s)', (0.0, 100.0)),
    P('tracking.damping', 1.0, 'the lateral error\'s damping ratio', (0.05, 10.0)),
    P('tracking.latency_samples', 1, 'samples between the pose and the tick that uses it',
      (0, 20)),
    P('tracking.blend_s', 1.0, 'fade time of a mode switch or a lost pose', (0.05, 60.0)),
    P('tracking.xy_goal_tolerance_m', 0.05, 'goal reached within this distance', (1e-4, 100.0)),
    P('tracking.yaw_goal_tolerance_rad', 0.00873, 'goal reached within this heading (0.5 deg)',
      (1e-5, 3.2)),
    P('tracking.max_cross_track_m', 0.2, 'cross-track error budgeted in the corridor; beyond it '
      'the plan is made anew from the rover\'s pose', (0.001, 10.0)),
    P('tracking.max_replans', 3, 'replans for the cross-track error; one more stops the rover',
      (0, 1000)),
    P('tracking.max_pose_age_s', 0.25, 'an older pose is not tracked', (0.001, 60.0)),
    P('tracking.approach_timeout_s', 20.0, 'after the plan, time to settle on the goal before '
      'stopping short', (0.05, 3600.0)),
    P('tracking.goal_settle_s', 2.0, 'the final approach holds within half the goal tolerances '
      'this long before it ends', (0.0, 600.0)),
    P('tracking.min_wheel_speed_rad_s', 0.0, 'lowest wheel reference (0: the wheels do not '
      'reverse, as in the paper)', (-1000.0, 1000.0)),
]
#: Parameters that retune the tracking, or hand the wheels over, and need no new plan.
TRACKING_ONLY = {p.name for p in PARAMETERS
                 if p.name.startswith('tracking.') and p.name != 'tracking.max_cross_track_m'}
TRACKING_ONLY.add('enabled')
STATUS_EVERY_TICKS = 20
#: The planner's wheel-speed limit stays within this share of what the drive reaches ...
REACH_HEADROOM = 0.9
#: ... and its cruise speed within this share of that limit.
CRUISE_HEADROOM = 0.8
#: A cross-track replan starts parallel to the original line: only from within this heading.
REPLAN_MAX_HEADING_RAD = math.radians(10.0)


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


def tracking_from_parameters(v: dict[str, Any]) -> TrackingConfig:
    return TrackingConfig(
        mode=v['tracking.mode'], equalise=v['tracking.equalise'],
        bandwidth_rad_s=v['tracking.bandwidth_rad_s'], damping=v['tracking.damping'],
        latency_samples=v['tracking.latency_samples'], blend_s=v['tracking.blend_s'],
        xy_goal_tolerance_m=v['tracking.xy_goal_tolerance_m'],
        yaw_goal_tolerance_rad=v['tracking.yaw_goal_tolerance_rad'],
        max_cross_track_m=v['tracking.max_cross_track_m'],
        max_replans=v['tracking.max_replans'],
        max_pose_age_s=v['tracking.max_pose_age_s'],
        approach_timeout_s=v['tracking.approach_timeout_s'],
        goal_settle_s=v['tracking.goal_settle_s'],
        min_wheel_speed_rad_s=v['tracking.min_wheel_speed_rad_s'])


def config_from_parameters(v: dict[str, Any]) -> tuple[PlannerConfig, Pose2D, Obstacle | None]:
    cfg = PlannerConfig(
        geometry=DriveGeometry(v['wheel_radius_m'], v['track_m']),
        cruise_speed_m_s=v['cruise_speed_m_s'], max_wheel_speed_rad_s=v['max_wheel_speed_rad_s'],
        min_turn_radius_m=v['min_turn_radius_m'], max_arc_angle_deg=v['max_arc_angle_deg'],
        max_accel_m_s2=v['max_accel_m_s2'], goal_distance_m=v['goal_distance_m'],
        clearance_m=v['clearance_m'], rover_half_width_m=v['rover_half_width_m'],
        sample_time_s=1.0 / v['sample_rate_hz'],
        tracking_budget_m=v['tracking.max_cross_track_m'])
    start = Pose2D(v['start.x'], v['start.y'], v['start.yaw'])
    obstacle = (Obstacle.cube(v['obstacle.x'], v['obstacle.y'], v['obstacle.size'])
                if v['obstacle.enabled'] else None)
    return cfg, start, obstacle


class PathPlannerNode(Node):
    def __init__(self, node_name: str = 'path_planner', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        v = ru.declare_spec(self, PARAMETERS)
        self.frame_id = v['frame_id']
        self.wait_for_nodes = set(v['wait_for_nodes'] or [])
        self.enabled = bool(v['enabled'])
        self.lock_step = bool(v['lock_step'])
        if self.lock_step and not self.get_parameter('use_sim_time').value:
            raise ValueError('lock_step:=true follows the ticks of a lock-step sim: start the '
                             'planner with use_sim_time:=true as well')
        self.pose_wait_ns = int(v['pose_wait_s'] * 1e9)
        self.start_pose_wait_s = float(v['start_pose_wait_s'])
        self.start_source: str | None = None          # where the first plan started from
        self._start_wait_since: float | None = None
        self.asked_cfg, self.origin, self.obstacle = config_from_parameters(v)
        self.reachable: dict[str, float] = {}
        self._set_cfg()
        self.tracking_cfg = tracking_from_parameters(v)
        if len(v['joint_names']) != 2:
            raise ValueError(f'joint_names must have 2 entries, found {len(v["joint_names"])}')
        self.joints = dict(zip(('left', 'right'), v['joint_names'], strict=True))
        self._ref_pubs = {s: self.create_publisher(JointState, f'wheel/{s}/reference',
                                                         ru.SAMPLE_DEPTH)
                          for s in ('left', 'right')}
        self._ref_msgs = {s: msgs.WheelMessage(j, 'velocity') for s, j in self.joints.items()}
        self._path_pub = self.create_publisher(Path, 'planned_path', ru.LATCHED)
        self._obstacle_pub = self.create_publisher(PolygonStamped, 'obstacle/current', ru.LATCHED)
        self._markers_pub = self.create_publisher(MarkerArray, 'plan/markers', ru.LATCHED)
        self._status_pub = self.create_publisher(PlanStatus, 'plan/status', ru.LATCHED)
        self._done_pub = self.create_publisher(Bool, 'plan/finished', ru.LATCHED)
        self._stamped_pub = self.create_publisher(JointState, 'plan/wheel_reference',
                                                   ru.SAMPLE_DEPTH)
        self._diag = ru.DiagnosticReporter(self, f'{self.get_name()}: pose tracking', 'path_planner')
        self.create_subscription(PolygonStamped, 'obstacle', self._on_obstacle, 10)
        self.pose_topic = v['pose_topic']
        self._pose_sub = self.create_subscription(Odometry, self.pose_topic, self._on_pose, 50)
        for side in SIDES:
            self.create_subscription(ClosedLoop, f'wheel/{side}/closed_loop',
                                     lambda m, side=side: self._on_closed_loop(side, m), ru.LATCHED)
        self.loops: dict[str, WheelLoop] = {}
        self._loop_msgs: dict[str, tuple] = {}
        self._standstill: dict[str, bool] = {}
        self.plan_id = 0
        self.design: TrackingDesign | None = None
        self.tracker = PlanTracker(None, self.tracking_cfg, self.cfg.geometry,
                                   self.cfg.sample_time_s, self.cfg.max_wheel_speed_rad_s,
                                   self.cfg.max_accel_m_s2)
        self._poses: deque[tuple[int, Pose2D, str]] = deque(maxlen=64)   # stamp, pose, problem
        self.odom_pose: Pose2D | None = None
        self._t0_ns: int | None = None
        self._tick_ns = 0                            # the newest tick's stamp
        self._k = 0
        self._pending_ns: int | None = None          # a lock-step tick waiting for its pose
        self._pending_since = 0
        self._answered: tuple[int, float, float] | None = None   # the last tick's stamp, refs
        self.pose_wait_timeouts = 0
        self.obstacles_ignored = 0
        self._obstacle_problem: str | None = None
        self._replan_pending = False
        self.plan_done = False
        self._refs_over = False                      # references 0 for good
        self._reported_problem: str | None = None
        self._phase = ''
        self._started = False
        self._said_waiting = False
        self.plan: Plan
        self._start_plan(self.origin, 0.0, 0.0)
        self._publish_plan()
        if self.get_parameter('use_sim_time').value:
            # Under a lock-step sim every /clock message is one tick: one reference each,
            # never two or none, whatever the timer would make of the jumps.
            self.create_subscription(Clock, '/clock', lambda m: self._tick(
                m.clock.sec * 1_000_000_000 + m.clock.nanosec), 10)
        else:
            self.create_timer(self.cfg.sample_time_s,
                              lambda: self._tick(self.get_clock().now().nanoseconds))
        self.create_timer(0.05, self._pose_watchdog, clock=ru.steady_clock())
        self.create_timer(1.0, self._publish_diagnostics, clock=ru.steady_clock())
        ru.validated_parameters(self, PARAMETERS, self._check, self._apply_parameters)

    # --- planning --------------------------------------------------------
    def _start_plan(self, start: Pose2D, offset: float, v0: float,
                    initial: tuple[float, float] = (0.0, 0.0), *, replan: bool = False) -> None:
        """Plan from ``start`` and hand it to the tracker; with the wheel loops known, the
        final straight is trimmed so that the expected path ends at the goal."""
        def make(trim: float) -> Plan:
            try:
                return plan_path(start, self.obstacle, self.cfg, start_offset_m=offset,
                                 start_speed_m_s=v0, line_origin=self.origin, end_trim_m=trim)
            except PlanningError as exc:
                if trim == 0.0:
                    self.get_logger().error(str(exc))
                return exc.stop_plan
        plan = make(0.0)
        goal = plan.end_pose
        expected = None
        if self.design is not None:
            plan, expected = lag_trimmed_plan(make, goal, self.design.loops[self.design.slow],
                                              self.cfg.geometry, initial)
        self.plan = plan
        self.plan_id += 1
        self._replanned = replan
        self.tracker.set_plan(plan, initial, goal, expected)
        end = plan.end_pose
        self.get_logger().info(
            f'plan: {plan.status}, {plan.length_m:.2f} m in {plan.t[-1]:.1f} s, goal '
            f'({goal.x:.2f}, {goal.y:.2f}, {math.degrees(goal.yaw):.1f} deg)'
            + (f', references end {math.hypot(goal.x - end.x, goal.y - end.y):.3f} m short '
               'of it for the wheel loops\' lag' if expected is not None else '')
            + (f', min clearance {plan.min_clearance_m:.2f} m' if math.isfinite(plan.min_clearance_m) else '')
            + (f'; {plan.message}' if plan.message else ''))

    def _publish_plan(self) -> None:
        self.plan_done = False
        self._refs_over = False
        # Stamped with the sample it is made at (before the first: the node's clock, which
        # under a lock-step sim reads 0 until then; the plan goes out again at its start).
        ns = self._tick_ns or self.get_clock().now().nanoseconds
        if ns == 0:
            return
        stamp = msgs.ns_to_stamp(ns)
        # The path the rover is meant to drive: with the wheel loops known, the one they are
        # expected to drive (the plan's lines and arcs rounded by their lag), else the plan's.
        e = self.tracker.expected
        rows = e.poses if e is not None else self.plan.poses
        poses = [Pose2D(*row) for row in rows[:: max(1, len(rows) // 400)]] + [Pose2D(*rows[-1])]
        self._path_pub.publish(msgs.path(poses, stamp, self.frame_id))
        vertices = list(self.obstacle.vertices) if self.obstacle else []
        self._obstacle_pub.publish(msgs.polygon(vertices, stamp, self.frame_id))
        self._markers_pub.publish(msgs.plan_markers(vertices, poses, self.tracker.goal, stamp,
                                                    self.frame_id))
        self._publish_status()
        self._done_pub.publish(Bool(data=False))

    def _publish_status(self) -> None:
        stamp = self._tick_ns or self.get_clock().now().nanoseconds
        self._status_pub.publish(plan_status(
            stamp_ns=stamp, frame_id=self.frame_id, plan_id=self.plan_id, plan=self.plan,
            start=self.plan.start,
            start_source=PlanStatus.START_REPLAN if self._replanned else self.start_source or '',
            goal=self.tracker.goal,
            obstacle=self.obstacle.vertices if self.obstacle else (),
            rover_half_width_m=self.cfg.rover_half_width_m, clearance_m=self.cfg.clearance_m,
            expected_min_clearance_m=self._expected_clearance(), tracking=self.tracker.status,
            finished=self.plan_done, design=self.design,
            pose_wait_timeouts=self.pose_wait_timeouts))

    def _expected_clearance(self) -> float | None:
        """The clearance of the path the wheels are expected to drive (None: no obstacle or
        no wheel loops)."""
        e = self.tracker.expected
        if e is None or self.obstacle is None:
            return None
        return float(np.min(self.obstacle.distance(e.poses[:, :2]))) - self.cfg.rover_half_width_m

    def _replan_now(self, pose: Pose2D | None = None, v0: float | None = None) -> None:
        """Plan anew from ``pose`` (default: the newest pose, else the plan's own) at the
        speed ``v0`` (default: the plan's at this tick)."""
        k = min(self._k, len(self.plan.t) - 1)
        if v0 is None:
            v0, initial = float(self.plan.v[k]), self.tracker.expected_wheels(self._k)
        else:
            initial = (v0 / self.cfg.geometry.wheel_radius_m,) * 2
        pose = pose or self.odom_pose or Pose2D(*self.plan.poses[k])
        # Lateral offset from the original line; the heading is taken as the line's.
        c, s = math.cos(self.origin.yaw), math.sin(self.origin.yaw)
        offset = -(pose.x - self.origin.x) * s + (pose.y - self.origin.y) * c
        start = Pose2D(pose.x, pose.y, self.origin.yaw)
        self._start_plan(start, offset, v0, initial, replan=True)
        self._t0_ns = None
        self._k = 0
        self._publish_plan()

    def _request_replan(self) -> None:
        k = min(self._k, len(self.plan.t) - 1)
        _, seg = self.plan.segment_at(float(self.plan.s[k]))
        if seg.curvature != 0.0 and k < len(self.plan.t) - 1:
            self.get_logger().info('replan requested during a turn: waiting for the next straight')
            self._replan_pending = True
            return
        self._replan_pending = False
        self._replan_now()

    # --- the wheel loops and the tracking design -------------------------
    def _set_cfg(self) -> None:
        """The configuration in force: the one asked for, within the wheels' reach."""
        cfg = within_reach(self.asked_cfg, self.reachable)
        if cfg != self.asked_cfg and cfg != getattr(self, 'cfg', None):
            self.get_logger().warn(
                f'the drive limits reach {min(self.reachable.values()):.3f} rad/s at the slower '
                f'wheel: planning with wheel speeds up to {cfg.max_wheel_speed_rad_s:.3f} rad/s '
                f'and a cruise speed of {cfg.cruise_speed_m_s:.3f} m/s (asked: '
                f'{self.asked_cfg.max_wheel_speed_rad_s:g} rad/s, '
                f'{self.asked_cfg.cruise_speed_m_s:g} m/s)')
        self.cfg = cfg

    def _on_closed_loop(self, side: str, msg: ClosedLoop) -> None:
        data = msgs.closed_loop_data(msg)
        self._standstill[side] = data.standstill
        self._check_finished()
        loop = (data.num, data.den, data.sample_time_s, data.max_speed_rad_s)
        if self._loop_msgs.get(side) == loop:
            return          # the same loop again (standstill, or a parameter that is not its design)
        self._loop_msgs[side] = loop
        try:
            self.loops[side] = WheelLoop(np.asarray(data.num, float), np.asarray(data.den, float),
                                         data.sample_time_s)
        except ValueError as exc:
            self.get_logger().warn(f'wheel/{side}/closed_loop ignored: {exc}')
            return
        if math.isfinite(data.max_speed_rad_s):
            self.reachable[side] = data.max_speed_rad_s
        else:
            self.reachable.pop(side, None)
        self._set_cfg()
        self.tracker.set_limits(self.cfg.max_wheel_speed_rad_s)
        if set(self.loops) == set(SIDES):
            try:
                self._set_design(self._design_for(self.tracking_cfg, self.loops))
            except ValueError as exc:
                self.get_logger().error(f'{exc}: running open loop')
                self._set_design(None)

    def _design_for(self, cfg: TrackingConfig, loops: dict[str, WheelLoop],
                    planning: PlannerConfig | None = None) -> TrackingDesign | None:
        """The tracking design for ``loops`` at ``planning``'s cruise speed (default the
        configuration in force)."""
        planning = within_reach(planning, self.reachable) if planning else self.cfg
        if set(loops) != set(SIDES):
            return None
        if any(not math.isclose(loops[s].sample_time_s, planning.sample_time_s) for s in SIDES):
            raise TrackingError('the wheel loops\' sample time is not the planner\'s '
                                f'({planning.sample_time_s:g} s)')
        return design_tracking(loops, cfg, planning.cruise_speed_m_s)

    def _set_design(self, design: TrackingDesign | None) -> None:
        self.design = design
        self.tracker.reconfigure(design, self.tracking_cfg)
        if design is not None:
            self.get_logger().info(design.describe())
        if not self._started:
            self._start_plan(self.origin, 0.0, 0.0)     # trimmed for these loops
            self._publish_plan()
        else:
            self._request_replan()                      # from here, for the new loops

    # --- callbacks -------------------------------------------------------
    def _tick(self, now: int) -> None:
        if not self.enabled:
            return
        self._tick_ns = now
        if self._t0_ns is None:
            # Nothing goes out until every listener is matched: a reference published
            # before then could reach one controller and not the other.
            if not self._listeners_ready() or not self._start_pose_decided(now):
                return
            self._t0_ns = now
            self._started = True
            self._publish_plan()      # again, stamped with the sample it starts at
        if now == self._pending_ns:
            return                                      # still waiting for its pose
        if self._answered is not None and now == self._answered[0]:
            # The same tick again (a lock-step sim asks for tick 0's references until they
            # come): the same answer, and the tracker is not stepped twice for one tick.
            self._publish_references(*self._answered)
            return
        self._k = int(round((now - self._t0_ns) * 1e-9 / self.cfg.sample_time_s))
        if self._replan_pending:
            _, seg = self.plan.segment_at(float(self.plan.s[min(self._k, len(self.plan.t) - 1)]))
            if seg.curvature == 0.0:
                self._replan_pending = False
                self._replan_now()
                self._t0_ns = now
                self._k = 0
        if self._waits_for_pose(now):
            self._pending_ns, self._pending_since = now, time.monotonic_ns()
            return
        self._answer(now)

    def _start_pose_decided(self, now: int) -> bool:
        """Where the first plan starts: from a fresh pose that is not at ``start.*`` (a
        restarted planner in a running graph), else from ``start.*``; real time waits up to
        ``start_pose_wait_s`` for a pose, and says so when none came."""
        if self.start_source is not None:
            return True
        newest = self._poses[-1] if self._poses else None
        max_age = int(self.tracking_cfg.max_pose_age_s * 1e9)
        fresh = newest is not None and not newest[2] and now - newest[0] <= max_age
        o = self.origin
        given = f'start.* ({o.x:.2f}, {o.y:.2f}, {math.degrees(o.yaw):.1f} deg)'
        if fresh:
            pose = newest[1]
            far = (math.hypot(pose.x - o.x, pose.y - o.y) > self.tracking_cfg.xy_goal_tolerance_m
                   or abs(wrap_angle(pose.yaw - o.yaw)) > self.tracking_cfg.yaw_goal_tolerance_rad)
            if far:
                self.get_logger().warn(
                    f'the rover is at ({pose.x:.2f}, {pose.y:.2f}, {math.degrees(pose.yaw):.1f} deg) '
                    f'by {self.pose_topic}, not at {given}: planning from its pose')
                self.origin = Pose2D(pose.x, pose.y, pose.yaw)
                self._start_plan(self.origin, 0.0, 0.0)
                self._publish_plan()
            self.start_source = PlanStatus.START_POSE if far else PlanStatus.START_PARAMETERS
            return True
        if self._start_wait_since is None:
            self._start_wait_since = time.monotonic()
            if not self.lock_step and self.start_pose_wait_s > 0:
                self.get_logger().info(f'waiting up to {self.start_pose_wait_s:g} s for a pose on '
                                       f'{self.pose_topic} to start from')
        if self.lock_step or time.monotonic() - self._start_wait_since >= self.start_pose_wait_s:
            if not self.lock_step:
                self.get_logger().warn(f'no fresh pose on {self.pose_topic} within '
                                       f'{self.start_pose_wait_s:g} s: planning from {given} as '
                                       f'given, the rover assumed there')
            self.start_source = PlanStatus.START_PARAMETERS
            return True
        return False

    def _pose_due_ns(self, now: int) -> int:
        return now - int(round(self.tracking_cfg.latency_samples * self.cfg.sample_time_s * 1e9))

    def _waits_for_pose(self, now: int) -> bool:
        """Lock step, a pose source present and a pose due: tick ``now`` waits for the pose
        stamped ``latency_samples`` before it (deterministic pairing; in open loop too, for
        the errors and the goal check it reports)."""
        if not self.lock_step:
            return False
        if (self.tracker.status.phase not in ('plan', 'approach')
                or self._k < self.tracking_cfg.latency_samples):
            return False
        if self._pose_sub.get_publisher_count() == 0:
            return False
        due = self._pose_due_ns(now)
        return not any(stamp >= due for stamp, _, _ in self._poses)

    def _pose_watchdog(self) -> None:
        if (self._pending_ns is not None
                and time.monotonic_ns() - self._pending_since > self.pose_wait_ns):
            self.pose_wait_timeouts += 1
            self.get_logger().warn(f'no pose for the tick at {self._pending_ns * 1e-9:.2f} s after '
                                   f'{self.pose_wait_ns * 1e-9:g} s: going on without')
            self._answer(self._pending_ns)

    def _pose_for(self, now: int) -> tuple[PoseSample | None, str]:
        """The newest pose not after the one due for tick ``now`` (all in lock step: exactly
        the one due), as a plan sample, and what is wrong with it."""
        due = self._pose_due_ns(now) if self.lock_step else now
        best = None
        for entry in self._poses:
            if entry[0] <= due + 1_000_000 and (best is None or entry[0] > best[0]):
                best = entry
        if best is None or self._t0_ns is None:
            return None, 'no pose yet'
        stamp, pose, problem = best
        if not problem:
            age = (now - stamp) * 1e-9 - (self.tracking_cfg.latency_samples * self.cfg.sample_time_s
                                          if self.lock_step else 0.0)
            problem = pose_problem(pose, None, self.frame_id, self.frame_id, age,
                                   self.tracking_cfg.max_pose_age_s)
        j = (stamp - self._t0_ns) * 1e-9 / self.cfg.sample_time_s
        return PoseSample(pose, j), problem

    def _answer(self, now: int) -> None:
        self._pending_ns = None
        pose, problem = self._pose_for(now)
        out = self.tracker.step(self._k, None if problem else pose, problem)
        st = self.tracker.status
        self._publish_references(now, out.omega_left, out.omega_right)
        if out.replan:
            off = wrap_angle(pose.pose.yaw - self.origin.yaw)
            if abs(off) > REPLAN_MAX_HEADING_RAD:
                # A plan starts parallel to the original line: from a heading this far off
                # it would begin with an error as large as the one it is meant to remove.
                self.tracker.stop(f'{out.replan}, heading {math.degrees(off):+.1f} deg off the '
                                  'line: too far to replan from')
            else:
                self.get_logger().warn(f'{out.replan}: replanning from the pose '
                                       f'({pose.pose.x:.2f}, {pose.pose.y:.2f}) '
                                       f'[{st.replans} of {self.tracking_cfg.max_replans}]')
                self._replan_now(pose.pose)
                self._t0_ns = now + int(round(self.cfg.sample_time_s * 1e9))  # tick 0: the next
                self._started = True
                return
        wanted = st.pose_problem if self.tracking_cfg.mode == 'closed_loop' and st.phase in (
            'plan', 'approach') else ''
        # One line per change of the kind of problem, not per tick: a pose that is too old
        # says how old in its text, a new number every tick.
        kind_changed = problem_kind(wanted) != problem_kind(self._reported_problem or '')
        if kind_changed:
            if wanted:
                self.get_logger().warn(f'tracking falls back to open loop: {wanted}')
            elif self._reported_problem:
                self.get_logger().info('tracking: pose usable again, closing the loop')
        self._reported_problem = wanted
        self._report_change()
        if st.phase != self._phase:
            if st.phase == 'stopped':
                self.get_logger().error(f'stopping the rover: {st.stop_reason}')
            elif st.phase == 'done':
                self.get_logger().info(
                    'goal reached within tolerance' if st.goal_reached else
                    'plan over, goal not reached within tolerance' if st.goal_reached is False
                    else 'plan over (no pose to check the goal with)')
            self._phase = st.phase
            self._publish_status()
        elif self._k % STATUS_EVERY_TICKS == 0:
            self._publish_status()
        if out.finished and not self._refs_over:
            self._refs_over = True
        self._check_finished()

    def _check_finished(self) -> None:
        if (self._refs_over and not self.plan_done
                and all(self._standstill.get(side, False) for side in SIDES)):
            self.plan_done = True
            self._publish_status()
            self._done_pub.publish(Bool(data=True))
            self.get_logger().info('plan finished: references 0 and both wheels at standstill')

    def _state(self) -> tuple[int, str]:
        """The level and message of the planner's state (no numbers: those are values)."""
        st = self.tracker.status
        level, message = ru.OK, f'tracking {st.mode}, {st.phase}'
        if self._reported_problem:
            level, message = ru.WARN, f'open loop: {problem_kind(self._reported_problem)}'
        elif st.phase == 'stopped':
            level, message = ru.ERROR, f'stopped: {st.stop_reason}'
        if level == ru.OK and self._obstacle_problem is not None:
            level, message = ru.WARN, 'obstacle messages ignored'
        return level, message

    def _report_change(self) -> None:
        """Report at once if the state changed (the 1 Hz timer sends the summary)."""
        if self._diag.changed(*self._state()):
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        st = self.tracker.status
        values = {'pose_problem': self._reported_problem or '',
                  'obstacle_problem': self._obstacle_problem or '',
                  'mode': st.mode, 'phase': st.phase, 'weight': st.weight,
                  'cross_track_m': st.cross_track_m, 'max_cross_track_m': st.max_cross_track_m,
                  'heading_rad': st.heading_rad, 'goal_reached': st.goal_reached,
                  'pose_wait_timeouts': self.pose_wait_timeouts,
                  'obstacles_ignored': self.obstacles_ignored}
        self._diag.publish(self.get_clock().now().to_msg(), *self._state(), values)

    def _listeners_ready(self) -> bool:
        """Every node of ``wait_for_nodes`` subscribes to one of the reference topics, and
        every subscription discovered on them is matched by this node's writer; in lock
        step, the pose source is matched (each tick after the first pairs with its pose) and,
        in closed loop, both wheel loops are known, so that every run starts with the same
        plan."""
        if self.lock_step:
            missing = ([f'a publisher of {self.pose_topic}'] if self._pose_sub.get_publisher_count() == 0
                       else [])
            if self.tracking_cfg.mode == 'closed_loop' and set(self.loops) != set(SIDES):
                missing.append('both controllers\' wheel/<side>/closed_loop')
            if missing:
                if not self._said_waiting:
                    self._said_waiting = True
                    self.get_logger().info('lock step: waiting for ' + ' and '.join(missing))
                return False
        pubs = {self.resolve_topic_name(f'wheel/{s}/reference'): p for s, p in self._ref_pubs.items()}
        pubs[self.resolve_topic_name('plan/wheel_reference')] = self._stamped_pub
        seen: set[str] = set()
        for topic, pub in pubs.items():
            infos = self.get_subscriptions_info_by_topic(topic)
            if pub.get_subscription_count() < len(infos):
                return False
            seen |= {i.node_name for i in infos}
        return self.wait_for_nodes <= seen

    def _publish_references(self, stamp_ns: int, wl: float, wr: float) -> None:
        """Both wheels' references for the tick stamped ``stamp_ns``, and the two-wheel
        copy for recorders."""
        self._answered = (stamp_ns, wl, wr)
        for side, w in (('left', wl), ('right', wr)):
            self._ref_pubs[side].publish(self._ref_msgs[side](stamp_ns, w))
        js = JointState()
        js.header.stamp = msgs.ns_to_stamp(stamp_ns)
        js.name = [self.joints['left'], self.joints['right']]
        js.velocity = [wl, wr]
        self._stamped_pub.publish(js)

    def _on_pose(self, msg: Odometry) -> None:
        pose = msgs.pose_from_odometry(msg)
        # Everything but its age, which counts from the tick that uses it (_pose_for).
        problem = pose_problem(pose, msg.pose.covariance, msg.header.frame_id, self.frame_id,
                               0.0, math.inf)
        if not problem:
            self.odom_pose = pose
        stamp = msgs.stamp_to_ns(msg.header.stamp)
        self._poses.append((stamp, pose, problem))
        if self._pending_ns is not None and stamp >= self._pose_due_ns(self._pending_ns):
            self._answer(self._pending_ns)

    def _on_obstacle(self, msg: PolygonStamped) -> None:
        problem, obstacle = None, None
        if msg.header.frame_id and msg.header.frame_id != self.frame_id:
            problem = f'frame {msg.header.frame_id!r}, expected {self.frame_id!r} (no TF here)'
        else:
            try:
                obstacle = Obstacle(tuple((float(p.x), float(p.y)) for p in msg.polygon.points))
            except ValueError as exc:
                problem = str(exc)
        if problem is not None:
            # One line per change of state, not one per message; the count is on diagnostics.
            self.obstacles_ignored += 1
            if problem != self._obstacle_problem:
                self.get_logger().warn(f'obstacle messages ignored: {problem} (said once until '
                                       f'it changes; counted as obstacles_ignored on diagnostics)')
                self._obstacle_problem = problem
                self._report_change()
            return
        if self._obstacle_problem is not None:
            self.get_logger().info(f'obstacle messages usable again ({self.obstacles_ignored} '
                                   f'ignored so far)')
            self._obstacle_problem = None
            self._report_change()
        if obstacle == self.obstacle:
            return                      # the same obstacle again: the plan stands
        self.obstacle = obstacle
        self._request_replan()

    # --- parameters ------------------------------------------------------
    def _check(self, values: dict[str, Any]):
        """The whole change, checked off the running state: the plan's configuration and the
        tracking design on the wheel loops known now (an unstable one is refused)."""
        planning = config_from_parameters(values)
        tracking = tracking_from_parameters(values)
        design = self._design_for(tracking, self.loops, planning[0])
        return planning, tracking, design

    def _apply_parameters(self, candidate, params) -> None:
        (self.asked_cfg, origin, self.obstacle), self.tracking_cfg, design = candidate
        self._set_cfg()
        if any(p.name.startswith('start.') for p in params):
            self.origin = origin
        self.tracker.set_limits(self.cfg.max_wheel_speed_rad_s, self.cfg.max_accel_m_s2,
                                self.cfg.geometry)
        self.design = design
        self.tracker.reconfigure(design, self.tracking_cfg)
        was = self.enabled
        self.enabled = bool(self.get_parameter('enabled').value)
        if self.enabled and not was:
            self.get_logger().info('enabled: planning anew from the rover\'s pose, at rest')
            self._replan_now(v0=0.0)
            return
        if not self.enabled and was:
            self.get_logger().info('disabled: no wheel references from here on')
        if all(p.name in TRACKING_ONLY for p in params):
            self.get_logger().info(f'tracking {self.tracking_cfg.mode}'
                                   + (f'; {design.describe()}' if design else ''))
            self._publish_status()
            return
        self._request_replan()

    def safe_stop(self) -> None:
        """References of 0 from now on (stamped 0)."""
        self._publish_references(0, 0.0, 0.0)


def problem_kind(problem: str) -> str:
    """A pose problem without its numbers (``pose is # s old ...``): what changes state."""
    return re.sub(r'[-+]?\d+(\.\d*)?(e[-+]?\d+)?', '#', problem)


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(PathPlannerNode, args, prog='path_planner')


if __name__ == '__main__':
    raise SystemExit(main())
