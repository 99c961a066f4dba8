"""``robustness``: Monte Carlo missions over the true plant, in parallel, with plots.

Each run is the whole mission, headless (:mod:`pip_rover_sim.headless`: the nodes'
cores in the graph's lock step, without ROS; ``--graph``: the in-process graph of
:func:`pip_rover_sim.mission.run_mission`, fast lock step; ``--verify N`` runs N of
the study's draws again in the graph and checks that they give the same mission.csv
and summary) with rover_sim's reality gaps (and, if asked, the
obstacle's placement and size) drawn from ``--perturb SPEC``
(:mod:`pip_rover_sim.montecarlo`); the controllers keep their models.  ``--jobs``
worker processes, each on a ROS domain of its own, run the missions; run ``i``
draws from seed ``(--seed, i)``, so ``--run i`` repeats it alone, with the
mission's own outputs.  ``--compare A.yaml B.yaml`` runs the same draws on each
configuration, with pose tracking on and off, paired.

Writes to ``--out``: runs.csv (one row per run: its seed, draw and every
summary.json figure), summary.json (pass rates against the tolerances,
percentiles, the worst runs), errors.png (histogram of the final position
error), sensitivity.png (final error against each drawn parameter) and
trajectories.png (every run over the plan and the obstacle, failures in red);
with ``--compare``, one folder per variant plus compare.md, compare.json and
compare.png.  Ctrl-C stops the runs cleanly and keeps (and reports) the
finished ones.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import multiprocessing as mp
import os
import queue
import signal
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import yaml

from .montecarlo import Allowed, PerturbSpec, Tolerances, flatten, statistics

#: What a study may draw: rover_sim's reality gaps, and the obstacle.
PLANNER_DRAWS = ('obstacle.x', 'obstacle.y', 'obstacle.size')
SIM_NOT_DRAWN = ('fast_timeout_s', 'initial_pose.x', 'initial_pose.y', 'initial_pose.yaw')
FIGURES = ('true_final_position_error_m', 'true_final_heading_error_deg',
           'min_obstacle_clearance_m', 'cross_track_error_max_m', 'cross_track_error_rms_m',
           'final_position_error_m', 'final_heading_error_deg', 'wheel_speed_iae.left',
           'wheel_speed_iae.right', 'peak_command', 'saturation_count', 'wall_time_s')
TRACKING = ('closed_loop', 'open_loop')
#: A worker's BLAS runs on one thread unless the user says otherwise (as joblib's workers
#: do): the --jobs workers fill the cores already, and the cores' matrices have a few rows,
#: where OpenBLAS's threads only wait for a core (each PIP design's check against scipy's
#: DARE makes two 2 x 2 triangular solves, which then wait milliseconds where one thread
#: takes microseconds).  ``scripts/bench headless`` times a study both ways.
BLAS_THREADS = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')


def allowed() -> dict[str, dict[str, Allowed]]:
    from pip_rover_planner import planner_spec

    from . import sim_spec
    sim = {p.name: Allowed(p.default, p.range) for p in sim_spec.PARAMETERS
           if isinstance(p.default, (int, float)) and not isinstance(p.default, bool)
           and p.name not in SIM_NOT_DRAWN}
    planner = {p.name: Allowed(p.default, p.range) for p in planner_spec.PARAMETERS
               if p.name in PLANNER_DRAWS}
    return {'rover_sim': sim, 'path_planner': planner}


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    from pip_rover_common.cli import OneLineParser, nonnegative_float, positive_float, positive_int
    p = OneLineParser(prog='robustness', description=__doc__.splitlines()[0])
    p.add_argument('--config', default=None, help='the mission\'s params file (default: as mission)')
    p.add_argument('--compare', nargs='+', metavar='CONFIG', default=None,
                   help='run the same draws on each of these configurations, tracking on and off')
    p.add_argument('--perturb', required=True, metavar='SPEC', help='the distributions (YAML)')
    p.add_argument('--runs', type=positive_int, default=100, help='missions per configuration (default 100)')
    p.add_argument('--seed', type=int, default=0, help='the study\'s seed (default 0)')
    p.add_argument('--jobs', type=positive_int, default=os.cpu_count() or 1,
                   help='missions at a time, each in a process and ROS domain of its own '
                        '(default: the number of cores)')
    p.add_argument('--out', default='results/mc', help='output folder (default results/mc)')
    p.add_argument('--run', type=int, default=None, metavar='I',
                   help='repeat run I alone, in this process, with the mission\'s own outputs')
    p.add_argument('--pose-fixes', type=nonnegative_float, default=0.0, metavar='HZ',
                   help='absolute pose fixes at HZ in every run (as mission --pose-fixes)')
    p.add_argument('--max-sim-time', type=positive_float, default=300.0, metavar='S',
                   help='cut a run at S s of sim time (default 300), reported as not finished')
    p.add_argument('--timeout', type=positive_float, default=120.0, metavar='S',
                   help='wall-clock limit of one run (default 120)')
    p.add_argument('--tol-position', type=positive_float, default=0.05, metavar='M')
    p.add_argument('--tol-heading', type=positive_float, default=0.5, metavar='DEG')
    p.add_argument('--min-clearance', type=nonnegative_float, default=0.3, metavar='M')
    p.add_argument('--graph', action='store_true',
                   help='run each mission in the in-process ROS graph instead of headless')
    p.add_argument('--verify', type=int, default=0, metavar='N',
                   help='run N of the draws again in the graph and check that they give the '
                        'same mission.csv and summary (exit 1 if not)')
    p.add_argument('--allow-unstable', action='store_true',
                   help='a draw that makes a motor unstable is reported as "unstable plant" '
                        '(not run) instead of refusing the spec')
    args = p.parse_args(argv)
    if args.verify < 0 or (args.verify and args.graph):
        p.error('--verify N checks N headless runs in the graph: N >= 0, and not with --graph')
    if args.run is not None and not 0 <= args.run < args.runs:
        p.error(f'--run must be in [0, {args.runs - 1}]')
    return args


@dataclass(frozen=True)
class Variant:
    name: str
    config: Path
    tracking: str | None          # None: as the config says


def variants(args: argparse.Namespace) -> list[Variant]:
    from .mission import default_config
    if args.compare:
        return [Variant(f'{Path(c).stem}_{t}', Path(c).resolve(), t)
                for c in args.compare for t in TRACKING]
    config = Path(args.config).resolve() if args.config else default_config().resolve()
    return [Variant(config.stem, config, None)]


def load_spec(path: str) -> PerturbSpec:
    from pip_rover_common.fileio import load_yaml, read_text
    data = load_yaml(read_text(path, 'a perturbation spec (YAML)'), path)
    return PerturbSpec.from_mapping(data, allowed(), source=path)


def overrides_for(args: argparse.Namespace, variant: Variant,
                  draw: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    from .mission import pose_fix_overrides
    out: dict[str, dict[str, Any]] = {}
    extra = pose_fix_overrides(args.pose_fixes) if args.pose_fixes else {}
    if variant.tracking:
        extra.setdefault('path_planner', {})['tracking.mode'] = variant.tracking
    for part in (extra, draw):
        for node, values in part.items():
            out.setdefault(node, {}).update(values)
    return out


def check_draws(args: argparse.Namespace, spec: PerturbSpec,
                configs: Sequence[Path]) -> dict[int, str]:
    """Every run's draw, built into rover_sim's and the planner's configurations before any
    run starts.  Returns the runs whose draw makes a motor unstable (with why) if
    ``--allow-unstable``; ValueError (one line) for any other draw that cannot run, or an
    unstable one without it."""
    from pip_rover_common.fileio import node_parameters
    from pip_rover_common.params import resolve
    from pip_rover_planner import planner_spec

    from . import sim_spec
    from .mission import check_config, cross_check, node_renamed, node_specs
    unstable: dict[int, str] = {}
    specs, renamed = node_specs(), node_renamed()
    for config in configs:
        data = check_config(config)
        cross_check(data)
        base = {node: resolve(specs[node], node_parameters(data, node), node,
                              renamed.get(node, ()), warn=lambda _m: None)
                for node in ('rover_sim', 'path_planner')}
        for i in range(args.runs):
            draw = spec.draw(args.seed, i)
            sim = base['rover_sim'] | draw.get('rover_sim', {})
            planner = base['path_planner'] | draw.get('path_planner', {})
            try:
                sim_spec.config_from_parameters(sim, 1.0 / float(sim['sample_rate_hz']))
            except ValueError as exc:
                why = str(exc).splitlines()[0]
                if 'unstable' not in why:
                    raise ValueError(f'run {i} (seed {args.seed}:{i}) of {config.name} cannot run: '
                                     f'{why}') from None
                if not args.allow_unstable:
                    raise ValueError(f'run {i} (seed {args.seed}:{i}) draws an unstable plant: '
                                     f'{why}; narrow the spec, or --allow-unstable to report such '
                                     'draws as "unstable plant"') from None
                unstable[i] = why
            try:
                planner_spec.config_from_parameters(planner)
            except ValueError as exc:
                raise ValueError(f'run {i} (seed {args.seed}:{i}) of {config.name} cannot plan: '
                                 f'{str(exc).splitlines()[0]}') from None
    return unstable


# --- one run ------------------------------------------------------------------------

def _mission(task: dict, setup, where: Path, out: Path | None, stop: threading.Event):
    """One mission's record and summary: headless, or in the in-process graph."""
    from .mission import MissionError, run_mission
    if not task.get('graph'):
        from .headless import run_headless
        from .mission_report import report
        try:
            r = run_headless(setup.data, config=setup.label, max_sim_time=task['max_sim_time'],
                             wall_timeout_s=task['timeout'])
        except RuntimeError as exc:
            raise MissionError(str(exc)) from None
        return report(r.log, r.metadata)
    # A replayed run (--run I) writes the mission's outputs, its bag with them.
    o = run_mission(setup, in_process=True, out=where, timeout_s=task['timeout'],
                    bag=None if out is None else out / 'mission.mcap',
                    max_sim_time=task['max_sim_time'], stop=stop)
    return o.record, o.summary


