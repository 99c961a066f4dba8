"""``wheel_io``: the real rover's wheels through a LabJack U12 (thin rclpy adapter).

Each sample (20 Hz, absolute deadlines): read both tachometers in one U12
transaction, publish ``wheel/<side>/speed``, wait up to ``command_wait_s`` for
both controllers' commands for this sample, then write both drives in one
transaction.  That is the paper's read-compute-write loop with a constant
delay from sampling to actuation.

The loop, the U12 and the watchdog run in a device process of their own
(:mod:`~pip_rover_hw.device_proc`) that never calls DDS; this node relays.

A managed (lifecycle) node, as ros2_control's hardware components are:
``configure`` opens the U12 (the device process starts and samples: speeds and joint
states go out, the motors stay at 0), ``activate`` lets the commands through to the
motors, ``deactivate`` drives 0 at once (the loop samples on), ``cleanup`` drives 0,
closes the U12 and ends the device process, ``shutdown`` does the same from any state.
With ``autostart`` (default true) it configures and activates itself, so it still
starts in one command; a U12 that cannot be opened then ends it with one line, code 1.
The transitions are on the standard lifecycle services (``~/change_state``,
``~/get_state``), as ``ros2 lifecycle set /wheel_io activate`` calls them.

Safety: commands that stop for ``command_timeout_samples`` drive the motor at
0, even while this process is stalled in the middleware; a device error drives
0 (if the device still answers), is reported on ``diagnostics`` and retried with
exponential backoff; SIGINT/SIGTERM write 0 before the process exits, and if
this process dies the device process writes 0 and exits.  Without
LabJackPython, the Exodriver or the device the node exits with a one-line
message and code 1.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial
from typing import Any, Callable, Sequence

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from pip_rover_common import ros_util as ru
from pip_rover_common.params import build, rows

from .device_proc import Sample
from .io_node import SIDES, WheelIONode
from .labjack import Calibration, U12Backend

P = ru.Param
#: wheel_io's own parameters (beyond the loop's): the calibration, changeable while running.
PARAMETERS: list[ru.Param] = [
    *rows(Calibration),
    P('autostart', True, 'configure and activate at start (false: wait, unconfigured, for '
      'the lifecycle transitions)', fixed=True),
]


def calibration_from_parameters(v: dict[str, Any]) -> Calibration:
    return build(Calibration, v)


class WheelIONodeU12(WheelIONode, LifecycleNode):
    """The LabJack U12 wheel I/O, a lifecycle node (see the module docstring);
    ``device_factory`` replaces ``u12.U12`` in tests (it is called in the device process,
    so it must pickle: a class or a partial of one)."""

    def __init__(self, node_name: str = 'wheel_io', *,
                 device_factory: Callable[[], Any] | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, PARAMETERS, **kwargs)
        # The motors take commands only while active: the device loop starts held at 0.
        self.loop_config = replace(self.loop_config, start_enabled=False)
        self._device_factory = device_factory
        self._stamp = None
        self._missed_reported = 0
        self.active = False
        self._configure_error = ''
        ru.validated_parameters(self, self.spec, calibration_from_parameters, self._recalibrate)
        self._autostarting = bool(self.parameters['autostart'])
        if self._autostarting:
            self.trigger_configure()
            if self.device is None:
                raise ru.NodeExit(self._configure_error, code=1)
            self.trigger_activate()
            self._autostarting = False

    # --- the lifecycle ------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the U12: the device process starts sampling, the motors held at 0."""
        cal = calibration_from_parameters(ru.parameter_values(self, ru.names(PARAMETERS)))
        self._stopping = False
        self._stamp, self._missed_reported = None, 0       # a new device process counts anew
        try:
            info = self.start_device(partial(U12Backend, cal, self._device_factory),
                                     self._on_sample, self._diagnose)
        except ru.NodeExit as exc:
            self._configure_error = str(exc)
            if not self._autostarting:              # autostart: the one line is the exit's
                self.get_logger().error(f'configure: {exc}')
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(f'{info}: {self.sample_rate_hz:g} Hz, motors held at 0 until '
                               'activated')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Let the commands through to the motors."""
        self.device.send(('enable', True))
        self.active = True
        self.get_logger().info('active: the motors take commands')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drive 0 at once; the loop samples on."""
        self.device.send(('enable', False))
        self.active = False
        self.get_logger().info('inactive: motors at 0')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drive 0, close the U12, end the device process."""
        self._close()
        self.get_logger().info('cleaned up: the U12 is closed')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def _close(self) -> None:
        """Motors to 0 and the device process ended (again: a no-op)."""
        self.active = False
        if self.device is not None and not self._stopping:
            self.stop_device()

    def _recalibrate(self, cal: Calibration, _params) -> None:
        if self.device is not None:
            self.device.send(('config', cal))

    def _on_sample(self, sample: Sample) -> None:
        """Relay thread: publish the sample's speeds, then its joint states."""
        self._stamp = sample.stamp_ns
        self.publish_speeds(sample)
        self.wait_answers(self.command_wait_s)
        self.publish_joint_states(dict(zip(SIDES, sample.speeds, strict=True)), sample.stamp_ns,
                                  dict(zip(SIDES, sample.applied, strict=True)))

    def _diagnose(self, status: dict[str, Any]) -> None:
        """Once a second, when the device loop reports (also while the U12 fails, when
        there is no sample to stamp it with)."""
        missed = int(status['missed_samples']) - self._missed_reported
        self._missed_reported = int(status['missed_samples'])
        level, message = ru.OK, 'running' if self.active else 'inactive: motors held at 0'
        if not status['device_ok']:
            level, message = ru.ERROR, f'device error: {status["last_error"]}'
        elif missed:
            level, message = ru.WARN, f'loop overran: {missed} sample(s) missed in the last second'
        self.publish_diagnostics(self._stamp or self.get_clock().now().nanoseconds, level, message,
                                 {}, hardware_id='LabJack U12')

    def safe_stop(self) -> None:
        """The device loop writes 0 to both motors, closes the U12 and exits."""
        self._close()


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(WheelIONodeU12, args, prog='wheel_io')


if __name__ == '__main__':
    raise SystemExit(main())
