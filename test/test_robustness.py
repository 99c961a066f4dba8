"""The robustness study: its spec and draws (pure), and the robustness command end to end
(bad specs refused before any run, seed replay of one run, Ctrl-C keeping finished runs,
the paired comparison)."""

import csv
import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import ROOT, as_in_a_terminal, executable, own_domain_env, run_cli
from pip_rover_sim.montecarlo import Allowed, PerturbSpec, Tolerances, flatten, statistics

ALLOWED = {'rover_sim': {'left.gain_mismatch': Allowed(1.0, (0.01, 100.0)),
                         'slip_noise_std': Allowed(0.0, (0.0, 0.5)),
                         'seed': Allowed(0, (0, 2 ** 31 - 1)),
                         'left.delay': Allowed(1, (1, 50))},
           'path_planner': {'obstacle.y': Allowed(0.3, (-1e6, 1e6))}}


def spec(data):
    return PerturbSpec.from_mapping(data, ALLOWED, source='spec.yaml')


@pytest.mark.parametrize('data, words', [
    ({'rover_simm': {'seed': {'values': [1]}}}, 'unknown node'),
    ({'rover_sim': {'left.gain': {'uniform': [0.9, 1.1]}}}, 'left.gain: not a parameter'),
    ({'rover_sim': {'left.gain_mismatch': {'uniform': [1.1, 0.9]}}}, 'low must not exceed high'),
    ({'rover_sim': {'left.gain_mismatch': {'uniform': [-1.0, 1.1]}}}, 'outside the parameter'),
    ({'rover_sim': {'left.gain_mismatch': {'normal': [1.0, 0.0]}}}, 'standard deviation'),
    ({'rover_sim': {'left.gain_mismatch': {'normal': [200.0, 1.0]}}}, 'outside the parameter'),
    ({'rover_sim': {'left.gain_mismatch': {'triangular': [1, 2]}}}, 'expected one of'),
    ({'rover_sim': {'left.gain_mismatch': {'uniform': [1.0]}}}, 'exactly two numbers'),
    ({'rover_sim': {'left.gain_mismatch': {'values': []}}}, 'needs a list'),
    ({'rover_sim': {'left.gain_mismatch': {'values': [1.0, float('nan')]}}}, 'not a finite'),
    ({'rover_sim': {'left.gain_mismatch': {'values': [1.0, 'x']}}}, 'not a finite'),
    ({'rover_sim': {'left.delay': {'normal': [2.0, 1.0]}}}, 'integer'),
    ({'rover_sim': {'left.delay': {'values': [1, 2.5]}}}, 'integer'),
    ({'rover_sim': {}}, 'must map parameter names'),
    ([1, 2], 'must map node names'),
])
def test_a_bad_spec_is_refused_by_name(data, words):
    with pytest.raises(ValueError, match=words) as info:
        spec(data)
    assert 'spec.yaml' in str(info.value) and '\n' not in str(info.value)


def test_draws_are_seeded_by_run_and_respect_the_distributions():
    s = spec({'rover_sim': {'left.gain_mismatch': {'uniform': [0.9, 1.1]},
                            'slip_noise_std': {'normal': [0.0, 0.2]},
                            'left.delay': {'uniform': [1, 3]},
                            'seed': {'values': [4, 5]}},
              'path_planner': {'obstacle.y': {'values': [-0.5, 0.5]}}})
    assert s.draw(7, 3) == s.draw(7, 3)                       # any run can be drawn again alone
    draws = [s.draw(7, i) for i in range(2000)]
    assert draws[0] != draws[1] and s.draw(8, 0) != draws[0]
    g = np.array([d['rover_sim']['left.gain_mismatch'] for d in draws])
    assert g.min() >= 0.9 and g.max() <= 1.1 and abs(g.mean() - 1.0) < 0.01
    slip = np.array([d['rover_sim']['slip_noise_std'] for d in draws])
    # A normal(0, 0.2) truncated to [0, 0.5]: its mean, as a closed form.
    a, b = 0.0, 0.5 / 0.2
    phi = lambda x: math.exp(-x * x / 2) / math.sqrt(2 * math.pi)    # noqa: E731
    cdf = lambda x: 0.5 * (1 + math.erf(x / math.sqrt(2)))           # noqa: E731
    mean = 0.2 * (phi(a) - phi(b)) / (cdf(b) - cdf(a))
    assert slip.min() >= 0.0 and slip.max() <= 0.5
    assert abs(slip.mean() - mean) < 4 * slip.std() / math.sqrt(slip.size)
    delays = {d['rover_sim']['left.delay'] for d in draws}
    assert delays == {1, 2, 3} and all(isinstance(x, int) for x in delays)
    assert {d['rover_sim']['seed'] for d in draws} == {4, 5}
    assert {d['path_planner']['obstacle.y'] for d in draws} == {-0.5, 0.5}


