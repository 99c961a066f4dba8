"""The EKF that fuses pose fixes with wheel odometry (pip_rover_planner.fusion).

Oracles: Monte-Carlo spread against the filter's own covariance (NEES within its
chi-square bounds), the same fixes delivered on time and late (the result must
not differ), scipy's chi-square quantile for the gate, and rover_sim's plant with
a known radius error for the calibration.
"""

import math

import numpy as np
import pytest
import scipy.stats

from pip_rover_common.kinematics import DriveGeometry, Pose2D
from pip_rover_planner.fusion import Fix, FusionConfig, PoseFusion

G = DriveGeometry(0.1, 0.5)
T = 0.05


def _fix(t, x, y, std):
    return Fix(t, x, y, None, np.eye(2) * std ** 2)


def _truth_run(rng, n, w=(4.0, 4.2), sigma=0.05):
    """A constant-twist run: the true pose at each sample and the noisy wheel speeds.
    The noise is white per sample, as a tachometer's; its trapezoid mean per interval is
    then correlated, with the long-run variance sigma^2 that the filter assumes."""
    r, H = G.wheel_radius_m, G.track_m
    V, W = r * (w[0] + w[1]) / 2, r * (w[1] - w[0]) / H
    t = np.arange(n) * T
    yaw = W * t
    x, y = V / W * np.sin(yaw), V / W * (1 - np.cos(yaw))
    meas = np.array(w) + rng.normal(0.0, sigma, size=(n, 2))
    return t, np.column_stack([x, y, yaw]), meas


def test_nees_within_its_chi_square_bounds():
    """Consistency: over M Monte-Carlo runs the average normalised estimation error
    squared of the pose, (e' P^-1 e), lies in the two-sided 99 % chi-square interval of
    M * 3 degrees of freedom, at several instants between and right after fixes."""
    M, n, every, std = 200, 401, 20, 0.05
    rng = np.random.default_rng(7)
    checks = (99, 200, 201, 350, 400)
    nees = {k: [] for k in checks}
    # The gate would drop one good fix in a thousand by design: opened wide here.
    cfg = FusionConfig(geometry=G, wheel_speed_noise_std_rad_s=0.05, calibrate=False,
                       initial_pose_std_m=0.02, initial_heading_std_rad=0.02,
                       gate_probability=1 - 1e-9)
    for _ in range(M):
        t, truth, meas = _truth_run(rng, n)
        start = Pose2D(*(truth[0] + rng.normal(0, [0.02, 0.02, 0.02])))
        f = PoseFusion(cfg, start)
        for k in range(n):
            f.predict(t[k], *meas[k])
            if k and k % every == 0:
                z = truth[k, :2] + rng.normal(0, std, 2)
                assert f.add_fix(_fix(t[k], *z, std)) == 'applied'
            if k in nees:
                e = truth[k] - f.s
                nees[k].append(float(e @ np.linalg.solve(f.P, e)))
    lo, hi = scipy.stats.chi2.ppf([0.005, 0.995], M * 3) / M
    for k, vals in nees.items():
        assert lo <= np.mean(vals) <= hi, (k, np.mean(vals), lo, hi)


def test_outliers_are_gated_counted_and_not_applied():
    f = PoseFusion(FusionConfig(geometry=G, calibrate=False))
    for k in range(40):
        f.predict(k * T, 4.0, 4.0)
    before = (f.s.copy(), f.P.copy())
    assert f.add_fix(_fix(39 * T, f.s[0] + 5.0, f.s[1], 0.05)) == 'outlier'
    assert f.stats.outliers == 1 and f.stats.applied == 0
    np.testing.assert_array_equal(f.s, before[0])
    np.testing.assert_array_equal(f.P, before[1])
    # The gate is scipy's chi-square quantile: just inside it is applied.
    S = f.P[:2, :2] + np.eye(2) * 0.05 ** 2
    d = math.sqrt(scipy.stats.chi2.ppf(0.999, 2) * 0.98 * S[0, 0])
    assert f.add_fix(_fix(39 * T, f.s[0] + d, f.s[1], 0.05)) == 'applied'
    assert f.stats.last_nis == pytest.approx(d * d * np.linalg.inv(S)[0, 0])


