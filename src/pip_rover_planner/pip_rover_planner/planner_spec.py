"""path_planner's parameters and the configuration they make (no ROS: the node and the
headless mission build the plan session from the same rows)."""

from __future__ import annotations

from typing import Any

from pip_rover_common.kinematics import DriveGeometry, Pose2D
from pip_rover_common.params import WAIT_FOR_NODES, Param

from .cascade import TrackingConfig
from .planner import Obstacle, PlannerConfig

P = Param
#: The node's one parameter spec.
PARAMETERS: list[Param] = [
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
