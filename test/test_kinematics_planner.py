"""Kinematics (eqs. 1-5), the planner and odometry, against hand-worked values and closed forms."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pip_rover_common.kinematics import (
    DriveGeometry,
    Pose2D,
    body_velocity,
    integrate_pose,
    wheel_speeds,
    wrap_angle,
)
from pip_rover_planner.odometry import OdometryConfig, OdometryIntegrator
from pip_rover_planner.planner import Obstacle, PlannerConfig, PlanningError, plan_path, speed_profile

G = DriveGeometry(wheel_radius_m=0.1, track_m=0.5)


def test_eqs_3_to_5_by_hand():
    # V = 0.4 m/s, R = 2 m, r = 0.1 m, H = 0.5 m: V/r = 4, V H / (2 R r) = 0.4*0.5/(0.4) = 0.5.
    wl, wr = wheel_speeds(0.4, 2.0, G)                 # left turn: right wheel +, left wheel -
    assert (wl, wr) == pytest.approx((3.5, 4.5))
    wl, wr = wheel_speeds(0.4, -2.0, G)                # right turn: the signs swap
    assert (wl, wr) == pytest.approx((4.5, 3.5))
    assert wheel_speeds(0.4, math.inf, G) == pytest.approx((4.0, 4.0))   # eq. (5)
    # Eq. (2): omega_R = (Omega / r)(R + H/2) with Omega = V / R.
    assert wheel_speeds(0.4, 2.0, G)[1] == pytest.approx((0.4 / 2.0) / 0.1 * (2.0 + 0.25))
    with pytest.raises(ValueError, match='non-zero'):
        wheel_speeds(0.4, 0.0, G)


def test_forward_kinematics_inverts_eqs_3_4():
    for v, R in [(0.4, 2.0), (0.3, -1.5), (0.5, math.inf)]:
        V, W = body_velocity(*wheel_speeds(v, R, G), G)
        assert V == pytest.approx(v)
        assert W == pytest.approx(0.0 if math.isinf(R) else v / R)


def test_exact_arc_integration_closed_form():
    # A quarter circle of radius 2 m from the origin, heading +x, turning left.
    v, w = 0.4, 0.2
    p = integrate_pose(Pose2D(), v, w, (math.pi / 2) / w)
    assert (p.x, p.y, p.yaw) == pytest.approx((2.0, 2.0, math.pi / 2), abs=1e-12)
    # Many small steps land on the same point (exactness, not Euler).
    q = Pose2D()
    for _ in range(100):
        q = integrate_pose(q, v, w, (math.pi / 2) / w / 100)
    assert (q.x, q.y) == pytest.approx((2.0, 2.0), abs=1e-12)
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)


def test_odometry_counts_the_samples_missing_in_a_gap():
    """rover_sim stopped publishing for 250 ms on a loaded host: odometry integrated across
    the gap, 2.2 deg off, and said nothing. The missing samples are counted; an on-time
    stream and a small jitter count none; a gap beyond max_dt_s restarts (skipped)."""
    odo = OdometryIntegrator(OdometryConfig(geometry=G, sample_time_s=0.05))
    for k in range(10):
        odo.update(3.0, 3.0, k * 0.05 + (0.004 if k % 2 else 0.0))
    assert odo.missed == 0 and odo.skipped == 0
    odo.update(3.0, 3.0, 0.45 + 0.25)                 # 4 samples missing
    assert odo.missed == 4
    odo.update(3.0, 3.0, 0.70 + 5.0)                  # beyond max_dt_s: restarted
    assert odo.missed == 4 and odo.skipped == 1


def test_odometry_exact_on_arcs_and_covariance():
    odo = OdometryIntegrator(OdometryConfig(geometry=G, wheel_speed_noise_std_rad_s=0.05))
    wl, wr = wheel_speeds(0.4, 2.0, G)
    T = 0.05
    n = int(round((math.pi / 2) / 0.2 / T))           # 157 samples, quarter circle
    for k in range(n + 1):
        odo.update(wl, wr, k * T)
    theta = 0.2 * n * T
    assert odo.pose.x == pytest.approx(2.0 * math.sin(theta), abs=1e-12)
    assert odo.pose.y == pytest.approx(2.0 * (1 - math.cos(theta)), abs=1e-12)
    assert odo.distance_m == pytest.approx(0.4 * n * T)
    var_v, var_w = odo.twist_variance()
    assert var_v == pytest.approx(0.1 ** 2 * 0.05 ** 2 / 2)
    assert var_w == pytest.approx(2 * 0.1 ** 2 * 0.05 ** 2 / 0.5 ** 2)
    C = odo.pose_covariance().reshape(6, 6)
    assert C[5, 5] == pytest.approx(var_w * T * T * n)          # heading variance grows linearly
    assert np.all(np.linalg.eigvalsh(C) >= -1e-15)
    odo.update(math.nan, 1.0, 99.0)
    assert odo.rejected == 1 and odo.skipped == 0
    # Absurd speeds (a corrupt reading) are rejected, the pose kept.
    before = odo.pose
    odo.update(1e30, 1e30, (n + 1) * T)
    odo.update(1e30, -1e30, (n + 2) * T)
    assert odo.rejected == 3 and odo.pose == before


def test_speed_profile_ramps_within_the_limit_and_ends_at_rest():
    s, v = speed_profile(20.0, 0.0, 0.4, 0.2, 0.05)
    assert s[-1] == pytest.approx(20.0)
    assert v[-1] == 0.0 and v.max() == pytest.approx(0.4)
    assert np.max(np.abs(np.diff(np.r_[0.0, v]))) <= 0.2 * 0.05 + 1e-12
    np.testing.assert_allclose(np.diff(s), v[:-1] * 0.05, atol=1e-12)


def test_a_final_approach_is_driven_at_its_speed_after_a_discrete_braking_to_it():
    s, v = speed_profile(20.0, 0.0, 0.4, 0.2, 0.05, final_m=0.6, final_v=0.1)
    assert s[-1] == pytest.approx(20.0) and v[-1] == 0.0 and v.max() == pytest.approx(0.4)
    # The last samples drive what remains (a step of up to a few per cent more than a dt,
    # as any length not a whole number of the ramp's steps gives without an approach).
    steps = np.abs(np.diff(np.r_[0.0, v]))
    assert np.max(steps[:-2]) <= 0.2 * 0.05 + 1e-12 and np.max(steps) < 1.1 * 0.2 * 0.05
    np.testing.assert_allclose(np.diff(s), v[:-1] * 0.05, atol=1e-12)
    final = s[:-1] >= 20.0 - 0.6 - 1e-12             # samples that start within the last 0.6 m
    assert np.all(v[:-1][final] <= 0.1 + 1e-12)
    # It arrives there at the approach's speed (the braking ends on it, not below it) and
    # holds it until its own stop ramp: 0.1 m/s down to rest takes 0.025 m.
    assert v[:-1][final][0] == pytest.approx(0.1, abs=0.2 * 0.05)
    hold = final & (s[:-1] < 20.0 - 0.03)
    assert np.all(np.abs(v[:-1][hold] - 0.1) < 1e-9)
    # A plan that starts at cruise within the approach (a replan near the goal) brakes
    # into it at the ramps' rate, and still stops at its end.
    s2, v2 = speed_profile(0.5, 0.4, 0.4, 0.2, 0.05, final_m=0.6, final_v=0.1)
    assert np.max(np.abs(np.diff(np.r_[0.4, v2]))[:-2]) <= 0.2 * 0.05 + 1e-12
    assert s2[-1] == pytest.approx(0.5) and v2[-1] == 0.0
    # Without it, the profile of before.
    s0, v0 = speed_profile(20.0, 0.0, 0.4, 0.2, 0.05)
    np.testing.assert_array_equal(v0, speed_profile(20.0, 0.0, 0.4, 0.2, 0.05, 0.0, 0.1)[1])
    # 0.6 m at 0.1 m/s rather than 0.4: 4.5 s more, give or take the ramps' samples.
    assert 4.0 < (s.size - s0.size) * 0.05 < 5.5


def test_a_final_approach_faster_than_the_cruise_is_refused():
    with pytest.raises(ValueError, match='final_approach_speed_m_s 0.5 is above cruise_speed_m_s 0.4'):
        PlannerConfig(final_approach_m=1.0, final_approach_speed_m_s=0.5)


def _check_plan(plan, cfg):
    # Continuity of position and heading at every joint: consecutive samples are close.
    step = np.hypot(*np.diff(plan.poses[:, :2], axis=0).T)
    assert np.all(step <= cfg.cruise_speed_m_s * cfg.sample_time_s + 1e-9)
    dyaw = np.abs(np.diff(plan.poses[:, 2]))
    assert np.all(dyaw <= cfg.cruise_speed_m_s * cfg.sample_time_s / cfg.min_arc_radius_m() + 1e-9)
    # Wheel limits: both wheels within [0, omega_max].
    for w in (plan.omega_left, plan.omega_right):
        assert w.min() >= -1e-12 and w.max() <= cfg.max_wheel_speed_rad_s + 1e-9
    # Back on the original line and heading at the goal (the stream's sampling moves the
    # end by far less than the 1 mm and 0.01 deg asked of it).
    assert plan.end_pose.x == pytest.approx(cfg.goal_distance_m, abs=1e-3)
    assert plan.end_pose.y == pytest.approx(0.0, abs=1e-3)
    assert plan.end_pose.yaw == pytest.approx(0.0, abs=math.radians(0.01))
    _check_stream_end(plan, cfg)


def _check_stream_end(plan, cfg):
    """The references, integrated independently (eqs. 3-4 inverted, each sample's wheel
    speeds held, the exact arc in closed form), end at the plan's reported end pose."""
    x = y = yaw = 0.0
    x, y, yaw = plan.start.x, plan.start.y, plan.start.yaw
    r, H, T = cfg.geometry.wheel_radius_m, cfg.geometry.track_m, cfg.sample_time_s
    for wl, wr in zip(plan.omega_left, plan.omega_right, strict=True):
        V, W = r * (wl + wr) / 2, r * (wr - wl) / H
        if abs(W) < 1e-12:
            x, y = x + V * T * math.cos(yaw), y + V * T * math.sin(yaw)
        else:
            x += V / W * (math.sin(yaw + W * T) - math.sin(yaw))
            y -= V / W * (math.cos(yaw + W * T) - math.cos(yaw))
            yaw += W * T
    end = plan.end_pose
    assert math.hypot(x - end.x, y - end.y) <= 1e-3
    assert abs(math.degrees(yaw - end.yaw)) <= 0.01