def test_a_late_fix_is_applied_at_its_own_stamp():
    """The same fixes delivered on time, and 0.5 s late (after ten more samples, between
    two samples too): the final estimate is the same to rounding."""
    rng = np.random.default_rng(3)
    t, truth, meas = _truth_run(rng, 300)
    fixes = [(k, truth[k, :2] + rng.normal(0, 0.05, 2)) for k in range(20, 300, 20)]
    fixes += [(k + 0.4, truth[k, :2]) for k in (150, 230)]        # between two samples
    on_time, late = (PoseFusion(FusionConfig(geometry=G)) for _ in range(2))
    queue = []
    for k in range(300):
        for f in (on_time, late):
            f.predict(t[k], *meas[k])
        for kf, z in fixes:
            if k == math.ceil(kf):
                on_time.add_fix(_fix(kf * T, *z, 0.05))
                queue.append((k + 10, _fix(kf * T, *z, 0.05)))
        for due, fx in [q for q in queue if q[0] == k]:
            assert late.add_fix(fx) == 'applied'
    for due, fx in queue:
        if due >= 300:
            late.add_fix(fx)
    assert on_time.stats.applied == late.stats.applied == len(fixes)
    np.testing.assert_allclose(late.s, on_time.s, atol=1e-9)
    np.testing.assert_allclose(late.P, on_time.P, atol=1e-12)
    # A fix from before the history is dropped and counted.
    assert late.add_fix(_fix(0.0, 0.0, 0.0, 0.05)) == 'too old' and late.stats.too_old == 1


def test_radius_error_is_found_from_fixes():
    """rover_sim's plant with the right wheel 2 % larger than the nominal radius, driven
    round S-curves; 1 Hz fixes of 5 cm.  The filter finds the right radius to within
    0.5 %, and its standard error covers the error."""
    from pip_rover_planner.planner import Obstacle, PlannerConfig, plan_path
    from pip_rover_sim.plant import PAPER_MODELS, MotorConfig, RoverPlant, SimConfig
    rng = np.random.default_rng(5)
    true_r = 0.102
    plant = RoverPlant(SimConfig(left=MotorConfig(PAPER_MODELS['left']),
                                 right=MotorConfig(PAPER_MODELS['left'], radius_m=true_r),
                                 geometry=G, tach_noise_std_rad_s=0.05, seed=2))
    plan = plan_path(Pose2D(), Obstacle.cube(10.0, 0.3, 2.0), PlannerConfig(geometry=G))
    f = PoseFusion(FusionConfig(geometry=G))
    per_rad_s_to_percent = 1.0 / (PAPER_MODELS['left'].dc_gain * 2 * math.pi / 60)
    for k in range(plan.t.size + 100):
        m = plant.measured
        f.predict(k * T, m['left'], m['right'])
        if k % 20 == 0 and k:
            z = np.array([plant.pose.x, plant.pose.y]) + rng.normal(0, 0.05, 2)
            f.add_fix(_fix(k * T, *z, 0.05))
        i = min(k, plan.t.size - 1)
        # Open-loop drive at the references' steady-state command (wheel speeds follow).
        plant.step({'left': plan.omega_left[i] * per_rad_s_to_percent,
                    'right': plan.omega_right[i] * per_rad_s_to_percent})
    cal = f.calibration()
    est, std = cal['right_radius_m']
    assert abs(est - true_r) / true_r < 0.005, cal
    assert abs(est - true_r) < 3 * std
    assert abs(cal['left_radius_m'][0] - 0.1) / 0.1 < 0.005, cal


def test_rest_detector_stops_integrating_noise_at_zero_drive():
    from pip_rover_planner.odometry import RestDetector
    rest = RestDetector(0.5, T)                     # 10 samples
    out = [rest(0.3, -0.2, (0.0, 0.0)) for _ in range(12)]
    assert out[:9] == [(0.3, -0.2)] * 9 and out[9:] == [(0.0, 0.0)] * 3
    assert rest(0.3, -0.2, (5.0, 0.0)) == (0.3, -0.2)        # drive again: measured
    assert rest(0.3, -0.2, None) == (0.3, -0.2)              # no drive reported: measured
    assert RestDetector(0.0, T)(0.3, 0.1, (0.0, 0.0)) == (0.3, 0.1)


