"""cmd_vel to the wheel loops: the limits against closed forms, and the sim driven by twists."""

import math
import time

import pytest

from helpers import give_paper_wheel_loops, load_params, make_node, spin_until
from pip_rover_common.kinematics import DriveGeometry, body_velocity
from pip_rover_planner.twist import TwistLimits, TwistToWheels

G = DriveGeometry(0.1, 0.5)
T = 0.05


def _run(core, cmd, n, t0=0.0):
    out = []
    for k in range(n):
        t = t0 + k * T
        if cmd is not None:
            core.command(*cmd, t)
        out.append(core.step(t, T))
    return out


def test_acceleration_limit_ramps_and_velocity_limit_keeps_the_curvature():
    core = TwistToWheels(TwistLimits(geometry=G, max_linear_m_s=0.4, max_angular_rad_s=0.5,
                                     max_linear_accel_m_s2=0.2, max_angular_accel_rad_s2=10.0))
    # 1 m/s and 1 rad/s asked: both scaled by 0.4 (the linear limit binds), R = 1 m kept.
    out = _run(core, (1.0, 1.0), 200)
    v, w = core.twist
    assert v == pytest.approx(0.4) and w == pytest.approx(0.4)
    # The ramp: 0.2 m/s^2 at 20 Hz is 0.01 m/s per tick, with the turn in proportion.
    speeds = [body_velocity(a, b, G) for a, b in out[:5]]
    for k, (vk, wk) in enumerate(speeds, 1):
        assert vk == pytest.approx(0.01 * k) and wk == pytest.approx(0.01 * k)
    # The angular limit binds: 0.1 m/s and 2 rad/s -> scaled by 0.25, still R = 0.05 m.
    core2 = TwistToWheels(TwistLimits(geometry=G, max_angular_rad_s=0.5, min_wheel_speed_rad_s=-10.0,
                                      max_angular_accel_rad_s2=100.0, max_linear_accel_m_s2=100.0))
    _run(core2, (0.1, 2.0), 5)
    assert core2.twist == pytest.approx((0.025, 0.5))


def test_wheel_speed_limit_and_wheels_that_do_not_reverse():
    core = TwistToWheels(TwistLimits(geometry=G, max_linear_m_s=1.0, max_wheel_speed_rad_s=5.0,
                                     max_linear_accel_m_s2=100.0, max_angular_accel_rad_s2=100.0))
    wl, wr = _run(core, (0.8, 0.4), 3)[-1]
    assert max(wl, wr) == pytest.approx(5.0)
    v, w = body_velocity(wl, wr, G)
    assert w / v == pytest.approx(0.4 / 0.8)                 # the curvature kept
    wl, wr = _run(core, (-0.3, 0.0), 3)[-1]                  # reverse asked: the wheels stop
    assert (wl, wr) == (0.0, 0.0)


def test_a_timeout_is_a_stop_at_once_and_a_new_command_ramps_up_from_rest():
    core = TwistToWheels(TwistLimits(geometry=G, cmd_vel_timeout_s=0.5))
    _run(core, (0.3, 0.0), 60)                               # 3 s: at 0.3 m/s
    assert core.twist[0] == pytest.approx(0.3) and not core.stopped
    out = _run(core, None, 60, t0=60 * T)                    # silence from t = 3 s
    v = [body_velocity(a, b, G)[0] for a, b in out]
    first = v.index(0.0)                # 0.5 s after the last command (at t = 2.95 s)
    assert 9 <= first <= 10 and all(x == pytest.approx(0.3) for x in v[:first])
    assert v[first:] == [0.0] * (60 - first) and core.timed_out and core.stopped
    assert core.at_rest
    out = _run(core, (0.3, 0.0), 3, t0=10.0)                 # a new command: from rest
    assert [body_velocity(a, b, G)[0] for a, b in out] == pytest.approx([0.01, 0.02, 0.03])
    assert not core.stopped
    assert core.command(math.nan, 0.0, 10.0) == 'not finite' and core.rejected == 1


def test_a_commanded_stop_holds_until_a_zero_twist():
    core = TwistToWheels(TwistLimits(geometry=G))
    _run(core, (0.3, 0.0), 60)
    core.halt()
    out = _run(core, (0.3, 0.1), 20, t0=60 * T)             # the teleop goes on sending
    assert set(out) == {(0.0, 0.0)} and core.stopped and core.held == 20
    assert core.command(0.2, 0.0, 4.0) == 'halted'
    assert core.command(0.0, 0.0, 4.0) == '' and not core.halted   # a zero twist re-arms
    out = _run(core, (0.3, 0.0), 3, t0=4.05)
    assert [body_velocity(a, b, G)[0] for a, b in out] == pytest.approx([0.01, 0.02, 0.03])


