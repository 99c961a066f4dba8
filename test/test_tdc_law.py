"""The incremental PIP law (eq. 17): equivalence, servo, anti-windup, bad samples, switching."""

import numpy as np
import pytest

from pip_rover_control.tdc import ActuatorLimits, PIPLaw, TransferFunction, lq_design, nmss
from pip_rover_control.tdc.model import ModelSimulator

RIGHT = TransferFunction(a=[-0.2507], b=[0.9572])
WIDE = ActuatorLimits(-1e9, 1e9)


def run(model, law, r, *, stall=None):
    plant = ModelSimulator(model)
    y = np.zeros(len(r))
    u = np.zeros(len(r))
    for k, rk in enumerate(r):
        y[k] = plant.y
        u[k] = law.step(y[k], rk).u
        plant.advance(u[k])
    return y, u


def test_eq17_first_order_by_hand():
    law = PIPLaw([0.2580, -0.0384], 1, limits=WIDE)
    out = law.step(2.0, 10.0)          # first sample: at rest at y = 2
    assert out.u == pytest.approx(0.0384 * 8.0)
    out2 = law.step(3.0, 10.0)         # u_k = u_(k-1) + k_I (r - y) - k_p (y_k - y_(k-1))
    assert out2.u == pytest.approx(0.0384 * 8.0 + 0.0384 * 7.0 - 0.2580 * 1.0)


@pytest.mark.parametrize('a, b, delay', [([-0.2507], [0.9572], 1),
                                         ([-1.5, 0.7], [0.5, 0.3], 1),
                                         ([-0.9, 0.2], [0.4, 0.2], 3)])
def test_incremental_law_equals_state_feedback(a, b, delay):
    """Without saturation, eq. (17) generalised reproduces u_k = -k x_k of the NMSS loop."""
    model = TransferFunction(a=a, b=b, delay=delay)
    d = lq_design(model, np.ones(model.n + model.m), 1.0)
    r = np.concatenate([np.ones(40), 2.5 * np.ones(40), -np.ones(40)])
    y, u = run(model, PIPLaw(d.k, model.n, limits=WIDE), r)
    s = nmss(model)
    A = s.F - np.outer(s.g, d.k)
    x = np.zeros(s.size)
    y_sv, u_sv = [], []
    for rk in r:
        x = A @ x + s.d * rk
        y_sv.append(s.h @ x)
        u_sv.append(-d.k @ x)
    np.testing.assert_allclose(y, y_sv, atol=1e-9)
    np.testing.assert_allclose(u, u_sv, atol=1e-9)


@pytest.mark.parametrize('q, r', [([700, 1], 10), ([1, 1], 1), ([50, 5], 0.5)])
def test_type1_servo_zero_steady_state_error(q, r):
    d = lq_design(RIGHT, q, r)
    y, _ = run(RIGHT, PIPLaw(d.k, 1), np.full(600, 40.0))
    assert abs(y[-1] - 40.0) < 1e-6


def test_anti_windup_after_long_saturation():
    """Ask for 80 rpm with the drive capped at 50 % (63.9 rpm at most) for 300 samples, then 40.

    Stated bound: with the clipped input fed back, the drop to 40 rpm undershoots by
    less than 0.1 % and settles to the 2 % band within the design's own step settling
    time (104 samples for this design).  A plain integrator (no anti-windup) holds
    the drive saturated and needs more than twice as long.
    """
    d = lq_design(RIGHT, [700, 1], 10)
    lim = ActuatorLimits(0.0, 50.0)
    r = np.r_[np.full(300, 80.0), np.full(400, 40.0)]
    law = PIPLaw(d.k, 1, limits=lim)
    y, u = run(RIGHT, law, r)
    assert np.all(u <= 50.0) and np.all(u >= 0.0)
    assert u[299] == 50.0
    post = y[300:]
    settle = np.nonzero(np.abs(post - 40.0) > 0.02 * 40.0)[0][-1] + 1
    assert settle <= d.metrics.settling_samples
    assert 40.0 - post.min() < 0.001 * 40.0

    # The same loop with a naive integral state winds up.
    z = 0.0
    plant = ModelSimulator(RIGHT)
    yw = []
    for rk in r:
        yk = plant.y
        z += rk - yk
        plant.advance(lim.clip(-d.k[0] * yk - d.k[1] * z))
        yw.append(yk)
    post_w = np.array(yw[300:])
    settle_w = np.nonzero(np.abs(post_w - 40.0) > 0.8)[0][-1] + 1
    assert settle_w > 2 * settle


def test_invalid_samples_hold_and_do_not_corrupt():
    d = lq_design(RIGHT, [700, 1], 10)
    r = np.full(200, 30.0)
    y_ref, u_ref = run(RIGHT, PIPLaw(d.k, 1), r)
    law = PIPLaw(d.k, 1)
    plant = ModelSimulator(RIGHT)
    for k in range(200):
        if k in (20, 21, 90):
            for bad in (np.nan, np.inf, -np.inf):
                out = law.step(bad, 30.0)
                assert np.isfinite(out.u) and not out.valid
            out = law.step(plant.y, np.nan)
            assert np.isfinite(out.u) and not out.valid
        out = law.step(plant.y, r[k])
        assert out.valid and out.u == pytest.approx(u_ref[k], abs=1e-12)
        plant.advance(out.u)


def test_bumpless_gain_switch_and_reset():
    slow = lq_design(RIGHT, [700, 1], 10)
    fast = lq_design(RIGHT, [50, 1], 1)
    law = PIPLaw(slow.k, 1)
    plant = ModelSimulator(RIGHT)
    us = []
    for k in range(400):
        if k == 200:
            law.set_gains(fast.k)
        out = law.step(plant.y, 30.0)
        plant.advance(out.u)
        us.append(out.u)
    # At the switch the input moves by one normal increment, not a jump.
    steps = np.abs(np.diff(us))
    assert steps[199] <= max(steps[190:199].max(), 1e-3) * 5
    assert abs(plant.y - 30.0) < 1e-6
    law.reset()
    assert law.last_u == 0.0
    law.reset(u0=12.5)
    assert law.last_u == 12.5


def test_structure_change_keeps_last_values():
    law = PIPLaw([0.2, -0.05], 1, limits=WIDE)
    for y in (1.0, 2.0, 3.0):
        law.step(y, 5.0)
    u_before = law.last_u
    law.set_gains([0.2, 0.01, 0.1, -0.05], n=2)
    assert (law.n, law.m) == (2, 2)
    out = law.step(3.0, 5.0)
    # Same y as before: only the integral and the last y difference act.
    assert out.u == pytest.approx(u_before + 0.05 * 2.0 - 0.2 * 0.0 - 0.01 * 1.0)


def test_limits_validation():
    with pytest.raises(ValueError, match='u_min must be < u_max'):
        ActuatorLimits(10, 0)
    lim = ActuatorLimits(0, 100)
    assert lim.clip(120) == 100 and lim.clip(-5) == 0
