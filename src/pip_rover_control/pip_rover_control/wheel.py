"""One wheel's speed controller: configuration, design and the sample-by-sample logic.

Pure numpy core (no rclpy).  The ``pip_controller`` node is a thin adapter:
it builds a :class:`ControllerConfig` from its parameters, feeds
:meth:`WheelController.on_sample` and :meth:`WheelController.on_reference` with
the stamped ``wheel/<side>/speed`` and ``wheel/<side>/reference`` messages and
publishes the commands they return, each stamped with the sample it answers.

Pairing is by stamp (:class:`ReferenceBook`): a sample is answered with the newest
reference whose stamp is not in its future; a reference stamped 0 (typed by hand)
stands from the next sample on.  In lock step a sample also waits for the
reference of its own tick, until a reference at or after its stamp or a later
sample arrives.  References for sample k+1 are made from sample k, so sample 0 (for
which none is made) is answered at rest when the references of sample 1 come.

Units: topics carry rad/s; the model may be in rpm (the paper's) or rad/s and
its input is percent of the drive voltage.  Conversion happens here, once.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from pip_rover_common import validate as v
from pip_rover_common.params import check, setting
from pip_rover_common.sources import ReferenceSources

from .tdc import (
    PAPER_MODELS,
    ActuatorLimits,
    PIPDesign,
    PIPLaw,
    TransferFunction,
    closed_loop_tf,
    gains_design,
    lq_design,
    matched_design,
    pole_design,
)
from .tdc.model import Y_UNITS_TO_RAD_S, ModelSimulator, dot

METHODS = ('lq', 'poles', 'gains', 'matched')
WHEELS = ('left', 'right')


@dataclass(frozen=True)
class DesignSpec:
    """How the gains are made.

    ``lq``: ``q`` (the diagonal of Q) and ``r``.  ``poles``: ``poles``.
    ``gains``: explicit ``gains``.  ``matched``: the closed-loop poles of an LQ
    design (``q``, ``r``) of ``match_model`` (the other wheel), placed on this
    wheel's model.
    """

    method: str = 'lq'
    q: tuple[float, ...] = ()
    r: float = 1.0
    poles: tuple[complex, ...] = ()
    gains: tuple[float, ...] = ()
    match_model: TransferFunction | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f'design.method must be one of {list(METHODS)}, found {self.method!r}')
        # Every field is checked, used by the method or not (a held parameter is always
        # valid); lengths depend on the model and are the design's to check.
        v.real_scalar('design.r', self.r, positive=True)
        if self.q:
            v.real_vector('design.q', self.q)
            if any(x < 0 for x in self.q):
                raise ValueError(f'design.q must be >= 0, found {list(self.q)}')
        if self.gains:
            v.real_vector('design.gains', self.gains)
        for p in self.poles:
            if not (math.isfinite(p.real) and math.isfinite(p.imag)):
                raise ValueError(f'design.poles must be finite, found {list(self.poles)}')
        if self.method == 'matched' and self.match_model is None:
            raise ValueError('design.method matched needs the other wheel\'s model (match.a, match.b)')


@dataclass(frozen=True)
class ControllerConfig:
    """Validated configuration of one wheel's controller."""

    wheel: str = setting('left', 'which wheel', choices=WHEELS, fixed=True)
    model: TransferFunction = PAPER_MODELS['left']
    design: DesignSpec = field(default_factory=DesignSpec)
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)
    stale_timeout_s: float = setting(0.15, 'no speed sample for this long: stop and report',
                                     unit='s', range=(0.001, 60.0))
    reference_timeout_s: float = setting(2.0, 'a reference older than this decays to 0 (0: '
                                         'never)', unit='s', range=(0.0, 3600.0))
    max_reference_rad_s: float = setting(50.0, 'references beyond +-this are rejected',
                                         unit='rad/s', range=(0.0, 1e6))
    standstill_after_s: float = setting(
        0.0, 'a reference of exactly 0 held this long puts the wheel in standstill: command '
        '0, nothing integrates, until the reference leaves 0 (0: the design\'s 2 % settling '
        'time; < 0: never); with u_min 0, at once where the law clips at 0',
        unit='s', range=(-1.0, 3600.0))
    #: These motors are open-loop stable: an unstable model is taken as a mistake
    #: unless this says it is meant.
    allow_unstable_model: bool = setting(False, 'accept an open-loop unstable model (these '
                                         'motors are stable, so one is refused as a mistake '
                                         'unless this is true)', name='model.allow_unstable')

    def __post_init__(self) -> None:
        check(self)
        if not self.allow_unstable_model:
            for name, model in (('model', self.model), ('match', self.design.match_model)):
                if model is not None and not model.is_stable:
                    pole = max(model.poles, key=abs)
                    raise ValueError(
                        f'{name}.a {model.a.tolist()} has an open-loop pole at {_z(pole)} '
                        f'(|z| = {abs(pole):.4g} >= 1): a DC motor is open-loop stable, so this is '
                        f'taken as a mistake; set model.allow_unstable true if it is meant')
        if not self.limits.u_min <= 0.0 <= self.limits.u_max:
            # No override: every stop (fault, stale input, shutdown, standstill) commands 0
            # whatever the limits say, so limits without 0 would not be the limits in force.
            raise ValueError(f'limits [{self.limits.u_min:g}, {self.limits.u_max:g}] % exclude 0, '
                             f'the command every stop sends: keep u_min <= 0 <= u_max')
        size = self.model.n + self.model.m
        for name, values in (('design.q', self.design.q), ('design.poles', self.design.poles),
                             ('design.gains', self.design.gains)):
            if values and len(values) != size:
                raise ValueError(
                    f'{name} has {len(values)} entries; the model (n = {self.model.n}, '
                    f'm = {self.model.m}) needs n + m = {size} (every design parameter is '
                    f'checked, used or not: change the model and them in one atomic set)')

    @property
    def rad_s_per_y(self) -> float:
        return Y_UNITS_TO_RAD_S[self.model.y_unit]


