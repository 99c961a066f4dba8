"""``wheel_demo``: the paper's two PIP wheel loops, closed on their models (eqs. 14-17).

Prints the gains designed from the paper's models and weights (section 7,
eq. 16), runs each wheel's incremental PIP law (eq. 17) against its model
through a sequence of speed steps within 0-55 rpm (Figure 9), and writes the
response as a PNG.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from ..tdc import ActuatorLimits, PIPLaw, TransferFunction, lq_design
from ..tdc.model import ModelSimulator
from ._common import OneLineParser, run

PAPER_WHEELS = {
    # wheel: (a, b, diag Q, R), section 7 of the paper.
    'right': ([-0.2507], [0.9572], [700.0, 1.0], 10.0),
    'left': ([-0.25], [1.2639], [50.0, 1.0], 1.0),
}


def closed_loop(model: TransferFunction, law: PIPLaw, r: np.ndarray):
    """Run ``law`` against ``model`` sample by sample; returns y and u."""
    plant = ModelSimulator(model)
    y = np.zeros(r.size)
    u = np.zeros(r.size)
    for k in range(r.size):
        y[k] = plant.y
        u[k] = law.step(y[k], r[k]).u
        plant.advance(u[k])
    return y, u


def _main(argv: Sequence[str] | None) -> int:
    p = OneLineParser(prog='wheel_demo', description=__doc__.splitlines()[0])
    p.add_argument('--out', default='results', help='folder for wheel_demo.png (default results/)')
    p.add_argument('--no-plot', action='store_true', help='print only')
    args = p.parse_args(argv)
    r = np.concatenate([np.full(150, 20.0), np.full(150, 55.0), np.full(150, 35.0)])
    results = {}
    for wheel, (a, b, q, rw) in PAPER_WHEELS.items():
        model = TransferFunction(a=a, b=b)
        d = lq_design(model, q, rw)
        law = PIPLaw(d.k, model.n, limits=ActuatorLimits(0.0, 100.0))
        y, u = closed_loop(model, law, r)
        results[wheel] = (d, y, u)
        print(f'{wheel:5s} wheel: a1 = {a[0]:+.4f}, b1 = {b[0]:.4f}, Q = diag{q}, R = {rw:g}'
              f' -> k = [{d.k[0]:.4f}, {d.k[1]:.4f}], closed-loop poles '
              f'{", ".join(f"{z.real:.4f}" for z in d.closed_loop_poles)}, settles (2 %) in '
              f'{d.metrics.settling_samples} samples')
    print('\n  k   r [rpm]   y_right   u_right   y_left    u_left')
    for k in list(range(0, 20, 2)) + list(range(20, 450, 25)) + [449]:
        yr, ur = results['right'][1][k], results['right'][2][k]
        yl, ul = results['left'][1][k], results['left'][2][k]
        print(f'{k:3d}  {r[k]:8.2f}  {yr:8.3f}  {ur:8.3f}  {yl:8.3f}  {ul:8.3f}')
    for wheel, (_, y, _) in results.items():
        print(f'{wheel} wheel steady-state error at k = 449: {r[-1] - y[-1]:.2e} rpm')
    if not args.no_plot:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        t = np.arange(r.size) * 0.05
        fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
        ax1.step(t, r, 'k--', where='post', label='reference')
        for wheel, (_, y, u) in results.items():
            ax1.plot(t, y, label=f'{wheel} wheel')
            ax2.step(t, u, where='post', label=f'{wheel} wheel')
        ax1.set_ylabel('speed [rpm]')
        ax2.set_ylabel('command [% of voltage]')
        ax2.set_xlabel('time [s]')
        ax1.legend()
        ax2.legend()
        ax1.set_title('PIP wheel-speed loops on the paper\'s models (eq. 14, gains 16)')
        fig.tight_layout()
        fig.savefig(out / 'wheel_demo.png', dpi=100)
        plt.close(fig)
        print(f'plot: {out / "wheel_demo.png"}')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run('wheel_demo', _main, argv)


if __name__ == '__main__':
    sys.exit(main())
