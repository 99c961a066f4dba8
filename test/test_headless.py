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
    monkeypatch.setenv('ROS_DOMAIN_ID', own_domain_env(92)['ROS_DOMAIN_ID'])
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
