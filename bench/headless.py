#!/usr/bin/env python3
"""Headless speed benchmark: run with ``scripts/bench headless [--rounds N]``.

In one run, on this host:

* the default job, alternating, ``--rounds`` times each: headless
  (:func:`pip_rover_sim.headless.run_headless`, in this process) and in the
  in-process graph (``mission.run_mission``, in this process): the steady real-time
  factor of each (sim time over the wall time from the first sample to the end) and
  their ratio in each round; and that the two give the same record;
* the studies: ``robustness`` from the command line, a 200-run study of
  ``config/perturb.yaml`` on 2 jobs, and the 50-draw paired comparison of
  docs/robustness.md (``--compare config/rover.yaml config/rover_matched.yaml``, 200
  missions), each wall time with the host's load average (1 min) before it, and from
  its runs.csv the median wall time of a run in its worker (``wall_s``: the mission,
  its report and its row) and of its mission alone (``wall_time_s``), the missions'
  sum over the workers (the study's floor on these cores: no study of them is faster
  than its missions), and what the study spends beyond its runs (its wall time less
  their sum over the workers);
* BLAS threads in a study's workers: a 60-run study with the workers' default (BLAS on
  one thread) and with ``OPENBLAS_NUM_THREADS=2`` (OpenBLAS's threads, one a core
  here), alternating twice, the best of each;
* a profile of one headless mission: where its time goes, by module;
* the host's own speed: the wall time of a fixed pure-Python loop (10^7 additions) and
  of 10^5 numpy 3 x 3 products, so that absolute times from different hosts can be
  told apart from changes in the code;
* with ``--against REV``, this tree's cores against those of the git revision REV,
  alternating in fresh processes (REV's packages taken with ``git archive`` ahead on the
  path, the interfaces this tree's): the best of 5 headless missions, of their
  reports, of a noisy mission with fixes and of the PIP design of the paper's right
  motor (``lq_design``) each, and their ratios;
* with ``--suite``, the test suite's wall times: ``scripts/test --quick`` (no DDS) and,
  with ``--full``, the whole ``scripts/test``, each with the load before it.

Real-time factors are ratios within the run (this host is shared and noisy); the study
times are absolute, with the load recorded.  Writes results/bench_headless.json.
"""

import argparse
import cProfile
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import ROOT, profile_shares, write_result  # noqa: E402  (the network rule)

from pip_rover_common.procs import executable_path  # noqa: E402


def headless(setup) -> tuple[float, float, object]:
    """(real-time factor from the first sample, whole wall time, record rows)."""
    from pip_rover_sim.headless import HeadlessMission
    from pip_rover_sim.mission_report import report
    t0 = time.monotonic()
    m = HeadlessMission(setup.data)
    t1 = time.monotonic()
    k = 0
    while not m.log.at_rest() or m.log.last_stamp < m.log.finished_stamp:
        m.tick(k)
        k += 1
    t2 = time.monotonic()
    from pip_rover_sim.mission_report import mission_metadata
    meta = mission_metadata(params=setup.data, config=setup.label, ended='at rest',
                            end_stamp_ns=m.log.finished_stamp, wall_time_s=t2 - t0, fast=True)
    m.log.lock_step_timeouts = 0
    rec, _summary = report(m.log, meta)
    return k * m.period_s / (t2 - t1), t2 - t0, rec.rows


def graph(setup) -> tuple[float, float, object]:
    from pip_rover_sim.mission import run_mission
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.monotonic()
        o = run_mission(setup, in_process=True, out=Path(tmp))
        wall = time.monotonic() - t0
    sim = o.samples * 0.05
    return sim / (wall - o.start_wall_s), wall, o.record.rows


def study(*args: str, env: dict | None = None) -> dict:
    import csv
    jobs = 2
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        t = time.monotonic()
        subprocess.run([str(executable_path('pip_rover_sim', 'robustness')), '--perturb',
                        str(ROOT / 'config' / 'perturb.yaml'), '--jobs', str(jobs), '--out',
                        tmp, *args], check=True, stdout=subprocess.DEVNULL, cwd=ROOT,
                       env=None if env is None else {**os.environ, **env})
        wall = time.monotonic() - t
        rows = [r for f in sorted(Path(tmp).glob('**/runs.csv'))
                for r in csv.DictReader(f.open())]
    run_s = [float(r['wall_s']) for r in rows]
    mission_s = [float(r['wall_time_s']) for r in rows]
    return {'wall_s': round(wall, 2), 'load_1min_before': round(load, 2), 'runs': len(rows),
            'median_run_s': round(float(np.median(run_s)), 3),
            'median_mission_s': round(float(np.median(mission_s)), 3),
            # The study's floor on these cores: its missions alone, shared over the jobs.
            'missions_over_jobs_s': round(sum(mission_s) / jobs, 2),
            'beyond_runs_s': round(wall - sum(run_s) / jobs, 2)}