def run_one(task: dict, stop: threading.Event, out: Path | None = None) -> dict:
    """One mission of a study, in this process; a row of runs.csv (plus its trajectory,
    and the digest of its record, by which ``--verify`` compares)."""
    import hashlib

    from .mission import MissionError, prepare
    row: dict[str, Any] = {'variant': task['variant'], 'run': task['run'],
                           'seed': f'{task["seed"]}:{task["run"]}'}
    row.update({f'{n}:{k}': v for n, vals in task['draw'].items() for k, v in vals.items()})
    if task.get('unstable'):
        return row | {'outcome': 'unstable plant', 'error': task['unstable']}
    t = time.monotonic()
    with tempfile.TemporaryDirectory(prefix='pip_rover_mc_') as tmp:
        where = out or Path(tmp)
        try:
            setup = prepare(Path(task['config']), task['overrides'], where,
                            f' (robustness run {row["seed"]})')
            rec, summary = _mission(task, setup, where, out, stop)
        except (MissionError, ValueError) as exc:
            outcome = 'interrupted' if stop.is_set() else 'error'
            return row | {'outcome': outcome, 'error': str(exc).splitlines()[0],
                          'wall_s': time.monotonic() - t}
        if out is not None:
            from .mission_report import write_outputs
            write_outputs(out, rec, summary)
    tol = Tolerances(**task['tolerances'])
    ok = tol.judge(summary)
    row.update({f'ok_{k}': v for k, v in ok.items()})
    row['outcome'] = 'pass' if all(ok.values()) else 'fail'
    row.update(flatten(summary))
    row['wall_s'] = time.monotonic() - t
    row['_digest'] = hashlib.sha256(rec.rows.tobytes()).hexdigest()
    step = max(1, rec.rows.shape[0] // 400)
    row['_trajectory'] = np.column_stack([rec.col('true_x'), rec.col('true_y')])[::step].tolist()
    row['_plan'] = rec.planned_path[::max(1, rec.planned_path.shape[0] // 400), :2].tolist()
    row['_obstacle'] = rec.plan_status.get('obstacle')
    return row


@contextlib.contextmanager
def single_threaded_blas():
    """While inside: :data:`BLAS_THREADS` that the user has not set are 1, for the worker
    processes started here (a spawned worker's numpy reads them as it starts); this
    process's environment is as it was afterwards."""
    unset = [name for name in BLAS_THREADS if name not in os.environ]
    os.environ.update({name: '1' for name in unset})
    try:
        yield
    finally:
        for name in unset:
            os.environ.pop(name, None)


def _worker(domain: int, tasks, results) -> None:
    """A worker process: its own ROS domain; Ctrl-C is the parent's (it sends SIGTERM).
    It runs missions (:func:`run_one`) and, once they are done, draws figures
    (:func:`plot_task`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    # Blocked in the parent while this process started: taken from here on.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    while not stop.is_set():
        try:
            task = tasks.get(timeout=0.2)
        except queue.Empty:
            continue
        results.put(plot_task(task) if task.get('kind') == 'plot' else run_one(task, stop))


class Workers:
    """The study's worker processes (:func:`_worker`), spawned with BLAS on one thread,
    each on a ROS domain of its own: tasks in, rows (and plotted figures) out.
    :meth:`close` ends them, at once if they are still busy."""

    def __init__(self, jobs: int) -> None:
        ctx = mp.get_context('spawn')
        self.tasks, self.results = ctx.Queue(), ctx.Queue()
        base = int(os.environ.get('ROS_DOMAIN_ID') or os.getpid() % 100 + 1)
        # Ctrl-C and SIGTERM are the parent's: blocked while the workers start (they
        # inherit the mask, and ignore SIGINT once running), so a worker's imports are
        # never interrupted.
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        try:
            with single_threaded_blas():
                self.procs = [ctx.Process(target=_worker, args=(
                    (base + 1 + j) % 100 + 1, self.tasks, self.results), daemon=True)
                    for j in range(jobs)]
                for w in self.procs:
                    w.start()
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})

    def alive(self) -> bool:
        return any(w.is_alive() for w in self.procs)

    def close(self, at_once: bool = False) -> None:
        """Each worker stopped (SIGTERM: an idle one ends, a busy one ends its mission
        first, as on Ctrl-C, and the tasks still queued are not run) and killed after
        15 s, or at once (``at_once``: the study is refused or has failed, and nothing it
        does is kept)."""
        for w in self.procs:
            if w.is_alive():
                os.kill(w.pid, signal.SIGKILL if at_once else signal.SIGTERM)
        end = time.monotonic() + 15.0
        for w in self.procs:
            w.join(timeout=max(0.1, end - time.monotonic()))
            if w.is_alive():
                w.kill()
                w.join()


# --- the study ------------------------------------------------------------------------

CSV_HEAD = ('variant', 'run', 'seed', 'outcome', 'ok_position', 'ok_heading', 'ok_clearance',
            'ok_finished')


def csv_columns(spec: PerturbSpec, rows: list[dict]) -> list[str]:
    """runs.csv's columns: the run, its draw, then every summary figure the finished runs
    carry (flattened, in their order), its wall time and any error."""
    known = {*CSV_HEAD, *spec.keys, 'wall_s', 'error'}
    figures = dict.fromkeys(k for r in rows for k in r
                            if k not in known and not k.startswith('_'))
    return [*CSV_HEAD, *spec.keys, *figures, 'wall_s', 'error']


def write_runs(path: Path, rows: list[dict], columns: list[str]) -> None:
    from pip_rover_common.fileio import atomic_open
    with atomic_open(path) as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction='ignore')
        w.writeheader()
        for r in sorted(rows, key=lambda r: r['run']):
            w.writerow({k: ('' if r.get(k) is None else r.get(k)) for k in columns})


def progress_bar(done: int, total: int, passed: int, ran: int, elapsed: float, tty: bool) -> str:
    width = 30
    fill = int(width * done / total)
    left = elapsed / done * (total - done) if done else math.nan
    rate = f'{100 * passed / ran:.0f} %' if ran else '-'
    eta = '-' if math.isnan(left) else f'{int(left // 60)}m{int(left % 60):02d}s'
    line = (f'robustness: [{"#" * fill}{"." * (width - fill)}] {done}/{total} runs, pass {rate}, '
            f'{elapsed:.0f} s, {eta} left')
    return ('\r' + line) if tty else line


def task(args: argparse.Namespace, spec: PerturbSpec, v: Variant, i: int,
         unstable: dict[int, str]) -> dict:
    """Run ``i`` of variant ``v``: everything a worker needs to run it."""
    draw = spec.draw(args.seed, i)
    return {'variant': v.name, 'config': str(v.config), 'run': i, 'seed': args.seed,
            'draw': draw, 'overrides': overrides_for(args, v, draw), 'unstable': unstable.get(i),
            'timeout': args.timeout, 'max_sim_time': args.max_sim_time, 'graph': args.graph,
            'tolerances': {'position_m': args.tol_position, 'heading_deg': args.tol_heading,
                           'clearance_m': args.min_clearance}}


def run_study(args: argparse.Namespace, spec: PerturbSpec, vs: list[Variant],
              unstable: dict[int, str], out: Path,
              workers: Workers) -> tuple[dict[str, list[dict]], bool]:
    """Every run of every variant on the ``workers``; (rows by variant, interrupted).
    Interrupted, the workers are stopped."""
    tasks_list = [task(args, spec, v, i, unstable) for i in range(args.runs) for v in vs]
    for t in tasks_list:
        workers.tasks.put(t)
    results = workers.results
    rows: dict[str, list[dict]] = {v.name: [] for v in vs}
    tty = sys.stdout.isatty()
    t0 = time.monotonic()
    interrupted = False
    done = passed = ran = 0
    try:
        while done < len(tasks_list):
            try:
                row = results.get(timeout=0.5)
            except queue.Empty:
                if not workers.alive():
                    codes = sorted({w.exitcode for w in workers.procs})
                    print(('\n' if tty else '') + f'robustness: error: every worker process ended '
                          f'(exit codes {codes}) with {len(tasks_list) - done} runs left; the '
                          'finished ones are kept', file=sys.stderr, flush=True)
                    interrupted = True
                    break
                continue
            rows[row['variant']].append(row)
            done += 1
            if row['outcome'] in ('pass', 'fail'):
                ran += 1
                passed += row['outcome'] == 'pass'
            elif row['outcome'] == 'error':
                print(('\n' if tty else '') + f'robustness: run {row["seed"]} '
                      f'({row["variant"]}) failed: {row["error"]}', file=sys.stderr, flush=True)
            # A terminal: one bar, redrawn; a log: one line a run, with its outcome.
            line = progress_bar(done, len(tasks_list), passed, ran, time.monotonic() - t0, tty)
            if not tty:
                line += f'; run {row["seed"]} {row["variant"]}: {row["outcome"]}' + (
                    f', {row["true_final_position_error_m"]:.3g} m'
                    if row['outcome'] in ('pass', 'fail') else '')
            print(line, end='' if tty else '\n', flush=True)
    except KeyboardInterrupt:
        interrupted = True
        print(('\n' if tty else '') + 'robustness: interrupted: stopping the runs, keeping the '
              'finished ones', file=sys.stderr, flush=True)
    finally:
        if interrupted or done < len(tasks_list):
            workers.close()
            while True:                         # what finished while stopping
                try:
                    row = results.get(timeout=0.1)
                except queue.Empty:
                    break
                if row['outcome'] != 'interrupted':
                    rows[row['variant']].append(row)
        if tty:
            print()
    columns = csv_columns(spec, [r for v in vs for r in rows[v.name]])
    for v in vs:
        (out / v.name if len(vs) > 1 else out).mkdir(parents=True, exist_ok=True)
        write_runs((out / v.name if len(vs) > 1 else out) / 'runs.csv', rows[v.name], columns)
    return rows, interrupted


def report(rows: list[dict], tol: Tolerances, folder: Path, meta: dict) -> dict:
    """A variant's statistics, written to its summary.json (its figures: :func:`plot_study`)."""
    stats = statistics(rows, tol, FIGURES) | meta
    from pip_rover_common.fileio import atomic_open
    with atomic_open(folder / 'summary.json') as fh:
        json.dump(stats, fh, indent=2)
    return stats


#: A study's figures of each variant, in its folder (:func:`plot_study`).
STUDY_FIGURES = ('errors', 'sensitivity', 'trajectories')


def plot_task(task: dict) -> dict:
    """A worker's ``kind: plot`` task: one figure of :func:`plot_study`; what went wrong,
    if anything, in the result's ``error``."""
    try:
        plot_study(task['rows'], task['spec'], task['tol'], task['folder'], task['title'],
                   (task['figure'],))
    except Exception as exc:                    # said by the parent, which waits on it
        return {'kind': 'plotted', 'figure': task['figure'],
                'error': f'{type(exc).__name__}: {exc}'.splitlines()[0]}
    return {'kind': 'plotted', 'figure': task['figure'], 'error': ''}


def plot_on(workers: Workers, plots: list[dict], meanwhile: Callable[[], None]) -> None:
    """The study's figures (:func:`plot_task`'s tasks), one a task, drawn by the workers
    in parallel (with the missions done they are idle, and each figure costs about as
    much as several missions) while this process does ``meanwhile``; RuntimeError for
    one that failed."""
    for t in plots:
        workers.tasks.put({'kind': 'plot', **t})
    meanwhile()
    failed = []
    for _ in plots:
        while True:
            try:
                got = workers.results.get(timeout=0.5)
                break
            except queue.Empty:                 # a worker that ended lost its figure
                ended = [w.exitcode for w in workers.procs if not w.is_alive()]
                if ended:
                    raise RuntimeError(f'a worker process ended (exit code {ended[0]}) '
                                       'while drawing the figures') from None
        if got['error']:
            failed.append(f'{got["figure"]}.png: {got["error"]}')
    if failed:
        raise RuntimeError('drawing ' + '; '.join(failed))


def log_axis(ax, which: str) -> None:
    """A log scale labelled in plain numbers (0.01, 0.1, 1), without minor ticks: the
    default's 10^x labels go through mathtext and its minor ticks are artists of their
    own, and the two took most of a study's plotting time."""
    from matplotlib import ticker
    axis = ax.xaxis if which == 'x' else ax.yaxis
    (ax.set_xscale if which == 'x' else ax.set_yscale)('log')
    axis.set_major_formatter(ticker.FuncFormatter(lambda value, _pos: f'{value:g}'))
    axis.set_minor_locator(ticker.NullLocator())


def plot_study(rows: list[dict], spec: PerturbSpec, tol: Tolerances, folder: Path,
               title: str, figures: Sequence[str] = STUDY_FIGURES) -> None:
    """The ``figures`` (of :data:`STUDY_FIGURES`) of a variant's runs, in ``folder``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    ran = [r for r in rows if r['outcome'] in ('pass', 'fail')]
    if not ran:
        return
    err = np.array([max(r['true_final_position_error_m'], 1e-6) for r in ran])
    if 'errors' in figures:
        _plot_errors(plt, ran, err, tol, folder, title)
    if 'sensitivity' in figures:
        _plot_sensitivity(plt, ran, err, spec, tol, folder, title)
    if 'trajectories' in figures:
        _plot_trajectories(plt, ran, folder, title)


def _plot_errors(plt, ran: list[dict], err: np.ndarray, tol: Tolerances, folder: Path,
                 title: str) -> None:
    fig, ax = plt.subplots(figsize=(8, 4))
    bins = np.logspace(np.log10(err.min()) - 0.1, np.log10(max(err.max(), tol.position_m)) + 0.1, 30)
    ax.hist(err, bins=bins, color='C0', edgecolor='k', lw=0.5)
    ax.axvline(tol.position_m, color='r', ls='--', label=f'tolerance {tol.position_m:g} m')
    log_axis(ax, 'x')
    ax.set_xlabel('true final position error [m]')
    ax.set_ylabel('runs')
    ax.set_title(f'{title}: final position error, {len(ran)} runs')
    ax.legend()
    fig.tight_layout()
    fig.savefig(folder / 'errors.png', dpi=100)
    plt.close(fig)


def _plot_sensitivity(plt, ran: list[dict], err: np.ndarray, spec: PerturbSpec,
                      tol: Tolerances, folder: Path, title: str) -> None:
    keys = spec.keys
    cols = min(3, len(keys))
    nrow = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(nrow, cols, figsize=(4.5 * cols, 3.2 * nrow), squeeze=False)
    ok = np.array([r['outcome'] == 'pass' for r in ran])
    for ax, key in zip(axes.flat, keys, strict=False):
        x = np.array([float(r[key]) for r in ran])
        ax.scatter(x[ok], err[ok], s=10, c='C0', label='pass')
        ax.scatter(x[~ok], err[~ok], s=12, c='r', label='fail')
        ax.axhline(tol.position_m, color='k', ls='--', lw=0.8)
        log_axis(ax, 'y')
        ax.set_xlabel(key)
        ax.set_ylabel('final position error [m]')
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(keys):]:
        ax.axis('off')
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(f'{title}: which gap matters')
    fig.tight_layout()
    fig.savefig(folder / 'sensitivity.png', dpi=100)
    plt.close(fig)


def _plot_trajectories(plt, ran: list[dict], folder: Path, title: str) -> None:
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Polygon
    fig, ax = plt.subplots(figsize=(10, 4.5))
    # One collection for the passes and one for the failures (drawn over them): a line
    # artist for each of hundreds of runs costs more to make than to draw.
    for failed, style in ((False, {'colors': 'C0', 'linewidths': 0.5, 'alpha': 0.35}),
                          (True, {'colors': 'r', 'linewidths': 0.8, 'alpha': 0.9})):
        ax.add_collection(LineCollection(
            [r['_trajectory'] for r in ran if (r['outcome'] == 'fail') == failed], **style))
    drawn = set()
    for r in ran:
        if r.get('_obstacle') and tuple(map(tuple, r['_obstacle'])) not in drawn:
            drawn.add(tuple(map(tuple, r['_obstacle'])))
            ax.add_patch(Polygon(np.asarray(r['_obstacle']), closed=True, fill=len(drawn) == 1,
                                 color='0.6', alpha=0.5 if len(drawn) == 1 else 0.3))
    plan = np.asarray(ran[0]['_plan'])
    ax.plot(plan[:, 0], plan[:, 1], 'k--', lw=1.2, label='plan (run 0)')
    ax.plot([], [], 'C0', label='pass')
    ax.plot([], [], 'r', label='fail')
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(f'{title}: {len(ran)} true trajectories, failures in red')
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(folder / 'trajectories.png', dpi=100)
    plt.close(fig)


def compare(rows: dict[str, list[dict]], stats: dict[str, dict], out: Path,
            tol: Tolerances) -> None:
    """The variants side by side, paired by run: one table and one figure."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    names = list(rows)
    by_run = {n: {r['run']: r for r in rows[n] if r['outcome'] in ('pass', 'fail')} for n in names}
    first = names[0]
    lines = ['| variant | runs | pass rate | position error p50 / p95 / max (m) | heading error '
             'p95 (deg) | clearance min (m) | finished | better than ' + first + ' (paired) |',
             '|---|---|---|---|---|---|---|---|']
    table = {}
    for n in names:
        s = stats[n]
        p, h, c = (s['percentiles'][k] for k in ('true_final_position_error_m',
                                                  'true_final_heading_error_deg',
                                                  'min_obstacle_clearance_m'))
        common = sorted(set(by_run[n]) & set(by_run[first]))
        better = (sum(by_run[n][i]['true_final_position_error_m']
                      < by_run[first][i]['true_final_position_error_m'] for i in common)
                  / len(common)) if common and n != first else None
        table[n] = {'runs': s['ran'], 'pass_rate': s['pass_rate'], 'position': p, 'heading': h,
                    'clearance': c, 'finished': s['pass_rate_by_criterion']['finished'],
                    'better_than_first_paired': better}
        if p is None:
            lines.append(f'| {n} | 0 | - | - | - | - | - | - |')
            continue
        lines.append(
            f'| {n} | {s["ran"]} | {100 * s["pass_rate"]:.0f} % | {p["p50"]:.3f} / {p["p95"]:.3f} / '
            f'{p["max"]:.3f} | {h["p95"]:.2f} | {"-" if c is None else format(c["min"], ".3f")} | '
            f'{100 * table[n]["finished"]:.0f} % | '
            f'{"-" if better is None else format(100 * better, ".0f") + " %"} |')
    (out / 'compare.md').write_text('\n'.join(lines) + '\n')
    (out / 'compare.json').write_text(json.dumps(table, indent=2))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.5))
    data = [[max(r['true_final_position_error_m'], 1e-6) for r in by_run[n].values()] for n in names]
    a1.boxplot(data, vert=False, whis=(0, 100))
    a1.set_yticks(range(1, len(names) + 1), names)
    log_axis(a1, 'x')
    a1.axvline(tol.position_m, color='r', ls='--', lw=1)
    a1.set_xlabel('true final position error [m] (whiskers: min and max)')
    a1.invert_yaxis()
    rates = [100 * (stats[n]['pass_rate'] or 0) for n in names]
    a2.barh(range(len(names)), rates, color='C2')
    a2.set_yticks(range(len(names)), names)
    a2.invert_yaxis()
    a2.set_xlim(0, 100)
    a2.set_xlabel('pass rate [%]')
    for i, v in enumerate(rates):
        a2.text(v + 1, i, f'{v:.0f} %', va='center')
    fig.suptitle('The same draws on each variant')
    fig.tight_layout()
    fig.savefig(out / 'compare.png', dpi=100)
    plt.close(fig)


def replay(args: argparse.Namespace, spec: PerturbSpec, vs: list[Variant],
           unstable: dict[int, str], out: Path) -> int:
    """``--run I``: run I of each variant again, alone, with the mission's outputs."""
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for v in vs:
            folder = out / (f'{v.name}_run_{args.run}' if len(vs) > 1 else f'run_{args.run}')
            row = run_one(task(args, spec, v, args.run, unstable), stop, out=folder)
            if row['outcome'] == 'interrupted':
                raise KeyboardInterrupt
            what = row.get('error') or (f'{row["true_final_position_error_m"]:.4g} m, '
                                        f'{row["true_final_heading_error_deg"]:.4g} deg')
            print(f'robustness: run {row["seed"]} ({v.name}): {row["outcome"]}, {what}; draw '
                  + ', '.join(f'{k}={row[k]:.6g}' for k in spec.keys)
                  + (f'; wrote {folder}/' + ('' if args.graph else ' (headless: no bag; '
                                             '--graph writes one)')
                     if row['outcome'] in ('pass', 'fail') else ''))
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return 0


#: What a run's wall clock says: left out of --verify's comparison.
WALL_FIGURES = ('wall_s', 'wall_time_s', 'real_time_factor')


def verify(args: argparse.Namespace, spec: PerturbSpec, vs: list[Variant],
           unstable: dict[int, str], rows: dict[str, list[dict]]) -> int:
    """``--verify N``: N of the study's runs (spread over its draws) again, in the
    in-process graph, one at a time; each must give the same record (its digest) and
    summary as its headless run.  0 if all do, 1 (and which differ) if not."""
    ran = {(r['variant'], r['run']): r for v in vs for r in rows[v.name]
           if r['outcome'] in ('pass', 'fail')}
    keys = sorted(ran, key=lambda k: (k[1], [v.name for v in vs].index(k[0])))
    picks = [keys[round(j * (len(keys) - 1) / max(1, args.verify - 1))]
             for j in range(min(args.verify, len(keys)))] if keys else []
    picks = list(dict.fromkeys(picks))
    print(f'robustness: verifying {len(picks)} of the runs in the in-process graph', flush=True)
    graph = argparse.Namespace(**{**vars(args), 'graph': True})
    stop = threading.Event()
    differ = []
    for name, i in picks:
        v = next(x for x in vs if x.name == name)
        again = run_one(task(graph, spec, v, i, unstable), stop)
        mine = ran[(name, i)]
        diff = sorted(k for k in set(mine) | set(again)
                      if k not in WALL_FIGURES and not k.startswith('_') and k != 'error'
                      and mine.get(k) != again.get(k))
        if mine['_digest'] != again.get('_digest'):
            diff.append('mission.csv')
        print(f'robustness: verify run {mine["seed"]} ({name}): '
              + ('the same' if not diff else f'differs in {", ".join(diff)}'), flush=True)
        if diff:
            differ.append(f'{mine["seed"]} ({name})')
    if differ:
        print(f'robustness: error: {len(differ)} of {len(picks)} runs differ in the graph: '
              f'{", ".join(differ)}', file=sys.stderr)
        return 1
    print(f'robustness: verified: {len(picks)} runs give the same mission.csv and summary in '
          'the graph')
    return 0


def run(args: argparse.Namespace) -> int:
    vs = variants(args)
    # SIGTERM (``timeout``, a service manager) stops the study as Ctrl-C does: the workers
    # are stopped, the finished runs kept and reported, no process left.
    terminated = []

    def on_term(*_):
        terminated.append(True)
        raise KeyboardInterrupt
    old = signal.signal(signal.SIGTERM, on_term)
    workers = None
    try:
        if args.run is None:
            # Started first: their imports (a second each) overlap this process's checks
            # of the spec and of every draw, which end them at once if one is refused.
            workers = Workers(min(args.jobs, args.runs * len(vs)))
        spec = load_spec(args.perturb)
        fixes = [k for k in spec.keys if k.startswith('rover_sim:pose_fix.')]
        if fixes and not args.pose_fixes:
            raise ValueError(f'{args.perturb} draws {", ".join(fixes)}, but nothing uses the '
                             'fixes: add --pose-fixes HZ (odometry fuses them, the planner '
                             'tracks the fused pose)')
        unstable = check_draws(args, spec, sorted({v.config for v in vs}))
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        if workers is None:
            return replay(args, spec, vs, unstable, out)
        total = args.runs * len(vs)
        print(f'robustness: {total} missions ({args.runs} draws x {len(vs)} variant'
              f'{"s" if len(vs) > 1 else ""}: {", ".join(v.name for v in vs)}), seed '
              f'{args.seed}, {args.jobs} at a time, in {out}/'
              + (f'; {len(unstable)} draws with an unstable plant are not run'
                 if unstable else ''), flush=True)
        t0 = time.monotonic()
        rows, interrupted = run_study(args, spec, vs, unstable, out, workers)
        wall = time.monotonic() - t0
        tol = Tolerances(args.tol_position, args.tol_heading, args.min_clearance)
        stats = {}
        plots = []
        for v in vs:
            folder = out / v.name if len(vs) > 1 else out
            meta = {'variant': v.name, 'config': str(v.config),
                    'tracking': v.tracking or 'as configured', 'seed': args.seed,
                    'runs_asked': args.runs, 'spec': args.perturb,
                    'pose_fixes_hz': args.pose_fixes, 'wall_s': wall, 'jobs': args.jobs,
                    'interrupted': interrupted}
            stats[v.name] = report(rows[v.name], tol, folder, meta)
            plots += [{'rows': rows[v.name], 'spec': spec, 'tol': tol, 'folder': folder,
                       'title': v.name, 'figure': f} for f in STUDY_FIGURES]

        def side_by_side() -> None:
            if len(vs) > 1:
                compare(rows, stats, out, tol)
        if interrupted:                          # the workers stopped with the runs
            for t in plots:
                plot_study(t['rows'], spec, tol, t['folder'], t['title'], (t['figure'],))
            side_by_side()
        else:
            plot_on(workers, plots, side_by_side)
    except BaseException:
        if workers is not None:
            workers.close(at_once=True)
        raise
    finally:
        signal.signal(signal.SIGTERM, old)
        if workers is not None:
            workers.close()
    for v in vs:
        s = stats[v.name]
        rate = '-' if s['pass_rate'] is None else f'{100 * s["pass_rate"]:.0f} %'
        p = s['percentiles']['true_final_position_error_m']
        print(f'robustness: {v.name}: {s["ran"]} runs, pass {rate}'
              + (f', final position error p50 {p["p50"]:.3g} m, p95 {p["p95"]:.3g} m, max '
                 f'{p["max"]:.3g} m' if p else '')
              + (f'; {s["errors"]} failed to run' if s['errors'] else '')
              + (f'; {s["unstable_plant"]} unstable plants' if s['unstable_plant'] else ''))
    if len(vs) > 1:
        print((out / 'compare.md').read_text(), end='')
    done = sum(len(r) for r in rows.values())
    print(f'robustness: {done} of {total} runs in {wall:.0f} s ({wall / max(1, done):.2f} s a run '
          f'with {args.jobs} at a time, {"in the graph" if args.graph else "headless"}); wrote '
          f'{out}/')
    if args.verify and not interrupted:
        return verify(args, spec, vs, unstable, rows)
    if interrupted:
        print(f'robustness: {"terminated" if terminated else "interrupted"}: the {done} '
              f'finished runs are kept in {out}/', file=sys.stderr)
        return 143 if terminated else 130
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    from pip_rover_common.cli import run as run_cli
    return run_cli('robustness', lambda a: run(parse_args(a)), argv)


if __name__ == '__main__':
    sys.exit(main())
