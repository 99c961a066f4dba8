"""Discrete-time transfer-function models, eqs. (6) and (7) of the paper.

Sign convention
---------------
The denominator is written as in eq. (7)::

    A(z^-1) = 1 + a1 z^-1 + ... + an z^-n
    B(z^-1) = b_delta z^-delta + ... + b_(delta+nb-1) z^-(delta+nb-1)

so ``y_k = -a1 y_(k-1) - ... + b_delta u_(k-delta) + ...``.  The paper's
eq. (14) prints ``1 - a1 z^-1`` next to ``a1 = -0.2507``, but its gains (16)
come out only under the eq. (7) convention: the right motor is
``y_k = 0.2507 y_(k-1) + 0.9572 u_(k-1)``.  That is the convention used
everywhere in this project: ``a = [-0.2507]``, ``b = [0.9572]``, ``delay = 1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from pip_rover_common import validate as v

#: Units a model's output may be expressed in, with their factor to rad/s.
Y_UNITS_TO_RAD_S = {'rad/s': 1.0, 'rpm': 2.0 * np.pi / 60.0}
#: Units a model's input may be expressed in.
U_UNITS = ('percent',)


@dataclass(frozen=True)
class TransferFunction:
    """SISO discrete transfer function ``y_k = B(z^-1)/A(z^-1) u_k``.

    Parameters
    ----------
    a : array_like
        ``[a1, ..., an]``, n >= 1, in the eq. (7) convention ``A = 1 + a1 z^-1 + ...``.
    b : array_like
        ``[b_delta, ...]``: the numerator coefficients from the first
        non-zero one on (the ``delta - 1`` leading zeros are implied).
    delay : int
        Pure time delay ``delta >= 1`` in samples.
    sample_time_s : float
        Sampling interval in seconds (the paper: 0.05 s, 20 Hz).
    y_unit, u_unit : str
        Units of the output (``'rad/s'`` or ``'rpm'``) and of the input
        (``'percent'`` of full drive voltage).

    Raises
    ------
    ValueError
        On an empty or non-finite coefficient vector, ``delay < 1``, a
        non-positive sample time or an unknown unit.

    Examples
    --------
    The paper's right motor, eq. (14):

    >>> tf = TransferFunction(a=[-0.2507], b=[0.9572], delay=1)
    >>> round(tf.dc_gain, 4)
    1.2775
    """

    a: NDArray[np.float64]
    b: NDArray[np.float64]
    delay: int = 1
    sample_time_s: float = 0.05
    y_unit: str = 'rpm'
    u_unit: str = 'percent'
    _num: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _den: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a = v.real_vector('a', self.a, min_length=1)
        b = v.real_vector('b', self.b, min_length=1)
        delay = v.integer('delay', self.delay, minimum=1)
        if b[0] == 0.0:
            raise ValueError('b must start at its first non-zero coefficient b_delta '
                             f'(express leading zeros through delay), found b = {b.tolist()}')
        ts = v.real_scalar('sample_time_s', self.sample_time_s, positive=True)
        if self.y_unit not in Y_UNITS_TO_RAD_S:
            raise ValueError(f'y_unit must be one of {sorted(Y_UNITS_TO_RAD_S)}, found {self.y_unit!r}')
        if self.u_unit not in U_UNITS:
            raise ValueError(f'u_unit must be one of {list(U_UNITS)}, found {self.u_unit!r}')
        object.__setattr__(self, 'a', a)
        object.__setattr__(self, 'b', b)
        object.__setattr__(self, 'delay', delay)
        object.__setattr__(self, 'sample_time_s', ts)
        object.__setattr__(self, '_num', np.concatenate([np.zeros(delay), b]))
        object.__setattr__(self, '_den', np.concatenate([[1.0], a]))

    # --- structure -----------------------------------------------------
    @property
    def n(self) -> int:
        """Order of A(z^-1)."""
        return int(self.a.size)

    @property
    def m(self) -> int:
        """Number of B coefficients from z^-1 on, the ``delta - 1`` leading zeros included."""
        return int(self.delay - 1 + self.b.size)

    @property
    def b_full(self) -> NDArray[np.float64]:
        """``[b1, ..., bm]``: B's coefficients of z^-1 ... z^-m, leading zeros included."""
        return self._num[1:].copy()

    @property
    def numerator(self) -> NDArray[np.float64]:
        """B as a polynomial in z^-1 from the z^0 term: ``[0, b1, ..., bm]``."""
        return self._num.copy()

    @property
    def denominator(self) -> NDArray[np.float64]:
        """A as a polynomial in z^-1: ``[1, a1, ..., an]``."""
        return self._den.copy()

    # --- analysis ------------------------------------------------------
    @property
    def dc_gain(self) -> float:
        """Steady-state gain ``B(1)/A(1)``; inf for a pole at z = 1."""
        den = float(np.sum(self._den))
        num = float(np.sum(self._num))
        return float('inf') if den == 0.0 else num / den

    @property
    def poles(self) -> NDArray[np.complex128]:
        """Roots of ``z^n A(z^-1)``."""
        return np.roots(self._den).astype(complex)

    @property
    def zeros(self) -> NDArray[np.complex128]:
        """Finite zeros: roots of ``b_delta z^(nb-1) + ...``."""
        return np.roots(self.b).astype(complex) if self.b.size > 1 else np.zeros(0, complex)

    @property
    def is_stable(self) -> bool:
        """True when every pole lies strictly inside the unit circle."""
        return bool(np.all(np.abs(self.poles) < 1.0))

    def simulate(self, u: ArrayLike, *, zi: ArrayLike | None = None) -> NDArray[np.float64]:
        """Noise-free response to the input sequence ``u`` from rest (``scipy.signal.lfilter``)."""
        u_arr = v.real_vector('u', u)
        if zi is None:
            return scipy.signal.lfilter(self._num, self._den, u_arr)
        y, _ = scipy.signal.lfilter(self._num, self._den, u_arr, zi=zi)
        return y

    def to_dict(self) -> dict:
        """Plain-data form, the layout of the ``model`` block of a model file."""
        return {'a': self.a.tolist(), 'b': self.b.tolist(), 'delay': self.delay,
                'sample_time_s': self.sample_time_s, 'y_unit': self.y_unit,
                'u_unit': self.u_unit}

    @classmethod
    def from_dict(cls, data: dict) -> 'TransferFunction':
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        if not isinstance(data, dict):
            raise ValueError(f'model must be a mapping, found {type(data).__name__}')
        known = {'a', 'b', 'delay', 'sample_time_s', 'y_unit', 'u_unit'}
        extra = set(data) - known
        if extra:
            raise ValueError(f'model has unknown keys {sorted(extra)}; expected {sorted(known)}')
        missing = {'a', 'b'} - set(data)
        if missing:
            raise ValueError(f'model is missing {sorted(missing)}')
        return cls(**data)


