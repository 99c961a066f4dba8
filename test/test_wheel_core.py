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


T_NS = 50_000_000                      # 20 Hz, in ns: stamps are integer nanoseconds


def test_units_rad_s_topics_against_rpm_model():
    c = make()
    c.on_reference(30 * RPM, 0, 0)                        # stamped 0: from now on
    (cmd,) = c.on_sample(10 * RPM, T_NS, T_NS)
    # First sample from rest at y: u = k_I (r - y) in the model's rpm.
    assert cmd.u == pytest.approx(0.1036 * (30 - 10), rel=1e-3)
    assert cmd.stamp_ns == T_NS                            # it answers that sample


def test_reference_guards_and_timeout():
    c = make(reference_timeout_s=1.0, max_reference_rad_s=10.0)
    c.on_reference(math.nan, T_NS, T_NS)
    c.on_reference(11.0, T_NS, T_NS)
    assert c.status.rejected_references == 2
    assert c.reference_rad_s(T_NS) == 0.0                  # neither was filed
    c.on_reference(3.0, T_NS, T_NS)
    assert c.reference_rad_s(T_NS + 500_000_000) == pytest.approx(3.0)
    assert c.reference_rad_s(T_NS + 1_500_000_000) == 0.0 and c.status.reference_stale


def test_stale_measurements_stop_and_restart_from_rest():
    c = make(stale_timeout_s=0.15, reference_timeout_s=0.0)
    c.on_reference(3.0, 0, 0)
    for k in range(1, 41):
        c.on_sample(2.0, k * T_NS, k * T_NS)
    assert c.law.last_u > 0
    assert not c.check_stale(40 * T_NS + 100_000_000)
    assert c.check_stale(40 * T_NS + 200_000_000)
    assert c.status.stale and c.status.stale_events == 1
    assert not c.check_stale(3_000_000_000)               # reported once
    (cmd,) = c.on_sample(0.5, 60 * T_NS, 60 * T_NS)        # samples return: from rest, u0 = 0
    assert cmd.u == pytest.approx(0.1036 * (3.0 - 0.5) / RPM, rel=1e-3)
    assert not c.status.stale


@pytest.mark.parametrize('spacing_ms, flagged', [
    (50.0, False), (100.0, True), (40.0, True), (30.0, True)])
def test_samples_at_another_rate_than_the_models_are_flagged(spacing_ms, flagged):
    c = make()                                            # a 50 ms model
    rng = np.random.default_rng(0)
    t = 0
    for k in range(1, 42):
        jitter = int(rng.uniform(-2e6, 2e6))              # +-2 ms, as a hand-timed publisher
        skip = 3 if k % 7 == 0 else 1                     # and now and then a missed sample
        t += int(spacing_ms * 1e6) * skip + jitter
        c.on_sample(1.0, t, t)
    got = c.status.sample_period_mismatch_s
    assert (got is not None) == flagged
    if flagged:
        assert got == pytest.approx(spacing_ms * 1e-3, abs=2.5e-3)


def test_old_and_duplicate_samples_are_counted_and_not_answered():
    c = make()
    assert len(c.on_sample(1.0, 2 * T_NS, 2 * T_NS)) == 1
    assert c.on_sample(1.0, 2 * T_NS, 2 * T_NS) == []      # the same sample again
    assert c.on_sample(1.0, T_NS, 2 * T_NS) == []          # an older one
    assert c.status.old_samples == 2 and c.status.samples == 1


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
    assert g.take(0) == 0.0 and g.stale                  # nothing yet
    g.expect(1, 111)
    assert g.offer(40.0, 111)
    assert g.take(1) == 40.0 and not g.stale
    g.expect(2, 222)
    assert g.take(2) == 40.0                             # one sample without: still held
    g.expect(3, 333)
    assert g.take(3) == 0.0 and g.stale                  # two samples without: stopped
    assert g.stale_events == 1
    for bad in (math.nan, math.inf, -1.0, 100.5):
        assert not g.offer(bad, 333)
    assert g.rejected == 4
    assert g.take(3) == 0.0
    assert g.offer(10.0, 333)
    assert g.take(3) == 10.0
    g.expect(6, 666)                                     # the loop overran two periods
    assert g.take(6) == 0.0 and g.stale                  # it counts in full
    assert g.stale_events == 2