#: The designs made so far, by model and spec (:func:`build_design`), at most
#: :data:`DESIGNS_KEPT`: a design is a pure function of the two, and a robustness study
#: builds the same two controllers for each of its hundreds of missions (the Riccati
#: recursion and the step response took a tenth of a headless mission).
_DESIGNS: dict[tuple, PIPDesign] = {}
DESIGNS_KEPT = 32


def _model_key(model: TransferFunction | None) -> tuple | None:
    return None if model is None else (model.a.tobytes(), model.b.tobytes(), model.delay,
                                       model.sample_time_s, model.y_unit, model.u_unit)


def build_design(model: TransferFunction, spec: DesignSpec) -> PIPDesign:
    """Make the gains ``spec`` asks for on ``model``; ValueError says why it cannot.

    A design asked for again is the one made before (its arrays are read-only, as it is
    shared)."""
    key = (_model_key(model), spec.method, spec.q, spec.r, spec.poles, spec.gains,
           _model_key(spec.match_model))
    design = _DESIGNS.get(key)
    if design is None:
        design = _make_design(model, spec)
        for a in (design.k, design.closed_loop_poles, design.P, design.metrics.y,
                  design.metrics.u):
            if a is not None:
                a.setflags(write=False)
        if len(_DESIGNS) >= DESIGNS_KEPT:
            _DESIGNS.clear()
        _DESIGNS[key] = design
    return design


def _make_design(model: TransferFunction, spec: DesignSpec) -> PIPDesign:
    if spec.method == 'lq':
        return lq_design(model, list(spec.q), spec.r)
    if spec.method == 'poles':
        return pole_design(model, list(spec.poles))
    if spec.method == 'gains':
        return gains_design(model, list(spec.gains))
    assert spec.match_model is not None
    reference = lq_design(spec.match_model, list(spec.q), spec.r)
    return matched_design(reference, model)


