"""PIP control design: LQ (eqs. 12-13), pole assignment and explicit gains.

The gain vector is in the paper's order and sign::

    k = [f0 ... f_(n-1), g1 ... g_(m-1), -k_I],   u_k = -k x_k      (eq. 10)

and the result carries the F(z^-1) and G(z^-1) polynomials of eq. (11), the
closed-loop poles and step-response metrics.

Why hand-written: scipy has the DARE solver (used here as a cross-check) but
nothing builds the NMSS form or iterates eq. (13) with the paper's stopping
rule; ``scipy.signal.place_poles`` cannot repeat a pole more often than
rank(g) = 1, so single-input pole assignment uses Ackermann's formula.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.linalg
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from pip_rover_common import validate as v

from .model import TransferFunction
from .nmss import NMSS, check_controllable, controllability_matrix, nmss


class DesignError(ValueError):
    """A PIP design that cannot be made or whose result is unusable."""


@dataclass(frozen=True)
class StepMetrics:
    """Closed-loop unit-step response of the NMSS/PIP loop.

    Attributes
    ----------
    settling_samples : int
        First sample k (the step is applied at k = 0) from which ``|y - 1| <= band``
        for good.
    overshoot : float
        ``max(y) - 1`` as a fraction of the step, 0 when there is none.
    peak_control : float
        ``max |u_k|`` per unit step.
    band : float
        The settling band (0.02 for 2 %).
    y, u : ndarray
        The simulated response.
    """

    settling_samples: int
    overshoot: float
    peak_control: float
    band: float
    y: NDArray[np.float64]
    u: NDArray[np.float64]


@dataclass(frozen=True)
class PIPDesign:
    """A PIP design: the gains with their diagnostics.

    Attributes
    ----------
    model : TransferFunction
    method : str
        ``'lq'``, ``'poles'`` or ``'gains'``.
    k : ndarray
        ``[f0 ... f_(n-1), g1 ... g_(m-1), -k_I]``.
    closed_loop_poles : ndarray
        Eigenvalues of ``F - g k``, sorted.
    metrics : StepMetrics
    iterations : int
        Riccati iterations (LQ only, else 0).
    P : ndarray or None
        Steady-state Riccati matrix (LQ only).
    dare_mismatch : float
        ``max |k - k_DARE|`` against ``scipy.linalg.solve_discrete_are`` (LQ only, else nan).
    """

    model: TransferFunction
    method: str
    k: NDArray[np.float64]
    closed_loop_poles: NDArray[np.complex128]
    metrics: StepMetrics
    iterations: int = 0
    P: NDArray[np.float64] | None = None
    dare_mismatch: float = float('nan')

    @property
    def f(self) -> NDArray[np.float64]:
        """F(z^-1) = f0 + f1 z^-1 + ... (eq. 11), output feedback."""
        return self.k[:self.model.n].copy()

    @property
    def g_poly(self) -> NDArray[np.float64]:
        """G(z^-1) = 1 + g1 z^-1 + ... (eq. 11), input feedback; leading 1 included."""
        return np.concatenate([[1.0], self.k[self.model.n:-1]])

    @property
    def k_i(self) -> float:
        """Integral gain k_I (the last gain entry is -k_I)."""
        return float(-self.k[-1])


def gain_vector_check(model: TransferFunction, k: ArrayLike) -> NDArray[np.float64]:
    """Validate a gain vector's length and finiteness against ``model``."""
    return v.real_vector('gains', k, length=model.n + model.m)


def closed_loop_matrix(system: NMSS, k: NDArray[np.float64]) -> NDArray[np.float64]:
    """``F - g k``: the closed-loop NMSS transition matrix."""
    return system.F - np.outer(system.g, k)