def blas_threads(rounds: int = 2) -> dict:
    """A 60-run study with the workers' BLAS on one thread (robustness's default) and on
    OpenBLAS's own threads, alternating; the best wall time of each and their ratio."""
    best = {'one_thread_s': math.inf, 'two_threads_s': math.inf}
    for _ in range(rounds):
        for key, env in (('one_thread_s', None), ('two_threads_s', {'OPENBLAS_NUM_THREADS': '2'})):
            best[key] = min(best[key], study('--runs', '60', env=env)['wall_s'])
    return {**best, 'ratio': round(best['two_threads_s'] / best['one_thread_s'], 2)}


def host_speed() -> dict:
    """The best of 3 of a fixed pure-Python loop and of numpy's small products (s)."""
    def loop() -> float:
        t, acc = time.perf_counter(), 0
        for i in range(10_000_000):
            acc += i
        return time.perf_counter() - t

    def matmul() -> float:
        a = np.eye(3)
        t = time.perf_counter()
        for _ in range(100_000):
            a @ a
        return time.perf_counter() - t
    return {'python_loop_1e7_s': round(min(loop() for _ in range(3)), 3),
            'numpy_3x3_matmul_1e5_s': round(min(matmul() for _ in range(3)), 3)}


#: Run by ``--against`` in a fresh process: the best wall times (s) of a headless
#: mission and of its report, over ``argv[1]`` missions of the default job, of a noisy
#: one (0.1 rad/s of tachometer noise, seed 1, 2 Hz fixes of 3 cm) and of the PIP
#: design of the paper's right motor, as JSON.
TIME_ONE = '''
import json, sys, tempfile, time
from pathlib import Path
from pip_rover_sim import mission
from pip_rover_sim.headless import run_headless
from pip_rover_sim.mission_report import report
config = Path(sys.argv[2]) / 'config' / 'rover.yaml'
setup = mission.prepare(config, {}, Path(tempfile.mkdtemp()))
noisy = {'rover_sim': {'tach_noise_std_rad_s': 0.1, 'seed': 1, 'pose_fix.noise_std_m': 0.03}}
for node, values in mission.pose_fix_overrides(2.0).items():
    noisy.setdefault(node, {}).update(values)
noisy = mission.prepare(config, noisy, Path(tempfile.mkdtemp()))
from pip_rover_control.tdc.design import lq_design
from pip_rover_control.tdc.model import PAPER_MODELS
runs, reports, noisy_runs, designs = [], [], [], []
for _ in range(int(sys.argv[1])):
    t0 = time.perf_counter()
    r = run_headless(setup.data, config=setup.label)
    t1 = time.perf_counter()
    report(r.log, r.metadata)
    runs.append(t1 - t0)
    reports.append(time.perf_counter() - t1)
    t2 = time.perf_counter()
    run_headless(noisy.data, config=noisy.label)
    noisy_runs.append(time.perf_counter() - t2)
    t3 = time.perf_counter()
    lq_design(PAPER_MODELS['right'], [700, 1], 10)
    designs.append(time.perf_counter() - t3)
print(json.dumps({'mission_s': min(runs), 'report_s': min(reports),
                  'noisy_mission_s': min(noisy_runs), 'design_s': min(designs),
                  'where': mission.__file__}))
'''