def test_a_stamped_command_too_old_or_from_the_future_is_refused():
    """diff_drive_controller refuses a TwistStamped older by its stamp than its timeout;
    one stamped 10 s ago, in 1970 or an hour ahead drove the rover."""
    core = TwistToWheels(TwistLimits(geometry=G, cmd_vel_timeout_s=0.5,
                                     cmd_vel_stamp_tolerance_s=0.1))
    assert core.command(0.3, 0.0, 1.0, age_s=10.0) == 'stale'
    assert core.command(0.3, 0.0, 1.0, age_s=1.8e9) == 'stale'                 # 1970
    assert core.command(0.3, 0.0, 1.0, age_s=-3600.0) == 'future'
    assert (core.stale, core.future) == (2, 1)
    assert core.step(1.0, T) == (0.0, 0.0) and core.timed_out                # none taken
    assert core.command(0.3, 0.0, 1.0, age_s=0.4) == ''                       # within both
    assert core.command(0.3, 0.0, 1.0, age_s=-0.05) == ''
    assert core.command(0.3, 0.0, 1.0) == ''                                  # unstamped
    assert core.step(1.05, T) != (0.0, 0.0) and not core.timed_out


@pytest.mark.ros
def test_cmd_vel_drives_the_simulated_rover(executor):
    """twist_to_wheels, the two PIP controllers (the paper's gains) and rover_sim in fast
    mode: equalised on the controllers' closed loops, a straight command from rest holds
    the heading within 1 deg over 6 s (unequalised, the oracle below turns -33 deg); after the wheels
    settle the true body velocity is the commanded twist; and when the commands stop, or
    the node is disabled, the rover is below 0.02 m/s within 1 s (a stop: the controllers
    drive 0 at once)."""
    from geometry_msgs.msg import TwistStamped
    from rclpy.node import Node

    from helpers import ROOT
    from pip_rover_control.controller_node import PIPControllerNode
    from pip_rover_planner.twist_node import TwistToWheelsNode
    from pip_rover_sim.sim_node import RoverSimNode
    cfg = ROOT / 'config' / 'rover.yaml'
    controllers = [make_node(executor, PIPControllerNode, f'{side}_pip',
                             dict(load_params(cfg, f'{side}_pip'), lock_step=True,
                                  use_sim_time=True)) for side in ('left', 'right')]
    twist = make_node(executor, TwistToWheelsNode, 'twist_to_wheels',
                      {'use_sim_time': True, 'angular.z.max_velocity': 1.0})
    sim = make_node(executor, RoverSimNode, 'rover_sim',
                    dict(load_params(cfg, 'rover_sim'), fast=True, fast_timeout_s=0.5,
                         wait_for_nodes=['twist_to_wheels']))
    probe = Node('teleop', context=executor.context)
    executor.add_node(probe)
    pub = probe.create_publisher(TwistStamped, 'cmd_vel', 10)
    spin_until(executor, lambda: pub.get_subscription_count() > 0 and twist.core.filters)
    assert twist.core.slow == 'right'                # 104 samples to settle against 28

    def drive(v, w, seconds, trace=None):
        """Send (v, w) for ``seconds`` of sim time; ``trace`` gets (k, V, W) as it goes."""
        k_end = sim.plant.k + int(seconds / T)
        msg = TwistStamped()
        msg.twist.linear.x, msg.twist.angular.z = v, w

        def go():
            pub.publish(msg)
            if trace is not None and (not trace or trace[-1][0] != sim.plant.k):
                trace.append((sim.plant.k, *sim.plant.twist()))
            return sim.plant.k >= k_end
        spin_until(executor, go, timeout_s=60)
        return sim.plant.twist()
    drive(0.3, 0.0, 6.0)
    assert abs(math.degrees(sim.plant.pose.yaw)) < 1.0, sim.plant.pose
    V, W = drive(0.3, 0.0, 9.0)
    assert V == pytest.approx(0.3, abs=2e-3) and W == pytest.approx(0.0, abs=2e-3)
    trace = []
    V, W = drive(0.2, 0.3, 15.0, trace)
    assert V == pytest.approx(0.2, abs=2e-3) and W == pytest.approx(0.3, abs=5e-3)
    # The turn rate reaches the command (within 2 %) within the ramp (0.3 rad/s at
    # 1 rad/s^2: 0.3 s) plus the equalised loops' settling (the right wheel's, 104
    # samples), and stays there.
    k0 = trace[0][0]
    late = [k for k, _v, w in trace if abs(w - 0.3) > 0.02 * 0.3]
    assert max(late) - k0 <= round(0.3 / T) + 104, max(late) - k0     # 110 samples: 5.5 s
    # Commands stop (at 0.25 m/s and 0.2 rad/s): 0.5 s later the command times out, the
    # references go out as stops, the controllers drive 0 at once, and within 1 s of the
    # timeout the rover is below 0.02 m/s.
    drive(0.25, 0.2, 10.0)
    stops = [n.core.status.stops for n in controllers]      # 1 each: at rest at the start
    k_last = sim.plant.k
    spin_until(executor, lambda: sim.plant.k >= k_last + int(1.5 / T), timeout_s=60)
    V, W = sim.plant.twist()
    assert abs(V) < 0.02 and twist.core.timed_out
    assert [n.core.status.stops for n in controllers] == [x + 1 for x in stops]
    assert sim.lock_step.timeouts == 0
    # A commanded stop (~/stop) while the teleop still sends motion: the same stop, at
    # once, and it holds until a zero twist comes.
    from std_srvs.srv import Trigger
    client = probe.create_client(Trigger, 'twist_to_wheels/stop')
    drive(0.3, 0.0, 10.0)
    future = client.call_async(Trigger.Request())
    spin_until(executor, future.done)
    assert future.result().success, future.result().message
    V, W = drive(0.3, 0.0, 1.0)
    assert abs(V) < 0.02 and abs(W) < 0.05 and twist.core.halted and twist.core.held > 0
    assert [n.core.status.stops for n in controllers] == [x + 2 for x in stops]
    drive(0.0, 0.0, 0.2)
    V, _ = drive(0.3, 0.0, 3.0)                    # re-armed by the zero twist
    assert not twist.core.halted and V > 0.2
    # Disabled while driving: the same stop, at once. (Then no source sends references,
    # so each lock-step tick waits its fast_timeout_s for them.)
    drive(0.3, 0.0, 10.0)
    from rclpy.parameter import Parameter
    assert twist.set_parameters([Parameter('enabled', value=False)])[0].successful
    k_off = sim.plant.k
    spin_until(executor, lambda: sim.plant.k >= k_off + int(1.0 / T), timeout_s=60)
    V, W = sim.plant.twist()
    assert abs(V) < 0.02 and abs(W) < 0.05
    assert [n.core.status.stops for n in controllers] == [x + 3 for x in stops]


