"""The wheel loops as the pose loop sees them, and the equaliser that makes them alike.

Pure numpy/scipy (no rclpy).  Each controller publishes its closed loop, reference
to speed (:func:`pip_rover_control.tdc.closed_loop_tf`); :class:`WheelLoop` holds
one and checks it.  The two PIP loops answer differently (the paper's right wheel
settles in 104 samples, the left in 28), which turns the rover at every change of
speed, so the faster wheel's reference goes through ``G_slow / G_fast``
(:func:`equaliser`) and both wheels answer like the slower one.

Why hand-written: no library equalises identified discrete loops; the filtering
is ``scipy.signal.lfilter``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from pip_rover_common import validate as v


SIDES = ('left', 'right')


class TrackingError(ValueError):
    """A tracking design that cannot be made or would not be stable; the message says why."""



# --- the wheel loops ----------------------------------------------------------------------
@dataclass(frozen=True)
class WheelLoop:
    """A wheel's closed loop, reference to speed: ``num(z^-1) / den(z^-1)``, ``den[0] = 1``."""

    num: NDArray[np.float64]
    den: NDArray[np.float64]
    sample_time_s: float

    def __post_init__(self) -> None:
        num = v.real_vector('closed-loop numerator', self.num, min_length=1)
        den = v.real_vector('closed-loop denominator', self.den, min_length=1)
        if den[0] == 0.0:
            raise TrackingError('closed-loop denominator must start with a non-zero coefficient')
        v.real_scalar('sample_time_s', self.sample_time_s, positive=True)
        with np.errstate(over='ignore'):
            num, den = num / den[0], den / den[0]
        if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
            raise TrackingError(f'closed-loop coefficients overflow once divided by the leading '
                                f'denominator coefficient {self.den[0]:g}')
        # Equal lengths (so the arrays read alike in z^-1 and in descending powers of z, as
        # scipy.signal.tf2ss reads them), and rounding residues of ss2tf cleared.
        size = max(num.size, den.size)
        num, den = np.pad(num, (0, size - num.size)), np.pad(den, (0, size - den.size))
        num[np.abs(num) < 1e-12 * np.abs(num).max()] = 0.0
        if np.any(np.abs(np.roots(den)) >= 1.0):
            raise TrackingError('a wheel\'s closed loop is unstable: tracking needs stable loops')
        if not np.any(num):
            raise TrackingError('a wheel\'s closed loop has a zero numerator')
        object.__setattr__(self, 'num', num)
        object.__setattr__(self, 'den', den)

    @property
    def delay(self) -> int:
        """Leading zero coefficients of the numerator (samples of pure delay)."""
        return int(np.argmax(np.abs(self.num) > 0.0))

    @property
    def dc_gain(self) -> float:
        return float(np.sum(self.num) / np.sum(self.den))

    def mean_delay_samples(self) -> float:
        """The impulse response's centre, ``sum k g_k / sum g_k`` in samples: the lag by
        which the loop's output follows a slowly varying reference.  In closed form from
        ``G(q) = N(q) / D(q)`` in ``q = z^-1``: ``q G'(q) / G(q)`` at ``q = 1``, that is
        ``N'(1) / N(1) - D'(1) / D(1)`` (needs a non-zero DC gain)."""
        k = np.arange(self.num.size)
        n1, d1 = float(np.sum(self.num)), float(np.sum(self.den))
        if n1 == 0.0:
            raise TrackingError('a wheel\'s closed loop has no DC gain: it has no mean delay')
        return float(np.dot(k, self.num) / n1 - np.dot(k, self.den) / d1)

    def step(self, samples: int) -> NDArray[np.float64]:
        return scipy.signal.lfilter(self.num, self.den, np.ones(samples))

    def settling_samples(self, band: float = 0.02) -> int:
        y = self.step(4000)
        outside = np.nonzero(np.abs(y - self.dc_gain) > band * abs(self.dc_gain))[0]
        return int(outside[-1] + 1) if outside.size else 0

    def bandwidth_rad_s(self) -> float:
        """The -3 dB frequency of ``|G(e^{j w T})|`` against its DC gain (``scipy.signal.freqz``)."""
        nyquist = math.pi / self.sample_time_s
        w, h = scipy.signal.freqz(self.num, self.den, worN=np.linspace(1e-4, nyquist, 20000),
                                  fs=2 * math.pi / self.sample_time_s)
        below = np.nonzero(np.abs(h) < abs(self.dc_gain) / math.sqrt(2.0))[0]
        return float(w[below[0]]) if below.size else nyquist


