"""The wheel loop as ROS 2 nodes, all in one process on one executor.

rover_sim (fast lock-step) + left_pip + right_pip + a probe node standing in
for the planner and for ``ros2 topic echo``.
"""

import math
import time

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from helpers import ROOT, load_params, make_node, spin_until
from pip_rover_common.msgs import stamp_to_ns, wheel_message
from pip_rover_control.controller_node import PIPControllerNode
from pip_rover_control.tdc import ActuatorLimits, PIPLaw, TransferFunction, lq_design
from pip_rover_control.tdc.model import ModelSimulator
from pip_rover_sim.sim_node import RoverSimNode

RPM = 2 * math.pi / 60
CONFIG = ROOT / 'config' / 'rover.yaml'
pytestmark = pytest.mark.ros


class Probe(Node):
    """Publishes references (stamped 0: by hand), records speeds and commands."""

    def __init__(self, name, **kw):
        super().__init__(name, **kw)
        self.ref = {s: self.create_publisher(JointState, f'wheel/{s}/reference', 10)
                    for s in ('left', 'right')}
        self.cmd_pub = {s: self.create_publisher(JointState, f'wheel/{s}/command', 10)
                        for s in ('left', 'right')}
        self.speeds = {'left': [], 'right': []}
        self.speed_stamps = {'left': [], 'right': []}
        self.commands = {'left': [], 'right': []}
        self.command_stamps = {'left': [], 'right': []}
        for s in ('left', 'right'):
            self.create_subscription(JointState, f'wheel/{s}/speed',
                                     lambda m, s=s: self._on_speed(s, m), 100)
            self.create_subscription(JointState, f'wheel/{s}/command',
                                     lambda m, s=s: self._on_command(s, m), 100)

    def _on_speed(self, side, msg):
        self.speeds[side].append(msg.velocity[0])
        self.speed_stamps[side].append(stamp_to_ns(msg.header.stamp))

    def _on_command(self, side, msg):
        self.commands[side].append(msg.effort[0])
        self.command_stamps[side].append(stamp_to_ns(msg.header.stamp))

    def send(self, left, right, stamp_ns=0):
        self.ref['left'].publish(wheel_message('left_wheel_joint', stamp_ns, velocity=left))
        self.ref['right'].publish(wheel_message('right_wheel_joint', stamp_ns, velocity=right))

    def command(self, side, value, stamp_ns):
        self.cmd_pub[side].publish(wheel_message(f'{side}_wheel_joint', stamp_ns, effort=value))


def controllers(executor, config=CONFIG, **extra):
    nodes = {}
    for side in ('left', 'right'):
        params = load_params(config, f'{side}_pip')
        params.update(extra)
        nodes[side] = make_node(executor, PIPControllerNode, f'{side}_pip', params)
    return nodes


def sim(executor, **params):
    base = load_params(CONFIG, 'rover_sim')
    base.update({'fast': True, 'fast_timeout_s': 0.2})
    base.update(params)
    return make_node(executor, RoverSimNode, 'rover_sim', base)


def core_closed_loop(a, b, q, r, ref_rpm, n):
    """The core's own simulation of one wheel (oracle for the node loop)."""
    model = TransferFunction(a=a, b=b)
    law = PIPLaw(lq_design(model, q, r).k, 1, limits=ActuatorLimits(0, 100))
    plant = ModelSimulator(model)
    ys = []
    for _ in range(n):
        ys.append(plant.y)
        plant.advance(law.step(plant.y, ref_rpm).u)
    return np.array(ys) * RPM


def start_with_references(executor, probe, ctrls, left, right):
    """Publish the references until both controllers hold them."""
    spin_until(executor, lambda: (probe.send(left, right) or True)
               and all(c.core.status.references > 0 for c in ctrls.values()), timeout_s=10)