def closed_loop_tf(design: PIPDesign) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The PIP loop from reference to output, ``y = N(z^-1)/D(z^-1) r``, as ``(N, D)``.

    The loop ``x_k = (F - g k) x_(k-1) + d r_k``, ``y_k = h x_k`` in the state
    ``x_(k-1)``, converted by ``scipy.signal.ss2tf``; ``D[0] = 1``.  Its DC gain is
    1 (the integral action), and its unit-step response is :attr:`StepMetrics.y`.
    The actuator limits are not in it: it is the loop as designed.
    """
    system = nmss(design.model)
    A = closed_loop_matrix(system, design.k)
    num, den = scipy.signal.ss2tf(A, system.d[:, None], (system.h @ A)[None, :],
                                  np.array([[system.h @ system.d]]))
    num = np.asarray(num, dtype=float).ravel()
    den = np.asarray(den, dtype=float).ravel()
    return num / den[0], den / den[0]


def step_metrics(system: NMSS, k: NDArray[np.float64], *, band: float = 0.02,
                 max_samples: int = 20000) -> StepMetrics:
    """Simulate the closed loop for a unit step and measure it.

    The step ``r_k = 1`` starts at k = 0 from rest; ``x_k = (F - g k) x_(k-1) + d r_k``
    and ``u_k = -k x_k``.  The run is long enough for the slowest pole to decay
    far below ``band``.
    """
    A = closed_loop_matrix(system, k)
    rho = float(np.max(np.abs(np.linalg.eigvals(A))))
    if rho >= 1.0:
        raise DesignError(f'closed loop is unstable: spectral radius {rho:.6g}, expected < 1')
    # Samples for rho^N to fall to band/1000, with margin for repeated poles.
    need = 50 if rho < 1e-3 else int(np.ceil(np.log(band * 1e-3) / np.log(rho))) * 2 + 50
    N = int(min(max(need, 100), max_samples))
    x = np.zeros(system.size)
    y = np.empty(N)
    u = np.empty(N)
    for i in range(N):
        x = A @ x + system.d
        y[i] = system.h @ x
        u[i] = -k @ x
    outside = np.nonzero(np.abs(y - 1.0) > band)[0]
    settle = int(outside[-1] + 1) if outside.size else 0
    overshoot = max(0.0, float(np.max(y) - 1.0))
    return StepMetrics(settling_samples=settle, overshoot=overshoot,
                       peak_control=float(np.max(np.abs(u))), band=band, y=y, u=u)


def _finish(model: TransferFunction, system: NMSS, k: NDArray[np.float64], method: str,
            **extra) -> PIPDesign:
    poles = np.sort_complex(np.linalg.eigvals(closed_loop_matrix(system, k)))
    radius = float(np.max(np.abs(poles)))
    if radius >= 1.0:
        raise DesignError(f'the design is unstable: closed-loop pole of modulus {radius:.6g}, '
                          'expected all < 1')
    return PIPDesign(model=model, method=method, k=k, closed_loop_poles=poles,
                     metrics=step_metrics(system, k), **extra)


def weight_matrix(model: TransferFunction, q: ArrayLike) -> NDArray[np.float64]:
    """Build Q from a diagonal ``[q_y..., q_u..., q_z]`` or check a full matrix."""
    size = model.n + model.m
    arr = np.asarray(q, dtype=float)
    if arr.ndim <= 1:
        diag = v.real_vector('q', arr, length=size)
        if np.any(diag < 0):
            raise ValueError(f'q must be >= 0 on the diagonal of Q, found {diag.tolist()}')
        return np.diag(diag)
    return v.symmetric_psd('Q', arr, size)


def lq_design(model: TransferFunction, q: ArrayLike, r: float, *, tol: float = 1e-12,
              max_iter: int = 100000) -> PIPDesign:
    """Optimal LQ PIP design by the Riccati recursion of eq. (13).

    Parameters
    ----------
    model : TransferFunction
    q : array_like
        Diagonal of Q, ``[q1 ... q_(n+m)]`` (eq. 12), or a full symmetric PSD matrix.
    r : float
        Input weight R > 0.
    tol : float
        Stop when ``max |P_(i) - P_(i+1)| <= tol * max(1, max |P|)``.
    max_iter : int
        Iteration limit; not converging by then raises :class:`DesignError`.

    Returns
    -------
    PIPDesign
        With ``iterations``, ``P`` and ``dare_mismatch`` against
        ``scipy.linalg.solve_discrete_are``.

    References
    ----------
    Eq. (13) of the paper; Astrom and Wittenmark, Computer Controlled Systems.

    Examples
    --------
    The paper's right motor, section 7, gains (16):

    >>> d = lq_design(TransferFunction(a=[-0.2507], b=[0.9572]), q=[700, 1], r=10)
    >>> np.round(d.k, 4).tolist()
    [0.258, -0.0384]
    """
    R = v.real_scalar('r', r, positive=True)
    system = check_controllable(model)
    Q = weight_matrix(model, q)
    F, g = system.F, system.g
    P = Q.copy()
    FT, g_col = F.T, g[:, None]
    # An overflow is caught below: P stays finite while the recursion runs, so a step that
    # is not finite is a P_next that is not.
    with np.errstate(all='ignore'):
        for it in range(1, v.integer('max_iter', max_iter, minimum=1) + 1):
            Pg = P @ g
            k = (g @ P @ F) / (g @ Pg + R)                   # eq. (13), first line
            P_next = FT @ P @ (F - g_col * k) + Q            # eq. (13), second line
            P_next = 0.5 * (P_next + P_next.T)
            step = float(np.abs(P_next - P).max())
            if not math.isfinite(step):
                raise DesignError('the Riccati recursion diverged (P overflowed a double); '
                                  'check that the weighting on the integral state q_z is > 0, '
                                  'and that Q and R are not far apart in scale (only their '
                                  'ratio matters)')
            P = P_next
            if step <= tol * max(1.0, float(np.abs(P).max())):
                break
        else:
            raise DesignError(f'the Riccati recursion did not converge in {max_iter} '
                              f'iterations (last change {step:.3g}, expected <= {tol:g} '
                              'relative)')
    k = (g @ P @ F) / (g @ P @ g + R)
    mismatch = float('nan')
    try:
        # scipy's own warnings on an ill-conditioned pencil are not the user's: the
        # outcome is reported once, below.
        with warnings.catch_warnings(), np.errstate(all='ignore'):
            warnings.simplefilter('ignore', RuntimeWarning)
            P_dare = scipy.linalg.solve_discrete_are(F, g[:, None], Q, np.array([[R]]))
            k_dare = (g @ P_dare @ F) / (g @ P_dare @ g + R)
        mismatch = float(np.max(np.abs(k - k_dare)))
        if not math.isfinite(mismatch):
            raise ValueError('not finite')
    except (np.linalg.LinAlgError, ValueError):
        warnings.warn('scipy.linalg.solve_discrete_are failed; the recursion result is '
                      'not cross-checked', RuntimeWarning, stacklevel=2)
    return _finish(model, system, k, 'lq', iterations=it, P=P, dare_mismatch=mismatch)


def pole_design(model: TransferFunction, poles: Sequence[complex]) -> PIPDesign:
    """PIP gains that place the n + m closed-loop NMSS poles at ``poles``.

    Repeated poles are allowed.  Complex poles must come in conjugate pairs.
    Uses Ackermann's formula ``k = e_N^T C^-1 phi(F)``, with ``C^T w = e_N``
    solved rather than inverted.

    Examples
    --------
    >>> d = pole_design(TransferFunction(a=[-0.2507], b=[0.9572]), [0.5, 0.5])
    >>> np.round(d.closed_loop_poles.real, 6).tolist()
    [0.5, 0.5]
    """
    system = check_controllable(model)
    size = system.size
    p = np.asarray(poles, dtype=complex).ravel()
    if p.size != size:
        raise ValueError(f'poles must have n + m = {size} entries, found {p.size}')
    if not np.all(np.isfinite(p)):
        raise ValueError(f'poles must be finite, found {p.tolist()}')
    if np.any(np.abs(p) >= 1.0):
        bad = p[np.abs(p) >= 1.0]
        raise ValueError(f'requested poles must lie inside the unit circle, found |p| = '
                         f'{np.abs(bad).round(6).tolist()} for {bad.tolist()}')
    if not np.allclose(np.sort_complex(p), np.sort_complex(p.conj()), atol=1e-9):
        raise ValueError(f'complex poles must come in conjugate pairs, found {p.tolist()}')
    coeffs = np.real(np.poly(p))             # characteristic polynomial, highest power first
    phi = np.zeros((size, size))
    for c in coeffs:                          # Horner: phi(F) = F^N + c1 F^(N-1) + ... + cN I
        phi = phi @ system.F + c * np.eye(size)
    C = controllability_matrix(system)
    e_last = np.zeros(size)
    e_last[-1] = 1.0
    w = np.linalg.solve(C.T, e_last)
    k = w @ phi
    return _finish(model, system, k, 'poles')


def gains_design(model: TransferFunction, k: ArrayLike) -> PIPDesign:
    """Wrap explicit gains ``[f0 ... , g1 ..., -k_I]`` with their diagnostics.

    >>> d = gains_design(TransferFunction(a=[-0.2507], b=[0.9572]), [0.2580, -0.0384])
    >>> d.metrics.settling_samples
    105
    """
    system = check_controllable(model)
    return _finish(model, system, gain_vector_check(model, k).copy(), 'gains')


def matched_design(reference: PIPDesign, other: TransferFunction) -> PIPDesign:
    """Design ``other`` so that its closed-loop poles equal ``reference``'s.

    For first-order wheels (no finite zeros, one-sample delay) both loops then
    answer a reference with the same transient, which removes the heading
    error that mismatched wheel dynamics cause in a turn.  With finite zeros
    the transients differ by those zeros.
    """
    if other.n + other.m != reference.model.n + reference.model.m:
        raise ValueError('matched design needs the same NMSS size n + m, found '
                         f'{other.n + other.m} and {reference.model.n + reference.model.m}')
    return pole_design(other, reference.closed_loop_poles)