@pytest.mark.ros
def test_twist_to_wheels_refuses_stale_and_future_stamps_and_says_so_once(executor, capfd):
    from geometry_msgs.msg import TwistStamped
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from pip_rover_common import msgs
    from pip_rover_planner.twist_node import TwistToWheelsNode
    twist = make_node(executor, TwistToWheelsNode, 'twist_to_wheels', {})
    probe = Node('teleop', context=executor.context)
    executor.add_node(probe)
    pub = probe.create_publisher(TwistStamped, 'cmd_vel', 10)
    joints = probe.create_publisher(JointState, 'joint_states', 10)
    spin_until(executor, lambda: pub.get_subscription_count() and joints.get_subscription_count())
    now = probe.get_clock().now().nanoseconds

    def send(stamp_ns, times=3):
        for _ in range(times):
            msg = TwistStamped()
            msg.header.stamp = msgs.ns_to_stamp(stamp_ns)
            msg.twist.linear.x = 0.3
            pub.publish(msg)
        for _ in range(10):
            executor.spin_once(timeout_sec=0.01)
    send(now - 10 * 10 ** 9)
    send(10 ** 9)                                             # 1970
    send(now + 3600 * 10 ** 9)
    assert (twist.core.stale, twist.core.future) == (6, 3) and twist.core.timed_out
    send(0)                                                   # "now"
    assert twist.core.stale == 6 and twist.core.refused == ''            # taken
    err = capfd.readouterr().err
    assert err.count('cmd_vel refused: stamped') == 2          # once per kind, not per message
    assert 'older than cmd_vel_timeout 0.5 s' in err and 'ahead of this node' in err


