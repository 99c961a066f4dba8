#!/usr/bin/env python3
"""The long fuzzing profile: ``scripts/bench fuzz [PYTEST ARGS]``.

Runs ``test/test_fuzz.py`` with ``HYPOTHESIS_PROFILE=long`` (20 times the examples of
the suite's default profile, not derandomized: each run draws new cases) and writes
``results/bench_fuzz.json`` with the outcome and the time per property.
"""

import os
import re
import subprocess
import sys
import time

from _common import ROOT, write_result  # (applies the network rule)


def main() -> int:
    env = dict(os.environ, HYPOTHESIS_PROFILE='long')
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, '-m', 'pytest', str(ROOT / 'test' / 'test_fuzz.py'),
                          '-q', '-p', 'no:cacheprovider', '--durations=0', *sys.argv[1:]],
                         cwd=ROOT, env=env, text=True, capture_output=True)
    print(out.stdout[-6000:], out.stderr[-2000:], sep='\n')
    times = {m.group(2): float(m.group(1)) for m in
             re.finditer(r'^([\d.]+)s call\s+test/test_fuzz.py::(\S+)', out.stdout, re.M)}
    write_result('fuzz', {'profile': 'long', 'passed': out.returncode == 0,
                          'wall_s': round(time.monotonic() - t0, 1), 'seconds_per_property': times})
    return out.returncode


if __name__ == '__main__':
    sys.exit(main())
