"""Property-based fuzzing of every node's parameters and subscribed topics (hypothesis).

Parameters, generated from each node's own spec (values in and out of range, of the
wrong type, non-finite, of the wrong length, sequences of sets, one at a time as
``ros2 param set`` does, or atomically):

* no set raises inside rclpy or the node;
* after any sequence every held parameter is valid (the node's configuration builds
  from the held values) and the running state is the one they make;
* a controller still answers a speed sample at once.

Topics: random messages on each subscribed topic (NaN, inf, extremes, empty and wrong
lengths, wrong frames and names, any stamp) of the controller, odometry, the planner,
twist_to_wheels and rover_sim (in real time). No crash, nothing non-finite published,
no wheel reference beyond the planner's or twist node's limit, no command outside the
controller's drive limits, no drive applied outside the sim's.

wheel_io is left out: it needs a U12 (its I/O core is the sim's, fuzzed here).

The default profile (``scripts/test``) runs ``FUZZ_EXAMPLES`` examples per property
(the planner's, which replan on most sets, half as many); ``scripts/bench fuzz``
runs the ``long`` profile (HYPOTHESIS_PROFILE=long, 20 times as many).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import give_paper_wheel_loops, make_node, spin_until
from pip_rover_common.ros_util import parameter_values

pytestmark = pytest.mark.ros

FUZZ_EXAMPLES = 200
_common = dict(deadline=None, derandomize=True, print_blob=True,
               suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
settings.register_profile('default', max_examples=FUZZ_EXAMPLES, **_common)
settings.register_profile('long', max_examples=20 * FUZZ_EXAMPLES,
                          **{**_common, 'derandomize': False})
settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'default'))
PROFILE = settings.get_profile(os.environ.get('HYPOTHESIS_PROFILE', 'default'))

EXTREMES = [0.0, -0.0, 1e-300, -1e-300, 1e300, -1e300, 1.7e308, math.nan, math.inf, -math.inf]
WORDS = ['lq', 'poles', 'gains', 'matched', 'closed_loop', 'open_loop', 'left', 'right', 'rpm',
         'rad/s', 'percent', 'odom', 'map', '', 'x' * 300, '\u00e9\u0000?']


def floats_for(p):
    lo, hi = p.range if p.range is not None else (-1e6, 1e6)
    return st.one_of(st.floats(min_value=lo, max_value=hi),
                     st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(EXTREMES),
                     st.just(float(lo)), st.just(float(hi)))


def value_for(p):
    """Values for parameter ``p``: of its own type (in and out of range, non-finite,
    any length) and of every other type."""
    d = p.default
    wrong = st.one_of(st.booleans(), st.integers(-10 ** 6, 10 ** 6), st.sampled_from(WORDS),
                      st.lists(st.floats(allow_nan=True), max_size=4),
                      st.lists(st.sampled_from(WORDS), max_size=3))
    if isinstance(d, bool):
        own = st.booleans()
    elif isinstance(d, int):
        lo, hi = p.range if p.range is not None else (-10 ** 6, 10 ** 6)
        own = st.one_of(st.integers(int(lo), int(hi)), st.integers(-2 ** 63, 2 ** 63 - 1),
                        st.just(int(lo)), st.just(int(hi)))
    elif isinstance(d, float):
        own = floats_for(p)
    elif isinstance(d, str):
        own = st.one_of(st.sampled_from(WORDS), st.text(max_size=12))
    elif isinstance(d, list) and d and isinstance(d[0], str):
        own = st.lists(st.sampled_from(WORDS), max_size=4)
    else:
        n = len(d) if d else 2
        near = st.lists(st.floats(-2.0, 2.0), min_size=n, max_size=n)
        own = st.one_of(near, st.lists(st.floats(-1e3, 1e3), min_size=0, max_size=6),
                        st.lists(st.sampled_from(EXTREMES), min_size=1, max_size=4))
    return st.one_of(own, own, own, wrong)          # mostly its own type


def parameter_sets(spec, names=None):
    """A sequence of 1..3 changes; each is one parameter, or (atomically) two."""
    rows = [p for p in spec if names is None or p.name in names]
    change = st.sampled_from(rows).flatmap(lambda p: st.tuples(st.just(p.name), value_for(p)))
    step = st.tuples(st.booleans(), st.lists(change, min_size=1, max_size=2))
    return st.lists(step, min_size=1, max_size=3)


def apply_sets(node, steps):
    """Set as ros2 param set (one at a time) or atomically; a value rclpy cannot even
    type (a mixed list) is skipped, as the command line could not send it."""
    from rclpy.parameter import Parameter
    for atomic, changes in steps:
        try:
            params = [Parameter(name, value=value) for name, value in changes]
        except (TypeError, ValueError, AttributeError):
            continue
        if atomic:
            results = [node.set_parameters_atomically(params)]
        else:
            results = node.set_parameters(params[:1])
        for r in results:
            assert isinstance(r.successful, bool) and (r.successful or r.reason)


def held_is_valid_and_in_force(node, running):
    """The held parameters build (so each is valid) into the state the node runs."""
    built = node.build_held_configuration()
    assert repr(running(built)) == repr(running(None)), 'the running state is not the held one'


# --- parameters ------------------------------------------------------------------------


def test_controller_parameters(executor):
    from sensor_msgs.msg import JointState

    from pip_rover_common.msgs import wheel_message
    from pip_rover_control.controller_node import PARAMETERS, PIPControllerNode
    node = make_node(executor, PIPControllerNode, 'left_pip', {'wheel': 'left'})
    probe = _probe(executor)
    commands = listen(probe, JointState, 'wheel/left/command')
    speed = probe.create_publisher(JointState, 'wheel/left/speed', 10)
    spin_until(executor, lambda: speed.get_subscription_count() > 0)
    stamp = [10 ** 9]

    def running(built):
        if built is None:
            return (node.core.config, np.round(node.core.design.k, 12).tolist())
        return (built[0], np.round(built[1].k, 12).tolist())

    @given(parameter_sets(PARAMETERS))
    def prop(steps):
        apply_sets(node, steps)
        held_is_valid_and_in_force(node, running)
        assert list(node.get_parameter('gains').value) == pytest.approx(node.core.design.k.tolist())
        # It still answers a sample at once, within its limits.
        stamp[0] += 50_000_000
        before = len(commands)
        speed.publish(wheel_message('left_wheel_joint', stamp[0], velocity=1.0))
        spin_until(executor, lambda: len(commands) > before, timeout_s=1.0)
        u = commands[-1].effort[0]
        lim = node.core.config.limits
        assert math.isfinite(u) and lim.u_min <= u <= lim.u_max
    prop()


@pytest.mark.parametrize('which', ['twist_to_wheels', 'rover_sim', 'odometry'])
def test_node_parameters(executor, which):
    if which == 'twist_to_wheels':
        from pip_rover_planner.twist_node import PARAMETERS as spec
        from pip_rover_planner.twist_node import TwistToWheelsNode as cls
        overrides = {}
        running = (lambda n: lambda built: n.core.limits if built is None else built)
    elif which == 'rover_sim':
        from pip_rover_sim.sim_node import RoverSimNode as cls
        spec = None
        overrides = {'fast': True}
        running = (lambda n: lambda built: (n.sim_config, n.fix_config) if built is None else built)
    else:
        from pip_rover_planner.odometry_node import PARAMETERS as spec
        from pip_rover_planner.odometry_node import OdometryNode as cls
        overrides = {}
        running = None                      # every parameter is fixed: each set is refused
    node = make_node(executor, cls, which, overrides)
    spec = spec if spec is not None else node.spec
    held = parameter_values(node, [p.name for p in spec])

    @given(parameter_sets(spec))
    def prop(steps):
        apply_sets(node, steps)
        if running is None:
            assert parameter_values(node, [p.name for p in spec]) == held
        else:
            held_is_valid_and_in_force(node, running(node))
    prop()


def test_planner_parameters(executor):
    from pip_rover_planner.planner_node import PARAMETERS, PathPlannerNode
    node = make_node(executor, PathPlannerNode, 'path_planner', {})

    def running(built):
        if built is None:
            return (node.session.asked, node.session.obstacle, node.session.tracking)
        return (built.planning, built.obstacle, built.tracking)

    @settings(max_examples=max(10, PROFILE.max_examples // 2))
    @given(parameter_sets(PARAMETERS))
    def prop(steps):
        apply_sets(node, steps)
        held_is_valid_and_in_force(node, running)
        assert np.all(np.isfinite(node.session.plan.poses))
    prop()


# --- topics ------------------------------------------------------------------------------


def _probe(executor):
    """A plain node on the test's executor that publishes the fuzzed messages."""
    from rclpy.node import Node
    node = Node('probe', context=executor.context)
    executor.add_node(node)
    return node


