"""The simulated rover: two wheel motors and the true pose (numpy only, no rclpy).

Each motor is a discrete transfer function in the paper's units (rpm out,
percent of drive voltage in; default: the paper's eq. (14) models), run one
sample at a time.  Around it, what breaks a controller or an odometry in the
field: actuator saturation and a dead zone (static friction: it subtracts),
model mismatch, each wheel's true radius and slip on the ground, and the
tachometer's gain error, bias, noise and quantisation.  The pose follows the
wheels' true ground speeds exactly along arcs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pip_rover_common.params import Param, check, setting, shared
from pip_rover_common.kinematics import NO_HEADING_VARIANCE, DriveGeometry, Pose2D, integrate_pose
from pip_rover_control.tdc import PAPER_MODELS, TransferFunction
from pip_rover_control.tdc.model import Y_UNITS_TO_RAD_S, ModelSimulator

SIDES = ('left', 'right')
#: The drive's saturation and static friction, the same for both motors.
DRIVE_MIN = Param('drive_min', 0.0, 'actuator saturation: lowest drive', (-100.0, 100.0),
                  unit='%')
DRIVE_MAX = Param('drive_max', 100.0, 'actuator saturation: highest drive', (-100.0, 100.0),
                  unit='%')
DEAD_ZONE = Param('dead_zone_percent', 0.0, 'static friction: a motor gets the command less '
                  'this much (toward 0; nothing below it)', (0.0, 100.0), unit='%')

#: Samples whose noise is drawn at once (:class:`SampleNoise`).
NOISE_BLOCK = 256


class SampleNoise:
    """The standard normals of sample ``k`` in one stream of the sim's noise (the
    tachometers', the slip's, the fixes'): ``width`` values, a function of ``(seed,
    stream, k)`` alone, so the same however often, or how late, a sample is read.

    They are drawn a block of :data:`NOISE_BLOCK` samples at a time, from
    ``numpy.random.default_rng((seed, stream, k // NOISE_BLOCK))``, row ``k %
    NOISE_BLOCK``: a Generator costs about 20 us to make, and one a sample was about 13 %
    of a noisy headless mission (``scripts/bench headless --against``).  The last block
    drawn is kept."""

    def __init__(self, stream: int, width: int) -> None:
        self.stream, self.width = int(stream), int(width)
        self._key: tuple[int, int] | None = None
        self._rows: list[list[float]] = []

    def __call__(self, seed: int, k: int) -> list[float]:
        if k < 0:
            raise ValueError(f'a sample index is 0 or more, found {k}')
        block, row = divmod(int(k), NOISE_BLOCK)
        if self._key != (seed, block):
            self._rows = (np.random.default_rng((int(seed), self.stream, block))
                          .standard_normal((NOISE_BLOCK, self.width)).tolist())
            self._key = (seed, block)
        return self._rows[row]


@dataclass(frozen=True)
class MotorConfig:
    """One motor's true model and its departures from it.

    ``gain_mismatch`` scales B (the true gain against the nominal model) and
    ``pole_mismatch`` scales a1..an.  ``dead_zone_percent``: static friction, the
    motor gets ``sign(u) max(|u| - dead_zone, 0)``.  The wheel: ``radius_m`` its
    true radius (None: the geometry's), ``slip`` the fraction of its ground speed
    lost.  Its tachometer reads ``tach_gain * omega + tach_bias_rad_s`` (plus the
    rover's noise and quantisation).
    """

    model: TransferFunction
    gain_mismatch: float = setting(1.0, 'factor on the motor gain (B)', range=(0.01, 100.0))
    pole_mismatch: float = setting(1.0, 'factor on the motor a coefficients', range=(0.0, 10.0))
    dead_zone_percent: float = shared(DEAD_ZONE)
    u_min: float = shared(DRIVE_MIN)
    u_max: float = shared(DRIVE_MAX)
    radius_m: float = setting(0.0, 'true wheel radius (0: wheel_radius_m)', unit='m',
                              range=(0.0, 10.0))
    slip: float = setting(0.0, 'fraction of the wheel\'s ground speed lost', range=(0.0, 0.9))
    tach_gain: float = setting(1.0, 'tachometer gain (reading per true rad/s)',
                               range=(0.01, 100.0))
    tach_bias_rad_s: float = setting(0.0, 'tachometer bias', unit='rad/s',
                                     range=(-100.0, 100.0))
    #: The parameter prefix in messages (``'left'``: ``left.a``); '' for none.
    side: str = ''

    def _name(self, field_name: str) -> str:
        return f'{self.side}.{field_name}' if self.side else field_name

    def __post_init__(self) -> None:
        check(self, f'{self.side}.' if self.side else '')
        self.true_model()                       # the true motor must be stable
        if not self.u_min < self.u_max:
            raise ValueError(f'drive_min must be below drive_max, found {self.u_min} and '
                             f'{self.u_max}')

    def true_model(self) -> TransferFunction:
        m = self.model
        true = TransferFunction(a=m.a * self.pole_mismatch, b=m.b * self.gain_mismatch,
                                delay=m.delay, sample_time_s=m.sample_time_s,
                                y_unit=m.y_unit, u_unit=m.u_unit)
        if not m.is_stable:
            pole = max(m.poles, key=abs)
            raise ValueError(f'{self._name("a")} {m.a.tolist()} has an open-loop pole at '
                             f'{pole.real:.4g} (|z| = {abs(pole):.4g} >= 1): the simulated motors '
                             f'are stable DC motors')
        if not true.is_stable:
            raise ValueError(f'{self._name("pole_mismatch")} {self.pole_mismatch} makes the motor '
                             f'unstable (its true a = {true.a.tolist()})')
        return true


@dataclass(frozen=True)
class SimConfig:
    """The whole simulated rover."""

    left: MotorConfig = field(default_factory=lambda: MotorConfig(PAPER_MODELS['left']))
    right: MotorConfig = field(default_factory=lambda: MotorConfig(PAPER_MODELS['right']))
    geometry: DriveGeometry = field(default_factory=DriveGeometry)
    tach_noise_std_rad_s: float = setting(0.0, 'tachometer noise standard deviation',
                                          unit='rad/s', range=(0.0, 100.0))
    tach_quantum_rad_s: float = setting(0.0, 'tachometer quantisation step (0: none)',
                                        unit='rad/s', range=(0.0, 100.0))
    slip_noise_std: float = setting(0.0, 'standard deviation of each wheel\'s slip from sample '
                                    'to sample', range=(0.0, 0.5))
    initial_pose: Pose2D = field(default_factory=Pose2D)
    seed: int = setting(0, 'random seed of the tachometer noise', range=(0, 2 ** 31 - 1),
                        fixed=True)

    def __post_init__(self) -> None:
        check(self)
        if not math.isclose(self.left.model.sample_time_s, self.right.model.sample_time_s):
            raise ValueError('both motor models must have the same sample_time_s, found '
                             f'{self.left.model.sample_time_s} and {self.right.model.sample_time_s}')

    @property
    def sample_time_s(self) -> float:
        return self.left.model.sample_time_s

    def radius(self, side: str) -> float:
        return getattr(self, side).radius_m or self.geometry.wheel_radius_m


class RoverPlant:
    """Step the rover one sample at a time.

    ``measured`` holds the tachometer readings of the current sample (rad/s,
    with noise and quantisation); :meth:`step` applies the commands of this
    sample and moves on to the next.
    """

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        self._motors = {s: ModelSimulator(getattr(config, s).true_model()) for s in SIDES}
        self._per_side()
        self.pose = config.initial_pose
        self.k = 0
        self.applied = {s: 0.0 for s in SIDES}
        self._slip: tuple | None = None          # (k or None: any, config, slip) last asked
        self._tach_noise, self._slip_noise = SampleNoise(0, 2), SampleNoise(1, 2)
        self.measured = self._measure()

    def reconfigure(self, config: SimConfig) -> None:
        """Change noise, mismatch, limits or geometry in flight; the motor states carry over."""
        for s in SIDES:
            self._motors[s].set_model(getattr(config, s).true_model())
        self.config = config
        self._per_side()

    def _per_side(self) -> None:
        """Each wheel's motor, its reading's rad/s per model unit and its true radius, as
        the configuration has them (asked several times a sample)."""
        self._side = {s: (self._motors[s], Y_UNITS_TO_RAD_S[self._motors[s].model.y_unit],
                          self.config.radius(s)) for s in SIDES}

    def true_speed_rad_s(self, side: str) -> float:
        motor, to_rad_s, _ = self._side[side]
        return motor.y * to_rad_s

    def noise(self, k: int) -> tuple[float, float]:
        """The tachometer noise of sample ``k`` (left, right): ``tach_noise_std_rad_s``
        times stream 0 of :class:`SampleNoise`."""
        std = self.config.tach_noise_std_rad_s
        if std <= 0:
            return (0.0, 0.0)
        left, right = self._tach_noise(self.config.seed, k)
        return (std * left, std * right)

    def slip(self, k: int) -> tuple[float, float]:
        """Each wheel's slip over sample ``k``: its constant part plus ``slip_noise_std``
        times stream 1 of :class:`SampleNoise`, within [0, 0.99] (kept for the sample:
        both the step and the twist ask for it; without noise, for every sample of the
        configuration)."""
        cached = self._slip
        if (cached is not None and cached[1] is self.config
                and (cached[0] == k or cached[0] is None)):
            return cached[2]
        out = [getattr(self.config, s).slip for s in SIDES]
        std = self.config.slip_noise_std
        if std <= 0:
            k = None                            # the same for every sample
        else:
            out = [a + std * b for a, b in zip(out, self._slip_noise(self.config.seed, k),
                                               strict=True)]
        value = tuple(min(max(float(x), 0.0), 0.99) for x in out)
        self._slip = (k, self.config, value)
        return value

    def ground_speed_m_s(self, side: str, slip: float) -> float:
        """The wheel's contact point's speed over the ground: ``r_true omega (1 - slip)``."""
        motor, to_rad_s, radius = self._side[side]
        return radius * (motor.y * to_rad_s) * (1.0 - slip)

    def twist(self) -> tuple[float, float]:
        """The true body twist (V, Omega) now, with this sample's slip."""
        sl, sr = self.slip(self.k)
        vl, vr = self.ground_speed_m_s('left', sl), self.ground_speed_m_s('right', sr)
        return 0.5 * (vl + vr), (vr - vl) / self.config.geometry.track_m

    def _measure(self) -> dict[str, float]:
        out = {}
        for s, n in zip(SIDES, self.noise(self.k), strict=True):
            mc = getattr(self.config, s)
            w = mc.tach_gain * self.true_speed_rad_s(s) + mc.tach_bias_rad_s + n
            q = self.config.tach_quantum_rad_s
            if q > 0:
                w = q * round(w / q)
            out[s] = w
        return out

    def actuate(self, side: str, command_percent: float) -> float:
        """What the motor actually gets for a command: saturation, then the dead zone of
        static friction (it subtracts)."""
        mc = getattr(self.config, side)
        u = min(max(command_percent, mc.u_min), mc.u_max)
        return math.copysign(max(abs(u) - mc.dead_zone_percent, 0.0), u)

    def step(self, commands: dict[str, float]) -> dict[str, float]:
        """Apply this sample's commands (percent), advance one sample, return the new reading.

        The pose moves along the exact arc of the interval's mean ground speeds (the
        trapezoid of the true wheel speeds, each wheel's radius and this sample's slip).
        """
        sl, sr = self.slip(self.k)
        before_l, before_r = self.ground_speed_m_s('left', sl), self.ground_speed_m_s('right', sr)
        for s in SIDES:
            self.applied[s] = self.actuate(s, commands[s])
            self._motors[s].advance(self.applied[s])
        vl = 0.5 * (before_l + self.ground_speed_m_s('left', sl))
        vr = 0.5 * (before_r + self.ground_speed_m_s('right', sr))
        self.pose = integrate_pose(self.pose, 0.5 * (vl + vr),
                                   (vr - vl) / self.config.geometry.track_m,
                                   self.config.sample_time_s)
        self.k += 1
        self.measured = self._measure()
        return self.measured


@dataclass(frozen=True)
class PoseFixConfig:
    """The sim's absolute pose fix, like a GNSS receiver or a motion-capture system: the
    true pose plus noise every ``round(sample rate / rate_hz)`` samples (``rate_hz`` 0:
    none), out ``latency_s`` after the sample it is of.  A negative
    ``heading_noise_std_rad`` means the fix has no heading."""

    rate_hz: float = setting(0.0, 'absolute pose fixes on sim/pose_fix per second (0: none)',
                             unit='Hz', range=(0.0, 1000.0))
    noise_std_m: float = setting(0.05, 'fix position noise standard deviation', unit='m',
                                 range=(1e-6, 100.0))
    heading_noise_std_rad: float = setting(-1.0, 'fix heading noise standard deviation (< 0: '
                                           'the fix has no heading)', unit='rad',
                                           range=(-1.0, 10.0))
    latency_s: float = setting(0.0, 'a fix comes out this long after the sample it is of',
                               unit='s', range=(0.0, 10.0))

    def __post_init__(self) -> None:
        check(self, 'pose_fix.')

    def every(self, sample_time_s: float) -> int:
        """Samples between fixes (0: no fixes)."""
        if self.rate_hz <= 0:
            return 0
        return max(1, int(round(1.0 / (self.rate_hz * sample_time_s))))

    def covariance(self, heading_std: float | None) -> list[float]:
        """The fix's 6x6 pose covariance as its message carries it (row-major): the
        position's variance, 1e-9 on z, roll and pitch (planar), and the heading's
        variance (``NO_HEADING_VARIANCE`` when the fix has no heading)."""
        cov = [0.0] * 36
        cov[0] = cov[7] = self.noise_std_m ** 2
        cov[14] = cov[21] = cov[28] = 1e-9
        cov[35] = NO_HEADING_VARIANCE if heading_std is None else heading_std ** 2
        return cov

    def fix(self, pose: Pose2D, n: Sequence[float]) -> tuple[Pose2D, float | None]:
        """A fix of ``pose``, with ``n`` (three standard normals: x, y and yaw) its noise in
        units of the standard deviations, and the heading's standard deviation (None: no
        heading; the yaw is then the true one, unused)."""
        heading = self.heading_noise_std_rad if self.heading_noise_std_rad >= 0 else None
        yaw = pose.yaw + (n[2] * heading if heading else 0.0)
        return (Pose2D(pose.x + self.noise_std_m * n[0], pose.y + self.noise_std_m * n[1], yaw),
                heading)


class PoseFixSource:
    """The sim's fixes, sample by sample: the fix of sample ``k`` when one is due (every
    :meth:`PoseFixConfig.every` samples), out ``latency_s`` later, counted in samples so
    that a lock-step run is deterministic.  ``config`` may be replaced in flight."""

    def __init__(self, config: PoseFixConfig, sample_time_s: float, seed: int) -> None:
        from collections import deque
        self.config, self.sample_time_s, self.seed = config, sample_time_s, seed
        self._noise = SampleNoise(2, 3)
        self._queue: deque[tuple[int, tuple[int, Pose2D, list[float]]]] = deque()

    def step(self, k: int, truth: Pose2D, stamp_ns: int) -> list[tuple[int, Pose2D, list[float]]]:
        """Sample ``k`` (its true pose and stamp): the fixes out now, each as (the stamp of
        the sample it is of, the noisy pose, its 6x6 covariance as a message carries it)."""
        fc = self.config
        every = fc.every(self.sample_time_s)
        if every and k % every == 0:
            pose, heading_std = fc.fix(truth, self._noise(self.seed, k))   # stream 2
            self._queue.append((k + int(round(fc.latency_s / self.sample_time_s)),
                                (stamp_ns, pose, fc.covariance(heading_std))))
        out = []
        while self._queue and self._queue[0][0] <= k:
            out.append(self._queue.popleft()[1])
        return out