@pytest.mark.parametrize('ox', [7.5, 9.0, 10.0, 11.0, 12.0])
@pytest.mark.parametrize('oy', [-2.0, -1.2, -0.3, 0.0, 0.4, 1.0, 1.6])
@pytest.mark.parametrize('size', [0.5, 1.5, 3.0])
def test_planner_is_collision_free_on_a_grid(ox, oy, size):
    cfg = PlannerConfig(geometry=G)
    obs = Obstacle.cube(ox, oy, size)
    plan = plan_path(Pose2D(), obs, cfg)
    in_way = abs(oy) < size / 2 + cfg.corridor_m
    assert plan.status == ('avoid' if in_way else 'straight')
    assert plan.min_clearance_m >= cfg.clearance_m - 1e-9
    # An independent check of the same: every sampled pose against the polygon.
    d = obs.distance(plan.poses[:, :2]) - cfg.rover_half_width_m
    assert d.min() >= cfg.clearance_m - 1e-9
    _check_plan(plan, cfg)


def test_no_obstacle_and_obstacle_not_in_the_way():
    cfg = PlannerConfig(geometry=G)
    p = plan_path(Pose2D(), None, cfg)
    assert p.status == 'straight' and len(p.segments) == 1
    _check_plan(p, cfg)
    p = plan_path(Pose2D(), Obstacle.cube(10.0, 3.0, 2.0), cfg)
    assert p.status == 'straight' and 'not in the way' in p.message
    assert p.min_clearance_m > cfg.clearance_m