def listen(node, msg_type, topic):
    """Record every ``msg_type`` on ``topic`` in the returned list."""
    got = []
    node.create_subscription(msg_type, topic, got.append, 100)
    return got


def stamps():
    from builtin_interfaces.msg import Time
    return st.builds(Time, sec=st.integers(-2 ** 31, 2 ** 31 - 1),
                     nanosec=st.integers(0, 999_999_999))


def reals():
    return st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(EXTREMES))


def joint_states(names):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header
    return st.builds(
        JointState, header=st.builds(Header, stamp=stamps(), frame_id=st.sampled_from(WORDS)),
        name=st.lists(st.sampled_from(names + WORDS[:3]), max_size=3),
        velocity=st.lists(reals(), max_size=3), position=st.lists(reals(), max_size=3),
        effort=st.lists(reals(), max_size=3))


def finite_msg(values):
    return all(math.isfinite(x) for x in values)


def test_controller_topics(executor):
    from sensor_msgs.msg import JointState

    from pip_rover_control.controller_node import PIPControllerNode
    node = make_node(executor, PIPControllerNode, 'left_pip', {'wheel': 'left'})
    probe = _probe(executor)
    commands = listen(probe, JointState, 'wheel/left/command')
    pubs = {t: probe.create_publisher(JointState, f'wheel/left/{t}', 10) for t in ('speed', 'reference')}
    spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs.values()))

    @given(st.lists(st.tuples(st.sampled_from(sorted(pubs)), joint_states(['left_wheel_joint'])),
                    min_size=1, max_size=4))
    def prop(msgs_):
        for topic, msg in msgs_:
            pubs[topic].publish(msg)
        for _ in range(3):
            executor.spin_once(timeout_sec=0.005)
        lim = node.core.config.limits
        for c in commands:
            assert finite_msg(c.effort) and all(lim.u_min <= u <= lim.u_max for u in c.effort)
        commands.clear()
    prop()


