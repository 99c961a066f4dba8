"""Transfer-function model and NMSS form (paper eqs. 6-9, 14)."""

import numpy as np
import pytest
import scipy.signal

from pip_rover_control.tdc import TransferFunction, UncontrollableError, check_controllable, nmss
from pip_rover_control.tdc.model import ModelSimulator

RIGHT = TransferFunction(a=[-0.2507], b=[0.9572])


def test_sign_convention_is_eq7():
    # y_k = 0.2507 y_(k-1) + 0.9572 u_(k-1): the impulse response is b1 (-a1)^(k-1).
    y = RIGHT.simulate(np.r_[1.0, np.zeros(5)])
    np.testing.assert_allclose(y, [0, 0.9572, 0.9572 * 0.2507, 0.9572 * 0.2507 ** 2,
                                   0.9572 * 0.2507 ** 3, 0.9572 * 0.2507 ** 4], rtol=1e-12)


def test_analysis_closed_forms():
    assert RIGHT.dc_gain == pytest.approx(0.9572 / (1 - 0.2507), rel=1e-12)
    np.testing.assert_allclose(RIGHT.poles, [0.2507])
    assert RIGHT.is_stable
    assert not TransferFunction(a=[-1.2], b=[1.0]).is_stable
    tf = TransferFunction(a=[-1.5, 0.7], b=[0.5, 0.25], delay=3)
    assert (tf.n, tf.m) == (2, 4)
    np.testing.assert_allclose(tf.b_full, [0, 0, 0.5, 0.25])
    np.testing.assert_allclose(tf.zeros, [-0.5])
    np.testing.assert_allclose(np.sort(np.abs(tf.poles)), np.sqrt(0.7) * np.ones(2))


def test_simulate_matches_lfilter_and_stepper():
    rng = np.random.default_rng(1)
    tf = TransferFunction(a=[-1.2, 0.35], b=[0.4, -0.1], delay=2)
    u = rng.normal(size=200)
    ref = scipy.signal.lfilter([0, 0, 0.4, -0.1], [1, -1.2, 0.35], u)
    np.testing.assert_allclose(tf.simulate(u), ref, rtol=1e-12)
    sim = ModelSimulator(tf)
    ys = []
    for uk in u:
        ys.append(sim.y)
        sim.advance(uk)
    np.testing.assert_allclose(ys, ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize('kwargs, match', [
    (dict(a=[], b=[1.0]), 'a must have at least 1'),
    (dict(a=[0.1], b=[np.nan]), 'b must be finite'),
    (dict(a=[0.1], b=[0.0, 1.0]), 'first non-zero'),
    (dict(a=[0.1], b=[1.0], delay=0), 'delay must be >= 1'),
    (dict(a=[0.1], b=[1.0], sample_time_s=0), 'sample_time_s must be > 0'),
    (dict(a=[0.1], b=[1.0], y_unit='furlong'), 'y_unit must be one of'),
])
def test_model_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TransferFunction(**kwargs)


def test_nmss_first_order_matches_paper_structure():
    s = nmss(RIGHT)
    np.testing.assert_allclose(s.F, [[0.2507, 0], [-0.2507, 1]])
    np.testing.assert_allclose(s.g, [0.9572, -0.9572])
    np.testing.assert_allclose(s.d, [0, 1])
    np.testing.assert_allclose(s.h, [1, 0])


@pytest.mark.parametrize('a, b, delay', [([-1.2, 0.35], [0.4, -0.1], 2),
                                         ([-0.5], [1.0, 0.3, 0.2], 1),
                                         ([-0.9, 0.2, 0.05], [0.3], 3)])
def test_nmss_reproduces_the_difference_equation(a, b, delay):
    """Driving (8) with a random input and reference reproduces y = B/A u and z = sum(r - y)."""
    rng = np.random.default_rng(7)
    tf = TransferFunction(a=a, b=b, delay=delay)
    s = nmss(tf)
    assert s.size == tf.n + tf.m
    u = rng.normal(size=60)
    r = rng.normal(size=60)
    y_ref = tf.simulate(u)
    x = np.zeros(s.size)
    ys, zs = [], []
    u_prev = 0.0
    for k in range(60):
        x = s.F @ x + s.g * u_prev + s.d * r[k]
        ys.append(s.h @ x)
        zs.append(x[-1])
        u_prev = u[k]
    np.testing.assert_allclose(ys, y_ref, atol=1e-12)
    np.testing.assert_allclose(zs, np.cumsum(r - y_ref), atol=1e-10)


def test_uncontrollable_models_say_why():
    with pytest.raises(UncontrollableError, match='pole-zero cancellation'):
        check_controllable(TransferFunction(a=[-0.5], b=[1.0, -0.5]))
    with pytest.raises(UncontrollableError, match='z = 1'):
        check_controllable(TransferFunction(a=[-0.5], b=[1.0, -1.0]))
    with pytest.raises(UncontrollableError, match='share the root'):
        check_controllable(TransferFunction(a=[-0.5, 0.0], b=[1.0, 0.0]))
    check_controllable(RIGHT)
