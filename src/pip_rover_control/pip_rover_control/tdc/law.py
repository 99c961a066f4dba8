"""The PIP control law for real-time use: the incremental form of eq. (17).

For any {n, m, delta}, differencing ``u_k = -k x_k`` (eq. 10) gives

    u_k = u_(k-1) + k_I (r_k - y_k)
          - sum_(i=0)^(n-1) f_i (y_(k-i) - y_(k-i-1))
          - sum_(j=1)^(m-1) g_j (u_(k-j) - u_(k-j-1))

which for n = m = 1 is the paper's eq. (17).  The integrator lives in
``u_(k-1)``, so feeding back the *clipped* input is the anti-windup: while the
actuator saturates, the stored input stays at the limit instead of winding up.
A gain change alters only future increments, so it is bumpless by
construction.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from pip_rover_common import validate as v


@dataclass(frozen=True)
class ActuatorLimits:
    """Inclusive input limits; the paper drives 0 to 100 % of the voltage."""

    u_min: float = 0.0
    u_max: float = 100.0

    def __post_init__(self) -> None:
        lo = v.real_scalar('u_min', self.u_min)
        hi = v.real_scalar('u_max', self.u_max)
        if not lo < hi:
            raise ValueError(f'u_min must be < u_max, found u_min = {lo}, u_max = {hi}')
        object.__setattr__(self, 'u_min', lo)
        object.__setattr__(self, 'u_max', hi)

    def clip(self, u: float) -> float:
        return min(max(u, self.u_min), self.u_max)


class ControlOutput(NamedTuple):
    """One sample of the law: the applied input and what happened (a NamedTuple: one is
    made every sample, in half the time of a frozen dataclass)."""

    u: float
    saturated: bool
    valid: bool


class PIPLaw:
    """Incremental PIP controller with anti-windup, bumpless gain switching and reset.

    Parameters
    ----------
    k : array_like
        ``[f0 ... f_(n-1), g1 ... g_(m-1), -k_I]``.
    n : int
        Number of output gains f_i (the model's n); the rest are g_j and -k_I.
    limits : ActuatorLimits
    u0 : float
        Input assumed before the first sample (and after :meth:`reset`).

    Notes
    -----
    A sample whose ``y`` or ``r`` is NaN or infinite is *invalid*: the law
    returns the held input ``u_(k-1)`` and leaves its state untouched.
    """

    def __init__(self, k: ArrayLike, n: int, *, limits: ActuatorLimits | None = None,
                 u0: float = 0.0) -> None:
        self.limits = limits or ActuatorLimits()
        self._set(k, n)
        self._u0 = self.limits.clip(v.real_scalar('u0', u0))
        self.reset()

    # --- configuration -----------------------------------------------
    def _set(self, k: ArrayLike, n: int) -> None:
        n = v.integer('n', n, minimum=1)
        gains = v.real_vector('gains', k, min_length=n + 1)
        self._f = gains[:n].tolist()
        self._g = gains[n:-1].tolist()
        self._k_i = float(-gains[-1])

    @property
    def k(self) -> np.ndarray:
        return np.array(self._f + self._g + [-self._k_i])

    @property
    def n(self) -> int:
        return len(self._f)

    @property
    def m(self) -> int:
        return len(self._g) + 1

    def set_gains(self, k: ArrayLike, n: int | None = None) -> None:
        """Switch gains in flight, bumplessly; a structure change keeps the last values."""
        n = self.n if n is None else n
        self._set(k, n)
        self._resize()

    def set_limits(self, limits: ActuatorLimits) -> None:
        self.limits = limits
        if self._u:
            self._u[0] = limits.clip(self._u[0])

    def reset(self, u0: float | None = None) -> None:
        """Forget the history; the next valid sample starts from rest at its own y."""
        if u0 is not None:
            self._u0 = self.limits.clip(v.real_scalar('u0', u0))
        self._y: deque[float] = deque(maxlen=self.n + 1)   # y_k ... y_(k-n)
        self._u: deque[float] = deque([self._u0] * self.m, maxlen=self.m)  # u_(k-1) ... u_(k-m)

    def _resize(self) -> None:
        """Fit the histories to a new {n, m}, newest first, padding with the oldest value."""
        def fit(values: list[float], size: int) -> deque[float]:
            kept = values[:size]
            return deque(kept + [kept[-1]] * (size - len(kept)), maxlen=size)
        self._y = fit(list(self._y), self.n + 1) if self._y else deque(maxlen=self.n + 1)
        self._u = fit(list(self._u), self.m)

    # --- the law -----------------------------------------------------
    @property
    def last_u(self) -> float:
        """The input applied at the previous sample, ``u_(k-1)``."""
        return self._u[0]

    def step(self, y: float, r: float) -> ControlOutput:
        """Advance one sample with measurement ``y_k`` and reference ``r_k``."""
        # math, not numpy: this runs once a sample, and a ufunc call on a scalar is a
        # long code path that a process woken from idle pays for in cache misses.
        if not (math.isfinite(y) and math.isfinite(r)):
            return ControlOutput(u=self._u[0], saturated=False, valid=False)
        y = float(y)
        if not self._y:                           # first sample: at rest at y
            self._y.extend([y] * (self.n + 1))
        self._y.appendleft(y)
        ys, us = self._y, self._u
        du = self._k_i * (r - y)
        for i, f_i in enumerate(self._f):
            du -= f_i * (ys[i] - ys[i + 1])
        for j, g_j in enumerate(self._g, start=1):    # g_j (u_(k-j) - u_(k-j-1))
            du -= g_j * (us[j - 1] - us[j])
        raw = us[0] + du
        u = self.limits.clip(raw)
        us.appendleft(u)                           # the clipped u is fed back: anti-windup
        return ControlOutput(u=u, saturated=u != raw, valid=True)