def test_fast_mode_matches_core_simulation_sample_by_sample(executor):
    probe = make_node(executor, Probe, 'probe')
    ctrls = controllers(executor)
    start_with_references(executor, probe, ctrls, 3.0, 2.0)
    rover = sim(executor)
    n = 150
    spin_until(executor, lambda: len(probe.speeds['right']) >= n
               and len(probe.commands['left']) >= n, timeout_s=30)
    left = core_closed_loop([-0.25], [1.2639], [50, 1], 1, 3.0 / RPM, n)
    right = core_closed_loop([-0.2507], [0.9572], [700, 1], 10, 2.0 / RPM, n)
    np.testing.assert_allclose(probe.speeds['left'][:n], left, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(probe.speeds['right'][:n], right, rtol=1e-9, atol=1e-12)
    assert rover.lock_step.timeouts == 0
    # Every command carries the stamp of the sample it answers: t0 + k T of sim time.
    assert probe.speed_stamps['left'][:n] == [(k + 1) * 50_000_000 for k in range(n)]
    assert probe.command_stamps['left'][:n] == probe.speed_stamps['left'][:n]


def test_steps_reach_reference_with_zero_steady_state_error(executor):
    probe = make_node(executor, Probe, 'probe')
    ctrls = controllers(executor)
    start_with_references(executor, probe, ctrls, 2.0, 2.0)
    rover = sim(executor)
    for target in (2.0, 4.5, 1.0):          # rad/s, within what 0-100 % can reach
        start = rover.plant.k
        spin_until(executor, lambda: (probe.send(target, target) or True)
                   and rover.plant.k >= start + 500, timeout_s=30)
        for side in ('left', 'right'):
            assert rover.plant.true_speed_rad_s(side) == pytest.approx(target, abs=1e-6)


def test_live_redesign_and_rejections(executor):
    ctrls = controllers(executor)
    left = ctrls['left']
    k0 = list(left.get_parameter('gains').value)
    np.testing.assert_allclose(np.round(k0, 4), [0.1957, -0.1036])
    # A valid change redesigns in flight; the read-only gains follow.
    res = left.set_parameters([Parameter('design.q', value=[700.0, 1.0]),
                               Parameter('design.r', value=10.0)])
    assert all(r.successful for r in res)
    k1 = list(left.get_parameter('gains').value)
    assert k1 != k0
    np.testing.assert_allclose(k1, lq_design(TransferFunction(a=[-0.25], b=[1.2639]),
                                             [700, 1], 10).k, rtol=1e-9)
    # Invalid changes: rejected with the reason, running gains untouched.
    bad = [
        ([Parameter('design.r', value=-1.0)], ''),
        ([Parameter('design.q', value=[1.0, 2.0, 3.0])], 'design.q has 3 entries'),
        ([Parameter('model.b', value=[1.0, -1.0])], 'design.q has 2 entries; the model (n = 1, m = 2)'),
        # A model of another order comes with its design parameters, in one atomic set.
        ([Parameter('model.b', value=[1.0, -1.0]), Parameter('design.q', value=[1.0, 1.0, 1.0]),
          Parameter('design.poles', value=[0.5] * 3), Parameter('design.poles_imag', value=[0.0] * 3),
          Parameter('design.gains', value=[0.1] * 3)], 'not controllable'),
        ([Parameter('design.method', value='gains'), Parameter('design.gains', value=[0.2, 3.0])],
         'unstable'),
        ([Parameter('design.method', value='fuzzy')], 'design.method must be one of'),
        ([Parameter('gains', value=[1.0, 2.0])], 'set by the node itself'),
        ([Parameter('wheel', value='right')], 'read-only'),
    ]
    for params, words in bad:
        result = left.set_parameters_atomically(params)
        assert not result.successful, params
        assert words in result.reason
        np.testing.assert_allclose(left.get_parameter('gains').value, k1)
        np.testing.assert_allclose(left.core.design.k, k1)


def test_every_node_declares_its_fixed_parameters_read_only(executor):
    """One spec per node: a fixed parameter is read-only in its descriptor (what
    ``ros2 param describe`` shows), a changeable one is not, and ranges are declared."""
    from pip_rover_common.ros_util import Param
    from pip_rover_control import controller_node
    from pip_rover_planner import odometry_node, planner_node
    from pip_rover_planner.odometry_node import OdometryNode
    from pip_rover_planner.planner_node import PathPlannerNode
    nodes = {'left_pip': (make_node(executor, PIPControllerNode, 'left_pip',
                                    load_params(CONFIG, 'left_pip')), controller_node.PARAMETERS),
             'odometry': (make_node(executor, OdometryNode, 'odometry'), odometry_node.PARAMETERS),
             'path_planner': (make_node(executor, PathPlannerNode, 'path_planner'),
                              planner_node.PARAMETERS),
             'rover_sim': (sim(executor), None)}
    nodes['rover_sim'] = (nodes['rover_sim'][0], nodes['rover_sim'][0].spec)
    for name, (node, spec) in nodes.items():
        assert spec and all(isinstance(p, Param) for p in spec)
        for p in spec:
            d = node.describe_parameter(p.name)
            assert d.read_only == p.fixed, (name, p.name)
            if p.range is not None and isinstance(p.default, float):
                assert d.floating_point_range[0].from_value == p.range[0], (name, p.name)
    ctrl = nodes['left_pip'][0]
    assert ctrl.describe_parameter('wheel').read_only
    assert not ctrl.describe_parameter('design.q').read_only


def test_a_redesign_is_designed_once(executor, monkeypatch):
    from pip_rover_control import wheel
    ctrl = make_node(executor, PIPControllerNode, 'left_pip', load_params(CONFIG, 'left_pip'))
    calls = []
    real = wheel.build_design
    monkeypatch.setattr(wheel, 'build_design', lambda *a: calls.append(a) or real(*a))
    assert ctrl.set_parameters([Parameter('design.q', value=[700.0, 1.0])])[0].successful
    assert len(calls) == 1
    np.testing.assert_allclose(ctrl.get_parameter('gains').value, ctrl.core.design.k)


def test_a_model_made_for_another_sample_rate_is_one_line_at_start(executor):
    with pytest.raises(ValueError, match=r'sample time 0.1 s does not match .* sample_rate_hz 20'):
        make_node(executor, PIPControllerNode, 'left_pip',
                  {**load_params(CONFIG, 'left_pip'), 'model.sample_time_s': 0.1})


def test_watchdog_stops_a_wheel_whose_controller_dies(executor):
    probe = make_node(executor, Probe, 'probe')
    ctrls = controllers(executor)
    start_with_references(executor, probe, ctrls, 3.0, 3.0)
    # 0.1 s: each tick after the left controller dies waits this long for its command;
    # with the suite's other worker busy, the live right controller may need more than
    # 20 ms to answer, and a tick stepped without its command would count against it.
    rover = sim(executor, fast_timeout_s=0.1)
    spin_until(executor, lambda: rover.plant.k >= 80, timeout_s=20)
    assert rover.plant.applied['left'] > 5.0
    executor.remove_node(ctrls['left'])
    ctrls['left'].destroy_node()
    k_dead = rover.plant.k
    spin_until(executor, lambda: rover.plant.k >= k_dead + 6, timeout_s=20)
    gates = rover.lock_step.loop.gates
    assert rover.plant.applied['left'] == 0.0
    assert gates['left'].stale and gates['left'].stale_events == 1
    assert rover.plant.applied['right'] > 5.0           # the other wheel runs on
    assert not gates['right'].stale


def test_bad_messages_are_counted_and_never_reach_motors_or_state(executor):
    probe = make_node(executor, Probe, 'probe')
    ctrls = controllers(executor)
    start_with_references(executor, probe, ctrls, 3.0, 3.0)
    rover = sim(executor)
    spin_until(executor, lambda: rover.plant.k >= 50, timeout_s=20)
    k_before = ctrls['left'].core.design.k.copy()
    for bad in (math.nan, math.inf, -math.inf, 1e9):
        probe.ref['left'].publish(wheel_message('left_wheel_joint', 0, velocity=bad))
        probe.command('right', bad, probe.speed_stamps['right'][-1])
    probe.ref['left'].publish(JointState())                # no velocity at all
    spin_until(executor, lambda: ctrls['left'].core.status.rejected_references >= 5
               and rover.lock_step.loop.gates['right'].rejected >= 4, timeout_s=10)
    spin_until(executor, lambda: rover.plant.k >= 250, timeout_s=20)
    assert all(np.isfinite(v) and 0 <= v <= 100 for v in rover.plant.applied.values())
    assert rover.plant.true_speed_rad_s('left') == pytest.approx(3.0, abs=1e-4)
    np.testing.assert_allclose(ctrls['left'].core.design.k, k_before)
    # A NaN measurement: counted, no command, the law's state unchanged.
    core = ctrls['left'].core
    u_before, n_before = core.law.last_u, len(probe.commands['left'])
    assert core.on_sample(math.nan, 2 ** 62, 0) == []
    assert core.status.invalid_samples == 1 and core.law.last_u == u_before
    assert len(probe.commands['left']) == n_before


def test_matched_config_equalises_closed_loop_poles(executor):
    ctrls = controllers(executor, config=ROOT / 'config' / 'rover_matched.yaml')
    np.testing.assert_allclose(np.sort_complex(ctrls['left'].core.design.closed_loop_poles),
                               np.sort_complex(ctrls['right'].core.design.closed_loop_poles),
                               atol=1e-9)
    assert ctrls['right'].core.design.metrics.settling_samples == 28


def test_lock_step_pairs_each_sample_with_its_own_tick_in_any_order(executor):
    """lock_step through ROS: whatever the order in which a tick's reference and sample
    arrive (twice, or the reference not at all), each command answers its sample, is
    stamped with it, and equals the core's answer for the pair of the same tick."""
    from pip_rover_control.wheel import WheelController
    ctrl = make_node(executor, PIPControllerNode, 'left_pip',
                     {**load_params(CONFIG, 'left_pip'), 'lock_step': True, 'use_sim_time': True})
    probe = make_node(executor, Probe, 'probe')
    speed = probe.create_publisher(JointState, 'wheel/left/speed', 10)
    spin_until(executor, lambda: speed.get_subscription_count() > 0
               and probe.ref['left'].get_subscription_count() > 0
               and ctrl._pub.get_subscription_count() > 0)
    oracle = WheelController(ctrl.core.config)
    T = 50_000_000
    orders = ['RS', 'SR', 'RRS', 'SRR', 'RSS', 'SSR', 'S', 'RS', 'SR', 'S', 'SR', 'RS']
    r = 0.0
    for k, order in enumerate(orders, start=1):
        stamp, y = k * T, 0.5 * math.sin(0.3 * k)
        r = 0.1 * k if 'R' in order else r
        core = ctrl.core
        for event in order:
            seen = (core.status.references, core.status.samples, core.status.old_samples,
                    core.waiting)
            if event == 'R':
                probe.ref['left'].publish(wheel_message('left_wheel_joint', stamp, velocity=0.1 * k))
            else:
                speed.publish(wheel_message('left_wheel_joint', stamp, velocity=y))
            spin_until(executor, lambda seen=seen: seen != (
                core.status.references, core.status.samples, core.status.old_samples,
                core.waiting))
        if order == 'S':
            continue                             # answered when the next tick's messages come
        spin_until(executor, lambda: stamp in probe.command_stamps['left'])
    spin_until(executor, lambda: len(probe.commands['left']) == len(orders))
    assert probe.command_stamps['left'] == [k * T for k in range(1, len(orders) + 1)]
    r, expected = 0.0, []
    for k, order in enumerate(orders, start=1):
        r = 0.1 * k if 'R' in order else r      # a lost reference: the newest before it
        oracle.on_reference(r, 0, 0)
        (c,) = oracle.on_sample(0.5 * math.sin(0.3 * k), k * T, k * T)
        expected.append(c.u)
    np.testing.assert_allclose(probe.commands['left'], expected, rtol=0, atol=1e-12)


def test_lock_step_without_sim_time_is_refused(executor):
    with pytest.raises(ValueError, match='use_sim_time:=true'):
        make_node(executor, PIPControllerNode, 'left_pip',
                  {**load_params(CONFIG, 'left_pip'), 'lock_step': True})


def test_real_time_sim_runs_its_plant_in_the_device_process_and_takes_live_changes(executor):
    """Real time: the plant is in rover_sim's device process; a parameter change on the
    node reaches it while it runs, and a rejected one changes nothing."""
    rover = make_node(executor, RoverSimNode, 'rover_sim', load_params(CONFIG, 'rover_sim'))
    assert rover.device is not None and rover.device.proc.is_alive()
    probe = make_node(executor, Probe, 'probe')
    speeds = []

    def answer(msg):                               # 30 % on both wheels, every sample
        speeds.append(msg.velocity[0])
        for s in ('left', 'right'):
            probe.command(s, 30.0, stamp_to_ns(msg.header.stamp))
    probe.create_subscription(JointState, 'wheel/left/speed', answer, 10)
    # The paper's left motor: DC gain 1.2639 / (1 - 0.25) rpm per percent.
    steady = 30.0 * 1.2639 / 0.75 * RPM
    spin_until(executor, lambda: len(speeds) > 30 and speeds[-1] == pytest.approx(steady, rel=1e-6),
               timeout_s=10)
    bad = rover.set_parameters([Parameter('left.gain_mismatch', value=1000.0)])
    assert not bad[0].successful
    ok = rover.set_parameters([Parameter('left.gain_mismatch', value=2.0)])
    assert ok[0].successful
    fixed = rover.set_parameters([Parameter('thread_priority', value=10)])
    assert not fixed[0].successful and 'read-only' in fixed[0].reason
    assert rover.get_parameter('thread_priority').value == 50
    spin_until(executor, lambda: speeds[-1] == pytest.approx(2 * steady, rel=1e-6), timeout_s=10)
    rover.safe_stop()
    assert rover.device.proc.exitcode == 0


def test_after_a_stall_the_node_publishes_only_the_newest_sample(executor):
    """A relay stall (here: the node's lock held for 0.4 s) queues samples in the pipe;
    the node then skips to the newest, so no controller works through stale ones."""
    import threading

    from sensor_msgs.msg import JointState
    rover = make_node(executor, RoverSimNode, 'rover_sim', load_params(CONFIG, 'rover_sim'))
    probe = make_node(executor, Probe, 'probe')
    stamps = []
    probe.create_subscription(JointState, 'joint_states',
                              lambda m: stamps.append(m.header.stamp.sec
                                                      + 1e-9 * m.header.stamp.nanosec), 50)
    spin_until(executor, lambda: len(stamps) > 5, timeout_s=10)

    def stall():
        with rover._cond:
            time.sleep(0.4)
    hold = threading.Thread(target=stall)
    hold.start()
    n = len(stamps)
    spin_until(executor, lambda: not hold.is_alive() and len(stamps) > n + 5, timeout_s=10)
    hold.join()
    gaps = np.diff(stamps[n - 1:])                  # sampling instants, not arrivals
    assert rover.skipped_samples >= 4
    assert np.sum(gaps >= 0.3) == 1                 # the stale samples never went out
    assert np.all(gaps[gaps < 0.3] < 0.1)           # then sample by sample again
    rover.safe_stop()


def test_a_command_held_up_by_a_stall_never_drives_a_motor(executor):
    """A command that sat in this node during a stall may be a dead controller's last
    one.  Whenever it gets through, it must not move a wheel: it carries the stamp of
    the sample it answered, published before the stall, so the gate drops it as old
    and counts it."""
    import threading

    rover = make_node(executor, RoverSimNode, 'rover_sim', load_params(CONFIG, 'rover_sim'))
    probe = make_node(executor, Probe, 'probe')
    efforts, stamps_seen = [], []
    probe.create_subscription(JointState, 'joint_states', lambda m: (
        efforts.append(m.effort[0]), stamps_seen.append(stamp_to_ns(m.header.stamp))), 50)
    spin_until(executor, lambda: len(efforts) > 5 and probe.cmd_pub['left']
               .get_subscription_count() > 0, timeout_s=10)
    hold = threading.Thread(target=lambda: (rover._cond.acquire(), time.sleep(0.4),
                                            rover._cond.release()))
    hold.start()
    time.sleep(0.05)
    before = stamps_seen[-1]                             # the sample before the stall
    probe.command('left', 50.0, before)                  # waits in DDS: nobody spins
    hold.join()
    end = time.monotonic() + 2.0                         # the relay catches up first
    while rover.skipped_samples == 0 and time.monotonic() < end:
        time.sleep(0.001)
    assert rover.skipped_samples > 0
    n = len(efforts)
    spin_until(executor, lambda: len(efforts) > n + 6, timeout_s=10)
    assert max(efforts[n:]) == 0.0
    # Its stamp says which sample it answers: an old one, so the gate dropped and counted it.
    spin_until(executor, lambda: int(rover.device_status.get('left_old_commands', 0)) == 1,
               timeout_s=5)
    rover.safe_stop()


def test_io_statistics_carry_the_diagnostics_figures_typed(executor):
    """With each diagnostics report the I/O node publishes the same figures as an
    IOStatistics (a killed controller's wheel shows in both); io_figures reads it back."""
    from diagnostic_msgs.msg import DiagnosticArray
    from pip_rover_interfaces.msg import IOStatistics

    from pip_rover_common.msgs import IO_FIGURES, IO_WHEEL_COUNTS, io_figures
    probe = make_node(executor, Probe, 'probe')
    ctrls = controllers(executor)
    start_with_references(executor, probe, ctrls, 3.0, 2.0)
    rover = sim(executor, fast_timeout_s=0.05)
    diags, stats = {}, {}
    probe.create_subscription(DiagnosticArray, 'diagnostics', lambda m: diags.update(
        {stamp_to_ns(m.header.stamp): {kv.key: kv.value for st in m.status
                                       if st.name.startswith('rover_sim') for kv in st.values}}), 50)
    probe.create_subscription(IOStatistics, 'io/statistics', lambda m: stats.update(
        {stamp_to_ns(m.header.stamp): io_figures(m)}), 50)
    spin_until(executor, lambda: len(probe.speeds['left']) > 40)
    executor.remove_node(ctrls['right'])                  # the right wheel's controller dies
    ctrls['right'].destroy_node()
    spin_until(executor, lambda: any(f['right_unanswered_samples'] > 0 for f in stats.values()),
               timeout_s=20)
    both = sorted(set(diags) & set(stats))
    assert both
    for stamp in both:
        d, f = diags[stamp], stats[stamp]
        assert set(f) == set(IO_FIGURES) | {f'{s}_{n}' for s in ('left', 'right')
                                            for n in IO_WHEEL_COUNTS}
        for name, value in f.items():
            if name in d:
                assert float(d[name]) == pytest.approx(value, nan_ok=True, rel=1e-5), name
            else:
                assert math.isnan(value), name         # not measured in lock step
    assert rover.lock_step.timeouts > 0
