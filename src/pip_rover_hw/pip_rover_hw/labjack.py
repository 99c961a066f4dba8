"""LabJack U12 backend: tachometer inputs and motor-drive outputs (no rclpy).

Uses LabJackPython's ``u12`` module, which on Linux reaches the U12 through
the Exodriver (liblabjackusb, libusb-1.0).  There only the ``e*`` and
``raw*`` calls work, so the backend uses exactly two per sample:

* ``rawAISample`` reads both tachometers in one USB transaction (it samples
  four single-ended channels at once; ``eAnalogIn`` would take one each);
* ``eAnalogOut`` writes both motor drives (AO0, AO1, 0-5 V) in one transaction.

One U12 command-response takes on the order of 20 ms, so the two calls use
most of the 50 ms period at 20 Hz; the node measures them and reports
overruns.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from typing import Any, Callable

from pip_rover_common.params import check, setting

from .device_proc import DeviceIOError, DeviceUnavailable

#: U12 analog outputs span 0 to 5 V.
AO_MAX_V = 5.0
#: Single-ended AI channels 0-7 are MUX codes 8-15 (U12 User's Guide, section 5.1).
SINGLE_ENDED_MUX_OFFSET = 8
#: The tachometer gain until the rover is calibrated: the drive's top speed (55 rpm,
#: 5.76 rad/s) at the U12's 5 V.
TACH_PLACEHOLDER_GAIN = 1.152


class LabJackUnavailable(DeviceUnavailable):
    """The library, the Exodriver or the device is missing; the message says which."""


class LabJackIOError(DeviceIOError):
    """A read or write failed on an open device."""


@dataclass(frozen=True)
class Calibration:
    """Channel map and scaling of the rover's signal-conditioning boards.

    Tachometer: ``speed_rad_s = tach_gain_rad_s_per_v * volts + tach_offset_rad_s``.
    Drive: ``volts = drive_v_per_percent * percent`` (100 % -> full scale).
    """

    left_ai: int = setting(0, 'U12 single-ended AI channel of the left tachometer',
                           range=(0, 7), name='labjack.left_ai')
    right_ai: int = setting(1, 'U12 single-ended AI channel of the right tachometer',
                            range=(0, 7), name='labjack.right_ai')
    left_ao: int = setting(0, 'U12 analog output (0 or 1) driving the left motor',
                           range=(0, 1), name='labjack.left_ao')
    right_ao: int = setting(1, 'U12 analog output (0 or 1) driving the right motor',
                            range=(0, 1), name='labjack.right_ao')
    left_tach_gain_rad_s_per_v: float = setting(
        TACH_PLACEHOLDER_GAIN, 'left tachometer gain at the U12 (a placeholder, 55 rpm at '
        '5 V: calibrate it, docs/labjack.md)', unit='rad/s/V', range=(-1e4, 1e4),
        name='tach.left_gain_rad_s_per_v')
    right_tach_gain_rad_s_per_v: float = setting(
        TACH_PLACEHOLDER_GAIN, 'right tachometer gain at the U12 (a placeholder, as the '
        'left\'s)', unit='rad/s/V', range=(-1e4, 1e4), name='tach.right_gain_rad_s_per_v')
    left_tach_offset_rad_s: float = setting(0.0, 'left tachometer offset', unit='rad/s',
                                            range=(-1e4, 1e4), name='tach.left_offset_rad_s')
    right_tach_offset_rad_s: float = setting(0.0, 'right tachometer offset', unit='rad/s',
                                             range=(-1e4, 1e4), name='tach.right_offset_rad_s')
    drive_v_per_percent: float = setting(AO_MAX_V / 100.0, 'U12 AO volts per percent of drive '
                                         '(0.05: 100 % = 5 V)', unit='V/%',
                                         range=(1e-6, AO_MAX_V / 100.0),
                                         name='drive.volts_per_percent')

    def __post_init__(self) -> None:
        check(self)
        if self.left_ai == self.right_ai:
            raise ValueError(f'labjack.left_ai and labjack.right_ai must differ, both are '
                             f'{self.left_ai}')
        if {self.left_ao, self.right_ao} != {0, 1}:
            raise ValueError('labjack.left_ao and labjack.right_ao must be 0 and 1 (AO0 and AO1), '
                             'found '
                             f'{self.left_ao} and {self.right_ao}')


def load_u12() -> Any:
    """Import ``u12``; LabJackUnavailable with what to install if that fails."""
    sink = io.StringIO()
    try:
        with contextlib.redirect_stdout(sink):     # u12 prints its driver errors
            import u12  # type: ignore[import-not-found]
    except ImportError as exc:
        raise LabJackUnavailable('LabJackPython is not installed; run: pip install '
                                 'LabJackPython (see docs/labjack.md)') from exc
    if getattr(u12, 'staticLib', None) is None:
        raise LabJackUnavailable('the LabJack Exodriver (liblabjackusb) is not installed; '
                                 'build it from LabJack\'s exodriver with libusb-1.0 and add '
                                 'the udev rule (see docs/labjack.md)')
    return u12


class U12Backend:
    """Both wheels through one U12; the :class:`~pip_rover_hw.device_proc.Device` of wheel_io.

    Parameters
    ----------
    calibration : Calibration
    device_factory : callable, optional
        Returns an object with the ``u12.U12`` API; the default opens the first U12.
    """

    def __init__(self, calibration: Calibration,
                 device_factory: Callable[[], Any] | None = None) -> None:
        self.cal = calibration
        self._factory = device_factory or self._open_first
        self._dev: Any = None

    @staticmethod
    def _open_first() -> Any:
        u12 = load_u12()
        try:
            return u12.U12()
        except Exception as exc:  # noqa: BLE001 - u12 raises bare Exceptions too
            raise LabJackUnavailable(f'no LabJack U12 found on USB ({exc}); check the cable '
                                     'and the udev rule (see docs/labjack.md)') from exc

    @property
    def is_open(self) -> bool:
        return self._dev is not None

    def open(self) -> str:
        if self._dev is None:
            self._dev = self._factory()
        return (f'LabJack U12, tachometers on AI{self.cal.left_ai}/AI{self.cal.right_ai}, '
                f'motors on AO{self.cal.left_ao}/AO{self.cal.right_ao}')

    def configure(self, calibration: Calibration) -> None:
        self.cal = calibration

    def close(self) -> None:
        dev, self._dev = self._dev, None
        if dev is not None:
            with contextlib.suppress(Exception):
                dev.close()

    def read(self, periods: int = 1) -> tuple[tuple[float, float], tuple[float, ...]]:  # noqa: ARG002
        """Both tachometers in rad/s, ((left, right), ()): one ``rawAISample``.

        ``periods`` (the sample periods since the last read) means nothing to a
        real device; the U12 reports no extras.
        """
        self.open()
        try:
            res = self._dev.rawAISample(channel0PGAMUX=self.cal.left_ai + SINGLE_ENDED_MUX_OFFSET,
                                        channel1PGAMUX=self.cal.right_ai + SINGLE_ENDED_MUX_OFFSET)
            v_left, v_right = float(res['Channel0']), float(res['Channel1'])
        except Exception as exc:  # noqa: BLE001 - any device failure is an I/O error here
            self.close()
            raise LabJackIOError(f'tachometer read failed: {exc}') from exc
        return ((self.cal.left_tach_gain_rad_s_per_v * v_left + self.cal.left_tach_offset_rad_s,
                 self.cal.right_tach_gain_rad_s_per_v * v_right + self.cal.right_tach_offset_rad_s),
                ())

    def drive_volts(self, left_percent: float, right_percent: float) -> tuple[float, float]:
        """(AO0, AO1) volts for the two commands, clipped to the U12's 0-5 V."""
        def volts(p: float) -> float:
            return min(max(p * self.cal.drive_v_per_percent, 0.0), AO_MAX_V)
        out = [0.0, 0.0]
        out[self.cal.left_ao] = volts(left_percent)
        out[self.cal.right_ao] = volts(right_percent)
        return out[0], out[1]

    def write(self, left_percent: float, right_percent: float) -> None:
        """Drive both motors (percent of full voltage): one ``eAnalogOut``."""
        self.open()
        ao0, ao1 = self.drive_volts(left_percent, right_percent)
        try:
            self._dev.eAnalogOut(ao0, ao1)
        except Exception as exc:  # noqa: BLE001
            self.close()
            raise LabJackIOError(f'motor write failed: {exc}') from exc
