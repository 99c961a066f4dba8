"""``track_design``: the pose loop's gains for a pair of wheel designs, and its cascade check.

Reads a params file (the one every node is started with), designs both wheels'
PIP loops as their controllers would, and prints what ``path_planner`` would
track with: the slower loop, the equalising prefilter, the bandwidth, Kanayama's
gains and the cascade's spectral radius.  The tracking specification comes from
the planner's section, or from the options::

    track_design --config config/rover.yaml
    track_design --config config/rover.yaml --bandwidth 0.3 --damping 0.8 --json

An unstable specification is one line on stderr and exit code 2, as the
planner would refuse it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Sequence

import yaml

from pip_rover_common.cli import OneLineParser, run
from pip_rover_common.fileio import node_parameters


def build_parser() -> OneLineParser:
    p = OneLineParser(prog='track_design', description=__doc__.splitlines()[0])
    p.add_argument('--config', default='config/rover.yaml', help='the params file of every node')
    p.add_argument('--left', default='left_pip', help='the left controller\'s node name')
    p.add_argument('--right', default='right_pip', help='the right controller\'s node name')
    p.add_argument('--bandwidth', type=float, default=None, metavar='RAD_S',
                   help='tracking.bandwidth_rad_s (default: the planner\'s, 0 = auto)')
    p.add_argument('--damping', type=float, default=None, help='tracking.damping')
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    return p


def _values(spec, data: dict, node: str, **over) -> dict:
    values = {p.name: p.default for p in spec}
    values.update(node_parameters(data, node))
    values.update({k: v for k, v in over.items() if v is not None})
    return values


def _main(argv: Sequence[str] | None) -> int:
    from pip_rover_control.controller_node import PARAMETERS as CONTROLLER
    from pip_rover_control.controller_node import config_from_parameters as controller_config
    from pip_rover_control.tdc import closed_loop_tf
    from pip_rover_control.wheel import check_design

    from .cascade import design_tracking
    from .planner_node import PARAMETERS as PLANNER
    from .planner_node import config_from_parameters as planner_config
    from .planner_node import tracking_from_parameters
    from .wheel_loops import WheelLoop

    args = build_parser().parse_args(argv)
    path = Path(args.config)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except OSError as exc:
        raise ValueError(f'cannot read {path}: {exc.strerror}') from exc
    loops, designs = {}, {}
    for side, node in (('left', args.left), ('right', args.right)):
        config = controller_config(_values(CONTROLLER, data, node, wheel=side))
        designs[side] = d = check_design(config)
        loops[side] = WheelLoop(*closed_loop_tf(d), d.model.sample_time_s)
    values = _values(PLANNER, data, 'path_planner')
    if args.bandwidth is not None:
        values['tracking.bandwidth_rad_s'] = args.bandwidth
    if args.damping is not None:
        values['tracking.damping'] = args.damping
    planning, _, _ = planner_config(values)
    design = design_tracking(loops, tracking_from_parameters(values), planning.cruise_speed_m_s)
    g = design.gains
    out = {'slow_wheel': design.slow,
           'settling_samples': {s: designs[s].metrics.settling_samples for s in loops},
           'loop_bandwidth_rad_s': {s: loops[s].bandwidth_rad_s() for s in loops},
           'prefilter': {s: {'num': n.tolist(), 'den': dd.tolist()}
                         for s, (n, dd) in design.prefilters.items()},
           'bandwidth_rad_s': design.bandwidth_rad_s, 'k_x': g.k_x, 'k_y': g.k_y,
           'k_theta': g.k_theta, 'cruise_speed_m_s': planning.cruise_speed_m_s,
           'spectral_radius': design.spectral_radius}
    if args.json:
        print(json.dumps(out))
        return 0
    fast = 'left' if design.slow == 'right' else 'right'
    print(f'wheel loops  left settles in {out["settling_samples"]["left"]} samples '
          f'(bandwidth {out["loop_bandwidth_rad_s"]["left"]:.3f} rad/s), right in '
          f'{out["settling_samples"]["right"]} ({out["loop_bandwidth_rad_s"]["right"]:.3f} rad/s)')
    n, d = design.prefilters[fast]
    print(f'prefilter    the {fast} reference through G_{design.slow}/G_{fast}: num '
          f'{[round(float(x), 6) for x in n]}, den {[round(float(x), 6) for x in d]}')
    print(f'tracking     bandwidth {design.bandwidth_rad_s:.4g} rad/s at {planning.cruise_speed_m_s:g} '
          f'm/s: k_x {g.k_x:.4g} 1/s, k_y {g.k_y:.4g} 1/m^2, k_theta {g.k_theta:.4g} 1/m')
    print(f'cascade      stable with the wheel loops and one sample of pose latency: spectral '
          f'radius {design.spectral_radius:.6f} (< 1)')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run('track_design', _main, argv)


if __name__ == '__main__':
    sys.exit(main())
