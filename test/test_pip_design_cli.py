"""``pip_design`` as the user runs it: the installed console script (once), and its
``main`` in this process for the rest (the same code, without a Python start-up each)."""

import json

import numpy as np
import pytest

from helpers import run_cli, run_exe
from pip_rover_control.tdc import TransferFunction, save_model


def pip_design(*args, check=True):
    return run_cli('pip_rover_control', 'pip_design', *args, check=check)


def test_reproduces_eq16_right():
    """Through the installed executable, as ``ros2 run`` finds it."""
    out = run_exe('pip_rover_control', 'pip_design', '--a', -0.2507, '--b', 0.9572, '--q', 700, 1, '--r', 10, '--json')
    data = json.loads(out.stdout)
    np.testing.assert_allclose(np.round(data['gains'], 4), [0.2580, -0.0384])
    assert set(data) == {'gains', 'closed_loop_poles', 'settling_samples', 'overshoot',
                         'peak_control'}
    assert data['settling_samples'] == 104
    assert all(len(p) == 2 for p in data['closed_loop_poles'])


def test_text_output_and_left_wheel():
    out = pip_design('--a', -0.25, '--b', 1.2639, '--q', 50, 1, '--r', 1)
    assert 'k = [0.1957, -0.1036]' in out.stdout
    assert '28 samples' in out.stdout


def test_poles_and_gains_methods():
    data = json.loads(pip_design('--a', -0.2507, '--b', 0.9572, '--poles', 0.8, 0.8,
                                 '--json').stdout)
    np.testing.assert_allclose([p[0] for p in data['closed_loop_poles']], [0.8, 0.8], atol=1e-6)
    data = json.loads(pip_design('--a', -0.2507, '--b', 0.9572, '--gains', 0.2580, -0.0384,
                                 '--json').stdout)
    assert data['settling_samples'] == 105


def test_model_file(tmp_path):
    f = tmp_path / 'm.yaml'
    save_model(f, TransferFunction(a=[-0.2507], b=[0.9572]), {'rt2': 0.97})
    data = json.loads(pip_design('--model', f, '--q', 700, 1, '--r', 10, '--json').stdout)
    np.testing.assert_allclose(np.round(data['gains'], 4), [0.2580, -0.0384])


@pytest.mark.parametrize('args, words', [
    (['--a', -0.2507, '--b', 0.9572, '--q', 700, 1, 5, '--r', 10], 'q must have 2 entries'),
    (['--a', -0.2507, '--b', 0.9572, '--q', 700, 1, '--r', 0], 'r must be > 0'),
    (['--a', -0.2507, '--b', 0.9572, '--q', 700, 'nan', '--r', 1], 'must be finite'),
    (['--a', -0.5, '--b', 1, -0.5, '--q', 1, 1, 1, '--r', 1], 'pole-zero cancellation'),
    (['--a', -0.2507, '--b', 0.9572, '--poles', 1.5, 0.1], 'inside the unit circle'),
    (['--a', -0.2507, '--b', 0.9572, '--gains', 0.258, 2.0], 'unstable'),
    (['--a', -0.2507, '--b', 0.9572], 'exactly one design'),
    (['--model', '/nonexistent/model.yaml', '--poles', 0.5, 0.5], 'cannot read a YAML model file'),
    # Values near 1e300 are refused by name in one line, with no numpy RuntimeWarning before
    # it, not as "Array must not contain infs or NaNs" nor blamed on controllability.
    (['--a', -0.2507, '--b', 0.9572, '--q', 1e308, 1e308, '--r', 1e-308], 'q must be within +-1e+150'),
    (['--a=-0.25', '--b', 1e300, '--poles', 0.5, 0.5], 'b must be within +-1e+150'),
    (['--a', -0.2507, '--b', 0.9572, '--bogus'], 'unrecognized arguments'),
    (['--a', -0.2507, '--b', 0.9572, '--q', 700, 1, '--r', 10, '--monte-carlo', 50],
     'needs the model\'s uncertainty'),
    (['--a', -0.2507, '--b', 0.9572, '--q', 700, 1, '--r', 10, '--monte-carlo', 50,
      '--model-sd', 0.01], '--model-sd must have 2 entries'),
    (['--a', -0.2507, '--b', 0.9572, '--q', 700, 1, '--r', 10, '--plot', 'x.png'],
     'give --monte-carlo N too'),
])
def test_bad_input_is_one_line_exit_2(args, words):
    out = pip_design(*args, check=False)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert words in lines[0]
    assert 'Traceback' not in out.stderr
    assert out.stdout == ''


def test_bad_model_file_layout(tmp_path):
    f = tmp_path / 'bad.yaml'
    f.write_text('model: {a: [-0.2], b: [1.0], colour: blue}\n')
    out = pip_design('--model', f, '--poles', 0.5, 0.5, check=False)
    assert out.returncode == 2 and 'unknown keys' in out.stderr


def test_a_binary_model_file_is_named_in_one_line(tmp_path):
    """A binary model file is named in one line, not a UTF-8 decode error."""
    f = tmp_path / 'binary.yaml'
    f.write_bytes(bytes(range(256)) * 4)
    out = pip_design('--model', f, '--poles', 0.5, 0.5, check=False)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert f'{f} is not a text file' in out.stderr


def test_a_warning_is_one_line_too():
    """Extreme but valid weights: scipy's DARE cross-check fails, and that is one line."""
    out = pip_design('--a', -0.25, '--b', 1, '--q', 1e140, 1e140, '--r', 1e-140, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stderr == '' or all(line.startswith('pip_design: warning: ')
                                   for line in out.stderr.strip().splitlines()), out.stderr
