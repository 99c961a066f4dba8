#!/usr/bin/env python3
"""Monte Carlo study timing: run with ``scripts/bench montecarlo [--runs 200] [--jobs 2]``.

Times ``robustness --perturb config/perturb.yaml --runs N --jobs J`` from the command
line (worker start-up included; the target: 200 runs in 5 minutes on this 2-core
machine), and in the same run the floors it stands on: one in-process mission alone
(no other load) and the mission's messages alone relayed on one executor
(``bench/mission.py``'s floor) for as many ticks as the study's missions had, and
how many cores' worth of pure-Python work the host gives ``--jobs`` processes at
once, before and after the study.  Writes results/bench_montecarlo.json (the study
itself: results/mc_bench/).
"""

import argparse
import csv
import json
import os
import subprocess
import sys
import time

from _common import ROOT, write_result  # noqa: E402  (applies the network rule)
from mission import in_process, relay_floor  # noqa: E402

from pip_rover_common.procs import executable_path  # noqa: E402


def _busy(n: int) -> int:
    s = 0
    for i in range(n):
        s += i * i
    return s


def host_parallelism(jobs: int, n: int = 5_000_000) -> float:
    """How many times one process's pure-Python work this host does with ``jobs`` processes
    at once (the floor of ``--jobs``: 2 on two free cores)."""
    import multiprocessing as mp
    t = time.monotonic()
    _busy(n)
    one = time.monotonic() - t
    with mp.get_context('spawn').Pool(jobs) as pool:
        pool.map(_busy, [10] * jobs)
        t = time.monotonic()
        pool.map(_busy, [n] * jobs)
        many = time.monotonic() - t
    return jobs * one / many


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=200)
    ap.add_argument('--jobs', type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    out = ROOT / 'results' / 'mc_bench'
    parallel_before = host_parallelism(args.jobs)
    t = time.monotonic()
    subprocess.run([str(executable_path('pip_rover_sim', 'robustness')), '--perturb',
                    str(ROOT / 'config' / 'perturb.yaml'), '--runs', str(args.runs), '--jobs',
                    str(args.jobs), '--out', str(out)], check=True)
    wall = time.monotonic() - t
    rows = list(csv.DictReader(open(out / 'runs.csv')))
    ran = [r for r in rows if r['outcome'] in ('pass', 'fail')]
    ticks = [round(float(r['real_time_factor']) * float(r['wall_time_s']) / 0.05) for r in ran]
    mission_walls = [float(r['wall_time_s']) for r in ran]
    alone = in_process(ROOT / 'config' / 'rover.yaml')
    floor_ms = relay_floor(int(sum(ticks) / len(ticks)))
    summary = json.loads((out / 'summary.json').read_text())
    parallel_after = host_parallelism(args.jobs)
    result = {
        'host_parallelism_before_after': [parallel_before, parallel_after],
        'runs': args.runs, 'jobs': args.jobs, 'wall_s': wall, 'wall_s_per_run': wall / args.runs,
        'wall_s_per_run_per_core': wall * min(args.jobs, os.cpu_count() or 1) / args.runs,
        'target_wall_s': 300.0, 'target_met': wall <= 300.0 * args.runs / 200,
        'mission_wall_s_mean_in_study': sum(mission_walls) / len(mission_walls),
        'ticks_mean': sum(ticks) / len(ticks),
        'one_mission_alone_wall_s': alone['wall_s'],
        'one_mission_alone_ms_per_tick': alone['ms_per_tick'],
        'floor_ms_per_tick': floor_ms,
        'floor_s_per_mission': floor_ms * sum(ticks) / len(ticks) / 1e3,
        'pass_rate': summary['pass_rate'], 'errors': summary['errors'],
    }
    write_result('montecarlo', result)
    return 0


if __name__ == '__main__':
    sys.exit(main())
