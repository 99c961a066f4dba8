"""``pip_design``: design PIP gains for a transfer-function model.

Examples
--------
The paper's right motor (section 7), LQ weights Q = diag[700, 1], R = 10::

    pip_design --a -0.2507 --b 0.9572 --q 700 1 --r 10

Pole assignment, both NMSS poles at 0.8::

    pip_design --a -0.2507 --b 0.9572 --poles 0.8 0.8

Analyse explicit gains, or read the model from a file written by ``identify``::

    pip_design --a -0.2507 --b 0.9572 --gains 0.2580 -0.0384
    pip_design --model model.yaml --q 700 1 --r 10 --json

Monte Carlo over the identified model's uncertainty (the covariance identify writes),
with the gains kept, and the step-response envelope::

    pip_design --model model.yaml --q 700 1 --r 10 --monte-carlo 500 --plot envelope.png
"""

from __future__ import annotations

import json
import sys
from typing import Sequence

import numpy as np

from pip_rover_common import validate as v
from pip_rover_common.cli import OneLineParser, run
from pip_rover_common.fileio import writable_dir

from ..tdc import PIPDesign, TransferFunction, gains_design, load_model, lq_design, pole_design
from ..tdc.modelfile import load_covariance
from ..tdc.nmss import nmss
from ..tdc.uncertainty import MonteCarlo, monte_carlo


def _complex(text: str) -> complex:
    try:
        return complex(text.replace(' ', '').replace('i', 'j'))
    except ValueError as exc:
        raise ValueError(f'a pole must be a number such as 0.8 or 0.5+0.2j, found {text!r}') from exc


def build_parser() -> OneLineParser:
    p = OneLineParser(prog='pip_design', description=(
        'Design PIP gains k = [f0 .. f_(n-1), g1 .. g_(m-1), -k_I] (u_k = -k x_k) for '
        'y_k = B/A u_k with A = 1 + a1 z^-1 + .., B = b_delta z^-delta + ..'))
    src = p.add_argument_group('model (either --a/--b or --model)')
    src.add_argument('--a', type=float, nargs='+', metavar='A', help='a1 .. an')
    src.add_argument('--b', type=float, nargs='+', metavar='B',
                     help='b_delta ..: B from its first non-zero coefficient')
    src.add_argument('--delay', type=int, default=None, help='pure time delay delta >= 1 (default 1)')
    src.add_argument('--sample-time', type=float, default=None, metavar='S',
                     help='sampling interval in s (default 0.05), for the settling time')
    src.add_argument('--model', metavar='FILE', help='YAML model file with a "model:" block')
    how = p.add_argument_group('design (exactly one of --q with --r, --poles, --gains)')
    how.add_argument('--q', type=float, nargs='+', metavar='Q', help='diagonal of Q: q1 .. q_(n+m)')
    how.add_argument('--r', type=float, metavar='R', help='input weight R > 0')
    how.add_argument('--poles', type=_complex, nargs='+', metavar='P',
                     help='the n + m closed-loop poles, e.g. 0.8 0.8 or 0.7+0.1j 0.7-0.1j')
    how.add_argument('--gains', type=float, nargs='+', metavar='K', help='analyse these gains')
    mc = p.add_argument_group('Monte Carlo over the model\'s uncertainty (the gains stay the design\'s)')
    mc.add_argument('--monte-carlo', type=int, metavar='N',
                    help='draw N models from the model\'s parameter covariance (the one identify '
                    'writes in the model file, or --model-sd) and report the closed loop\'s spread')
    mc.add_argument('--model-sd', type=float, nargs='+', metavar='SD',
                    help='standard deviations of a1 .. an, b_delta .. (independent), in place '
                    'of the file\'s covariance')
    mc.add_argument('--seed', type=int, default=0, help='seed of the draws (default 0)')
    mc.add_argument('--plot', metavar='PNG', help='write the step-response envelope here')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    return p


def _covariance(args, model: TransferFunction) -> np.ndarray:
    size = model.a.size + model.b.size
    if args.model_sd is not None:
        sd = v.real_vector('--model-sd', args.model_sd, length=size)
        if np.any(sd < 0):
            raise ValueError(f'--model-sd must be >= 0, found {sd.tolist()}')
        return np.diag(sd ** 2)
    cov = load_covariance(args.model) if args.model is not None else None
    if cov is None:
        raise ValueError('--monte-carlo needs the model\'s uncertainty: a model file written by '
                         'identify (it holds the covariance), or --model-sd')
    return cov


def monte_carlo_text(mc: MonteCarlo) -> str:
    s = mc.summary()
    ts = mc.design.model.sample_time_s

    def spread(values, scale=1.0, fmt='.4f'):
        return ' / '.join('-' if x is None else format(x * scale, fmt) for x in values)
    lines = [f'monte carlo  {mc.runs} models drawn from the parameter covariance (seed {mc.seed}), '
             f'the gains kept: {s["stable"]}/{mc.runs} closed loops stable']
    for i, q in enumerate(s['pole_modulus_p5_p50_p95']):
        lines.append(f'  |pole {i + 1}|     {spread(q)}   (5 / 50 / 95 %; nominal '
                     f'{s["nominal"]["poles_modulus"][i]:.4f})')
    st = s['settling_samples_p5_p50_p95']
    lines.append(f'  settling     {spread(st, fmt=".0f")} samples ({spread(st, ts, ".2f")} s; '
                 f'nominal {s["nominal"]["settling_samples"]})')
    lines.append(f'  overshoot    {spread(s["overshoot_p5_p50_p95"], 100.0, ".2f")} % (nominal '
                 f'{100 * s["nominal"]["overshoot"]:.2f} %)')
    return '\n'.join(lines)