@pytest.mark.ros
def test_disabled_while_driving_it_sends_a_stop_then_goes_silent(executor):
    """Disabled mid-motion, twist_to_wheels sends one stop (references 0, effort 0: the
    controllers drive 0 at once), then nothing while commands still come (not the last
    reference, which the wheels would keep until the controllers' timeout)."""
    from geometry_msgs.msg import TwistStamped
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from pip_rover_planner.twist_node import TwistToWheelsNode
    twist = make_node(executor, TwistToWheelsNode, 'twist_to_wheels', {})
    probe = Node('teleop', context=executor.context)
    executor.add_node(probe)
    got, stops = [], []
    probe.create_subscription(JointState, 'wheel/left/reference',
                              lambda m: (got.append(m.velocity[0]),
                                         stops.append(list(m.effort) == [0.0])), 100)
    pub = probe.create_publisher(TwistStamped, 'cmd_vel', 10)
    joints = probe.create_publisher(JointState, 'joint_states', 10)
    spin_until(executor, lambda: pub.get_subscription_count() and joints.get_subscription_count()
               and probe.count_publishers('wheel/left/reference'))

    def sample(n, drive):
        for _ in range(n):
            if drive:
                cmd = TwistStamped()
                cmd.twist.linear.x = 0.3
                pub.publish(cmd)
            js = JointState()
            js.header.stamp = probe.get_clock().now().to_msg()
            joints.publish(js)
            for _ in range(6):
                executor.spin_once(timeout_sec=0.005)
    spin_until(executor, lambda: sample(1, True) or (got and got[-1] == pytest.approx(3.0)),
               timeout_s=30)                                   # 0.3 m/s on r = 0.1 m
    assert twist.set_parameters([Parameter('enabled', value=False)])[0].successful
    got.clear()
    stops.clear()
    spin_until(executor, lambda: sample(1, True) or got, timeout_s=30)
    assert got == [0.0] and stops == [True]                    # one stop, at once
    n = len(got)
    sample(20, True)                                           # commands still come ...
    assert len(got) == n                                       # ... and nothing goes out


@pytest.mark.ros
def test_only_the_enabled_source_drives_the_wheels(executor):
    """path_planner enabled:=false and twist_to_wheels enabled: every reference on the wheel
    topics is the twist node's; swapped live, the planner plans anew and drives."""
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from pip_rover_planner.planner_node import PathPlannerNode
    from pip_rover_planner.twist_node import TwistToWheelsNode
    got = []
    probe = Node('listener', context=executor.context)
    executor.add_node(probe)
    for side in ('left', 'right'):
        probe.create_subscription(JointState, f'wheel/{side}/reference',
                                  lambda m, side=side: got.append((side, m.velocity[0])), 50)
    planner = make_node(executor, PathPlannerNode, 'path_planner', {'enabled': False})
    give_paper_wheel_loops(planner)
    twist = make_node(executor, TwistToWheelsNode, 'twist_to_wheels', {})
    joints = probe.create_publisher(JointState, 'joint_states', 10)   # the I/O node's samples

    def sample(done):
        js = JointState()
        js.header.stamp = probe.get_clock().now().to_msg()
        joints.publish(js)
        for _ in range(5):                  # the sample's callbacks: both nodes', the probe's
            executor.spin_once(timeout_sec=0.01)
        return done()
    spin_until(executor, lambda: sample(lambda: len(got) >= 40), timeout_s=20)
    assert all(value == 0.0 for _, value in got)          # the twist node, timed out: at rest
    assert twist.set_parameters([Parameter('enabled', value=False)])[0].successful
    # The hand-over: the planner may drive once the twist node has been silent for 0.5 s.
    (early,) = planner.set_parameters([Parameter('enabled', value=True)])
    assert not early.successful and '/twist_to_wheels drives the wheels' in early.reason
    silent_from = time.monotonic()
    spin_until(executor, lambda: sample(lambda: time.monotonic() - silent_from > 0.6),
               timeout_s=20)
    assert planner.set_parameters([Parameter('enabled', value=True)])[0].successful
    got.clear()
    spin_until(executor, lambda: sample(lambda: any(value > 0.0 for _, value in got)),
               timeout_s=20)
    assert planner.session.enabled and not twist.enabled


