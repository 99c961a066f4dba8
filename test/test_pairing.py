"""Pairing by stamp in the wheel controller's core (no ROS).

Each tick's reference and sample reach a controller from two publishers, in any
order, sometimes twice, and a reference can be lost.  The commands must be the
ones the core's closed-loop simulation gives when each sample is paired with the
reference of its own tick (lock step), or with the newest one not in its future
(real time).  The oracle is a bare :class:`PIPLaw` fed the pairs directly.
"""

import itertools
import math

import numpy as np
import pytest

from pip_rover_control.tdc import ActuatorLimits, PIPLaw, TransferFunction, lq_design
from pip_rover_control.tdc.model import ModelSimulator
from pip_rover_control.wheel import ControllerConfig, DesignSpec, WheelController

RPM = 2 * math.pi / 60
LEFT = TransferFunction(a=[-0.25], b=[1.2639])
T_NS = 50_000_000
#: Every arrival order of a tick's reference R and sample S, with duplicates of
#: either, and a tick whose reference is lost ('S' alone).
ORDERS = sorted({''.join(p) for base in ('RS', 'RRS', 'RSS', 'S')
                 for p in itertools.permutations(base)})


def controller(lock_step):
    return WheelController(ControllerConfig(wheel='left', model=LEFT,
                                            design=DesignSpec('lq', q=(50.0, 1.0), r=1.0),
                                            reference_timeout_s=0.0), lock_step=lock_step)


def run_ticks(ctrl, orders, refs):
    """Drive ``ctrl`` tick by tick; the plant gets each tick's command if it came in time,
    else (as the gate's watchdog holds it) the previous one.  Returns, per tick, the
    sample fed and the command that answered it."""
    plant = ModelSimulator(LEFT)
    u_applied = 0.0
    ys, answers = [], {}
    for k, order in enumerate(orders, start=1):
        stamp = k * T_NS
        y = plant.y * RPM
        ys.append(y)
        for event in order:
            if event == 'R':
                got = ctrl.on_reference(refs[k], stamp, stamp)
            else:
                got = ctrl.on_sample(y, stamp, stamp)
            for c in got:
                assert c.stamp_ns not in answers, 'a sample answered twice'
                answers[c.stamp_ns] = c.u
        if stamp in answers:
            u_applied = answers[stamp]
        plant.advance(u_applied)
    return ys, answers


def oracle(ys, pair_refs):
    law = PIPLaw(lq_design(LEFT, [50.0, 1.0], 1.0).k, 1, limits=ActuatorLimits(0.0, 100.0))
    return [law.step(y / RPM, r / RPM).u for y, r in zip(ys, pair_refs, strict=True)]


@pytest.mark.parametrize('seed', range(6))
def test_lock_step_answers_each_sample_with_its_own_ticks_reference(seed):
    rng = np.random.default_rng(seed)
    n = 120
    orders = [ORDERS[i] for i in rng.integers(len(ORDERS), size=n)]
    orders[-1] = 'RS'                      # the last tick's sample is not left waiting
    assert set(orders[:-1]) == set(ORDERS)                    # every order occurs
    refs = {k: float(rng.uniform(0.5, 5.0)) for k in range(1, n + 1)}
    ctrl = controller(lock_step=True)
    ys, answers = run_ticks(ctrl, orders, refs)
    # The reference of each tick; where it was lost, the newest before it.
    paired, r = [], 0.0
    for k, order in enumerate(orders, start=1):
        r = refs[k] if 'R' in order else r
        paired.append(r)
    assert sorted(answers) == [k * T_NS for k in range(1, n + 1)]   # every sample, once
    np.testing.assert_allclose([answers[k * T_NS] for k in range(1, n + 1)],
                               oracle(ys, paired), rtol=0, atol=1e-12)
    assert ctrl.status.old_samples == sum(o.count('S') - 1 for o in orders)
    # Its own tick's reference wherever that one came (a lost one: the newest before it).
    assert ctrl.status.own_references == sum('R' in o for o in orders)


@pytest.mark.parametrize('seed', range(3))
def test_real_time_uses_the_newest_reference_not_in_the_future_and_never_waits(seed):
    rng = np.random.default_rng(100 + seed)
    n = 120
    orders = [ORDERS[i] for i in rng.integers(len(ORDERS), size=n)]
    refs = {k: float(rng.uniform(0.5, 5.0)) for k in range(1, n + 1)}
    ctrl = controller(lock_step=False)
    ys, answers = run_ticks(ctrl, orders, refs)
    # A sample is answered on arrival, with the newest reference that had come by then.
    paired, r = [], 0.0
    for k, order in enumerate(orders, start=1):
        before_sample = order[:order.index('S')]
        r = refs[k] if 'R' in before_sample else r
        paired.append(r)
        r = refs[k] if 'R' in order else r
    np.testing.assert_allclose([answers[k * T_NS] for k in range(1, n + 1)],
                               oracle(ys, paired), rtol=0, atol=1e-12)
    # Its own tick's reference only where that one came before the sample.
    assert ctrl.status.own_references == sum('R' in o[:o.index('S')] for o in orders)


def test_a_reference_stamped_zero_stands_from_the_next_sample_and_never_waits():
    ctrl = controller(lock_step=True)
    ctrl.on_reference(3.0, 0, 0)                         # by hand: from now on
    got = ctrl.on_sample(1.0, T_NS, T_NS)                # no wait: answered at once
    assert [c.stamp_ns for c in got] == [T_NS]
    assert ctrl.reference_rad_s(T_NS) == 3.0
    ctrl.on_reference(4.0, 0, T_NS)
    assert ctrl.reference_rad_s(T_NS) == 3.0             # not for the sample answered
    assert ctrl.reference_rad_s(2 * T_NS) == 4.0         # but for the next
    # Stamped references come again: lock step waits for its tick's once more.
    assert ctrl.on_reference(5.0, 3 * T_NS, 2 * T_NS) == []
    assert ctrl.on_sample(1.0, 4 * T_NS, 4 * T_NS) == []          # waits for tick 4's
    (c,) = ctrl.on_reference(6.0, 4 * T_NS, 4 * T_NS)
    assert c.stamp_ns == 4 * T_NS and ctrl.reference_rad_s(4 * T_NS) == 6.0
