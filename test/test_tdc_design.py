"""PIP design: the paper's gains (16), scipy's DARE, closed forms, pole assignment."""

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from pip_rover_control.tdc import (
    DesignError,
    TransferFunction,
    closed_loop_tf,
    gains_design,
    lq_design,
    matched_design,
    nmss,
    pole_design,
)

RIGHT = TransferFunction(a=[-0.2507], b=[0.9572])
LEFT = TransferFunction(a=[-0.25], b=[1.2639])


PAPER_CASES = [
    (RIGHT, [700, 1], 10, [0.2580, -0.0384]),     # paper section 7, eq. (16), right motor
    (LEFT, [50, 1], 1, [0.1957, -0.1036]),         # paper section 7, eq. (16), left motor
]


@pytest.mark.parametrize('model, q, r, k_paper', PAPER_CASES)
def test_paper_gains_eq16(model, q, r, k_paper):
    d = lq_design(model, q, r)
    np.testing.assert_allclose(np.round(d.k, 4), k_paper, atol=1e-12)
    assert d.dare_mismatch < 1e-9
    assert d.iterations > 1


def test_paper_settling_from_its_own_gains():
    # Computed from the gains (16) themselves: 104 and 28 samples to the 2 % band
    # (the paper's text says "about 40" for both).
    assert lq_design(RIGHT, [700, 1], 10).metrics.settling_samples == 104
    assert lq_design(LEFT, [50, 1], 1).metrics.settling_samples == 28


def _random_model(rng):
    n = int(rng.integers(1, 4))
    nb = int(rng.integers(1, 3))
    delay = int(rng.integers(1, 4))
    poles = rng.uniform(-0.9, 0.95, size=n)
    a = np.poly(poles)[1:]
    b = rng.uniform(0.2, 1.5, size=nb) * rng.choice([-1, 1])
    b[0] = abs(b[0]) + 0.1
    return TransferFunction(a=a, b=b, delay=delay)


@pytest.mark.parametrize('seed', range(12))
def test_lq_matches_scipy_dare_on_random_models(seed):
    rng = np.random.default_rng(seed)
    model = _random_model(rng)
    N = model.n + model.m
    q = rng.uniform(0.1, 10, size=N)
    r = float(rng.uniform(0.1, 10))
    d = lq_design(model, q, r)
    s = nmss(model)
    P = scipy.linalg.solve_discrete_are(s.F, s.g[:, None], np.diag(q), np.array([[r]]))
    k_dare = (s.g @ P @ s.F) / (s.g @ P @ s.g + r)
    np.testing.assert_allclose(d.k, k_dare, rtol=1e-6, atol=1e-9)
    assert np.all(np.abs(d.closed_loop_poles) < 1)


def test_lq_accepts_full_symmetric_q_and_checks_it():
    Q = np.array([[700.0, 5.0], [5.0, 1.0]])
    d = lq_design(RIGHT, Q, 10)
    s = nmss(RIGHT)
    P = scipy.linalg.solve_discrete_are(s.F, s.g[:, None], Q, np.array([[10.0]]))
    np.testing.assert_allclose(d.k, (s.g @ P @ s.F) / (s.g @ P @ s.g + 10), rtol=1e-7)
    with pytest.raises(ValueError, match='symmetric'):
        lq_design(RIGHT, [[1, 2], [0, 1]], 1)
    with pytest.raises(ValueError, match='positive semi-definite'):
        lq_design(RIGHT, [[1, 2], [2, 1]], 1)
    with pytest.raises(ValueError, match='2x2'):
        lq_design(RIGHT, np.eye(3), 1)
    with pytest.raises(ValueError, match='q must have 2 entries'):
        lq_design(RIGHT, [1, 2, 3], 1)
    with pytest.raises(ValueError, match='r must be > 0'):
        lq_design(RIGHT, [1, 1], 0)
    with pytest.raises(ValueError, match='must be finite'):
        lq_design(RIGHT, [1, np.inf], 1)


def test_lq_reports_non_convergence():
    with pytest.raises(DesignError, match='did not converge'):
        lq_design(RIGHT, [700, 1], 10, max_iter=3)