def plot_envelope(mc: MonteCarlo, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    ts = mc.design.model.sample_time_s
    y = mc.y[mc.stable]
    t = np.arange(mc.y.shape[1]) * ts
    fig, ax = plt.subplots(figsize=(8, 4.5))
    if y.size:
        ax.fill_between(t, np.nanmin(y, axis=0), np.nanmax(y, axis=0), color='C0', alpha=0.2,
                        label=f'all {y.shape[0]} stable draws')
        ax.fill_between(t, *np.nanpercentile(y, [5, 95], axis=0), color='C0', alpha=0.4,
                        label='5-95 %')
    nominal = mc.design.metrics.y[:t.size]
    ax.plot(t[:nominal.size], nominal, 'k', lw=1.2, label='nominal model')
    ax.axhspan(0.98, 1.02, color='0.85', zorder=0, label='2 % band')
    ax.set_xlabel('time [s]')
    ax.set_ylabel('output per unit step')
    ax.set_title(f'PIP step response under model uncertainty ({mc.runs} draws)')
    ax.legend(loc='lower right')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _model(args) -> TransferFunction:
    if args.model is not None:
        if args.a is not None or args.b is not None:
            raise ValueError('give either --model or --a/--b, not both')
        model = load_model(args.model)
        if args.delay is not None or args.sample_time is not None:
            kw = model.to_dict()
            kw['delay'] = args.delay if args.delay is not None else kw['delay']
            kw['sample_time_s'] = (args.sample_time if args.sample_time is not None
                                   else kw['sample_time_s'])
            model = TransferFunction(**kw)
        return model
    if args.a is None or args.b is None:
        raise ValueError('a model is needed: give --a and --b, or --model FILE')
    return TransferFunction(a=args.a, b=args.b, delay=1 if args.delay is None else args.delay,
                            sample_time_s=0.05 if args.sample_time is None else args.sample_time)


def design_from_args(args) -> PIPDesign:
    model = _model(args)
    chosen = [name for name, val in (('--q/--r', args.q if args.q is not None else args.r),
                                     ('--poles', args.poles), ('--gains', args.gains))
              if val is not None]
    if len(chosen) != 1:
        raise ValueError('give exactly one design: --q with --r, --poles, or --gains; found '
                         + (', '.join(chosen) or 'none'))
    if args.poles is not None:
        return pole_design(model, args.poles)
    if args.gains is not None:
        return gains_design(model, args.gains)
    if args.q is None or args.r is None:
        raise ValueError('LQ design needs both --q (the diagonal of Q) and --r')
    return lq_design(model, args.q, args.r)


def _poly(coeffs: np.ndarray) -> str:
    terms = []
    for i, c in enumerate(coeffs):
        terms.append(f'{c:+.4f}' + (f' z^-{i}' if i else ''))
    return ' '.join(terms).lstrip('+')


def as_json(d: PIPDesign) -> dict:
    return {
        'gains': [float(x) for x in d.k],
        'closed_loop_poles': [[float(p.real), float(p.imag)] for p in d.closed_loop_poles],
        'settling_samples': d.metrics.settling_samples,
        'overshoot': d.metrics.overshoot,
        'peak_control': d.metrics.peak_control,
    }


def as_text(d: PIPDesign) -> str:
    m = d.model
    s = nmss(m)
    lines = [
        f'model    A(z^-1) = {_poly(m.denominator)}',
        f'         B(z^-1) = {_poly(m.numerator)}   (n={m.n}, m={m.m}, delay={m.delay}, '
        f'Ts={m.sample_time_s:g} s)',
        f'state    x_k = [{", ".join(s.state_labels())}]',
    ]
    if d.method == 'lq':
        lines.append(f'method   LQ by the Riccati recursion (13): {d.iterations} iterations, '
                     f'max |k - k_DARE| = {d.dare_mismatch:.2g}')
    else:
        lines.append({'poles': 'method   pole assignment',
                      'gains': 'method   explicit gains'}[d.method])
    lines += [
        'gains    k = [' + ', '.join(f'{x:.4f}' for x in d.k) + ']   (u_k = -k x_k)',
        f'         F(z^-1) = {_poly(d.f)},  G(z^-1) = {_poly(d.g_poly)},  k_I = {d.k_i:.4f}',
        'poles    ' + ', '.join(f'{p.real:.4f}' + (f'{p.imag:+.4f}j' if abs(p.imag) > 5e-5 else '')
                                for p in d.closed_loop_poles),
        f'step     settles within 2 % in {d.metrics.settling_samples} samples '
        f'({d.metrics.settling_samples * m.sample_time_s:.2f} s), overshoot '
        f'{100 * d.metrics.overshoot:.2f} %, peak control {d.metrics.peak_control:.4f} per unit step',
    ]
    return '\n'.join(lines)


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    if args.plot and args.monte_carlo is None:
        raise ValueError('--plot draws the Monte Carlo envelope: give --monte-carlo N too')
    if args.plot:
        writable_dir(args.plot)
    d = design_from_args(args)
    mc = None
    if args.monte_carlo is not None:
        mc = monte_carlo(d, _covariance(args, d.model), args.monte_carlo, seed=args.seed)
        if args.plot:
            plot_envelope(mc, args.plot)
    if args.json:
        json.dump({**as_json(d), **({'monte_carlo': mc.summary()} if mc else {})}, sys.stdout)
        sys.stdout.write('\n')
    else:
        print(as_text(d))
        if mc is not None:
            print(monte_carlo_text(mc))
            if args.plot:
                print(f'  envelope     written to {args.plot}')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run('pip_design', _main, argv)


if __name__ == '__main__':
    sys.exit(main())