def equaliser(slow: WheelLoop, fast: WheelLoop) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``G_slow / G_fast`` as ``(num, den)`` in z^-1: the fast wheel's reference prefilter.

    Needs the fast loop's zeros inside the unit circle (it is inverted) and the slow
    loop's delay at least the fast one's (the ratio must be causal).
    """
    d = slow.delay - fast.delay
    if d < 0:
        raise TrackingError(f'the slower wheel loop has less delay ({slow.delay}) than the faster '
                            f'({fast.delay}): it cannot be matched by a causal prefilter')
    fast_b = np.trim_zeros(fast.num, 'f')
    zeros = np.roots(fast_b) if fast_b.size > 1 else np.zeros(0)
    if np.any(np.abs(zeros) >= 1.0):
        raise TrackingError('the faster wheel loop has a zero on or outside the unit circle, so '
                            'it cannot be inverted to equalise the wheels: track without '
                            'equalising (tracking.equalise false)')
    num = np.convolve(np.concatenate([np.zeros(d), np.trim_zeros(slow.num, 'f')]), fast.den)
    den = np.convolve(slow.den, fast_b)
    return num / den[0], den / den[0]


def equalising_prefilters(loops: dict[str, WheelLoop], equalise: bool = True
                          ) -> tuple[str, dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]]:
    """The slower wheel (the one that settles last; the right on a tie) and each wheel's
    reference prefilter ``(num, den)``: 1 for the slower, ``G_slow / G_fast``
    (:func:`equaliser`) for the faster when ``equalise``, so that both wheels answer a
    reference as the slower does, and the rover drives the twist it is given.  The one
    rule for the planner's pose loop and for twist_to_wheels."""
    slow = max(SIDES, key=lambda s: (loops[s].settling_samples(), s == 'right'))
    fast = 'left' if slow == 'right' else 'right'
    one = (np.array([1.0]), np.array([1.0]))
    return slow, {slow: one, fast: equaliser(loops[slow], loops[fast]) if equalise else one}


class StreamFilter:
    """``scipy.signal.lfilter`` one sample at a time, its state carried between calls.

    The recursion is lfilter's own (its direct form II transposed, coefficients
    normalised by ``den[0]`` first, the same operations in the same order), written
    out in Python floats: called once a sample, scipy's per-call overhead was most of
    its cost.  A test checks it against lfilter to the bit.
    """

    def __init__(self, num: ArrayLike, den: ArrayLike, initial: float = 0.0) -> None:
        self.num = np.asarray(num, dtype=float)
        self.den = np.asarray(den, dtype=float)
        n = max(self.num.size, self.den.size)
        b = np.zeros(n)
        a = np.zeros(n)
        b[:self.num.size], a[:self.den.size] = self.num, self.den
        self._b = [float(x) for x in b / a[0]]
        self._a = [float(x) for x in a / a[0]]
        self.reset(initial)

    def reset(self, value: float = 0.0) -> None:
        """Start at rest at the steady state of a constant input ``value``."""
        n = max(self.num.size, self.den.size) - 1
        self._zi = [float(z) for z in scipy.signal.lfilter_zi(self.num, self.den) * value] \
            if n > 0 else []
        self.last_out = self.dc_gain * value

    @property
    def dc_gain(self) -> float:
        return float(self.num.sum() / self.den.sum())

    def replaced_by(self, num: ArrayLike, den: ArrayLike) -> StreamFilter:
        """A new filter in place of this one, bumpless: it starts in the steady state that
        gives this one's last output, so its first output moves from there by no more
        than its input does."""
        new = StreamFilter(num, den)
        gain = new.dc_gain
        new.reset(self.last_out / gain if gain != 0.0 else 0.0)
        return new

    def __call__(self, x: float) -> float:
        z, b, a = self._zi, self._b, self._a
        if not z:
            self.last_out = float(self.num[0] / self.den[0] * x)
            return self.last_out
        x = float(x)
        y = z[0] + b[0] * x
        last = len(z) - 1
        for i in range(last):
            z[i] = z[i + 1] + x * b[i + 1] - y * a[i + 1]
        z[last] = x * b[last + 1] - y * a[last + 1]
        self.last_out = y
        return y
