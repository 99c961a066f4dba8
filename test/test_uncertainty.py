"""The pose's uncertainty from the wheels' noise: measured by the controllers, taken by
odometry, honest against Monte Carlo, and propagated ahead for the planner's margin.

Cores only (no DDS); the oracles are the known noise a test draws, the odometry's own
recursion, and the chi-square distribution of a consistent estimator's NEES.
"""

import math

import numpy as np
import pytest
import scipy.stats

from pip_rover_common.kinematics import DriveGeometry, Pose2D, integrate_pose, wheels_from_twist
from pip_rover_control.tdc import PAPER_MODELS, TransferFunction
from pip_rover_control.tdc.model import ModelSimulator
from pip_rover_control.wheel import ControllerConfig, DesignSpec, WheelController
from pip_rover_planner.odometry import (NOISE_REPORT_DELAY_SAMPLES, OdometryConfig,
                                        OdometryIntegrator, WheelNoise,
                                        lateral_variance_ahead)

G = DriveGeometry(0.1, 0.5)
T = 0.05
T_NS = 50_000_000
DESIGNS = {'left': DesignSpec(q=(50.0, 1.0), r=1.0), 'right': DesignSpec(q=(700.0, 1.0), r=10.0)}


def _closed_loop(side, sigma, gain=1.0, samples=900, seed=1):
    """The paper's wheel under its PIP controller (the paper's gains), the true motor's
    gain ``gain`` times the model's, a tachometer of white noise ``sigma`` (rad/s); a
    step to 3 rad/s and back to 0."""
    m = PAPER_MODELS[side]
    c = WheelController(ControllerConfig(wheel=side, model=m, design=DESIGNS[side]))
    plant = ModelSimulator(TransferFunction(a=m.a, b=np.asarray(m.b) * gain, delay=m.delay,
                                            sample_time_s=m.sample_time_s, y_unit=m.y_unit))
    rng = np.random.default_rng(seed)
    to = c.config.rad_s_per_y
    reports = []
    for k in range(1, samples):
        c.on_reference(3.0 if 50 < k < 700 else 0.0, k * T_NS, k * T_NS)
        u = c.on_sample(plant.y * to + sigma * rng.standard_normal(), k * T_NS, k * T_NS)[0].u
        if c.take_noise_report():
            reports.append((k, c.loop_report().speed_noise_std_rad_s))
        plant.advance(u)
    return c, reports


@pytest.mark.parametrize('side', ['left', 'right'])
@pytest.mark.parametrize('sigma', [0.05, 0.2])
def test_the_controller_measures_the_tachometer_noise_from_its_models_residual(side, sigma):
    c, reports = _closed_loop(side, sigma)
    assert c.noise.std_rad_s == pytest.approx(sigma, rel=0.15)
    # The first report within 2 s and a few more, each one moved by more than 10 %.
    assert reports[0][0] <= 60 and len(reports) <= 6
    assert all(abs(b - a) > 0.1 * a for (_, a), (_, b) in zip(reports, reports[1:]))
    assert c.loop_report().speed_noise_std_rad_s == reports[-1][1]
    # The readings' own spread would count the wheel's answer to the noise as noise.
    raw = _readings(side, sigma)
    assert np.std(np.diff(raw)) / math.sqrt(2) > 1.15 * sigma


def _readings(side, sigma):
    m = PAPER_MODELS[side]
    c = WheelController(ControllerConfig(wheel=side, model=m, design=DESIGNS[side]))
    plant, rng, to = ModelSimulator(m), np.random.default_rng(2), c.config.rad_s_per_y
    out = []
    for k in range(1, 600):
        c.on_reference(3.0, k * T_NS, k * T_NS)
        y = plant.y * to + sigma * rng.standard_normal()
        out.append(y)
        plant.advance(c.on_sample(y, k * T_NS, k * T_NS)[0].u)
    return out[100:]


def test_the_noise_estimators_median_is_numpys():
    """The estimator's one-partition median is np.median's value, odd and even sizes."""
    from pip_rover_control.wheel import _median
    rng = np.random.default_rng(3)
    for n in [*range(1, 12), 39, 40, 399, 400]:
        for scale in (1e-4, 1.0, 1e4):
            a = rng.normal(size=n) * scale
            for x in (a, np.round(a, 1)):          # ties, as a quantised tachometer gives
                assert _median(x) == np.median(x), (n, scale)


