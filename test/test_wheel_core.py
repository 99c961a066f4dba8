"""The wheel controller core and the I/O core, without ROS: guards, watchdog, clock."""

import math

import numpy as np
import pytest

from pip_rover_control.tdc import TransferFunction
from pip_rover_control.wheel import ControllerConfig, DesignSpec, WheelController
from pip_rover_hw.io_core import Backoff, CommandGate, DeadlineLoop

RPM = 2 * math.pi / 60
LEFT = TransferFunction(a=[-0.25], b=[1.2639])


def make(**kw):
    cfg = dict(wheel='left', model=LEFT, design=DesignSpec('lq', q=(50.0, 1.0), r=1.0))
    cfg.update(kw)
    return WheelController(ControllerConfig(**cfg))


def test_units_rad_s_topics_against_rpm_model():
    c = make()
    c.on_reference(30 * RPM, 0.0)
    u = c.on_measurement(10 * RPM, 0.0)
    # First sample from rest at y: u = k_I (r - y) in the model's rpm.
    assert u == pytest.approx(0.1036 * (30 - 10), rel=1e-3)


def test_reference_guards_and_timeout():
    c = make(reference_timeout_s=1.0, max_reference_rad_s=10.0)
    assert not c.on_reference(math.nan, 0.0)
    assert not c.on_reference(11.0, 0.0)
    assert c.status.rejected_references == 2
    assert c.on_reference(3.0, 0.0)
    assert c.reference_rad_s(0.5) == pytest.approx(3.0)
    assert c.reference_rad_s(1.5) == 0.0 and c.status.reference_stale


def test_stale_measurements_stop_and_restart_from_rest():
    c = make(stale_timeout_s=0.15, reference_timeout_s=0.0)
    c.on_reference(3.0, 0.0)
    for k in range(40):
        c.on_measurement(2.0, 0.05 * k)
    assert c.law.last_u > 0
    assert not c.check_stale(1.95 + 0.1)
    assert c.check_stale(1.95 + 0.2)
    assert c.status.stale and c.status.stale_events == 1
    assert not c.check_stale(3.0)                      # reported once
    u = c.on_measurement(0.5, 3.0)                    # samples return: from rest, u0 = 0
    assert u == pytest.approx(0.1036 * (3.0 - 0.5) / RPM, rel=1e-3)
    assert not c.status.stale


def test_reconfigure_rejects_and_keeps_running_state():
    c = make()
    k = c.design.k.copy()
    bad = ControllerConfig(wheel='left', model=TransferFunction(a=[-0.5], b=[1.0, -1.0]),
                           design=DesignSpec('lq', q=(1.0, 1.0, 1.0), r=1.0))
    with pytest.raises(ValueError, match='not controllable'):
        c.reconfigure(bad)
    np.testing.assert_allclose(c.design.k, k)


def test_config_validation():
    with pytest.raises(ValueError, match='wheel must be one of'):
        ControllerConfig(wheel='middle', model=LEFT)
    with pytest.raises(ValueError, match='design.method must be one of'):
        DesignSpec('fuzzy')
    with pytest.raises(ValueError, match='needs the other wheel'):
        DesignSpec('matched', q=(1.0, 1.0), r=1.0)


def test_command_gate_watchdog():
    g = CommandGate(u_min=0, u_max=100, timeout_samples=2)
    assert g.take() == 0.0 and g.stale                 # nothing yet
    assert g.offer(40.0)
    assert g.take() == 40.0 and not g.stale
    assert g.take() == 40.0                            # one period without: still held
    assert g.take() == 0.0 and g.stale                 # two periods without: stopped
    assert g.stale_events == 1
    for bad in (math.nan, math.inf, -1.0, 100.5):
        assert not g.offer(bad)
    assert g.rejected == 4
    assert g.take() == 0.0
    g.offer(10.0)
    assert g.take() == 10.0
    assert g.take(periods=2) == 0.0 and g.stale        # an overrun counts in full
    assert g.stale_events == 2


def test_deadline_loop_absolute_deadlines_and_overrun():
    now = [0.0]
    slept = []

    def clock():
        return now[0]

    def sleep(dt):
        slept.append(dt)
        now[0] += dt

    loop = DeadlineLoop(0.05, spin_s=0.0, clock=clock, sleep=sleep)
    loop.start(0.0)
    ticks = []
    for _ in range(3):
        ticks.append(loop.wait())
        now[0] += 0.013                                # work that takes 13 ms
    assert [t.k for t in ticks] == [0, 1, 2]
    assert [round(t.deadline, 9) for t in ticks] == [0.0, 0.05, 0.1]
    # Sleeps absorb the work: 50 - 13 ms, never accumulating an error.
    np.testing.assert_allclose(slept, [0.037, 0.037], atol=1e-12)
    now[0] += 0.12                                     # an overrun of more than two periods
    t = loop.wait()
    assert t.missed == 2 and t.k == 5 and loop.missed_total == 2


def test_backoff_doubles_to_a_cap():
    b = Backoff(initial_s=0.1, max_s=0.5)
    assert b.ready(0.0)
    assert [b.failed(0.0) for _ in range(4)] == [0.1, 0.2, 0.4, 0.5]
    assert not b.ready(0.3) and b.ready(0.5)
    b.succeeded()
    assert b.failed(1.0) == 0.1


def test_command_gate_counts_from_the_sample_a_command_answers():
    from pip_rover_hw.io_core import CommandGate
    g = CommandGate(timeout_samples=2)
    assert g.offer(40.0, answers=10)
    assert g.take(1, sample=10) == 40.0
    # A late command for sample 10 that reaches the loop only at sample 12 (its relay
    # stalled) does not restart the count: 2 samples since the one it answers.
    assert g.offer(41.0, answers=10)
    assert g.take(1, sample=12) == 0.0 and g.stale and g.stale_events == 1
    assert g.offer(42.0, answers=13)
    assert g.take(1, sample=13) == 42.0 and not g.stale
    assert g.take(1, sample=14) == 42.0                  # one sample unanswered: held
    assert g.take(1, sample=15) == 0.0 and g.stale_events == 2


def test_device_loop_waits_for_this_samples_answer_after_a_late_one():
    """A command late for sample 0 must not end sample 1's wait: the loop would then
    apply every command a sample late from there on."""
    import threading
    from multiprocessing import Pipe

    from pip_rover_hw.device_proc import LoopConfig, _Child
    from pip_rover_hw.io_core import Tick

    class Device:
        written = []

        def read(self, periods):
            return (0.0, 0.0), ()

        def write(self, left, right):
            self.written.append((left, right))

    from_child, child_tx = Pipe(duplex=False)
    child_rx, to_child = Pipe(duplex=False)
    child = _Child(LoopConfig(period_s=0.05, command_wait_s=0.2), Device(), child_tx, child_rx)
    child.sample(Tick(k=0, deadline=0.0, lateness=0.0, missed=0), 1)      # nobody answers
    for side in ('left', 'right'):
        to_child.send(('cmd', side, 10.0, 0))                           # late for sample 0
    child.drain()                                                        # the next tick begins
    timer = threading.Timer(0.05, lambda: [to_child.send(('cmd', s, 20.0, 1))
                                           for s in ('left', 'right')])
    timer.start()
    child.sample(Tick(k=1, deadline=0.05, lateness=0.0, missed=0), 1)
    timer.join()
    assert Device.written[-1] == (20.0, 20.0)
    assert from_child.recv()[0] == 'sample'
