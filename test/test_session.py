"""The planner's policy as a pure core (:class:`PlanSession`), from scripted pose streams.

No ROS: a session is fed the samples a graph would give it (a stamp and that sample's
pose, or why there is none), and every branch of its policy is reached from such a
stream: the clock (the references of sample k+1 from sample k), the start, replans
and the heading gate, a replan asked for during a turn, new wheel loops, the end rule,
enabling, parameters, and what it says.  The rover under it is an exact unicycle on
ideal wheel loops (each wheel's speed at sample k is its reference for sample k-1),
the loops the session is told of.
"""

import math

import numpy as np
import pytest

from pip_rover_common.kinematics import DriveGeometry, Pose2D, advance_wheels
from pip_rover_planner.cascade import TrackingConfig
from pip_rover_planner.planner import Obstacle, PlannerConfig
from pip_rover_planner.session import (MAX_STAMP_NS, REPLAN_MAX_HEADING_RAD, START_PARAMETERS,
                                       START_POSE, START_REPLAN, STATUS_EVERY_SAMPLES,
                                       PlanSession)

G = DriveGeometry(0.1, 0.5)
T = 0.05
T_NS = 50_000_000
T0 = 1_000_000_000                    # sample 0's stamp
IDEAL = ([0.0, 1.0], [1.0])           # y_k = r_(k-1)


def session(*, obstacle=Obstacle.cube(10.0, 0.3, 2.0), loops=True, start=Pose2D(),
            **tracking) -> PlanSession:
    # Ideal loops would give an automatic bandwidth of 31 rad/s: a pose loop at 0.5 rad/s.
    s = PlanSession(PlannerConfig(geometry=G, tracking_budget_m=0.2), start, obstacle,
                    TrackingConfig(**{'bandwidth_rad_s': 0.5, **tracking}))
    if loops:
        for side in ('left', 'right'):
            s.set_wheel_loop(side, *IDEAL, T, math.inf)
    return s


class Rover:
    """The rover under a session: sample k's pose goes in, the references of k+1 come out,
    and the wheels answer them one sample late."""

    def __init__(self, s: PlanSession, pose: Pose2D = Pose2D()) -> None:
        self.s, self.pose, self.k = s, pose, 0
        self.speeds = (0.0, 0.0)          # at this sample
        self.refs = {}                    # stamp: (left, right)
        self.uncertainty = None           # what the pose messages say of it (None: nothing)

    def step(self, *, seen=None, problem=''):
        """One sample: the session sees ``seen`` (default the true pose; None: no pose)."""
        stamp = T0 + self.k * T_NS
        pose = self.pose if seen is None else seen
        out = self.s.on_sample(stamp, None if seen is False else pose, problem, self.uncertainty)
        if out is not None:
            assert out.stamp_ns == stamp + T_NS          # for the next sample, stamped so
            self.refs[out.stamp_ns] = (out.omega_left, out.omega_right)
        # The wheels at sample k+1 answer the reference for sample k (ideal loops).
        nxt = self.refs.get(stamp, (0.0, 0.0))
        self.pose = advance_wheels(self.pose, (self.speeds[0], nxt[0]), (self.speeds[1], nxt[1]),
                                   T, G)
        self.speeds = nxt
        self.k += 1
        return out

    def run(self, n=None, until=None, **kw):
        for _ in range(n or 10_000):
            self.step(**kw)
            if until is not None and until():
                return
        assert n is not None, 'not reached'


def logged(s: PlanSession) -> list[tuple[str, str]]:
    return s.take_news().log


def test_each_sample_brings_the_next_samples_references_once():
    s = session()
    first = s.on_sample(T0, Pose2D())
    assert first.stamp_ns == T0 + T_NS and s.stamp_ns == T0 + T_NS
    # The plan's first sample: its ramp's first step, the same on both wheels.
    assert first.omega_left == first.omega_right == pytest.approx(s.plan.omega_left[0])
    assert s.on_sample(T0, Pose2D()) is None                     # the same sample again
    assert s.on_sample(T0 - T_NS, Pose2D()) is None              # an older one
    assert s.on_sample(T0 + T_NS, Pose2D()).stamp_ns == T0 + 2 * T_NS
    s2 = session()
    assert s2.on_sample(0, Pose2D()) is None and s2.bad_stamps == 1          # typed by hand
    assert s2.on_sample(MAX_STAMP_NS, Pose2D()) is None and s2.bad_stamps == 2  # no room
    assert s2.on_sample(T0, Pose2D()) is not None


