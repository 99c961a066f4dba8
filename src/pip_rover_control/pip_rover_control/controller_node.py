"""``pip_controller``: one wheel's 20 Hz PIP speed controller (a thin rclpy adapter).

Topics (relative, so ``__ns`` moves a whole rover; sensor_msgs/JointState, one joint):

* sub ``wheel/<wheel>/speed`` (``velocity``, rad/s, stamped with the sampling
  instant): each sample triggers one command at once (event driven: constant
  delay from sampling to actuation);
* sub ``wheel/<wheel>/reference`` (``velocity``, rad/s, stamped with the tick it is
  for; stamped 0: from the next sample on);
* pub ``wheel/<wheel>/command`` (``effort``, percent of drive voltage, stamped with
  the sample it answers);
* pub ``diagnostics`` (diagnostic_msgs/DiagnosticArray, 1 Hz): right after a
  command, so that it never delays one; without samples, from a timer.

Changing the model or design parameters redesigns the gains in flight,
bumplessly; an invalid change is rejected with the reason and the running
gains stay.  The gains in force are the read-only parameter ``gains``.
"""

from __future__ import annotations

from typing import Any, Sequence

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from pip_rover_common import msgs
from pip_rover_common import ros_util as ru
from .tdc import ActuatorLimits, TransferFunction, load_model
from .wheel import ControllerConfig, DesignSpec, WheelController

#: (name, default, description, range) of every parameter but ``gains``.
PARAMETERS: list[tuple[str, Any, str, tuple | None]] = [
    ('wheel', 'left', 'which wheel: left or right', None),
    ('model_file', '', 'YAML model file written by identify; when set it replaces model.*', None),
    ('model.a', [-0.25], 'a1 .. an of A(z^-1) = 1 + a1 z^-1 + ... (eq. 7 convention)', None),
    ('model.b', [1.2639], 'b_delta ..: B(z^-1) from its first non-zero coefficient', None),
    ('model.delay', 1, 'pure time delay delta in samples', (1, 50)),
    ('model.sample_time_s', 0.05, 'sampling interval of the model in s', (0.001, 10.0)),
    ('model.y_unit', 'rpm', 'unit of the model output: rpm or rad/s', None),
    ('model.u_unit', 'percent', 'unit of the model input: percent of drive voltage', None),
    ('design.method', 'lq', 'lq, poles, gains or matched', None),
    ('design.q', [50.0, 1.0], 'LQ: diagonal of Q, n + m entries [q_y.., q_u.., q_z]', None),
    ('design.r', 1.0, 'LQ: input weight R > 0', (1e-9, 1e12)),
    ('design.poles', [0.8, 0.8], 'poles: real parts of the n + m closed-loop poles', None),
    ('design.poles_imag', [0.0, 0.0], 'poles: imaginary parts (conjugate pairs)', None),
    ('design.gains', [0.1957, -0.1036], 'gains: explicit k = [f0.., g1.., -k_I]', None),
    ('match.a', [-0.2507], 'matched: the other wheel\'s a', None),
    ('match.b', [0.9572], 'matched: the other wheel\'s b', None),
    ('match.delay', 1, 'matched: the other wheel\'s delay', (1, 50)),
    ('limits.u_min', 0.0, 'lowest drive command in percent', (-100.0, 100.0)),
    ('limits.u_max', 100.0, 'highest drive command in percent', (-100.0, 100.0)),
    ('stale_timeout_s', 0.15, 'no speed sample for this long: stop and report', (0.001, 60.0)),
    ('reference_timeout_s', 2.0, 'a reference older than this decays to 0 (0: never)', (0.0, 3600.0)),
    ('max_reference_rad_s', 50.0, 'references beyond +-this are rejected', (0.0, 1e6)),
]
#: Fixed at start (not part of the controller's configuration).
LOCK_STEP = ('lock_step', False, 'lock-step simulation (needs use_sim_time): a sample waits '
             'for the reference stamped for its own tick')
NAMES = [p[0] for p in PARAMETERS]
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
    re, im = list(values['design.poles'] or []), list(values['design.poles_imag'] or [])
    if im and len(im) != len(re):
        raise ValueError(f'design.poles_imag must have as many entries as design.poles '
                         f'({len(re)}), found {len(im)}')
    poles = tuple(complex(x, y) for x, y in zip(re, im or [0.0] * len(re), strict=False))
    method = values['design.method']
    match = None
    if method == 'matched':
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
        max_reference_rad_s=values['max_reference_rad_s'])


