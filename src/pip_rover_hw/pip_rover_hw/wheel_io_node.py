"""``wheel_io``: the real rover's wheels through a LabJack U12 (thin rclpy adapter).

Each sample (20 Hz, absolute deadlines): read both tachometers in one U12
transaction, publish ``wheel/<side>/speed``, wait up to ``command_wait_s`` for
both controllers' commands for this sample, then write both drives in one
transaction.  That is the paper's read-compute-write loop with a constant
delay from sampling to actuation.

Safety: commands that stop for ``command_timeout_samples`` drive the motor at
0; a device error drives 0 (if the device still answers), is reported on
``diagnostics`` and retried with exponential backoff; SIGINT/SIGTERM write 0
before the process exits.  Without LabJackPython, the Exodriver or the device
the node exits with a one-line message and code 1.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Sequence

from pip_rover_control import ros_util as ru

from .io_core import Backoff, Tick
from .io_node import SIDES, WheelIONode
from .labjack import Calibration, LabJackIOError, LabJackUnavailable, U12Backend

CALIBRATION: list[tuple[str, Any, str, tuple | None]] = [
    ('labjack.left_ai', 0, 'U12 single-ended AI channel of the left tachometer', (0, 7)),
    ('labjack.right_ai', 1, 'U12 single-ended AI channel of the right tachometer', (0, 7)),
    ('labjack.left_ao', 0, 'U12 analog output (0 or 1) driving the left motor', (0, 1)),
    ('labjack.right_ao', 1, 'U12 analog output (0 or 1) driving the right motor', (0, 1)),
    ('tach.left_gain_rad_s_per_v', 1.6, 'left tachometer: rad/s per volt at the U12', (-1e4, 1e4)),
    ('tach.right_gain_rad_s_per_v', 1.6, 'right tachometer: rad/s per volt at the U12', (-1e4, 1e4)),
    ('tach.left_offset_rad_s', 0.0, 'left tachometer offset in rad/s', (-1e4, 1e4)),
    ('tach.right_offset_rad_s', 0.0, 'right tachometer offset in rad/s', (-1e4, 1e4)),
    ('drive.volts_per_percent', 0.05, 'U12 AO volts per percent of drive (0.05: 100 % = 5 V)',
     (1e-6, 0.05)),
]
OTHER: list[tuple[str, Any, str, tuple | None]] = [
    ('retry_initial_s', 0.1, 'first retry delay after a device error', (0.001, 60.0)),
    ('retry_max_s', 2.0, 'longest retry delay after device errors', (0.001, 600.0)),
]
CAL_NAMES = [p[0] for p in CALIBRATION]


def calibration_from_parameters(v: dict[str, Any]) -> Calibration:
    return Calibration(left_ai=v['labjack.left_ai'], right_ai=v['labjack.right_ai'],
                       left_ao=v['labjack.left_ao'], right_ao=v['labjack.right_ao'],
                       left_tach_gain_rad_s_per_v=v['tach.left_gain_rad_s_per_v'],
                       right_tach_gain_rad_s_per_v=v['tach.right_gain_rad_s_per_v'],
                       left_tach_offset_rad_s=v['tach.left_offset_rad_s'],
                       right_tach_offset_rad_s=v['tach.right_offset_rad_s'],
                       drive_v_per_percent=v['drive.volts_per_percent'])


class WheelIONodeU12(WheelIONode):
    """The LabJack U12 wheel I/O; ``device_factory`` replaces ``u12.U12`` in tests."""

    def __init__(self, node_name: str = 'wheel_io', *,
                 device_factory: Callable[[], Any] | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        values = ru.declare_all(self, CALIBRATION + OTHER)
        self.backend = U12Backend(calibration_from_parameters(values), device_factory)
        self.backoff = Backoff(initial_s=values['retry_initial_s'], max_s=values['retry_max_s'])
        self.io_errors = 0
        self.last_error = ''
        self.io_ms = {'read': 0.0, 'write': 0.0}
        self._applied = {s: 0.0 for s in SIDES}
        self._stamp = None
        try:
            self.backend.open()
            self.backend.write_commands(0.0, 0.0)
        except LabJackUnavailable as exc:
            raise ru.NodeExit(str(exc), code=1) from exc
        except LabJackIOError as exc:
            raise ru.NodeExit(f'LabJack U12 does not answer: {exc}', code=1) from exc
        ru.validated_parameters(
            self, CAL_NAMES, calibration_from_parameters,
            lambda cal, _params: setattr(self.backend, 'cal', cal),
            fixed=[p[0] for p in OTHER] + ['sample_rate_hz', 'command_timeout_samples',
                                           'command_min', 'command_max', 'joint_names', 'spin_s',
                                           'command_wait_s'])
        self._diag_every = max(1, int(round(self.sample_rate_hz)))
        self.start_loop(self._tick, self._diagnose)
        self.get_logger().info(f'LabJack U12 open: {self.sample_rate_hz:g} Hz, '
                               f'tachometers on AI{self.backend.cal.left_ai}/AI{self.backend.cal.right_ai}')

    def _tick(self, tick: Tick) -> None:
        now = time.monotonic()
        stamp = self.get_clock().now().to_msg()
        self._stamp = stamp
        if not self.backend.is_open and not self.backoff.ready(now):
            self.zero_commands()
            return
        try:
            t0 = time.perf_counter()
            speeds = self.backend.read_speeds()
            t1 = time.perf_counter()
            measured = dict(zip(SIDES, speeds, strict=False))
            self.publish_speeds(measured)
            self.wait_fresh_commands(self.command_wait_s)
            u = self.take_commands(1 + tick.missed)
            t2 = time.perf_counter()
            self.backend.write_commands(u['left'], u['right'])
            t3 = time.perf_counter()
            self.publish_joint_states(measured, stamp, self._applied)
            self._applied = u
            self.io_ms = {'read': 1e3 * (t1 - t0), 'write': 1e3 * (t3 - t2)}
            self.backoff.succeeded()
        except (LabJackIOError, LabJackUnavailable) as exc:
            self.io_errors += 1
            self.last_error = str(exc)
            self.zero_commands()
            self._applied = {s: 0.0 for s in SIDES}
            try:                                     # drive 0 if the device still answers
                self.backend.write_commands(0.0, 0.0)
            except (LabJackIOError, LabJackUnavailable):
                self.backend.close()
            delay = self.backoff.failed(now)
            self.get_logger().error(f'{exc}; motors at 0, retrying in {delay:.2f} s')

    def _diagnose(self, tick: Tick) -> None:
        """Once a second, from the loop's idle half period."""
        if tick.k % self._diag_every:
            return
        stamp = self._stamp
        level, message = ru.OK, 'running'
        if not self.backend.is_open or self.backoff.failures and not self.backoff.ready(time.monotonic()):
            level, message = ru.ERROR, f'device error: {self.last_error}'
        elif tick.missed:
            level, message = ru.WARN, f'loop overrun: {tick.missed} sample(s) missed'
        self.publish_diagnostics(stamp, level, message,
                                 {'io_errors': self.io_errors, 'read_ms': self.io_ms['read'],
                                  'write_ms': self.io_ms['write']}, hardware_id='LabJack U12')

    def safe_stop(self) -> None:
        """Stop the loop, then write 0 to both motors and close the device."""
        self.stop_loop()
        self.zero_commands()
        try:
            self.backend.write_commands(0.0, 0.0)
        except (LabJackIOError, LabJackUnavailable) as exc:
            self.get_logger().error(f'could not write 0 at shutdown: {exc}')
        self.backend.close()


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(WheelIONodeU12, args, prog='wheel_io')


if __name__ == '__main__':
    raise SystemExit(main())