def test_command_gate_takes_only_commands_for_the_newest_sample():
    g = CommandGate(timeout_samples=2)
    g.expect(10, 1000)
    assert g.offer(40.0, 1000) and g.answered
    assert g.take(10) == 40.0
    g.expect(11, 1050)
    # A command for sample 10 that reaches the gate only now (its relay stalled, or it is
    # a dead controller's last) is counted and dropped, and answers nothing.
    assert not g.offer(50.0, 1000)
    assert g.old_commands == 1 and not g.answered
    assert not g.offer(50.0, 0)                          # unstamped: answers no sample
    assert g.old_commands == 2
    g.expect(12, 1100)
    assert g.take(12) == 0.0 and g.stale and g.stale_events == 1
    assert g.offer(42.0, 1100)
    assert g.take(12) == 42.0 and not g.stale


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


class RecordingDevice:
    """A device that reads zeros and records every write."""

    def __init__(self):
        self.written = []

    def open(self):
        return 'recording device'

    def read(self, periods):
        return (0.0, 0.0), ()

    def write(self, left, right):
        self.written.append((left, right))

    def configure(self, config):
        pass

    def close(self):
        pass


def tick(k):
    from pip_rover_hw.io_core import Tick
    return Tick(k=k, deadline=0.0, lateness=0.0, missed=0)


def test_device_loop_stamps_samples_and_pairs_commands_by_stamp():
    """One loop for both clocks: samples stamped t0 + k T; a command late for sample 0
    neither answers sample 1 nor ends its wait; the watchdog counts from the newest
    sample answered."""
    from pip_rover_hw.device_proc import DeviceLoop, LoopConfig
    dev = RecordingDevice()
    loop = DeviceLoop(LoopConfig(period_s=0.05), dev, t0_ns=7_000)
    s0 = loop.sample(tick(0))
    s1 = loop.sample(tick(1))                                   # nobody answered sample 0
    assert (s0.stamp_ns, s1.stamp_ns) == (7_000, 7_000 + 50_000_000)
    for side in ('left', 'right'):
        assert not loop.offer(side, 10.0, s0.stamp_ns)          # late for sample 0
    assert not loop.answered
    assert loop.status()['left_old_commands'] == 1
    assert loop.offer('left', 20.0, s1.stamp_ns) and not loop.answered
    assert loop.offer('right', 30.0, s1.stamp_ns) and loop.answered
    loop.actuate(1)
    assert dev.written[-1] == (20.0, 30.0)
    loop.sample(tick(2))
    loop.actuate(2)
    assert dev.written[-1] == (20.0, 30.0)                      # one sample unanswered: held
    loop.sample(tick(3))
    loop.actuate(3)
    assert dev.written[-1] == (0.0, 0.0)                        # two: the watchdog stops both
    assert loop.status()['left_watchdog_stops'] == 1


def test_lock_step_clock_steps_when_both_commands_are_in_or_on_timeout(monkeypatch):
    from pip_rover_hw import device_proc
    from pip_rover_hw.device_proc import DeviceLoop, LockStep, LoopConfig
    now = [100.0]
    monkeypatch.setattr(device_proc.time, 'monotonic', lambda: now[0])
    dev = RecordingDevice()
    samples = []
    ls = LockStep(DeviceLoop(LoopConfig(period_s=0.05), dev, t0_ns=50_000_000),
                  timeout_s=0.5, on_sample=samples.append)
    ls.start()
    assert [s.k for s in samples] == [0] and samples[0].stamp_ns == 50_000_000
    ls.offer('left', 10.0, samples[-1].stamp_ns)
    assert len(samples) == 1                                    # one command: still waiting
    ls.offer('right', 10.0, samples[-1].stamp_ns - 1)           # not this sample's
    assert len(samples) == 1 and not ls.poll()
    ls.offer('right', 12.0, samples[-1].stamp_ns)
    assert [s.k for s in samples] == [0, 1] and dev.written == [(10.0, 12.0)]
    now[0] += 0.6                                               # nobody answers sample 1
    assert ls.poll() and ls.timeouts == 1
    assert [s.k for s in samples] == [0, 1, 2] and samples[2].stamp_ns == 150_000_000


def closed_loop_at(c, refs, noise_std, seed=3):
    """Run ``c`` against the true left motor at the references ``refs`` (rad/s, one per
    sample) with white tachometer noise; returns the commands."""
    from pip_rover_control.tdc.model import ModelSimulator
    plant, rng, us = ModelSimulator(LEFT), np.random.default_rng(seed), []
    for k, r in enumerate(refs, start=1):
        c.on_reference(r, k * T_NS, k * T_NS)
        (cmd,) = c.on_sample(plant.y * RPM + rng.normal(0.0, noise_std), k * T_NS, k * T_NS)
        us.append(cmd.u)
        plant.advance(cmd.u)
    return np.array(us)


