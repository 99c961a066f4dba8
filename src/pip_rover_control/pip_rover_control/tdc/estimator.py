"""A Kalman filter of a wheel's speed on its identified model and the commands it got.

Pure numpy/scipy (no rclpy).  The model ``A(z^-1) x = B(z^-1) u`` (:class:`.TransferFunction`)
in the state ``[x_k, x_(k-1), .., x_(k-n+1)]`` of its output history, the commands
entering as known inputs, a process noise of variance ``process_variance`` on ``x_k``'s
equation, and the reading ``y_k = x_k + v_k`` with ``v`` white of variance
``noise_variance``.  With ``bias``, a random-walk state ``d`` (variance
``bias_variance`` per sample) is added to the model's output, ``x_k = (B/A) u + d_k``:
the standard way to keep an estimate unbiased at steady state when the model's gain is
off, which costs it its smoothing at low frequency.

The gain is the steady state's, from the discrete algebraic Riccati equation
(``scipy.linalg.solve_discrete_are``); the filter is written here because the recursion
on a transfer function's output history with known inputs is a few lines that no
library offers in this form.

``bench/speed_estimate.py`` measures what it does for odometry: with the model exact, the
estimate integrates to a small fraction of the raw reading's drift; with the motor's gain
5 % off its model it drifts by metres, the biased estimate no better than the raw
reading.  So odometry integrates the raw speeds, and nothing in the graph runs this
filter.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from pip_rover_common import validate as v

from .model import TransferFunction


class SpeedKalman:
    """The steady-state filter (see the module docstring); speeds in the model's units."""

    def __init__(self, model: TransferFunction, noise_variance: float, process_variance: float,
                 *, bias: bool = False, bias_variance: float = 0.0) -> None:
        v.real_scalar('noise_variance', noise_variance, positive=True)
        v.real_scalar('process_variance', process_variance, nonnegative=True)
        v.real_scalar('bias_variance', bias_variance, nonnegative=True)
        self.num = [float(x) for x in model.numerator[1:]]        # b_1 .. (delay included)
        a = [float(x) for x in model.denominator[1:]]            # a_1 .. a_n
        n = len(a)
        size = n + int(bias)
        A = np.zeros((size, size))
        A[0, :n] = -np.asarray(a)
        A[1:n, :n - 1] = np.eye(n - 1)
        C = np.zeros((1, size))
        C[0, 0] = 1.0
        Q = np.zeros((size, size))
        Q[0, 0] = process_variance
        if bias:
            A[n, n] = 1.0
            C[0, n] = 1.0
            Q[n, n] = bias_variance
        R = np.array([[float(noise_variance)]])
        # The prior's covariance (the DARE of the dual system), then the gain.
        self.P_prior = scipy.linalg.solve_discrete_are(A.T, C.T, Q + 1e-15 * np.eye(size), R)
        self.K = (self.P_prior @ C.T / (C @ self.P_prior @ C.T + R)[0, 0]).ravel()
        self.A, self.C, self.n = A, C.ravel(), n
        self.s = np.zeros(size)
        self._u = [0.0] * len(self.num)                         # u_(k-1), u_(k-2), ...

    @property
    def estimate(self) -> float:
        """The speed the filter gives for the newest reading (model units)."""
        return float(self.C @ self.s)

    def step(self, y: float) -> float:
        """The reading ``y_k``: the estimate of the speed at sample k."""
        prior = self.A @ self.s
        prior[0] += sum(b * u for b, u in zip(self.num, self._u, strict=True))
        self.s = prior + self.K * (y - float(self.C @ prior))
        return self.estimate

    def command(self, u: float) -> None:
        """The command that answers the reading just taken."""
        if self._u:
            self._u = [float(u)] + self._u[:-1]

    def noise_dc_gain(self) -> float:
        """How much of a constant reading error reaches the estimate in steady state (1:
        all of it, as the raw reading; the part odometry integrates)."""
        size = self.s.size
        M = (np.eye(size) - np.outer(self.K, self.C)) @ self.A
        return float(self.C @ np.linalg.solve(np.eye(size) - M, self.K))
