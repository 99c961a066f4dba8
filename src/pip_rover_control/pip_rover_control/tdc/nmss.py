"""Non-minimal state space (NMSS) form, eqs. (8) and (9) of the paper.

The state is ``x_k = [y_k ... y_(k-n+1), u_(k-1) ... u_(k-m+1), z_k]^T`` with the
integral-of-error ``z_k = z_(k-1) + (r_k - y_k)``, and

    x_k = F x_(k-1) + g u_(k-1) + d r_k,    y_k = h x_k.

References
----------
C.J. Taylor, A. Chotai, P.C. Young, "State space control system design based on
non-minimal state-variable feedback: further generalisation and unification
results", Int. J. Control 73 (2000) 1329-1345.

A. Chotai, C.L. Wang, P.C. Young, "Conditions for arbitrary pole assignability
by input/output state-variable feedback", 1992: the NMSS model is controllable
if and only if A and B are coprime and B(1) != 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .model import TransferFunction


class UncontrollableError(ValueError):
    """The NMSS model is not controllable; the message says why."""


@dataclass(frozen=True)
class NMSS:
    """The NMSS matrices of a transfer-function model, eq. (8).

    Attributes
    ----------
    F : (N, N) ndarray
    g, d, h : (N,) ndarray
    n, m : int
        The state has ``N = n + m`` entries: n past outputs, m - 1 past inputs
        and the integral-of-error state.
    """

    F: NDArray[np.float64]
    g: NDArray[np.float64]
    d: NDArray[np.float64]
    h: NDArray[np.float64]
    n: int
    m: int

    @property
    def size(self) -> int:
        return self.n + self.m

    def state_labels(self) -> list[str]:
        """Human-readable names of the state entries, in order."""
        ys = ['y_k'] + [f'y_k-{i}' for i in range(1, self.n)]
        us = [f'u_k-{j}' for j in range(1, self.m)]
        return ys + us + ['z_k']


def nmss(model: TransferFunction) -> NMSS:
    """Build the NMSS form (8) of ``model`` for any {n, m, delta}.

    Examples
    --------
    >>> s = nmss(TransferFunction(a=[-0.2507], b=[0.9572]))
    >>> s.F.tolist(), s.g.tolist()
    ([[0.2507, 0.0], [-0.2507, 1.0]], [0.9572, -0.9572])
    """
    n, m = model.n, model.m
    a = model.a
    b = model.b_full                     # b1 ... bm, leading zeros included
    size = n + m
    F = np.zeros((size, size))
    g = np.zeros(size)
    # Row 0: y_k = -a1 y_(k-1) ... - an y_(k-n) + b2 u_(k-2) ... + bm u_(k-m)  (+ b1 u_(k-1) via g)
    F[0, :n] = -a
    F[0, n:n + m - 1] = b[1:]
    g[0] = b[0]
    # Shift registers for the past outputs.
    for i in range(1, n):
        F[i, i - 1] = 1.0
    # Past inputs: u_(k-1) enters through g, the rest shift.
    if m > 1:
        g[n] = 1.0
        for j in range(1, m - 1):
            F[n + j, n + j - 1] = 1.0
    # Integral of error: z_k = z_(k-1) + r_k - y_k.
    F[-1, :] = -F[0, :]
    F[-1, -1] = 1.0
    g[-1] = -g[0]
    d = np.zeros(size)
    d[-1] = 1.0
    h = np.zeros(size)
    h[0] = 1.0
    return NMSS(F=F, g=g, d=d, h=h, n=n, m=m)


def controllability_matrix(system: NMSS) -> NDArray[np.float64]:
    """``[g, F g, ..., F^(N-1) g]``."""
    cols = [system.g]
    for _ in range(system.size - 1):
        cols.append(system.F @ cols[-1])
    return np.column_stack(cols)


def check_controllable(model: TransferFunction, *, tol: float = 1e-8) -> NMSS:
    """Return the NMSS form of ``model``, or raise :class:`UncontrollableError` saying why.

    The test is the Chotai-Wang-Young condition: A and B coprime and
    ``B(1) != 0``.  Common roots are looked for with a relative tolerance
    ``sqrt(tol)``, and the PBH rank test is applied as well.
    """
    system = nmss(model)
    b = model.b_full
    b_at_1 = float(np.sum(b))
    if abs(b_at_1) <= tol * max(1.0, float(np.sum(np.abs(b)))):
        raise UncontrollableError(
            f'model is not controllable: B(1) = sum(b) = {b_at_1:.3g}, a zero at z = 1 cancels '
            'the integral-of-error state; expected sum(b) != 0')
    # Roots in z of z^n A(z^-1) and z^(m-1) B(z^-1)/z^-1 = b1 z^(m-1) + ... + bm.
    poles = np.roots(model.denominator)
    zeros = np.roots(np.trim_zeros(b, 'f')) if np.count_nonzero(b) else np.zeros(0)
    # A trailing zero in both a and b puts a shared root at z = 0; np.roots keeps it.
    for p in poles:
        for q in zeros:
            if abs(p - q) <= np.sqrt(tol) * max(1.0, abs(p)):
                raise UncontrollableError(
                    f'model is not controllable: A(z^-1) and B(z^-1) share the root z = '
                    f'{complex(p):.4g} (pole-zero cancellation); expected coprime A and B, '
                    'so lower the model order')
    # Safety net, the Popov-Belevitch-Hautus test: rank [lambda I - F, g] = N for
    # every eigenvalue of F (better conditioned than the Krylov matrix).
    eye = np.eye(system.size)
    for lam in np.linalg.eigvals(system.F):
        M = np.column_stack([lam * eye - system.F, system.g])
        s = np.linalg.svd(M, compute_uv=False)
        if s[-1] <= tol * max(1.0, s[0]):
            raise UncontrollableError(
                f'model is not controllable: the NMSS mode z = {complex(lam):.4g} cannot be '
                f'moved by u (PBH test); expected a controllable pair (F, g)')
    return system
