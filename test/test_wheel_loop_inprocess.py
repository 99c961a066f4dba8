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
from std_msgs.msg import Float64

from helpers import ROOT, load_params, make_node, spin_until
from pip_rover_control.controller_node import PIPControllerNode
from pip_rover_control.tdc import ActuatorLimits, PIPLaw, TransferFunction, lq_design
from pip_rover_control.tdc.model import ModelSimulator
from pip_rover_sim.sim_node import RoverSimNode

RPM = 2 * math.pi / 60
CONFIG = ROOT / 'config' / 'rover.yaml'
pytestmark = pytest.mark.ros


class Probe(Node):
    """Publishes references, records speeds and commands."""

    def __init__(self, name, **kw):
        super().__init__(name, **kw)
        self.ref = {s: self.create_publisher(Float64, f'wheel/{s}/reference', 10)
                    for s in ('left', 'right')}
        self.cmd_pub = {s: self.create_publisher(Float64, f'wheel/{s}/command', 10)
                        for s in ('left', 'right')}
        self.speeds = {'left': [], 'right': []}
        self.commands = {'left': [], 'right': []}
        for s in ('left', 'right'):
            self.create_subscription(Float64, f'wheel/{s}/speed',
                                     lambda m, s=s: self.speeds[s].append(m.data), 100)
            self.create_subscription(Float64, f'wheel/{s}/command',
                                     lambda m, s=s: self.commands[s].append(m.data), 100)

    def send(self, left, right):
        self.ref['left'].publish(Float64(data=float(left)))
        self.ref['right'].publish(Float64(data=float(right)))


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
               and all(c.core._r_time is not None for c in ctrls.values()), timeout_s=10)


def test_fast_mode_matches_core_simulation_sample_by_sample(executor):
    probe = make_node(executor, Probe, 'probe')
    ctrls = controllers(executor)
    start_with_references(executor, probe, ctrls, 3.0, 2.0)
    rover = sim(executor)
    n = 150
    spin_until(executor, lambda: len(probe.speeds['right']) >= n, timeout_s=30)
    left = core_closed_loop([-0.25], [1.2639], [50, 1], 1, 3.0 / RPM, n)
    right = core_closed_loop([-0.2507], [0.9572], [700, 1], 10, 2.0 / RPM, n)
    np.testing.assert_allclose(probe.speeds['left'][:n], left, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(probe.speeds['right'][:n], right, rtol=1e-9, atol=1e-12)
    assert rover.stats.missed == 0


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
        ([Parameter('design.q', value=[1.0, 2.0, 3.0])], 'q must have 2 entries'),
        ([Parameter('model.b', value=[1.0, -1.0])], 'not controllable'),
        ([Parameter('design.method', value='gains'), Parameter('design.gains', value=[0.2, 3.0])],
         'unstable'),
        ([Parameter('design.method', value='fuzzy')], 'design.method must be one of'),
        ([Parameter('gains', value=[1.0, 2.0])], ''),
        ([Parameter('wheel', value='right')], 'cannot change'),
    ]
    for params, words in bad:
        result = left.set_parameters_atomically(params)
        assert not result.successful, params
        assert words in result.reason
        np.testing.assert_allclose(left.get_parameter('gains').value, k1)
        np.testing.assert_allclose(left.core.design.k, k1)


def test_watchdog_stops_a_wheel_whose_controller_dies(executor):
    probe = make_node(executor, Probe, 'probe')
    ctrls = controllers(executor)
    start_with_references(executor, probe, ctrls, 3.0, 3.0)
    rover = sim(executor, fast_timeout_s=0.02)
    spin_until(executor, lambda: rover.plant.k >= 80, timeout_s=20)
    assert rover.plant.applied['left'] > 5.0
    executor.remove_node(ctrls['left'])
    ctrls['left'].destroy_node()
    k_dead = rover.plant.k
    spin_until(executor, lambda: rover.plant.k >= k_dead + 6, timeout_s=20)
    assert rover.plant.applied['left'] == 0.0
    assert rover.gates['left'].stale and rover.gates['left'].stale_events == 1
    assert rover.plant.applied['right'] > 5.0           # the other wheel runs on
    assert not rover.gates['right'].stale