def test_without_standstill_tachometer_noise_at_rest_is_rectified_into_drive():
    """The failure the standstill mode exists for: at a zero reference the integral acts
    on noise, and clipped at u_min = 0 it only ever pushes forward.  The oracle is the
    same loop without the clip, where the noise averages out (mean within 0.1 % against a
    spread of about 0.6 %); clipped, the mean drive is about 0.5 %."""
    from pip_rover_control.tdc import ActuatorLimits
    clipped = closed_loop_at(make(standstill_after_s=-1.0), [0.0] * 400, noise_std=0.2)
    free = closed_loop_at(make(standstill_after_s=-1.0, limits=ActuatorLimits(-100.0, 100.0)),
                          [0.0] * 400, noise_std=0.2)
    assert abs(np.mean(free[100:])) < 0.1 < 0.4 < np.mean(clipped[100:])
    assert np.all(clipped >= 0.0)


def test_standstill_holds_exactly_zero_and_leaves_bumplessly():
    """A drive that can reverse tracks a zero reference for the design's settling time,
    then holds 0; the reference leaves 0 and the law starts from rest."""
    from pip_rover_control.tdc import ActuatorLimits, PIPLaw
    c = make(limits=ActuatorLimits(-100.0, 100.0))    # hold = the design's settling time
    hold = c.design.metrics.settling_samples
    assert c.standstill_after_s == pytest.approx(hold * 0.05)
    us = closed_loop_at(c, [3.0] * 100 + [0.0] * 300, noise_std=0.2)
    assert np.all(us[100 + hold + 1:] == 0.0) and c.status.standstill
    assert np.abs(us[100:100 + hold]).max() > 0.0     # it waited the settling time first
    # The reference leaves 0: the law starts from rest at its own y, as a fresh one does.
    y = 0.3
    assert c.on_reference(2.0, 401 * T_NS, 401 * T_NS) == []
    (cmd,) = c.on_sample(y, 401 * T_NS, 401 * T_NS)
    fresh = PIPLaw(c.design.k, 1, limits=c.config.limits)
    assert cmd.u == pytest.approx(fresh.step(y / RPM, 2.0 / RPM).u, abs=1e-12)
    assert not c.status.standstill and c.status.standstill_events == 1


def test_a_drive_that_cannot_reverse_stands_still_at_its_first_clip_on_a_zero_reference():
    """u_min = 0: once the law asks for less than 0 on a zero reference the wheel can only
    coast, so it stands still there instead of waiting the settling time, in which the
    clip would turn tachometer noise into forward drive (the creep a sample of more than
    0 shows)."""
    c = make()
    us = closed_loop_at(c, [3.0] * 100 + [0.0] * 300, noise_std=0.2)
    first_clip = 100 + int(np.argmax(us[100:] == 0.0))
    assert first_clip < 100 + c.design.metrics.settling_samples
    assert np.all(us[first_clip:] == 0.0) and c.status.standstill
    assert c.status.standstill_events == 1 and c.status.stops == 0
    waiting = make(standstill_after_s=60.0)               # told to wait 60 s: the clip ends it
    late = closed_loop_at(waiting, [3.0] * 100 + [0.0] * 300, noise_std=0.2)
    assert np.all(late[first_clip:] == 0.0) and waiting.status.standstill
    never = make(standstill_after_s=-1.0)                 # standstill off: it creeps
    assert closed_loop_at(never, [3.0] * 100 + [0.0] * 300, noise_std=0.2)[first_clip:].max() > 0


def test_command_gate_reports_the_stamp_of_the_sample_it_stopped_at():
    g = CommandGate(timeout_samples=2)
    for k in range(1, 4):
        g.expect(k, 1000 * k)
        if k == 1:
            assert g.offer(30.0, 1000)
        g.take(k)
    assert g.stale and g.stopped_at_ns == 3000       # two samples after the last answered


@pytest.mark.parametrize('name, value, words', [
    ('design.gains', [math.nan, 0.1], 'design.gains'),
    ('match.a', [math.nan], 'a'),
    ('design.q', [-1.0, 1.0], 'design.q must be >= 0'),
    ('design.poles', [math.inf, 0.5], 'design.poles must be finite'),
    ('design.gains', [0.1, 0.2, 0.3], 'design.gains has 3 entries; the model .* needs n \\+ m = 2'),
    ('design.q', [1.0, 1.0, 1.0], 'design.q has 3 entries'),
])
def test_dormant_design_parameters_are_validated_too(name, value, words):
    """While design.method is lq, the gains, poles and the matched
    model are not used, but a parameter the node holds must still be valid."""
    from pip_rover_control.controller_node import PARAMETERS, config_from_parameters
    values = {p.name: p.default for p in PARAMETERS}
    assert values['design.method'] == 'lq'
    config_from_parameters(values)                       # the defaults are valid
    values[name] = value
    with pytest.raises((ValueError, TypeError), match=words):
        config_from_parameters(values)


