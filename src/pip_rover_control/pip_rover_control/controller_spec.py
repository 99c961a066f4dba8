"""pip_controller's parameters and the configuration they make (no ROS: the node and
the headless mission build a wheel's controller from the same rows)."""

from __future__ import annotations

import math
from typing import Any

from pip_rover_common.params import SAMPLE_RATE_HZ, WAIT_FOR_NODES, Param, build, rows

from .tdc import PAPER_MODELS, ActuatorLimits, PIPDesign, TransferFunction, load_model
from .tdc.model import U_UNITS, Y_UNITS_TO_RAD_S
from .wheel import METHODS, ControllerConfig, DesignSpec, check_design

P = Param
_OWN, _OTHER, _LIMITS = PAPER_MODELS['left'], PAPER_MODELS['right'], ActuatorLimits()
#: The node's one parameter spec: its own rows here, the rest stated by
#: :class:`~.wheel.ControllerConfig` and the shared quantities.
PARAMETERS: list[Param] = [
    *(p for p in rows(ControllerConfig) if p.name == 'wheel'),
    P('lock_step', False, 'lock-step simulation (needs use_sim_time): a sample waits for the '
      'reference stamped for its own tick', fixed=True),
    WAIT_FOR_NODES,
    SAMPLE_RATE_HZ,
    P('model_file', '', 'YAML model file written by identify; when set it replaces model.*'),
    P('model.a', _OWN.a.tolist(), 'a1 .. an of A(z^-1) = 1 + a1 z^-1 + ... (eq. 7 convention; '
      'default: the paper\'s left motor)'),
    P('model.b', _OWN.b.tolist(), 'b_delta ..: B(z^-1) from its first non-zero coefficient'),
    P('model.delay', _OWN.delay, 'pure time delay delta', (1, 50), unit='samples'),
    P('model.sample_time_s', _OWN.sample_time_s, 'sampling interval of the model (must be the '
      'loop\'s, 1 / sample_rate_hz)', (0.001, 10.0), unit='s'),
    P('model.y_unit', _OWN.y_unit, 'unit of the model output', choices=tuple(Y_UNITS_TO_RAD_S)),
    P('model.u_unit', _OWN.u_unit, 'unit of the model input: percent of drive voltage',
      choices=U_UNITS),
    *(p for p in rows(ControllerConfig) if p.name == 'model.allow_unstable'),
    P('design.method', 'lq', 'how the gains are made', choices=METHODS),
    P('design.q', [50.0, 1.0], 'LQ: diagonal of Q, n + m entries [q_y.., q_u.., q_z]'),
    P('design.r', 1.0, 'LQ: input weight R > 0', (1e-9, 1e12)),
    P('design.poles', [0.8, 0.8], 'poles: real parts of the n + m closed-loop poles'),
    P('design.poles_imag', [0.0, 0.0], 'poles: imaginary parts (conjugate pairs)'),
    P('design.gains', [0.1957, -0.1036], 'gains: explicit k = [f0.., g1.., -k_I]'),
    P('match.a', _OTHER.a.tolist(), 'matched: the other wheel\'s a (default: the paper\'s '
      'right motor)'),
    P('match.b', _OTHER.b.tolist(), 'matched: the other wheel\'s b'),
    P('match.delay', _OTHER.delay, 'matched: the other wheel\'s delay', (1, 50),
      unit='samples'),
    P('limits.u_min', _LIMITS.u_min, 'lowest drive command', (-100.0, 100.0), unit='%'),
    P('limits.u_max', _LIMITS.u_max, 'highest drive command', (-100.0, 100.0), unit='%'),
    *rows(ControllerConfig, exclude=('wheel', 'allow_unstable_model')),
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
    return build(ControllerConfig, values, model=model, design=spec,
                 limits=ActuatorLimits(values['limits.u_min'], values['limits.u_max']))


def check(values: dict[str, Any]) -> tuple[ControllerConfig, PIPDesign]:
    """The whole configuration, designed once and checked (ValueError if invalid)."""
    config = config_from_parameters(values)
    return config, check_design(config)