class PIPControllerNode(Node):
    """Thin adapter over :class:`~pip_rover_control.wheel.WheelController`."""

    def __init__(self, node_name: str = 'pip_controller', **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        ru.declare_all(self, PARAMETERS)
        self._gains_descriptor = ru.ParameterDescriptor(
            description='the gains in force, k = [f0.., g1.., -k_I] (read only)', read_only=True)
        self.declare_parameter('gains', Parameter.Type.DOUBLE_ARRAY, self._gains_descriptor)
        lock_step = bool(ru.declare(self, *LOCK_STEP))
        if lock_step and not self.get_parameter('use_sim_time').value:
            raise ValueError('lock_step:=true pairs samples with the references of their sim-time '
                             'tick: start the controller with use_sim_time:=true as well')
        config = config_from_parameters(ru.parameter_values(self, NAMES))
        self.core = WheelController(config, lock_step=lock_step)
        self._publish_gains()

        side = config.wheel
        self._joint = f'{side}_wheel_joint'       # until the first sample names it
        self._pub = self.create_publisher(JointState, f'wheel/{side}/command', 10)
        self._diag = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        self.create_subscription(JointState, f'wheel/{side}/reference', self._on_reference, 10)
        self.create_subscription(JointState, f'wheel/{side}/speed', self._on_speed, 10)
        self.create_timer(config.stale_timeout_s / 3.0, self._check_stale)
        self._diag_clock = ru.steady_clock()
        self._diag_last_ns = self._diag_clock.now().nanoseconds
        self.create_timer(DIAG_PERIOD_S / 2, self._diagnostics_without_samples,
                          clock=self._diag_clock)
        ru.validated_parameters(self, NAMES, self._check, self._apply, fixed=('wheel', LOCK_STEP[0]))
        self.get_logger().info(self._describe())

    # --- topics --------------------------------------------------------
    def _now_ns(self) -> int:
        # The node's clock: wall time on the rover, sim time under a lock-step sim, so a
        # paused simulation is not mistaken for a stale sensor.
        return self.get_clock().now().nanoseconds

    def _on_reference(self, msg: JointState) -> None:
        got = msgs.wheel_value(msg, 'velocity')
        if got is None:
            self.core.status.rejected_references += 1
            return
        _joint, stamp, value = got
        self._publish(self.core.on_reference(value, stamp, self._now_ns()))

    def _on_speed(self, msg: JointState) -> None:
        got = msgs.wheel_value(msg, 'velocity')
        if got is None:
            self.core.status.invalid_samples += 1
            return
        joint, stamp, value = got
        self._joint = joint or self._joint
        self._publish(self.core.on_sample(value, stamp, self._now_ns()))

    def _publish(self, commands) -> None:
        for c in commands:
            self._pub.publish(msgs.wheel_message(self._joint, c.stamp_ns, effort=c.u))
        if commands and (self._diag_clock.now().nanoseconds - self._diag_last_ns
                         >= DIAG_PERIOD_S * 1e9):
            self._publish_diagnostics()

    def _diagnostics_without_samples(self) -> None:
        if self._diag_clock.now().nanoseconds - self._diag_last_ns >= 1.5 * DIAG_PERIOD_S * 1e9:
            self._publish_diagnostics()

    def _check_stale(self) -> None:
        if self.core.check_stale(self._now_ns()):
            self.get_logger().warn(f'no wheel/{self.core.config.wheel}/speed sample for '
                                   f'{self.core.config.stale_timeout_s:g} s: stopped publishing')
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        self._diag_last_ns = self._diag_clock.now().nanoseconds
        st = self.core.status
        level = ru.OK
        message = 'running'
        if st.stale:
            level, message = ru.WARN, 'no speed samples (stale input)'
        elif st.reference_stale:
            level, message = ru.WARN, 'reference timed out: holding 0'
        elif st.saturated_samples and self.core.law.last_u in (self.core.config.limits.u_min,
                                                              self.core.config.limits.u_max):
            level, message = ru.WARN, 'actuator saturated'
        values = {'samples': st.samples, 'invalid_samples': st.invalid_samples,
                  'old_samples': st.old_samples,
                  'rejected_references': st.rejected_references,
                  'saturated_samples': st.saturated_samples, 'stale_events': st.stale_events,
                  'command': st.last_u, 'gains': list(self.core.design.k.round(6)),
                  'settling_samples': self.core.design.metrics.settling_samples}
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.append(ru.diagnostic_status(
            f'{self.get_name()}: PIP wheel controller', f'wheel/{self.core.config.wheel}',
            level, message, values))
        self._diag.publish(arr)

    # --- parameters ------------------------------------------------------
    @staticmethod
    def _check(values: dict[str, Any]) -> ControllerConfig:
        config = config_from_parameters(values)
        WheelController(config)             # designs and checks; changes nothing running
        return config

    def _apply(self, config: ControllerConfig, params: list[Parameter]) -> None:
        old = self.core.design.k
        self.core.reconfigure(config)
        if tuple(old) != tuple(self.core.design.k):
            self._publish_gains()
            self.get_logger().info('redesigned: ' + self._describe())

    def _publish_gains(self) -> None:
        # gains is read only for users; the node itself updates it (this rclpy call
        # applies the descriptor given instead of checking read_only).
        self._set_parameters_atomically_common(
            [Parameter('gains', Parameter.Type.DOUBLE_ARRAY, list(map(float, self.core.design.k)))],
            descriptors={'gains': self._gains_descriptor})

    def _describe(self) -> str:
        d = self.core.design
        return (f'{self.core.config.wheel} wheel, {d.method} design: k = ['
                + ', '.join(f'{x:.4f}' for x in d.k) + '], closed-loop poles ['
                + ', '.join(f'{p.real:.4f}' + (f'{p.imag:+.4f}j' if abs(p.imag) > 5e-5 else '')
                            for p in d.closed_loop_poles)
                + f'], settles in {d.metrics.settling_samples} samples')

    def safe_stop(self) -> None:
        """On shutdown: command 0 for the newest sample, so the motor stops even before the
        I/O watchdog (a gate takes it only if no newer sample has gone out)."""
        stamp = self.core.answered_ns
        if stamp > 0:
            self._pub.publish(msgs.wheel_message(self._joint, stamp, effort=0.0))


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(PIPControllerNode, args, prog='pip_controller')


if __name__ == '__main__':
    raise SystemExit(main())
