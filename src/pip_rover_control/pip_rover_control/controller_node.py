"""``pip_controller``: one wheel's 20 Hz PIP speed controller (a thin rclpy adapter).

Topics (relative, so ``__ns`` moves a whole rover; sensor_msgs/JointState, one joint):

* sub ``wheel/<wheel>/speed`` (``velocity``, rad/s, stamped with the sampling
  instant): each sample triggers one command at once (event driven: constant
  delay from sampling to actuation);
* sub ``wheel/<wheel>/reference`` (``velocity``, rad/s, stamped with the tick it is
  for; stamped 0: from the next sample on; ``header.frame_id`` names the source, and
  one source at a time drives the wheel: :mod:`pip_rover_common.sources`; with
  ``effort`` 0 as well it is a stop: standstill, command 0, from its sample on);
* pub ``wheel/<wheel>/command`` (``effort``, percent of drive voltage, stamped with
  the sample it answers);
* pub ``diagnostics`` (diagnostic_msgs/DiagnosticArray, 1 Hz): right after a
  command, so that it never delays one; without samples, from a timer;
* pub ``wheel/<wheel>/closed_loop`` (pip_rover_interfaces/ClosedLoop, transient
  local): the loop in force from reference to speed, ``num``/``den`` in powers of
  z^-1 (:func:`~pip_rover_control.tdc.closed_loop_tf`), its sample time, settling
  samples, gains, the highest steady speed the drive limits allow, and whether the
  wheel is at standstill; again after every redesign or limit change, and whenever
  the wheel enters or leaves standstill (stamped with that sample), and when the
  tachometer's noise, measured from the model's residual, is first known or moves by
  more than 10 %.  The planner designs its pose loop on it and learns the wheels'
  standstill from it; odometry takes the noise for its covariance.

Changing the model or design parameters redesigns the gains in flight,
bumplessly; an invalid change is rejected with the reason and the running
gains stay.  The gains in force are the read-only parameter ``gains``.
"""

from __future__ import annotations

from typing import Any, Sequence

from rclpy.node import Node
from rclpy.parameter import Parameter
from pip_rover_interfaces.msg import ClosedLoop
from sensor_msgs.msg import JointState

from pip_rover_common import msgs
from pip_rover_common import ros_util as ru
from pip_rover_common.params import JOINT_NAMES
from pip_rover_common.readiness import Readiness
from pip_rover_common.sources import RELEASE_S, describe

from .controller_spec import DIAG_PERIOD_S, PARAMETERS, check, config_from_parameters
from .tdc import PIPDesign
from .wheel import WHEELS, ControllerConfig, WheelController