@pytest.mark.parametrize('wheels', ['stood_still_before', 'stand_still_after'])
def test_a_drive_reaches_the_goal_and_finishes_once_both_wheels_stand_still(wheels):
    s = session()
    news = s.take_news()
    # The ideal loops lead by one sample, whose build-up skips one of the ramp's.
    assert s.tracker.preview == 1
    assert news.plan and 'm past it for the samples their lead skips' in news.log[-1][1]
    assert s.needs() == [] and s.start_source == ''
    rover = Rover(s)
    rover.run(until=lambda: s.status.phase == 'done')
    over = T0 + rover.k * T_NS                    # the references of this sample are 0 for good
    assert rover.refs[over] == (0.0, 0.0)
    assert s.start_source == START_PARAMETERS and s.plan_start_source == START_PARAMETERS
    assert s.status.goal_reached is True and s.status.replans == 0
    assert math.hypot(rover.pose.x - s.goal.x, rover.pose.y - s.goal.y) < 0.05
    assert ('info', 'goal reached within tolerance') in logged(s)
    rover.run(20)
    assert not s.finished
    shift = -10 if wheels == 'stood_still_before' else 3
    s.set_standstill('left', True, over + shift * T_NS)
    assert not s.finished                                        # one wheel is not enough
    s.set_standstill('right', True, over + (shift + 4) * T_NS)
    news = s.take_news()
    assert s.finished and news.finished and news.status
    assert s.finished_ns == max(over, over + (shift + 4) * T_NS)  # the later of the two
    assert ('info', 'plan finished: references 0 and both wheels at standstill') in news.log


def test_without_both_wheel_loops_a_session_says_what_it_needs():
    s = session(loops=False)
    assert s.needs() == ['both wheel loops (wheel/<side>/closed_loop)']
    s.set_wheel_loop('left', *IDEAL, T, math.inf)
    assert s.needs() and s.design is None
    s.set_wheel_loop('right', *IDEAL, T, math.inf)
    assert s.needs() == [] and s.design is not None
    assert session(loops=False, mode='open_loop').needs()   # the plan is trimmed for them too


def test_the_first_sample_away_from_start_is_the_start():
    s = session(obstacle=None)
    s.take_news()
    s.on_sample(T0, Pose2D(5.0, 2.0, 0.3))
    assert s.start_source == START_POSE
    np.testing.assert_allclose(s.plan.poses[0], [5.0, 2.0, 0.3], atol=1e-12)
    assert any(level == 'warn' and 'planning from its pose' in text for level, text in logged(s))


def test_no_pose_at_the_first_sample_plans_from_start_and_says_so():
    s = session(obstacle=None)
    s.take_news()
    s.on_sample(T0, None)
    assert s.start_source == START_PARAMETERS
    assert any('no pose at the first sample: planning from initial_pose.* (0.00, 0.00, 0.0 deg)' in text
               for _, text in logged(s))


def test_a_cross_track_error_beyond_the_budget_replans_from_the_pose():
    s = session(obstacle=None)
    rover = Rover(s)
    rover.run(200)
    assert s.plan_id == 2                                   # the trimmed plan, then none
    s.take_news()
    pushed = Pose2D(rover.pose.x, rover.pose.y + 0.3, rover.pose.yaw)   # shoved sideways
    rover.pose = pushed
    out = rover.step()
    assert s.plan_id == 3 and s.plan_start_source == START_REPLAN and s.status.replans == 1
    # From where the rover will be at the new plan's sample 0, two samples on at 0.4 m/s.
    np.testing.assert_allclose(s.plan.poses[0][:2], [pushed.x + 2 * T * s.plan.v[0], pushed.y],
                               atol=1e-12)
    assert s.plan.v[0] == pytest.approx(0.4)
    assert any('replanning from the pose' in text for _, text in logged(s))
    assert out.omega_left > 0                               # this sample: the old plan's
    rover.run(until=lambda: s.status.phase == 'done')
    assert s.status.goal_reached and abs(rover.pose.y - s.goal.y) < 0.05