@pytest.mark.ros
def test_two_sources_at_once_the_controller_takes_one_and_refuses_the_other(executor, capfd):
    """Both path_planner and twist_to_wheels enabled: the wheels got 0 and the plan in
    turn, at 40 Hz.  A reference names its source, and a controller takes the first
    source heard and refuses the other's, counted, said once, and an ERROR on its
    diagnostics; once the holder is silent for 0.5 s the other takes the wheel."""
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from helpers import ROOT
    from pip_rover_common import ros_util as ru
    from pip_rover_control.controller_node import PIPControllerNode
    from pip_rover_planner.planner_node import PathPlannerNode
    from pip_rover_planner.twist_node import TwistToWheelsNode
    left = make_node(executor, PIPControllerNode, 'left_pip',
                     load_params(ROOT / 'config' / 'rover.yaml', 'left_pip'))
    twist = make_node(executor, TwistToWheelsNode, 'twist_to_wheels', {})
    planner = make_node(executor, PathPlannerNode, 'path_planner', {})
    give_paper_wheel_loops(planner)
    probe = Node('samples', context=executor.context)
    executor.add_node(probe)
    joints = probe.create_publisher(JointState, 'joint_states', 10)
    speed = probe.create_publisher(JointState, 'wheel/left/speed', 10)
    spin_until(executor, lambda: speed.get_subscription_count() > 0)

    def sample(done):
        js = JointState(name=['left_wheel_joint'], velocity=[0.0])
        js.header.stamp = probe.get_clock().now().to_msg()
        joints.publish(js)
        speed.publish(js)
        for _ in range(8):
            executor.spin_once(timeout_sec=0.005)
        return done()
    st = left.core.status
    spin_until(executor, lambda: sample(lambda: st.foreign_references >= 20), timeout_s=30)
    holder = left.core.sources.holder
    assert holder in ('/path_planner', '/twist_to_wheels')
    assert left._state()[0] == ru.ERROR and 'two sources' in left._state()[1]
    taken = st.references
    refused = st.foreign_references
    assert taken >= refused - 2                         # one of the two, every sample
    err = capfd.readouterr().err
    rival = ({'/path_planner', '/twist_to_wheels'} - {holder}).pop()
    assert err.count(f'{rival} sends references while {holder} drives') == 1, err
    # The holder goes quiet (disabled, at rest): the other takes the wheel.
    from rclpy.parameter import Parameter
    (planner if holder == '/path_planner' else twist).set_parameters(
        [Parameter('enabled', value=False)])
    spin_until(executor, lambda: sample(lambda: left.core.sources.holder == rival), timeout_s=30)


def test_the_limits_a_command_meets_are_named():
    """Closed forms: 1 m/s against 0.4 m/s; 2 rad/s against 0.5 rad/s; 0.8 m/s with
    0.4 rad/s puts the outer wheel at (0.8 + 0.4 * 0.25) / 0.1 = 9 rad/s, above 5; a
    reverse needs a wheel below 0."""
    lim = TwistLimits(geometry=G, max_linear_m_s=1.0, max_wheel_speed_rad_s=5.0,
                      max_linear_accel_m_s2=100.0, max_angular_accel_rad_s2=100.0)
    for cmd, named in (((0.3, 0.0), ()), ((0.8, 0.4), ('max_wheel_speed_rad_s',)),
                       ((-0.3, 0.0), ('min_wheel_speed_rad_s',)),
                       ((0.0, 0.5), ('min_wheel_speed_rad_s',)),        # a turn on the spot
                       ((2.0, 0.0), ('linear.x.max_velocity', 'max_wheel_speed_rad_s')),
                       ((0.1, 2.0), ('angular.z.max_velocity', 'min_wheel_speed_rad_s'))):
        core = TwistToWheels(lim)
        _run(core, cmd, 2)
        assert core.limited_by == named, cmd
        assert list(core.limits_by_name()) == list(named)
    core = TwistToWheels(TwistLimits(geometry=G))
    _run(core, (0.5, 0.0), 2)
    assert core.limits_by_name() == {'linear.x.max_velocity': 0.4} and core.asked == (0.5, 0.0)
    _run(core, None, 30, t0=1.0)                              # timed out: nothing is asked
    assert core.limited_by == () and core.asked == (0.0, 0.0)


