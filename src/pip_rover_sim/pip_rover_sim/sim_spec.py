"""rover_sim's own parameters (beyond the loop's) and the plant they configure (no ROS:
the node and the headless mission build the simulated rover from the same rows)."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from pip_rover_common.kinematics import DriveGeometry, Pose2D
from pip_rover_common.params import INITIAL_POSE, WAIT_FOR_NODES, Param, build, rows
from pip_rover_control.tdc import TransferFunction

from .plant import PAPER_MODELS, SIDES, MotorConfig, PoseFixConfig, SimConfig

#: The MotorConfig fields that are one parameter for both motors.
SHARED_BY_MOTORS = ('model', 'side', 'dead_zone_percent', 'u_min', 'u_max')

P = Param
#: rover_sim's own parameters (beyond the loop's): its rows here, the rest stated by the
#: configurations they make.  The plant's may change while running (validated
#: together); the rest are fixed at start.
PARAMETERS: list[Param] = []
for _s in SIDES:
    _m = PAPER_MODELS[_s]
    PARAMETERS += [
        P(f'{_s}.a', _m.a.tolist(), f'true {_s} motor a1..an (rpm per percent model)'),
        P(f'{_s}.b', _m.b.tolist(), f'true {_s} motor b_delta..'),
        P(f'{_s}.delay', _m.delay, f'true {_s} motor delay', (1, 50), unit='samples'),
        *(p.named(p.name, description=f'{_s}: {p.description}')
          for p in rows(MotorConfig, f'{_s}.', exclude=SHARED_BY_MOTORS)),
    ]
PARAMETERS += [
    *rows(MotorConfig, exclude=[f.name for f in fields(MotorConfig)
                                if f.name not in SHARED_BY_MOTORS]),
    *rows(SimConfig),
    *rows(DriveGeometry),
    P('fast', False, 'lock-step fast mode publishing /clock', fixed=True),
    P('fast_timeout_s', 0.5, 'fast mode: wall time to wait for commands before stepping anyway',
      (0.001, 60.0), fixed=True, unit='s'),
    WAIT_FOR_NODES,
    *INITIAL_POSE,
    *rows(PoseFixConfig, 'pose_fix.'),
    P('pose_fix.frame_id', 'map', 'frame of the fixes', fixed=True),
    P('odom_frame', 'odom', 'frame of the ground-truth pose', fixed=True),
    P('base_frame', 'base_link', 'child frame of the ground truth', fixed=True),
]


def fix_config_from_parameters(values: dict[str, Any]) -> PoseFixConfig:
    return build(PoseFixConfig, values, 'pose_fix.')


def config_from_parameters(values: dict[str, Any], sample_time_s: float) -> SimConfig:
    """Validated plant configuration from parameter values (ValueError if invalid)."""
    motors = {}
    for s in SIDES:
        model = TransferFunction(a=values[f'{s}.a'], b=values[f'{s}.b'],
                                 delay=values[f'{s}.delay'], sample_time_s=sample_time_s)
        side = {k[len(s) + 1:]: x for k, x in values.items() if k.startswith(f'{s}.')}
        shared = {k: values[k] for k in ('dead_zone_percent', 'drive_min', 'drive_max')}
        motors[s] = build(MotorConfig, {**side, **shared}, model=model, side=s)
    return build(SimConfig, values, left=motors['left'], right=motors['right'],
                 geometry=build(DriveGeometry, values),
                 initial_pose=Pose2D(values['initial_pose.x'], values['initial_pose.y'],
                                     values['initial_pose.yaw']))
