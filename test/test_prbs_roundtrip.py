"""The full TDC chain on the simulated plant: PRBS run, identify, pip_design --model."""

import json
import subprocess

import numpy as np
import pytest

from helpers import ROOT, executable, load_params, make_node, spin_until
from pip_rover_control.prbs_node import PRBSExperimentNode
from pip_rover_sim.sim_node import RoverSimNode

pytestmark = pytest.mark.ros
TRUE = {'left': ([-0.25], [1.2639]), 'right': ([-0.2507], [0.9572])}   # the sim's defaults


def test_prbs_identify_design_round_trip(executor, tmp_path):
    csv_path = tmp_path / 'prbs.csv'
    runner = make_node(executor, PRBSExperimentNode, 'prbs_experiment',
                       {'output_csv': str(csv_path), 'prbs.nbits': 8, 'prbs.clock_period': 2,
                        'prbs.operating_points': [30.0, 60.0], 'prbs.amplitude': 15.0})
    params = load_params(ROOT / 'config' / 'rover.yaml', 'rover_sim')
    params.update({'fast': True, 'fast_timeout_s': 0.2, 'tach_noise_std_rad_s': 0.05, 'seed': 7})
    sim = make_node(executor, RoverSimNode, 'rover_sim', params)
    spin_until(executor, lambda: runner.finished, timeout_s=120)
    assert sim.stats.missed == 0
    assert csv_path.exists()
    for side, (a, b) in TRUE.items():
        model_file = tmp_path / f'{side}.yaml'
        out = subprocess.run([executable('pip_rover_control', 'identify'), str(csv_path),
                              '--input', f'u_{side}_percent', '--output', f'y_{side}_rpm',
                              '--orders', '1:2', '1:2', '1:2', '--out', str(model_file), '--json'],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        best = json.loads(out.stdout)['best']
        assert (len(best['a']), len(best['b']), best['delay']) == (1, 1, 1)
        est = np.r_[best['a'], best['b']]
        se = np.r_[best['std_errors']['a'], best['std_errors']['b']]
        # The sim's true model is recovered within its standard errors (3 s.e.: 99.7 %).
        assert np.all(np.abs(est - np.r_[a, b]) <= 3 * se), (side, est, se)
        design = subprocess.run([executable('pip_rover_control', 'pip_design'), '--model',
                                 str(model_file), '--q', '50', '1', '--r', '1', '--json'],
                                capture_output=True, text=True, timeout=60)
        assert design.returncode == 0, design.stderr
        assert len(json.loads(design.stdout)['gains']) == 2
