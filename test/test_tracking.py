"""Pose tracking (pip_rover_planner: wheel_loops, cascade, expected_path, tracking) against closed forms and the wheel loops' own model.

Oracles: the linearised error dynamics' closed-form solution, the closed-loop
transfer functions (scipy.signal), eqs. (3)-(4), and the plant of rover_sim run
with the PIP laws (the cascade the check is about).
"""

import math
import time

import numpy as np
import pytest
import scipy.signal

from pip_rover_common.kinematics import DriveGeometry, Pose2D, body_velocity, integrate_pose, wrap_angle
from pip_rover_control.tdc import ActuatorLimits, PIPLaw, closed_loop_tf, lq_design
from pip_rover_control.tdc.model import Y_UNITS_TO_RAD_S
from pip_rover_planner.planner import Obstacle, PlannerConfig, plan_path
from pip_rover_planner.cascade import (
    TrackingConfig,
    TrackingGains,
    cascade_check,
    design_tracking,
    gains_from_spec,
)
from pip_rover_planner.expected_path import ExpectedPath, lag_trimmed_plan, led_samples
from pip_rover_planner.tracking import PlanTracker, PoseSample, limit_twist, pose_error, pose_problem
from pip_rover_planner.wheel_loops import SIDES, TrackingError, WheelLoop, equaliser
from pip_rover_sim.plant import PAPER_MODELS, MotorConfig, RoverPlant, SimConfig

G = DriveGeometry(0.1, 0.5)
T = 0.05
PAPER = {'left': lq_design(PAPER_MODELS['left'], [50, 1], 1),       # section 7, eq. (16)
         'right': lq_design(PAPER_MODELS['right'], [700, 1], 10)}
LOOPS = {s: WheelLoop(*closed_loop_tf(d), T) for s, d in PAPER.items()}
IDEAL = WheelLoop(np.array([0.0, 1.0]), np.array([1.0]), T)      # y_k = r_(k-1)


def test_equaliser_makes_the_fast_wheel_answer_like_the_slow_one():
    num, den = equaliser(LOOPS['right'], LOOPS['left'])
    r = np.r_[np.zeros(5), np.linspace(0, 4, 40), np.full(200, 4.0), np.linspace(4, 0, 40), np.zeros(300)]
    fast = scipy.signal.lfilter(LOOPS['left'].num, LOOPS['left'].den, scipy.signal.lfilter(num, den, r))
    slow = scipy.signal.lfilter(LOOPS['right'].num, LOOPS['right'].den, r)
    np.testing.assert_allclose(fast, slow, atol=1e-9)
    # A loop whose zero lies outside the unit circle cannot be inverted.
    nonmin = WheelLoop(np.array([0.0, 1.0, -2.0]) / -1.0, np.array([1.0, -0.5, 0.0]) , T)
    with pytest.raises(TrackingError, match='outside the unit circle'):
        equaliser(LOOPS['right'], nonmin)


def test_wheel_loop_metrics_match_the_design():
    for s, d in PAPER.items():
        assert LOOPS[s].settling_samples() == d.metrics.settling_samples
        assert LOOPS[s].dc_gain == pytest.approx(1.0)
        bw = LOOPS[s].bandwidth_rad_s()
        _, h = scipy.signal.freqz(LOOPS[s].num, LOOPS[s].den, worN=[bw * T])
        assert abs(h[0]) == pytest.approx(1 / math.sqrt(2), abs=2e-3)
    assert LOOPS['right'].bandwidth_rad_s() < LOOPS['left'].bandwidth_rad_s()


def test_mean_delay_is_the_impulse_responses_centre():
    """The closed form N'(1)/N(1) - D'(1)/D(1) against the impulse response's own first
    moment (lfilter); the paper's right loop lags by 27 samples, the left by 8."""
    for loop in (*LOOPS.values(), IDEAL, WheelLoop(np.array([0.0, 0.0, 0.3, 0.2]),
                                                   np.array([1.0, -0.6, 0.1]), T)):
        g = scipy.signal.lfilter(loop.num, loop.den, np.r_[1.0, np.zeros(4000)])
        assert loop.mean_delay_samples() == pytest.approx(np.dot(np.arange(g.size), g) / g.sum(),
                                                          rel=1e-9)
    assert IDEAL.mean_delay_samples() == 1.0
    assert round(LOOPS['right'].mean_delay_samples()) == 27
    assert round(LOOPS['left'].mean_delay_samples()) == 8
    cfg = TrackingConfig()
    assert design_tracking(LOOPS, cfg, 0.4).preview_samples == 27
    assert design_tracking(LOOPS, TrackingConfig(preview=False), 0.4).preview_samples == 0


def test_the_references_lead_the_plan_by_skipping_straight_samples_only():
    """The lead builds up one sample a tick on the first straight and then holds, so every
    turn of the plan is sent (the heading the references turn is the plan's) and the
    references never step: each tick moves one or two samples on."""
    cfg = PlannerConfig(geometry=G)
    plan = plan_path(Pose2D(), Obstacle.cube(10.0, 0.3, 2.0), cfg)
    n = plan.t.size
    led = led_samples(plan, 27, n + 50)
    step = np.diff(led)
    assert set(step[:n - 40].tolist()) <= {1, 2} and led[0] == 0 and led[-1] == n - 1
    ahead = led - np.arange(led.size)
    assert ahead.max() == 27 and np.all(np.diff(ahead[:n - 30]) >= 0)
    assert ahead[27] == 27                           # within 27 ticks, on the first straight
    straight = plan.omega_left == plan.omega_right
    skipped = np.setdiff1d(np.arange(n), led)
    assert skipped.size == 27 and straight[skipped].all()
    w = body_velocity(plan.omega_left, plan.omega_right, G)[1]
    assert w[led[:np.searchsorted(led, n - 1)]].sum() == pytest.approx(w.sum(), abs=1e-9)
    # No lead asked: every sample in turn.
    np.testing.assert_array_equal(led_samples(plan, 0, n), np.arange(n))