@pytest.mark.ros
def test_odometry_node_fuses_fixes_and_reports_the_calibration(executor):
    """The node end to end: joint states (with drive) and late fixes in frame map in, the
    fused pose on ``pose`` in frame map, ``odom`` from the wheels alone, outliers and
    frame errors counted, the radii on diagnostics."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from helpers import make_node, spin_until
    from pip_rover_common import msgs
    from pip_rover_planner.odometry_node import OdometryNode
    make_node(executor, OdometryNode, 'odometry', {'fix_topic': 'fix'})
    probe = Node('probe', context=executor.context)
    executor.add_node(probe)
    fused, odom, diags = [], [], []
    probe.create_subscription(Odometry, 'pose', fused.append, 100)
    probe.create_subscription(Odometry, 'odom', odom.append, 100)
    probe.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)
    js_pub = probe.create_publisher(JointState, 'joint_states', 100)
    fix_pub = probe.create_publisher(PoseWithCovarianceStamped, 'fix', 10)
    spin_until(executor, lambda: js_pub.get_subscription_count() and fix_pub.get_subscription_count()
               and probe.count_publishers('pose') and probe.count_subscribers('diagnostics') >= 0)

    def fix(k, x, frame='map'):
        m = PoseWithCovarianceStamped()
        m.header.stamp = msgs.ns_to_stamp(int(k * T * 1e9))
        m.header.frame_id = frame
        m.pose.pose.position.x = x
        m.pose.pose.orientation.w = 1.0
        cov = [0.0] * 36
        cov[0] = cov[7] = 0.05 ** 2
        cov[35] = 1e6                              # no heading
        m.pose.covariance = cov
        return m
    for k in range(60):                            # 1 rad/s: 0.1 m/s straight ahead
        js = JointState(name=['left_wheel_joint', 'right_wheel_joint'], velocity=[1.0, 1.0],
                        effort=[10.0, 10.0])
        js.header.stamp = msgs.ns_to_stamp(int(k * T * 1e9))
        js_pub.publish(js)
        if k == 50:                                 # the fix of sample 40, 0.5 s late
            fix_pub.publish(fix(40, 0.20 + 0.03))
        if k == 55:
            fix_pub.publish(fix(45, 9.0))           # an outlier
            fix_pub.publish(fix(45, 0.225, frame='odom'))   # another frame
        spin_until(executor, lambda: len(fused) > k, timeout_s=5)
    # Every sample's odometry, and a report that has seen both bad fixes (a change of state
    # is reported at once; the counters come with the next summary at the latest).
    spin_until(executor, lambda: len(odom) == 60 and diags and {
        kv.key: kv.value for kv in diags[-1].status[0].values}.get('rejected') == '1',
        timeout_s=5)
    assert fused[-1].header.frame_id == 'map' and odom[-1].header.frame_id == 'odom'
    assert odom[-1].pose.pose.position.x == pytest.approx(59 * T * 0.1, abs=1e-9)  # wheels alone
    # Pulled forward by the late fix, exactly as the core does with the same inputs.
    core = PoseFusion(FusionConfig(geometry=G))
    for k in range(60):
        core.predict(k * T, 1.0, 1.0)
        if k == 50:
            core.add_fix(Fix(40 * T, 0.23, 0.0, None, np.eye(2) * 0.05 ** 2))
    assert fused[-1].pose.pose.position.x == pytest.approx(core.s[0], abs=1e-12)
    assert fused[-1].pose.pose.position.x > 0.295 + 1e-3
    values = {kv.key: kv.value for kv in diags[-1].status[0].values}
    assert values['applied'] == '1' and values['outliers'] == '1' and values['rejected'] == '1'
    assert float(values['right_radius_m_std']) > 0 and 'track_m' in values


def test_a_fix_between_samples_is_applied_at_its_instant():
    """Straight ahead at 0.4 m/s, noise-free, the estimate 3 cm ahead of the truth, and one
    fix of the true position 0.4 of a sample after sample 150, delivered 10 samples late.
    The filter weighs the fix against its prediction *at the fix's instant*, so the
    estimate moves by the Kalman gain times (fix - prediction) exactly; weighed against
    sample 150's state (8 mm behind), it would move by 8 mm times the gain more."""
    f = PoseFusion(FusionConfig(geometry=G, calibrate=False, wheel_speed_noise_std_rad_s=0.0,
                                initial_pose_std_m=0.05), Pose2D(0.03, 0.0, 0.0))
    v = 0.4
    for k in range(200):
        f.predict(k * T, v / 0.1, v / 0.1)
        if k == 160:
            p_xx = f.P[0, 0]                         # no process noise: the same at 150.4
            assert f.add_fix(_fix(150.4 * T, v * 150.4 * T, 0.0, 0.05)) == 'applied'
    gain = p_xx / (p_xx + 0.05 ** 2)
    assert f.s[0] - v * 199 * T == pytest.approx(0.03 * (1 - gain), abs=1e-9)


