"""One wheel's speed controller: configuration, design and the sample-by-sample logic.

Pure numpy core (no rclpy).  The ``pip_controller`` node is a thin adapter:
it builds a :class:`ControllerConfig` from its parameters, feeds
:meth:`WheelController.on_measurement` with each ``wheel/<side>/speed`` sample
and publishes the command it returns.

Units: topics carry rad/s; the model may be in rpm (the paper's) or rad/s and
its input is percent of the drive voltage.  Conversion happens here, once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pip_rover_common import validate as v
from .tdc import (
    ActuatorLimits,
    PIPDesign,
    PIPLaw,
    TransferFunction,
    gains_design,
    lq_design,
    matched_design,
    pole_design,
)
from .tdc.model import Y_UNITS_TO_RAD_S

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
        if self.method in ('lq', 'matched'):
            v.real_scalar('design.r', self.r, positive=True)
        if self.method == 'matched' and self.match_model is None:
            raise ValueError('design.method matched needs the other wheel\'s model (match.a, match.b)')


@dataclass(frozen=True)
class ControllerConfig:
    """Validated configuration of one wheel's controller."""

    wheel: str
    model: TransferFunction
    design: DesignSpec = field(default_factory=DesignSpec)
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)
    stale_timeout_s: float = 0.15
    reference_timeout_s: float = 2.0
    max_reference_rad_s: float = 50.0

    def __post_init__(self) -> None:
        if self.wheel not in WHEELS:
            raise ValueError(f'wheel must be one of {list(WHEELS)}, found {self.wheel!r}')
        v.real_scalar('stale_timeout_s', self.stale_timeout_s, positive=True)
        v.real_scalar('reference_timeout_s', self.reference_timeout_s, nonnegative=True)
        v.real_scalar('max_reference_rad_s', self.max_reference_rad_s, positive=True)

    @property
    def rad_s_per_y(self) -> float:
        return Y_UNITS_TO_RAD_S[self.model.y_unit]


def build_design(model: TransferFunction, spec: DesignSpec) -> PIPDesign:
    """Make the gains ``spec`` asks for on ``model``; ValueError says why it cannot."""
    if spec.method == 'lq':
        return lq_design(model, list(spec.q), spec.r)
    if spec.method == 'poles':
        return pole_design(model, list(spec.poles))
    if spec.method == 'gains':
        return gains_design(model, list(spec.gains))
    assert spec.match_model is not None
    reference = lq_design(spec.match_model, list(spec.q), spec.r)
    return matched_design(reference, model)


@dataclass
class WheelStatus:
    """Counters and flags for diagnostics."""

    samples: int = 0
    invalid_samples: int = 0
    rejected_references: int = 0
    saturated_samples: int = 0
    stale_events: int = 0
    stale: bool = True
    reference_stale: bool = False
    last_u: float = 0.0


class WheelController:
    """The per-wheel PIP loop: measurement in, command out, with every guard.

    * A NaN/Inf measurement is counted and produces no command (the I/O
      watchdog then stops the motor if it persists); the law's state is untouched.
    * A NaN/Inf or out-of-range reference is counted and ignored.
    * A reference older than ``reference_timeout_s`` (if > 0) decays to 0.
    * No measurement for ``stale_timeout_s``: :meth:`check_stale` flags it;
      the next sample restarts the law from rest with u = 0, which is where
      the I/O watchdog has put the motor.
    """

    def __init__(self, config: ControllerConfig) -> None:
        self.design = build_design(config.model, config.design)
        self.config = config
        self.law = PIPLaw(self.design.k, config.model.n, limits=config.limits)
        self.status = WheelStatus()
        self._r_model = 0.0
        self._r_time: float | None = None
        self._last_sample_time: float | None = None

    # --- configuration -------------------------------------------------
    def reconfigure(self, config: ControllerConfig) -> PIPDesign:
        """Apply a new configuration bumplessly; raises (changing nothing) if it is invalid."""
        design = build_design(config.model, config.design)
        scale = Y_UNITS_TO_RAD_S[self.config.model.y_unit] / Y_UNITS_TO_RAD_S[config.model.y_unit]
        self.law.set_gains(design.k, config.model.n)
        self.law.set_limits(config.limits)
        self._r_model *= scale
        self.config, self.design = config, design
        return design

    # --- inputs ----------------------------------------------------------
    def on_reference(self, r_rad_s: float, now_s: float) -> bool:
        """Store a reference in rad/s; False (and counted) if it is not usable."""
        if not math.isfinite(r_rad_s) or abs(r_rad_s) > self.config.max_reference_rad_s:
            self.status.rejected_references += 1
            return False
        self._r_model = float(r_rad_s) / self.config.rad_s_per_y
        self._r_time = now_s
        return True

    def reference_rad_s(self, now_s: float) -> float:
        """The reference in force at ``now_s`` (0 once it has timed out)."""
        timeout = self.config.reference_timeout_s
        if self._r_time is None:
            return 0.0
        if timeout > 0 and now_s - self._r_time > timeout:
            if not self.status.reference_stale:
                self.status.reference_stale = True
            return 0.0
        self.status.reference_stale = False
        return self._r_model * self.config.rad_s_per_y

    def on_measurement(self, speed_rad_s: float, now_s: float) -> float | None:
        """One sample: the command in percent to publish, or None for an invalid sample."""
        if not math.isfinite(speed_rad_s):
            self.status.invalid_samples += 1
            return None
        if self.status.stale:
            self.law.reset(u0=0.0)           # restart from rest: the motor is at 0 now
            self.status.stale = False
        self._last_sample_time = now_s
        r = self.reference_rad_s(now_s) / self.config.rad_s_per_y
        out = self.law.step(float(speed_rad_s) / self.config.rad_s_per_y, r)
        self.status.samples += 1
        self.status.saturated_samples += int(out.saturated)
        self.status.last_u = out.u
        return out.u

    def check_stale(self, now_s: float) -> bool:
        """Flag a measurement gap longer than ``stale_timeout_s``; True on the transition."""
        if self.status.stale or self._last_sample_time is None:
            return False
        if now_s - self._last_sample_time > self.config.stale_timeout_s:
            self.status.stale = True
            self.status.stale_events += 1
            return True
        return False