def test_world_frame_start_pose():
    cfg = PlannerConfig(geometry=G)
    start = Pose2D(5.0, -2.0, math.radians(30))
    c, s = math.cos(start.yaw), math.sin(start.yaw)
    obs = Obstacle.cube(start.x + 10 * c - 0.3 * s, start.y + 10 * s + 0.3 * c, 2.0)
    p = plan_path(start, obs, cfg)
    assert p.status == 'avoid' and p.min_clearance_m >= cfg.clearance_m - 1e-9
    assert (p.end_pose.x, p.end_pose.y) == pytest.approx((start.x + 20 * c, start.y + 20 * s),
                                                         abs=1e-3)
    assert p.end_pose.yaw == pytest.approx(start.yaw, abs=math.radians(0.01))
    _check_stream_end(p, cfg)


@pytest.mark.parametrize('obstacle, words', [
    (Obstacle.cube(10.0, 0.0, 3.5), 'larger than'),
    (Obstacle.cube(1.5, 0.0, 2.0), 'too close to the rover'),
    (Obstacle.cube(19.0, 0.0, 2.0), 'too close to the goal'),
])
def test_unavoidable_obstacles_raise_and_stop_before_them(obstacle, words):
    cfg = PlannerConfig(geometry=G)
    with pytest.raises(PlanningError, match=words) as info:
        plan_path(Pose2D(), obstacle, cfg)
    stop = info.value.stop_plan
    assert stop.status == 'stop'
    assert stop.v[-1] == 0.0
    near = obstacle.array[:, 0].min()
    assert stop.end_pose.x <= max(0.0, near - cfg.corridor_m) + 1e-9
    # Trimmed for the wheel loops' lag it ends that much sooner; a trim below 0 never
    # brings it nearer the obstacle.
    for trim, sooner in ((0.3, 0.3), (-0.5, 0.0)):
        with pytest.raises(PlanningError) as trimmed:
            plan_path(Pose2D(), obstacle, cfg, end_trim_m=trim)
        end = trimmed.value.stop_plan.end_pose.x
        assert end == pytest.approx(max(0.0, stop.end_pose.x - sooner), abs=1e-9)