def test_prediction_jacobians_match_finite_differences():
    """The EKF's state and input Jacobians against central differences of its own
    transition (the calibrated model, a turning rover)."""
    f = PoseFusion(FusionConfig(geometry=G))
    s = np.array([1.0, -0.5, 0.3, 0.101, 0.099, 0.51])
    P = np.zeros((6, 6))
    wl, wr, dt = 3.0, 4.5, T
    s1, _ = f._propagate(s, P, wl, wr, dt)
    F_num = np.empty((6, 6))
    for i in range(6):
        h = np.zeros(6)
        h[i] = 1e-7
        F_num[:, i] = (f._propagate(s + h, P, wl, wr, dt)[0] - f._propagate(s - h, P, wl, wr, dt)[0]) / 2e-7
    # The analytic F, read back from the covariance step: P1 = F P F' + Q with P = e_i e_i'.
    Q = f._propagate(s, np.zeros((6, 6)), wl, wr, dt)[1]
    for i in range(6):
        E = np.zeros((6, 6))
        E[i, i] = 1.0
        col = f._propagate(s, E, wl, wr, dt)[1] - Q
        np.testing.assert_allclose(np.outer(F_num[:, i], F_num[:, i]), col, atol=1e-9)
    # The input Jacobian: the pose block of Q is q J J' with J from differences in (wl, wr).
    q = f.config.wheel_speed_noise_std_rad_s ** 2

    def moved(dl, dr):
        return f._propagate(s, P, wl + dl, wr + dr, dt)[0]
    J = np.column_stack([(moved(1e-6, 0) - moved(-1e-6, 0)) / 2e-6,
                         (moved(0, 1e-6) - moved(0, -1e-6)) / 2e-6])
    np.testing.assert_allclose(Q[:3, :3], q * (J @ J.T)[:3, :3], atol=1e-12)
    np.testing.assert_array_equal(Q[:3, 3:], 0.0)
    assert s1[2] == pytest.approx(0.3 + (0.099 * 4.5 - 0.101 * 3.0) / 0.51 * dt)


@pytest.mark.ros
def test_odometry_reset_service_is_private(executor):
    """The reset service is the node's own, ``/odometry/reset`` (as ``ros2 service call``
    would reach it): the pose goes back to the initial one."""
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from helpers import make_node, spin_until
    from pip_rover_common import msgs
    from pip_rover_planner.odometry_node import OdometryNode
    odo = make_node(executor, OdometryNode, 'odometry', {})
    probe = Node('probe', context=executor.context)
    executor.add_node(probe)
    pub = probe.create_publisher(JointState, 'joint_states', 10)
    spin_until(executor, lambda: pub.get_subscription_count() > 0)
    for k in range(5):
        js = JointState(name=['left_wheel_joint', 'right_wheel_joint'], velocity=[1.0, 1.0])
        js.header.stamp = msgs.ns_to_stamp(int(k * T * 1e9))
        pub.publish(js)
    spin_until(executor, lambda: odo.core.pose.x > 0.0)
    client = probe.create_client(Trigger, '/odometry/reset')
    spin_until(executor, client.service_is_ready)
    future = client.call_async(Trigger.Request())
    spin_until(executor, future.done)
    assert future.result().success and odo.core.pose.x == 0.0


@pytest.mark.parametrize('pose, cov, why', [
    (Pose2D(float('nan'), 0.0, 0.0), np.diag([0.01, 0.01, 0, 0, 0, 1e6]), 'not finite'),
    (Pose2D(0.0, float('inf'), 0.0), np.diag([0.01, 0.01, 0, 0, 0, 1e6]), 'not finite'),
    (Pose2D(0.0, 0.0, float('nan')), np.diag([0.01, 0.01, 0, 0, 0, 0.01]), 'not finite'),
    (Pose2D(), np.diag([-1.0, -1.0, 0, 0, 0, 1e6]), 'positive semi-definite'),
    (Pose2D(), np.diag([0.01, -1.0, 0, 0, 0, 1e6]), 'positive semi-definite'),
    (Pose2D(), np.diag([0.01, 0.01, 0, 0, 0, 1e6]) + np.eye(6, k=1) * 0.5, 'not symmetric'),
])
def test_a_fix_that_is_not_finite_or_not_psd_is_refused(pose, cov, why):
    """A NaN position would make the fused pose NaN for good, and three fixes with a
    variance of -1 would pass the gate with a negative distance and throw the pose 12 m:
    each is refused."""
    with pytest.raises(ValueError, match=why):
        Fix.from_pose_covariance(1.0, pose, cov.ravel())
    C = np.array([[0.01, 0.02], [0.02, 0.01]])                  # symmetric, eigenvalue < 0
    with pytest.raises(ValueError, match='positive semi-definite'):
        Fix(1.0, 0.0, 0.0, None, C)
    with pytest.raises(ValueError, match='not finite'):
        Fix(float('nan'), 0.0, 0.0, None, np.eye(2))


