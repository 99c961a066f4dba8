"""path_planner's parameters and the configuration they make (no ROS: the node and the
headless mission build the plan session from the same rows)."""

from __future__ import annotations

from typing import Any

from pip_rover_common.kinematics import DriveGeometry, Pose2D
from pip_rover_common.params import (
    INITIAL_POSE,
    JOINT_NAMES,
    SAMPLE_RATE_HZ,
    WAIT_FOR_NODES,
    Param,
    Renamed,
    build,
    rows,
)

from .cascade import TrackingConfig
from .planner import Obstacle, PlannerConfig

P = Param
#: The node's one parameter spec: its own rows here, the rest stated by the
#: configurations they make (:func:`pip_rover_common.params.setting`) and the shared
#: quantities (:mod:`pip_rover_common.params`).
PARAMETERS: list[Param] = [
    P('enabled', True, 'publish wheel references (exactly one of path_planner and '
      'twist_to_wheels may be enabled); enabled again, it plans anew from the rover\'s pose'),
    P('obstacle.enabled', True, 'plan around the obstacle below'),
    P('obstacle.x', 10.0, 'obstacle centre x (odom frame)', (-1e6, 1e6), unit='m'),
    P('obstacle.y', 0.3, 'obstacle centre y', (-1e6, 1e6), unit='m'),
    P('obstacle.size', 2.0, 'cube side (at most 3)', (0.01, 100.0), unit='m'),
    *rows(PlannerConfig),
    *rows(DriveGeometry),
    *(p.named(p.name, fixed=False) for p in INITIAL_POSE),
    SAMPLE_RATE_HZ,
    P('frame_id', 'odom', 'frame of the planned path', fixed=True),
    JOINT_NAMES,
    WAIT_FOR_NODES,
    P('pose_topic', 'odom', 'the pose tracked (nav_msgs/Odometry, in frame frame_id): sample '
      'k\'s pose brings the references of sample k+1', fixed=True),
    *rows(TrackingConfig, 'tracking.'),
]
#: Old names a params file may still use.
RENAMED = [Renamed(f'start.{a}', f'initial_pose.{a}') for a in ('x', 'y', 'yaw')] + [
    Renamed('tracking.min_wheel_speed_rad_s', 'min_wheel_speed_rad_s')]
#: Parameters that retune the tracking, or hand the wheels over, and need no new plan.
TRACKING_ONLY = {p.name for p in rows(TrackingConfig, 'tracking.')} - {
    'tracking.max_cross_track_m', 'tracking.mode',    # the mode changes the plan too,
    'tracking.preview'}                                # and the lead is the plan's
TRACKING_ONLY.add('enabled')
#: Parameters that move the start.
START = {p.name for p in INITIAL_POSE}


def tracking_from_parameters(v: dict[str, Any]) -> TrackingConfig:
    return build(TrackingConfig, v, 'tracking.')


def config_from_parameters(v: dict[str, Any]) -> tuple[PlannerConfig, Pose2D, Obstacle | None]:
    cfg = build(PlannerConfig, v, geometry=build(DriveGeometry, v),
                sample_time_s=1.0 / v['sample_rate_hz'],
                # The paper's open loop keeps no budget for a tracking error it never sees.
                tracking_budget_m=(v['tracking.max_cross_track_m']
                                   if v['tracking.mode'] == 'closed_loop' else 0.0))
    start = Pose2D(v['initial_pose.x'], v['initial_pose.y'], v['initial_pose.yaw'])
    obstacle = (Obstacle.cube(v['obstacle.x'], v['obstacle.y'], v['obstacle.size'])
                if v['obstacle.enabled'] else None)
    return cfg, start, obstacle