def check_design(config: ControllerConfig) -> PIPDesign:
    """Design ``config``'s gains and check that the law takes them and that the loop, with
    its drive limits, settles; ValueError says why not.

    The one design of a change: :meth:`WheelController.reconfigure` applies it as is.
    """
    design = build_design(config.model, config.design)
    PIPLaw(design.k, config.model.n, limits=config.limits)      # the law's own checks
    saturated_loop_check(design, config.limits)
    return design


def _z(p: complex) -> str:
    return f'{p.real:.4g}' if abs(p.imag) < 1e-12 else f'{p.real:.4g}{p.imag:+.4g}j'


def saturated_loop_check(design: PIPDesign, limits: ActuatorLimits, *, band: float = 0.02) -> None:
    """Run the law, clipped to ``limits``, on the design's own model: a step to half the
    steady speed the limits reach, then back to 0. ValueError if either does not settle.

    The linear design's poles say nothing once the drive saturates: an unstable model, or
    limits that cannot push both ways, can make the clipped loop swing for ever at a
    reference of 0 (the 0/100/0/100 % seen with model.a [-2.0]). Simulated with the law
    itself (:class:`PIPLaw`, anti-windup included) and the model as a plant.
    """
    model = design.model
    # Long enough for the linear loop to settle, and for the clipped loop to coast at the
    # open-loop rate where the drive cannot brake (|p|^k to 2 % for the slowest pole p).
    slowest = float(np.max(np.abs(model.poles))) if model.n else 0.0
    coast = math.log(band) / math.log(slowest) if 0.0 < slowest < 1.0 else 0.0
    n_phase = int(min(max(200, 4 * design.metrics.settling_samples, 2 * coast), 8000))
    window = max(20, n_phase // 8)
    reach = model.dc_gain * limits.u_max if math.isfinite(model.dc_gain) else 0.0
    r_high = 0.5 * reach if reach > 0 else 1.0
    law = PIPLaw(design.k, model.n, limits=limits)
    plant = ModelSimulator(model)
    y_log, u_log = [], []
    for r in (r_high, 0.0):             # plain floats: a divergence runs to inf, never raises
        for _ in range(n_phase):
            y = plant.y
            u = law.step(y, r).u
            plant.advance(u)
            y_log.append(y)
            u_log.append(u)
    y_arr, u_arr = np.asarray(y_log), np.asarray(u_log)
    limits_text = f'with the drive limits [{limits.u_min:g}, {limits.u_max:g}] %'
    for phase, r in ((0, r_high), (1, 0.0)):
        tail = y_arr[(phase + 1) * n_phase - window:(phase + 1) * n_phase]
        u_tail = u_arr[(phase + 1) * n_phase - window:(phase + 1) * n_phase]
        error = np.abs(tail - r)
        settled = bool(np.all(np.isfinite(tail)) and np.max(error) <= band * r_high)
        # A drive held at a limit while the error shrinks every sample is a slow plant
        # coasting to the reference (the open loop's own decay), not a swing: it settles.
        coasting = bool(np.all(np.isfinite(tail)) and np.ptp(u_tail) == 0.0
                        and np.all(np.diff(error) < 0.0))
        if not (settled or coasting):
            what = (f'at a reference of {r:.4g} {model.y_unit}' if r
                    else 'at rest (a reference of 0)')
            if np.all(np.isfinite(tail)) and np.max(np.abs(tail)) <= 1e3 * max(r_high, 1.0):
                swing = (f'the speed swings between {np.min(tail):.4g} and {np.max(tail):.4g} '
                         f'{model.y_unit} and the command between {np.min(u_tail):.4g} and '
                         f'{np.max(u_tail):.4g} %')
            else:
                swing = 'the speed diverges'
            raise ValueError(f'{limits_text} this loop does not settle {what}: after '
                             f'{n_phase} samples {swing} (refused: the clipped loop is not '
                             f'stable, whatever its linear poles say)')


@dataclass
class WheelStatus:
    """Counters and flags for diagnostics."""

    samples: int = 0
    invalid_samples: int = 0
    old_samples: int = 0
    references: int = 0
    rejected_references: int = 0
    saturated_samples: int = 0
    stale_events: int = 0
    stale: bool = True
    reference_stale: bool = False
    last_u: float = 0.0
    #: Set (to the smallest spacing seen) when, over a window of samples, no two came
    #: the model's sample time apart: the I/O node samples at another rate.
    sample_period_mismatch_s: float | None = None
    #: Held at rest: the reference has been 0 for ``standstill_after_s``, the command
    #: is 0 and nothing integrates (see :class:`WheelController`).
    standstill: bool = False
    standstill_events: int = 0
    #: Standstills entered at once, on a stop (a reference of 0 that says so).
    stops: int = 0
    #: Samples answered with the reference stamped for that very sample (the others had
    #: an older one, one typed by hand, or none): how often the graph's one clock held.
    own_references: int = 0
    #: References refused because another source holds the wheel.
    foreign_references: int = 0


class SpeedNoiseEstimator:
    """The tachometer's noise, measured from the wheel's own model and commands.

    With the model ``A(z^-1) y = B(z^-1) u`` and the reading ``y = x + n`` of a true speed
    ``x`` that follows it, the one-step residual ``e_k = A(z^-1) y_k - B(z^-1) u_k`` is
    ``A(z^-1) n_k``: for white noise of standard deviation ``sigma`` its spread is
    ``sigma * sqrt(sum a_i^2)`` (``a_0 = 1``), whatever the loop does with the noise (the
    commands it makes from the noise are in ``u``).  The difference of consecutive
    readings would count the wheel's own answer to the noise, too (17 to 22 % more with the
    paper's gains at 0.2 rad/s).  The spread is taken of the residual's own differences,
    ``(1 - z^-1) A(z^-1) n_k``, whose spread is ``sigma`` times the norm of those
    coefficients: a model error leaves a residual that follows the command, a bias at a
    steady speed and a slope on a ramp, which the difference takes out (the plain residual
    counted a start ramp on a motor 5 % off its model as 0.15 rad/s of noise); and a
    robust spread (1.4826 times the median absolute deviation, over the last
    :data:`WINDOW` residuals) leaves out the few samples a step shows.  Written here because no library estimates a sensor's noise from an
    identified model's residual one sample at a time.
    """

    #: Residuals kept, the fewest an estimate is made from, and how often it is made.
    WINDOW, MIN_SAMPLES, EVERY = 400, 40, 20

    def __init__(self, model: TransferFunction, rad_s_per_y: float, sample_time_ns: int) -> None:
        self.num = [float(x) for x in model.numerator]
        self.den = [float(x) for x in model.denominator]
        self._num_tail = self.num[1:]
        # The residual's difference e_k - e_(k-1) is (1 - z^-1) A(z^-1) n_k.
        diff = np.convolve([1.0, -1.0], self.den)
        self.scale = rad_s_per_y / math.sqrt(float(diff @ diff))
        self.period_ns = sample_time_ns
        self._y: list[float] = []            # y_k, y_(k-1), ... (model units)
        self._u: list[float] = []            # u_(k-1), u_(k-2), ...
        self._last_ns: int | None = None
        self._e: deque[float] = deque(maxlen=self.WINDOW)     # the last WINDOW residuals
        self._n = 0
        #: The newest estimate (rad/s; None until MIN_SAMPLES residuals are in).
        self.std_rad_s: float | None = None

    def sample(self, y: float, stamp_ns: int) -> bool:
        """Reading ``y`` (model units) of sample ``stamp_ns``; True when a new estimate
        is made.  A gap (not one sample time after the last) starts the history afresh."""
        if self._last_ns is None or abs(stamp_ns - self._last_ns - self.period_ns) * 10 > self.period_ns:
            self._y, self._u = [], []
        self._last_ns = stamp_ns
        self._y.insert(0, y)
        del self._y[len(self.den):]
        if len(self._y) < len(self.den) or len(self._u) < len(self.num) - 1:
            return False
        e = dot(self.den, self._y) - dot(self._num_tail, self._u)
        self._e.append(e)
        self._n += 1
        if len(self._e) < self.MIN_SAMPLES or self._n % self.EVERY:
            return False
        d = np.diff(np.fromiter(self._e, float, len(self._e)))    # a deque, read at C speed
        self.std_rad_s = float(1.4826 * _median(np.abs(d - _median(d))) * self.scale)
        return True

    def command(self, u: float) -> None:
        """The command that answers the sample just taken (as the drive applies it)."""
        self._u.insert(0, u)
        del self._u[max(len(self.num) - 1, 0):]

    def reset(self) -> None:
        self._y, self._u, self._last_ns = [], [], None


def _median(a: np.ndarray) -> float:
    """``np.median`` of a finite 1-D array, the same value (its middle element, or the
    mean of its two middle ones), from one partition: np.median's own checks and
    dispatch cost twice the partition, and it runs every :data:`EVERY` samples of each
    wheel (a test checks the two agree)."""
    h = a.size // 2
    if a.size % 2:
        return np.partition(a, h)[h]
    part = np.partition(a, (h - 1, h))
    return (part[h - 1] + part[h]) / 2.0


class LoopReport(NamedTuple):
    """A wheel's closed loop as the controller reports it (its ``ClosedLoop`` message):
    reference to speed in powers of z^-1, and what the outer loop needs of it."""

    num: tuple[float, ...]
    den: tuple[float, ...]
    sample_time_s: float
    settling_samples: int
    gains: tuple[float, ...]
    max_speed_rad_s: float            # inf: no finite limit
    standstill: bool
    #: The tachometer's noise as reported last (:meth:`WheelController.take_noise_report`;
    #: NaN: not measured yet).
    speed_noise_std_rad_s: float


class Command(NamedTuple):
    """A command and the stamp of the sample it answers."""

    stamp_ns: int
    u: float


class ReferenceBook:
    """The references a controller holds, by the stamp of the tick each is for.

    A reference stamped 0 ("from now on", what a hand-typed ``ros2 topic pub``
    sends) is filed just after the newest sample answered, so it stands from the
    next sample on.  Each reference also keeps the time it stands from (its
    stamp, or for one typed by hand its arrival) for the reference timeout.
    """

    def __init__(self) -> None:
        self._stamps: list[int] = []
        self._values: list[tuple[float, int, bool]] = []   # (value, since_ns, stop)
        self.by_hand = False                          # the newest to arrive was stamped 0

    def add(self, value: float, stamp_ns: int, now_ns: int, answered_ns: int,
            stop: bool = False) -> int:
        """File a reference (``stop``: a stop, value 0); returns the stamp it is filed
        under."""
        self.by_hand = stamp_ns == 0
        key, since = (answered_ns + 1, now_ns) if self.by_hand else (stamp_ns, stamp_ns)
        i = bisect.bisect_left(self._stamps, key)
        if i < len(self._stamps) and self._stamps[i] == key:
            self._values[i] = (value, since, stop)        # a duplicate: the newer wins
        else:
            self._stamps.insert(i, key)
            self._values.insert(i, (value, since, stop))
        return key

    def covers(self, stamp_ns: int) -> bool:
        """A reference for this tick or a later one is in (so none is still to come)."""
        return bool(self._stamps) and self._stamps[-1] >= stamp_ns

    def at(self, stamp_ns: int) -> tuple[float, int, bool] | None:
        """``(value, since_ns, stop)`` of the newest reference not in the future of
        ``stamp_ns``; older ones are forgotten."""
        i = bisect.bisect_right(self._stamps, stamp_ns) - 1
        if i < 0:
            return None
        del self._stamps[:i], self._values[:i]
        return self._values[0]


class WheelController:
    """The per-wheel PIP loop: stamped samples and references in, stamped commands out.

    * Each sample is answered once, with the reference paired to it by stamp
      (:class:`ReferenceBook`); a sample not newer than the last one answered is
      counted in ``old_samples`` and ignored.
    * ``lock_step``: a sample waits for the reference of its own tick, until a
      reference stamped at or after it, one typed by hand, or a later sample comes.
    * A NaN/Inf measurement is counted and produces no command (the I/O
      watchdog then stops the motor if it persists); the law's state is untouched.
    * A NaN/Inf or out-of-range reference is counted and ignored.
    * A reference older than ``reference_timeout_s`` (if > 0) at the sample's stamp
      counts as 0.
    * No measurement for ``stale_timeout_s``: :meth:`check_stale` flags it;
      the next sample restarts the law from rest with u = 0, which is where
      the I/O watchdog has put the motor.
    * Standstill: once the reference has been exactly 0 for ``standstill_after_s``
      (by default the design's 2 % settling time, so the wheel has come to rest),
      the command is 0 and the law's history is dropped.  Otherwise the integral
      action works on tachometer noise, and with the command clipped at
      ``u_min = 0`` the noise is rectified into forward drive: the rover creeps.
      When the reference leaves 0 the law starts from rest at its own y, from the
      0 the motor has, so the change is bumpless.  A drive that cannot reverse
      (``u_min = 0``) enters standstill sooner, at the first sample of a zero
      reference on which the law asks for less than 0: from there the wheel can only
      coast, and what the law would add later is that rectified noise.
    * A stop (a reference of 0 filed with ``stop``, what a source sends when its
      command has timed out or it is disabled while driving) puts the wheel in
      standstill at its sample, without waiting: the command is 0 at once, as the I/O
      watchdog's would be, and the motor coasts to rest on its own (the paper's
      motors in a few samples) instead of tracking 0 down through the closed loop.

    Times are integer nanoseconds: stamps on the sampling clock, ``now_ns`` on the
    node's clock (the same clock: wall time, or sim time in lock step).
    """

    def __init__(self, config: ControllerConfig, *, lock_step: bool = False) -> None:
        self.design = build_design(config.model, config.design)
        self.config = config
        self.lock_step = lock_step
        self.law = PIPLaw(self.design.k, config.model.n, limits=config.limits)
        self.status = WheelStatus()
        self.references = ReferenceBook()
        #: Who sends the references: one source at a time (:mod:`pip_rover_common.sources`).
        self.sources = ReferenceSources()
        self._answered_ns = -1                   # stamp of the newest sample answered
        self._held: tuple[int, float, int] | None = None     # (stamp, y, now) waiting
        self._last_sample_ns: int | None = None
        self._zero_since_ns: int | None = None          # the reference is 0 since
        self._spacing_min_ns, self._spacings = 2 ** 63, 0  # the sample-period check
        self.noise = self._noise_estimator(config)
        self.noise_news = False                 # a new estimate since take_noise_report
        self._noise_reported: float | None = None

    @staticmethod
    def _noise_estimator(config: ControllerConfig) -> SpeedNoiseEstimator:
        return SpeedNoiseEstimator(config.model, config.rad_s_per_y,
                                   int(round(config.model.sample_time_s * 1e9)))

    #: A noise estimate is reported again once it moves by more than this fraction of the
    #: one reported, and by more than this much (rad/s: a tachometer's noise at rest).
    NOISE_REPORT_CHANGE, NOISE_REPORT_FLOOR_RAD_S = 0.1, 1e-3

    def take_noise_report(self) -> bool:
        """Whether the loop is to be reported for a new noise estimate: the first, or one
        that moved by more than :data:`NOISE_REPORT_CHANGE` from the one reported last
        (which it then is)."""
        if not self.noise_news:
            return False
        self.noise_news = False
        new, old = self.noise.std_rad_s, self._noise_reported
        if old is not None and abs(new - old) <= max(self.NOISE_REPORT_CHANGE * old,
                                                     self.NOISE_REPORT_FLOOR_RAD_S):
            return False
        self._noise_reported = new
        return True

    def reachable_speed_rad_s(self) -> float:
        """The highest steady wheel speed the drive limits allow: the model's DC gain times
        ``u_max`` (rad/s; inf for a model with a pole at 1)."""
        return float(self.config.model.dc_gain * self.config.limits.u_max * self.config.rad_s_per_y)

    def loop_report(self) -> LoopReport:
        """The loop in force now, as its ``ClosedLoop`` message says it."""
        d = self.design
        num, den = closed_loop_tf(d)
        return LoopReport(tuple(float(x) for x in num), tuple(float(x) for x in den),
                          float(d.model.sample_time_s), int(d.metrics.settling_samples),
                          tuple(float(x) for x in d.k), self.reachable_speed_rad_s(),
                          bool(self.status.standstill),
                          math.nan if self._noise_reported is None else self._noise_reported)

    @property
    def waiting(self) -> bool:
        """Lock step: a sample is held for the reference of its tick."""
        return self._held is not None

    @property
    def answered_ns(self) -> int:
        """The stamp of the newest sample answered (-1 before the first)."""
        return self._answered_ns

    # --- configuration -------------------------------------------------
    def reconfigure(self, config: ControllerConfig, design: PIPDesign | None = None) -> PIPDesign:
        """Apply a new configuration bumplessly; raises (changing nothing) if it is invalid.

        ``design``: the gains :func:`check_design` already made for ``config``, so that a
        change is designed once.
        """
        design = check_design(config) if design is None else design
        self.law.set_gains(design.k, config.model.n)
        self.law.set_limits(config.limits)
        if config.model != self.config.model:
            self.noise = self._noise_estimator(config)      # the residuals are the model's
        self.config, self.design = config, design
        return design

    # --- inputs ----------------------------------------------------------
    def on_reference(self, r_rad_s: float, stamp_ns: int, now_ns: int,
                     source: str = '', stop: bool = False) -> list[Command]:
        """File a reference (rad/s) from ``source`` (``stop``: a stop, whose value must be
        0); returns the commands of a sample it releases.  A reference from a source other
        than the one that holds the wheel is refused and counted
        (:class:`~pip_rover_common.sources.ReferenceSources`)."""
        if (not math.isfinite(r_rad_s) or abs(r_rad_s) > self.config.max_reference_rad_s
                or (stop and r_rad_s != 0.0)):
            self.status.rejected_references += 1
            return []
        if not self.sources.accept(source, int(now_ns)):
            self.status.foreign_references += 1
            return []
        self.references.add(float(r_rad_s), int(stamp_ns), int(now_ns), self._answered_ns,
                            bool(stop))
        self.status.references += 1
        held = self._held
        if held is not None and (self.references.by_hand or self.references.covers(held[0])):
            self._held = None
            return self._answer(*held)
        return []

    def on_sample(self, y_rad_s: float, stamp_ns: int, now_ns: int) -> list[Command]:
        """One measured sample (rad/s); returns the commands to publish (none, one, or a
        held sample's and this one's)."""
        stamp_ns = int(stamp_ns)
        if not math.isfinite(y_rad_s):
            self.status.invalid_samples += 1
            return []
        newest = self._held[0] if self._held is not None else self._answered_ns
        if stamp_ns <= newest:
            self.status.old_samples += 1
            return []
        out: list[Command] = []
        if self._held is not None:                # its reference never came: answer it now
            held, self._held = self._held, None
            out += self._answer(*held)
        if (self.lock_step and not self.references.by_hand
                and not self.references.covers(stamp_ns)):
            self._held = (stamp_ns, float(y_rad_s), int(now_ns))
            return out
        return out + self._answer(stamp_ns, float(y_rad_s), int(now_ns))

    def reference_rad_s(self, stamp_ns: int) -> float:
        """The reference paired with a sample stamped ``stamp_ns`` (0 once timed out)."""
        return self._paired(stamp_ns)[0]

    def _paired(self, stamp_ns: int) -> tuple[float, bool, bool]:
        """The reference paired with sample ``stamp_ns``, whether it is the one stamped
        for that very sample, and whether it is a stop."""
        got = self.references.at(stamp_ns)
        if got is None:
            return 0.0, False, False
        value, since, stop = got
        timeout = self.config.reference_timeout_s
        self.status.reference_stale = timeout > 0 and (stamp_ns - since) * 1e-9 > timeout
        own = since == stamp_ns and not self.references.by_hand
        return (0.0 if self.status.reference_stale else value), own, stop

    def _answer(self, stamp_ns: int, y_rad_s: float, now_ns: int) -> list[Command]:
        if self.status.stale:
            self.law.reset(u0=0.0)           # restart from rest: the motor is at 0 now
            self.noise.reset()               # ... and it had the watchdog's 0, not ours
            self.status.stale = False
        elif self._answered_ns > 0:
            self._check_period(stamp_ns - self._answered_ns)
        self._answered_ns = stamp_ns
        self._last_sample_ns = now_ns
        r, own, stop = self._paired(stamp_ns)
        self.status.samples += 1
        self.status.own_references += int(own)
        to_model = self.config.rad_s_per_y
        self.noise_news |= self.noise.sample(y_rad_s / to_model, stamp_ns)
        if self._standstill(r, stamp_ns, stop):
            u = 0.0
        else:
            out = self.law.step(y_rad_s / to_model, r / to_model)
            self.status.saturated_samples += int(out.saturated)
            u = out.u
            if (r == 0.0 and out.saturated and u == 0.0 == self.law.limits.u_min
                    and self.standstill_after_s < math.inf):
                # A drive that cannot reverse, asked to hold 0 and asking for less: the
                # wheel can only coast from here, and anything more the law would add
                # later is tachometer noise rectified by the clip at 0 into creep.
                self._enter_standstill(stop=False)
        self.status.last_u = u
        self.noise.command(u)
        return [Command(stamp_ns, u)]

    #: Samples per window of the sample-period check, and its tolerance.
    PERIOD_WINDOW, PERIOD_TOLERANCE = 20, 0.1

    def _check_period(self, spacing_ns: int) -> None:
        """Over each window of samples, the smallest stamp spacing must be the model's
        sample time within 10 %: missed samples only widen some spacings and a hand-timed
        publisher jitters far less, but an I/O node at another rate shows on every one."""
        if self.status.sample_period_mismatch_s is not None:
            return
        self._spacing_min_ns = min(self._spacing_min_ns, spacing_ns)
        self._spacings += 1
        if self._spacings < self.PERIOD_WINDOW:
            return
        t_ns = self.config.model.sample_time_s * 1e9
        if abs(self._spacing_min_ns - t_ns) > self.PERIOD_TOLERANCE * t_ns:
            self.status.sample_period_mismatch_s = self._spacing_min_ns * 1e-9
        self._spacing_min_ns, self._spacings = 2 ** 63, 0

    @property
    def standstill_after_s(self) -> float:
        """How long a zero reference is held before standstill (inf: never)."""
        after = self.config.standstill_after_s
        if after < 0:
            return math.inf
        if after == 0:
            return self.design.metrics.settling_samples * self.config.model.sample_time_s
        return after

    def _standstill(self, r_rad_s: float, stamp_ns: int, stop: bool = False) -> bool:
        """Whether this sample is one of standstill (entering or leaving it as due; at
        once on a stop)."""
        if r_rad_s != 0.0:
            self._zero_since_ns = None
            if self.status.standstill:              # leave: from rest at the next y
                self.status.standstill = False
            return False
        if self._zero_since_ns is None:
            self._zero_since_ns = stamp_ns
        if not self.status.standstill and (
                stop or (stamp_ns - self._zero_since_ns) * 1e-9 >= self.standstill_after_s):
            self._enter_standstill(stop)
        return self.status.standstill

    def _enter_standstill(self, stop: bool) -> None:
        self.status.standstill = True
        self.status.standstill_events += 1
        self.status.stops += int(stop)
        self.law.reset(u0=0.0)

    def check_stale(self, now_ns: int) -> bool:
        """Flag a measurement gap longer than ``stale_timeout_s``; True on the transition."""
        if self.status.stale or self._last_sample_ns is None:
            return False
        if (now_ns - self._last_sample_ns) * 1e-9 > self.config.stale_timeout_s:
            self.status.stale = True
            self.status.stale_events += 1
            return True
        return False
