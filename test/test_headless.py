"""Headless missions: the graph's cores in its lock step without ROS give the graph's
record to the byte, run with rclpy unimportable, and refuse what the nodes refuse."""

import json
import subprocess
import sys

import pytest

from helpers import ROOT, own_domain_env

#: The six cases: the default job, the matched config, a seeded noisy run, a run with
#: fixes, reality gaps, and a plan that ends in a stop before a 3.5 m obstacle.
CASES = {
    'default': ('rover.yaml', {}, None),
    'matched': ('rover_matched.yaml', {}, None),
    'noisy': ('rover_matched.yaml', {'rover_sim': {'tach_noise_std_rad_s': 0.05, 'seed': 11}},
              20.0),
    'fixes': ('rover.yaml', 'fixes', 25.0),
    'gaps': ('rover.yaml', {'rover_sim': {'right.radius_m': 0.102, 'left.gain_mismatch': 1.1}},
             None),
    'stop': ('rover.yaml', {'path_planner': {'obstacle.size': 3.5}}, None),
}
#: What only a run's wall clock says.
WALL = ('wall_time_s', 'real_time_factor')


def _headless(setup, max_sim_time):
    from pip_rover_sim.headless import run_headless
    from pip_rover_sim.mission_report import report
    r = run_headless(setup.data, config=setup.label, max_sim_time=max_sim_time)
    return report(r.log, r.metadata)


@pytest.mark.ros
@pytest.mark.parametrize('case', sorted(CASES))
def test_a_headless_mission_is_the_in_process_graphs_to_the_byte(case, tmp_path, monkeypatch):
    """mission.csv byte for byte and every figure of the summary but the wall time's; the
    lock-step timeouts agree too (0: the graph's run had none)."""
    from pip_rover_sim import mission
    from pip_rover_sim.mission_report import write_outputs
    monkeypatch.setenv('ROS_DOMAIN_ID', own_domain_env(47)['ROS_DOMAIN_ID'])
    config, overrides, max_sim_time = CASES[case]
    if overrides == 'fixes':
        overrides = {n: dict(v) for n, v in mission.pose_fix_overrides(2.0).items()}
    outs = {}
    for kind in ('graph', 'headless'):
        out = tmp_path / kind
        setup = mission.prepare(ROOT / 'config' / config, overrides, out)
        if kind == 'graph':
            o = mission.run_mission(setup, in_process=True, out=out, max_sim_time=max_sim_time)
            rec, summary = o.record, o.summary
        else:
            rec, summary = _headless(setup, max_sim_time)
        write_outputs(out, rec, summary)
        outs[kind] = ((out / 'mission.csv').read_bytes(),
                      {k: v for k, v in summary.items() if k not in WALL})
    assert outs['headless'][0] == outs['graph'][0]
    assert outs['headless'][1] == outs['graph'][1]
    assert outs['graph'][1]['lock_step_timeouts'] == 0
    assert outs['graph'][1]['ended'] == ('max sim time' if max_sim_time else 'at rest')


#: Runs ``pip_rover_sim.mission.main`` with every import of rclpy refused.
NO_RCLPY = '''
import sys
class Refuse:
    def find_spec(self, name, path=None, target=None):
        if name == 'rclpy' or name.startswith('rclpy.'):
            raise ImportError(name + ' is made unimportable here')
sys.meta_path.insert(0, Refuse())
from pip_rover_sim.mission import main
code = main(sys.argv[1:])
print('rclpy loaded:', [m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.')])
sys.exit(code)
'''


