"""``path_planner``: plans around the obstacle and streams the wheel-speed references.

* pub ``wheel/left/reference``, ``wheel/right/reference`` (sensor_msgs/JointState,
  one joint, ``velocity`` in rad/s, stamped with the tick it is for) once per
  sample: on a 20 Hz timer, or with ``use_sim_time`` once per ``/clock`` tick of
  the lock-step sim.  The plan starts at the first tick at which every listener
  (``wait_for_nodes``) is matched; until then no reference goes out, so the
  controllers hold the wheels at rest and a lock-step sim waits for tick 0's;
* pub ``planned_path`` (nav_msgs/Path, transient local: late subscribers get it);
* pub ``plan/status`` (std_msgs/String, JSON, transient local): status, end
  pose, length, minimum clearance, message;
* pub ``plan/finished`` (std_msgs/Bool, transient local): true once the plan
  has run out (references then stay 0);
* pub ``plan/wheel_reference`` (sensor_msgs/JointState): the same references,
  stamped (velocity = [left, right]), for recorders;
* sub ``obstacle`` (geometry_msgs/PolygonStamped, the footprint): replan;
* sub ``odom`` (nav_msgs/Odometry): the rover's state to replan from.

Replanning (a new ``obstacle`` message, or ``ros2 param set /path_planner
obstacle.x 6.0``) starts from the rover's current position and lateral offset
(odometry) and the current reference speed.  The lane change assumes a heading
parallel to the original line, so a replan asked for during a turn waits until
the plan is on its next straight segment.
"""

from __future__ import annotations

import json
import math
from typing import Any, Sequence

from geometry_msgs.msg import PolygonStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String

from pip_rover_common import msgs
from pip_rover_common import ros_util as ru
from pip_rover_common.kinematics import DriveGeometry, Pose2D

from .planner import Obstacle, Plan, PlannerConfig, PlanningError, plan_path