@pytest.mark.parametrize('side', ['left', 'right'])
def test_a_model_gain_error_is_not_taken_for_noise(side):
    """The motor's gain 5 % or 10 % off its model's: the residual follows the command (a
    bias at speed, a slope on the ramps), which its differences take out.  The plain
    residual's spread counted the start ramp as 0.15 rad/s of noise on a noise-free
    tachometer, and the planner passed a metre wide for it."""
    c, _ = _closed_loop(side, 0.05, gain=1.05)
    assert c.noise.std_rad_s == pytest.approx(0.05, rel=0.15)
    for gain in (1.05, 0.9):
        c, reports = _closed_loop(side, 0.0, gain=gain)
        assert max(std for _, std in reports) < 0.005, reports


def test_wheel_noise_applies_a_report_ten_samples_on_and_rescales_the_first():
    """A report stamped at sample k applies from sample k + 10 (NOISE_REPORT_DELAY_SAMPLES),
    on the sample grid whatever the stamps' rounding."""
    assert NOISE_REPORT_DELAY_SAMPLES == 10
    noise = WheelNoise(0.05, T)
    noise.report('left', math.nan, 1.0)                  # nothing measured yet: ignored
    noise.report('left', 0.2, 1.0)
    for k in range(10):                                  # samples 1.0 .. 1.45: not yet
        assert noise.at(1.0 + k * T) == (0.05, 0.05) and noise.take_rescale() == 1.0
    assert noise.at(1.5 - 1e-9) == (0.2, 0.05)          # sample 1.5 s, its stamp rounded
    assert noise.take_rescale() == pytest.approx((0.04 + 0.0025) / (2 * 0.0025))
    noise.report('left', 0.1, 2.0)                       # a later report: no rescale
    assert noise.at(2.45) == (0.2, 0.05)
    assert noise.at(2.5) == (0.1, 0.05) and noise.take_rescale() == 1.0
    with pytest.raises(ValueError, match='left or right'):
        noise.report('middle', 0.1, 3.0)


def test_a_noise_report_that_comes_a_few_samples_late_changes_nothing():
    """In the graph a wheel's report (ClosedLoop) and the sim's next samples reach odometry
    on two topics, which DDS does not order: a report taken after up to nine of the samples
    that follow its stamp gives the same covariance, to the bit, as one taken at once."""
    def run(late: int) -> np.ndarray:
        odo = OdometryIntegrator(OdometryConfig(geometry=G, wheel_speed_noise_std_rad_s=0.05,
                                                sample_time_s=T))
        for k in range(60):
            if k == 41 + late:                             # on time: before sample 41
                odo.noise.report('left', 0.2, 40 * T)      # the report of sample 40
            odo.update(4.0 + 0.1 * math.sin(k / 7.0), 4.0, k * T)
        return odo.P.copy()

    on_time = run(0)
    for late in (1, 5, 9):
        assert np.array_equal(run(late), on_time), late
    assert not np.array_equal(run(10), on_time)           # the rule's own limit


def test_the_lateral_variance_ahead_is_the_integrators_own_recursion():
    for yaw, P0_steps, n in ((0.3, 50, 300), (-2.0, 7, 1), (1.0, 0, 450)):
        odo = OdometryIntegrator(OdometryConfig(geometry=G, wheel_speed_noise_std_rad_s=0.1),
                                 Pose2D(1.0, -2.0, yaw))
        for k in range(P0_steps + 1):
            odo.update(4.0, 4.0, k * T)
        P0 = odo.P.copy()
        for k in range(P0_steps + 1, P0_steps + 1 + n):
            odo.update(4.0, 4.0, k * T)
        across = np.array([-math.sin(yaw), math.cos(yaw)])
        want = across @ odo.P[:2, :2] @ across
        got = lateral_variance_ahead(P0, yaw, odo.twist_variance()[1], n * 0.4 * T, 0.4, T)
        assert got == pytest.approx(want, rel=1e-9, abs=1e-15)
    assert lateral_variance_ahead(np.diag([0.0, 0.01, 0.0]), 0.0, 1.0, -1.0, 0.4, T) == 0.01


