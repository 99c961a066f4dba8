"""``path_planner``: plans around the obstacle and streams the wheel-speed references.

The policy is the plan session's (:mod:`.session`); this node carries its messages
(the topics in full: docs/nodes.md).

* sub ``pose_topic`` (nav_msgs/Odometry, ``odom``): sample k's pose brings the
  references of sample k+1; sub ``joint_states``: without a publisher of the pose, or
  when a sample's pose is later than ``tracking.max_pose_age_s`` of wall time, the
  sample is answered from its joint states;
* pub ``wheel/<side>/reference`` (sensor_msgs/JointState, stamped with the sample it
  is for) and both on ``plan/wheel_reference``, only once the node is ready
  (:mod:`pip_rover_common.readiness`; both wheel loops known);
* pub, transient local: ``planned_path`` (the path the wheels are expected to drive),
  ``obstacle/current``, ``plan/markers`` (for rviz2 or Foxglove), ``plan/status``
  (pip_rover_interfaces/PlanStatus) and ``plan/finished`` (true once the references
  are 0 for good and both wheels stand still); ``diagnostics``;
* sub ``obstacle`` (geometry_msgs/PolygonStamped): replan; sub
  ``wheel/<side>/closed_loop`` (pip_rover_interfaces/ClosedLoop): the wheel loops the
  pose loop is designed on, and their standstill.
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any, Sequence

from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Odometry, Path
from pip_rover_interfaces.msg import ClosedLoop, PlanStatus
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from visualization_msgs.msg import MarkerArray

from pip_rover_common import msgs
from pip_rover_common import ros_util as ru
from pip_rover_common.kinematics import DriveGeometry, Pose2D
from pip_rover_common.readiness import WAIT_FOR_NODES, Readiness

from .cascade import TrackingConfig
from .messages import plan_markers, plan_status
from .planner import Obstacle, PlannerConfig
from .session import ERROR, INFO, WARN, PlanSession
from .tracking import pose_problem
from .wheel_loops import SIDES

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
    P('sample_rate_hz', 20.0, 'reference rate', (1.0, 1000.0), fixed=True),
    P('frame_id', 'odom', 'frame of the planned path', fixed=True),
    P('joint_names', ['left_wheel_joint', 'right_wheel_joint'],
     'JointState names of the left and right wheel', fixed=True),
    WAIT_FOR_NODES,
    P('pose_topic', 'odom', 'the pose tracked (nav_msgs/Odometry, in frame frame_id): sample '
      'k\'s pose brings the references of sample k+1', fixed=True),
    P('tracking.mode', 'closed_loop', 'closed_loop: track the pose; open_loop: the plan\'s '
      'references alone (the paper)'),
    P('tracking.equalise', True, 'pass the faster wheel\'s reference through G_slow/G_fast'),
    P('tracking.bandwidth_rad_s', 0.0, 'the pose loop\'s bandwidth (0: half the slower wheel '
      'loop\'s)', (0.0, 100.0)),
    P('tracking.damping', 1.0, 'the lateral error\'s damping ratio', (0.05, 10.0)),
    P('tracking.blend_s', 1.0, 'fade time of a mode switch or a lost pose', (0.05, 60.0)),
    P('tracking.xy_goal_tolerance_m', 0.05, 'goal reached within this distance', (1e-4, 100.0)),
    P('tracking.yaw_goal_tolerance_rad', 0.00873, 'goal reached within this heading (0.5 deg)',
      (1e-5, 3.2)),
    P('tracking.max_cross_track_m', 0.2, 'cross-track error budgeted in the corridor; beyond it '
      'the plan is made anew from the rover\'s pose', (0.001, 10.0)),
    P('tracking.max_replans', 3, 'replans for the cross-track error; one more stops the rover',
      (0, 1000)),
    P('tracking.max_pose_age_s', 0.25, 'wall time a sample\'s pose may come after its joint '
      'states; later, the sample is answered without it (open loop)', (0.001, 60.0)),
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
#: How often the steady-clock watchdog looks for a pose that is late.
POSE_CHECK_PERIOD_S = 0.02


def tracking_from_parameters(v: dict[str, Any]) -> TrackingConfig:
    return TrackingConfig(
        mode=v['tracking.mode'], equalise=v['tracking.equalise'],
        bandwidth_rad_s=v['tracking.bandwidth_rad_s'], damping=v['tracking.damping'],
        blend_s=v['tracking.blend_s'],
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
        if len(v['joint_names']) != 2:
            raise ValueError(f'joint_names must have 2 entries, found {len(v["joint_names"])}')
        self.joints = dict(zip(SIDES, v['joint_names'], strict=True))
        planning, origin, obstacle = config_from_parameters(v)
        self.session = PlanSession(planning, origin, obstacle, tracking_from_parameters(v))
        self.session.set_enabled(bool(v['enabled']))
        self._ref_pubs = {s: self.create_publisher(JointState, f'wheel/{s}/reference',
                                                   ru.SAMPLE_DEPTH) for s in SIDES}
        self._ref_msgs = {s: msgs.WheelMessage(j, 'velocity', self.get_fully_qualified_name())
                          for s, j in self.joints.items()}
        self._path_pub = self.create_publisher(Path, 'planned_path', ru.LATCHED)
        self._obstacle_pub = self.create_publisher(PolygonStamped, 'obstacle/current', ru.LATCHED)
        self._markers_pub = self.create_publisher(MarkerArray, 'plan/markers', ru.LATCHED)
        self._status_pub = self.create_publisher(PlanStatus, 'plan/status', ru.LATCHED)
        self._done_pub = self.create_publisher(Bool, 'plan/finished', ru.LATCHED)
        self._stamped_pub = self.create_publisher(JointState, 'plan/wheel_reference',
                                                  ru.SAMPLE_DEPTH)
        self._diag = ru.DiagnosticReporter(self, f'{self.get_name()}: pose tracking', 'path_planner')
        self.pose_topic = v['pose_topic']
        self.max_pose_age_ns = int(v['tracking.max_pose_age_s'] * 1e9)
        self._pose_stamp = -1                 # the newest pose's sample
        self._pose_late = False               # samples come without their pose
        self._waiting: deque[tuple[int, int]] = deque()  # samples without their pose: stamp, since
        self._pose_sub = self.create_subscription(Odometry, self.pose_topic, self._on_pose,
                                                  ru.SAMPLE_DEPTH)
        self.create_subscription(JointState, 'joint_states', self._on_joints, ru.SAMPLE_DEPTH)
        self.create_subscription(PolygonStamped, 'obstacle', self._on_obstacle, 10)
        for side in SIDES:
            self.create_subscription(ClosedLoop, f'wheel/{side}/closed_loop',
                                     lambda m, side=side: self._on_closed_loop(side, m), ru.LATCHED)
        self.readiness = Readiness(self, v['wait_for_nodes'] or [], needs=self.session.needs)
        self.create_timer(POSE_CHECK_PERIOD_S, self._pose_watchdog, clock=ru.steady_clock())
        self.create_timer(1.0, self._publish_diagnostics, clock=ru.steady_clock())
        ru.validated_parameters(self, PARAMETERS, self._check, self._apply_parameters)
        self._sources = ru.SourceGuard(self, SIDES, lambda: self.session.enabled)
        self._flush()

    # --- the sample clock -------------------------------------------------
    def _on_pose(self, msg: Odometry) -> None:
        pose = msgs.pose_from_odometry(msg)
        problem = pose_problem(pose, msg.pose.covariance, msg.header.frame_id, self.frame_id,
                               0.0, math.inf)
        stamp = msgs.stamp_to_ns(msg.header.stamp)
        self._pose_stamp = max(self._pose_stamp, stamp)
        if self._pose_late:
            self._pose_late = False
            self.get_logger().info(f'poses on {self.pose_topic} come again')
        self._sample(stamp, pose, problem)

    def _on_joints(self, msg: JointState) -> None:
        """A sample's joint states: its pose follows (odometry makes it from them)."""
        stamp = msgs.stamp_to_ns(msg.header.stamp)
        if stamp <= self._pose_stamp:
            return
        if self._pose_sub.get_publisher_count() == 0:
            self._sample(stamp, None, f'no publisher of {self.pose_topic}')
        elif self._pose_late:
            self._answer_without_pose(stamp)
        else:
            self._waiting.append((stamp, time.monotonic_ns()))

    def _pose_watchdog(self) -> None:
        """Steady clock, outside the sample path: a sample whose pose is later than
        tracking.max_pose_age_s is answered without it, and so are the next ones until a
        pose comes again."""
        w = self._waiting
        while w and w[0][0] <= self._pose_stamp:
            w.popleft()
        if w and time.monotonic_ns() - w[0][1] > self.max_pose_age_ns:
            self._pose_late = True
            self.get_logger().warn(f'no pose on {self.pose_topic} for the sample at '
                                   f'{w[0][0] * 1e-9:.2f} s within tracking.max_pose_age_s: '
                                   'answering its samples without a pose')
            self._answer_without_pose(w[-1][0])       # the newest: its references come next

    def _answer_without_pose(self, stamp: int) -> None:
        self._waiting.clear()
        if self.session.started:
            self.session.pose_timed_out()
        self._sample(stamp, None, f'no pose on {self.pose_topic}')

    def _sample(self, stamp: int, pose: Pose2D | None, problem: str) -> None:
        if not self.readiness.check():
            return
        refs = self.session.on_sample(stamp, pose, problem)
        if refs is not None:
            self._publish_references(refs.stamp_ns, refs.omega_left, refs.omega_right)
        self._flush()

    # --- messages out -----------------------------------------------------
    def _flush(self) -> None:
        """Say and publish what the session has to tell."""
        news = self.session.take_news()
        log = self.get_logger()
        for level, text in news.log:
            # One call site per severity: rclpy's logger refuses a site whose severity changes.
            if level == ERROR:
                log.error(text)
            elif level == WARN:
                log.warn(text)
            else:
                log.info(text)
        if news.plan:
            self._publish_plan()
        if news.status or news.plan:
            self._publish_status()
        if news.finished:
            self._done_pub.publish(Bool(data=self.session.finished))
        if self._diag.changed(*self._state()):
            self._publish_diagnostics()

    def _stamp_ns(self) -> int:
        """The stamp of what is published now: the newest references' sample (before the
        first: the node's clock, which under a lock-step sim reads 0 until then)."""
        return self.session.stamp_ns or self.get_clock().now().nanoseconds

    def _publish_plan(self) -> None:
        ns = self._stamp_ns()
        if ns == 0:
            return                  # sim time before the first sample: it goes out at its start
        s = self.session
        stamp = msgs.ns_to_stamp(ns)
        rows = s.expected_path
        poses = [Pose2D(*row) for row in rows[:: max(1, len(rows) // 400)]] + [Pose2D(*rows[-1])]
        self._path_pub.publish(msgs.path(poses, stamp, self.frame_id))
        vertices = list(s.obstacle.vertices) if s.obstacle else []
        self._obstacle_pub.publish(msgs.polygon(vertices, stamp, self.frame_id))
        self._markers_pub.publish(plan_markers(vertices, poses, s.goal, stamp, self.frame_id))

    def _publish_status(self) -> None:
        s = self.session
        ns = self._stamp_ns()
        if s.finished:
            ns = s.finished_ns
        self._status_pub.publish(plan_status(
            stamp_ns=ns, frame_id=self.frame_id, plan_id=s.plan_id, plan=s.plan,
            start=s.plan.start, start_source=s.plan_start_source, goal=s.goal,
            obstacle=s.obstacle.vertices if s.obstacle else (),
            rover_half_width_m=s.cfg.rover_half_width_m, clearance_m=s.cfg.clearance_m,
            expected_min_clearance_m=s.expected_min_clearance_m, tracking=s.status,
            finished=s.finished, design=s.design, pose_wait_timeouts=s.pose_timeouts))

    def _publish_references(self, stamp_ns: int, wl: float, wr: float) -> None:
        """Both wheels' references for the sample stamped ``stamp_ns``, and the two-wheel
        copy for recorders."""
        for side, w in (('left', wl), ('right', wr)):
            self._ref_pubs[side].publish(self._ref_msgs[side](stamp_ns, w))
        js = JointState()
        js.header.stamp = msgs.ns_to_stamp(stamp_ns)
        js.name = [self.joints['left'], self.joints['right']]
        js.velocity = [wl, wr]
        self._stamped_pub.publish(js)

    def _state(self) -> tuple[int, str]:
        level, message = self.session.state()
        return {INFO: ru.OK, WARN: ru.WARN, ERROR: ru.ERROR}[level], message

    def _publish_diagnostics(self) -> None:
        s = self.session
        st = s.status
        values = {'pose_problem': s.pose_problem, 'obstacle_problem': s.obstacle_problem,
                  'mode': st.mode, 'phase': st.phase, 'weight': st.weight,
                  'cross_track_m': st.cross_track_m, 'max_cross_track_m': st.max_cross_track_m,
                  'heading_rad': st.heading_rad, 'goal_reached': st.goal_reached,
                  'pose_wait_timeouts': s.pose_timeouts, 'bad_stamps': s.bad_stamps,
                  'obstacles_ignored': s.obstacles_ignored}
        self._diag.publish(self.get_clock().now().to_msg(), *self._state(), values)

    # --- messages in ------------------------------------------------------
    def _on_closed_loop(self, side: str, msg: ClosedLoop) -> None:
        data = msgs.closed_loop_data(msg)
        self.session.set_standstill(side, data.standstill, msgs.stamp_to_ns(msg.header.stamp))
        self.session.set_wheel_loop(side, data.num, data.den, data.sample_time_s,
                                    data.max_speed_rad_s)
        self._flush()

    def _on_obstacle(self, msg: PolygonStamped) -> None:
        self.session.obstacle_message(msg.header.frame_id, self.frame_id,
                                      [(p.x, p.y) for p in msg.polygon.points])
        self._flush()

    # --- parameters ------------------------------------------------------
    def _check(self, values: dict[str, Any]):
        """The whole change, checked off the running state."""
        return self.session.check(*config_from_parameters(values),
                                  tracking_from_parameters(values))

    def _apply_parameters(self, change, params) -> None:
        enabled = bool(self.get_parameter('enabled').value)
        enabling = enabled and not self.session.enabled
        self.max_pose_age_ns = int(change.tracking.max_pose_age_s * 1e9)
        self.session.apply(change, start_changed=any(p.name.startswith('start.') for p in params),
                           replan=not enabling and not all(p.name in TRACKING_ONLY for p in params))
        self.session.set_enabled(enabled)
        self._sources.update()
        self._flush()

    def safe_stop(self) -> None:
        """References of 0 from now on (stamped 0)."""
        self._publish_references(0, 0.0, 0.0)


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(PathPlannerNode, args, prog='path_planner')


if __name__ == '__main__':
    raise SystemExit(main())
