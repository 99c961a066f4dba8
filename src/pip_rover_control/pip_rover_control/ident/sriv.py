"""Transfer-function identification: least squares (ARX) and SRIV, with R_T^2 and YIC.

The model is the one of :mod:`pip_rover_control.tdc.model`, with output noise::

    y_k = B(z^-1)/A(z^-1) u_k + xi_k,   A = 1 + a1 z^-1 + .. + an z^-n,
                                        B = b_delta z^-delta + .. (nb coefficients)

Why hand-written: no maintained Python library does refined instrumental
variable estimation of transfer functions (CAPTAIN's ``riv``/``rivid`` are
MATLAB).  This is SRIV: RIV without a noise model, the estimator the paper
used (section 6).  scipy supplies the filtering (``lfilter``) and the linear
algebra.

References
----------
P.C. Young, "Simplified Refined Instrumental Variable (SRIV) estimation and
True Digital Control (TDC): a tutorial introduction", 1st European Control
Conference, 1991, 1295-1306.
P.C. Young, *Recursive Estimation and Time-Series Analysis*, 2nd ed., Springer,
2011, chapters 7 and 8 (SRIV, YIC).
P.C. Young, "Recursive estimation, forecasting and adaptive control", Control
and Dynamic Systems 30, 1989 (the YIC).
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from ..tdc import TransferFunction


class IdentificationError(ValueError):
    """The data cannot support the estimate; the message says why and what to do."""


class ConvergenceWarning(RuntimeWarning):
    """SRIV stopped at its iteration limit; the estimate is usable but check it."""


@dataclass(frozen=True)
class Structure:
    """{n, nb, delay}: order of A, number of B coefficients, pure delay (0 allowed here)."""

    n: int
    nb: int
    delay: int

    def __post_init__(self) -> None:
        if self.n < 1 or self.nb < 1 or self.delay < 0:
            raise ValueError(f'structure needs n >= 1, nb >= 1, delay >= 0, found '
                             f'{{{self.n}, {self.nb}, {self.delay}}}')

    @property
    def n_params(self) -> int:
        return self.n + self.nb

    @property
    def start(self) -> int:
        """First sample whose regressor is complete."""
        return max(self.n, self.delay + self.nb - 1)

    def __str__(self) -> str:
        return f'[{self.n} {self.nb} {self.delay}]'


@dataclass(frozen=True)
class Estimate:
    """One estimated model with its diagnostics.

    Attributes
    ----------
    a, b : ndarray
        ``[a1..an]`` and ``[b_delta..]``.
    covariance : ndarray
        ``sigma2 * inv(sum zhat* zhat*^T)`` over the parameters ``[a, b]``.
    std_errors : ndarray
        Square roots of its diagonal, ``[se(a1).., se(b_delta)..]``.
    sigma2 : float
        Residual variance of the response error ``y - x_hat``.
    y_model : ndarray
        The simulated (deterministic) model output ``x_hat = B/A u``.
    rt2 : float
        ``1 - var(y - x_hat) / var(y)``.
    yic : float
        Young Identification Criterion (lower is better).
    iterations : int
        SRIV iterations (0 for least squares).
    converged : bool
    method : str
        ``'sriv'`` or ``'ls'``.
    """

    structure: Structure
    a: NDArray[np.float64]
    b: NDArray[np.float64]
    covariance: NDArray[np.float64]
    std_errors: NDArray[np.float64]
    sigma2: float
    y_model: NDArray[np.float64] = field(repr=False)
    rt2: float
    yic: float
    iterations: int
    converged: bool
    method: str

    @property
    def theta(self) -> NDArray[np.float64]:
        return np.concatenate([self.a, self.b])

    @property
    def is_stable(self) -> bool:
        return bool(np.all(np.abs(np.roots(np.r_[1.0, self.a])) < 1.0))

    @property
    def controller_ready(self) -> bool:
        """The PIP design needs delay >= 1 and a stable model."""
        return self.structure.delay >= 1 and self.is_stable

    def to_model(self, *, sample_time_s: float, y_unit: str = 'rad/s',
                 u_unit: str = 'percent') -> TransferFunction:
        if self.structure.delay < 1:
            raise IdentificationError(f'structure {self.structure} has delay 0 (a b0 term); the '
                                      'PIP controller needs delay >= 1: choose another structure')
        return TransferFunction(a=self.a, b=self.b, delay=self.structure.delay,
                                sample_time_s=sample_time_s, y_unit=y_unit, u_unit=u_unit)

    def summary(self) -> dict:
        s = self.structure
        return {'structure': [s.n, s.nb, s.delay], 'a': self.a.tolist(), 'b': self.b.tolist(),
                'delay': s.delay, 'rt2': self.rt2, 'yic': self.yic,
                'std_errors': {'a': self.std_errors[:s.n].tolist(),
                               'b': self.std_errors[s.n:].tolist()},
                'iterations': self.iterations, 'converged': self.converged,
                'stable': self.is_stable, 'controller_ready': self.controller_ready}


# --- checks --------------------------------------------------------------------------------
def check_data(u: ArrayLike, y: ArrayLike, structure: Structure) -> tuple[NDArray, NDArray]:
    """Validate the data for ``structure``; IdentificationError says what is wrong."""
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.ndim != 1 or y.ndim != 1:
        raise IdentificationError(f'u and y must be one-dimensional, found shapes {u.shape} and {y.shape}')
    if u.size != y.size:
        raise IdentificationError(f'u and y must have the same length, found {u.size} and {y.size}')
    for name, x in (('u', u), ('y', y)):
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size:
            raise IdentificationError(f'{name} has {bad.size} non-finite value(s), the first at '
                                      f'sample {bad[0]}; remove or repair those rows')
    need = structure.start + max(10 * structure.n_params, 30)
    if u.size < need:
        raise IdentificationError(f'too few samples for structure {structure}: found {u.size}, '
                                  f'need at least {need}')
    if np.ptp(u) == 0.0:
        raise IdentificationError('the input is constant: it excites nothing; use a PRBS')
    # Persistent excitation of order nb + n: no exact linear relation between that many
    # consecutive input samples, i.e. the lagged (Hankel) data matrix has full rank.
    order = structure.nb + structure.n
    uc = u - u.mean()
    H = np.column_stack([uc[order - 1 - j: u.size - j] for j in range(order)])
    sv = np.linalg.svd(H, compute_uv=False)
    if sv[-1] <= 1e-8 * sv[0]:
        raise IdentificationError(f'the input is not persistently exciting of order {order} '
                                  f'(needed for structure {structure}): use a richer input '
                                  'such as a PRBS with a shorter clock period')
    return u, y


# --- the estimators ----------------------------------------------------------------------------
def _regressors(y: NDArray, u: NDArray, s: Structure) -> NDArray:
    """Rows ``[-y_(k-1) .. -y_(k-n), u_(k-delay) .. u_(k-delay-nb+1)]`` for k = start..N-1."""
    N = y.size
    k = np.arange(s.start, N)
    cols = [-y[k - i] for i in range(1, s.n + 1)]
    cols += [u[k - s.delay - j] for j in range(s.nb)]
    return np.column_stack(cols)


def _split(theta: NDArray, s: Structure) -> tuple[NDArray, NDArray]:
    return theta[:s.n].copy(), theta[s.n:].copy()


def _numerator(b: NDArray, delay: int) -> NDArray:
    return np.concatenate([np.zeros(delay), b])


def stabilise(a_poly: NDArray) -> NDArray:
    """Reflect roots outside the unit circle to 1/conj: the prefilter must be stable."""
    roots = np.roots(a_poly)
    out = np.abs(roots) >= 1.0
    if not np.any(out):
        return a_poly
    roots[out] = 1.0 / np.conj(roots[out])
    return np.real(np.poly(roots))


def _finish(s: Structure, theta: NDArray, P_unscaled: NDArray, u: NDArray, y: NDArray,
            iterations: int, converged: bool, method: str) -> Estimate:
    a, b = _split(theta, s)
    den = np.r_[1.0, a]
    x_hat = scipy.signal.lfilter(_numerator(b, s.delay), stabilise(den), u)
    e = y - x_hat
    sigma2 = float(np.mean(e[s.start:] ** 2))
    var_y = float(np.var(y[s.start:]))
    cov = sigma2 * P_unscaled
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    rt2 = 1.0 - float(np.var(e[s.start:])) / var_y if var_y > 0 else float('nan')
    # YIC = ln(sigma2 / var(y)) + ln(NEVN), NEVN = (1/np) sum sigma2 p_ii / theta_i^2.
    with np.errstate(divide='ignore'):
        nevn = float(np.mean(sigma2 * np.diag(P_unscaled) / theta ** 2))
        yic = float(np.log(sigma2 / var_y) + np.log(nevn)) if sigma2 > 0 and var_y > 0 else float('-inf')
    return Estimate(structure=s, a=a, b=b, covariance=cov, std_errors=se, sigma2=sigma2,
                    y_model=x_hat, rt2=rt2, yic=yic, iterations=iterations, converged=converged,
                    method=method)


def least_squares(u: ArrayLike, y: ArrayLike, structure: Structure) -> Estimate:
    """Ordinary least squares of the ARX equation (biased when the noise is coloured or OE)."""
    u, y = check_data(u, y, structure)
    Phi = _regressors(y, u, structure)
    target = y[structure.start:]
    theta, *_ = np.linalg.lstsq(Phi, target, rcond=None)
    P = np.linalg.pinv(Phi.T @ Phi)
    return _finish(structure, theta, P, u, y, 0, True, 'ls')


def sriv(u: ArrayLike, y: ArrayLike, structure: Structure, *, tol: float = 1e-8,
         max_iter: int = 50) -> Estimate:
    """Simplified refined instrumental variable estimate of ``structure``.

    Starts from least squares, then iterates: simulate the auxiliary model
    ``x_hat = B/A u``; prefilter y, u and x_hat by ``1/A`` (A stabilised if an
    iterate is unstable); solve the IV normal equations with ``x_hat*`` in place
    of ``y*`` in the instruments.  Stops when the relative parameter change is
    below ``tol``; after ``max_iter`` it returns the last estimate with a
    :class:`ConvergenceWarning`.

    Returns
    -------
    Estimate
        Parameters, covariance ``sigma2 [sum zhat* zhat*^T]^-1``, standard
        errors, residual variance, simulated output, R_T^2, YIC, iterations.

    Raises
    ------
    IdentificationError
        Bad data (see :func:`check_data`), or an unstable final estimate.
    """
    u, y = check_data(u, y, structure)
    s = structure
    Phi = _regressors(y, u, s)
    theta, *_ = np.linalg.lstsq(Phi, y[s.start:], rcond=None)
    converged = False
    it = 0
    Z = Phi
    for it in range(1, max_iter + 1):
        a, b = _split(theta, s)
        den = stabilise(np.r_[1.0, a])
        x_hat = scipy.signal.lfilter(_numerator(b, s.delay), den, u)
        y_f = scipy.signal.lfilter([1.0], den, y)
        u_f = scipy.signal.lfilter([1.0], den, u)
        x_f = scipy.signal.lfilter([1.0], den, x_hat)
        Phi_f = _regressors(y_f, u_f, s)
        Z = _regressors(x_f, u_f, s)               # instruments: x_hat* in place of y*
        try:
            new = np.linalg.solve(Z.T @ Phi_f, Z.T @ y_f[s.start:])
        except np.linalg.LinAlgError as exc:
            raise IdentificationError(f'structure {s}: the instrumental-variable equations are '
                                      'singular; the structure is probably too large') from exc
        change = np.linalg.norm(new - theta) / max(np.linalg.norm(new), 1e-300)
        theta = new
        if change < tol:
            converged = True
            break
    if not converged:
        warnings.warn(f'SRIV for structure {s} did not converge in {max_iter} iterations '
                      f'(last relative change {change:.2g} > {tol:g}); the estimate may be usable',
                      ConvergenceWarning, stacklevel=2)
    # Covariance from the final instruments: P = sigma2 [sum zhat* zhat*^T]^-1.
    P = np.linalg.pinv(Z.T @ Z)
    est = _finish(s, theta, P, u, y, it, converged, 'sriv')
    if not est.is_stable:
        raise IdentificationError(f'structure {s}: the estimate is unstable (poles '
                                  f'{np.round(np.roots(np.r_[1.0, est.a]), 4).tolist()}); '
                                  'try a lower order or more data')
    return est


@dataclass(frozen=True)
class SearchEntry:
    """One structure of a search: the estimate, or why there is none."""

    structure: Structure
    estimate: Estimate | None
    error: str = ''


def parse_range(text: str, name: str) -> range:
    """``'2'`` or an inclusive ``'lo:hi'``."""
    try:
        if ':' in text:
            lo, hi = (int(x) for x in text.split(':'))
        else:
            lo = hi = int(text)
    except ValueError as exc:
        raise ValueError(f'{name} must be an integer or a range lo:hi, found {text!r}') from exc
    if lo > hi:
        raise ValueError(f'{name} range {text!r} is empty: lo must be <= hi')
    return range(lo, hi + 1)


def search(u: ArrayLike, y: ArrayLike, ns: Iterable[int], nbs: Iterable[int],
           delays: Iterable[int], **kwargs) -> list[SearchEntry]:
    """Estimate every structure (CAPTAIN's ``rivid``) and rank by YIC, lower first.

    Structures that fail are kept at the end with the reason; unstable or
    delay-0 estimates are ranked but flagged (``controller_ready`` False).
    """
    entries = []
    for n, nb, d in itertools.product(ns, nbs, delays):
        s = Structure(n, nb, d)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter('ignore', ConvergenceWarning)
                entries.append(SearchEntry(s, sriv(u, y, s, **kwargs)))
        except IdentificationError as exc:
            entries.append(SearchEntry(s, None, str(exc)))
    ok = sorted((e for e in entries if e.estimate is not None), key=lambda e: e.estimate.yic)
    return ok + [e for e in entries if e.estimate is None]


def best_controller_ready(entries: list[SearchEntry]) -> Estimate | None:
    """The lowest-YIC estimate the PIP design can use, if any."""
    for e in entries:
        if e.estimate is not None and e.estimate.controller_ready:
            return e.estimate
    return None