def test_dormant_pole_count_is_checked_against_the_model():
    with pytest.raises(ValueError, match='design.poles has 3 entries'):
        ControllerConfig(wheel='left', model=LEFT,
                         design=DesignSpec('lq', q=(50.0, 1.0), poles=(0.5, 0.5, 0.5)))


def _node_values(**changes):
    from pip_rover_control.controller_node import PARAMETERS
    values = {p.name: p.default for p in PARAMETERS}
    values.update(changes)
    return values


@pytest.mark.parametrize('name', ['model.a', 'match.a'])
def test_an_unstable_model_is_refused_unless_meant(name):
    """model.a [-2.0] (a pole at 2) would swing the wheel 0/100/0/100 %: it is refused by
    default, naming the parameter, the pole and the override."""
    from pip_rover_control.controller_node import config_from_parameters
    with pytest.raises(ValueError, match=rf'{name} \[-2.0\] has an open-loop pole at 2 .*'
                                         r'model.allow_unstable'):
        config_from_parameters(_node_values(**{name: [-2.0]}))


def test_an_unstable_model_that_the_limits_cannot_hold_is_refused_by_the_saturated_check():
    """With model.allow_unstable the linear LQ design is stable, but with the drive in
    [0, 100] % nothing can pull the speed down: the clipped loop cannot settle at 0."""
    from pip_rover_control.controller_node import config_from_parameters
    from pip_rover_control.wheel import check_design
    cfg = config_from_parameters(_node_values(**{'model.a': [-2.0], 'model.allow_unstable': True}))
    assert np.all(np.abs(np.linalg.eigvals(np.diag([1.0]))) <= 1)
    with pytest.raises(ValueError, match='does not settle'):
        check_design(cfg)


def test_an_unstable_model_with_limits_both_ways_passes_the_saturated_check():
    """An unstable model is legitimate where the drive can push both ways and the design's
    linear region covers the motion: pole 1.05, drive +-100 %, a modest LQ design."""
    from pip_rover_control.controller_node import config_from_parameters
    from pip_rover_control.wheel import check_design
    cfg = config_from_parameters(_node_values(**{
        'model.a': [-1.05], 'model.allow_unstable': True, 'limits.u_min': -100.0}))
    design = check_design(cfg)
    assert np.all(np.abs(design.closed_loop_poles) < 1)


def test_saturated_check_against_the_closed_forms():
    """A first-order plant y+ = p y + b u, u clipped to [0, 100] %. Where the drive cannot
    brake, the clipped loop coasts at the open-loop rate: from y0 it is p^k y0, within 2 %
    after ln(0.02)/ln(p) samples (7 822 for p = 0.9995, far beyond the linear design's
    settling): slow, but it settles, so it is accepted. With p = 2 it is 2^k y0: it
    diverges, so it is refused, whatever the linear design's poles."""
    from pip_rover_control.tdc import ActuatorLimits, pole_design
    from pip_rover_control.wheel import saturated_loop_check
    limits = ActuatorLimits(0.0, 100.0)
    slow = pole_design(TransferFunction(a=[-0.9995], b=[0.001]), [0.6, 0.6])
    assert slow.metrics.settling_samples < 50 < math.log(0.02) / math.log(0.9995)
    saturated_loop_check(slow, limits)
    unstable = pole_design(TransferFunction(a=[-2.0], b=[1.0]), [0.6, 0.6])
    assert np.all(np.abs(unstable.closed_loop_poles) < 1)         # linearly stable
    with pytest.raises(ValueError, match='does not settle .*the speed diverges'):
        saturated_loop_check(unstable, limits)


def test_limits_that_exclude_the_stop_command_are_refused():
    """limits.u_min 50 would keep the wheel from ever being commanded below 50 %. Every stop
    sends 0, so the limits must contain it."""
    from pip_rover_control.controller_node import config_from_parameters
    with pytest.raises(ValueError, match=r'limits \[50, 100\] % exclude 0'):
        config_from_parameters(_node_values(**{'limits.u_min': 50.0}))
    with pytest.raises(ValueError, match='exclude 0'):
        config_from_parameters(_node_values(**{'limits.u_max': -10.0, 'limits.u_min': -50.0}))
    config_from_parameters(_node_values(**{'limits.u_min': -50.0}))     # contains 0: fine