class PIPControllerNode(Node):
    """Thin adapter over :class:`~pip_rover_control.wheel.WheelController`."""

    def __init__(self, node_name: str = 'pip_controller', **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        values = ru.declare_spec(self, PARAMETERS)
        if values['lock_step'] and not self.get_parameter('use_sim_time').value:
            raise ValueError('lock_step:=true pairs samples with the references of their sim-time '
                             'tick: start the controller with use_sim_time:=true as well')
        config = config_from_parameters(values)
        self.core = WheelController(config, lock_step=values['lock_step'])
        self._owned = ru.validated_parameters(self, PARAMETERS, self._check, self._apply,
                                              owned=('gains',))
        self._publish_gains()

        side = config.wheel
        self._pub = self.create_publisher(JointState, f'wheel/{side}/command', ru.SAMPLE_DEPTH)
        # The command carries its wheel's joint name; the samples' name replaces the default.
        self._command = msgs.WheelMessage(JOINT_NAMES.default[WHEELS.index(side)], 'effort')
        self._diag = ru.DiagnosticReporter(self, f'{self.get_name()}: PIP wheel controller',
                                           f'wheel/{side}', DIAG_PERIOD_S)
        self._loop_pub = self.create_publisher(ClosedLoop, f'wheel/{side}/closed_loop', ru.LATCHED)
        self._loop_standstill: bool | None = None     # as last published
        self._publish_closed_loop(self._now_ns())
        self.create_subscription(JointState, f'wheel/{side}/reference', self._on_reference, 10)
        self.create_subscription(JointState, f'wheel/{side}/speed', self._on_speed, 10)
        self.create_timer(config.stale_timeout_s / 3.0, self._check_stale)
        # Diagnostics go by wall time (CLOCK_MONOTONIC, rcl's steady clock), whatever the
        # node's clock: the reporter reads time.monotonic_ns on every command.
        self.create_timer(DIAG_PERIOD_S / 2, self._diagnostics_without_samples,
                          clock=ru.steady_clock())
        self.readiness = Readiness(self, values['wait_for_nodes'] or [])
        self.get_logger().info(self._describe())

    # --- topics --------------------------------------------------------
    def _now_ns(self) -> int:
        # The node's clock: wall time on the rover, sim time under a lock-step sim, so a
        # paused simulation is not mistaken for a stale sensor.
        return self.get_clock().now().nanoseconds

    def _on_reference(self, msg: JointState) -> None:
        got = msgs.wheel_value(msg, 'velocity')
        stop = msgs.is_stop(msg)
        if got is None or stop is None:
            self.core.status.rejected_references += 1
            return
        _joint, stamp, value = got
        source = msg.header.frame_id
        commands = self.core.on_reference(value, stamp, self._now_ns(), source, stop)
        sources = self.core.sources
        if sources.holder != source and sources.new_rival(source):
            self.get_logger().error(
                f'wheel/{self.core.config.wheel}/reference: {describe(source)} sends references '
                f'while {describe(sources.holder)} drives: its references are refused until '
                f'{describe(sources.holder)} is silent for {RELEASE_S:g} s (said once per source; '
                'counted as foreign_references)')
            self._publish_diagnostics()
        self._publish(commands)

    def _on_speed(self, msg: JointState) -> None:
        got = msgs.wheel_value(msg, 'velocity')
        if got is None:
            self.core.status.invalid_samples += 1
            return
        joint, stamp, value = got
        if joint and joint != self._command.msg.name[0]:
            self._command.msg.name = [joint]        # answer in the I/O node's joint name
        mismatch = self.core.status.sample_period_mismatch_s
        self._publish(self.core.on_sample(value, stamp, self._now_ns()))
        if mismatch is None and self.core.status.sample_period_mismatch_s is not None:
            self.get_logger().error(
                f'samples come {self.core.status.sample_period_mismatch_s:g} s apart, but the '
                f'model\'s sample time is {self.core.config.model.sample_time_s:g} s: the I/O '
                f'node samples at another rate than the model was made for')

    def _publish(self, commands) -> None:
        # A new noise estimate goes out before the commands: odometry takes it from the
        # next sample on, which the commands release in lock step.
        if commands and self.core.take_noise_report():
            self._publish_closed_loop(commands[-1].stamp_ns)
        for c in commands:
            self._pub.publish(self._command(c.stamp_ns, c.u))
        if commands and self.core.status.standstill != self._loop_standstill:
            self._publish_closed_loop(commands[-1].stamp_ns)
        # Once a second, and at once on a change of state: entering or leaving standstill
        # (the mission's at-rest rule waits for it), saturation, a stale reference.
        if commands and (self._diag.due() or self._diag.changed(*self._state())):
            self._publish_diagnostics()

    def _diagnostics_without_samples(self) -> None:
        if self._diag.since_ns() >= 1.5 * DIAG_PERIOD_S * 1e9:
            self._publish_diagnostics()

    def _check_stale(self) -> None:
        if self.core.check_stale(self._now_ns()):
            self.get_logger().warn(f'no wheel/{self.core.config.wheel}/speed sample for '
                                   f'{self.core.config.stale_timeout_s:g} s: stopped publishing')
            self._publish_diagnostics()

    def _state(self) -> tuple[int, str]:
        """The level and message of the controller's state (no numbers: those are values)."""
        st = self.core.status
        level, message = ru.OK, 'at standstill' if st.standstill else 'running'
        if st.sample_period_mismatch_s is not None:
            level, message = ru.ERROR, (f'samples {st.sample_period_mismatch_s:g} s apart, model '
                                        f'sample time {self.core.config.model.sample_time_s:g} s')
        elif st.stale:
            level, message = ru.WARN, 'no speed samples (stale input)'
        elif self.core.sources.contested(self._now_ns()):
            level, message = ru.ERROR, (f'two sources send references: '
                                        f'{describe(self.core.sources.holder)} drives, '
                                        'the others are refused')
        elif st.reference_stale:
            level, message = ru.WARN, 'reference timed out: holding 0'
        elif (not st.standstill and st.saturated_samples
              and self.core.law.last_u in (self.core.config.limits.u_min,
                                           self.core.config.limits.u_max)):
            level, message = ru.WARN, 'actuator saturated'
        return level, message

    def _publish_diagnostics(self) -> None:
        st = self.core.status
        values = {'samples': st.samples, 'invalid_samples': st.invalid_samples,
                  'old_samples': st.old_samples, 'standstill': st.standstill,
                  'standstill_events': st.standstill_events, 'stops': st.stops,
                  'sample_period_mismatch_s': st.sample_period_mismatch_s,
                  'rejected_references': st.rejected_references,
                  'own_references': st.own_references,
                  'foreign_references': st.foreign_references,
                  'reference_source': ('none' if self.core.sources.holder is None
                                       else describe(self.core.sources.holder)),
                  'saturated_samples': st.saturated_samples, 'stale_events': st.stale_events,
                  'command': st.last_u, 'gains': list(self.core.design.k.round(6)),
                  'settling_samples': self.core.design.metrics.settling_samples}
        self._diag.publish(self.get_clock().now().to_msg(), *self._state(), values)

    # --- parameters ------------------------------------------------------
    @staticmethod
    def _check(values: dict[str, Any]) -> tuple[ControllerConfig, PIPDesign]:
        """The whole change, designed once (here, off the running state) and checked."""
        return check(values)

    def _apply(self, checked: tuple[ControllerConfig, PIPDesign], params: list[Parameter]) -> None:
        config, design = checked
        old = self.core.design.k
        self.core.reconfigure(config, design)
        if tuple(old) != tuple(self.core.design.k):
            self._publish_gains()
            self.get_logger().info('redesigned: ' + self._describe())
        self._publish_closed_loop(self._now_ns())

    def _publish_gains(self) -> None:
        self._owned.set([Parameter('gains', Parameter.Type.DOUBLE_ARRAY,
                                   list(map(float, self.core.design.k)))])

    def _publish_closed_loop(self, stamp_ns: int) -> None:
        r = self.core.loop_report()
        self._loop_standstill = r.standstill
        self._loop_pub.publish(msgs.closed_loop(
            self.core.config.wheel, r.num, r.den, r.sample_time_s,
            settling_samples=r.settling_samples, gains=r.gains,
            max_speed_rad_s=r.max_speed_rad_s, standstill=r.standstill, stamp_ns=stamp_ns,
            speed_noise_std_rad_s=r.speed_noise_std_rad_s))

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
            self._pub.publish(self._command(stamp, 0.0))


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(PIPControllerNode, args, prog='pip_controller')


if __name__ == '__main__':
    raise SystemExit(main())