def test_statistics_count_what_ran_against_the_tolerances():
    tol = Tolerances(position_m=0.05, heading_deg=0.5, clearance_m=0.3)
    base = {'true_final_position_error_m': 0.01, 'true_final_heading_error_deg': 0.1,
            'min_obstacle_clearance_m': 0.5, 'ended': 'at rest', 'stop_reason': ''}
    rows = []
    for i, change in enumerate([{}, {'true_final_position_error_m': 0.2},
                                {'min_obstacle_clearance_m': 0.1}, {'ended': 'max sim time'},
                                {'stop_reason': 'obstacle too close to pass; stopping'}]):
        s = base | change
        ok = tol.judge(s)
        rows.append({'run': i, 'seed': f'0:{i}', 'outcome': 'pass' if all(ok.values()) else 'fail',
                     **{f'ok_{k}': v for k, v in ok.items()}, **s, 'rover_sim:x': i})
    rows.append({'run': 5, 'seed': '0:5', 'outcome': 'error', 'error': 'boom'})
    rows.append({'run': 6, 'seed': '0:6', 'outcome': 'unstable plant', 'error': 'pole'})
    st = statistics(rows, tol, ['true_final_position_error_m'])
    assert st['runs'] == 7 and st['ran'] == 5 and st['errors'] == 1 and st['unstable_plant'] == 1
    assert st['pass_rate'] == 0.2                       # a stop short of the goal fails
    assert st['pass_rate_by_criterion'] == {'position': 0.8, 'heading': 1.0, 'clearance': 0.8,
                                            'finished': 0.6}
    assert st['percentiles']['true_final_position_error_m']['max'] == 0.2
    assert st['worst'][0]['run'] == 1 and st['worst'][0]['draw'] == {'rover_sim:x': 1}
    assert flatten({'a': {'left': 1, 'right': 2}, 'b': 3}) == {'a.left': 1, 'a.right': 2, 'b': 3}


# --- the command ----------------------------------------------------------------------

