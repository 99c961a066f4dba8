"""Monte Carlo analysis of a PIP design under model uncertainty (numpy/scipy only).

What CAPTAIN users do after ``pipopt``: draw plant models from the identified model's
parameter covariance (SRIV's ``sigma^2 [sum x* x*^T]^-1``), keep the gains designed on
the nominal model, and look at the spread of the closed loop: its poles, 2 % settling,
overshoot and the envelope of the step responses. Written here because no Python
library runs a PIP/NMSS loop; the draws come from numpy's multivariate normal and the
step responses from ``scipy.signal.lfilter`` on the closed loop's transfer function.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from pip_rover_common import validate as v

from .design import DesignError, PIPDesign, closed_loop_matrix, step_metrics
from .model import TransferFunction
from .nmss import nmss


@dataclass(frozen=True)
class MonteCarlo:
    """The closed loop of ``design.k`` on ``runs`` drawn models.

    ``draws``: one row ``[a1 .. an, b_delta ..]`` per run. ``poles``: each run's
    closed-loop poles sorted by modulus (NaN where the draw is not a model, e.g.
    a leading b of 0). ``stable``: all poles inside the unit circle. Settling
    (samples to stay within 2 %) and overshoot (fraction of the step) are NaN for
    runs that are not stable. ``t`` and ``y``: the step responses over a common
    horizon, for the envelope.
    """

    design: PIPDesign
    covariance: NDArray[np.float64]
    seed: int
    draws: NDArray[np.float64]
    poles: NDArray[np.complex128]
    stable: NDArray[np.bool_]
    settling_samples: NDArray[np.float64]
    overshoot: NDArray[np.float64]
    y: NDArray[np.float64]

    @property
    def runs(self) -> int:
        return int(self.draws.shape[0])

    def percentiles(self, values: NDArray, qs=(5, 50, 95)) -> list[float | None]:
        finite = values[np.isfinite(values)]
        return [float(np.percentile(finite, q)) if finite.size else None for q in qs]

    def summary(self) -> dict:
        """Plain data: counts and the 5/50/95 % points of each figure."""
        mod = np.abs(self.poles)
        return {
            'runs': self.runs, 'seed': self.seed, 'stable': int(self.stable.sum()),
            'pole_modulus_p5_p50_p95': [self.percentiles(mod[:, i]) for i in range(mod.shape[1])],
            'spectral_radius_p5_p50_p95': self.percentiles(np.max(mod, axis=1)),
            'settling_samples_p5_p50_p95': self.percentiles(self.settling_samples),
            'overshoot_p5_p50_p95': self.percentiles(self.overshoot),
            'nominal': {'settling_samples': self.design.metrics.settling_samples,
                        'overshoot': self.design.metrics.overshoot,
                        'poles_modulus': np.abs(self.design.closed_loop_poles).tolist()},
        }


def parameter_covariance(model: TransferFunction, covariance: ArrayLike) -> NDArray[np.float64]:
    """``covariance`` checked for ``[a.., b..]`` of ``model``: square, symmetric, PSD."""
    size = model.a.size + model.b.size
    return v.symmetric_psd('covariance', covariance, size)


def monte_carlo(design: PIPDesign, covariance: ArrayLike, runs: int, *, seed: int = 0,
                horizon: int | None = None) -> MonteCarlo:
    """Draw ``runs`` models ``[a, b] ~ N([a0, b0], covariance)`` and close each with the
    nominal design's gains.

    ``horizon``: samples of each step response (default four times the nominal 2 %
    settling, at least 200).
    """
    model = design.model
    cov = parameter_covariance(model, covariance)
    runs = v.integer('runs', runs, minimum=1)
    rng = np.random.default_rng(v.integer('seed', seed, minimum=0))
    theta0 = np.concatenate([model.a, model.b])
    draws = rng.multivariate_normal(theta0, cov, size=runs, method='eigh')
    horizon = horizon or max(200, 4 * design.metrics.settling_samples)
    n_states = design.k.size
    poles = np.full((runs, n_states), np.nan, complex)
    stable = np.zeros(runs, bool)
    settle = np.full(runs, np.nan)
    over = np.full(runs, np.nan)
    y = np.full((runs, horizon), np.nan)
    step = np.ones(horizon)
    na = model.a.size
    for i, theta in enumerate(draws):
        try:
            drawn = TransferFunction(a=theta[:na], b=theta[na:], delay=model.delay,
                                     sample_time_s=model.sample_time_s, y_unit=model.y_unit)
        except ValueError:
            continue                       # not a model (a leading b of 0): counted unstable
        system = nmss(drawn)
        A = closed_loop_matrix(system, design.k)
        p = np.linalg.eigvals(A)
        poles[i] = p[np.argsort(np.abs(p), kind='stable')]
        if np.max(np.abs(p)) >= 1.0:
            continue
        stable[i] = True
        try:
            metrics = step_metrics(system, design.k)
        except DesignError:
            continue
        settle[i], over[i] = metrics.settling_samples, metrics.overshoot
        # x_k = A x_(k-1) + d r_k, y_k = h x_k (step_metrics' recursion): with s_k = x_(k-1),
        # s_(k+1) = A s_k + d r_k and y_k = h A s_k + h d r_k.
        num, den = scipy.signal.ss2tf(A, system.d[:, None], (system.h @ A)[None, :],
                                      np.array([[system.h @ system.d]]))
        y[i] = scipy.signal.lfilter(num[0], den, step)
    return MonteCarlo(design=design, covariance=cov, seed=seed, draws=draws, poles=poles,
                      stable=stable, settling_samples=settle, overshoot=over, y=y)
