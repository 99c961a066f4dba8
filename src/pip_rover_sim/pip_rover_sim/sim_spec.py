"""rover_sim's own parameters (beyond the loop's) and the plant they configure (no ROS:
the node and the headless mission build the simulated rover from the same rows)."""

from __future__ import annotations

from typing import Any

from pip_rover_common.kinematics import DriveGeometry, Pose2D
from pip_rover_common.params import WAIT_FOR_NODES, Param
from pip_rover_control.tdc import TransferFunction

from .plant import PAPER_MODELS, SIDES, MotorConfig, PoseFixConfig, SimConfig

P = Param
#: rover_sim's own parameters (beyond the loop's).  The plant's may change while running
#: (validated together); the rest are fixed at start.
PARAMETERS: list[Param] = []
for _s in SIDES:
    _m = PAPER_MODELS[_s]
    PARAMETERS += [
        P(f'{_s}.a', _m.a.tolist(), f'true {_s} motor a1..an (rpm per percent model)'),
        P(f'{_s}.b', _m.b.tolist(), f'true {_s} motor b_delta..'),
        P(f'{_s}.delay', 1, f'true {_s} motor delay in samples', (1, 50)),
        P(f'{_s}.gain_mismatch', 1.0, f'factor on the {_s} motor gain (B)', (0.01, 100.0)),
        P(f'{_s}.pole_mismatch', 1.0, f'factor on the {_s} motor a coefficients', (0.0, 10.0)),
        P(f'{_s}.radius_m', 0.0, f'true {_s} wheel radius in m (0: wheel_radius_m)', (0.0, 10.0)),
        P(f'{_s}.slip', 0.0, f'fraction of the {_s} wheel\'s ground speed lost', (0.0, 0.9)),
        P(f'{_s}.tach_gain', 1.0, f'{_s} tachometer gain (reading per true rad/s)', (0.01, 100.0)),
        P(f'{_s}.tach_bias_rad_s', 0.0, f'{_s} tachometer bias in rad/s', (-100.0, 100.0)),
    ]
PARAMETERS += [
    P('dead_zone_percent', 0.0, 'static friction: a motor gets the command less this much '
      '(toward 0; nothing below it)', (0.0, 100.0)),
    P('slip_noise_std', 0.0, 'standard deviation of each wheel\'s slip from sample to sample',
      (0.0, 0.5)),
    P('drive_min', 0.0, 'actuator saturation: lowest drive in percent', (-100.0, 100.0)),
    P('drive_max', 100.0, 'actuator saturation: highest drive in percent', (-100.0, 100.0)),
    P('tach_noise_std_rad_s', 0.0, 'tachometer noise standard deviation in rad/s', (0.0, 100.0)),
    P('tach_quantum_rad_s', 0.0, 'tachometer quantisation step in rad/s (0: none)', (0.0, 100.0)),
    P('wheel_radius_m', 0.1, 'wheel radius r in m', (1e-3, 10.0)),
    P('track_m', 0.5, 'track H between the driven wheels in m', (1e-3, 100.0)),
    P('fast', False, 'lock-step fast mode publishing /clock', fixed=True),
    P('fast_timeout_s', 0.5, 'fast mode: wall time to wait for commands before stepping anyway',
      (0.001, 60.0), fixed=True),
    WAIT_FOR_NODES,
    P('seed', 0, 'random seed of the tachometer noise', (0, 2 ** 31 - 1), fixed=True),
    P('initial_pose.x', 0.0, 'initial x in m', (-1e6, 1e6), fixed=True),
    P('initial_pose.y', 0.0, 'initial y in m', (-1e6, 1e6), fixed=True),
    P('initial_pose.yaw', 0.0, 'initial heading in rad', (-10.0, 10.0), fixed=True),
    P('pose_fix.rate_hz', 0.0, 'absolute pose fixes on sim/pose_fix per second (0: none)',
      (0.0, 1000.0)),
    P('pose_fix.noise_std_m', 0.05, 'fix position noise standard deviation in m', (1e-6, 100.0)),
    P('pose_fix.heading_noise_std_rad', -1.0, 'fix heading noise standard deviation in rad '
      '(< 0: the fix has no heading)', (-1.0, 10.0)),
    P('pose_fix.latency_s', 0.0, 'a fix comes out this long after the sample it is of',
      (0.0, 10.0)),
    P('pose_fix.frame_id', 'map', 'frame of the fixes', fixed=True),
    P('odom_frame', 'odom', 'frame of the ground-truth pose', fixed=True),
    P('base_frame', 'base_link', 'child frame of the ground truth', fixed=True),
]


def fix_config_from_parameters(values: dict[str, Any]) -> PoseFixConfig:
    return PoseFixConfig(rate_hz=values['pose_fix.rate_hz'],
                         noise_std_m=values['pose_fix.noise_std_m'],
                         heading_noise_std_rad=values['pose_fix.heading_noise_std_rad'],
                         latency_s=values['pose_fix.latency_s'])


def config_from_parameters(values: dict[str, Any], sample_time_s: float) -> SimConfig:
    """Validated plant configuration from parameter values (ValueError if invalid)."""
    motors = {}
    for s in SIDES:
        model = TransferFunction(a=values[f'{s}.a'], b=values[f'{s}.b'],
                                 delay=values[f'{s}.delay'], sample_time_s=sample_time_s)
        motors[s] = MotorConfig(model=model, gain_mismatch=values[f'{s}.gain_mismatch'],
                                pole_mismatch=values[f'{s}.pole_mismatch'],
                                dead_zone_percent=values['dead_zone_percent'],
                                u_min=values['drive_min'], u_max=values['drive_max'],
                                radius_m=values[f'{s}.radius_m'] or None, slip=values[f'{s}.slip'],
                                tach_gain=values[f'{s}.tach_gain'],
                                tach_bias_rad_s=values[f'{s}.tach_bias_rad_s'], side=s)
    return SimConfig(left=motors['left'], right=motors['right'],
                     geometry=DriveGeometry(values['wheel_radius_m'], values['track_m']),
                     tach_noise_std_rad_s=values['tach_noise_std_rad_s'],
                     tach_quantum_rad_s=values['tach_quantum_rad_s'],
                     slip_noise_std=values['slip_noise_std'],
                     initial_pose=Pose2D(values['initial_pose.x'], values['initial_pose.y'],
                                         values['initial_pose.yaw']),
                     seed=values['seed'])
