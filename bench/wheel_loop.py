#!/usr/bin/env python3
"""Wheel-loop timing benchmark: run with ``scripts/bench wheel_loop [--duration S]``.

Measured in one run, each against an rclpy baseline (the machine is shared
and noisy, so compare ratios within a run):

1. sampling-instant error of rover_sim's absolute-deadline loop (in its device
   process; p50, p99, max) against an rclpy timer at 20 Hz in a baseline process;
2. missed samples over the run;
3. measurement -> command latency across processes, as rover_sim's device loop
   measures it (from the sampling instant to that wheel's command reaching the
   loop; both wheels, the whole real-time phase) with the two pip_controller
   processes answering, and where it goes (device -> node, node -> controller ->
   node); the baseline is a second rover_sim, in ``/relay``, answered by two
   bare rclpy relay processes (one per wheel, like the controllers) on the same
   executor;
4. CPU per node at 20 Hz (rover_sim with its device process, both controllers)
   against the baseline timer process;
5. fast-mode samples per second of the three-process loop, process start-up
   included, against real time;
6. the floor under (3) on this host: the round trip of one Float64 between two
   bare rclpy processes (the nodes' executor), sent at 20 Hz from a plain thread as
   the I/O node does, and back to back (each ping as the last pong arrives: hot
   CPUs, the way a DDS round trip is usually quoted).

``--cpu-dma-latency-0`` holds ``/dev/cpu_dma_latency`` at 0 for the whole run (as
cyclictest does; root only), the usual real-time host tuning: idle CPUs then poll
instead of sleeping, so a wake-up costs less.  The nodes never do this themselves.

Writes ``results/bench_wheel_loop.json`` (the nodes' logs in ``results/wheel_loop_logs/``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time

import numpy as np  # noqa: E402
from _common import ROOT, cpu_seconds, write_result  # noqa: E402  (applies the network rule)

CONFIG = str(ROOT / 'config' / 'rover.yaml')
HZ = 20.0


# --- baseline processes (this file re-run with a flag) ---------------------------------
def baseline_timer(duration: float) -> None:
    """An rclpy node with a 20 Hz timer publishing one Float64; prints its lateness."""
    import rclpy
    from std_msgs.msg import Float64
    rclpy.init()
    node = rclpy.create_node('baseline_timer')
    pub = node.create_publisher(Float64, 'baseline/tick', 10)
    late = []

    def cb():
        # An rclpy timer is due at its creation time + k T.
        now = time.perf_counter()
        k = max(1, round((now - t0) * HZ))
        late.append(now - (t0 + k / HZ))
        pub.publish(Float64(data=now))

    t0 = time.perf_counter()
    node.create_timer(1.0 / HZ, cb)
    end = time.monotonic() + duration
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    lat = np.abs(np.array(late[1:])) * 1e3
    print(json.dumps({'p50_ms': float(np.percentile(lat, 50)), 'p99_ms': float(np.percentile(lat, 99)),
                      'max_ms': float(lat.max()), 'n': int(lat.size)}))
    node.destroy_node()
    rclpy.shutdown()


def baseline_relay(side: str) -> None:
    """A bare rclpy relay on the nodes' executor: one wheel's stamped speed in, a 0 command
    out with the sample's stamp (the same messages as the controllers')."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    from pip_rover_common.ros_util import make_executor
    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'{side}_relay', namespace='/relay')
    pub = node.create_publisher(JointState, f'wheel/{side}/command', 10)

    def answer(msg: JointState) -> None:
        pub.publish(JointState(header=msg.header, name=msg.name, effort=[0.0]))
    node.create_subscription(JointState, f'wheel/{side}/speed', answer, 10)
    ex = make_executor()
    ex.add_node(node)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    while not stop.is_set():
        ex.spin_once(timeout_sec=0.1)
    rclpy.shutdown()