def dot(coefficients, values) -> float:
    """``sum c_i x_i`` over the pairs there are, term by term in order, in plain floats: a
    difference equation's sum, once a sample, where numpy's call or a generator costs more
    than the few terms."""
    acc = 0.0
    for c, x in zip(coefficients, values):
        acc += c * x
    return acc


class ModelSimulator:
    """Run a :class:`TransferFunction` one sample at a time, as a plant.

    ``y`` is the current output ``y_k`` (it depends on past inputs only,
    delay >= 1); :meth:`advance` applies ``u_k`` and returns ``y_(k+1)``.
    Starts at rest, or at the steady state of a constant input ``u0``.
    """

    def __init__(self, model: TransferFunction, *, u0: float = 0.0) -> None:
        self.model = model
        u0 = v.real_scalar('u0', u0)
        y0 = model.dc_gain * u0 if u0 else 0.0
        self._num = model.numerator[1:].tolist()       # b1 .. bm
        self._den = model.denominator[1:].tolist()     # a1 .. an
        self._u = [u0] * len(self._num)               # u_(k-1) .. u_(k-m)
        self._y = [y0] * len(self._den)               # y_k .. y_(k-n+1)
        self.y = y0

    def set_model(self, model: TransferFunction) -> None:
        """Swap the model in flight; the input and output histories carry over (padded)."""
        def fit(values: list[float], size: int) -> list[float]:
            return (values + [values[-1]] * size)[:size] if values else [0.0] * size
        self.model = model
        self._num = model.numerator[1:].tolist()
        self._den = model.denominator[1:].tolist()
        self._u = fit(self._u, len(self._num))
        self._y = fit(self._y, len(self._den))

    def advance(self, u: float) -> float:
        """Apply ``u_k``; return ``y_(k+1) = -sum a_i y_(k+1-i) + sum b_i u_(k+1-i)``."""
        self._u = [float(u)] + self._u[:-1]
        y_next = dot(self._num, self._u) - dot(self._den, self._y)
        self._y = [y_next] + self._y[:-1]
        self.y = y_next
        return y_next


#: The paper's identified motor models (eqs. 13-14, rpm per percent of drive at 20 Hz):
#: the controllers' default models and the simulated rover's true motors.
PAPER_MODELS = {
    'left': TransferFunction(a=[-0.25], b=[1.2639], delay=1, sample_time_s=0.05),
    'right': TransferFunction(a=[-0.2507], b=[0.9572], delay=1, sample_time_s=0.05),
}