def _unicycle_run(gains, ey0, eth0, ex0, v_r, n, dt):
    """The tracking law on an ideal unicycle (no wheel lag) along the x axis, Euler-free:
    exact arcs at the commanded (v, omega)."""
    pose = Pose2D(-ex0, -ey0, -eth0)
    out = []
    for k in range(n):
        ref = Pose2D(v_r * k * dt, 0.0, 0.0)
        ex, ey, eth = pose_error(ref, pose)
        out.append((ex, ey, eth))
        v = v_r * math.cos(eth) + gains.k_x * ex
        w = v_r * (gains.k_y * ey + gains.k_theta * math.sin(eth))
        pose = integrate_pose(pose, v, w, dt)
    return np.array(out)


def test_tracking_law_error_dynamics_closed_form():
    """Kanayama's law linearised on a straight line: e_x decays as exp(-k_x t) and e_y
    obeys e_y'' + V k_theta e_y' + V^2 k_y e_y = 0; for the critically damped design of
    gains_from_spec, e_y(t) = e_y0 (1 + w_n t) exp(-w_n t) from rest in e_theta = 0."""
    wn, V, dt = 0.4, 0.4, 0.002
    gains = gains_from_spec(wn, 1.0, V)
    assert gains.k_y == pytest.approx((wn / V) ** 2) and gains.k_theta == pytest.approx(2 * wn / V)
    n = int(15 / dt)
    e = _unicycle_run(gains, ey0=0.01, eth0=0.0, ex0=0.01, v_r=V, n=n, dt=dt)
    t = np.arange(n) * dt
    np.testing.assert_allclose(e[:, 1], 0.01 * (1 + wn * t) * np.exp(-wn * t), atol=5e-5)
    np.testing.assert_allclose(e[:, 0], 0.01 * np.exp(-wn * t), atol=5e-5)
    # Under-damped: e_y = e_y0 exp(-zeta wn t) (cos wd t + zeta/sqrt(1-zeta^2) sin wd t).
    z = 0.5
    gains = gains_from_spec(wn, z, V)
    e = _unicycle_run(gains, ey0=0.01, eth0=0.0, ex0=0.0, v_r=V, n=n, dt=dt)
    wd = wn * math.sqrt(1 - z * z)
    want = 0.01 * np.exp(-z * wn * t) * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t))
    np.testing.assert_allclose(e[:, 1], want, atol=5e-5)


def test_cascade_check_passes_the_default_and_fails_a_fast_gain():
    d = design_tracking(LOOPS, TrackingConfig(), 0.4)
    assert d.slow == 'right' and d.spectral_radius < 1.0
    # Deliberately fast: a pose-loop bandwidth above the slow wheel loop's.
    fast = gains_from_spec(3.0, 1.0, 0.4)
    with pytest.raises(TrackingError, match='unstable'):
        cascade_check(fast, LOOPS['right'], 0.4)
    with pytest.raises(TrackingError, match='unstable'):
        design_tracking(LOOPS, TrackingConfig(bandwidth_rad_s=3.0), 0.4)
    # With ideal wheels the same gain is stable: the check is about the wheel loops.
    assert cascade_check(fast, IDEAL, 0.4, latency_samples=0) < 1.0


def test_gains_scheduled_on_the_speed_keep_the_cascades_poles():
    """Kanayama's lateral loop at speed V has the poles of the design speed's when its gains
    are the spec's at V (``TrackingDesign.gains_at``): e_y / V makes the two cascade matrices
    similar. The design's own gains at a quarter of the speed have slower poles."""
    from pip_rover_planner.cascade import cascade_matrix
    d = design_tracking(LOOPS, TrackingConfig(), 0.4)
    assert d.speed_m_s == 0.4 and d.gains_at(0.4) == (d.gains.k_y, d.gains.k_theta)
    assert d.gains_at(0.5) == (d.gains.k_y, d.gains.k_theta)
    k_y, k_theta = d.gains_at(0.1)
    assert k_y == pytest.approx(16 * d.gains.k_y) and k_theta == pytest.approx(4 * d.gains.k_theta)
    scheduled = TrackingGains(d.gains.k_x, k_y, k_theta)

    def poles(gains, V):
        return np.sort_complex(np.linalg.eigvals(cascade_matrix(gains, LOOPS['right'], V)))
    np.testing.assert_allclose(poles(scheduled, 0.1), poles(d.gains, 0.4), atol=1e-9)
    slow = np.max(np.abs(poles(d.gains, 0.1)))
    assert slow > np.max(np.abs(poles(d.gains, 0.4))) + 1e-3


def _cascade_sim(gains, loop, V, n):
    """The linearised loop simulated directly: errors -> corrections (one sample late) ->
    wheel loop (lfilter) -> errors by the trapezoid."""
    e = np.array([0.0, 0.05, 0.0])
    hist = [e.copy()]
    cv, cw = [], []
    dv = dw = np.zeros(0)
    prev = e.copy()
    for _ in range(n):
        cv.append(gains.k_x * prev[0])
        cw.append(V * (gains.k_y * prev[1] + gains.k_theta * prev[2]))
        dv = scipy.signal.lfilter(loop.num, loop.den, cv)
        dw = scipy.signal.lfilter(loop.num, loop.den, cw)
        a_v = dv[-1] if dv.size < 2 else 0.5 * (dv[-2] + dv[-1])
        a_w = dw[-1] if dw.size < 2 else 0.5 * (dw[-2] + dw[-1])
        prev = e.copy()
        e = e + T * np.array([-a_v, V * e[2], -a_w])
        hist.append(e.copy())
    return np.array(hist)