def test_from_a_heading_too_far_off_the_line_the_rover_is_stopped_not_replanned():
    s = session(obstacle=None)
    rover = Rover(s)
    rover.run(200)
    s.take_news()
    off = REPLAN_MAX_HEADING_RAD + math.radians(5.0)
    rover.pose = Pose2D(rover.pose.x, rover.pose.y + 0.3, off)
    rover.step()
    rover.step()
    assert s.plan_id == 2 and s.status.phase == 'stopped'
    assert 'too far to replan from' in s.status.stop_reason
    assert any(level == 'error' and 'stopping the rover' in text for level, text in logged(s))
    rover.run(until=lambda: rover.refs[max(rover.refs)] == (0.0, 0.0))


def test_one_replan_more_than_max_replans_stops_the_rover():
    s = session(obstacle=None, max_replans=0)
    rover = Rover(s)
    rover.run(200)
    rover.pose = Pose2D(rover.pose.x, rover.pose.y + 0.3, rover.pose.yaw)
    rover.run(3)
    assert s.status.phase == 'stopped' and 'after 0 replans' in s.status.stop_reason


def test_a_replan_asked_during_a_turn_waits_for_the_next_straight():
    s = session()
    rover = Rover(s)
    turning = lambda: s.plan.segment_at(float(s.plan.s[min(s._k, len(s.plan.t) - 1)]))[1].curvature
    rover.run(until=lambda: turning() != 0.0)
    plan_id = s.plan_id
    s.take_news()
    s.set_obstacle(Obstacle.cube(12.0, 0.3, 2.0))
    assert s.plan_id == plan_id
    assert ('info', 'replan requested during a turn: waiting for the next straight') in logged(s)
    rover.run(until=lambda: s.plan_id > plan_id)
    assert turning() == 0.0 and s.obstacle == Obstacle.cube(12.0, 0.3, 2.0)
    s.set_obstacle(Obstacle.cube(12.0, 0.3, 2.0))           # the same again: the plan stands
    assert s.plan_id == plan_id + 1


def test_new_wheel_loops_redesign_and_replan_and_a_bad_design_runs_open_loop():
    s = session(obstacle=None)
    rover = Rover(s)
    rover.run(100)
    plan_id = s.plan_id
    s.set_wheel_loop('left', [0.0, 0.5], [1.0, -0.5], T, math.inf)   # a slower left loop
    assert s.plan_id == plan_id + 1 and s.design.slow == 'left'
    s.set_wheel_loop('left', [0.0, 0.5], [1.0, -0.5], T, math.inf)   # again: nothing
    assert s.plan_id == plan_id + 1
    s.take_news()
    s.set_wheel_loop('right', *IDEAL, 0.1, math.inf)                 # another sample time
    assert s.design is None
    assert any(level == 'error' and 'running open loop' in text for level, text in logged(s))
    s.set_wheel_loop('right', [1.0], [0.0], T, math.inf)             # not a loop: ignored
    assert any(level == 'warn' and 'closed_loop ignored' in text for level, text in logged(s))


def test_the_drive_limits_cap_the_plan_and_say_so():
    s = session(loops=False)
    s.take_news()
    s.set_wheel_loop('left', *IDEAL, T, 3.0)
    s.set_wheel_loop('right', *IDEAL, T, 4.0)
    assert s.cfg.max_wheel_speed_rad_s == pytest.approx(0.9 * 3.0)
    assert max(s.plan.omega_left.max(), s.plan.omega_right.max()) <= 2.7 + 1e-9
    assert any('the drive limits reach 3.000 rad/s' in text for _, text in logged(s))