def test_bad_messages_are_counted_and_never_reach_motors_or_state(executor):
    probe = make_node(executor, Probe, 'probe')
    ctrls = controllers(executor)
    start_with_references(executor, probe, ctrls, 3.0, 3.0)
    rover = sim(executor)
    spin_until(executor, lambda: rover.plant.k >= 50, timeout_s=20)
    k_before = ctrls['left'].core.design.k.copy()
    for bad in (math.nan, math.inf, -math.inf, 1e9):
        probe.ref['left'].publish(Float64(data=bad))
        probe.cmd_pub['right'].publish(Float64(data=bad))
    spin_until(executor, lambda: ctrls['left'].core.status.rejected_references >= 4
               and rover.gates['right'].rejected >= 4, timeout_s=10)
    spin_until(executor, lambda: rover.plant.k >= 250, timeout_s=20)
    assert all(np.isfinite(v) and 0 <= v <= 100 for v in rover.plant.applied.values())
    assert rover.plant.true_speed_rad_s('left') == pytest.approx(3.0, abs=1e-4)
    np.testing.assert_allclose(ctrls['left'].core.design.k, k_before)
    # A NaN measurement: counted, no command, the law's state unchanged.
    core = ctrls['left'].core
    u_before, n_before = core.law.last_u, len(probe.commands['left'])
    assert core.on_measurement(math.nan, 0.0) is None
    assert core.status.invalid_samples == 1 and core.law.last_u == u_before
    assert len(probe.commands['left']) == n_before


def test_matched_config_equalises_closed_loop_poles(executor):
    ctrls = controllers(executor, config=ROOT / 'config' / 'rover_matched.yaml')
    np.testing.assert_allclose(np.sort_complex(ctrls['left'].core.design.closed_loop_poles),
                               np.sort_complex(ctrls['right'].core.design.closed_loop_poles),
                               atol=1e-9)
    assert ctrls['right'].core.design.metrics.settling_samples == 28


def test_lock_step_pairs_each_sample_with_its_own_tick_in_any_order(executor):
    """sync_reference: whatever the order in which a tick's /clock, reference and sample
    arrive (the sample always after its /clock: both come from rover_sim), the command
    pairs the tick's sample with the tick's reference.  The first references arrive
    after their samples, the case a full-suite mission once showed: counting arrivals
    then left the right wheel a tick behind its references for the whole run.  A
    reference may also overtake its own /clock, which labelling by arrival time got
    wrong about once in twelve ticks of a paper mission."""
    from rosgraph_msgs.msg import Clock

    from pip_rover_control.wheel import WheelController
    ctrl = make_node(executor, PIPControllerNode, 'left_pip',
                     {**load_params(CONFIG, 'left_pip'), 'sync_reference': True,
                      'use_sim_time': True})
    probe = make_node(executor, Probe, 'probe')
    clock = probe.create_publisher(Clock, '/clock', 10)
    speed = probe.create_publisher(Float64, 'wheel/left/speed', 10)
    spin_until(executor, lambda: speed.get_subscription_count() > 0
               and probe.ref['left'].get_subscription_count() > 0
               and clock.get_subscription_count() > 0
               and ctrl._pub.get_subscription_count() > 0)
    oracle = WheelController(ctrl.core.config)
    rng = np.random.default_rng(5)
    T = 50_000_000
    orders = []
    for k in range(1, 80):
        t_ns = k * T
        y, r = 0.5 * math.sin(0.3 * k), 0.1 * k
        samples = ctrl.core.status.samples

        def send_clock(t_ns=t_ns):
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
            clock.publish(msg)

        # Each send is spun until the controller has it (a held sample shows only once
        # its reference is in), so the order below is the order of arrival.
        steps = {'C': (send_clock, lambda t_ns=t_ns: ctrl.get_clock().now().nanoseconds == t_ns),
                 'S': (lambda y=y: speed.publish(Float64(data=y)),
                       lambda n=samples: ctrl.core.status.samples > n),
                 'R': (lambda r=r: probe.ref['left'].publish(Float64(data=r)),
                       lambda r=r, t_ns=t_ns: ctrl.core.reference_rad_s(t_ns * 1e-9) == r)}
        if k < 10:
            order = 'CS'                        # no references yet
        elif k < 13:
            order = 'CSR'                       # the first references come after their samples
        else:
            order = ('CRS', 'CSR', 'RCS')[rng.integers(3)]
        orders.append(order)
        if k > 10:
            # The very first reference comes after its sample: nothing said one was
            # coming, so that sample goes out with the reference it had (0).
            oracle.on_reference(r, t_ns * 1e-9)
        n = len(probe.commands['left'])
        for step in order:
            send, received = steps[step]
            send()
            end = time.monotonic() + 0.1
            while not received() and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.005)
        spin_until(executor, lambda: len(probe.commands['left']) == n + 1)
        expected = oracle.on_measurement(y, t_ns * 1e-9)
        if k == 10:
            oracle.on_reference(r, t_ns * 1e-9)
        assert probe.commands['left'][-1] == pytest.approx(expected, abs=1e-12), f'tick {k}'
    assert {'CRS', 'CSR', 'RCS'} <= set(orders)