def test_odometry_topics(executor):
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    from pip_rover_planner.odometry_node import OdometryNode
    make_node(executor, OdometryNode, 'odometry', {})
    probe = _probe(executor)
    odom = listen(probe, Odometry, 'odom')
    pub = probe.create_publisher(JointState, 'joint_states', 10)
    spin_until(executor, lambda: pub.get_subscription_count() > 0)

    @given(st.lists(joint_states(['left_wheel_joint', 'right_wheel_joint']), min_size=1, max_size=4))
    def prop(msgs_):
        for msg in msgs_:
            pub.publish(msg)
        for _ in range(3):
            executor.spin_once(timeout_sec=0.005)
        for o in odom:
            p, t = o.pose.pose.position, o.twist.twist
            assert finite_msg([p.x, p.y, t.linear.x, t.angular.z, *o.pose.covariance])
        odom.clear()
    prop()


def _limit_check(refs, limit):
    for r in refs:
        assert finite_msg(r.velocity) and all(abs(w) <= limit + 1e-9 for w in r.velocity), r.velocity


def test_planner_topics(executor):
    from geometry_msgs.msg import Point32, PolygonStamped
    from nav_msgs.msg import Odometry
    from pip_rover_interfaces.msg import ClosedLoop
    from sensor_msgs.msg import JointState

    from pip_rover_common.ros_util import LATCHED
    from pip_rover_planner.planner_node import PathPlannerNode
    # Given both wheel loops, the planner is ready: every pose fuzzed is a sample answered.
    node = make_node(executor, PathPlannerNode, 'path_planner', {})
    give_paper_wheel_loops(node)
    probe = _probe(executor)
    refs = listen(probe, JointState, 'plan/wheel_reference')
    pubs = {'obstacle': probe.create_publisher(PolygonStamped, 'obstacle', 10),
            'odom': probe.create_publisher(Odometry, 'odom', 10),
            'loop': probe.create_publisher(ClosedLoop, 'wheel/left/closed_loop', LATCHED)}
    spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs.values()))
    polygons = st.builds(
        lambda frame, pts: _polygon(PolygonStamped, Point32, frame, pts),
        st.sampled_from(['odom', 'map', '']),
        st.lists(st.tuples(st.floats(width=32, allow_nan=True, allow_infinity=True),
                           st.floats(width=32, allow_nan=True, allow_infinity=True)), max_size=6))
    poses = st.builds(lambda frame, x, y, qz, stamp: _odom(Odometry, frame, x, y, qz, stamp),
                      st.sampled_from(['odom', 'map']), reals(), reals(), reals(), stamps())
    loops = st.builds(lambda n, d, t, top, rest: ClosedLoop(
                          wheel='left', num=n, den=d, sample_time_s=t, max_speed_rad_s=top,
                          standstill=rest),
                      st.lists(reals(), max_size=3), st.lists(reals(), max_size=3), reals(),
                      reals(), st.booleans())
    messages = st.one_of(polygons.map(lambda m: ('obstacle', m)), poses.map(lambda m: ('odom', m)),
                         loops.map(lambda m: ('loop', m)))

    @settings(max_examples=max(10, PROFILE.max_examples // 2))
    @given(st.lists(messages, min_size=1, max_size=4))
    def prop(msgs_):
        for topic, msg in msgs_:
            pubs[topic].publish(msg)
        for _ in range(3):
            executor.spin_once(timeout_sec=0.005)
        _limit_check(refs, node.session.cfg.max_wheel_speed_rad_s)
        answered[0] += len(refs)
        refs.clear()
        assert np.all(np.isfinite(node.session.plan.poses))
    answered = [0]
    prop()
    assert answered[0] > 0          # the poses were samples, answered


def _polygon(cls, point, frame, pts):
    msg = cls()
    msg.header.frame_id = frame
    msg.polygon.points = [point(x=x, y=y) for x, y in pts]
    return msg


def _odom(cls, frame, x, y, qz, stamp):
    msg = cls()
    msg.header.frame_id, msg.header.stamp = frame, stamp
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = qz, 1.0
    return msg


def test_twist_topics(executor):
    from geometry_msgs.msg import Twist, TwistStamped, Vector3
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    from pip_rover_planner.twist_node import TwistToWheelsNode
    node = make_node(executor, TwistToWheelsNode, 'twist_to_wheels', {})
    probe = _probe(executor)
    refs = listen(probe, JointState, 'wheel/left/reference')
    pub = probe.create_publisher(TwistStamped, 'cmd_vel', 10)
    spin_until(executor, lambda: pub.get_subscription_count() > 0)
    vectors = st.builds(Vector3, x=reals(), y=reals(), z=reals())
    twists = st.builds(lambda h, lin, ang: TwistStamped(header=h, twist=Twist(linear=lin, angular=ang)),
                       st.builds(Header, stamp=stamps(), frame_id=st.sampled_from(WORDS)),
                       vectors, vectors)

    @given(st.lists(twists, min_size=1, max_size=4))
    def prop(msgs_):
        for msg in msgs_:
            pub.publish(msg)
        for _ in range(4):
            executor.spin_once(timeout_sec=0.02)
        _limit_check(refs, node.core.limits.max_wheel_speed_rad_s)
        refs.clear()
    prop()


def test_sim_command_topics(executor):
    """rover_sim in real time (its device process running): random commands, some with the
    newest sample's stamp (which the gate takes), the rest with any stamp. The drive applied
    stays within the drive limits, and every speed published is finite."""
    from sensor_msgs.msg import JointState

    from pip_rover_common.msgs import stamp_to_ns
    from pip_rover_sim.sim_node import RoverSimNode
    sim = make_node(executor, RoverSimNode, 'rover_sim', {})
    probe = _probe(executor)
    joints = listen(probe, JointState, 'joint_states')
    speeds = listen(probe, JointState, 'wheel/left/speed')
    pubs = {s: probe.create_publisher(JointState, f'wheel/{s}/command', 10) for s in ('left', 'right')}
    spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs.values()) and speeds)
    lo, hi = sim.sim_config.left.u_min, sim.sim_config.left.u_max

    @settings(max_examples=max(10, PROFILE.max_examples // 4))
    @given(st.lists(st.tuples(st.sampled_from(sorted(pubs)), st.booleans(),
                              joint_states(['left_wheel_joint', 'right_wheel_joint'])),
                    min_size=1, max_size=4))
    def prop(msgs_):
        for side, newest, msg in msgs_:
            if newest and speeds:
                msg.header.stamp = speeds[-1].header.stamp
                msg.name = [f'{side}_wheel_joint']
            pubs[side].publish(msg)
        for _ in range(3):
            executor.spin_once(timeout_sec=0.01)
        for j in joints:
            assert finite_msg(j.velocity) and all(lo <= u <= hi for u in j.effort), j
        assert all(finite_msg(s.velocity) for s in speeds)
        assert stamp_to_ns(speeds[-1].header.stamp) > 0
        joints.clear()
        del speeds[:-1]
    prop()


def test_fusion_survives_any_fix():
    """Fixes of any position (NaN, inf, huge) and any covariance (negative, asymmetric,
    indefinite, NaN): each is refused at construction or fused, and the filter's state
    and covariance stay finite, symmetric and positive semi-definite."""
    from pip_rover_common.kinematics import DriveGeometry, Pose2D
    from pip_rover_planner.fusion import Fix, FusionConfig, PoseFusion
    f = PoseFusion(FusionConfig(geometry=DriveGeometry(0.1, 0.5)))
    k = [0]

    @settings(max_examples=PROFILE.max_examples)
    @given(st.lists(st.tuples(reals(), reals(), reals(), st.lists(reals(), min_size=4, max_size=4),
                              reals()), min_size=1, max_size=4))
    def prop(fixes):
        for x, y, yaw, (a, b, c, d), h in fixes:
            k[0] += 1
            f.predict(k[0] * 0.05, 4.0, 4.1)
            cov = np.zeros(36)
            cov[[0, 1, 6, 7]] = a, b, c, d
            cov[35] = h
            try:
                fix = Fix.from_pose_covariance(k[0] * 0.05, Pose2D(x, y, yaw), cov)
            except ValueError:
                continue
            f.add_fix(fix)
            assert np.all(np.isfinite(f.s)) and np.all(np.isfinite(f.P))
            np.testing.assert_allclose(f.P, f.P.T, atol=1e-9 * max(1.0, np.abs(f.P).max()))
            assert np.linalg.eigvalsh(f.P).min() >= -1e-9 * max(1.0, np.abs(f.P).max())
    prop()