def test_a_headless_mission_runs_with_rclpy_unimportable(tmp_path):
    res = subprocess.run([sys.executable, '-c', NO_RCLPY, '--headless', '--max-sim-time', '5',
                          '--out', str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert 'rclpy loaded: []' in res.stdout
    summary = json.loads((tmp_path / 'summary.json').read_text())
    assert summary['ended'] == 'max sim time'
    assert sum(1 for _ in open(tmp_path / 'mission.csv')) == 101 + 1       # 5 s at 20 Hz
    assert (tmp_path / 'trajectory.png').stat().st_size > 10_000
    assert not (tmp_path / 'mission.mcap').exists()


@pytest.mark.parametrize('args, says', [
    (['--set', 'left_pip:model.a=[-2.0]'], 'open-loop pole'),            # the controller's check
    (['--set', 'path_planner:tracking.mode=sideways'], 'tracking.mode'),   # the planner's
    (['--headless', '--in-process'], 'not with --realtime or --in-process'),
])
def test_headless_refuses_what_the_nodes_refuse_in_one_line(args, says, tmp_path):
    args = args if '--headless' in args else ['--headless', *args]
    res = subprocess.run([sys.executable, '-c', NO_RCLPY, *args, '--out', str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and lines[0].startswith('mission: error: '), lines


def test_a_params_file_of_the_wrong_type_is_refused_as_rclpy_refuses_it():
    from pip_rover_common.params import Param, resolve
    spec = [Param('rate_hz', 20.0, 'a rate', (1.0, 100.0)), Param('names', ['a'], 'names')]
    assert resolve(spec, {'rate_hz': 10.0}, 'n') == {'rate_hz': 10.0, 'names': ['a']}
    for given, says in (({'rate_hz': 10}, 'is double, found integer'),
                        ({'rate_hz': 'fast'}, 'is double, found string'),
                        ({'rate_hz': 1000.0}, 'out of its range'),
                        ({'rate_hz': float('nan')}, 'out of its range'),
                        ({'names': [1, 2]}, 'is string_array, found integer_array')):
        with pytest.raises(ValueError, match=says):
            resolve(spec, given, 'n')


def test_a_yaw_comes_back_from_its_quaternion_as_from_the_message():
    """headless.carried_yaw writes out quaternion_to_yaw of a message's quaternion: the
    same float, its sign of zero included, across the circle and at its edges."""
    import math

    import numpy as np

    from pip_rover_common.msgs import quaternion_to_yaw, yaw_to_quaternion
    from pip_rover_sim.headless import carried_yaw
    yaws = [0.0, -0.0, math.pi, -math.pi, 1e-300, -1e-300, 2 * math.pi, -7.5,
            *np.random.default_rng(5).uniform(-10.0, 10.0, 2000)]
    for yaw in map(float, yaws):
        want = quaternion_to_yaw(yaw_to_quaternion(yaw))
        got = carried_yaw(yaw)
        assert got == want and math.copysign(1.0, got) == math.copysign(1.0, want), yaw


def _plan_and_truth(config, overrides=None):
    import numpy as np

    from pip_rover_sim import mission
    from pip_rover_sim.mission_report import plan_velocity, true_velocity
    import tempfile
    from pathlib import Path
    setup = mission.prepare(ROOT / 'config' / config, overrides or {}, Path(tempfile.mkdtemp()))
    rec, summary = _headless(setup, None)
    (px, py), (tx, ty) = plan_velocity(rec), true_velocity(rec)
    ok = np.isfinite(px)
    return rec, summary, float(np.sqrt(np.mean((np.hypot(px - tx, py - ty)[ok]) ** 2)))


def test_the_record_carries_the_plan_and_figure_12_compares_with_it():
    """mission.csv's plan columns are the plan's own pose and twist at each sample: the
    pose follows the twist (eqs. 1-5, to the sampling), the plan ends at rest on the goal,
    and in closed loop the achieved velocity follows the plan's, in the world frame.

    Target: 0.05 m/s RMS on the default job. With the paper's gains the right wheel's
    loop settles in 104 samples and lags its reference by 27 samples on average, so the
    references lead the plan by that much (``tracking.preview``): 0.027 m/s. Without the
    lead the equalised wheels lag the plan on the ramps and round each arc of the
    S-curve, 0.057 m/s. The matched configuration: 0.005 m/s; open loop (the paper's law,
    no lead) misses it by far."""
    import numpy as np
    rec, summary, rms = _plan_and_truth('rover.yaml')
    T = rec.sample_time_s
    x, y, yaw, v = (rec.col(c) for c in ('plan_x', 'plan_y', 'plan_yaw', 'plan_v'))
    ok = np.isfinite(x)
    assert ok[1:].all() and not ok[0]              # sample 0 is answered at rest, unplanned
    # The plan's pose follows its twist: exact arcs, so the chord per sample is v T; but
    # for the one new plan of the run (the wheels' noise measured as 0 at 2 s, applied
    # half a second later, the pass is made anew without a margin for it), which starts
    # where the rover is.
    step = np.hypot(np.diff(x[ok]), np.diff(y[ok]))
    off = np.abs(step - v[ok][:-1] * T) > 2e-3
    assert off.sum() == 1, np.flatnonzero(off)
    assert v[ok][-1] == 0.0 and rec.col('plan_w')[ok][-1] == 0.0
    # The goal, less the lag trim (a plan made at cruise trims more: 0.37 m).
    assert abs(x[ok][-1] - 20.0) < 0.5 and abs(y[ok][-1]) < 1e-4
    assert rms < 0.03, rms
    lagging = _plan_and_truth('rover.yaml', {'path_planner': {'tracking.preview': False}})
    assert 0.05 < lagging[2] < 0.06, lagging[2]
    assert _plan_and_truth('rover_matched.yaml')[2] < 0.01
    open_loop = _plan_and_truth('rover.yaml', {'path_planner': {'tracking.mode': 'open_loop'}})
    assert open_loop[2] > 0.2


def test_the_start_turns_the_default_rover_off_its_line_as_the_limits_say(tmp_path):
    """docs/limits.md and the README: the blend into closed loop passes open loop's
    unequalised references, so the default job turns 4.0 degrees right at the start and
    drifts 4.8 cm off its line (y = 0) in its first 5 s; the plan made anew at 2.55 s
    (the wheels' noise then known) starts where the rover is."""
    import math

    import numpy as np
    from pip_rover_sim import mission
    setup = mission.prepare(ROOT / 'config' / 'rover.yaml', {}, tmp_path)
    rec, _ = _headless(setup, None)
    first = rec.col('t') <= 5.0
    assert math.degrees(rec.col('true_yaw')[first].min()) == pytest.approx(-4.0, abs=0.05)
    assert np.abs(rec.col('true_y')[first]).max() == pytest.approx(0.048, abs=0.0005)
    assert rec.planned_path_since_s == pytest.approx(2.55)


def test_a_mission_that_stops_short_says_why_and_does_not_count_as_finished(tmp_path):
    """A stop plan before an obstacle it cannot pass ends at rest where it meant to stop:
    the summary says why, the line printed says it, and a study does not count it as a
    finished mission (its errors are against the stop, not the goal)."""
    from pip_rover_sim import mission
    from pip_rover_sim.montecarlo import Tolerances
    config, overrides, _ = CASES['stop']
    setup = mission.prepare(ROOT / 'config' / config, overrides, tmp_path)
    _rec, summary = _headless(setup, None)
    assert summary['ended'] == 'at rest' and 'stopping before it' in summary['stop_reason']
    assert summary['true_final_position_error_m'] < 0.05          # where it meant to stop
    assert Tolerances().judge(summary)['finished'] is False
    line = mission.plan_line({'status': 'stop', 'length_m': 1.0}, 20, summary, None)
    assert line.endswith('stopped short of the goal: ' + summary['stop_reason'])


def test_a_wheel_still_turning_at_the_goal_is_stopped_there(tmp_path):
    """Motors with a 4.5 % dead zone and a right motor 8 % weaker than its model (a draw of
    the 200-run study): the pose reaches the goal while the wheel loops' tail still
    turns the wheels, and the tail is cut there with a stop, on which the controllers
    drive 0 at once. Tracking the zero reference down through the paper's right loop
    (5 s to settle) instead carried the rover 5.3 cm past the goal."""
    from pip_rover_sim import mission
    gaps = {'left.gain_mismatch': 0.988, 'right.gain_mismatch': 0.919,
            'left.pole_mismatch': 0.922, 'right.pole_mismatch': 0.814, 'dead_zone_percent': 4.5}
    setup = mission.prepare(ROOT / 'config' / 'rover.yaml',
                            {'rover_sim': gaps, 'path_planner': {'obstacle.x': 8.44,
                                                                 'obstacle.y': 0.33,
                                                                 'obstacle.size': 1.43}},
                            tmp_path)
    rec, summary = _headless(setup, None)
    past = rec.col('true_x').max() - 20.0
    assert past < 0.03, past
    assert summary['true_final_position_error_m'] < 0.05


def _radius_gap(tmp_path, tolerance):
    """The default job with the right wheel's true radius 2 % above wheel_radius_m, no
    fixes, and the radius declared known to ``tolerance`` (and the track as well)."""
    from pip_rover_sim import mission
    told = {'wheel_radius_std_rel': tolerance}
    setup = mission.prepare(ROOT / 'config' / 'rover.yaml',
                            {'rover_sim': {'right.radius_m': 0.102},
                             'odometry': {**told, 'track_std_rel': tolerance},
                             'path_planner': told}, tmp_path)
    return _headless(setup, None)


def test_a_radius_known_only_to_a_tolerance_is_covered_by_a_stop_not_driven_into(tmp_path):
    """Wheel odometry cannot see a radius 2 % off: told the radius is exact (the default),
    the rover follows its odometry into the obstacle. Told it is known to 1 %, odometry's
    covariance considers it, the pass would need metres more than any lane change of the
    planner's limits gives, and the rover stops before the obstacle, saying why; told
    0.1 %, the pass widens by 0.69 m (3 sigma of what 0.1 % does over the 12.7 m to the
    pass's end; a 2 % error is then far beyond what the rover was told)."""
    import numpy as np
    exact_rec, exact = _radius_gap(tmp_path / 'exact', 0.0)
    assert exact['min_obstacle_clearance_m'] < 0.0
    _, told = _radius_gap(tmp_path / 'told', 0.01)
    assert 'stopping before it' in told['stop_reason'], told['stop_reason']
    assert told['min_obstacle_clearance_m'] >= 0.3
    wider_rec, wider = _radius_gap(tmp_path / 'wider', 0.001)
    assert wider['stop_reason'] == ''
    # The pass goes right of the obstacle (0.3 m left of the line).
    widened = np.nanmin(exact_rec.col('plan_y')) - np.nanmin(wider_rec.col('plan_y'))
    assert 0.4 < widened < 0.7, widened


def _fixed_noisy(tmp_path, seed, approach):
    """The default job with 0.1 rad/s of tachometer noise (seed ``seed``) and 2 Hz fixes
    of 3 cm, with the final approach ``approach`` ((m, m/s), or None)."""
    from pip_rover_sim import mission
    overrides = {'rover_sim': {'tach_noise_std_rad_s': 0.1, 'seed': seed,
                               'pose_fix.noise_std_m': 0.03}}
    for node, values in mission.pose_fix_overrides(2.0).items():
        overrides.setdefault(node, {}).update(values)
    if approach:
        overrides['path_planner'].update(final_approach_m=approach[0],
                                         final_approach_speed_m_s=approach[1])
    setup = mission.prepare(ROOT / 'config' / 'rover.yaml', overrides, tmp_path)
    return _headless(setup, None)[1]


def test_a_final_approach_brings_a_noisy_rover_onto_the_goal_across_the_line(tmp_path):
    """The worst of the noise bench's 50 seeds at 0.1 rad/s with 2 Hz fixes: at cruise the
    tracking halves a lateral error over 1.8 m, and the rover, held on the line its fused
    estimate drifts from over the last metre, ends 8.0 cm off. Over a final 0.6 m at 0.1
    m/s, with the gains scheduled on the speed (the same poles in time: a quarter of the
    distance), it ends within 4 cm (3.6)."""
    cruise = _fixed_noisy(tmp_path / 'cruise', 40, None)
    assert cruise['true_final_position_error_m'] > 0.07
    approach = _fixed_noisy(tmp_path / 'approach', 40, (0.6, 0.1))
    assert approach['true_final_position_error_m'] < 0.04, approach['true_final_position_error_m']
    assert approach['ended'] == 'at rest'                        # finished, not cut short
    assert approach['stop_reason'] == ''


def test_a_plan_status_is_built_only_if_no_newer_one_replaces_it(monkeypatch):
    """Headless defers each unfinished status (its message costs more than the planning of
    the sample): the record keeps only the last, so only the last is built, and a status
    fed as a message replaces one deferred. The byte-equality cases check the status the
    record ends with against the graph's."""
    from types import SimpleNamespace

    import pip_rover_sim.mission_report as mr
    monkeypatch.setattr(mr, 'plan_status_dict', lambda msg: {'from': msg})
    built = []

    def later(n):
        def make():
            built.append(n)
            return f'message {n}'
        return make

    log = mr.MissionLog()
    log.defer_status(later(1))
    log.defer_status(later(2))
    assert built == []
    assert log.plan_status == {'from': 'message 2'} and built == [2]
    assert log.plan_status == {'from': 'message 2'} and built == [2]       # built once
    log.defer_status(later(3))
    stamp = SimpleNamespace(sec=1, nanosec=0)
    fed = SimpleNamespace(finished=False, header=SimpleNamespace(stamp=stamp))
    log.feed('/plan/status', fed)
    assert log.plan_status == {'from': fed} and built == [2]