@pytest.mark.parametrize('p1, p2', [(0.5, 0.5), (0.8, 0.2), (0.0, 0.0), (0.9, -0.3)])
def test_pole_assignment_first_order_closed_form(p1, p2):
    # For n = m = 1: det(F - g k) = -(a1 + b1 f0), tr = 1 - a1 - b1 (f0 + k_I), so
    # f0 = -(p1 p2 + a1)/b1 and k_I = (1 - p1)(1 - p2)/b1.
    a1, b1 = -0.2507, 0.9572
    d = pole_design(RIGHT, [p1, p2])
    np.testing.assert_allclose(d.k, [-(p1 * p2 + a1) / b1, -(1 - p1) * (1 - p2) / b1],
                               rtol=1e-10, atol=1e-12)


def test_step_metrics_closed_forms():
    # Deadbeat (both poles at 0): y_k = r_(k-1), settled at k = 1.
    d = pole_design(RIGHT, [0.0, 0.0])
    assert d.metrics.settling_samples == 1
    assert d.metrics.overshoot == pytest.approx(0.0, abs=1e-12)
    # Poles (p, 0): y_k = 1 - p^k, so k_s = ceil(log 0.02 / log p) and no overshoot.
    p = 0.9
    d = pole_design(RIGHT, [p, 0.0])
    assert d.metrics.settling_samples == int(np.ceil(np.log(0.02) / np.log(p)))
    np.testing.assert_allclose(d.metrics.y[:20], 1 - p ** np.arange(20), atol=1e-10)
    # Peak control of (p, 0): u settles at 1/dc_gain from below.
    assert d.metrics.peak_control == pytest.approx(1 / RIGHT.dc_gain, rel=1e-6)


@pytest.mark.parametrize('poles', [
    [0.5, 0.5, 0.5, 0.5],
    [0.7, 0.7, 0.2 + 0.3j, 0.2 - 0.3j],
    [0.6, 0.6, 0.6, 0.1],
])
def test_pole_assignment_repeated_poles_high_order(poles):
    model = TransferFunction(a=[-1.5, 0.7], b=[0.5, 0.3], delay=2)   # n = 2, m = 3 -> N = 5
    with pytest.raises(ValueError, match='n \\+ m = 5'):
        pole_design(model, poles)
    model = TransferFunction(a=[-1.5, 0.7], b=[0.5, 0.3], delay=1)   # n = 2, m = 2 -> N = 4
    d = pole_design(model, poles)
    s = nmss(model)
    # Characteristic polynomials agree (eigenvalues of repeated poles are ill-conditioned).
    np.testing.assert_allclose(np.poly(s.F - np.outer(s.g, d.k)), np.real(np.poly(poles)),
                               atol=1e-9)
    np.testing.assert_allclose(np.sort_complex(d.closed_loop_poles), np.sort_complex(poles),
                               atol=2e-4)


def test_pole_assignment_rejects_bad_poles():
    with pytest.raises(ValueError, match='inside the unit circle'):
        pole_design(RIGHT, [1.2, 0.1])
    with pytest.raises(ValueError, match='conjugate pairs'):
        pole_design(RIGHT, [0.2 + 0.1j, 0.3])
    with pytest.raises(ValueError, match='finite'):
        pole_design(RIGHT, [np.nan, 0.3])


def test_explicit_gains_and_unstable_result():
    d = gains_design(RIGHT, [0.2580, -0.0384])
    assert d.metrics.settling_samples == 105
    assert d.k_i == pytest.approx(0.0384)
    np.testing.assert_allclose(d.f, [0.2580])
    np.testing.assert_allclose(d.g_poly, [1.0])
    with pytest.raises(DesignError, match='unstable'):
        gains_design(RIGHT, [0.2580, 3.0])
    with pytest.raises(ValueError, match='gains must have 2 entries'):
        gains_design(RIGHT, [0.2580])


def test_polynomials_eq11_for_higher_order():
    model = TransferFunction(a=[-1.5, 0.7], b=[0.5, 0.3], delay=1)
    d = lq_design(model, [1, 1, 1, 0.1], 1)
    np.testing.assert_allclose(d.f, d.k[:2])
    np.testing.assert_allclose(d.g_poly, [1.0, d.k[2]])
    assert d.k_i == pytest.approx(-d.k[3])


def test_matched_design_equalises_the_transient():
    left = lq_design(LEFT, [50, 1], 1)
    right = matched_design(left, RIGHT)
    np.testing.assert_allclose(np.sort_complex(right.closed_loop_poles),
                               np.sort_complex(left.closed_loop_poles), atol=1e-9)
    # First-order, one-sample delay: same poles and unit DC gain give the same step response.
    np.testing.assert_allclose(right.metrics.y[:200], left.metrics.y[:200], atol=1e-9)
    assert right.metrics.settling_samples == left.metrics.settling_samples == 28