def test_disabled_it_answers_nothing_and_enabled_it_plans_anew_at_rest():
    s = session(obstacle=None)
    rover = Rover(s)
    rover.run(100)
    s.set_enabled(False)
    assert s.state() == ('info', 'disabled: stopping')
    out = rover.step()                         # one stop (the controllers drive 0 at once) ...
    assert out.stop == (True, True) and (out.omega_left, out.omega_right) == (0.0, 0.0)
    assert s.state() == ('info', 'disabled')
    rover.run(5)
    seen = rover.pose
    assert rover.step() is None               # ... then no references, but the pose is heard
    plan_id = s.plan_id
    s.take_news()
    s.set_enabled(True)
    assert s.plan_id == plan_id + 1 and s.plan.v[0] <= s.cfg.max_accel_m_s2 * T + 1e-12
    np.testing.assert_allclose(s.plan.poses[0][:2], [seen.x, seen.y], atol=1e-9)
    assert ('info', 'enabled: planning anew from the rover\'s pose, at rest') in logged(s)


def test_a_commanded_stop_sends_stops_at_once_and_ends_the_plan_as_stopped():
    from pip_rover_planner.session import COMMANDED_STOP
    s = session(obstacle=None)
    rover = Rover(s)
    rover.run(100)
    assert max(rover.step().omega_left, 0.0) > 1.0                  # driving
    s.take_news()
    assert s.commanded_stop()[0]
    assert ('info', f'stopping the rover: {COMMANDED_STOP}') in logged(s)
    outs = [rover.step() for _ in range(5)]
    assert all(o.stop == (True, True) and (o.omega_left, o.omega_right) == (0.0, 0.0) for o in outs)
    assert s.state() == ('info', f'stopped: {COMMANDED_STOP}')
    s.set_enabled(False)
    assert s.commanded_stop() == (False, 'disabled: the planner is not driving')
    s.set_enabled(True)                                        # plans anew, at rest
    out = rover.step()
    assert out.stop == (False, False) and s.status.phase == 'plan'


def test_a_parameter_change_is_checked_whole_and_applied_with_or_without_a_plan():
    s = session()
    planning, origin = s.asked, s.origin
    with pytest.raises(ValueError, match='unstable'):
        s.check(planning, origin, s.obstacle, TrackingConfig(bandwidth_rad_s=30.0))
    assert s.tracking == TrackingConfig(bandwidth_rad_s=0.5)   # refused: nothing changed
    plan = s.plan
    s.apply(s.check(planning, origin, s.obstacle,
                    TrackingConfig(mode='open_loop', bandwidth_rad_s=0.5)),
            start_changed=False, replan=False)
    assert s.plan is plan and s.tracker.config.mode == 'open_loop'
    s.apply(s.check(planning, Pose2D(1.0, 0.0, 0.0), Obstacle.cube(8.0, 0.3, 2.0),
                    TrackingConfig(bandwidth_rad_s=0.5)), start_changed=True, replan=True)
    assert s.plan is not plan and s.origin == Pose2D(1.0, 0.0, 0.0)


def test_a_lost_pose_is_said_once_per_kind_and_its_return_once():
    s = session(obstacle=None)
    rover = Rover(s)
    rover.run(10)
    s.take_news()
    rover.run(3, seen=False, problem='pose is 0.3 s old (more than tracking.max_pose_age_s 0.25)')
    rover.step(seen=False, problem='pose is 0.4 s old (more than tracking.max_pose_age_s 0.25)')
    rover.run(2)
    log = logged(s)
    assert [level for level, text in log if 'open loop' in text or 'usable' in text] == ['warn', 'info']
    assert s.pose_problem == ''
    s.tracker.stop('test')
    rover.step(seen=False, problem='no pose')              # stopped: not the closed loop's
    assert s.pose_problem == ''


def test_a_status_goes_out_every_second_of_samples_and_at_every_change_of_phase():
    s = session(obstacle=None)
    rover = Rover(s)
    s.take_news()
    flags = []
    for _ in range(60):
        rover.step()
        flags.append(s.take_news().status)
    assert [i for i, f in enumerate(flags) if f] == [0, STATUS_EVERY_SAMPLES, 2 * STATUS_EVERY_SAMPLES]
    rover.run(until=lambda: s.status.phase == 'approach')
    assert s.take_news().status