def baseline_pingpong(role: str, samples: int) -> None:
    """The DDS round-trip floor: ``pong`` answers each ping; ``ping`` prints the figures."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64

    from pip_rover_common.ros_util import make_executor
    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'floor_{role}', namespace='/floor')
    ex = make_executor()
    ex.add_node(node)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    if role == 'pong':
        pub = node.create_publisher(Float64, 'pong', 10)
        node.create_subscription(Float64, 'ping', pub.publish, 10)
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.1)
        rclpy.shutdown()
        return
    pub = node.create_publisher(Float64, 'ping', 10)
    trips: list[float] = []
    back_to_back = threading.Event()

    def on_pong(msg: Float64) -> None:
        trips.append(time.perf_counter() - msg.data)
        if back_to_back.is_set() and len(trips) < 2 * samples:
            pub.publish(Float64(data=time.perf_counter()))
    node.create_subscription(Float64, 'pong', on_pong, 10)
    while pub.get_subscription_count() == 0 or node.count_publishers('pong') == 0:
        ex.spin_once(timeout_sec=0.1)
    time.sleep(1.0)                                    # matched both ways

    def at_20_hz() -> None:
        t0 = time.perf_counter() + 0.1
        for k in range(samples):
            time.sleep(max(0.0, t0 + k / HZ - time.perf_counter()))
            pub.publish(Float64(data=time.perf_counter()))
    sender = threading.Thread(target=at_20_hz, daemon=True)
    sender.start()
    while sender.is_alive():
        ex.spin_once(timeout_sec=0.1)
    end = time.monotonic() + 0.5                       # the last pongs
    while len(trips) < samples and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    slow = np.array(trips[10:samples]) * 1e3
    del trips[:]
    back_to_back.set()
    pub.publish(Float64(data=time.perf_counter()))
    end = time.monotonic() + 60
    while len(trips) < 2 * samples and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.1)
    hot = np.array(trips[10:]) * 1e3
    fig = lambda a: {'p50': float(np.percentile(a, 50)), 'p99': float(np.percentile(a, 99)),  # noqa: E731
                     'max': float(a.max()), 'n': int(a.size)}
    print(json.dumps({'at_20_hz': fig(slow), 'back_to_back': fig(hot)}))
    rclpy.shutdown()


def hold_cpu_dma_latency_0() -> int:
    """Hold /dev/cpu_dma_latency at 0 while the returned descriptor stays open."""
    import struct
    try:
        fd = os.open('/dev/cpu_dma_latency', os.O_WRONLY)
        os.write(fd, struct.pack('i', 0))
    except OSError as exc:
        raise SystemExit(f'bench: error: cannot hold /dev/cpu_dma_latency at 0 ({exc.strerror}); '
                         f'run as root or drop --cpu-dma-latency-0') from None
    return fd


# --- the benchmark -----------------------------------------------------------------
def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=60.0, help='real-time phase in s (default 60)')
    ap.add_argument('--fast-samples', type=int, default=2000, help='fast-mode run length')
    ap.add_argument('--baseline-timer', type=float, help=argparse.SUPPRESS)
    ap.add_argument('--floor-samples', type=int, default=600,
                    help='DDS round trips measured at 20 Hz and back to back (default 600)')
    ap.add_argument('--thread-priority', type=int,
                    help="rover_sim's device-loop SCHED_FIFO priority (default: the node's, 50)")
    ap.add_argument('--cpu-dma-latency-0', action='store_true',
                    help='hold /dev/cpu_dma_latency at 0 for the run (real-time host tuning)')
    ap.add_argument('--baseline-relay', choices=('left', 'right'), help=argparse.SUPPRESS)
    ap.add_argument('--baseline-pingpong', choices=('ping', 'pong'), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.baseline_pingpong:
        baseline_pingpong(args.baseline_pingpong, args.floor_samples)
        return 0
    if args.baseline_timer:
        baseline_timer(args.baseline_timer)
        return 0
    if args.baseline_relay:
        baseline_relay(args.baseline_relay)
        return 0

    import subprocess

    import rclpy
    from pip_rover_interfaces.msg import IOStatistics
    from rosgraph_msgs.msg import Clock

    from pip_rover_common.msgs import io_figures
    from pip_rover_common.procs import spawn
    from pip_rover_common.ros_util import make_executor

    result: dict = {'duration_s': args.duration, 'host_cores': os.cpu_count(),
                    'cpu_dma_latency_0': args.cpu_dma_latency_0,
                    'thread_priority': args.thread_priority}
    if args.cpu_dma_latency_0:
        dma_fd = hold_cpu_dma_latency_0()           # noqa: F841 - held open until exit
    params = ['--params-file', CONFIG]
    sim_params = [] if args.thread_priority is None else ['-p', f'thread_priority:={args.thread_priority}']
    print(f'bench: real-time phase, {args.duration:g} s (ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]})',
          flush=True)
    logs = ROOT / 'results' / 'wheel_loop_logs'        # the nodes' own warnings (overruns)
    logs.mkdir(parents=True, exist_ok=True)
    procs = {name: spawn(pkg, exe, [*remap, *params], log_path=logs / f'{name}.log')
             for name, pkg, exe, remap in [
                 ('rover_sim', 'pip_rover_sim', 'rover_sim', sim_params),
                 ('left_pip', 'pip_rover_control', 'pip_controller', ['-r', '__node:=left_pip']),
                 ('right_pip', 'pip_rover_control', 'pip_controller', ['-r', '__node:=right_pip']),
                 ('relay_sim', 'pip_rover_sim', 'rover_sim', ['-r', '__ns:=/relay', *sim_params])]}
    relays = [subprocess.Popen([sys.executable, __file__, '--baseline-relay', side])
              for side in ('left', 'right')]
    timer = subprocess.Popen([sys.executable, __file__, '--baseline-timer', str(args.duration)],
                             stdout=subprocess.PIPE, text=True)
    rclpy.init()
    node = rclpy.create_node('bench')
    ex = make_executor()
    ex.add_node(node)
    spinning = threading.Event()
    spinning.set()

    def spin() -> None:
        while spinning.is_set():
            ex.spin_once(timeout_sec=0.05)

    spin_thread = threading.Thread(target=spin, daemon=True)
    spin_thread.start()
    diag: dict[str, dict[str, float]] = {'sim': {}, 'relay': {}}   # the I/O loops' figures

    def on_diag(which: str, msg) -> None:
        diag[which].update(io_figures(msg))

    node.create_subscription(IOStatistics, '/io/statistics', lambda m: on_diag('sim', m), 10)
    node.create_subscription(IOStatistics, '/relay/io/statistics', lambda m: on_diag('relay', m), 10)
    progress_every = max(10.0, args.duration / 10)
    try:
        time.sleep(3.0)                                   # discovery and start-up
        cpu0 = {n: cpu_seconds(p.pid) for n, p in {**procs, 'baseline_timer': timer}.items()}
        t0 = time.monotonic()
        while (left := args.duration - (time.monotonic() - t0) - 1.5) > 0:
            time.sleep(min(left, progress_every))
            d = diag['sim']
            if d:
                print(f'bench: {time.monotonic() - t0:5.0f} s, {d["samples"]} samples, latency p99 '
                      f'{float(d["command_latency_p99_ms"]):.2f} ms, max '
                      f'{float(d["command_latency_max_ms"]):.1f} ms', flush=True)
        wall = time.monotonic() - t0
        cpu = {n: 100.0 * (cpu_seconds(p.pid) - cpu0[n]) / wall
               for n, p in {**procs, 'baseline_timer': timer}.items()}
        out, _ = timer.communicate(timeout=60)
        base = json.loads(out.strip().splitlines()[-1])
        time.sleep(1.2)                                   # one more diagnostics message
        sim, rel = diag['sim'], diag['relay']
        stat = lambda d, key: {q: float(d[f'{key}_{q}_ms']) for q in ('p50', 'p99', 'max')}  # noqa: E731
        result['sampling_instant_error_ms'] = {
            'rover_sim_deadline_loop': stat(sim, 'sampling_lateness'),
            'rclpy_timer_baseline': {'p50': base['p50_ms'], 'p99': base['p99_ms'], 'max': base['max_ms']},
        }
        result['missed_samples'] = {'rover_sim': int(sim['missed_samples']),
                                    'samples': int(sim['samples'])}
        unanswered = lambda d: sum(int(d[f'{s}_unanswered_samples']) for s in ('left', 'right'))  # noqa: E731
        result['measurement_to_command_latency_ms'] = {
            'pip_controllers': {**stat(sim, 'command_latency'), 'unanswered': unanswered(sim)},
            'rclpy_relay_baseline': {**stat(rel, 'command_latency'), 'unanswered': unanswered(rel)},
            'samples_per_wheel': int(sim['samples']),
        }
        # Where it goes: the device process -> node hop, and the node's own publish ->
        # command round trip through the controllers (the rest is node -> device).
        segments = lambda d: {  # noqa: E731
            seg: {q: float(d[f'{seg}_{q}_ms']) for q in ('p50', 'p99')}
            for seg in ('relay_delay', 'node_round_trip')}
        result['latency_breakdown_ms'] = {'pip_controllers': segments(sim),
                                          'rclpy_relay_baseline': segments(rel)}
        result['cpu_percent_of_one_core'] = {n: round(c, 2) for n, c in cpu.items() if n != 'relay_sim'}
    finally:
        for p in [*procs.values(), *relays]:
            p.send_signal(signal.SIGTERM)
        for p in [*procs.values(), *relays]:
            p.wait(timeout=10)

    print(f'bench: DDS round-trip floor, {args.floor_samples} at 20 Hz and back to back',
          flush=True)
    pong = subprocess.Popen([sys.executable, __file__, '--baseline-pingpong', 'pong'])
    try:
        ping = subprocess.run([sys.executable, __file__, '--baseline-pingpong', 'ping',
                               '--floor-samples', str(args.floor_samples)],
                              capture_output=True, text=True, timeout=args.floor_samples / HZ + 120)
        result['dds_round_trip_floor_ms'] = json.loads(ping.stdout.strip().splitlines()[-1])
    finally:
        pong.send_signal(signal.SIGTERM)
        pong.wait(timeout=10)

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
    spinning.clear()
    spin_thread.join()
    ex.shutdown()
    node.destroy_node()
    rclpy.shutdown()
    write_result('wheel_loop', result)
    return 0


if __name__ == '__main__':
    sys.exit(main())