@pytest.mark.parametrize('model, q, r, k_paper', PAPER_CASES)
def test_closed_loop_tf_first_order_closed_form(model, q, r, k_paper):
    """Reference to speed of the first-order PIP loop, worked by hand: from
    (1 - z^-1) A y = b z^-1 (1 - z^-1) u and u = -f0 y + k_I z,
    y/r = b k_I z^-1 / [(1 - z^-1)(1 + a z^-1) + b f0 z^-1 (1 - z^-1) + b k_I z^-1]."""
    d = lq_design(model, q, r)
    num, den = closed_loop_tf(d)
    a, b, f0, ki = model.a[0], model.b[0], d.k[0], d.k_i
    want_den = np.convolve([1, -1], [1, a]) + b * f0 * np.array([0, 1, -1]) + b * ki * np.array([0, 1, 0])
    np.testing.assert_allclose(den, want_den, atol=1e-12)
    np.testing.assert_allclose(num, [0.0, b * ki, 0.0], atol=1e-12)
    # The same loop as the design's own step response, and poles, and DC gain 1.
    step = scipy.signal.lfilter(num, den, np.ones(d.metrics.y.size))
    np.testing.assert_allclose(step, d.metrics.y, atol=1e-10)
    np.testing.assert_allclose(np.sort_complex(np.roots(den)), d.closed_loop_poles, atol=1e-9)
    assert np.sum(num) / np.sum(den) == pytest.approx(1.0)


def test_monte_carlo_poles_follow_the_closed_form_of_each_drawn_model():
    """For a first-order model y+ = -a y + b u with the gains
    k = [f0, -kI] kept, the closed loop's poles are the roots of
    z^2 - (1 - a - b (f0 + kI)) z + (-a - b f0) (from F - g k of the NMSS). Every draw's
    poles, and so the spread reported, must be those of its own (a, b)."""
    from pip_rover_control.tdc.uncertainty import monte_carlo
    model = TransferFunction(a=[-0.25], b=[1.2639])
    d = pole_design(model, [0.6, 0.6])
    f0, ki = d.k[0], d.k_i
    cov = np.array([[0.02 ** 2, 0.3 * 0.02 * 0.05], [0.3 * 0.02 * 0.05, 0.05 ** 2]])
    mc = monte_carlo(d, cov, 2000, seed=3)
    # The draws follow the covariance (2000 draws: within 10 %).
    np.testing.assert_allclose(np.cov(mc.draws.T), cov, rtol=0.1, atol=1e-5)
    closed = []
    for (a, b), poles in zip(mc.draws, mc.poles, strict=True):
        roots = np.roots([1.0, -(1.0 - a - b * (f0 + ki)), -a - b * f0])
        roots = roots[np.argsort(np.abs(roots), kind='stable')]
        np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(roots), atol=1e-9)
        closed.append(np.abs(roots))
    closed = np.array(closed)
    radius = np.max(closed, axis=1)
    assert np.array_equal(mc.stable, radius < 1.0)
    s = mc.summary()
    np.testing.assert_allclose(s['spectral_radius_p5_p50_p95'],
                               np.percentile(radius, [5, 50, 95]), rtol=1e-12)
    # Around the nominal double pole at 0.6 the spread is real: a 0.02 / 0.05 s.d. moves it.
    lo, mid, hi = s['spectral_radius_p5_p50_p95']
    assert lo < 0.6 < hi and abs(mid - 0.6) < 0.05


def test_monte_carlo_step_responses_agree_with_step_metrics():
    """The envelope's responses (lfilter on the closed loop's transfer function) are the
    same responses step_metrics simulates, draw by draw."""
    from pip_rover_control.tdc import step_metrics
    from pip_rover_control.tdc.design import closed_loop_matrix  # noqa: F401 - the same loop
    from pip_rover_control.tdc.nmss import nmss
    from pip_rover_control.tdc.uncertainty import monte_carlo
    d = lq_design(TransferFunction(a=[-0.2507], b=[0.9572]), [700, 1], 10)
    mc = monte_carlo(d, np.diag([0.001, 0.0013]) ** 2, 20, seed=1)
    for (a, b), y in zip(mc.draws, mc.y, strict=True):
        ref = step_metrics(nmss(TransferFunction(a=[a], b=[b])), d.k).y
        n = min(ref.size, y.size)
        np.testing.assert_allclose(y[:n], ref[:n], atol=1e-9)
