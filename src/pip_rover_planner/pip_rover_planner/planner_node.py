"""``path_planner``: plans around the obstacle and streams the wheel-speed references.

The policy is the plan session's (:mod:`.session`); this node carries its messages
(the topics in full: docs/nodes/path_planner.md).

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
  pose loop is designed on, and their standstill;
* service ``~/stop`` (std_srvs/Trigger): a commanded stop, at once (the references go out
  as stops, on which the controllers drive 0), ending the plan as stopped.
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any, Sequence

from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Odometry, Path
from pip_rover_interfaces.msg import ClosedLoop, PlanSample, PlanStatus
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from pip_rover_common import msgs
from pip_rover_common import ros_util as ru
from pip_rover_common.kinematics import Pose2D
from pip_rover_common.lines import ERROR, INFO, WARN
from pip_rover_common.readiness import Readiness

from .messages import PlanSampleMessage, path_poses, plan_markers, session_status
from .planner_spec import (PARAMETERS, RENAMED, START, TRACKING_ONLY, config_from_parameters,
                           tracking_from_parameters)
from .session import PlanSession, PoseUncertainty
from .tracking import pose_problem
from .wheel_loops import SIDES

#: How often the steady-clock watchdog looks for a pose that is late.
POSE_CHECK_PERIOD_S = 0.02


class PathPlannerNode(Node):
    def __init__(self, node_name: str = 'path_planner', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        v = ru.declare_spec(self, PARAMETERS, RENAMED)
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
        self._stop_msgs = {s: msgs.WheelMessage(j, 'velocity', self.get_fully_qualified_name(),
                                                stop=True) for s, j in self.joints.items()}
        self._path_pub = self.create_publisher(Path, 'planned_path', ru.LATCHED)
        self._obstacle_pub = self.create_publisher(PolygonStamped, 'obstacle/current', ru.LATCHED)
        self._markers_pub = self.create_publisher(MarkerArray, 'plan/markers', ru.LATCHED)
        self._status_pub = self.create_publisher(PlanStatus, 'plan/status', ru.LATCHED)
        self._done_pub = self.create_publisher(Bool, 'plan/finished', ru.LATCHED)
        self._stamped_pub = self.create_publisher(JointState, 'plan/wheel_reference',
                                                  ru.SAMPLE_DEPTH)
        self._plan_sample_pub = self.create_publisher(PlanSample, 'plan/sample', ru.SAMPLE_DEPTH)
        self._plan_sample = PlanSampleMessage(self.frame_id)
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
        self.create_service(Trigger, '~/stop', self._on_stop)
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
        self._sample(stamp, pose, problem,
                     PoseUncertainty.of(msg.pose.covariance, msg.twist.covariance))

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

    def _sample(self, stamp: int, pose: Pose2D | None, problem: str,
                uncertainty: PoseUncertainty | None = None) -> None:
        if not self.readiness.check():
            return
        refs = self.session.on_sample(stamp, pose, problem, uncertainty)
        if refs is not None:
            self._publish_references(refs.stamp_ns, refs.omega_left, refs.omega_right,
                                     stop=refs.stop)
            self._plan_sample_pub.publish(self._plan_sample(refs.stamp_ns, self.session.plan_id,
                                                            refs.plan))
        self._flush()

    # --- messages out -----------------------------------------------------
    def _flush(self) -> None:
        """Say and publish what the session has to tell."""
        news = self.session.take_news()
        ru.say(self, news.log)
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
        poses = path_poses(s.expected_path)
        self._path_pub.publish(msgs.path(poses, stamp, self.frame_id))
        vertices = list(s.obstacle.vertices) if s.obstacle else []
        self._obstacle_pub.publish(msgs.polygon(vertices, stamp, self.frame_id))
        self._markers_pub.publish(plan_markers(vertices, poses, s.goal, stamp, self.frame_id))

    def _publish_status(self) -> None:
        self._status_pub.publish(session_status(self.session, self.frame_id, self._stamp_ns()))

    def _publish_references(self, stamp_ns: int, wl: float, wr: float, *,
                            stop: tuple[bool, bool] = (False, False)) -> None:
        """Both wheels' references for the sample stamped ``stamp_ns`` (``stop``: which of
        them as a stop, left and right), and the two-wheel copy for recorders."""
        for side, w, as_stop in (('left', wl, stop[0]), ('right', wr, stop[1])):
            out = self._stop_msgs if as_stop else self._ref_msgs
            self._ref_pubs[side].publish(out[side](stamp_ns, w))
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

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.session.commanded_stop()
        self._flush()
        return response

    # --- parameters ------------------------------------------------------
    def _check(self, values: dict[str, Any]):
        """The whole change, checked off the running state."""
        return self.session.check(*config_from_parameters(values),
                                  tracking_from_parameters(values))

    def _apply_parameters(self, change, params) -> None:
        enabled = bool(self.get_parameter('enabled').value)
        enabling = enabled and not self.session.enabled
        self.max_pose_age_ns = int(change.tracking.max_pose_age_s * 1e9)
        self.session.apply(change, start_changed=any(p.name in START for p in params),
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