def _moving(f, k0, n, w=4.0):
    for k in range(k0, k0 + n):
        f.predict(k * T, w, w)


def test_a_reset_while_moving_lets_the_next_fixes_place_the_rover():
    """~/reset at (9.2, -5.8) while fusing: with the initial prior at (0, 0) every correct
    fix after it would be gated, for good. Reset with known false: the next fixes are
    applied, and the pose is back within a fix's noise."""
    rng = np.random.default_rng(5)
    f = PoseFusion(FusionConfig(geometry=G))
    start = Pose2D(9.2, -5.8, 0.0)
    f.reset(start)
    v = 0.4

    def truth(t):
        return start.x + v * t, start.y

    _moving(f, 0, 200)
    for t in np.arange(1.0, 10.0, 1.0):
        f.add_fix(_fix(t, *(np.array(truth(t)) + rng.normal(0, 0.05, 2)), 0.05))
    calibration = f.s[3:].copy()
    f.reset(Pose2D(), known=False)
    np.testing.assert_array_equal(f.s[3:], calibration)           # the wheels did not change
    applied = f.stats.applied
    for k in range(200, 600):
        f.predict(k * T, 4.0, 4.0)
        if k % 20 == 0:
            t = k * T
            assert f.add_fix(_fix(t, *(np.array(truth(t)) + rng.normal(0, 0.05, 2)), 0.05)) \
                in ('applied', 'pending')
    assert f.stats.applied >= applied + 19 and f.gated_for_s() == 0.0
    x, y = truth(599 * T)
    assert math.hypot(f.s[0] - x, f.s[1] - y) < 0.1 and abs(f.s[2]) < math.radians(3)
    # Today's way, the initial prior at the wrong place, gates them all: the lock-out.
    g = PoseFusion(FusionConfig(geometry=G))
    _moving(g, 0, 200)
    g.reset(Pose2D())
    _moving(g, 200, 100)
    assert g.add_fix(_fix(299 * T, *truth(299 * T), 0.05)) == 'outlier'
    assert g.gated_for_s() == 0.0                  # one outlier: a run that spans nothing yet
    assert g.add_fix(_fix(299 * T, *truth(299 * T), 0.05)) == 'outlier'


def test_a_run_of_gated_fixes_is_measured_and_reported_warn_then_error(executor):
    """Every fix gated is itself a fault: the run's span is measured (reset by an applied
    fix), and the odometry node's state turns WARN after 5 s of it and ERROR after 15 s."""
    from helpers import make_node
    from pip_rover_common import ros_util as ru
    from pip_rover_planner.fusion import GATED_ERROR_S, GATED_WARN_S
    from pip_rover_planner.odometry_node import OdometryNode

    def at_rest_with_fixes(f, x_of, seconds, k0=0):
        """At rest at the origin; a fix at x_of(t) once a second: the span gated after
        each."""
        spans = []
        for k in range(k0, k0 + int(seconds / T)):
            f.predict(k * T, 0.0, 0.0)
            if k % 20 == 0 and k:
                f.add_fix(_fix(k * T, x_of(k * T), 0.0, 0.05))
                spans.append(f.gated_for_s())
        return spans
    f = PoseFusion(FusionConfig(geometry=G, calibrate=False))
    spans = at_rest_with_fixes(f, lambda t: 50.0, 8.0)
    assert spans == pytest.approx([float(i) for i in range(7)])
    at_rest_with_fixes(f, lambda t: 0.0, 2.0, k0=160)
    assert f.gated_for_s() == 0.0 and f.stats.applied == 2   # applied: the run is over
    node = make_node(executor, OdometryNode, 'odometry', {'fix_topic': 'sim/pose_fix'})
    levels = {}
    for k in range(int(20 / T)):
        node.fusion.predict(k * T, 0.0, 0.0)
        if k % 20 == 0 and k:
            node.fusion.add_fix(_fix(k * T, 50.0, 0.0, 0.05))
            levels[round(node.fusion.gated_for_s())] = node._state()
    assert levels[GATED_WARN_S - 1][0] == ru.OK and levels[GATED_WARN_S][0] == ru.WARN
    assert levels[GATED_ERROR_S - 1][0] == ru.WARN and levels[GATED_ERROR_S][0] == ru.ERROR
    assert 'every fix gated as an outlier for over 15 s' in levels[GATED_ERROR_S][1]