def test_obstacle_messages_are_planned_around_or_ignored_with_a_reason_said_once():
    s = session()
    s.take_news()
    square = [(5.0, 0.0), (6.0, 0.0), (6.0, 1.0), (5.0, 1.0)]
    for _ in range(3):
        s.obstacle_message('map', 'odom', square)
    s.obstacle_message('odom', 'odom', [(float('nan'), 0.0), (1.0, 0.0), (1.0, 1.0)])
    assert s.obstacles_ignored == 4 and s.plan_id == 2
    warned = [text for level, text in logged(s) if level == 'warn']
    assert len(warned) == 2 and "frame 'map', expected 'odom'" in warned[0]
    assert s.state() == ('warn', 'obstacle messages ignored')
    s.obstacle_message('', 'odom', square)                  # no frame: the planner's
    assert s.obstacle_problem == '' and s.plan_id == 3 and s.obstacle.vertices[0] == (5.0, 0.0)
    assert any('usable again (4 ignored so far)' in text for _, text in logged(s))
    assert s.state() == ('info', 'tracking closed_loop, plan')


def test_the_state_says_a_lost_pose_and_a_stop_without_numbers():
    s = session(obstacle=None)
    rover = Rover(s)
    rover.run(5)
    rover.step(seen=False, problem='pose is 0.3 s old (more than tracking.max_pose_age_s 0.25)')
    assert s.state() == ('warn', 'open loop: pose is # s old (more than tracking.max_pose_age_s #)')
    rover.step()
    s.stop('asked to')
    rover.step()
    assert s.state() == ('error', 'stopped: asked to')


def paper_loop(side, q=None, r=None, a=None):
    """The closed loop of ``side``'s paper model and gains (eq. 16), or of the design
    (``q``, ``r``) or the model's ``a`` a live redesign gives it."""
    from pip_rover_control.tdc import TransferFunction, closed_loop_tf, lq_design
    from pip_rover_sim.plant import PAPER_MODELS
    q0, r0 = {'left': ([50, 1], 1), 'right': ([700, 1], 10)}[side]
    model = PAPER_MODELS[side]
    if a is not None:
        model = TransferFunction(a=a, b=model.b, delay=model.delay,
                                 sample_time_s=model.sample_time_s, y_unit=model.y_unit,
                                 u_unit=model.u_unit)
    return closed_loop_tf(lq_design(model, q or q0, r or r0))


class LoopRover(Rover):
    """A rover whose wheels follow their closed loops (the controllers' own), not ideal
    ones; a wheel's loop changed in flight carries its speed across (as the
    controller's bumpless redesign does)."""

    def __init__(self, s: PlanSession, loops) -> None:
        super().__init__(s)
        from pip_rover_planner.wheel_loops import StreamFilter
        self.loops = {w: StreamFilter(*loops[w]) for w in ('left', 'right')}

    def change(self, side, loop) -> None:
        from pip_rover_planner.wheel_loops import StreamFilter
        self.loops[side] = StreamFilter(*loop, initial=self.speeds[('left', 'right').index(side)])

    def step(self, **kw):
        stamp = T0 + self.k * T_NS
        out = self.s.on_sample(stamp, self.pose)
        if out is not None:
            self.refs[out.stamp_ns] = (out.omega_left, out.omega_right)
        r = self.refs.get(stamp + T_NS, (0.0, 0.0))
        nxt = (self.loops['left'](r[0]), self.loops['right'](r[1]))
        self.pose = advance_wheels(self.pose, (self.speeds[0], nxt[0]), (self.speeds[1], nxt[1]),
                                   T, G)
        self.speeds = nxt
        self.k += 1
        return out


@pytest.mark.parametrize('side, change', [('right', {'q': [50.0, 1.0]}),     # the README's
                                          ('left', {'a': [-0.5]})])