def test_cascade_check_agrees_with_a_direct_simulation():
    """Stable by the check <=> the simulated linear cascade decays; unstable <=> it grows."""
    ok = gains_from_spec(0.3, 1.0, 0.4)
    bad = gains_from_spec(2.5, 1.0, 0.4)
    assert cascade_check(ok, LOOPS['right'], 0.4) < 1.0
    with pytest.raises(TrackingError):
        cascade_check(bad, LOOPS['right'], 0.4)
    h_ok = _cascade_sim(ok, LOOPS['right'], 0.4, 2000)
    h_bad = _cascade_sim(bad, LOOPS['right'], 0.4, 2000)
    assert np.abs(h_ok[-200:]).max() < 1e-3
    assert np.abs(h_bad[-200:]).max() > 1.0


def test_limit_twist_keeps_the_curvature_above_and_the_turn_below():
    v, w, lim = limit_twist(0.6, 0.6, G, 0.0, 5.76)
    wl, wr = (v - w * 0.25) / 0.1, (v + w * 0.25) / 0.1
    assert lim and max(wl, wr) == pytest.approx(5.76) and w / v == pytest.approx(1.0)
    v, w, lim = limit_twist(0.0, 0.2, G, 0.0, 5.76)        # turn on the spot: pivot
    wl, wr = (v - w * 0.25) / 0.1, (v + w * 0.25) / 0.1
    assert lim and wl == pytest.approx(0.0) and w == pytest.approx(0.2)
    assert limit_twist(0.3, 0.1, G, 0.0, 5.76) == (0.3, 0.1, False)


def test_lag_trimmed_plan_expected_path_ends_at_the_goal():
    cfg = PlannerConfig(geometry=G)
    obs = Obstacle.cube(10.0, 0.3, 2.0)
    goal = plan_path(Pose2D(), obs, cfg).end_pose
    untrimmed = ExpectedPath.of(plan_path(Pose2D(), obs, cfg), LOOPS['right'], G)
    assert untrimmed.poses[-1][0] - goal.x > 0.05          # the lag's overshoot, ~10 cm
    plan, exp = lag_trimmed_plan(lambda trim: plan_path(Pose2D(), obs, cfg, end_trim_m=trim),
                                 goal, LOOPS['right'], G)
    x, y, yaw = exp.poses[-1]
    assert math.hypot(x - goal.x, y - goal.y) < 1e-3 and abs(yaw - goal.yaw) < math.radians(0.01)
    # The expected wheel speeds are the plan's references through the loop (its own oracle).
    want = scipy.signal.lfilter(LOOPS['right'].num, LOOPS['right'].den,
                                np.r_[plan.omega_left, np.zeros(exp.samples - plan.t.size)])
    np.testing.assert_allclose(exp.omega_left, want, atol=1e-12)
    # Handed the untrimmed plan, it plans the rest only, to the same plan and path.
    trims = []

    def make(trim):
        trims.append(trim)
        return plan_path(Pose2D(), obs, cfg, end_trim_m=trim)
    again, exp_again = lag_trimmed_plan(make, goal, LOOPS['right'], G,
                                        untrimmed=plan_path(Pose2D(), obs, cfg))
    assert 0.0 not in trims and len(trims) >= 1
    assert np.array_equal(again.poses, plan.poses) and np.array_equal(exp_again.poses, exp.poses)


def _mission(tracker_cfg=TrackingConfig(), gains=(1.0, 1.0), pose_hook=None, n=3000, on_tick=None,
             outputs=None):
    """rover_sim's plant under the paper's PIP laws, the tracker closing the pose loop on
    the true pose one sample late (as in lock step); ``outputs``: a list that takes each
    tick's TrackerOutput."""
    cfg = PlannerConfig(geometry=G, tracking_budget_m=tracker_cfg.max_cross_track_m)
    design = design_tracking(LOOPS, tracker_cfg, cfg.cruise_speed_m_s)
    obs = Obstacle.cube(10.0, 0.3, 2.0)
    goal = plan_path(Pose2D(), obs, cfg).end_pose
    tr = PlanTracker(design, tracker_cfg, G, T, cfg.max_wheel_speed_rad_s, cfg.max_accel_m_s2)
    plan, exp = lag_trimmed_plan(lambda trim: plan_path(Pose2D(), obs, cfg, end_trim_m=trim),
                                 goal, design.loops[design.slow], G, preview=tr.preview)
    tr.set_plan(plan, goal=goal, expected=exp)
    plant = RoverPlant(SimConfig(left=MotorConfig(PAPER_MODELS['left'], gain_mismatch=gains[0]),
                                 right=MotorConfig(PAPER_MODELS['right'], gain_mismatch=gains[1])))
    laws = {s: PIPLaw(PAPER[s].k, 1, limits=ActuatorLimits(0, 100)) for s in SIDES}
    per_rad_s = 1.0 / Y_UNITS_TO_RAD_S['rpm']
    prev, refs, weights = None, [], []
    for k in range(n):
        if on_tick is not None:
            on_tick(k, tr, design)
        out = tr.step(k, *((prev, '') if pose_hook is None else pose_hook(k, prev)))
        refs.append((out.omega_left, out.omega_right))
        if outputs is not None:
            outputs.append(out)
        weights.append(tr.status.weight)
        prev = PoseSample(plant.pose, k)          # the pose of sample k, used at tick k + 1
        y = plant.measured
        plant.step({s: laws[s].step(y[s] * per_rad_s, r * per_rad_s).u
                    for s, r in zip(SIDES, (out.omega_left, out.omega_right), strict=True)})
        if out.finished:
            break
    return tr, plant, goal, np.array(refs), np.array(weights)


def _plan_refs(tr, n):
    """The plan's references as the tracker sends them before any correction: each
    tick's led sample, 0 after the plan."""
    p = tr.plan
    out = np.zeros((n, 2))
    m = min(n, p.t.size)
    led = [tr.led_sample(k) for k in range(m)]
    out[:m, 0], out[:m, 1] = p.omega_left[led], p.omega_right[led]
    return out