def test_the_lateral_variance_ahead_bounds_the_integrators_with_a_radius_tolerance():
    """With a radius tolerance the integrator's own covariance ahead (the speed noise's and
    the geometry's it considers) is the closed form from rest, and below it from a pose
    whose covariance already holds some of the geometry's error."""
    cfg = OdometryConfig(geometry=G, wheel_speed_noise_std_rad_s=0.1, wheel_radius_std_rel=0.01,
                         track_std_rel=0.01)
    for yaw, before, n in ((0.3, 0, 300), (0.3, 60, 300), (-2.0, 120, 40)):
        odo = OdometryIntegrator(cfg, Pose2D(1.0, -2.0, yaw))
        odo.update(4.0, 4.0, 0.0)
        if before:
            for k in range(1, before + 1):
                odo.update(4.0 + 0.3 * math.sin(k / 9.0), 4.0, k * T)   # some turning, too
            odo.update(4.0, 4.0, (before + 1) * T)
            before += 1
        yaw = odo.pose.yaw
        P0 = odo.covariance()
        for k in range(before + 1, before + 1 + n):
            odo.update(4.0, 4.0, k * T)
        across = np.array([-math.sin(yaw), math.cos(yaw)])
        want = across @ odo.covariance()[:2, :2] @ across
        got = lateral_variance_ahead(P0, yaw, odo.twist_variance()[1], n * 0.4 * T, 0.4, T,
                                     0.01, G.track_m)
        if before == 0:
            assert got == pytest.approx(want, rel=1e-9)
        else:
            assert want <= got * (1 + 1e-12) and got < 1.5 * want, (got, want)
        without = lateral_variance_ahead(P0, yaw, odo.twist_variance()[1], n * 0.4 * T, 0.4, T)
        assert without < 0.9 * want


def _nees_mean(noise_told, noise_true, seeds=200):
    """Odometry over an S of arcs from exact wheel speeds plus white noise: the mean over
    ``seeds`` of the NEES at the end."""
    rng = np.random.default_rng(7)
    twists = [(0.4, 0.0)] * 100 + [(0.4, 0.3)] * 100 + [(0.4, -0.3)] * 100 + [(0.4, 0.0)] * 100
    wheels = np.array([wheels_from_twist(v, w, G) for v, w in twists])
    values = []
    for _ in range(seeds):
        odo = OdometryIntegrator(OdometryConfig(geometry=G, wheel_speed_noise_std_rad_s=noise_told))
        truth = Pose2D()
        noisy = wheels + noise_true * rng.standard_normal(wheels.shape)
        for k, (wl, wr) in enumerate(noisy):
            odo.update(wl, wr, k * T)
            if k:
                # The truth moves on the exact twist of the interval (the trapezoid of its
                # two samples' wheels is exact here: each interval's speeds are constant).
                v, w = twists[k - 1] if twists[k - 1] == twists[k] else (
                    0.4, 0.5 * (twists[k - 1][1] + twists[k][1]))
                truth = integrate_pose(truth, v, w, T)
        e = np.array([truth.x - odo.pose.x, truth.y - odo.pose.y,
                      math.remainder(truth.yaw - odo.pose.yaw, 2 * math.pi)])
        values.append(float(e @ np.linalg.solve(odo.P, e)))
    return float(np.mean(values)), seeds


def test_odometrys_covariance_is_honest_when_it_knows_the_noise_and_not_when_it_does_not():
    lo = scipy.stats.chi2.ppf(0.025, 3 * 200) / 200
    hi = scipy.stats.chi2.ppf(0.975, 3 * 200) / 200
    mean, _ = _nees_mean(0.1, 0.1)
    assert lo <= mean <= hi, (lo, mean, hi)
    mean, _ = _nees_mean(0.05, 0.2)                      # told a quarter of the noise
    assert mean > 10 * hi


def _nees_with_geometry(tolerance_told, tolerance_true, seeds=200):
    """Odometry over an S of arcs whose true radii and track are drawn about the stated
    ones with relative spread ``tolerance_true``, told ``tolerance_told``: the mean over
    ``seeds`` of the NEES at the end, and of each coordinate's own normalised error
    squared (x, y, yaw), from wheel speeds with a little white noise."""
    rng = np.random.default_rng(11)
    twists = [(0.4, 0.0)] * 100 + [(0.4, 0.3)] * 100 + [(0.4, -0.3)] * 100 + [(0.4, 0.0)] * 100
    wheels = np.array([wheels_from_twist(v, w, G) for v, w in twists])
    cfg = OdometryConfig(geometry=G, wheel_speed_noise_std_rad_s=0.02,
                         wheel_radius_std_rel=tolerance_told, track_std_rel=tolerance_told)
    values, each = [], []
    for _ in range(seeds):
        e_l, e_r, e_h = tolerance_true * rng.standard_normal(3)
        odo = OdometryIntegrator(cfg)
        truth = Pose2D()
        noisy = wheels + 0.02 * rng.standard_normal(wheels.shape)
        for k, (wl, wr) in enumerate(noisy):
            odo.update(wl, wr, k * T)
            if k:
                # The truth on the true geometry, from the true (noise-free) wheel speeds
                # of the interval (constant within it but at a change of arc: its mean).
                ml, mr = 0.5 * (wheels[k - 1] + wheels[k])
                vl, vr = G.wheel_radius_m * (1 + e_l) * ml, G.wheel_radius_m * (1 + e_r) * mr
                truth = integrate_pose(truth, 0.5 * (vl + vr), (vr - vl) / (G.track_m * (1 + e_h)),
                                       T)
        e = np.array([truth.x - odo.pose.x, truth.y - odo.pose.y,
                      math.remainder(truth.yaw - odo.pose.yaw, 2 * math.pi)])
        P = odo.covariance()
        values.append(float(e @ np.linalg.solve(P, e)))
        each.append(e * e / np.diag(P))
    return float(np.mean(values)), np.mean(each, axis=0)