@pytest.mark.ros
def test_limits_a_reverse_the_motion_and_a_cmd_vel_of_the_other_type_are_said(executor, capfd):
    """0.5 m/s is said once as limited by linear.x.max_velocity 0.4; a reverse is a WARN;
    timed out, the diagnostics say 'coming to rest' while the joint states still move and
    'at rest' once they stop; a Twist publisher against the TwistStamped subscription is
    one ERROR line that names use_stamped, and an ERROR state until it goes."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Twist, TwistStamped
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from pip_rover_common import msgs
    from pip_rover_planner.twist_node import TwistToWheelsNode
    twist = make_node(executor, TwistToWheelsNode, 'twist_to_wheels', {})
    probe = Node('teleop', context=executor.context)
    executor.add_node(probe)
    pub = probe.create_publisher(TwistStamped, 'cmd_vel', 10)
    joints = probe.create_publisher(JointState, 'joint_states', 10)
    states = []
    probe.create_subscription(DiagnosticArray, 'diagnostics',
                              lambda m: states.extend(s.message for s in m.status), 10)
    spin_until(executor, lambda: pub.get_subscription_count() and joints.get_subscription_count())
    k = [1]

    def sample(speed, cmd=None, n=5):
        """``n`` samples with both wheels at ``speed`` rad/s, each after the command."""
        for _ in range(n):
            if cmd is not None:
                msg = TwistStamped()
                msg.twist.linear.x = cmd
                pub.publish(msg)
            js = JointState(velocity=[speed, speed], effort=[0.0, 0.0])
            js.header.stamp = msgs.ns_to_stamp(k[0] * 50_000_000)
            joints.publish(js)
            k[0] += 1
            for _ in range(5):
                executor.spin_once(timeout_sec=0.01)

    sample(3.0, cmd=0.5, n=10)
    sample(3.0, cmd=-0.2, n=5)
    err = capfd.readouterr().err
    assert err.count('is limited by linear.x.max_velocity 0.4') == 1
    assert 'is limited by min_wheel_speed_rad_s 0: the wheels do not reverse' in err
    assert 'cmd_vel asks the wheels to reverse: not driven as asked' in states
    time.sleep(0.6)                                           # the command times out
    sample(3.0, n=5)                                          # the rover still rolls
    spin_until(executor, lambda: 'cmd_vel timed out: coming to rest' in states)
    sample(0.0, n=5)
    spin_until(executor, lambda: 'cmd_vel timed out: at rest' in states)
    # A teleop of the other type, as its own participant (one participant cannot hold
    # two types on one topic).
    import os

    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    try:
        teleop = rclpy.create_node('teleop_twist_keyboard', context=ctx)
        other = teleop.create_publisher(Twist, 'cmd_vel', 10)
        spin_until(executor, lambda: twist.mismatched, timeout_s=5.0)
        assert twist.mismatched == {'/teleop_twist_keyboard': 'geometry_msgs/msg/Twist'}
        spin_until(executor, lambda: any('another type' in s for s in states), timeout_s=5.0)
        err = capfd.readouterr().err
        assert err.count('/teleop_twist_keyboard publishes geometry_msgs/msg/Twist, but this '
                         'node takes geometry_msgs/msg/TwistStamped') == 1
        assert '-p use_stamped:=false' in err and 'stamped:=true' in err
        teleop.destroy_publisher(other)
        spin_until(executor, lambda: not twist.mismatched, timeout_s=5.0)
    finally:
        ctx.try_shutdown()


def test_equalised_references_drive_both_wheels_alike():
    """The oracle: scipy's lfilter through each wheel's own closed loop (the paper's
    gains). Equalised, the two wheels' speeds under equal references are the same to
    1e-9 rad/s and the heading stays 0; unequalised, the faster left wheel pulls ahead and
    the rover turns right by tens of degrees in 6 s (-33 deg)."""
    import numpy as np
    import scipy.signal

    from pip_rover_control.tdc import PAPER_MODELS, closed_loop_tf, lq_design
    from pip_rover_planner.wheel_loops import WheelLoop
    designs = {'left': lq_design(PAPER_MODELS['left'], [50, 1], 1),
               'right': lq_design(PAPER_MODELS['right'], [700, 1], 10)}
    loops = {s: WheelLoop(*closed_loop_tf(d), T) for s, d in designs.items()}
    headings = {}
    for equalise in (True, False):
        core = TwistToWheels(TwistLimits(geometry=G, equalise=equalise))
        core.set_loops(loops)
        refs = np.array(_run(core, (0.3, 0.0), 120))          # 6 s from rest
        speed = {s: scipy.signal.lfilter(loops[s].num, loops[s].den, refs[:, i])
                 for i, s in enumerate(('left', 'right'))}
        omega = (speed['right'] - speed['left']) * G.wheel_radius_m / G.track_m
        headings[equalise] = math.degrees(float(np.sum(omega) * T))
        if equalise:
            np.testing.assert_allclose(speed['left'], speed['right'], atol=1e-9)
    assert abs(headings[True]) < 1e-6 and headings[False] < -20.0, headings


@pytest.mark.ros
def test_the_planner_disabled_while_driving_stops_the_rover_within_a_second(executor):
    """path_planner, both controllers (the paper's gains), odometry and the fast-mode sim:
    at cruise on the mission's first straight, enabled:=false sends a stop, and 1 s later
    the rover is below 0.02 m/s (braking under the ramps through the right wheel's
    104-sample loop took seconds)."""
    from rclpy.parameter import Parameter

    from helpers import ROOT
    from pip_rover_control.controller_node import PIPControllerNode
    from pip_rover_planner.odometry_node import OdometryNode
    from pip_rover_planner.planner_node import PathPlannerNode
    from pip_rover_sim.sim_node import RoverSimNode
    cfg = ROOT / 'config' / 'rover.yaml'
    controllers = [make_node(executor, PIPControllerNode, f'{side}_pip',
                             dict(load_params(cfg, f'{side}_pip'), lock_step=True,
                                  use_sim_time=True)) for side in ('left', 'right')]
    make_node(executor, OdometryNode, 'odometry', {'use_sim_time': True})
    planner = make_node(executor, PathPlannerNode, 'path_planner', {'use_sim_time': True})
    sim = make_node(executor, RoverSimNode, 'rover_sim',
                    dict(load_params(cfg, 'rover_sim'), fast=True, fast_timeout_s=0.25,
                         wait_for_nodes=['path_planner']))
    # (0.25 s: with the suite's other worker busy, a node may take longer than 50 ms to
    # answer, and a tick stepped without its commands puts the rover off its cruise.
    # Disabled, no source sends references, and each of the last 20 ticks waits that long.)
    spin_until(executor, lambda: sim.plant.k >= int(8.0 / T), timeout_s=60)
    V, _ = sim.plant.twist()
    assert V == pytest.approx(0.4, abs=0.01)                       # cruising
    assert planner.set_parameters([Parameter('enabled', value=False)])[0].successful
    k_off = sim.plant.k
    spin_until(executor, lambda: sim.plant.k >= k_off + int(1.0 / T), timeout_s=60)
    V, W = sim.plant.twist()
    assert abs(V) < 0.02 and abs(W) < 0.05, (V, W)
    assert all(c.core.status.standstill and c.core.status.stops >= 1 for c in controllers)


@pytest.mark.ros
def test_a_stop_commanded_to_the_planner_stops_the_rover_within_a_second(executor):
    """path_planner's ~/stop at cruise: the references go out as stops, 1 s later the rover
    is below 0.02 m/s, and the plan ends as stopped with the reason, at INFO (asked for)."""
    from rclpy.node import Node
    from std_srvs.srv import Trigger

    from helpers import ROOT
    from pip_rover_control.controller_node import PIPControllerNode
    from pip_rover_planner.odometry_node import OdometryNode
    from pip_rover_planner.planner_node import PathPlannerNode
    from pip_rover_planner.session import COMMANDED_STOP
    from pip_rover_sim.sim_node import RoverSimNode
    cfg = ROOT / 'config' / 'rover.yaml'
    controllers = [make_node(executor, PIPControllerNode, f'{side}_pip',
                             dict(load_params(cfg, f'{side}_pip'), lock_step=True,
                                  use_sim_time=True)) for side in ('left', 'right')]
    make_node(executor, OdometryNode, 'odometry', {'use_sim_time': True})
    planner = make_node(executor, PathPlannerNode, 'path_planner', {'use_sim_time': True})
    sim = make_node(executor, RoverSimNode, 'rover_sim',
                    dict(load_params(cfg, 'rover_sim'), fast=True, fast_timeout_s=0.5,
                         wait_for_nodes=['path_planner']))      # (see the test above)
    probe = Node('operator', context=executor.context)
    executor.add_node(probe)
    client = probe.create_client(Trigger, 'path_planner/stop')
    spin_until(executor, lambda: sim.plant.k >= int(8.0 / T), timeout_s=60)
    assert sim.plant.twist()[0] == pytest.approx(0.4, abs=0.01)
    future = client.call_async(Trigger.Request())
    spin_until(executor, future.done)
    assert future.result().success, future.result().message
    k_off = sim.plant.k
    spin_until(executor, lambda: sim.plant.k >= k_off + int(1.0 / T), timeout_s=60)
    V, W = sim.plant.twist()
    assert abs(V) < 0.02 and abs(W) < 0.05, (V, W)
    assert all(c.core.status.standstill and c.core.status.stops >= 1 for c in controllers)
    spin_until(executor, lambda: planner.session.finished, timeout_s=60)
    st = planner.session.status
    assert st.phase == 'stopped' and st.stop_reason == COMMANDED_STOP
    assert planner.session.state() == ('info', f'stopped: {COMMANDED_STOP}')


def test_the_core_takes_the_wheel_loops_as_published_and_says_what_it_does():
    """A loop published again (a standstill change) changes nothing; a loop that cannot
    be a WheelLoop is ignored with a warning; with both, the references are equalised on
    the slower (the paper's right wheel), and equalise:=false undoes it."""
    from dataclasses import replace

    from pip_rover_control.tdc import PAPER_MODELS, closed_loop_tf, lq_design
    loops = {'left': closed_loop_tf(lq_design(PAPER_MODELS['left'], [50, 1], 1)),
             'right': closed_loop_tf(lq_design(PAPER_MODELS['right'], [700, 1], 10))}
    core = TwistToWheels(TwistLimits(geometry=G))
    assert core.set_wheel_loop('left', *loops['left'], T) == [] and core.filters is None
    assert core.set_wheel_loop('left', *loops['left'], T) == []
    (level, text), = core.set_wheel_loop('right', [0.0, 1.0], [1.0, -1.5], T)
    assert level == 'warn' and text.startswith('wheel/right/closed_loop ignored')
    assert set(core.loops) == {'left'} and core.filters is None
    said = core.set_wheel_loop('right', *loops['right'], T)
    assert said == [('info', "references equalised on the right wheel's loop (the slower): "
                             'equal references drive straight')]
    assert core.slow == 'right' and set(core.filters) == {'left', 'right'}
    assert core.set_wheel_loop('right', *loops['right'], T) == []      # the same loop again
    assert core.set_limits(replace(core.limits, equalise=False)) == [
        ('info', 'references unequalised (equalise false)')]
    assert core.filters is None


def test_the_core_says_a_refusal_once_per_kind_and_a_limit_once_per_change():
    core = TwistToWheels(TwistLimits(geometry=G, cmd_vel_timeout_s=0.5))
    assert core.refusal(core.command(0.1, 0.0, 0.0, age_s=2.0), 2.0) == [
        ('warn', 'cmd_vel refused: stamped 2.000 s ago, older than cmd_vel_timeout 0.5 s '
                 '(said once until it changes; counted on diagnostics)')]
    assert core.refusal(core.command(0.1, 0.0, 0.0, age_s=3.0), 3.0) == []     # the same kind
    (level, text), = core.refusal(core.command(math.nan, 0.0, 0.0), None)
    assert level == 'warn' and 'not finite' in text and core.rejected == 1 and core.stale == 2
    assert core.refusal(core.command(0.5, 0.0, 0.0), None) == []                # taken
    core.step(0.05, 0.05)
    assert core.limits_said() == [('info', 'cmd_vel (0.5 m/s, 0 rad/s) is limited by '
                                           'linear.x.max_velocity 0.4')]
    assert core.limits_said() == []                                            # no change
    assert core.state(True, True) == ('info', 'driving from cmd_vel, limited')
    core.command(-0.2, 0.0, 0.1)
    core.step(0.15, 0.05)
    (level, text), = core.limits_said()
    assert level == 'warn' and 'min_wheel_speed_rad_s 0: the wheels do not reverse' in text
    assert core.state(True, False)[0] == 'warn'
    core.step(1.0, 0.05)                                                       # timed out
    assert core.limits_said() == [('info', 'cmd_vel is driven as asked again (within every '
                                           'limit)')]
    assert core.state(True, True) == ('warn', 'cmd_vel timed out: coming to rest')
    assert core.state(False, False) == ('info', 'disabled')