def test_sync_reference_without_sim_time_is_refused(executor):
    with pytest.raises(ValueError, match='use_sim_time:=true'):
        make_node(executor, PIPControllerNode, 'left_pip',
                  {**load_params(CONFIG, 'left_pip'), 'sync_reference': True})


def test_real_time_sim_runs_its_plant_in_the_device_process_and_takes_live_changes(executor):
    """Real time: the plant is in rover_sim's device process; a parameter change on the
    node reaches it while it runs, and a rejected one changes nothing."""
    rover = make_node(executor, RoverSimNode, 'rover_sim', load_params(CONFIG, 'rover_sim'))
    assert rover.device is not None and rover.device.proc.is_alive()
    probe = make_node(executor, Probe, 'probe')
    speeds = []

    def answer(msg):                               # 30 % on both wheels, every sample
        speeds.append(msg.data)
        for s in ('left', 'right'):
            probe.cmd_pub[s].publish(Float64(data=30.0))
    probe.create_subscription(Float64, 'wheel/left/speed', answer, 10)
    # The paper's left motor: DC gain 1.2639 / (1 - 0.25) rpm per percent.
    steady = 30.0 * 1.2639 / 0.75 * RPM
    spin_until(executor, lambda: len(speeds) > 30 and speeds[-1] == pytest.approx(steady, rel=1e-6),
               timeout_s=10)
    bad = rover.set_parameters([Parameter('left.gain_mismatch', value=1000.0)])
    assert not bad[0].successful
    ok = rover.set_parameters([Parameter('left.gain_mismatch', value=2.0)])
    assert ok[0].successful
    fixed = rover.set_parameters([Parameter('thread_priority', value=10)])
    assert not fixed[0].successful and 'restart' in fixed[0].reason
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
    one.  Whenever it gets through, it must not move a wheel: tagged with the sample
    published before the stall it is long stale; let through after the newest sample
    went out, it would look like that sample's answer, so it is dropped."""
    import threading

    from sensor_msgs.msg import JointState
    rover = make_node(executor, RoverSimNode, 'rover_sim', load_params(CONFIG, 'rover_sim'))
    probe = make_node(executor, Probe, 'probe')
    efforts = []
    probe.create_subscription(JointState, 'joint_states',
                              lambda m: efforts.append(m.effort[0]), 50)
    spin_until(executor, lambda: len(efforts) > 5 and probe.cmd_pub['left']
               .get_subscription_count() > 0, timeout_s=10)
    hold = threading.Thread(target=lambda: (rover._cond.acquire(), time.sleep(0.4),
                                            rover._cond.release()))
    hold.start()
    time.sleep(0.05)
    probe.cmd_pub['left'].publish(Float64(data=50.0))   # waits in DDS: nobody spins
    hold.join()
    end = time.monotonic() + 2.0                         # the relay catches up first
    while rover.skipped_samples == 0 and time.monotonic() < end:
        time.sleep(0.001)
    assert rover.skipped_samples > 0
    n = len(efforts)
    spin_until(executor, lambda: len(efforts) > n + 6, timeout_s=10)
    assert max(efforts[n:]) == 0.0
    assert rover.stall_dropped_commands == 1
    rover.safe_stop()