def test_odometrys_covariance_is_honest_for_a_geometry_known_to_a_tolerance():
    """The geometry's error is no noise: it is the same all run, and it turns the heading
    in proportion to the distance (0.1 % on the radii here is 16 times the heading
    variance the speed noise makes). Considered, the NEES lies in its 95 % interval; told
    the geometry is exact, the covariance is far too small.

    The covariance is the error's to first order. At 1 % the heading is 13 degrees off
    over these 8 m (1 sigma), and the second-order error along the track (the cosine of
    that heading) lies in the covariance's thinnest direction: the NEES is 12.5, while
    each coordinate's own normalised error stays near 1 (1.18-1.25 over these draws)."""
    lo = scipy.stats.chi2.ppf(0.025, 3 * 200) / 200
    hi = scipy.stats.chi2.ppf(0.975, 3 * 200) / 200
    mean, _ = _nees_with_geometry(0.001, 0.001)
    assert lo <= mean <= hi, (lo, mean, hi)
    assert _nees_with_geometry(0.0, 0.001)[0] > 5 * hi
    mean, each = _nees_with_geometry(0.01, 0.01)
    assert mean > 3 * hi                                   # the linearisation shows in 3-D
    assert np.all((0.8 < each) & (each < 1.5)), each        # each coordinate keeps near 1
    cfg = OdometryConfig(geometry=G)
    assert OdometryIntegrator(cfg).S is None               # exact geometry: nothing kept


def test_the_speed_kalman_filter_is_the_riccati_recursions_steady_state():
    """The gain against the Riccati recursion iterated by hand (not scipy's DARE), the
    estimation error's variance against Monte Carlo, and the noise DC gains: small on an
    exact model, 1 with a bias state (unbiased at steady state: no smoothing left there)."""
    from pip_rover_control.tdc.estimator import SpeedKalman
    m = PAPER_MODELS['right']
    kf = SpeedKalman(m, 1.0, 0.01)
    a, b = float(m.denominator[1]), float(m.numerator[1])
    P = 1.0
    for _ in range(5000):                     # prior variance: P' = a^2 P'(1 - K) + Q
        K = P / (P + 1.0)
        P = a * a * P * (1.0 - K) + 0.01
    assert kf.K[0] == pytest.approx(P / (P + 1.0), rel=1e-9)
    rng = np.random.default_rng(3)
    x = u_prev = 0.0
    err = []
    for i in range(40_000):
        u = 10.0 * math.sin(i / 50.0)
        x = -a * x + b * u_prev + 0.1 * rng.standard_normal()
        err.append(x - kf.step(x + rng.standard_normal()))
        kf.command(u)
        u_prev = u
    assert np.var(err[100:]) == pytest.approx(P * (1.0 - kf.K[0]), rel=0.05)
    assert kf.noise_dc_gain() < 0.05
    biased = SpeedKalman(m, 1.0, 0.01, bias=True, bias_variance=1e-4)
    assert biased.noise_dc_gain() == pytest.approx(1.0, abs=1e-9)


def test_odometrys_covariance_step_is_the_jacobians_product():
    """The step written out in floats is F P F^T + G Q G^T as numpy's products give it
    (the Jacobians of the exact arc in the yaw at the start), to rounding."""
    from pip_rover_planner.odometry import _propagate
    rng = np.random.default_rng(8)
    for _ in range(500):
        A = rng.normal(size=(3, 3))
        P = A @ A.T * rng.uniform(1e-6, 1.0)
        ds, yaw, dt = rng.uniform(-0.05, 0.05), rng.uniform(-4.0, 4.0), rng.uniform(0.01, 0.2)
        var_v, var_w = rng.uniform(0.0, 1e-3, size=2)
        F = np.array([[1.0, 0.0, -ds * math.sin(yaw)], [0.0, 1.0, ds * math.cos(yaw)],
                      [0.0, 0.0, 1.0]])
        G = np.array([[dt * math.cos(yaw), 0.0], [dt * math.sin(yaw), 0.0], [0.0, dt]])
        want = F @ P @ F.T + G @ np.diag([var_v, var_w]) @ G.T
        np.testing.assert_allclose(_propagate(P, ds, yaw, dt, var_v, var_w), want,
                                   rtol=0, atol=1e-14 * np.max(np.abs(want)))
