"""Monte Carlo over the true plant: the spec, the draws and the statistics (numpy, no rclpy).

A perturbation spec maps node -> parameter -> distribution, as YAML::

    rover_sim:
      left.gain_mismatch: {uniform: [0.9, 1.1]}      # low, high
      right.pole_mismatch: {normal: [1.0, 0.05]}     # mean, standard deviation
      tach_noise_std_rad_s: {values: [0.0, 0.05, 0.1]}
    path_planner:
      obstacle.y: {uniform: [-0.5, 0.5]}

Run ``i`` of a study with seed ``s`` draws from ``numpy.random.default_rng([s, i])``,
the parameters in the spec's order, so any run can be drawn again alone.  A normal
draw outside the parameter's range is drawn again (a normal truncated to the range);
an integer parameter takes ``values``, or ``uniform`` over the integers from low to
high.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

KINDS = ('uniform', 'normal', 'values')


@dataclass(frozen=True)
class Allowed:
    """A parameter a spec may draw: its type (from its default) and its declared range."""

    default: Any
    range: tuple[float, float] | None

    @property
    def integer(self) -> bool:
        return isinstance(self.default, int) and not isinstance(self.default, bool)


@dataclass(frozen=True)
class Distribution:
    node: str
    name: str
    kind: str
    args: tuple
    allowed: Allowed

    @property
    def key(self) -> str:
        return f'{self.node}:{self.name}'

    def draw(self, rng: np.random.Generator) -> float | int:
        lo, hi = self.allowed.range or (-math.inf, math.inf)
        if self.kind == 'values':
            value = self.args[int(rng.integers(len(self.args)))]
        elif self.kind == 'uniform':
            value = (int(rng.integers(self.args[0], self.args[1] + 1)) if self.allowed.integer
                     else float(rng.uniform(*self.args)))
        else:
            for _ in range(1000):                    # truncated to the parameter's range
                value = float(rng.normal(*self.args))
                if lo <= value <= hi:
                    break
            else:
                raise ValueError(f'{self.key}: normal {list(self.args)} gave nothing within the '
                                 f'parameter\'s range [{lo:g}, {hi:g}] in 1000 draws')
        return int(value) if self.allowed.integer else float(value)


@dataclass(frozen=True)
class PerturbSpec:
    items: tuple[Distribution, ...]

    @classmethod
    def from_mapping(cls, data: Any, allowed: Mapping[str, Mapping[str, Allowed]],
                     source: str = 'the spec') -> PerturbSpec:
        """Check ``data`` (node -> name -> {kind: args}) against ``allowed``; ValueError
        (one line, naming the entry) for anything that cannot be drawn."""
        if not isinstance(data, dict) or not data:
            raise ValueError(f'{source} must map node names ({", ".join(allowed)}) to parameters')
        items = []
        for node, params in data.items():
            if node not in allowed:
                raise ValueError(f'{source}: unknown node {node!r} (one of {", ".join(allowed)})')
            if not isinstance(params, dict) or not params:
                raise ValueError(f'{source}: {node} must map parameter names to distributions')
            for name, dist in params.items():
                items.append(_distribution(node, str(name), dist, allowed[node], source))
        return cls(tuple(items))

    def draw(self, seed: int, run: int) -> dict[str, dict[str, float | int]]:
        """Run ``run``'s values, node -> name -> value."""
        rng = np.random.default_rng([int(seed), int(run)])
        out: dict[str, dict[str, float | int]] = {}
        for d in self.items:
            out.setdefault(d.node, {})[d.name] = d.draw(rng)
        return out

    @property
    def keys(self) -> list[str]:
        return [d.key for d in self.items]