@pytest.mark.parametrize('gains', [(1.0, 1.0), (1.1, 1.0), (1.0, 0.9)])
def test_paper_gains_reach_the_goal_with_tracking(gains):
    tr, plant, goal, _, _ = _mission(gains=gains)
    err = math.hypot(plant.pose.x - goal.x, plant.pose.y - goal.y)
    assert tr.status.phase == 'done' and tr.status.goal_reached
    assert err < 0.05 and abs(math.degrees(plant.pose.yaw - goal.yaw)) < 0.5


@pytest.mark.parametrize('offset_deg, below_noise_deg, turns', [
    (1.0, 0.0, True),       # noise-free wheels: turned for
    (1.0, 2.0, False),      # the turn's outer wheel would be below the noise: left be
    (3.0, 2.0, True),       # beyond it: turned for
])
def test_at_rest_the_tracker_turns_only_where_the_turn_is_above_the_wheel_noise(
        offset_deg, below_noise_deg, turns):
    """Once the expected motion is over the pose is reported ``offset_deg`` off in heading
    with a wheel-speed noise under which a turn for less than ``below_noise_deg`` asks the
    outer wheel (omega H / r on a pivot, omega = bandwidth sin e) for less than the noise:
    the turn on the spot starts only beyond that."""
    seen = []

    def hook(k, prev):
        if prev is None:
            return None, ''
        tr = hook.tr
        if tr is None or k < tr.expected.samples:
            return prev, ''
        noise = (math.sin(math.radians(below_noise_deg)) * G.track_m
                 * tr.design.bandwidth_rad_s / G.wheel_radius_m)
        p = prev.pose
        return PoseSample(Pose2D(p.x, p.y, p.yaw - math.radians(offset_deg)), prev.j, noise), ''

    def on_tick(k, tr, design):             # the correction of tick k - 1
        hook.tr = tr
        if k - 1 >= tr.expected.samples:
            seen.append(tr._correction[1])
    hook.tr = None
    tr, plant, goal, _, _ = _mission(pose_hook=hook, on_tick=on_tick)
    assert tr.status.phase == 'done' and seen
    assert bool(max(abs(w) for w in seen) > 1e-3) is turns           # rad/s
    if not turns:
        assert abs(math.degrees(plant.pose.yaw - goal.yaw)) < 0.5     # where it stood


def test_after_a_cut_tail_the_tracker_turns_under_the_wheel_noise_too():
    """The case the rule above leaves be (1 degree off, a turn for less than 2 asked below
    the wheel noise), but with the pose past the goal in the loops' tail: the tail is cut
    and the inner wheel stands at a stop, its controller driving 0 whatever its tachometer
    says, so nothing rectifies the noise into creep, and the turn is made."""
    seen, outs = [], []

    def hook(k, prev):
        tr = hook.tr
        if prev is None or tr is None or tr.status.phase != 'approach':
            return prev, ''
        noise = (math.sin(math.radians(2.0)) * G.track_m
                 * tr.design.bandwidth_rad_s / G.wheel_radius_m)
        g, p = tr.goal, prev.pose
        return PoseSample(Pose2D(g.x + 0.05 * math.cos(g.yaw), g.y + 0.05 * math.sin(g.yaw),
                                 p.yaw - math.radians(1.0)), prev.j, noise), ''

    def on_tick(k, tr, design):
        hook.tr = tr
        if tr.status.phase == 'approach':
            seen.append(tr._correction[1])
    hook.tr = None
    tr, _, _, _, _ = _mission(pose_hook=hook, on_tick=on_tick, outputs=outs)
    assert tr.status.phase == 'done'
    assert max(abs(w) for w in seen) > 1e-3                           # it turned
    assert [o.stop for o in outs if any(o.stop)] == [(True, False), (True, True)]


@pytest.mark.parametrize('past_m', [0.05, None])
def test_past_the_goal_in_the_loops_tail_the_references_drop_to_zero_at_once(past_m):
    """After the plan, while the wheel loops' tail is still expected to carry the rover,
    a pose at or past the goal along the track ends the tail: both references are 0
    from the next tick (the rover settles where it is), and that tick's go out as a stop
    (the controllers drive 0 at once, rather than track 0 down through their loops);
    without it (None) the tail runs on to the end of the expected path, with no stop."""
    ticks, outs = [], []

    def hook(k, prev):
        tr = hook.tr
        if prev is None or tr is None or tr.status.phase != 'approach' or past_m is None:
            return prev, ''
        g = tr.goal
        return PoseSample(Pose2D(g.x + past_m * math.cos(g.yaw), g.y + past_m * math.sin(g.yaw),
                                 g.yaw), prev.j), ''

    def on_tick(k, tr, design):
        hook.tr = tr
        if tr.status.phase == 'approach' and k < tr.expected.samples:
            ticks.append(k)
    hook.tr = None
    tr, _, _, refs, _ = _mission(pose_hook=hook, on_tick=on_tick, outputs=outs)
    tail = refs[ticks[0] + 1:tr.expected.samples]
    assert tail.size > 20                                  # samples of the tail, not none
    stops = [(k, out.stop) for k, out in enumerate(outs) if any(out.stop)]
    if past_m is None:
        assert np.all(tail > 0.0)                          # the loops' tail, to the end
        assert stops == []
    else:
        assert np.all(tail == 0.0) and tr.status.phase == 'done'
        # The tick of the cut, and no other; both wheels, as the goal's heading needs no
        # turn on the spot here.
        assert stops == [(ticks[0], (True, True))]