def against(rev: str, rounds: int = 3, missions: int = 5) -> dict:
    """This tree's headless mission and report against revision ``rev``'s, alternating."""
    import tarfile
    with tempfile.TemporaryDirectory(prefix='pip_rover_rev_') as tmp:
        archive = subprocess.run(['git', 'archive', rev, 'src'], cwd=ROOT, check=True,
                                 capture_output=True).stdout
        tar = Path(tmp) / 'src.tar'
        tar.write_bytes(archive)
        with tarfile.open(tar) as t:
            t.extractall(tmp, filter='data')
        old_path = [str(p) for p in sorted((Path(tmp) / 'src').glob('pip_rover_*'))
                    if p.name != 'pip_rover_interfaces']
        best: dict[str, dict[str, float]] = {'this': {}, rev: {}}
        for _ in range(rounds):
            for who, extra in (('this', []), (rev, old_path)):
                env = dict(os.environ)
                env['PYTHONPATH'] = os.pathsep.join(extra + [env.get('PYTHONPATH', '')])
                out = subprocess.run([sys.executable, '-c', TIME_ONE, str(missions), str(ROOT)],
                                     env=env, check=True, capture_output=True, text=True)
                got = json.loads(out.stdout)
                if (who == 'this') == got['where'].startswith(tmp):
                    raise RuntimeError(f'--against {rev}: the {who} run imported {got["where"]}')
                for k in KINDS:
                    best[who][k] = min(best[who].get(k, math.inf), got[k])
    return {'rev': rev, **{f'{who}_{k}': round(v, 4) for who, d in best.items()
                           for k, v in d.items()},
            **{f'{k[:-2]}_speedup': round(best[rev][k] / best['this'][k], 2) for k in KINDS}}


#: What ``--against`` times (TIME_ONE's figures).
KINDS = ('mission_s', 'report_s', 'noisy_mission_s', 'design_s')


def suite(*args: str) -> dict:
    """``scripts/test ARGS``: its wall time, the load before it, and its last line."""
    load = os.getloadavg()[0]
    t = time.monotonic()
    # ARGS first: scripts/test takes --quick only as its first argument.
    res = subprocess.run([str(ROOT / 'scripts' / 'test'), *args, '-q', '-p', 'no:cacheprovider'],
                         cwd=ROOT, capture_output=True, text=True)
    last = (res.stdout.strip() or res.stderr.strip() or '(no output)').splitlines()[-1]
    return {'wall_s': round(time.monotonic() - t, 1), 'load_1min_before': round(load, 2),
            'returncode': res.returncode, 'result': last}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rounds', type=int, default=3)
    ap.add_argument('--suite', action='store_true', help='time scripts/test --quick too')
    ap.add_argument('--full', action='store_true', help='with --suite: the whole suite too')
    ap.add_argument('--against', metavar='REV',
                    help="time this tree's headless mission against the git revision REV's")
    args = ap.parse_args()
    from pip_rover_sim import mission
    setup = mission.prepare(ROOT / 'config' / 'rover.yaml', {}, Path(tempfile.mkdtemp()))
    rounds = []
    same = True
    for r in range(args.rounds):
        h_rtf, h_wall, h_rows = headless(setup)
        g_rtf, g_wall, g_rows = graph(setup)
        same &= bool(np.array_equal(h_rows, g_rows, equal_nan=True))
        rounds.append({'headless_rtf': round(h_rtf, 1), 'graph_rtf': round(g_rtf, 1),
                       'ratio': round(h_rtf / g_rtf, 1), 'headless_wall_s': round(h_wall, 3),
                       'graph_wall_s': round(g_wall, 3)})
        print(f'round {r}: headless {h_rtf:.0f}x, graph {g_rtf:.1f}x real time', flush=True)
    prof = cProfile.Profile()
    prof.enable()
    headless(setup)
    prof.disable()

    def group(path: str, _func: str) -> str:
        for part in ('pip_rover_planner', 'pip_rover_control', 'pip_rover_hw', 'pip_rover_sim',
                     'pip_rover_common', 'scipy', 'numpy'):
            if part in path:
                return part
        return 'other'
    print('studies ...', flush=True)
    result = {
        'date': time.strftime('%Y-%m-%d'), 'cores': os.cpu_count(), 'host': host_speed(),
        'rounds': rounds, 'same_record': same,
        'median_headless_rtf': float(np.median([r['headless_rtf'] for r in rounds])),
        'median_ratio': float(np.median([r['ratio'] for r in rounds])),
        'profile': profile_shares(prof, group),
        'study_200_runs': study('--runs', '200'),
        'compare_50_draws': study('--runs', '50', '--compare', 'config/rover.yaml',
                                  'config/rover_matched.yaml'),
        'study_60_runs_blas': blas_threads(),
    }
    if args.against:
        print(f'against {args.against} ...', flush=True)
        result['against'] = against(args.against)
    if args.suite:
        result['suite'] = {'quick': suite('--quick')}
        if args.full:
            result['suite']['full'] = suite()
    write_result('headless', result)


if __name__ == '__main__':
    main()