def test_a_live_redesign_while_driving_is_bumpless_for_the_rover(side, change):
    """``ros2 param set /right_pip design.q "[50.0, 1.0]"`` (the README's example) stepped
    ref_left from 4.12 to 2.32 rad/s in one sample, and ``/left_pip model.a "[-0.5]"``
    from 3.80 to 1.05: the new equaliser started from rest.  It now starts where the
    old one's output was, so the references move by no more than the plan's own ramp
    does (plus the correction), and the rover keeps its line."""
    s = PlanSession(PlannerConfig(geometry=G, tracking_budget_m=0.2), Pose2D(), None,
                    TrackingConfig())
    loops = {w: paper_loop(w) for w in ('left', 'right')}
    for w in ('left', 'right'):
        s.set_wheel_loop(w, *loops[w], T, math.inf)
    rover = LoopRover(s, loops)
    rover.run(300)                                   # 15 s: cruising on the straight
    before = rover.refs[max(rover.refs)]
    assert min(before) > 2.0 and s.tracker.status.phase == 'plan'
    new = paper_loop(side, **change)
    s.set_wheel_loop(side, *new, T, math.inf)
    rover.change(side, new)
    assert any('replan' in text or 'plan:' in text for _, text in logged(s))
    rover.run(100)
    refs = np.array([rover.refs[k] for k in sorted(rover.refs)])
    steps = np.abs(np.diff(refs, axis=0))[295:]
    ramp = s.cfg.max_accel_m_s2 * T / G.wheel_radius_m          # 0.1 rad/s per sample
    assert steps.max() < 2 * ramp, steps.max()
    assert abs(rover.pose.y) < 0.05 and abs(rover.pose.yaw) < math.radians(2.0)


def _uncertainty(noise_std_rad_s, P=None):
    """What odometry's messages say with this wheel-speed noise (var Omega, eqs. 3-4)."""
    from pip_rover_planner.session import PoseUncertainty
    var_w = 2.0 * (G.wheel_radius_m * noise_std_rad_s) ** 2 / G.track_m ** 2
    return PoseUncertainty(np.zeros((3, 3)) if P is None else P, var_w)


def test_the_pass_keeps_k_sigma_of_the_lateral_uncertainty_and_widens_as_it_grows():
    from pip_rover_planner.odometry import lateral_variance_ahead
    s = session()
    rover = Rover(s)
    rover.uncertainty = _uncertainty(0.05)
    rover.step()
    # The margin: 3 sigma across the line at the end of the pass (the cube's far face, 11 m,
    # plus the corridor in force when it was asked: without a margin), driving there at
    # cruise from the start.
    far = 11.0 + s.cfg.corridor_m - s.margin_m
    want = 3.0 * math.sqrt(lateral_variance_ahead(np.zeros((3, 3)), 0.0,
                                                  rover.uncertainty.var_w, far, 0.4, T))
    assert s.margin_m == pytest.approx(want, rel=0.02) and 0.1 < s.margin_m < 0.6
    without = session()                               # no uncertainty said: no margin
    Rover(without).step()
    assert without.margin_m == 0.0
    assert s.plan.min_clearance_m == pytest.approx(without.plan.min_clearance_m + s.margin_m,
                                                   abs=0.02)
    # The noise turns out twice as large: the pass is made anew, wider, at once.
    rover.run(40)
    plan_id, margin = s.plan_id, s.margin_m
    s.take_news()
    rover.uncertainty = _uncertainty(0.1)
    rover.step()
    assert s.plan_id == plan_id + 1 and s.margin_m > 1.8 * margin
    assert any('planning the pass with a margin' in text for _, text in logged(s))
    assert s.plan.status == 'avoid'
    assert s.plan.min_clearance_m >= s.margin_m + s.cfg.clearance_m - 0.02
    # A small change is no reason for a new plan.
    rover.uncertainty = _uncertainty(0.105)
    rover.step()
    assert s.plan_id == plan_id + 1


def test_no_pass_is_made_anew_once_the_references_sent_have_begun_its_lane_change():
    """The references lead the plan (10 samples for this loop): once the last of them is
    in the first arc, the wheels have been told to turn, and from then on a grown
    uncertainty does not make the pass anew, though the plan's own sample is still on the
    first straight (a new plan starts parallel to the line, and its expected path would
    carry the turn already sent)."""
    s = session(loops=False)
    for side in ('left', 'right'):
        s.set_wheel_loop(side, [0.0, 0.1], [1.0, -0.9], T, math.inf)
    rover = Rover(s)
    rover.uncertainty = _uncertainty(0.05)
    rover.step()
    assert s.tracker.preview == 10
    first = s.plan.segments[0].length_m
    while s.tracker.straight_ahead(s._k):
        rover.step()
    assert s.plan.s[s._k] < first                     # the plan's own sample: the straight
    plan_id, margin = s.plan_id, s.margin_m
    rover.uncertainty = _uncertainty(0.1)             # as in the test above: a wider pass...
    rover.step()
    assert s.plan_id == plan_id and s.margin_m == margin     # ... but not any more


