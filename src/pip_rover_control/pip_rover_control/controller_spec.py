"""pip_controller's parameters and the configuration they make (no ROS: the node and
the headless mission build a wheel's controller from the same rows)."""

from __future__ import annotations

import math
from typing import Any

from pip_rover_common.params import WAIT_FOR_NODES, Param

from .tdc import ActuatorLimits, PIPDesign, TransferFunction, load_model
from .wheel import ControllerConfig, DesignSpec, check_design

P = Param
#: The node's one parameter spec.
PARAMETERS: list[Param] = [
    P('wheel', 'left', 'which wheel: left or right', fixed=True),
    P('lock_step', False, 'lock-step simulation (needs use_sim_time): a sample waits for the '
      'reference stamped for its own tick', fixed=True),
    WAIT_FOR_NODES,
    P('sample_rate_hz', 20.0, 'the wheel loop\'s sampling rate (the I/O node\'s, shared in the '
      'params file): model.sample_time_s must match it', (1.0, 1000.0), fixed=True),
    P('model_file', '', 'YAML model file written by identify; when set it replaces model.*'),
    P('model.a', [-0.25], 'a1 .. an of A(z^-1) = 1 + a1 z^-1 + ... (eq. 7 convention)'),
    P('model.b', [1.2639], 'b_delta ..: B(z^-1) from its first non-zero coefficient'),
    P('model.delay', 1, 'pure time delay delta in samples', (1, 50)),
    P('model.sample_time_s', 0.05, 'sampling interval of the model in s', (0.001, 10.0)),
    P('model.y_unit', 'rpm', 'unit of the model output: rpm or rad/s'),
    P('model.u_unit', 'percent', 'unit of the model input: percent of drive voltage'),
    P('model.allow_unstable', False, 'accept an open-loop unstable model (these motors are '
      'stable, so one is refused as a mistake unless this is true)'),
    P('design.method', 'lq', 'lq, poles, gains or matched'),
    P('design.q', [50.0, 1.0], 'LQ: diagonal of Q, n + m entries [q_y.., q_u.., q_z]'),
    P('design.r', 1.0, 'LQ: input weight R > 0', (1e-9, 1e12)),
    P('design.poles', [0.8, 0.8], 'poles: real parts of the n + m closed-loop poles'),
    P('design.poles_imag', [0.0, 0.0], 'poles: imaginary parts (conjugate pairs)'),
    P('design.gains', [0.1957, -0.1036], 'gains: explicit k = [f0.., g1.., -k_I]'),
    P('match.a', [-0.2507], 'matched: the other wheel\'s a'),
    P('match.b', [0.9572], 'matched: the other wheel\'s b'),
    P('match.delay', 1, 'matched: the other wheel\'s delay', (1, 50)),
    P('limits.u_min', 0.0, 'lowest drive command in percent', (-100.0, 100.0)),
    P('limits.u_max', 100.0, 'highest drive command in percent', (-100.0, 100.0)),
    P('stale_timeout_s', 0.15, 'no speed sample for this long: stop and report', (0.001, 60.0)),
    P('reference_timeout_s', 2.0, 'a reference older than this decays to 0 (0: never)', (0.0, 3600.0)),
    P('max_reference_rad_s', 50.0, 'references beyond +-this are rejected', (0.0, 1e6)),
    P('standstill_after_s', 0.0, 'a reference of exactly 0 held this long puts the wheel in '
      'standstill: command 0, nothing integrates, until the reference leaves 0 (0: the '
      'design\'s 2 % settling time; < 0: never)', (-1.0, 3600.0)),
    P('gains', [], 'the gains in force, k = [f0.., g1.., -k_I] (set by the node: a set from '
      'outside is refused)'),
]
DIAG_PERIOD_S = 1.0


def config_from_parameters(values: dict[str, Any]) -> ControllerConfig:
    """Build the validated configuration from parameter values (ValueError if invalid)."""
    if values['model_file']:
        model = load_model(values['model_file'])
    else:
        model = TransferFunction(a=values['model.a'], b=values['model.b'],
                                 delay=values['model.delay'],
                                 sample_time_s=values['model.sample_time_s'],
                                 y_unit=values['model.y_unit'], u_unit=values['model.u_unit'])
    loop_s = 1.0 / values['sample_rate_hz']
    if not math.isclose(model.sample_time_s, loop_s, rel_tol=1e-9):
        raise ValueError(f'the model\'s sample time {model.sample_time_s:g} s does not match the '
                         f'loop\'s sample_rate_hz {values["sample_rate_hz"]:g} ({loop_s:g} s): '
                         f'identify the model at the loop\'s rate, or set sample_rate_hz')
    re, im = list(values['design.poles'] or []), list(values['design.poles_imag'] or [])
    if im and len(im) != len(re):
        raise ValueError(f'design.poles_imag must have as many entries as design.poles '
                         f'({len(re)}), found {len(im)}')
    poles = tuple(complex(x, y) for x, y in zip(re, im or [0.0] * len(re), strict=False))
    method = values['design.method']
    # Built (so checked) whatever the method: a parameter the node holds is always valid.
    match = TransferFunction(a=values['match.a'], b=values['match.b'],
                             delay=values['match.delay'],
                             sample_time_s=model.sample_time_s, y_unit=model.y_unit)
    spec = DesignSpec(method=method, q=tuple(values['design.q'] or ()), r=values['design.r'],
                      poles=poles, gains=tuple(values['design.gains'] or ()), match_model=match)
    return ControllerConfig(
        wheel=values['wheel'], model=model, design=spec,
        limits=ActuatorLimits(values['limits.u_min'], values['limits.u_max']),
        stale_timeout_s=values['stale_timeout_s'],
        reference_timeout_s=values['reference_timeout_s'],
        max_reference_rad_s=values['max_reference_rad_s'],
        standstill_after_s=values['standstill_after_s'],
        allow_unstable_model=values['model.allow_unstable'])


def check(values: dict[str, Any]) -> tuple[ControllerConfig, PIPDesign]:
    """The whole configuration, designed once and checked (ValueError if invalid)."""
    config = config_from_parameters(values)
    return config, check_design(config)
