"""The whole mission: the full graph in one process, and scripts/mission's runner end to end."""

import csv
import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from helpers import (ROOT, executable, load_params, make_node, own_domain_env, run_cli,
                     spin_until)
from pip_rover_control.controller_node import PIPControllerNode
from pip_rover_planner.odometry_node import OdometryNode
from pip_rover_planner.planner_node import PathPlannerNode
from pip_rover_sim.sim_node import RoverSimNode

pytestmark = pytest.mark.ros
MATCHED = ROOT / 'config' / 'rover_matched.yaml'


def params(config, node, **extra):
    """The node's parameters from the file: the shared /** section, then its own."""
    data = yaml.safe_load(config.read_text())
    merged = dict(data.get('/**', {}).get('ros__parameters', {}))
    merged.update(load_params(config, node))
    merged.update(extra)
    return merged


def test_full_graph_in_process_reaches_the_goal(executor):
    nodes = {}
    for side in ('left', 'right'):
        p = params(MATCHED, f'{side}_pip', lock_step=True, use_sim_time=True)
        p.pop('sample_rate_hz', None), p.pop('wheel_radius_m', None), p.pop('track_m', None)
        nodes[side] = make_node(executor, PIPControllerNode, f'{side}_pip', p)
    odo = make_node(executor, OdometryNode, 'odometry',
                    {k: v for k, v in params(MATCHED, 'odometry', use_sim_time=True).items()
                     if k != 'sample_rate_hz'})
    planner = make_node(executor, PathPlannerNode, 'path_planner',
                        params(MATCHED, 'path_planner', use_sim_time=True))
    sim = make_node(executor, RoverSimNode, 'rover_sim',
                    params(MATCHED, 'rover_sim', fast=True, fast_timeout_s=0.5,
                           wait_for_nodes=['odometry', 'path_planner']))
    spin_until(executor, lambda: planner.session.finished and sim.plant.k > 0
               and abs(sim.plant.true_speed_rad_s('left')) < 1e-4
               and abs(sim.plant.true_speed_rad_s('right')) < 1e-4, timeout_s=180)
    end = planner.session.tracker.goal
    truth = sim.plant.pose
    assert math.hypot(truth.x - end.x, truth.y - end.y) <= 0.05
    assert abs(math.degrees(truth.yaw - end.yaw)) <= 0.1
    est = odo.core.pose
    assert math.hypot(est.x - truth.x, est.y - truth.y) <= 1e-6     # noise-free: odometry = truth
    assert planner.session.plan.status == 'avoid' and planner.session.plan.min_clearance_m >= 0.3 - 1e-9
    assert planner.session.tracker.status.goal_reached and planner.session.tracker.status.mode == 'closed_loop'
    assert sim.lock_step.timeouts == 0


def run_mission(config, out, offset, *extra):
    res = subprocess.run([executable('pip_rover_sim', 'mission'), '--config', str(config),
                          '--out', str(out), '--timeout', '240', *extra], env=own_domain_env(offset),
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['lock_step_timeouts'] == 0, res.stderr[-2000:]
    assert 'lock-step timeout' not in res.stderr, res.stderr[-2000:]
    return summary, res.stdout


def test_mission_matched_configuration_meets_its_targets(tmp_path):
    """The matched configuration's figures, headless (the graph gives the same: the
    headless tests, and the process-per-node one below)."""
    summary, stdout = run_mission(MATCHED, tmp_path, 20, '--headless')
    assert list(summary) == ['final_position_error_m', 'final_heading_error_deg',
                             'true_final_position_error_m', 'true_final_heading_error_deg',
                             'min_obstacle_clearance_m', 'settling_samples', 'wheel_speed_iae',
                             'peak_command', 'saturation_count', 'wall_time_s',
                             'real_time_factor', 'ended', 'lock_step_timeouts', 'config',
                             'cross_track_error_max_m', 'cross_track_error_rms_m',
                             'goal_reached', 'tracking_mode', 'fused_final_position_error_m',
                             'fused_final_heading_error_deg', 'stop_reason']
    assert summary['stop_reason'] == ''
    assert summary['fused_final_position_error_m'] is None      # no fixes in this config
    assert summary['ended'] == 'at rest'
    assert summary['tracking_mode'] == 'closed_loop' and summary['goal_reached'] is True
    assert summary['cross_track_error_max_m'] <= 0.01
    # The targets of the mission issue, in ground truth, on the nominal simulated plant.
    assert summary['true_final_heading_error_deg'] <= 0.1
    assert summary['true_final_position_error_m'] <= 0.05
    assert summary['final_position_error_m'] <= 0.05
    assert summary['min_obstacle_clearance_m'] >= 0.3 - 0.01
    assert summary['settling_samples'] == {'left': 28, 'right': 28}
    assert summary['saturation_count'] == 0
    assert 'final_position_error_m' in stdout                     # the table on the terminal
    for name in ('trajectory.png', 'wheels.png', 'velocity.png'):
        assert (tmp_path / name).stat().st_size > 20_000
    with open(tmp_path / 'mission.csv') as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) > 1000
    assert float(rows[-1]['true_x']) == pytest.approx(20.0, abs=0.05)