def _distribution(node: str, name: str, dist: Any, allowed: Mapping[str, Allowed],
                  source: str) -> Distribution:
    where = f'{source}: {node} {name}'
    if name not in allowed:
        raise ValueError(f'{where}: not a parameter a study can draw (one of '
                         f'{", ".join(sorted(allowed))})')
    info = allowed[name]
    if not isinstance(dist, dict) or len(dist) != 1 or next(iter(dist)) not in KINDS:
        raise ValueError(f'{where}: expected one of {{uniform: [low, high]}}, '
                         '{normal: [mean, std]}, {values: [v1, v2, ...]}')
    kind, args = next(iter(dist.items()))
    if not isinstance(args, list) or not args:
        raise ValueError(f'{where}: {kind} needs a list of numbers')
    numbers = []
    for a in args:
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not math.isfinite(a):
            raise ValueError(f'{where}: {kind} {args}: {a!r} is not a finite number')
        numbers.append(a)
    lo, hi = info.range or (-math.inf, math.inf)
    if kind == 'values':
        if info.integer and any(not isinstance(a, int) for a in numbers):
            raise ValueError(f'{where}: values {args}: the parameter is an integer')
        outside = [a for a in numbers if not lo <= a <= hi]
    else:
        if len(numbers) != 2:
            raise ValueError(f'{where}: {kind} needs exactly two numbers, found {len(numbers)}')
        a, b = numbers
        if kind == 'uniform':
            if not a <= b:
                raise ValueError(f'{where}: uniform [{a:g}, {b:g}]: low must not exceed high')
            if info.integer and not (float(a).is_integer() and float(b).is_integer()):
                raise ValueError(f'{where}: uniform {args}: the parameter is an integer')
            outside = [x for x in (a, b) if not lo <= x <= hi]
        else:
            if info.integer:
                raise ValueError(f'{where}: normal: the parameter is an integer (use values or '
                                 'uniform)')
            if not b > 0:
                raise ValueError(f'{where}: normal [{a:g}, {b:g}]: the standard deviation must be '
                                 '> 0')
            outside = [a] if not lo <= a <= hi else []
    if outside:
        raise ValueError(f'{where}: {kind} {args} goes outside the parameter\'s range '
                         f'[{lo:g}, {hi:g}]')
    if not info.integer:
        numbers = [float(x) for x in numbers]
    return Distribution(node, name, kind, tuple(numbers), info)


@dataclass(frozen=True)
class Tolerances:
    """What a run must achieve, in ground truth, to pass."""

    position_m: float = 0.05
    heading_deg: float = 0.5
    clearance_m: float = 0.3

    def judge(self, summary: Mapping[str, Any]) -> dict[str, bool]:
        clear = summary['min_obstacle_clearance_m']
        return {'position': summary['true_final_position_error_m'] <= self.position_m,
                'heading': summary['true_final_heading_error_deg'] <= self.heading_deg,
                'clearance': clear is None or clear >= self.clearance_m,
                'finished': summary['ended'] == 'at rest' and not summary['stop_reason']}


def flatten(summary: Mapping[str, Any]) -> dict[str, Any]:
    """A summary with its per-wheel dicts as ``key.left`` / ``key.right``."""
    out: dict[str, Any] = {}
    for k, v in summary.items():
        if isinstance(v, dict):
            out.update({f'{k}.{s}': x for s, x in v.items()})
        else:
            out[k] = v
    return out


def statistics(rows: Sequence[Mapping[str, Any]], tol: Tolerances, figures: Sequence[str],
               worst: int = 5) -> dict[str, Any]:
    """Pass rates (overall and per criterion) of the runs that ran, percentiles of each
    figure, and the worst runs by final position error with their seeds and draws."""
    ran = [r for r in rows if r['outcome'] in ('pass', 'fail')]
    n = len(ran)
    rates = {c: (sum(bool(r[f'ok_{c}']) for r in ran) / n if n else None)
             for c in ('position', 'heading', 'clearance', 'finished')}
    pct = {}
    for f in figures:
        vals = np.array([r[f] for r in ran if isinstance(r.get(f), (int, float))
                         and not isinstance(r.get(f), bool) and math.isfinite(r[f])], dtype=float)
        pct[f] = ({f'p{p}': float(np.percentile(vals, p)) for p in (5, 50, 95)}
                  | {'max': float(vals.max()), 'min': float(vals.min())}) if vals.size else None
    order = sorted(ran, key=lambda r: -r['true_final_position_error_m'])[:worst]
    return {
        'runs': len(rows), 'ran': n,
        'errors': sum(r['outcome'] == 'error' for r in rows),
        'unstable_plant': sum(r['outcome'] == 'unstable plant' for r in rows),
        'pass_rate': (sum(r['outcome'] == 'pass' for r in ran) / n) if n else None,
        'pass_rate_by_criterion': rates,
        'tolerances': {'position_m': tol.position_m, 'heading_deg': tol.heading_deg,
                       'clearance_m': tol.clearance_m,
                       'finished': 'ended at rest, without stopping short of the goal'},
        'percentiles': pct,
        'worst': [{'run': r['run'], 'seed': r['seed'],
                   'true_final_position_error_m': r['true_final_position_error_m'],
                   'true_final_heading_error_deg': r['true_final_heading_error_deg'],
                   'draw': {k: r[k] for k in r if ':' in k}} for r in order],
    }
