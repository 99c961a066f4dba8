"""``wheel_io``: the real rover's wheels through a LabJack U12 (thin rclpy adapter).

Each sample (20 Hz, absolute deadlines): read both tachometers in one U12
transaction, publish ``wheel/<side>/speed``, wait up to ``command_wait_s`` for
both controllers' commands for this sample, then write both drives in one
transaction.  That is the paper's read-compute-write loop with a constant
delay from sampling to actuation.

The loop, the U12 and the watchdog run in a device process of their own
(:mod:`~pip_rover_hw.device_proc`) that never calls DDS; this node relays.

Safety: commands that stop for ``command_timeout_samples`` drive the motor at
0, even while this process is stalled in the middleware; a device error drives
0 (if the device still answers), is reported on ``diagnostics`` and retried with
exponential backoff; SIGINT/SIGTERM write 0 before the process exits, and if
this process dies the device process writes 0 and exits.  Without
LabJackPython, the Exodriver or the device the node exits with a one-line
message and code 1.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable, Sequence

from pip_rover_common import ros_util as ru

from .device_proc import Sample
from .io_node import SIDES, WheelIONode
from .labjack import Calibration, U12Backend

P = ru.Param
#: wheel_io's own parameters (beyond the loop's): the calibration, changeable while running.
PARAMETERS: list[ru.Param] = [
    P('labjack.left_ai', 0, 'U12 single-ended AI channel of the left tachometer', (0, 7)),
    P('labjack.right_ai', 1, 'U12 single-ended AI channel of the right tachometer', (0, 7)),
    P('labjack.left_ao', 0, 'U12 analog output (0 or 1) driving the left motor', (0, 1)),
    P('labjack.right_ao', 1, 'U12 analog output (0 or 1) driving the right motor', (0, 1)),
    P('tach.left_gain_rad_s_per_v', 1.6, 'left tachometer: rad/s per volt at the U12', (-1e4, 1e4)),
    P('tach.right_gain_rad_s_per_v', 1.6, 'right tachometer: rad/s per volt at the U12', (-1e4, 1e4)),
    P('tach.left_offset_rad_s', 0.0, 'left tachometer offset in rad/s', (-1e4, 1e4)),
    P('tach.right_offset_rad_s', 0.0, 'right tachometer offset in rad/s', (-1e4, 1e4)),
    P('drive.volts_per_percent', 0.05, 'U12 AO volts per percent of drive (0.05: 100 % = 5 V)',
      (1e-6, 0.05)),
]


def calibration_from_parameters(v: dict[str, Any]) -> Calibration:
    return Calibration(left_ai=v['labjack.left_ai'], right_ai=v['labjack.right_ai'],
                       left_ao=v['labjack.left_ao'], right_ao=v['labjack.right_ao'],
                       left_tach_gain_rad_s_per_v=v['tach.left_gain_rad_s_per_v'],
                       right_tach_gain_rad_s_per_v=v['tach.right_gain_rad_s_per_v'],
                       left_tach_offset_rad_s=v['tach.left_offset_rad_s'],
                       right_tach_offset_rad_s=v['tach.right_offset_rad_s'],
                       drive_v_per_percent=v['drive.volts_per_percent'])


class WheelIONodeU12(WheelIONode):
    """The LabJack U12 wheel I/O; ``device_factory`` replaces ``u12.U12`` in tests (it
    is called in the device process, so it must pickle: a class or a partial of one)."""

    def __init__(self, node_name: str = 'wheel_io', *,
                 device_factory: Callable[[], Any] | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, PARAMETERS, **kwargs)
        cal = calibration_from_parameters(self.parameters)
        self._stamp = None
        self._missed_reported = 0
        ru.validated_parameters(self, self.spec, calibration_from_parameters, self._recalibrate)
        info = self.start_device(partial(U12Backend, cal, device_factory), self._on_sample,
                                 self._diagnose)
        self.get_logger().info(f'{info}: {self.sample_rate_hz:g} Hz')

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
        level, message = ru.OK, 'running'
        if not status['device_ok']:
            level, message = ru.ERROR, f'device error: {status["last_error"]}'
        elif missed:
            level, message = ru.WARN, f'loop overran: {missed} sample(s) missed in the last second'
        self.publish_diagnostics(self._stamp or self.get_clock().now().nanoseconds, level, message,
                                 {}, hardware_id='LabJack U12')

    def safe_stop(self) -> None:
        """The device loop writes 0 to both motors, closes the U12 and exits."""
        self.stop_device()


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(WheelIONodeU12, args, prog='wheel_io')


if __name__ == '__main__':
    raise SystemExit(main())
