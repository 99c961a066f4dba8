"""``identify`` end to end on CSV files the tests write, and its one-line errors: through
the installed executables once, and ``main`` in this process for the rest."""

import csv
import json

import numpy as np
import pytest
import scipy.signal
import yaml

from helpers import run_cli, run_exe
from pip_rover_control.ident import PRBSSpec, prbs
from pip_rover_control.tdc import load_model


def identify(*args, check=True):
    return run_cli('pip_rover_control', 'identify', *args, check=check)


def write(path, header, rows):
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


@pytest.fixture
def data(tmp_path):
    """PRBS through the paper's right motor (rpm) with white tachometer noise."""
    u = prbs(PRBSSpec(nbits=8, clock_period=2, operating_points=(30.0, 60.0), amplitude=15.0))
    y = scipy.signal.lfilter([0, 0.9572], [1, -0.2507], u)
    y += np.random.default_rng(4).normal(0, 0.5, u.size)
    return write(tmp_path / 'run.csv', ['t', 'u_right_percent', 'y_right_rpm'],
                 [[0.05 * k, a, b] for k, (a, b) in enumerate(zip(u, y, strict=False))]), u, y


def test_search_json_model_file_plot_and_pip_design(data, tmp_path):
    path, u, y = data
    model_file = tmp_path / 'right.yaml'
    png = tmp_path / 'fit.png'
    out = run_exe('pip_rover_control', 'identify', path, '--input', 'u_right_percent',
                  '--output', 'y_right_rpm', '--orders', '1:2', '1:2', '0:2', '--out', model_file,
                  '--plot', png, '--json')
    res = json.loads(out.stdout)
    assert set(res) == {'best', 'ranked'}
    assert len(res['ranked']) >= 6
    for key in ('a', 'b', 'delay', 'rt2', 'yic', 'std_errors', 'iterations'):
        assert key in res['best']
    best = res['best']
    assert (len(best['a']), len(best['b']), best['delay']) == (1, 1, 1)
    se = np.r_[best['std_errors']['a'], best['std_errors']['b']]
    assert np.all(np.abs(np.r_[best['a'], best['b']] - [-0.2507, 0.9572]) <= 3 * se)
    assert best['rt2'] > 0.99
    assert [r['yic'] for r in res['ranked']] == sorted(r['yic'] for r in res['ranked'])
    assert any(r['delay'] == 0 and not r['controller_ready'] for r in res['ranked'])
    model = load_model(model_file)
    assert model.y_unit == 'rpm' and model.sample_time_s == pytest.approx(0.05)
    meta = yaml.safe_load(model_file.read_text())['identification']
    assert meta['source']['samples'] == u.size and meta['rt2'] == pytest.approx(best['rt2'])
    assert png.stat().st_size > 10_000
    design = run_cli('pip_rover_control', 'pip_design', '--model', model_file, '--q', 700, 1,
                     '--r', 10, '--json')
    k = json.loads(design.stdout)['gains']
    np.testing.assert_allclose(k, [0.2580, -0.0384], atol=3e-3)
    # The model file holds the estimate's covariance, whose diagonal is the standard errors'
    # squares; pip_design's Monte Carlo draws from it.
    cov = np.array(meta['covariance'])
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), se, rtol=1e-9)
    env = tmp_path / 'envelope.png'
    mc = run_cli('pip_rover_control', 'pip_design', '--model', model_file, '--q', 700, 1,
                 '--r', 10, '--monte-carlo', 200, '--plot', env, '--json')
    s = json.loads(mc.stdout)['monte_carlo']
    assert s['runs'] == 200 and s['stable'] == 200
    lo, mid, hi = s['settling_samples_p5_p50_p95']
    assert lo <= mid <= hi and abs(mid - 104) <= 5            # the paper's right design: 104
    assert env.stat().st_size > 10_000


def test_text_table(data):
    path, *_ = data
    out = identify(path, '--input', 'u_right_percent', '--output', 'y_right_rpm',
                   '--orders', '1', '1', '1:2')
    assert '<- best' in out.stdout and 'R_T^2' in out.stdout