P = ru.Param
#: The node's one parameter spec.
PARAMETERS: list[ru.Param] = [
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
    P('wait_for_nodes', [], 'start the plan only once these nodes (the controllers, a recorder) '
      'subscribe to the references', fixed=True, empty_type=Parameter.Type.STRING_ARRAY),
]
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def config_from_parameters(v: dict[str, Any]) -> tuple[PlannerConfig, Pose2D, Obstacle | None]:
    cfg = PlannerConfig(
        geometry=DriveGeometry(v['wheel_radius_m'], v['track_m']),
        cruise_speed_m_s=v['cruise_speed_m_s'], max_wheel_speed_rad_s=v['max_wheel_speed_rad_s'],
        min_turn_radius_m=v['min_turn_radius_m'], max_arc_angle_deg=v['max_arc_angle_deg'],
        max_accel_m_s2=v['max_accel_m_s2'], goal_distance_m=v['goal_distance_m'],
        clearance_m=v['clearance_m'], rover_half_width_m=v['rover_half_width_m'],
        sample_time_s=1.0 / v['sample_rate_hz'])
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
        self.cfg, self.origin, self.obstacle = config_from_parameters(v)
        if len(v['joint_names']) != 2:
            raise ValueError(f'joint_names must have 2 entries, found {len(v["joint_names"])}')
        self.joints = dict(zip(('left', 'right'), v['joint_names'], strict=True))
        self._ref_pubs = {s: self.create_publisher(JointState, f'wheel/{s}/reference', 10)
                          for s in ('left', 'right')}
        self._ref_msgs = {s: msgs.WheelMessage(j, 'velocity') for s, j in self.joints.items()}
        self._path_pub = self.create_publisher(Path, 'planned_path', LATCHED)
        self._status_pub = self.create_publisher(String, 'plan/status', LATCHED)
        self._done_pub = self.create_publisher(Bool, 'plan/finished', LATCHED)
        self._stamped_pub = self.create_publisher(JointState, 'plan/wheel_reference', 10)
        self.create_subscription(PolygonStamped, 'obstacle', self._on_obstacle, 10)
        self.create_subscription(Odometry, 'odom', self._on_odom, 10)
        self.odom_pose: Pose2D | None = None
        self.plan: Plan = self._make_plan(self.origin, 0.0, 0.0)
        self._t0_ns: int | None = None
        self._k = 0
        self._replan_pending = False
        self.plan_done = False
        self._publish_plan()
        if self.get_parameter('use_sim_time').value:
            # Under a lock-step sim every /clock message is one tick: one reference each,
            # never two or none, whatever the timer would make of the jumps.
            self.create_subscription(Clock, '/clock', lambda m: self._tick(
                m.clock.sec * 1_000_000_000 + m.clock.nanosec), 10)
        else:
            self.create_timer(self.cfg.sample_time_s,
                              lambda: self._tick(self.get_clock().now().nanoseconds))
        ru.validated_parameters(self, PARAMETERS, config_from_parameters, self._apply_parameters)

    # --- planning --------------------------------------------------------
    def _make_plan(self, start: Pose2D, offset: float, v0: float) -> Plan:
        try:
            plan = plan_path(start, self.obstacle, self.cfg, start_offset_m=offset,
                             start_speed_m_s=v0, line_origin=self.origin)
        except PlanningError as exc:
            self.get_logger().error(str(exc))
            plan = exc.stop_plan
        self.get_logger().info(
            f'plan: {plan.status}, {plan.length_m:.2f} m in {plan.t[-1]:.1f} s, end '
            f'({plan.end_pose.x:.2f}, {plan.end_pose.y:.2f}, {math.degrees(plan.end_pose.yaw):.1f} deg)'
            + (f', min clearance {plan.min_clearance_m:.2f} m' if math.isfinite(plan.min_clearance_m) else '')
            + (f'; {plan.message}' if plan.message else ''))
        return plan

    def _publish_plan(self) -> None:
        stamp = self.get_clock().now().to_msg()
        p = self.plan
        poses = [Pose2D(*row) for row in p.poses[:: max(1, len(p.poses) // 400)]] + [p.end_pose]
        self._path_pub.publish(msgs.path(poses, stamp, self.frame_id))
        end = p.end_pose
        self._status_pub.publish(String(data=json.dumps({
            'status': p.status, 'message': p.message, 'length_m': p.length_m,
            'duration_s': float(p.t[-1]), 'end_pose': [end.x, end.y, end.yaw],
            'min_clearance_m': p.min_clearance_m if math.isfinite(p.min_clearance_m) else None,
            'rover_half_width_m': self.cfg.rover_half_width_m,
            'obstacle': [list(v) for v in self.obstacle.vertices] if self.obstacle else None})))
        self.plan_done = False
        self._done_pub.publish(Bool(data=False))

    def _replan_now(self) -> None:
        k = min(self._k, len(self.plan.t) - 1)
        v0 = float(self.plan.v[k])
        pose = self.odom_pose or Pose2D(*self.plan.poses[k])
        # Lateral offset from the original line; the heading is taken as the line's.
        c, s = math.cos(self.origin.yaw), math.sin(self.origin.yaw)
        offset = -(pose.x - self.origin.x) * s + (pose.y - self.origin.y) * c
        start = Pose2D(pose.x, pose.y, self.origin.yaw)
        self.plan = self._make_plan(start, offset, v0)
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

    # --- callbacks -------------------------------------------------------
    def _tick(self, now: int) -> None:
        if self._t0_ns is None:
            # Nothing goes out until every listener is matched: a reference published
            # before then could reach one controller and not the other.
            if not self._listeners_ready():
                return
            self._t0_ns = now
        self._k = int(round((now - self._t0_ns) * 1e-9 / self.cfg.sample_time_s))
        k = self._k
        if self._replan_pending:
            _, seg = self.plan.segment_at(float(self.plan.s[min(k, len(self.plan.t) - 1)]))
            if seg.curvature == 0.0:
                self._replan_pending = False
                self._replan_now()
                self._t0_ns = now
                k = self._k
        if k < len(self.plan.t):
            wl, wr = float(self.plan.omega_left[k]), float(self.plan.omega_right[k])
        else:
            wl = wr = 0.0
            if not self.plan_done:
                self.plan_done = True
                self._done_pub.publish(Bool(data=True))
                self.get_logger().info('plan finished')
        self._publish_references(now, wl, wr)

    def _listeners_ready(self) -> bool:
        """Every node of ``wait_for_nodes`` subscribes to one of the reference topics, and
        every subscription discovered on them is matched by this node's writer."""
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
        for side, w in (('left', wl), ('right', wr)):
            self._ref_pubs[side].publish(self._ref_msgs[side](stamp_ns, w))
        js = JointState()
        js.header.stamp = msgs.ns_to_stamp(stamp_ns)
        js.name = [self.joints['left'], self.joints['right']]
        js.velocity = [wl, wr]
        self._stamped_pub.publish(js)

    def _on_odom(self, msg: Odometry) -> None:
        self.odom_pose = msgs.pose_from_odometry(msg)

    def _on_obstacle(self, msg: PolygonStamped) -> None:
        if msg.header.frame_id and msg.header.frame_id != self.frame_id:
            self.get_logger().warn(f'obstacle in frame {msg.header.frame_id!r} ignored: '
                                   f'expected {self.frame_id!r} (no TF here)')
            return
        try:
            self.obstacle = Obstacle(tuple((float(p.x), float(p.y)) for p in msg.polygon.points))
        except ValueError as exc:
            self.get_logger().warn(f'obstacle message ignored: {exc}')
            return
        self._request_replan()

    def _apply_parameters(self, candidate, params) -> None:
        self.cfg, origin, self.obstacle = candidate
        if any(p.name.startswith('start.') for p in params):
            self.origin = origin
        self._request_replan()

    def safe_stop(self) -> None:
        """References of 0 from now on (stamped 0)."""
        self._publish_references(0, 0.0, 0.0)


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(PathPlannerNode, args, prog='path_planner')


if __name__ == '__main__':
    raise SystemExit(main())