def test_one_source_at_a_time_holds_the_wheel():
    """The first source heard holds the wheel while it sends; another's references are
    refused and counted until the holder has been silent for RELEASE_S."""
    from pip_rover_common.sources import RELEASE_S
    c = make()
    release = int(RELEASE_S * 1e9)
    c.on_reference(1.0, 0, 0, '/path_planner')
    assert c.on_reference(2.0, 0, T_NS, '/twist_to_wheels') == []
    assert c.status.foreign_references == 1 and c.sources.holder == '/path_planner'
    c.on_reference(1.5, 0, 2 * T_NS, '/path_planner')
    c.on_reference(2.0, 0, 3 * T_NS, '')                      # typed by hand: a source too
    assert c.status.foreign_references == 2 and c.sources.contested(3 * T_NS)
    assert c.sources.new_rival('') and not c.sources.new_rival('')
    # Silent for just under the release time: still held.  Then the other takes it.
    c.on_reference(2.0, 0, 2 * T_NS + release - 1, '/twist_to_wheels')
    assert c.status.foreign_references == 3
    c.on_reference(2.0, 0, 2 * T_NS + release, '/twist_to_wheels')
    assert c.sources.holder == '/twist_to_wheels' and c.status.foreign_references == 3
    assert c.status.references == 3


def test_a_stop_puts_the_wheel_in_standstill_at_its_sample():
    """A reference of 0 that is a stop: the command of its very sample is 0 and nothing
    integrates (the standstill a plain 0 reaches only after the design's settling time,
    28 samples here); a stop with another value is refused; a reference that leaves 0
    starts the law again from rest."""
    c = make()
    for k in range(1, 41):
        c.on_reference(3.0, k * T_NS, k * T_NS)
        (cmd,) = c.on_sample(2.9, k * T_NS, k * T_NS)
    assert cmd.u > 0 and not c.status.standstill
    c.on_reference(1.0, 41 * T_NS, 41 * T_NS, stop=True)         # a stop must be 0
    assert c.status.rejected_references == 1
    plain = make()                                                 # the same, a plain 0
    for k in range(1, 41):
        plain.on_reference(3.0, k * T_NS, k * T_NS)
        plain.on_sample(2.9, k * T_NS, k * T_NS)
    plain.on_reference(0.0, 41 * T_NS, 41 * T_NS)
    (slow,) = plain.on_sample(2.9, 41 * T_NS, 41 * T_NS)
    c.on_reference(0.0, 41 * T_NS, 41 * T_NS, stop=True)
    (cmd,) = c.on_sample(2.9, 41 * T_NS, 41 * T_NS)
    assert cmd.u == 0.0 and c.status.standstill and c.status.stops == 1
    assert slow.u != 0.0 and not plain.status.standstill          # tracks 0 down instead
    for k in range(42, 50):
        c.on_reference(0.0, k * T_NS, k * T_NS)                   # plain zeros: it stays
        (cmd,) = c.on_sample(0.5, k * T_NS, k * T_NS)
        assert cmd.u == 0.0
    c.on_reference(3.0, 50 * T_NS, 50 * T_NS)
    (cmd,) = c.on_sample(0.0, 50 * T_NS, 50 * T_NS)
    assert not c.status.standstill
    assert cmd.u == pytest.approx(0.1036 * 3.0 / RPM, rel=1e-3)   # from rest: k_I (r - y)


def test_a_design_asked_for_again_is_the_one_made_and_cannot_be_changed():
    from pip_rover_control.tdc import lq_design
    from pip_rover_control.wheel import build_design
    model = TransferFunction(a=[-0.2507], b=[0.9572])
    spec = DesignSpec(q=(700.0, 1.0), r=10.0)
    first = build_design(model, spec)
    again = build_design(TransferFunction(a=[-0.2507], b=[0.9572]), DesignSpec(q=(700.0, 1.0), r=10.0))
    assert again is first
    with pytest.raises(ValueError):
        first.k[0] = 1.0                      # shared, so read-only
    # Any difference in the model or the spec is a design of its own, made afresh.
    other = build_design(TransferFunction(a=[-0.2507], b=[0.9573]), spec)
    assert other is not first
    assert not np.array_equal(other.k, first.k)
    assert build_design(model, DesignSpec(q=(700.0, 1.0), r=11.0)) is not first
    np.testing.assert_array_equal(first.k, lq_design(model, [700.0, 1.0], 10.0).k)