def test_it_stops_before_the_obstacle_when_no_lane_change_covers_the_uncertainty():
    s = session()
    rover = Rover(s)
    rover.uncertainty = _uncertainty(0.05)
    rover.run(120)                                    # 6 s: 2 m on, 8 m from the cube
    s.take_news()
    rover.uncertainty = _uncertainty(5.0)             # far beyond what a lane change covers
    rover.step()
    assert s.plan.status == 'stop'
    log = logged(s)
    assert any(level == 'error' and 'stopping before it' in text for level, text in log), log
    rover.run(600)
    assert rover.speeds == (0.0, 0.0) and rover.pose.x < 9.0 - 1.0    # short of the cube


def test_open_loop_is_the_papers_plan_exactly_and_a_switch_of_mode_replans():
    """No lag trim (the references end on the goal), no tracking budget and no margin for
    the pose's uncertainty: the corridor is the half width, the clearance and the
    stream's margin alone."""
    from pip_rover_planner.planner_spec import TRACKING_ONLY, config_from_parameters
    from pip_rover_planner.planner_spec import PARAMETERS
    values = {p.name: p.default for p in PARAMETERS}
    closed, _, _ = config_from_parameters(values)
    opened, _, _ = config_from_parameters({**values, 'tracking.mode': 'open_loop'})
    assert closed.tracking_budget_m == 0.2 and opened.tracking_budget_m == 0.0
    assert 'tracking.mode' not in TRACKING_ONLY
    s = PlanSession(PlannerConfig(geometry=G), Pose2D(), Obstacle.cube(10.0, 0.3, 2.0),
                    TrackingConfig(mode='open_loop', bandwidth_rad_s=0.5))
    for side in ('left', 'right'):
        s.set_wheel_loop(side, [0.0, 0.1], [1.0, -0.9], T, math.inf)   # lag: a trim if closed
    rover = Rover(s)
    rover.uncertainty = _uncertainty(0.2)
    rover.step()
    assert s.margin_m == 0.0 and s.cfg.uncertainty_margin_m == 0.0
    end = s.plan.end_pose
    assert (end.x, end.y) == pytest.approx((20.0, 0.0), abs=1e-3)        # not trimmed
    cfg = s.cfg
    assert cfg.corridor_m == pytest.approx(cfg.rover_half_width_m + cfg.clearance_m
                                           + cfg.stream_margin_m)
    plan_id = s.plan_id
    change = s.check(s.asked, s.origin, s.obstacle,
                     TrackingConfig(bandwidth_rad_s=0.5, preview=False))
    s.apply(change, start_changed=False, replan=True)                    # to closed loop
    assert s.plan_id == plan_id + 1 and s.cfg.uncertainty_margin_m == s.margin_m
    end = s.plan.end_pose
    assert end.x < 20.0 - 0.01                                           # trimmed for the lag
    assert any('m short of it for the wheel loops\' lag' in text for _, text in logged(s))
    # With the references' lead (10 samples for this loop), built up from rest on the ramp
    # by skipping every other sample, the plan runs past the goal by what they skip.
    s.apply(s.check(s.asked, s.origin, s.obstacle, TrackingConfig(bandwidth_rad_s=0.5)),
            start_changed=False, replan=True)
    assert s.tracker.preview == 10 and s.plan.end_pose.x > 20.0 + 0.01


def test_the_tracker_is_told_the_wheel_noise_the_pose_message_stands_for():
    """The wheel-speed noise behind the turn rate's variance reaches the tracker (its
    settle rule at rest does not turn below it); a pose without a covariance states none."""
    seen = []
    for noise in (0.05, None):
        s = session()
        step = s.tracker.step
        s.tracker.step = lambda k, sample, problem='', step=step: (
            seen.append(sample.wheel_noise_rad_s), step(k, sample, problem))[1]
        rover = Rover(s)
        rover.uncertainty = None if noise is None else _uncertainty(noise)
        rover.run(3)
        assert seen[-1] == pytest.approx(noise or 0.0)
