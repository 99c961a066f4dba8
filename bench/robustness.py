#!/usr/bin/env python3
"""Robustness grid of the mission: run with ``scripts/bench robustness [--jobs N]``.

Runs the fast-mode mission over the reality gaps of the reach-the-goal issue,
for both configurations, with pose fixes off and on (1 Hz, 0.05 m), plus the
paper's open loop for reference (each mission in one process, ``mission
--in-process``, which gives the same figures as a process per node; two at a time), and
judges each run in ground truth against
the targets: within 5 cm and 0.5 deg of the goal, clearance >= 0.3 m, finished
by the mission's own rule and not stopped short of the goal.  ``--headless`` runs
each mission headless (the same figures, faster, no node logs); ``--noise S`` adds
S rad/s of tachometer noise to
every case that has none, and the record lists the closed-loop runs that came within
0.3 m of the obstacle.  The geometry's cases (a radius or the track 2 % off) tell the
configuration that the geometry is known to 1 %.  Fixes off, the targets hold for the plant-side
cases (gains, poles, dead zone, obstacle placements, drive limit); fixes on,
for every case.  Writes results/bench_robustness.json, results/robustness.md
(the table of docs/figures.md) and results/robustness.png.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from _common import ROOT, write_page, write_result  # noqa: E402  (applies the network rule)

from pip_rover_common.procs import executable_path  # noqa: E402
from pip_rover_sim.montecarlo import Tolerances  # noqa: E402

CONFIGS = ('rover.yaml', 'rover_matched.yaml')
TARGET_M, TARGET_DEG, CLEARANCE_M = 0.05, 0.5, 0.3


def cases() -> list[tuple[str, bool, list[str]]]:
    """(name, plant-side, --set overrides).  Plant-side cases are those the wheel odometry
    cannot see (the targets hold for them with fixes off)."""
    out = [('nominal', True, [])]
    for side in ('left', 'right'):
        for g in (1.1, 0.9):
            out.append((f'{side} gain x{g:g}', True, [f'rover_sim:{side}.gain_mismatch={g}']))
    for d, f in (('+0.05', 1.2), ('-0.05', 0.8)):     # pole 0.25 -> 0.30 / 0.20 on both motors
        out.append((f'poles {d}', True, [f'rover_sim:{s}.pole_mismatch={f}' for s in ('left', 'right')]))
    for noise in (0.05, 0.2):
        for seed in (1, 2, 3):
            out.append((f'tach noise {noise:g} (seed {seed})', False,
                        [f'rover_sim:tach_noise_std_rad_s={noise}', f'rover_sim:seed={seed}']))
    out.append(('dead zone 5 %', True, ['rover_sim:dead_zone_percent=5.0']))
    # A geometry off its statement by 2 %, the configuration told that it is known to 1 %
    # (1 sigma): odometry's covariance considers it, and the pass covers it or the rover
    # stops (a geometry told exact is one the wheel odometry follows into the obstacle).
    told = ['odometry:wheel_radius_std_rel=0.01', 'odometry:track_std_rel=0.01',
            'path_planner:wheel_radius_std_rel=0.01']
    out.append(('right radius +2 % (told 1 %)', False, ['rover_sim:right.radius_m=0.102', *told]))
    out.append(('both radii +2 % (told 1 %)', False, ['rover_sim:left.radius_m=0.102',
                                           'rover_sim:right.radius_m=0.102', *told]))
    out.append(('track +2 % (told 1 %)', False, ['rover_sim:track_m=0.51', *told]))
    out.append(('tach quantum 0.1 rad/s', False, ['rover_sim:tach_quantum_rad_s=0.1']))
    # The drive limited to 30 %, and the controllers told (their limits.u_max): the planner
    # then plans within what the wheels reach.
    out.append(('drive_max 30 %', True, ['rover_sim:drive_max=30.0', 'left_pip:limits.u_max=30.0',
                                         'right_pip:limits.u_max=30.0']))
    out.append(('obstacle y -0.5', True, ['path_planner:obstacle.y=-0.5']))
    out.append(('obstacle x 6', True, ['path_planner:obstacle.x=6.0']))
    out.append(('obstacle size 1', True, ['path_planner:obstacle.size=1.0']))
    return out


def run_one(job: dict, timeout_s: float, headless: bool = False) -> dict:
    exe = str(executable_path('pip_rover_sim', 'mission'))
    env = dict(os.environ, ROS_DOMAIN_ID=str(job['domain']), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    with tempfile.TemporaryDirectory() as out:
        cmd = [exe, '--config', str(ROOT / 'config' / job['config']), '--out', out,
               '--timeout', str(timeout_s), '--max-sim-time', '400',
               '--headless' if headless else '--in-process']
        if job['fixes']:
            cmd += ['--pose-fixes', '1']
        for s in job['set']:
            cmd += ['--set', s]
        t = time.monotonic()
        res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s + 60)
        wall = time.monotonic() - t
        row = dict(job, wall_s=round(wall, 1))
        if res.returncode != 0:
            row['error'] = (res.stderr.strip().splitlines() or ['?'])[-1]
            return row
        s = json.loads((Path(out) / 'summary.json').read_text())
        status = {}
        log = Path(out) / 'logs' / 'nodes.log'          # none headless: no events then
        for line in (log.read_text().splitlines() if log.is_file() else []):
            if '[path_planner]' not in line:
                continue
            if 'stopping the rover' in line or 'replanning' in line or 'plan: stop' in line:
                status.setdefault('events', []).append(line.split(']: ', 1)[-1][:120])
    row.update({k: s[k] for k in ('true_final_position_error_m', 'true_final_heading_error_deg',
                                  'min_obstacle_clearance_m', 'cross_track_error_max_m',
                                  'ended', 'goal_reached', 'lock_step_timeouts',
                                  'fused_final_position_error_m', 'stop_reason')})
    row['events'] = status.get('events', [])
    clear = row['min_obstacle_clearance_m']
    row['meets'] = all(Tolerances(TARGET_M, TARGET_DEG, CLEARANCE_M).judge(row).values())
    row['safe'] = clear is None or clear >= 0.0
    row['target_applies'] = job['mode'] == 'closed_loop' and (job['fixes'] or job['plant_side'])
    return row


def finished(row: dict) -> str:
    """'yes', 'stopped short' (a stop before the obstacle, with its reason in the
    summary) or how the run ended otherwise."""
    if row['ended'] != 'at rest':
        return row['ended']
    return 'stopped short' if row['stop_reason'] else 'yes'


def table(rows: list[dict]) -> str:
    head = ('| config | fixes | mode | case | position error m | heading error deg | clearance m '
            '| cross-track max m | finished | target |\n|---|---|---|---|---|---|---|---|---|---|')
    lines = [head]
    for r in rows:
        if 'error' in r:
            lines.append(f"| {r['config']} | {'on' if r['fixes'] else 'off'} | {r['mode']} | "
                         f"{r['name']} | run failed: {r['error']} | | | | | |")
            continue
        target = ('met' if r['meets'] else '**not met**') if r['target_applies'] else '(none)'
        note = '; ' + r['events'][-1] if r['events'] and not r['meets'] else ''
        clear = r['min_obstacle_clearance_m']
        lines.append(
            f"| {r['config'].replace('.yaml', '')} | {'on' if r['fixes'] else 'off'} | "
            f"{r['mode'].replace('_', ' ')} | {r['name']} | {r['true_final_position_error_m']:.3f} | "
            f"{r['true_final_heading_error_deg']:.2f} | "
            f"{'-' if clear is None else f'{clear:.3f}'} | {r['cross_track_error_max_m']:.3f} | "
            f"{finished(r)} | {target}{note} |")
    return '\n'.join(lines)


def condensed(rows: list[dict]) -> str:
    """One line per case, one column per configuration and fixes: final position error,
    heading error and clearance in ground truth; bold where a target applies and is not met."""
    cols = [(c, f) for c in CONFIGS for f in (False, True)]
    head = ('| case | ' + ' | '.join(f"{c.replace('.yaml', '')}, fixes {'on' if f else 'off'}"
                                    for c, f in cols) + ' |\n|---|' + '---|' * len(cols))
    lines = [head]
    keys = list(dict.fromkeys((r['mode'], r['name']) for r in rows))
    for mode, name in keys:
        cells = []
        for c, f in cols:
            r = next((r for r in rows if r['config'] == c and r['fixes'] == f and r['mode'] == mode
                      and r['name'] == name), None)
            if r is None:
                cells.append('')
                continue
            if 'error' in r:
                cells.append('run failed')
                continue
            clear = r['min_obstacle_clearance_m']
            text = (f"{100 * r['true_final_position_error_m']:.1f} cm, "
                    f"{r['true_final_heading_error_deg']:.2f}°, "
                    f"{'-' if clear is None else f'{clear:.2f}'} m")
            if finished(r) != 'yes':
                text += f' ({finished(r)})'
            cells.append(f'**{text}**' if r['target_applies'] and not r['meets'] else text)
        label = name if mode == 'closed_loop' else f'{name}, open loop (the paper)'
        lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def write_tables(rows: list[dict]) -> None:
    out = ROOT / 'results'
    out.mkdir(exist_ok=True)
    (out / 'robustness.md').write_text(table(rows) + '\n\n' + condensed(rows) + '\n')
    plot(rows, out / 'robustness.png')


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np
    ok = [r for r in rows if 'error' not in r and r['mode'] == 'closed_loop']
    groups = [(c, f) for c in CONFIGS for f in (False, True)]
    names = list(dict.fromkeys(r['name'] for r in ok))
    fig, axes = plt.subplots(1, 2, figsize=(14, 0.32 * len(names) + 2), sharey=True)
    y = np.arange(len(names))
    panels = ((axes[0], 'true_final_position_error_m', TARGET_M, 'final position error (m)'),
              (axes[1], 'true_final_heading_error_deg', TARGET_DEG, 'final heading error (deg)'))
    for ax, key, limit, label in panels:
        for i, (c, f) in enumerate(groups):
            vals = [next((r[key] for r in ok if r['name'] == n and r['config'] == c and r['fixes'] == f),
                         np.nan) for n in names]
            ax.barh(y + (i - 1.5) * 0.2, vals, height=0.2,
                    label=f"{c.replace('.yaml', '')}, fixes {'on' if f else 'off'}")
        ax.axvline(limit, color='k', ls='--', lw=1)
        ax.set_xscale('log')
        ax.set_xlabel(label + ', target dashed')
        ax.grid(True, axis='x', which='both', alpha=0.3)
    axes[0].set_yticks(y, names)
    axes[0].invert_yaxis()
    axes[1].legend(loc='lower right', fontsize=8)
    fig.suptitle('Mission robustness, closed-loop tracking, ground truth')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--jobs', type=int, default=2, help='missions at a time (each on its own ROS_DOMAIN_ID)')
    ap.add_argument('--timeout', type=float, default=240.0, help='wall-clock limit per mission in s')
    ap.add_argument('--only', default='', help='run only the cases whose name contains this')
    ap.add_argument('--headless', action='store_true',
                    help='run each mission headless (the same figures, no node logs)')
    ap.add_argument('--noise', type=float, default=0.0, metavar='RAD_S',
                    help='add this tachometer noise (seed 1) to every case that has none')
    ap.add_argument('--tables-from', metavar='JSON', default=None,
                    help='only write the tables and the plot again from a bench_robustness.json')
    args = ap.parse_args()
    if args.tables_from:
        summary = json.loads(Path(args.tables_from).read_text())
        write_tables(summary['rows'])
        # The page of the run whose record this is (its figures, its tables).
        write_page('robustness', summary, (ROOT / 'results' / 'robustness.md').read_text())
        print((ROOT / 'results' / 'robustness.md').read_text())
        return 0
    base = int(os.environ.get('ROS_DOMAIN_ID', '1'))
    jobs = []
    for config in CONFIGS:
        jobs.append(dict(config=config, fixes=False, mode='open_loop', name='nominal', plant_side=True,
                         set=['path_planner:tracking.mode=open_loop']))
        for fixes in (False, True):
            for name, plant_side, sets in cases():
                if args.noise and not any('tach_noise' in x for x in sets):
                    name, plant_side = f'{name}, noise {args.noise:g}', False
                    sets = sets + [f'rover_sim:tach_noise_std_rad_s={args.noise}',
                                   'rover_sim:seed=1']
                if args.only in name:
                    jobs.append(dict(config=config, fixes=fixes, mode='closed_loop', name=name,
                                     plant_side=plant_side, set=sets))
    for i, job in enumerate(jobs):
        job['domain'] = (base + 1 + i % max(1, args.jobs)) % 100 + 1
    rows: list[dict] = [None] * len(jobs)
    t0 = time.monotonic()
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = {pool.submit(run_one, job, args.timeout, args.headless): i
                   for i, job in enumerate(jobs)}
        for n, fut in enumerate(futures, 1):
            i = futures[fut]
            rows[i] = fut.result()
            r = rows[i]
            what = (r.get('error') or f"{r['true_final_position_error_m']:.3f} m, "
                    f"{r['true_final_heading_error_deg']:.2f} deg, clearance "
                    f"{r['min_obstacle_clearance_m'] or 0:.3f} m, {'meets' if r['meets'] else 'misses'}")
            print(f"bench: [{n}/{len(jobs)}, {time.monotonic() - t0:.0f} s] {r['config']} fixes "
                  f"{'on' if r['fixes'] else 'off'} {r['mode']} {r['name']}: {what}", flush=True)
    write_tables(rows)
    applies = [r for r in rows if 'error' not in r and r['target_applies']]
    summary = {'runs': len(rows), 'failed_runs': sum('error' in r for r in rows),
               'target_cases': len(applies), 'target_met': sum(r['meets'] for r in applies),
               'unsafe_runs': sum(not r['safe'] for r in rows if 'error' not in r),
               'noise_added_rad_s': args.noise,
               'clearance_failures': [f"{r['config']} fixes {'on' if r['fixes'] else 'off'} "
                                      f"{r['name']}: {r['min_obstacle_clearance_m']:.3f} m"
                                      for r in rows if 'error' not in r
                                      and r['mode'] == 'closed_loop'
                                      and r['min_obstacle_clearance_m'] is not None
                                      and r['min_obstacle_clearance_m'] < CLEARANCE_M],
               'wall_s': round(time.monotonic() - t0, 1), 'rows': rows}
    # The grid with noise added is a page of its own beside the plain grid's.
    write_result('robustness_noise' if args.noise else 'robustness', summary,
                 (ROOT / 'results' / 'robustness.md').read_text())
    print(condensed(rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