def test_sample_time_without_time_column(tmp_path):
    u = prbs(PRBSSpec(nbits=7))
    y = scipy.signal.lfilter([0, 0.9572], [1, -0.2507], u)
    f = write(tmp_path / 'nt.csv', ['u', 'y'], zip(u, y, strict=False))
    assert identify(f, '--input', 'u', '--output', 'y', '--orders', '1', '1', '1',
                    check=False).returncode == 2
    out = identify(f, '--input', 'u', '--output', 'y', '--orders', '1', '1', '1',
                   '--sample-time', '0.05', '--json')
    np.testing.assert_allclose(json.loads(out.stdout)['best']['a'], [-0.2507], atol=1e-8)


def _bad_files(tmp):
    u = prbs(PRBSSpec(nbits=7))
    y = scipy.signal.lfilter([0, 0.9572], [1, -0.2507], u)
    good = [[0.05 * k, a, b] for k, (a, b) in enumerate(zip(u, y, strict=False))]
    cases = {}
    rows = [r[:] for r in good]
    rows[50][2] = 'nan'
    cases['nan'] = (rows, 'line 52')
    rows = [r[:] for r in good]
    rows[10] = rows[10][:2]
    cases['short_row'] = (rows, 'has 2 fields, expected 3')
    rows = [r[:] for r in good]
    rows[30][0] = rows[29][0]
    cases['non_monotonic'] = (rows, 'not increasing')
    rows = [r[:] for r in good]
    for r in rows[40:]:
        r[0] += 0.05
    cases['uneven'] = (rows, 'not evenly spaced')
    rows = [[r[0], 40.0, r[2]] for r in good]
    cases['constant'] = (rows, 'input is constant')
    cases['few'] = (good[:15], 'too few samples')
    return {k: (write(tmp / f'{k}.csv', ['t', 'u', 'y'], rows), words)
            for k, (rows, words) in cases.items()}


def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path):
    out_file = tmp_path / 'never.yaml'
    for name, (path, words) in _bad_files(tmp_path).items():
        res = identify(path, '--input', 'u', '--output', 'y', '--orders', '1', '1', '1',
                       '--out', out_file, check=False)
        assert res.returncode == 2, (name, res.stderr)
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0], (name, res.stderr)
        assert 'Traceback' not in res.stderr
        assert not out_file.exists()
    res = identify(tmp_path / 'nan.csv', '--input', 'u', '--output', 'missing',
                   '--orders', '1', '1', '1', check=False)
    assert res.returncode == 2 and "no column 'missing'" in res.stderr
    res = identify(tmp_path / 'nan.csv', '--input', 'u', '--output', 'y', '--orders', '1', 'x', '1',
                   check=False)
    assert res.returncode == 2 and 'NB must be an integer' in res.stderr


def test_binary_data_out_of_range_values_and_a_missing_out_directory(tmp_path):
    """A binary input is named in one line, values near 1e300 are refused by name (not as
    "Array must not contain infs or NaNs"), and --out /nonexistent/dir/x.yaml is refused
    rather than creating the directories."""
    binary = tmp_path / 'binary.csv'
    binary.write_bytes(bytes(range(256)) * 4)
    res = identify(binary, '--input', 'u', '--output', 'y', '--orders', '1', '1', '1', check=False)
    assert res.returncode == 2 and f'{binary} is not a text file' in res.stderr, res.stderr
    u = prbs(PRBSSpec(nbits=7))
    y = scipy.signal.lfilter([0, 0.9572], [1, -0.2507], u)
    huge = write(tmp_path / 'huge.csv', ['t', 'u', 'y'],
                 [[0.05 * k, 1e300 * a, b] for k, (a, b) in enumerate(zip(u, y, strict=False))])
    res = identify(huge, '--input', 'u', '--output', 'y', '--orders', '1', '1', '1', check=False)
    assert res.returncode == 2 and 'beyond +-1e+150' in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    good = write(tmp_path / 'good.csv', ['t', 'u', 'y'],
                 [[0.05 * k, a, b] for k, (a, b) in enumerate(zip(u, y, strict=False))])
    target = tmp_path / 'nonexistent' / 'dir' / 'x.yaml'
    res = identify(good, '--input', 'u', '--output', 'y', '--orders', '1', '1', '1',
                   '--out', target, check=False)
    assert res.returncode == 2 and 'no directory' in res.stderr, res.stderr
    assert not (tmp_path / 'nonexistent').exists()