def test_mission_paper_configuration_reaches_the_goal_with_tracking(tmp_path):
    """The default job: the paper's gains, pose tracking on, ends within 5 cm and 0.5 deg
    in ground truth with the clearance kept (headless: the cores' figures)."""
    summary, _ = run_mission(ROOT / 'config' / 'rover.yaml', tmp_path, 8, '--headless')
    assert summary['settling_samples'] == {'left': 28, 'right': 104}
    assert summary['tracking_mode'] == 'closed_loop' and summary['goal_reached'] is True
    assert summary['true_final_position_error_m'] <= 0.05
    assert summary['true_final_heading_error_deg'] <= 0.5
    assert summary['min_obstacle_clearance_m'] >= 0.3
    assert summary['ended'] == 'at rest'


def test_in_process_mission_is_the_multi_process_one_to_the_byte(tmp_path):
    """scripts/mission --in-process: every node in the runner's process, on one executor,
    gives the same mission.csv to the byte as a process per node (the default job), with
    the nodes' log in logs/nodes.log."""
    config = ROOT / 'config' / 'rover.yaml'
    apart, _ = run_mission(config, tmp_path / 'processes', 10)
    together, stdout = run_mission(config, tmp_path / 'one', 11, '--in-process')
    assert 'in process' in stdout.splitlines()[0]
    a = (tmp_path / 'processes' / 'mission.csv').read_bytes()
    assert len(a.splitlines()) > 1000
    assert (tmp_path / 'one' / 'mission.csv').read_bytes() == a
    assert together['true_final_position_error_m'] == apart['true_final_position_error_m']
    log = (tmp_path / 'one' / 'logs' / 'nodes.log').read_text()
    assert '[path_planner]: plan finished' in log and '[rover_sim]: graph ready: stepping' in log


def test_mission_paper_configuration_open_loop_is_the_paper(tmp_path):
    """tracking.mode open_loop streams the plan alone, as the paper does: the mismatched
    wheel dynamics turn the rover while it speeds up, so it ends far from the goal.  Each
    loop has unit DC gain, so each wheel would in time turn exactly as far as its reference
    in all; but standstill stops the integral once a zero reference has lasted the settling
    time, and the slow right wheel (104 samples, pole 0.963) still has a little to catch up
    then: about half a degree of heading.  Headless: the cores' figures."""
    summary, _ = run_mission(ROOT / 'config' / 'rover.yaml', tmp_path, 9, '--headless',
                             '--set', 'path_planner:tracking.mode=open_loop')
    assert summary['tracking_mode'] == 'open_loop'
    assert summary['true_final_position_error_m'] > 10.0
    assert 0.1 < summary['true_final_heading_error_deg'] < 1.0
    assert summary['ended'] == 'at rest'
    assert 'tracking.mode=open_loop' in summary['config']


