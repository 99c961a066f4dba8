#!/usr/bin/env python3
"""Identification benchmark: run with ``scripts/bench identification``.

SRIV on 10 000 samples of a second-order model, and a 27-structure search
(n, nb, delay in 1..3) on the same data, each against ordinary least squares
on the same data in the same run (the machine is shared: compare ratios).
Writes results/bench_identification.json.
"""

import sys
import time
import tracemalloc

import numpy as np  # noqa: E402
import scipy.signal  # noqa: E402
from _common import write_result  # noqa: E402  (applies the network rule)

from pip_rover_control.ident import Structure, least_squares, search, sriv  # noqa: E402


def best_of(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times), float(np.median(times))


def main() -> int:
    rng = np.random.default_rng(0)
    bits, _ = scipy.signal.max_len_seq(12)                  # 4095 bits
    u = np.repeat(bits * 2.0 - 1.0, 3)[:10000]
    y = scipy.signal.lfilter([0, 0, 0.5, 0.3], [1, -1.5, 0.7], u)
    y += rng.normal(0, 0.1 * y.std(), y.size)
    s = Structure(2, 2, 2)
    print(f'bench: {u.size} samples, structure {s}', flush=True)
    ls = best_of(lambda: least_squares(u, y, s), 20)
    sr = best_of(lambda: sriv(u, y, s), 20)
    est = sriv(u, y, s)
    print('bench: 27-structure search ...', flush=True)
    se = best_of(lambda: search(u, y, range(1, 4), range(1, 4), range(1, 4)), 3)
    tracemalloc.start()
    sriv(u, y, s)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    result = {
        'samples': int(u.size),
        'least_squares_ms': {'best': 1e3 * ls[0], 'median': 1e3 * ls[1]},
        'sriv_ms': {'best': 1e3 * sr[0], 'median': 1e3 * sr[1], 'iterations': est.iterations},
        'sriv_over_ls': sr[0] / ls[0],
        'search_27_structures_ms': {'best': 1e3 * se[0], 'median': 1e3 * se[1]},
        'search_over_ls': se[0] / ls[0],
        'sriv_peak_python_memory_mib': peak / 2 ** 20,
    }
    write_result('identification', result)
    return 0


if __name__ == '__main__':
    sys.exit(main())
