"""The simulated plant as the device of the real-time loop (pure numpy, no rclpy).

In real time rover_sim runs the plant where wheel_io runs the LabJack U12: in the
device process of :mod:`pip_rover_hw.device_proc`, under the same sample clock and
command watchdog, so the simulated rover fails safe exactly as the real one does.
"""

from __future__ import annotations

from .plant import SIDES, RoverPlant, SimConfig

#: What :meth:`SimDevice.read` reports besides the measured speeds, in order.
EXTRA = ('x', 'y', 'yaw', 'true_left_rad_s', 'true_right_rad_s', 'applied_left',
         'applied_right', 'k', 'true_v', 'true_w')


class SimDevice:
    """The simulated rover behind the :class:`~pip_rover_hw.device_proc.Device` interface.

    ``read(periods)`` advances the plant through the periods since the last read
    under the drive last written (none before the first sample), then returns the
    tachometer readings and, as extras (:data:`EXTRA`), the true pose and speeds and
    the drive the motors actually got (after saturation and dead zone).
    """

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        self.plant: RoverPlant | None = None
        self._drive = {s: 0.0 for s in SIDES}
        self._started = False

    def open(self) -> str:
        if self.plant is None:
            self.plant = RoverPlant(self.config)
        return 'simulated rover'

    def read(self, periods: int) -> tuple[tuple[float, float], tuple[float, ...]]:
        plant = self.plant
        assert plant is not None, 'open() first'
        if self._started:
            for _ in range(periods):
                plant.step(self._drive)
        self._started = True
        m, p = plant.measured, plant.pose
        return ((m['left'], m['right']),
                (p.x, p.y, p.yaw, plant.true_speed_rad_s('left'), plant.true_speed_rad_s('right'),
                 plant.applied['left'], plant.applied['right'], float(plant.k), *plant.twist()))

    def write(self, left: float, right: float) -> None:
        self._drive = {'left': left, 'right': right}

    def configure(self, config: SimConfig) -> None:
        assert self.plant is not None
        self.plant.reconfigure(config)
        self.config = config

    def close(self) -> None:
        """Nothing to release."""