def test_a_turn_on_the_spot_after_a_cut_tail_is_a_stop_for_the_inner_wheel_then_both():
    """Past the goal with the heading 2 degrees off (the pose as an estimate would give it):
    the tail is cut, and on that tick the inner wheel of the turn on the spot gets its 0
    as a stop while the outer one starts the turn from its loop's state; from its aim
    (half the heading tolerance) the turn coasts on, and where it passes the goal heading
    it is stopped, both wheels (the outer one may still run at the tail's speed, which
    would carry the turn on)."""
    off = math.radians(2.0)
    outs, ticks = [], []

    def hook(k, prev):
        tr = hook.tr
        if prev is None or tr is None or tr.status.phase != 'approach':
            return prev, ''
        g, p = tr.goal, prev.pose
        return PoseSample(Pose2D(g.x + 0.05 * math.cos(g.yaw), g.y + 0.05 * math.sin(g.yaw),
                                 p.yaw + off), prev.j), ''

    def on_tick(k, tr, design):
        hook.tr = tr
        if tr.status.phase == 'approach':
            ticks.append(k)
    hook.tr = None
    tr, plant, goal, refs, _ = _mission(pose_hook=hook, on_tick=on_tick, outputs=outs)
    stops = [(k, out.stop) for k, out in enumerate(outs) if any(out.stop)]
    assert len(stops) == 2, stops
    (cut, first), (end, second) = stops
    assert cut == ticks[0]
    # The estimate's heading is 2 degrees left of the goal's: the turn is to the right,
    # on the right wheel; the left (outer) one turns.
    assert first == (False, True) and refs[cut, 0] > 0.0
    assert second == (True, True) and end > cut + 1 and np.all(refs[cut + 1:end, 0] > 0.0)
    assert np.all(refs[end:] == 0.0) and tr.status.phase == 'done'
    turned = math.degrees(wrap_angle(goal.yaw - plant.pose.yaw))
    # The estimate's 2 degrees, and a little past them: stopped at the aim, 1.75.
    assert 1.9 < turned < 2.3, turned


def test_open_loop_is_the_paper_and_misses():
    tr, plant, goal, _, w = _mission(TrackingConfig(mode='open_loop'))
    assert np.all(w == 0.0)
    assert math.hypot(plant.pose.x - goal.x, plant.pose.y - goal.y) > 10.0


def test_bad_pose_falls_back_to_open_loop_without_a_jump():
    """A pose that goes bad mid-run: the weight fades to 0 over blend_s, the references
    move by no more than one tick of the plan's own change plus the fade's share."""
    cfg = TrackingConfig(blend_s=1.0)

    def hook(k, prev):
        if 400 <= k < 460:
            return (None, 'pose is not finite')
        return (prev, '')
    tr, _, _, refs, w = _mission(cfg, pose_hook=hook, n=700)
    assert w[399] == pytest.approx(1.0) and w[459] == 0.0 and w[479] == pytest.approx(1.0)
    assert np.all(np.abs(np.diff(w)) <= T / cfg.blend_s + 1e-12)
    assert w[410] == pytest.approx(1.0 - 11 * T / cfg.blend_s)
    # No jump: the correction (references less the plan's own) changes smoothly, and in
    # open loop it is 0.
    corr = refs - _plan_refs(tr, refs.shape[0])
    assert np.abs(np.diff(corr[380:500], axis=0)).max() < 0.05
    assert np.all(corr[420:460] == 0.0)
    assert tr.status.phase == 'plan'
    assert 'not finite' in pose_problem(Pose2D(math.nan, 0, 0), None, 'odom', 'odom', 0.0, 1.0)
    assert 'covariance' in pose_problem(Pose2D(), [math.inf], 'odom', 'odom', 0.0, 1.0)
    assert 'frame' in pose_problem(Pose2D(), None, 'map', 'odom', 0.0, 1.0)
    assert 'old' in pose_problem(Pose2D(), None, 'odom', 'odom', 2.0, 1.0)
    assert pose_problem(Pose2D(), None, 'odom', 'odom', 0.1, 1.0) == ''


def test_cross_track_beyond_the_bound_replans_then_stops_the_rover():
    """A pose that jumps 0.3 m sideways (beyond max_cross_track_m 0.1) and stays there (this
    harness does not replan): the tracker asks for a new plan max_replans times, then the
    rover brakes at the plan's deceleration and stays at 0."""
    def hook(k, prev):
        if prev is not None and k >= 300:
            p = prev.pose
            return (PoseSample(Pose2D(p.x, p.y + 0.3, p.yaw), prev.j), '')
        return (prev, '')
    asked = []

    def on_tick(k, tr, design):
        asked.append(tr.status.replans)
    tr, plant, _, refs, _ = _mission(TrackingConfig(max_replans=2), pose_hook=hook, n=1500,
                                     on_tick=on_tick)
    assert tr.status.phase == 'stopped' and 'after 2 replans' in tr.status.stop_reason
    assert asked[300] == 0 and asked[301] == 1 and asked[302] == 2
    assert tr.status.goal_reached is False
    v = np.array([body_velocity(a, b, G)[0] for a, b in refs])
    k0 = 303                                      # the tick after the second replan
    assert np.all(np.diff(v[k0:]) <= 1e-12) and v[-1] == 0.0
    assert np.all(np.diff(v[k0:]) >= -0.2 * T - 1e-12)


def test_mode_switch_is_bumpless():
    """tracking.mode switched live, closed -> open -> closed, mid-run: the weight ramps at
    T / blend_s and the references move no more than the plan's own steps allow."""
    def on_tick(k, tr, design):
        if k == 500:
            tr.reconfigure(design, TrackingConfig(mode='open_loop'))
        elif k == 560:
            tr.reconfigure(design, TrackingConfig())
    tr, _, _, refs, w = _mission(n=1000, on_tick=on_tick)
    assert w[499] == 1.0 and w[519] == pytest.approx(0.0) and w[559] == 0.0
    assert w[579] == pytest.approx(1.0)
    assert np.all(np.abs(np.diff(w)) <= T / 1.0 + 1e-12)
    corr = refs - _plan_refs(tr, refs.shape[0])
    # (to tick 600: the first arc's curvature step comes at 602, which the equalised
    # references round while the plan's step)
    assert np.abs(np.diff(corr[480:600], axis=0)).max() < 0.05
    assert np.all(corr[520:560] == 0.0)
    assert tr.status.phase == 'plan'
    with pytest.raises(ValueError, match='tracking.mode'):
        TrackingConfig(mode='sideways')
    with pytest.raises(ValueError):
        TrackingGains(-1.0, 1.0, 1.0)


