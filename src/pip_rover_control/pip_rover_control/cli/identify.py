"""``identify``: SRIV estimation with YIC/R_T^2 structure selection, from a CSV.

Examples
--------
Every structure with n, nb in 1..3 and delay 0..3, the best written as a model file::

    identify prbs.csv --input u_right_percent --output y_right_rpm --orders 1:3 1:3 0:3 \\
        --out right.yaml --plot right_fit.png
    pip_design --model right.yaml --q 700 1 --r 10
"""

from __future__ import annotations

import datetime
import json
import sys
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from pip_rover_common.cli import OneLineParser, positive_float, positive_int, run
from pip_rover_common.fileio import writable_dir

from ..ident import ConvergenceWarning, Estimate, IdentificationError, SearchEntry, search
from ..ident.data import Experiment, load_csv
from ..ident.sriv import best_controller_ready, parse_range
from ..tdc import save_model


def build_parser() -> OneLineParser:
    p = OneLineParser(prog='identify', description=(
        'Estimate y_k = B/A u_k by SRIV for each structure {n, nb, delay} and rank by YIC.'))
    p.add_argument('data', help='CSV file with a header row')
    p.add_argument('--input', required=True, help='input column (u)')
    p.add_argument('--output', required=True, help='output column (y)')
    p.add_argument('--orders', nargs=3, required=True, metavar=('NA', 'NB', 'DELAY'),
                   help='each an integer or an inclusive range lo:hi, e.g. 1:3 1:3 0:3')
    p.add_argument('--sample-time', type=positive_float, metavar='S',
                   help='sampling interval in s (needed when the CSV has no time column)')
    p.add_argument('--time-column', help='name of the time column (default: t, time, time_s or stamp)')
    p.add_argument('--y-unit', choices=('rpm', 'rad/s'),
                   help='unit of the output (default: from a _rpm or _rad_s column suffix, else rad/s)')
    p.add_argument('--out', metavar='FILE', help='write the best controller-ready model (YAML)')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    p.add_argument('--plot', metavar='PNG', help='plot the data against the best model\'s output')
    p.add_argument('--tol', type=positive_float, default=1e-8, help='SRIV convergence tolerance')
    p.add_argument('--max-iter', type=positive_int, default=50, help='SRIV iteration limit')
    return p


def _fmt(values: np.ndarray, errors: np.ndarray) -> str:
    return '[' + ', '.join(f'{v:.4f}±{e:.4f}' for v, e in zip(values, errors, strict=False)) + ']'


def table(entries: list[SearchEntry], best: Estimate | None) -> str:
    lines = [f'{"rank":>4}  {"[n nb d]":9} {"YIC":>9} {"R_T^2":>8}  {"iter":>4}  '
             'a (± s.e.)  |  b (± s.e.)   note']
    for i, e in enumerate(entries, start=1):
        if e.estimate is None:
            blank = ' ' * 25
            lines.append(f'{"-":>4}  {str(e.structure):9} {blank}  failed: {e.error}')
            continue
        est = e.estimate
        n = est.structure.n
        notes = []
        if est.structure.delay == 0:
            notes.append('delay 0: not for PIP')
        if not est.converged:
            notes.append('not converged')
        if est is best:
            notes.append('<- best')
        lines.append(f'{i:>4}  {str(est.structure):9} {est.yic:9.3f} {est.rt2:8.4f}  '
                     f'{est.iterations:>4}  {_fmt(est.a, est.std_errors[:n])} | '
                     f'{_fmt(est.b, est.std_errors[n:])}  {"; ".join(notes)}')
    return '\n'.join(lines)


def plot_fit(path: str, exp: Experiment, est: Estimate) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    t = np.arange(exp.y.size) * exp.sample_time_s
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(9, 6),
                                   gridspec_kw={'height_ratios': [3, 1]})
    ax1.plot(t, exp.y, '.', ms=2, color='0.5', label='data')
    ax1.plot(t, est.y_model, 'C0', lw=1.2, label=f'model {est.structure}, R_T² = {est.rt2:.3f}')
    ax1.set_ylabel(f'{exp.output_column} [{exp.y_unit}]')
    ax1.legend(loc='upper right')
    ax1.set_title(f'SRIV fit to {Path(exp.source).name} (cf. the paper\'s Figure 8)')
    ax2.step(t, exp.u, where='post', color='C1', lw=0.8)
    ax2.set_ylabel(f'{exp.input_column} [%]')
    ax2.set_xlabel('time [s]')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    ns = parse_range(args.orders[0], 'NA')
    nbs = parse_range(args.orders[1], 'NB')
    delays = parse_range(args.orders[2], 'DELAY')
    if ns.start < 1 or nbs.start < 1 or delays.start < 0:
        raise ValueError('orders need NA >= 1, NB >= 1 and DELAY >= 0')
    for path in (args.out, args.plot):
        if path:
            writable_dir(path)               # before the estimation, not after it
    exp = load_csv(args.data, args.input, args.output, time_column=args.time_column,
                   sample_time_s=args.sample_time, y_unit=args.y_unit)
    entries = search(exp.u, exp.y, ns, nbs, delays, tol=args.tol, max_iter=args.max_iter)
    if all(e.estimate is None for e in entries):
        raise IdentificationError(f'no structure could be estimated; first reason: {entries[0].error}')
    best = best_controller_ready(entries)
    if best is not None and not best.converged:
        warnings.warn(f'the best structure {best.structure} did not converge in '
                      f'{args.max_iter} SRIV iterations; check the estimate', ConvergenceWarning,
                      stacklevel=2)
    if args.out:
        if best is None:
            raise IdentificationError('no stable model with delay >= 1 among the structures; '
                                      f'nothing written to {args.out}')
        model = best.to_model(sample_time_s=exp.sample_time_s, y_unit=exp.y_unit)
        s = best.summary()
        save_model(args.out, model, {
            'method': 'SRIV', 'structure': s['structure'], 'rt2': s['rt2'], 'yic': s['yic'],
            'std_errors': s['std_errors'], 'iterations': s['iterations'],
            'covariance': best.covariance.tolist(),     # of [a.., b..]: pip_design --monte-carlo
            'residual_variance': best.sigma2,
            'source': {'data': str(Path(exp.source).resolve()), 'input': exp.input_column,
                       'output': exp.output_column, 'samples': int(exp.y.size),
                       'written': datetime.datetime.now(datetime.timezone.utc).isoformat(
                           timespec='seconds')}})
    if args.plot and best is not None:
        plot_fit(args.plot, exp, best)
    if args.json:
        json.dump({'best': best.summary() if best else None,
                   'ranked': [e.estimate.summary() for e in entries if e.estimate is not None]},
                  sys.stdout)
        sys.stdout.write('\n')
    else:
        print(f'identify: {exp.source}: {exp.input_column} -> {exp.output_column} '
              f'[{exp.y_unit}], {exp.y.size} samples at {exp.sample_time_s:g} s')
        print(table(entries, best))
        if best is not None:
            print(f'best controller-ready model: {best.structure}, a = {np.round(best.a, 4).tolist()}, '
                  f'b = {np.round(best.b, 4).tolist()}, delay {best.structure.delay}')
        if args.out:
            print(f'model written to {args.out}')
        if args.plot and best is not None:
            print(f'plot written to {args.plot}')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    warnings.simplefilter('always', ConvergenceWarning)
    return run('identify', _main, argv)


if __name__ == '__main__':
    sys.exit(main())