def robustness(*args, offset=25, timeout=300):
    """The installed executable, in its own ROS domain."""
    return subprocess.run([executable('pip_rover_sim', 'robustness'), *map(str, args)],
                          env=own_domain_env(offset), capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.mark.parametrize('text, words', [
    ('rover_sim:\n  left.gain: {uniform: [0.9, 1.1]}\n', 'not a parameter a study can draw'),
    ('rover_sim:\n  left.pole_mismatch: {uniform: [4.5, 5.0]}\n', 'unstable plant'),
    ('rover_sim:\n  drive_min: {uniform: [50.0, 60.0]}\n  drive_max: {uniform: [10.0, 20.0]}\n',
     'cannot run'),
    ('rover_sim: [', 'not valid YAML'),
    ('rover_sim:\n  pose_fix.noise_std_m: {uniform: [0.01, 0.1]}\n', 'add --pose-fixes'),
    # PyYAML's loader kept the second silently: a range given twice, a section given twice.
    ('rover_sim:\n  left.gain_mismatch: {uniform: [0.9, 1.1]}\n'
     '  left.gain_mismatch: {uniform: [0.5, 0.6]}\n', "duplicate key 'left.gain_mismatch'"),
    ('rover_sim:\n  left.gain_mismatch: {uniform: [0.9, 1.1]}\n'
     'rover_sim:\n  right.gain_mismatch: {uniform: [0.9, 1.1]}\n', "(line 3): duplicate key 'rover_sim'"),
])
def test_a_bad_spec_file_is_one_line_before_any_run(tmp_path, text, words):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(text)
    t = time.monotonic()
    # Refused before any run: its main in this process (a run would start workers here).
    res = run_cli('pip_rover_sim', 'robustness', '--perturb', bad, '--runs', 50,
                  '--out', tmp_path / 'mc', check=False)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('robustness: error:') and words in lines[0]
    assert not (tmp_path / 'mc').exists() and time.monotonic() - t < 30   # no run started


@pytest.mark.parametrize('option, value', [
    ('--tol-position', 'nan'), ('--tol-position', '-1'), ('--max-sim-time', '0'),
    ('--max-sim-time', 'nan'), ('--timeout', 'nan'), ('--timeout', 'inf'), ('--tol-heading', 'x'),
])
def test_a_bad_number_is_one_line_before_any_run(tmp_path, option, value):
    res = run_cli('pip_rover_sim', 'robustness', '--perturb', ROOT / 'config' / 'perturb.yaml',
                  '--runs', 2, '--out', tmp_path / 'mc', option, value, check=False)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and option in lines[0], res.stderr
    assert not (tmp_path / 'mc').exists()


def test_workers_start_with_blas_on_one_thread_unless_the_user_says(monkeypatch):
    """A process started inside single_threaded_blas() gets 1 for each BLAS thread count
    the user has not set, and keeps the one they have; this process's environment is as
    it was afterwards."""
    import sys
    from pip_rover_sim.robustness import BLAS_THREADS, single_threaded_blas
    for name in BLAS_THREADS:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv('MKL_NUM_THREADS', '3')
    before = dict(os.environ)
    show = 'import os, sys; print(*(os.environ.get(n) for n in sys.argv[1:]))'
    with single_threaded_blas():
        seen = subprocess.run([sys.executable, '-c', show, *BLAS_THREADS], capture_output=True,
                              text=True, check=True).stdout.split()
    assert dict(zip(BLAS_THREADS, seen)) == {'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '1',
                                             'MKL_NUM_THREADS': '3'}
    assert dict(os.environ) == before


def test_a_figure_that_fails_or_a_worker_that_ends_is_said_not_waited_for(tmp_path):
    """The study's figures drawn by its workers (here a stand-in for them): a figure that
    raises comes back as one line and fails the study; a worker that ends while the
    figures are drawn fails it too, instead of waiting for the figure it took."""
    import queue
    from types import SimpleNamespace

    from pip_rover_sim.robustness import STUDY_FIGURES, plot_on, plot_task
    tol = Tolerances(0.1, 5.0, 0.0)
    bad = {'rows': [{'outcome': 'pass'}], 'spec': None, 'tol': tol, 'folder': tmp_path,
           'title': 'x', 'figure': 'errors'}
    got = plot_task(bad)
    assert got['figure'] == 'errors' and "KeyError: 'true_final_position_error_m'" == got['error']
    assert plot_task({**bad, 'rows': []})['error'] == ''           # nothing ran: no figure

    class Drawn:                           # the workers: each task answered at once
        def __init__(self, answer):
            self.tasks, self.results, self.answer = self, queue.Queue(), answer
            self.procs = [SimpleNamespace(is_alive=lambda: True, exitcode=None)]

        def put(self, task):
            self.results.put(self.answer(task))
    done = []
    plot_on(Drawn(plot_task), [{**bad, 'rows': [], 'figure': f} for f in STUDY_FIGURES],
            lambda: done.append(True))
    assert done == [True]
    with pytest.raises(RuntimeError, match=r'drawing errors.png: KeyError'):
        plot_on(Drawn(plot_task), [bad], lambda: None)
    ended = Drawn(lambda task: None)
    ended.put = lambda task: None          # taken, never answered: the worker died
    ended.procs = [SimpleNamespace(is_alive=lambda: False, exitcode=-9)]
    with pytest.raises(RuntimeError, match=r'exit code -9\) while drawing'):
        plot_on(ended, [bad], lambda: None)


@pytest.mark.ros
def test_an_unstable_draw_is_reported_as_such_with_allow_unstable(tmp_path):
    spec_file = tmp_path / 'unstable.yaml'
    spec_file.write_text('rover_sim:\n  left.pole_mismatch: {uniform: [4.5, 5.0]}\n')
    res = robustness('--perturb', spec_file, '--runs', 3, '--jobs', 1, '--out', tmp_path / 'mc',
                     '--allow-unstable', offset=26)
    assert res.returncode == 0, res.stderr
    rows = list(csv.DictReader(open(tmp_path / 'mc' / 'runs.csv')))
    assert [r['outcome'] for r in rows] == ['unstable plant'] * 3
    assert all('unstable' in r['error'] for r in rows)
    summary = json.loads((tmp_path / 'mc' / 'summary.json').read_text())
    assert summary['unstable_plant'] == 3 and summary['errors'] == 0 and summary['ran'] == 0


@pytest.mark.ros
def test_compare_runs_the_same_draws_paired_and_a_run_replays_alone(tmp_path):
    """Two draws on two configurations, tracking on and off (8 missions, 2 at a time), then
    run 1 again alone: the same figures to the last digit (the lock step is deterministic),
    with the mission's own outputs."""
    out = tmp_path / 'mc'
    res = robustness('--perturb', ROOT / 'config' / 'perturb.yaml', '--runs', 2, '--jobs', 2,
                     '--out', out, '--compare', 'config/rover.yaml', 'config/rover_matched.yaml',
                     offset=27)
    assert res.returncode == 0, res.stderr[-2000:]
    names = ['rover_closed_loop', 'rover_open_loop', 'rover_matched_closed_loop',
             'rover_matched_open_loop']
    table = (out / 'compare.md').read_text()
    assert all(f'| {n} |' in table for n in names)
    assert json.loads((out / 'compare.json').read_text()).keys() == set(names)
    assert (out / 'compare.png').stat().st_size > 10_000
    draws = {}
    for n in names:
        rows = list(csv.DictReader(open(out / n / 'runs.csv')))
        assert [r['run'] for r in rows] == ['0', '1'] and [r['seed'] for r in rows] == ['0:0', '0:1']
        assert all(r['outcome'] in ('pass', 'fail') for r in rows)
        draws[n] = [{k: v for k, v in r.items() if k.startswith(('rover_sim:', 'path_planner:'))}
                    for r in rows]
        for png in ('errors.png', 'sensitivity.png', 'trajectories.png'):
            assert (out / n / png).stat().st_size > 10_000
    assert all(d == draws[names[0]] for d in draws.values())              # paired
    summary = json.loads((out / 'rover_closed_loop' / 'summary.json').read_text())
    assert summary['ran'] == 2 and summary['seed'] == 0 and 0.0 <= summary['pass_rate'] <= 1.0
    # Closed loop on the paper's gains reaches the goal over these plant-side gaps; open
    # loop does not (the paper's 14.7 m).
    closed = list(csv.DictReader(open(out / 'rover_closed_loop' / 'runs.csv')))
    opened = list(csv.DictReader(open(out / 'rover_open_loop' / 'runs.csv')))
    assert all(float(r['true_final_position_error_m']) <= 0.05 for r in closed)
    assert all(float(r['true_final_position_error_m']) > 1.0 for r in opened)

    res = robustness('--perturb', ROOT / 'config' / 'perturb.yaml', '--runs', 2, '--run', 1,
                     '--out', out, '--compare', 'config/rover.yaml', offset=28)
    assert res.returncode == 0, res.stderr[-2000:]
    for n, row in ((n, closed[1] if n.endswith('closed_loop') else opened[1]) for n in names[:2]):
        replay = json.loads((out / f'{n}_run_1' / 'summary.json').read_text())
        assert repr(replay['true_final_position_error_m']) == row['true_final_position_error_m']
        assert repr(replay['true_final_heading_error_deg']) == row['true_final_heading_error_deg']
        assert (out / f'{n}_run_1' / 'mission.csv').is_file()


@pytest.mark.ros
def test_a_headless_study_is_verified_in_the_graph(tmp_path):
    """Runs are headless by default; --verify N runs N of them again in the in-process
    graph and finds the same mission.csv (its digest) and summary; --graph runs the study
    in the graph, and its figures are the headless ones to the last digit."""
    spec = ROOT / 'config' / 'perturb.yaml'
    res = robustness('--perturb', spec, '--runs', 2, '--jobs', 2, '--out', tmp_path / 'h',
                     '--verify', 2, offset=31)
    assert res.returncode == 0, res.stderr[-2000:]
    assert 'headless' in res.stdout and 'verified: 2 runs give the same mission.csv' in res.stdout
    res = robustness('--perturb', spec, '--runs', 2, '--jobs', 2, '--out', tmp_path / 'g',
                     '--graph', offset=32)
    assert res.returncode == 0, res.stderr[-2000:]
    assert 'in the graph' in res.stdout
    figures = ('true_final_position_error_m', 'true_final_heading_error_deg',
               'min_obstacle_clearance_m', 'cross_track_error_max_m', 'peak_command')
    h, g = (list(csv.DictReader(open(tmp_path / d / 'runs.csv'))) for d in ('h', 'g'))
    assert [{k: r[k] for k in figures} for r in h] == [{k: r[k] for k in figures} for r in g]
    res = robustness('--perturb', spec, '--runs', 3, '--graph', '--verify', 1,
                     '--out', tmp_path / 'x')
    assert res.returncode == 2 and 'not with --graph' in res.stderr


@pytest.mark.ros
@pytest.mark.parametrize('how', ['ctrl_c', 'sigterm'])
def test_ctrl_c_or_sigterm_stops_cleanly_and_keeps_the_finished_runs(tmp_path, how):
    """Ctrl-C (SIGINT to the group) or SIGTERM to the study alone (as ``timeout`` sends it;
    it exited -15 with nothing written and left its workers running)."""
    out = tmp_path / 'mc'
    proc = subprocess.Popen(as_in_a_terminal([executable('pip_rover_sim', 'robustness'),
                                              '--perturb', ROOT / 'config' / 'perturb.yaml',
                                              '--runs', '60', '--jobs', '2', '--out', out]),
                            env=own_domain_env(29), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        seen = []
        for line in proc.stdout:
            seen.append(line)
            if ' 2/60 runs' in line:
                break
        assert any(' 2/60 runs' in s for s in seen), ''.join(seen)
        if how == 'ctrl_c':
            os.killpg(proc.pid, signal.SIGINT)          # what a terminal's Ctrl-C does
        else:
            os.kill(proc.pid, signal.SIGTERM)           # what timeout(1) does
        rest, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == (130 if how == 'ctrl_c' else 143), err
    assert ('interrupted' if how == 'ctrl_c' else 'terminated') in err and 'Traceback' not in err
    rows = list(csv.DictReader(open(out / 'runs.csv')))
    assert 2 <= len(rows) < 60 and all(r['outcome'] in ('pass', 'fail') for r in rows)
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['interrupted'] is True and summary['ran'] == len(rows)
    # Nothing of the study is left running: its whole process group has gone (the workers
    # at once; multiprocessing's resource tracker once it sees its parent go).
    end = time.monotonic() + 10.0
    left = group(proc.pid)
    while left and time.monotonic() < end:
        time.sleep(0.2)
        left = group(proc.pid)
    assert not left, left


def group(pgid):
    """The command lines of the live processes in process group ``pgid`` (/proc)."""
    out = []
    for stat in Path('/proc').glob('[0-9]*/stat'):
        try:
            fields = stat.read_text().rsplit(')', 1)[1].split()
            if int(fields[2]) == pgid and fields[0] != 'Z':
                out.append((stat.parent / 'cmdline').read_bytes().replace(b'\0', b' ').decode())
        except (OSError, IndexError, ValueError):
            continue
    return out
