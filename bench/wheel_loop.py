#!/usr/bin/env python3
"""Wheel-loop timing benchmark: run with ``scripts/bench wheel_loop [--duration S]``.

Measured in one run, each against an rclpy baseline (the machine is shared
and noisy, so compare ratios within a run):

1. sampling-instant error of rover_sim's absolute-deadline loop (p50, p99,
   max) against an rclpy timer at 20 Hz in a baseline process;
2. missed samples over the run;
3. measurement -> command latency across processes: this process publishes
   speed samples like an I/O node, a pip_controller process answers; the
   baseline is a bare rclpy relay process;
4. CPU per node at 20 Hz (rover_sim and both controllers) against the
   baseline timer process;
5. fast-mode samples per second of the three-process loop, process start-up
   included, against real time.

Writes ``results/bench_wheel_loop.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np  # noqa: E402
from _common import ROOT, write_result  # noqa: E402  (applies the network rule)

CONFIG = str(ROOT / 'config' / 'rover.yaml')
HZ = 20.0


def cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


# --- baseline processes (this file re-run with a flag) ---------------------------------
def baseline_timer(duration: float) -> None:
    """An rclpy node with a 20 Hz timer publishing one Float64; prints its lateness."""
    import rclpy
    from std_msgs.msg import Float64
    rclpy.init()
    node = rclpy.create_node('baseline_timer')
    pub = node.create_publisher(Float64, 'baseline/tick', 10)
    late = []
    t0 = [None]

    def cb():
        now = time.perf_counter()
        if t0[0] is None:
            t0[0] = now
        k = round((now - t0[0]) * HZ)
        late.append(now - (t0[0] + k / HZ))
        pub.publish(Float64(data=now))

    node.create_timer(1.0 / HZ, cb)
    end = time.monotonic() + duration
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    lat = np.abs(np.array(late[1:])) * 1e3
    print(json.dumps({'p50_ms': float(np.percentile(lat, 50)), 'p99_ms': float(np.percentile(lat, 99)),
                      'max_ms': float(lat.max()), 'n': int(lat.size)}))
    node.destroy_node()
    rclpy.shutdown()


def baseline_relay() -> None:
    """A bare rclpy relay: wheel/left/speed in, wheel/left/command out."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64
    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('relay', namespace='/relay')
    pub = node.create_publisher(Float64, 'wheel/left/command', 10)
    node.create_subscription(Float64, 'wheel/left/speed', lambda m: pub.publish(Float64(data=0.0)), 10)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    while not stop.is_set():
        rclpy.spin_once(node, timeout_sec=0.1)
    rclpy.shutdown()