def test_replan_from_an_offset_with_speed():
    cfg = PlannerConfig(geometry=G, goal_distance_m=30.0)
    p = plan_path(Pose2D(12.0, -1.3, 0.0), Obstacle.cube(19.0, -1.0, 1.0), cfg,
                  start_offset_m=-1.3, start_speed_m_s=0.4, line_origin=Pose2D())
    assert p.v[0] <= 0.4 + 0.2 * 0.05 and p.v[0] >= 0.4 - 0.2 * 0.05
    assert p.min_clearance_m >= cfg.clearance_m - 1e-9
    assert (p.end_pose.x, p.end_pose.y) == pytest.approx((30.0, 0.0), abs=1e-3)
    assert p.end_pose.yaw == pytest.approx(0.0, abs=math.radians(0.01))
    _check_stream_end(p, cfg)


@settings(max_examples=150, deadline=None)
@given(ox=st.floats(4.0, 16.0), oy=st.floats(-2.5, 2.5), size=st.floats(0.05, 3.0),
       budget=st.sampled_from([0.0, 0.05, 0.1]))
def test_every_plan_streams_to_its_reported_end_pose(ox, oy, size, budget):
    """For any placement and size in range, the references integrate to the end pose the
    planner reports (1 mm, 0.01 deg), the end pose is the goal, and the sampled stream
    keeps the clearance with the tracking budget."""
    cfg = PlannerConfig(geometry=G, tracking_budget_m=budget)
    obs = Obstacle.cube(ox, oy, size)
    try:
        plan = plan_path(Pose2D(), obs, cfg)
    except PlanningError as exc:
        plan = exc.stop_plan
        _check_stream_end(plan, cfg)
        assert obs.distance(plan.poses[:, :2]).min() - cfg.rover_half_width_m \
            >= cfg.clearance_m + budget - 1e-9
        return
    _check_plan(plan, cfg)
    assert plan.min_clearance_m >= cfg.clearance_m + budget - 1e-9


