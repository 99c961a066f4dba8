"""Diagnostics in diagnostic_updater's rhythm: a change of state is reported at once, a
summary once a second otherwise, and no log line repeats while a state lasts."""

import math
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState

from helpers import ROOT, load_params, make_node, spin_until
from pip_rover_common import ros_util as ru
from pip_rover_common.msgs import stamp_to_ns, wheel_message

pytestmark = pytest.mark.ros
CONFIG = ROOT / 'config' / 'rover.yaml'


class Listener(Node):
    """Records every diagnostic status with its arrival time (steady)."""

    def __init__(self, name, **kw):
        super().__init__(name, **kw)
        self.got = []
        self.create_subscription(DiagnosticArray, 'diagnostics', self._on, 100)

    def _on(self, msg):
        for st in msg.status:
            self.got.append((time.monotonic(), st.name, st.level, st.message))

    def of(self, prefix):
        return [g for g in self.got if g[1].startswith(prefix)]


def test_a_reporter_publishes_on_a_change_and_once_a_period(executor):
    node = make_node(executor, Node, 'reporting')
    listener = make_node(executor, Listener, 'listener')
    rep = ru.DiagnosticReporter(node, 'reporting: test', 'hw', period_s=0.5)
    spin_until(executor, lambda: rep._pub.get_subscription_count() > 0)
    assert rep.changed(ru.OK, 'fine') and rep.due() and rep.since_ns() == math.inf
    rep.publish(node.get_clock().now().to_msg(), ru.OK, 'fine', {'n': 1})
    assert not rep.changed(ru.OK, 'fine') and not rep.due()
    assert rep.changed(ru.WARN, 'fine') and rep.changed(ru.OK, 'other')
    time.sleep(0.5)
    assert rep.due()
    spin_until(executor, lambda: len(listener.got) == 1)
    assert listener.got[0][1:] == ('reporting: test', ru.OK, 'fine')


def test_a_pose_problem_is_one_state_whatever_its_numbers():
    from pip_rover_planner.session import problem_kind
    a = 'pose is 0.35 s old (more than tracking.max_pose_age_s 0.25)'
    b = 'pose is 1.2e+01 s old (more than tracking.max_pose_age_s 0.25)'
    assert problem_kind(a) == problem_kind(b) != problem_kind('no pose yet')


def test_the_watchdog_is_reported_at_once_not_at_the_next_summary(executor):
    """Real time: rover_sim's device loop reports a motor's watchdog holding it at 0 (and
    letting it go) when it happens.  The commands start and stop right after a summary,
    and each change must come long before the next summary, a second later (a report
    only once a second would not)."""
    rover = make_node(executor, ru_sim(), 'rover_sim', load_params(CONFIG, 'rover_sim'))
    listener = make_node(executor, Listener, 'listener')
    probe = make_node(executor, Node, 'controller_stand_in')
    cmd = {s: probe.create_publisher(JointState, f'wheel/{s}/command', 10) for s in ('left', 'right')}
    answering = {'on': False}

    def answer(msg):
        if answering['on']:
            for s in ('left', 'right'):
                cmd[s].publish(wheel_message(f'{s}_wheel_joint', stamp_to_ns(msg.header.stamp),
                                             effort=20.0))
    probe.create_subscription(JointState, 'wheel/left/speed', answer, 10)
    io = 'rover_sim: wheel I/O'
    try:
        spin_until(executor, lambda: len(listener.of(io)) >= 2, timeout_s=10)   # summaries
        n = len(listener.of(io))
        spin_until(executor, lambda: len(listener.of(io)) > n, timeout_s=3)       # one just came
        t_on = time.monotonic()
        answering['on'] = True
        spin_until(executor, lambda: any(g[0] > t_on for g in listener.of(io)), timeout_s=3)
        released = next(g for g in listener.of(io) if g[0] > t_on)
        assert released[0] - t_on < 0.5, 'the release came with a summary, not at once'
        assert 'no commands' not in released[3]     # (WARN if a counter rose meanwhile)
        t_off = time.monotonic()
        answering['on'] = False
        spin_until(executor, lambda: any(g[0] > t_off and g[2] == ru.WARN for g in listener.of(io)),
                   timeout_s=3)
        held = next(g for g in listener.of(io) if g[0] > t_off and g[2] == ru.WARN)
        assert 'watchdog' in held[3]
        assert held[0] - t_off < 0.5, 'the watchdog came with a summary, not at once'
        # And while nothing changes, one summary a second: no report per sample.
        t = time.monotonic()
        spin_until(executor, lambda: time.monotonic() - t > 2.2, timeout_s=5)
        assert len([g for g in listener.of(io) if g[0] > t]) <= 3
    finally:
        rover.safe_stop()