def test_mission_bad_config_is_one_line(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**/rover_sim:\n  ros__parameters: {}\n')
    res = subprocess.run([executable('pip_rover_sim', 'mission'), '--config', str(bad),
                          '--out', str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and 'has no section for' in res.stderr


def _mission_cli(tmp_path, *args, timeout=120):
    return subprocess.run([executable('pip_rover_sim', 'mission'), '--out', str(tmp_path / 'o'),
                           *args], env=own_domain_env(14), capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.mark.parametrize('args, words, graph', [
    (['--max-sim-time', '0'], 'argument --max-sim-time', False),
    (['--max-sim-time', '-1'], 'argument --max-sim-time', False),
    (['--max-sim-time', 'nan'], 'argument --max-sim-time', False),
    (['--timeout', 'nan'], 'argument --timeout', False),
    (['--set', 'path_planner:enabled=false'], 'path_planner:enabled is false', False),
    (['--set', 'left_pip:design.r=-1'], 'must be within', False),
    (['--set', 'path_planner:goal_distance_m=nan'], 'expected a finite float', False),
    (['--set', 'path_planner:tracking.mode=bogus'], 'path_planner refused its parameters', True),
    (['--in-process', '--set', 'path_planner:tracking.mode=bogus'],
     'path_planner refused its parameters', True),
])
def test_a_refused_mission_is_one_line_and_exit_2(tmp_path, monkeypatch, args, words, graph):
    """Every refusal of the user's input is one line and exit code 2: bad numbers, a
    disabled planner (which sat at sim time 0 until the wall timeout), a parameter out of
    its range, and a value a node refuses at start (which exited 1 after a blank line).
    Those refused before a graph starts run the command's main in this process; a node's
    refusal comes from the graph, through the installed executable."""
    if graph:
        res = _mission_cli(tmp_path, *args)
    else:
        monkeypatch.chdir(ROOT)
        res = run_cli('pip_rover_sim', 'mission', '--out', tmp_path / 'o', *args, check=False)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr[-2000:]
    assert len([ln for ln in lines if ln.startswith('mission: error:')]) == 1, res.stderr
    assert words in res.stderr and not res.stderr.startswith('\n')


def test_set_reads_numbers_as_python_does_and_strings_as_given():
    from pip_rover_sim.mission import node_specs, override_value
    specs = node_specs()
    assert override_value('path_planner', 'goal_distance_m', '1e1', specs['path_planner']) == 10.0
    assert override_value('path_planner', 'tracking.max_replans', '3', specs['path_planner']) == 3
    assert override_value('path_planner', 'tracking.max_replans', '3e0',
                          specs['path_planner']) == 3
    assert override_value('path_planner', 'tracking.mode', 'on', specs['path_planner']) == 'on'
    assert override_value('path_planner', 'enabled', 'True', specs['path_planner']) is True
    assert override_value('rover_sim', 'left.a', '[-0.25]', specs['rover_sim']) == [-0.25]
    for name, text in (('tracking.max_replans', '2.5'), ('enabled', 'yes'),
                       ('goal_distance_m', 'inf'), ('left.a', '3')):
        node = 'rover_sim' if name == 'left.a' else 'path_planner'
        with pytest.raises(ValueError, match='expected a'):
            override_value(node, name, text, specs[node])


def test_set_refuses_every_ranged_parameter_beyond_its_range_from_the_specs():
    """From each mission node's spec: a value just beyond either end of a parameter's
    range is one ValueError naming the range, and its ends are taken."""
    from pip_rover_sim.mission import node_specs, override_value
    checked = 0
    for node, spec in node_specs().items():
        for p in spec:
            if p.range is None or isinstance(p.default, (bool, list, str)):
                continue
            lo, hi = p.range
            for end in (lo, hi):
                assert override_value(node, p.name, repr(end), spec) == end
            for beyond in (lo - abs(lo) - 1, hi + abs(hi) + 1):
                text = str(int(beyond)) if isinstance(p.default, int) else repr(float(beyond))
                with pytest.raises(ValueError, match=rf'^--set {node}:{p.name}=.*must be within'):
                    override_value(node, p.name, text, spec)
            checked += 1
    assert checked > 100


def test_a_graph_that_does_not_start_says_who_waits_for_what(tmp_path, monkeypatch):
    """Two right controllers and no left one: rover_sim never finds the left wheel's, and
    the mission ends on its start limit naming what each node waits for (it sat at sim
    time 0 until the wall timeout, saying only "not finished")."""
    from pip_rover_sim import mission
    monkeypatch.setattr(mission, 'START_LIMIT_S', 4.0)
    monkeypatch.setenv('ROS_DOMAIN_ID', str(own_domain_env(13)['ROS_DOMAIN_ID']))
    setup = mission.prepare(ROOT / 'config' / 'rover.yaml', {'left_pip': {'wheel': 'right'}},
                            tmp_path)
    with pytest.raises(mission.MissionError, match='no sample after 4 s: the graph is not ready '
                       r'\(.*rover_sim waits for .*a controller of the left wheel'):
        mission.run_mission(setup, in_process=True, out=tmp_path, timeout_s=60)


def test_a_lock_step_whose_ticks_all_time_out_is_stalled():
    from types import SimpleNamespace as M

    from pip_rover_sim.mission_report import MissionLog
    log = MissionLog()
    for tick, timeouts in ((0, 0), (5, 1), (9, 2), (10, 3)):
        log.feed('/sim/lock_step', M(tick=tick, timeouts=timeouts))
    assert not log.lock_step_stalled(3)                    # timeouts, but ticks between them
    log.feed('/sim/lock_step', M(tick=11, timeouts=4))
    assert log.lock_step_stalled(3)                         # ticks 9, 10, 11: three in a row


def test_odometry_trajectory_keeps_the_newest_poses(executor):
    from nav_msgs.msg import Path
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    odo = make_node(executor, OdometryNode, 'odometry',
                    {'trajectory_every': 5, 'trajectory_max_poses': 8})
    got = []
    probe = Node('probe', context=executor.context)
    probe.create_subscription(Path, 'trajectory', got.append, 10)
    executor.add_node(probe)
    pub = probe.create_publisher(JointState, 'joint_states', 100)
    spin_until(executor, lambda: pub.get_subscription_count() > 0
               and odo.count_publishers('joint_states') > 0)
    for k in range(20):                          # 20 samples straight ahead at 1 rad/s
        msg = JointState(name=['left_wheel_joint', 'right_wheel_joint'], velocity=[1.0, 1.0])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(50_000_000 * k, 1_000_000_000)
        pub.publish(msg)
    spin_until(executor, lambda: len(got) == 4)       # every 5th of 20 samples
    assert [len(p.poses) for p in got] == [5, 8, 8, 8]
    xs = [p.pose.position.x for p in got[-1].poses]
    # r = 0.1 m at 1 rad/s: 5 mm a sample; the newest 8 of 19 steps end at 95 mm.
    assert xs == pytest.approx([0.005 * k for k in range(12, 20)], abs=1e-12)


def test_seeded_noisy_missions_are_byte_identical(tmp_path):
    """Four fast-mode missions with a seeded tachometer noise of 0.05 rad/s, a process per
    node and in one process in turn, give the same mission.csv to the byte: the lock step
    pairs by stamp, tick 0 comes once every node says ready, each sample's pose makes the
    next sample's references (answered once), and the noise is drawn by sample index.
    Each is cut at 20 s to keep the test short."""
    data = yaml.safe_load(MATCHED.read_text())
    data['/**/rover_sim']['ros__parameters'].update(tach_noise_std_rad_s=0.05, seed=11)
    config = tmp_path / 'noisy.yaml'
    config.write_text(yaml.safe_dump(data))
    csvs = []
    for i in range(4):
        out = tmp_path / f'run{i}'
        summary, stdout = run_mission(config, out, 15 + i, '--max-sim-time', '20',
                                      *(['--in-process'] if i % 2 else []))
        assert summary['ended'] == 'max sim time' and 'cut short at 20 s' in stdout
        csvs.append((out / 'mission.csv').read_bytes())
    assert len(csvs[0].splitlines()) > 300
    noise = [float(r['speed_left']) for r in csv.DictReader(csvs[0].decode().splitlines())][:20]
    assert any(abs(y) > 1e-3 for y in noise)          # the noise is there, at rest too
    assert all(c == csvs[0] for c in csvs[1:])


def test_mission_refuses_nodes_at_different_rates_and_notes_model_gaps(tmp_path):
    from pip_rover_sim.mission import check_config, cross_check
    data = yaml.safe_load(MATCHED.read_text())
    assert cross_check(data) == []                    # the matched config: models = plant
    data['/**/rover_sim']['ros__parameters'].update({'right.gain_mismatch': 1.1})
    (note,) = cross_check(data)
    assert note.startswith("right_pip's model") and 'gain x1.1' in note
    data['/**/left_pip']['ros__parameters']['sample_rate_hz'] = 10.0
    with pytest.raises(ValueError, match='different rates .*left_pip 10 Hz'):
        cross_check(data)
    bad = tmp_path / 'rates.yaml'
    bad.write_text(yaml.safe_dump(data))
    res = subprocess.run([executable('pip_rover_sim', 'mission'), '--config', str(bad),
                          '--out', str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert check_config(MATCHED)


def test_noisy_rover_comes_to_an_exact_stop_after_the_plan(executor):
    """0.2 rad/s of tachometer noise: once the plan has ended, the controllers' standstill
    drives exactly 0, and within 2 s of sim time the true wheel speeds are below 1e-6 rad/s
    (the model motor decays geometrically at 0 drive: it reaches no exact 0) and keep
    falling: no creep.  Without standstill they crept at 0.5-12 mm/s for ever."""
    nodes = {}
    for side in ('left', 'right'):
        p = params(MATCHED, f'{side}_pip', lock_step=True, use_sim_time=True)
        p.pop('wheel_radius_m', None), p.pop('track_m', None)
        nodes[side] = make_node(executor, PIPControllerNode, f'{side}_pip', p)
    planner = make_node(executor, PathPlannerNode, 'path_planner',
                        params(MATCHED, 'path_planner', use_sim_time=True, goal_distance_m=4.0,
                               **{'obstacle.enabled': False}))
    sim = make_node(executor, RoverSimNode, 'rover_sim',
                    params(MATCHED, 'rover_sim', fast=True, fast_timeout_s=0.5, seed=4,
                           tach_noise_std_rad_s=0.2, wait_for_nodes=['path_planner']))
    spin_until(executor, lambda: planner.session.finished, timeout_s=120)
    k_end = sim.plant.k
    rows = []
    spin_until(executor, lambda: rows.append(
        (sim.plant.k, sim.plant.true_speed_rad_s('left'), sim.plant.true_speed_rad_s('right'),
         *sim.plant.applied.values())) or sim.plant.k > k_end + 200, timeout_s=60)
    after_2s = np.array([r[1:] for r in rows if r[0] >= k_end + 40])
    assert len(after_2s) > 100
    assert np.all(after_2s[:, 2:] == 0.0)                       # the drive: exactly 0
    assert np.all(np.abs(after_2s[:, :2]) <= 1e-6)
    assert np.all(np.diff(np.abs(after_2s[:, :2]), axis=0) <= 0.0)   # and falling
    assert all(n.core.status.standstill for n in nodes.values())
    assert sim.lock_step.timeouts == 0


def test_params_files_are_installed_and_found_outside_the_tree(tmp_path, monkeypatch):
    """config/ goes to pip_rover_sim's share/, so a mission started outside the source tree
    finds the paper's params file there."""
    from ament_index_python.packages import get_package_share_directory

    from pip_rover_sim.mission import default_config
    share = Path(get_package_share_directory('pip_rover_sim')) / 'config'
    assert (share / 'rover.yaml').read_text() == (ROOT / 'config' / 'rover.yaml').read_text()
    assert (share / 'rover_matched.yaml').is_file()
    monkeypatch.chdir(tmp_path)
    assert default_config() == share / 'rover.yaml'
    monkeypatch.chdir(ROOT)
    assert default_config() == Path('config/rover.yaml')


def test_a_killed_mission_leaves_no_node_behind(tmp_path):
    """kill -9 the runner mid-run; within 2 s every node it started
    (found by the run's own params file on their command lines) has stopped by itself."""
    import os
    import signal
    import time
    runner = subprocess.Popen([executable('pip_rover_sim', 'mission'), '--config',
                               str(ROOT / 'config' / 'rover.yaml'), '--out', str(tmp_path),
                               '--set', 'rover_sim:seed=1'], env=own_domain_env(25),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def ours() -> list[int]:
        found = []
        for pid in os.listdir('/proc'):
            if pid.isdigit() and int(pid) != runner.pid:
                try:
                    cmd = open(f'/proc/{pid}/cmdline', 'rb').read()
                except OSError:
                    continue
                if str(tmp_path / 'params.yaml').encode() in cmd:
                    found.append(int(pid))
        return found
    try:
        # Killed mid-run: once rover_sim steps, every node is up and spinning.
        log = tmp_path / 'logs' / 'rover_sim.log'
        end = time.monotonic() + 60
        while time.monotonic() < end and not (log.is_file() and 'stepping' in log.read_text()):
            time.sleep(0.1)
        assert len(ours()) == 5, 'the mission did not start its five nodes'
        runner.send_signal(signal.SIGKILL)
        runner.wait(timeout=10)
        end = time.monotonic() + 2.0
        while ours() and time.monotonic() < end:
            time.sleep(0.1)
        left = ours()
        assert left == [], f'nodes left behind: {left}'
    finally:
        for pid in ours():
            os.kill(pid, signal.SIGKILL)
        if runner.poll() is None:
            runner.kill()