def test_track_design_cli_prints_the_planners_design(tmp_path):
    """track_design on the paper's params file: the same design as the core's on the
    paper's gains, and an unstable specification is one line with exit code 2."""
    import json
    import subprocess

    from helpers import ROOT, executable, run_cli
    exe = executable('pip_rover_planner', 'track_design')
    res = subprocess.run([exe, '--config', str(ROOT / 'config' / 'rover.yaml'), '--json'],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    d = design_tracking(LOOPS, TrackingConfig(), 0.4)
    assert out['slow_wheel'] == 'right' and out['settling_samples'] == {'left': 28, 'right': 104}
    assert out['k_x'] == pytest.approx(d.gains.k_x) and out['k_theta'] == pytest.approx(d.gains.k_theta)
    assert out['spectral_radius'] == pytest.approx(d.spectral_radius)
    # The refusal: its main in this process (the executable is the one above).
    res = run_cli('pip_rover_planner', 'track_design', '--config', ROOT / 'config' / 'rover.yaml',
                  '--bandwidth', '3', check=False)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    assert 'unstable' in res.stderr


def test_plans_stay_within_the_wheels_reach():
    """Drive limited to 30 %: the right motor reaches 1.2775 rpm/% x 30 = 38.3 rpm = 4.01 rad/s,
    so the planner plans with wheel speeds up to 90 % of that and cruises at 80 % of those;
    every wheel reference of the plan is then within reach."""
    from pip_rover_planner.session import within_reach
    cfg = PlannerConfig(geometry=G)
    reach = {'left': 1.2639 / 0.75 * 30 * 2 * math.pi / 60, 'right': 0.9572 / 0.7493 * 30 * 2 * math.pi / 60}
    assert within_reach(cfg, {'left': 100.0, 'right': 100.0}) == cfg
    assert within_reach(cfg, {'left': 1.0}) == cfg                       # one wheel unknown
    lim = within_reach(cfg, reach)
    assert lim.max_wheel_speed_rad_s == pytest.approx(0.9 * reach['right'])
    assert lim.cruise_speed_m_s == pytest.approx(0.8 * 0.9 * reach['right'] * 0.1)
    plan = plan_path(Pose2D(), Obstacle.cube(10.0, 0.3, 2.0), lim)
    assert plan.status == 'avoid'
    assert max(plan.omega_left.max(), plan.omega_right.max()) <= lim.max_wheel_speed_rad_s + 1e-9


def loop_message(side, design):
    """A controller's ClosedLoop for ``design``, as pip_controller publishes it."""
    from pip_rover_common import msgs
    num, den = closed_loop_tf(design)
    return msgs.closed_loop(side, num, den, T, settling_samples=design.metrics.settling_samples,
                            gains=design.k, max_speed_rad_s=math.inf, standstill=False,
                            stamp_ns=0)


@pytest.mark.ros
def test_tracking_mode_switches_live_and_open_loop_plans_the_papers_plan(executor):
    """ros2 param set /path_planner tracking.mode open_loop: accepted, in force at once, and
    the plan made anew as the paper's (no lag trim, no tracking budget: its pass is nearer
    the obstacle); another tracking parameter keeps the plan; a bad mode or an unstable
    bandwidth is refused and changes nothing."""
    from rclpy.parameter import Parameter

    from helpers import make_node, spin_until
    from pip_rover_planner.planner_node import PathPlannerNode
    planner = make_node(executor, PathPlannerNode, 'path_planner', {})
    for side, d in PAPER.items():              # the controllers' closed loops, as they publish them
        planner._on_closed_loop(side, loop_message(side, d))
    spin_until(executor, lambda: planner.session.design is not None)
    plan = planner.session.plan
    ok = planner.set_parameters([Parameter('tracking.mode', value='open_loop')])
    assert ok[0].successful and planner.session.tracker.config.mode == 'open_loop'
    paper = planner.session.plan
    assert paper is not plan and paper.min_clearance_m < plan.min_clearance_m - 0.15
    assert planner.set_parameters([Parameter('tracking.damping', value=0.9)])[0].successful
    assert planner.session.plan is paper
    bad = planner.set_parameters([Parameter('tracking.mode', value='sideways')])
    assert not bad[0].successful and 'tracking.mode' in bad[0].reason
    bad = planner.set_parameters([Parameter('tracking.bandwidth_rad_s', value=3.0)])
    assert not bad[0].successful and 'unstable' in bad[0].reason
    assert planner.session.tracker.config.mode == 'open_loop' and planner.session.design.bandwidth_rad_s < 1.0


@pytest.mark.ros
def test_a_samples_pose_brings_the_references_of_the_next_sample(executor):
    """The one clock: the pose of sample k brings the references of sample k+1, stamped
    for it; a pose given twice is answered once; a sample whose pose does not come within
    tracking.max_pose_age_s of wall time is answered from its joint states, counted."""
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from helpers import make_node, spin_until
    from pip_rover_common import msgs
    from pip_rover_planner.planner_node import PathPlannerNode
    planner = make_node(executor, PathPlannerNode, 'path_planner',
                        {'obstacle.enabled': False, 'tracking.max_pose_age_s': 0.2})
    for side, d in PAPER.items():
        planner._on_closed_loop(side, loop_message(side, d))
    refs = []
    probe = Node('io_and_odometry', context=executor.context)
    executor.add_node(probe)
    probe.create_subscription(JointState, 'plan/wheel_reference',
                              lambda m: refs.append(msgs.stamp_to_ns(m.header.stamp)), 100)
    odom = probe.create_publisher(Odometry, 'odom', 10)
    joints = probe.create_publisher(JointState, 'joint_states', 10)
    spin_until(executor, lambda: odom.get_subscription_count() and joints.get_subscription_count()
               and planner.readiness.ready and probe.count_publishers('plan/wheel_reference'))
    step, t0 = int(T * 1e9), 1_000_000_000

    def sample(k, *, pose=True, times=1):
        stamp = msgs.ns_to_stamp(t0 + k * step)
        js = JointState()
        js.header.stamp = stamp
        js.velocity = [0.0, 0.0]
        joints.publish(js)
        for _ in range(times if pose else 0):
            odom.publish(msgs.odometry(Pose2D(0.0, 0.0, 0.0), 0.0, 0.0, stamp, 'odom', 'base_link'))
    for k in range(5):
        sample(k, times=2 if k == 2 else 1)
        spin_until(executor, lambda k=k: len(refs) == k + 1)
    assert refs == [t0 + (k + 1) * step for k in range(5)]
    executor.spin_once(timeout_sec=0.1)
    assert len(refs) == 5                                       # pose 2 twice: answered once
    assert planner.session.start_source == 'parameters'
    sample(5, pose=False)
    t = time.monotonic()
    spin_until(executor, lambda: len(refs) == 6, timeout_s=5)
    assert time.monotonic() - t >= 0.2 and refs[-1] == t0 + 6 * step
    assert planner.session.pose_timeouts == 1
    assert planner.session.status.pose_problem == 'no pose on odom'


@pytest.mark.ros
def test_planner_shows_the_obstacle_path_and_goal(executor):
    """obstacle/current and plan/markers are latched: a late subscriber gets the obstacle
    the plan goes round, the box, the path (the expected one) and the goal."""
    from geometry_msgs.msg import PolygonStamped
    from rclpy.node import Node
    from visualization_msgs.msg import Marker, MarkerArray

    from helpers import make_node, spin_until
    from pip_rover_common.ros_util import LATCHED
    from pip_rover_planner.planner_node import PathPlannerNode
    planner = make_node(executor, PathPlannerNode, 'path_planner', {})
    probe = Node('viewer', context=executor.context)
    executor.add_node(probe)
    got = {}
    probe.create_subscription(PolygonStamped, 'obstacle/current', lambda m: got.update(poly=m), LATCHED)
    probe.create_subscription(MarkerArray, 'plan/markers', lambda m: got.update(markers=m), LATCHED)
    spin_until(executor, lambda: {'poly', 'markers'} <= set(got))
    pts = [c for p in got['poly'].polygon.points for c in (p.x, p.y)]
    assert pts == pytest.approx([9.0, -0.7, 11.0, -0.7, 11.0, 1.3, 9.0, 1.3])
    kinds = {m.id: m for m in got['markers'].markers}
    box, line, goal = kinds[0], kinds[2], kinds[3]
    assert box.type == Marker.CUBE and (box.scale.x, box.scale.y, box.scale.z) == pytest.approx((2, 2, 2))
    assert (box.pose.position.x, box.pose.position.y) == pytest.approx((10.0, 0.3))
    assert line.type == Marker.LINE_STRIP and len(line.points) > 100
    assert (goal.pose.position.x, goal.pose.position.y) == pytest.approx(
        (planner.session.goal.x, planner.session.goal.y))
    assert all(m.header.frame_id == 'odom' for m in got['markers'].markers)


@pytest.mark.ros
def test_planner_survives_replanning_from_a_stop_plan(executor):
    """obstacle.size 50 (a stop plan made at the stop point), then
    obstacle.y 0, and a footprint at +-1e30 on the topic: every change is taken, none
    kills the planner, and the plan stops the rover before the obstacle."""
    from geometry_msgs.msg import Point32, PolygonStamped
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from helpers import make_node, spin_until
    from pip_rover_planner.planner_node import PathPlannerNode
    planner = make_node(executor, PathPlannerNode, 'path_planner', {'obstacle.x': 1.0})
    assert planner.set_parameters([Parameter('obstacle.size', value=50.0)])[0].successful
    assert planner.session.plan.status == 'stop'
    assert planner.set_parameters([Parameter('obstacle.y', value=0.0)])[0].successful
    assert planner.session.plan.status == 'stop'
    probe = Node('obstacles', context=executor.context)
    executor.add_node(probe)
    pub = probe.create_publisher(PolygonStamped, 'obstacle', 10)
    spin_until(executor, lambda: pub.get_subscription_count() > 0)
    msg = PolygonStamped()
    msg.header.frame_id = 'odom'
    msg.polygon.points = [Point32(x=float(x), y=float(y)) for x, y in
                          ((-1e30, -1e30), (1e30, -1e30), (1e30, 1e30), (-1e30, 1e30))]
    for _ in range(2):
        pub.publish(msg)
    spin_until(executor, lambda: planner.session.obstacle.vertices[0][0] < -1e29)
    executor.spin_once(timeout_sec=0.2)
    assert planner.session.plan.status == 'stop'


def test_bad_obstacle_messages_are_said_once_per_change_and_counted(executor, capfd):
    """25 bad obstacle messages give one WARN line per change of state, not 25 identical
    ones, and the count on diagnostics."""
    from geometry_msgs.msg import Point32, PolygonStamped
    from rclpy.node import Node

    from helpers import make_node, spin_until
    from pip_rover_planner.planner_node import PathPlannerNode
    planner = make_node(executor, PathPlannerNode, 'path_planner', {})
    probe = Node('obstacles', context=executor.context)
    executor.add_node(probe)
    pub = probe.create_publisher(PolygonStamped, 'obstacle', 10)
    spin_until(executor, lambda: pub.get_subscription_count() > 0)

    def polygon(frame, points):
        msg = PolygonStamped()
        msg.header.frame_id = frame
        msg.polygon.points = [Point32(x=float(x), y=float(y)) for x, y in points]
        return msg
    two_points = polygon('odom', [(0.0, 0.0), (1.0, 0.0)])
    for _ in range(25):
        pub.publish(two_points)
        executor.spin_once(timeout_sec=0.02)
    spin_until(executor, lambda: planner.session.obstacles_ignored == 25)
    for _ in range(5):
        pub.publish(polygon('map', [(9.0, 0.0), (11.0, 0.0), (11.0, 2.0)]))
    spin_until(executor, lambda: planner.session.obstacles_ignored == 30)
    pub.publish(polygon('odom', [(9.0, -0.7), (11.0, -0.7), (11.0, 1.3), (9.0, 1.3)]))
    spin_until(executor, lambda: planner.session.obstacle_problem == '')
    err = capfd.readouterr().err
    ignored = [line for line in err.splitlines() if 'obstacle messages ignored' in line]
    assert len(ignored) == 2, ignored                  # one per kind of problem
    assert sum('usable again (30 ignored' in line for line in err.splitlines()) == 1


def _odometry(x, y, yaw, stamp, frame='odom'):
    from nav_msgs.msg import Odometry

    from pip_rover_common.msgs import yaw_to_quaternion
    msg = Odometry()
    msg.header.frame_id, msg.header.stamp = frame, stamp
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.orientation = yaw_to_quaternion(yaw)
    return msg


def test_a_restarted_planner_plans_from_where_the_rover_is(executor):
    """A restarted path_planner planned to (20, 0) from the origin while odometry had the
    rover at (14.6, -18.3). The first sample's pose, away from initial_pose.*, is the start: the
    plan starts at the pose, along its heading."""
    from nav_msgs.msg import Odometry
    from rclpy.node import Node

    from helpers import give_paper_wheel_loops, make_node, spin_until
    from pip_rover_planner.planner_node import PathPlannerNode
    odom = Node('odometry', context=executor.context)
    executor.add_node(odom)
    pub = odom.create_publisher(Odometry, 'odom', 10)
    planner = make_node(executor, PathPlannerNode, 'path_planner', {'obstacle.enabled': False})
    give_paper_wheel_loops(planner)
    spin_until(executor, lambda: pub.get_subscription_count() > 0 and planner.readiness.ready)
    x, y, yaw = 14.6, -18.3, 0.5

    def publish_and_started():
        pub.publish(_odometry(x, y, yaw, odom.get_clock().now().to_msg()))
        return bool(planner.session.start_source)
    spin_until(executor, publish_and_started, timeout_s=5)
    assert planner.session.start_source == 'pose'
    np.testing.assert_allclose(planner.session.plan.poses[0][:3], [x, y, yaw], atol=1e-9)
    goal = planner.session.goal
    np.testing.assert_allclose([goal.x, goal.y], [x + 20 * np.cos(yaw), y + 20 * np.sin(yaw)],
                               atol=1e-6)


def test_without_a_pose_the_planner_says_it_plans_from_start(executor, capfd):
    """No publisher of the pose: the first sample's joint states start the plan at
    initial_pose.*, and the log says so."""
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from helpers import give_paper_wheel_loops, make_node, spin_until
    from pip_rover_planner.planner_node import PathPlannerNode
    planner = make_node(executor, PathPlannerNode, 'path_planner', {})
    give_paper_wheel_loops(planner)
    io = Node('wheel_io', context=executor.context)
    executor.add_node(io)
    pub = io.create_publisher(JointState, 'joint_states', 10)
    spin_until(executor, lambda: pub.get_subscription_count() > 0 and planner.readiness.ready)

    def publish_and_started():
        js = JointState()
        js.header.stamp = io.get_clock().now().to_msg()
        pub.publish(js)
        return bool(planner.session.start_source)
    spin_until(executor, publish_and_started, timeout_s=5)
    assert planner.session.start_source == 'parameters'
    np.testing.assert_allclose(planner.session.plan.poses[0][:2], [0.0, 0.0])
    err = capfd.readouterr().err
    assert 'no pose at the first sample: planning from initial_pose.* (0.00, 0.00, 0.0 deg)' in err


def test_a_closed_loop_that_overflows_when_normalised_is_refused():
    """Found by the long fuzz profile: den[0] = 1e-300 made num / den[0] overflow (a numpy
    warning, then infinities); now a TrackingError that says so."""
    with pytest.raises(TrackingError, match='overflow once divided by the leading'):
        WheelLoop(np.array([0.0, 1e10]), np.array([1e-300, 0.5]), 0.05)


@pytest.mark.parametrize('num, den, initial', [
    ([0.9114907, -0.79458292, 0.00244587, 0.0], [1.0, -0.91962442, 0.03897807, 0.0], 3.0),
    ([0.0, 0.9572], [1.0, -0.2507], 0.0),
    ([2.0, 0.5], [4.0, -1.0, 0.25], 1.5),              # den[0] != 1: normalised first
    ([0.3], [1.0], 2.0),                               # a gain
])
def test_the_stream_filter_is_lfilter_to_the_bit(num, den, initial):
    """One sample at a time, from the steady state of ``initial``: the same outputs as
    scipy's lfilter over the whole signal, bit for bit (the same recursion)."""
    from pip_rover_planner.wheel_loops import StreamFilter
    x = np.random.default_rng(3).normal(2.0, 1.0, 500)
    f = StreamFilter(num, den, initial)
    got = np.array([f(v) for v in x])
    if max(len(num), len(den)) > 1:
        want, _ = scipy.signal.lfilter(num, den, x, zi=scipy.signal.lfilter_zi(num, den) * initial)
    else:
        want = num[0] / den[0] * x
    assert got.tobytes() == want.tobytes()