def test_config_validation():
    with pytest.raises(ValueError, match='above max_wheel_speed_rad_s'):
        PlannerConfig(geometry=G, cruise_speed_m_s=0.7)
    with pytest.raises(ValueError, match='max_arc_angle_deg'):
        PlannerConfig(max_arc_angle_deg=120)


def test_a_stop_plan_without_segments_can_be_replanned_from():
    """An obstacle too large (or absurdly far out) gives a stop plan;
    one made at the stop point has no segments, and asking it for its segment (as a replan
    does) must not fail."""
    cfg = PlannerConfig(geometry=G)
    with pytest.raises(PlanningError) as info:
        plan_path(Pose2D(), Obstacle.cube(0.5, 0.0, 50.0), cfg)
    stop = info.value.stop_plan
    assert stop.segments == () and stop.status == 'stop'
    assert stop.segment_at(0.0)[1].curvature == 0.0
    huge = Obstacle(((-1e30, -1e30), (1e30, -1e30), (1e30, 1e30), (-1e30, 1e30)))
    with pytest.raises(PlanningError):
        plan_path(Pose2D(), huge, cfg)


def test_a_plan_too_long_to_sample_is_refused():
    """Found by test_fuzz: goal_distance_m 1e6 at 0.05 m/s made a plan of 10 million
    samples ('speed profile does not terminate', raised inside a parameter set). Plans are
    bounded, and the refusal says what to change."""
    from pip_rover_planner.planner import PlannerConfig
    with pytest.raises(ValueError, match='plans are limited to 3600 s .*nearer goal'):
        PlannerConfig(goal_distance_m=1e6, cruise_speed_m_s=0.05)
    PlannerConfig(goal_distance_m=500.0)                 # 31 min at 0.4 m/s: fine



def test_a_replan_from_a_far_pose_stops_instead_of_planning_millions_of_samples():
    """Found by test_fuzz (long profile): an obstacle message after a pose at -3e38 m made
    a stop plan 3e38 m long, sampled until memory ran out. Beyond what one plan covers
    (MAX_PLAN_S at the cruise speed), the planner raises with a stop plan of no length."""
    from pip_rover_common.kinematics import Pose2D
    from pip_rover_planner.planner import MAX_PLAN_S, Obstacle, PlannerConfig, PlanningError, plan_path
    cfg = PlannerConfig()
    with pytest.raises(PlanningError, match='beyond what one plan covers') as info:
        plan_path(Pose2D(-3e38, 0.0, 0.0), Obstacle.cube(10.0, 0.3, 2.0), cfg,
                  line_origin=Pose2D(0.0, 0.0, 0.0))
    assert info.value.stop_plan.length_m == 0.0 and info.value.stop_plan.status == 'stop'
    plan_path(Pose2D(0.0, 0.0, 0.0), Obstacle.cube(10.0, 0.3, 2.0), cfg)     # the mission: fine
    assert MAX_PLAN_S * cfg.cruise_speed_m_s > 1.5 * cfg.goal_distance_m


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 1.0), st.sampled_from([0.0, 1e-12, -0.3, 0.7, 2.0])),
                min_size=1, max_size=60),
       st.floats(-5.0, 5.0), st.floats(-math.pi, math.pi))
def test_integrate_poses_is_integrate_pose_sample_after_sample_to_the_bit(twists, x0, yaw0):
    """The plans' array integration against the scalar one it stands for (straights, the
    near-straight series branch and arcs mixed)."""
    from pip_rover_common.kinematics import integrate_poses
    v = np.array([t[0] for t in twists])
    w = np.array([t[1] for t in twists])
    pose, want = Pose2D(x0, -x0, yaw0), [(x0, -x0, yaw0)]
    for vk, wk in zip(v, w, strict=True):
        pose = integrate_pose(pose, float(vk), float(wk), 0.05)
        want.append((pose.x, pose.y, pose.yaw))
    assert np.array_equal(integrate_poses(Pose2D(x0, -x0, yaw0), v, w, 0.05), np.array(want))
