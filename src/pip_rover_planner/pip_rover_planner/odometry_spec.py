"""odometry's parameters and the cores they configure (no ROS: the node and the headless
mission build the integrator, its rest detector and the fusion from the same rows)."""

from __future__ import annotations

from dataclasses import dataclass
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

from .fusion import FusionConfig
from .odometry import OdometryConfig

P = Param
#: The node's one parameter spec (all fixed at start): its own rows here, the rest
#: stated by the configurations they make and the shared quantities.
PARAMETERS: list[Param] = [
    *rows(DriveGeometry, fixed=True),
    JOINT_NAMES,
    P('odom_frame', 'odom', 'frame of the pose', fixed=True),
    P('base_frame', 'base_link', 'child frame (of the twist)', fixed=True),
    *INITIAL_POSE,
    WAIT_FOR_NODES,
    P('trajectory_every', 20, 'publish trajectory every this many samples', (1, 100000), fixed=True),
    P('trajectory_max_poses', 12000, 'trajectory keeps the newest this many poses (12000: '
     '10 min at 20 Hz), so that a long run neither grows without bound nor slows down',
     (1, 10_000_000), fixed=True),
    *rows(OdometryConfig),
    P('rest_after_s', 0.5, 'wheels with exactly 0 drive (JointState effort) for this long are at '
      'rest: their tachometer noise is not integrated (0: off)', (0.0, 60.0), fixed=True,
      unit='s'),
    SAMPLE_RATE_HZ,
    P('fix_topic', '', 'absolute pose fixes to fuse (geometry_msgs/PoseWithCovarianceStamped); '
      'empty: none', fixed=True),
    P('map_frame', 'map', 'frame of the fixes and of the fused pose', fixed=True),
    P('enable_odom_tf', True, 'publish odom -> base_link on /tf (false: another node owns it)',
      fixed=True),
    P('enable_map_tf', True, 'with fixes, publish map -> odom on /tf (false: another node, '
      'e.g. robot_localization, owns it)', fixed=True),
    *rows(FusionConfig, 'fusion.', exclude=('wheel_speed_noise_std_rad_s',)),
]
#: Old names a params file may still use.
RENAMED = [Renamed('left_joint', 'joint_names', 0), Renamed('right_joint', 'joint_names', 1),
           Renamed('max_wheel_speed_rad_s', 'reject_wheel_speed_rad_s')]


@dataclass(frozen=True)
class OdometrySetup:
    """What the parameters make: the integrator's configuration, the initial pose, the
    rest detector's settings and, with a ``fix_topic``, the fusion's."""

    odometry: OdometryConfig
    initial: Pose2D
    rest_after_s: float
    sample_time_s: float
    fusion: FusionConfig | None


def setup_from_parameters(v: dict[str, Any]) -> OdometrySetup:
    """Validated configurations from parameter values (ValueError if invalid)."""
    geometry = build(DriveGeometry, v)
    T = 1.0 / v['sample_rate_hz']
    if len(v['joint_names']) != 2:
        raise ValueError(f'joint_names must have 2 entries, found {len(v["joint_names"])}')
    fusion = (build(FusionConfig, v, 'fusion.', geometry=geometry) if v['fix_topic'] else None)
    return OdometrySetup(
        odometry=build(OdometryConfig, v, geometry=geometry, sample_time_s=T),
        initial=Pose2D(v['initial_pose.x'], v['initial_pose.y'], v['initial_pose.yaw']),
        rest_after_s=v['rest_after_s'], sample_time_s=T, fusion=fusion)