# --- the benchmark -----------------------------------------------------------------
def latency_probe(node, ns: str, samples: int) -> np.ndarray:
    """Publish ``ns``/wheel/left/speed at 20 Hz on absolute deadlines; time the command back."""
    from std_msgs.msg import Float64

    from pip_rover_hw.io_core import DeadlineLoop
    pub = node.create_publisher(Float64, f'{ns}/wheel/left/speed', 10)
    arrived = threading.Event()
    stamp = {}
    node.create_subscription(Float64, f'{ns}/wheel/left/command',
                             lambda m: (stamp.__setitem__('t', time.perf_counter()), arrived.set()), 10)
    out = []
    loop = DeadlineLoop(1.0 / HZ)
    loop.start()
    for k in range(samples + 20):
        loop.wait()
        arrived.clear()
        t = time.perf_counter()
        pub.publish(Float64(data=1.0))
        if arrived.wait(timeout=0.04) and k >= 20:        # the first second warms up
            out.append(stamp['t'] - t)
    return np.array(out) * 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=60.0, help='real-time phase in s (default 60)')
    ap.add_argument('--fast-samples', type=int, default=2000, help='fast-mode run length')
    ap.add_argument('--baseline-timer', type=float, help=argparse.SUPPRESS)
    ap.add_argument('--baseline-relay', action='store_true', help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.baseline_timer:
        baseline_timer(args.baseline_timer)
        return 0
    if args.baseline_relay:
        baseline_relay()
        return 0

    import subprocess

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    from pip_rover_control.procs import spawn

    result: dict = {'duration_s': args.duration, 'host_cores': os.cpu_count()}
    params = ['--params-file', CONFIG]
    print(f'bench: real-time phase, {args.duration:g} s (ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]})',
          flush=True)
    procs = {
        'rover_sim': spawn('pip_rover_sim', 'rover_sim', params),
        'left_pip': spawn('pip_rover_control', 'pip_controller', ['-r', '__node:=left_pip', *params]),
        'right_pip': spawn('pip_rover_control', 'pip_controller', ['-r', '__node:=right_pip', *params]),
        'lat_pip': spawn('pip_rover_control', 'pip_controller',
                         ['-r', '__node:=left_pip', '-r', '__ns:=/lat', *params]),
    }
    relay = subprocess.Popen([sys.executable, __file__, '--baseline-relay'])
    timer = subprocess.Popen([sys.executable, __file__, '--baseline-timer', str(args.duration)],
                             stdout=subprocess.PIPE, text=True)
    rclpy.init()
    node = rclpy.create_node('bench')
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    diag = {}

    def on_diag(msg):
        for st in msg.status:
            if st.name.startswith('rover_sim'):
                diag.update({kv.key: kv.value for kv in st.values})

    node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 10)
    try:
        time.sleep(3.0)                                   # discovery and start-up
        cpu0 = {n: cpu_seconds(p.pid) for n, p in {**procs, 'baseline_timer': timer}.items()}
        t0 = time.monotonic()
        n_lat = int(min(args.duration / 2, 30) * HZ)
        lat_ctrl = latency_probe(node, '/lat', n_lat)
        lat_relay = latency_probe(node, '/relay', n_lat)
        time.sleep(max(0.0, args.duration - (time.monotonic() - t0) - 1.5))
        wall = time.monotonic() - t0
        cpu = {n: 100.0 * (cpu_seconds(p.pid) - cpu0[n]) / wall
               for n, p in {**procs, 'baseline_timer': timer}.items()}
        out, _ = timer.communicate(timeout=60)
        base = json.loads(out.strip().splitlines()[-1])
        time.sleep(1.2)                                   # one more diagnostics message
        result['sampling_instant_error_ms'] = {
            'rover_sim_deadline_loop': {'p50': float(diag['sampling_lateness_p50_ms']),
                                        'p99': float(diag['sampling_lateness_p99_ms']),
                                        'max': float(diag['sampling_lateness_max_ms'])},
            'rclpy_timer_baseline': {'p50': base['p50_ms'], 'p99': base['p99_ms'], 'max': base['max_ms']},
        }
        result['missed_samples'] = {'rover_sim': int(diag['missed_samples']),
                                    'samples': int(diag['samples'])}
        pct = lambda a: {'p50': float(np.percentile(a, 50)), 'p99': float(np.percentile(a, 99)),  # noqa: E731
                         'max': float(a.max()), 'n': int(a.size)}
        result['measurement_to_command_latency_ms'] = {'pip_controller': pct(lat_ctrl),
                                                       'rclpy_relay_baseline': pct(lat_relay)}
        result['cpu_percent_of_one_core'] = {n: round(c, 2) for n, c in cpu.items() if n != 'lat_pip'}
    finally:
        for p in [*procs.values(), relay]:
            p.send_signal(signal.SIGTERM)
        for p in [*procs.values(), relay]:
            p.wait(timeout=10)

    print(f'bench: fast-mode phase, {args.fast_samples} samples', flush=True)
    ticks = []
    node.create_subscription(Clock, '/clock', lambda m: ticks.append(time.monotonic()), 10)
    fast_params = [*params, '-p', 'fast:=true', '-r', '__ns:=/fast']
    t_start = time.monotonic()
    fast = [spawn('pip_rover_sim', 'rover_sim', fast_params),
            spawn('pip_rover_control', 'pip_controller', ['-r', '__node:=left_pip', *fast_params[:2],
                                                          '-r', '__ns:=/fast']),
            spawn('pip_rover_control', 'pip_controller', ['-r', '__node:=right_pip', *fast_params[:2],
                                                          '-r', '__ns:=/fast'])]
    try:
        end = time.monotonic() + 120
        while len(ticks) < args.fast_samples and time.monotonic() < end:
            time.sleep(0.05)
        total = time.monotonic() - t_start
        n = len(ticks)
        steady = (n - 100) / (ticks[-1] - ticks[100]) if n > 200 else float('nan')
        result['fast_mode'] = {'samples': n, 'wall_s_with_startup': round(total, 3),
                               'samples_per_s_with_startup': round(n / total, 1),
                               'samples_per_s_steady': round(steady, 1),
                               'x_real_time_steady': round(steady / HZ, 1)}
    finally:
        for p in fast:
            p.send_signal(signal.SIGTERM)
        for p in fast:
            p.wait(timeout=10)
    ex.shutdown()
    node.destroy_node()
    rclpy.shutdown()
    write_result('wheel_loop', result)
    return 0


if __name__ == '__main__':
    sys.exit(main())