def ru_sim():
    from pip_rover_sim.sim_node import RoverSimNode
    return RoverSimNode


def test_odometry_says_once_that_it_rejects_samples_and_once_that_they_are_back(executor, capfd):
    """60 samples with a non-finite speed, then good ones: one WARN line, one INFO line,
    the WARN state on diagnostics at once, and OK again a second after the last bad one
    (not a WARN line at every 1 Hz report while it lasts)."""
    from pip_rover_planner.odometry_node import OdometryNode
    odo = make_node(executor, OdometryNode, 'odometry', {})
    listener = make_node(executor, Listener, 'listener')
    probe = make_node(executor, Node, 'wheels')
    pub = probe.create_publisher(JointState, 'joint_states', 100)
    spin_until(executor, lambda: pub.get_subscription_count() > 0)
    capfd.readouterr()

    def send(k, speed):
        msg = JointState(name=['left_wheel_joint', 'right_wheel_joint'],
                         velocity=[speed, 1.0], position=[0.0, 0.0])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 50_000_000, 1_000_000_000)
        pub.publish(msg)

    t0 = time.monotonic()
    for k in range(60):                                 # 2.5 s of bad samples
        send(k, math.nan)
        spin_until(executor, lambda k=k: odo.core.rejected == k + 1, timeout_s=5)
        time.sleep(max(0.0, t0 + 0.04 * k - time.monotonic()))
    name = 'odometry: odometry'
    warn = [g for g in listener.of(name) if g[2] == ru.WARN]
    assert warn and warn[0][0] - t0 < 0.5                # at once, not at the next summary
    k = 60
    spin_until(executor, lambda: (send(k, 1.0) or True) and any(
        g[2] == ru.OK for g in listener.of(name) if g[0] > warn[-1][0]), timeout_s=5)
    err = capfd.readouterr().err
    assert err.count('wheel samples rejected') == 1, err
    assert err.count('wheel samples usable again') == 1, err


def test_a_controller_reports_leaving_standstill_at_once(executor):
    from pip_rover_control.controller_node import PIPControllerNode
    ctrl = make_node(executor, PIPControllerNode, 'left_pip', load_params(CONFIG, 'left_pip'))
    listener = make_node(executor, Listener, 'listener')
    probe = make_node(executor, Node, 'io')
    speed = probe.create_publisher(JointState, 'wheel/left/speed', 10)
    ref = probe.create_publisher(JointState, 'wheel/left/reference', 10)
    spin_until(executor, lambda: speed.get_subscription_count() and ref.get_subscription_count())
    name = 'left_pip: PIP wheel controller'
    k = 0

    def sample():
        nonlocal k
        k += 1
        speed.publish(wheel_message('left_wheel_joint', k * 50_000_000, velocity=0.0))

    spin_until(executor, lambda: (sample() or True) and any(
        g[3] == 'at standstill' for g in listener.of(name)), timeout_s=5)
    t = time.monotonic()
    ref.publish(wheel_message('left_wheel_joint', 0, velocity=3.0))
    spin_until(executor, lambda: ctrl.core.status.references > 0, timeout_s=5)
    spin_until(executor, lambda: (sample() or True) and any(
        g[3] == 'running' and g[0] > t for g in listener.of(name)), timeout_s=5)
    running = next(g for g in listener.of(name) if g[3] == 'running' and g[0] > t)
    assert running[0] - t < 0.5
