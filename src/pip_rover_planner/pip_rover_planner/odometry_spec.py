"""odometry's parameters and the cores they configure (no ROS: the node and the headless
mission build the integrator, its rest detector and the fusion from the same rows)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pip_rover_common.kinematics import DriveGeometry, Pose2D
from pip_rover_common.params import WAIT_FOR_NODES, Param

from .fusion import FusionConfig
from .odometry import OdometryConfig

P = Param
#: The node's one parameter spec (all fixed at start).
PARAMETERS: list[Param] = [
    P('wheel_radius_m', 0.1, 'wheel radius r in m', (1e-3, 10.0), fixed=True),
    P('track_m', 0.5, 'track H between the driven wheels in m', (1e-3, 100.0), fixed=True),
    P('wheel_speed_noise_std_rad_s', 0.05, 'per-wheel speed noise for the covariance',
      (0.0, 100.0), fixed=True),
    P('left_joint', 'left_wheel_joint', 'JointState name of the left wheel', fixed=True),
    P('right_joint', 'right_wheel_joint', 'JointState name of the right wheel', fixed=True),
    P('odom_frame', 'odom', 'frame of the pose', fixed=True),
    P('base_frame', 'base_link', 'child frame (of the twist)', fixed=True),
    P('initial_pose.x', 0.0, 'initial x in m', (-1e6, 1e6), fixed=True),
    P('initial_pose.y', 0.0, 'initial y in m', (-1e6, 1e6), fixed=True),
    P('initial_pose.yaw', 0.0, 'initial heading in rad', (-10.0, 10.0), fixed=True),
    WAIT_FOR_NODES,
    P('trajectory_every', 20, 'publish trajectory every this many samples', (1, 100000), fixed=True),
    P('trajectory_max_poses', 12000, 'trajectory keeps the newest this many poses (12000: '
     '10 min at 20 Hz), so that a long run neither grows without bound nor slows down',
     (1, 10_000_000), fixed=True),
    P('max_wheel_speed_rad_s', 20.0, 'a wheel speed beyond this (no motor turns so fast: a '
      'corrupt reading) is rejected and counted', (0.01, 1e4), fixed=True),
    P('rest_after_s', 0.5, 'wheels with exactly 0 drive (JointState effort) for this long are at '
      'rest: their tachometer noise is not integrated (0: off)', (0.0, 60.0), fixed=True),
    P('sample_rate_hz', 20.0, 'the wheel loop\'s sampling rate (for rest_after_s; shared in the '
      'params file)', (1.0, 1000.0), fixed=True),
    P('fix_topic', '', 'absolute pose fixes to fuse (geometry_msgs/PoseWithCovarianceStamped); '
      'empty: none', fixed=True),
    P('map_frame', 'map', 'frame of the fixes and of the fused pose', fixed=True),
    P('enable_odom_tf', True, 'publish odom -> base_link on /tf (false: another node owns it)',
      fixed=True),
    P('enable_map_tf', True, 'with fixes, publish map -> odom on /tf (false: another node, '
      'e.g. robot_localization, owns it)', fixed=True),
    P('fusion.calibrate', True, 'estimate the wheel radii and the track from the fixes',
      fixed=True),
    P('fusion.gate_probability', 0.999, 'a fix whose innovation lies beyond this chi-square '
      'quantile is an outlier', (0.6, 0.999999), fixed=True),
    P('fusion.history_s', 5.0, 'how late a fix may come (its stamp against the newest sample)',
      (0.1, 120.0), fixed=True),
]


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
    geometry = DriveGeometry(v['wheel_radius_m'], v['track_m'])
    T = 1.0 / v['sample_rate_hz']
    fusion = (FusionConfig(geometry=geometry,
                           wheel_speed_noise_std_rad_s=v['wheel_speed_noise_std_rad_s'],
                           calibrate=v['fusion.calibrate'],
                           gate_probability=v['fusion.gate_probability'],
                           history_s=v['fusion.history_s']) if v['fix_topic'] else None)
    return OdometrySetup(
        odometry=OdometryConfig(geometry=geometry,
                                wheel_speed_noise_std_rad_s=v['wheel_speed_noise_std_rad_s'],
                                max_wheel_speed_rad_s=v['max_wheel_speed_rad_s'],
                                sample_time_s=T),
        initial=Pose2D(v['initial_pose.x'], v['initial_pose.y'], v['initial_pose.yaw']),
        rest_after_s=v['rest_after_s'], sample_time_s=T, fusion=fusion)
