#!/usr/bin/env python3
"""Mission wall-time benchmark: run with ``scripts/bench mission [--runs N]``.

Runs the ~20 m obstacle mission in fast mode N times (both configurations),
process start-up included, and reports wall time and real-time factor (sim
time over wall time, the ratio that does not depend on how loaded the shared
machine is at the time), and each configuration's mission figures (final
errors in ground truth, clearance; the lock step makes them the same every
run).  Writes results/bench_mission.json.
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np  # noqa: E402
from _common import ROOT, write_result  # noqa: E402  (applies the network rule)

from pip_rover_common.procs import executable_path  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=3)
    args = ap.parse_args()
    exe = str(executable_path('pip_rover_sim', 'mission'))
    result = {}
    for name in ('rover.yaml', 'rover_matched.yaml'):
        walls, rtf, outcome = [], [], {}
        for i in range(args.runs):
            with tempfile.TemporaryDirectory() as out:
                t = time.monotonic()
                subprocess.run([exe, '--config', str(ROOT / 'config' / name), '--out', out],
                               check=True, stdout=subprocess.DEVNULL)
                walls.append(time.monotonic() - t)
                s = json.loads((Path(out) / 'summary.json').read_text())
                rtf.append(s['real_time_factor'])
                outcome = {k: s[k] for k in ('true_final_position_error_m',
                                             'true_final_heading_error_deg',
                                             'min_obstacle_clearance_m', 'ended',
                                             'lock_step_timeouts')}
            print(f'bench: {name} run {i + 1}: {walls[-1]:.1f} s wall, real-time factor {rtf[-1]:.1f}',
                  flush=True)
        result[name] = {'wall_s_median': float(np.median(walls)), 'wall_s_max': float(max(walls)),
                        'real_time_factor_median': float(np.median(rtf)), 'runs': args.runs,
                        'last_run': outcome}
    write_result('mission', result)
    return 0


if __name__ == '__main__':
    sys.exit(main())
