#!/usr/bin/env python3
"""Soak benchmark: the real-time graph for a long run, ``scripts/bench soak [--duration S]``.

rover_sim (real time, 20 Hz), both pip_controllers, odometry and path_planner
run as the mission runs them, and the planner repeats the mission: each time
``plan/finished`` turns true, this runner moves the mission on, with one atomic
SetParameters call to path_planner (``initial_pose.*`` at the rover's pose and the
obstacle 10 m ahead of it, as in the paper's mission). So the rover drives one
20 m leg around an obstacle after another, for the whole run. Beside it, the
baseline of ``bench/wheel_loop.py``: a second rover_sim in ``/relay`` answered
by two bare rclpy relays.

Every ``--every`` seconds (15) it records, into ``results/soak.csv``:

* missed samples and watchdog stops (rover_sim's io/statistics, both wheels);
* the measurement -> command latency p99 of the controllers and of the bare
  relays (as each rover_sim reports it: over its last 10 minutes of samples);
* each process's RSS, CPU (per cent of one core over the minute), open file
  descriptors and threads (``/proc``), the device process of each rover_sim
  counted on its own;
* the bytes of ``/dev/shm`` (Fast DDS's shared-memory transport).

At the end it fits the RSS of each process against time (after the warm-up:
10 minutes for runs of 30 minutes or more, while the nodes' bounded buffers
fill; else after the first record) and checks the targets: 0 missed samples,
0 watchdog stops after start-up (the sim's watchdog holds the motors at 0
until the controllers' first commands), RSS growth below 1 MiB per hour per
process, no growth in descriptors, threads or shared memory. The host's load
is recorded beside them. Writes ``results/bench_soak.json``, ``soak.csv`` and
``soak.png``; the nodes' logs go to ``results/soak_logs/``.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np  # noqa: E402
from _common import ROOT, children, cpu_seconds, write_result  # noqa: E402  (the network rule)

CONFIG = str(ROOT / 'config' / 'rover.yaml')
WHEEL_LOOP = str(ROOT / 'bench' / 'wheel_loop.py')     # its --baseline-relay processes
LEG_TIMEOUT_S = 240.0
MIB = 1024.0 * 1024.0


def proc_figures(pid: int) -> dict[str, float] | None:
    """RSS (MiB), open descriptors and threads of one process (None if it has gone)."""
    try:
        status = Path(f'/proc/{pid}/status').read_text()
        fds = len(os.listdir(f'/proc/{pid}/fd'))
    except OSError:
        return None
    fields = dict(line.split(':', 1) for line in status.splitlines() if ':' in line)
    return {'rss_mib': int(fields['VmRSS'].split()[0]) / 1024.0, 'fds': fds,
            'threads': int(fields['Threads'])}


def shm_bytes() -> int:
    total = 0
    for f in Path('/dev/shm').glob('*'):
        try:
            total += f.stat().st_blocks * 512       # allocated, not apparent, size
        except OSError:
            continue
    return total


def slope_per_hour(t_s: list[float], y: list[float]) -> float:
    """Least-squares slope of ``y`` against time, per hour (0 with fewer than 3 points)."""
    if len(t_s) < 3:
        return 0.0
    return float(np.polyfit(np.asarray(t_s) / 3600.0, np.asarray(y, float), 1)[0])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=60.0, help='run length in s (default 60)')
    ap.add_argument('--every', type=float, default=15.0, help='seconds between records (default 15)')
    ap.add_argument('--warmup', type=float, help='seconds left out of the growth fits (default: 600 '
                    's, the 12 000-sample windows the nodes keep, for runs of 30 min or more; else '
                    'the first record)')
    args = ap.parse_args()
    if not 0 < args.every <= args.duration / 2:
        ap.error(f'--every {args.every:g} must be above 0 and at most half of --duration '
                 f'{args.duration:g}: the growth fits need two records at least')

    import rclpy
    from nav_msgs.msg import Odometry
    from pip_rover_interfaces.msg import IOStatistics
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from std_msgs.msg import Bool

    from pip_rover_common.msgs import io_figures, pose_from_odometry
    from pip_rover_common.procs import spawn, stop_all
    from pip_rover_common.ros_util import make_executor

    logs = ROOT / 'results' / 'soak_logs'
    logs.mkdir(parents=True, exist_ok=True)
    params = ['--params-file', CONFIG]
    print(f'soak: {args.duration:g} s of the real-time graph, a record every {args.every:g} s '
          f'(ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]})', flush=True)
    procs = {name: spawn(pkg, exe, [*remap, *params], log_path=logs / f'{name}.log')
             for name, pkg, exe, remap in [
                 ('rover_sim', 'pip_rover_sim', 'rover_sim', []),
                 ('left_pip', 'pip_rover_control', 'pip_controller', ['-r', '__node:=left_pip']),
                 ('right_pip', 'pip_rover_control', 'pip_controller', ['-r', '__node:=right_pip']),
                 ('odometry', 'pip_rover_planner', 'odometry', []),
                 ('path_planner', 'pip_rover_planner', 'path_planner', []),
                 ('relay_sim', 'pip_rover_sim', 'rover_sim', ['-r', '__ns:=/relay'])]}
    procs.update({f'{side}_relay': subprocess.Popen([sys.executable, WHEEL_LOOP, '--baseline-relay', side])
                  for side in ('left', 'right')})
    rclpy.init()
    node = rclpy.create_node('soak')
    ex = make_executor()
    ex.add_node(node)
    lock = threading.Lock()
    diag: dict[str, dict[str, float]] = {'sim': {}, 'relay': {}}   # the I/O loops' figures
    state = {'finished': False, 'pose': None}

    def on_diag(which: str, msg) -> None:
        with lock:
            diag[which].update(io_figures(msg))

    def on_finished(msg) -> None:
        state['finished'] = bool(msg.data)

    def on_odom(msg) -> None:
        state['pose'] = pose_from_odometry(msg)

    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(IOStatistics, '/io/statistics', lambda m: on_diag('sim', m), 10)
    node.create_subscription(IOStatistics, '/relay/io/statistics', lambda m: on_diag('relay', m), 10)
    node.create_subscription(Bool, '/plan/finished', on_finished, latched)
    node.create_subscription(Odometry, '/odom', on_odom, 10)
    planner = AsyncParameterClient(node, '/path_planner')
    spinning = threading.Event()
    spinning.set()

    def spin() -> None:
        while spinning.is_set():
            ex.spin_once(timeout_sec=0.05)

    threading.Thread(target=spin, daemon=True).start()

    def next_leg() -> bool:
        """Move the mission on from the rover's pose: one atomic set (one replan)."""
        pose = state['pose']
        if pose is None:
            return False
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        future = planner.set_parameters_atomically([
            Parameter('initial_pose.x', value=float(pose.x)), Parameter('initial_pose.y', value=float(pose.y)),
            Parameter('initial_pose.yaw', value=float(pose.yaw)),
            Parameter('obstacle.x', value=float(pose.x + 10.0 * c - 0.3 * s)),
            Parameter('obstacle.y', value=float(pose.y + 10.0 * s + 0.3 * c))])
        end = time.monotonic() + 10.0
        while not future.done() and time.monotonic() < end:
            time.sleep(0.02)
        result = future.result() if future.done() else None
        ok = bool(result and result.result.successful)
        if not ok:
            print(f'soak: the next leg was refused: {result.result.reason if result else "no answer"}',
                  flush=True)
        return ok

    rows: list[dict] = []
    legs = {'done': 0, 'refused': 0, 'timed_out': 0}
    figures_of: dict[str, dict] = {}
    try:
        time.sleep(3.0)                                   # discovery and start-up
        t0 = time.monotonic()
        cpu_prev = {n: cpu_seconds(p.pid) for n, p in procs.items()}
        t_prev = t0
        next_record = t0 + args.every
        leg_started = t0
        waiting_for_new_plan = False
        while (now := time.monotonic()) < t0 + args.duration:
            if state['finished'] and not waiting_for_new_plan:
                legs['done'] += 1
                if next_leg():
                    waiting_for_new_plan, leg_started = True, now
                else:
                    legs['refused'] += 1
                    time.sleep(1.0)
            elif waiting_for_new_plan and not state['finished']:
                waiting_for_new_plan = False
            elif now - leg_started > LEG_TIMEOUT_S:
                legs['timed_out'] += 1
                print('soak: a leg did not finish in time; moving on', flush=True)
                next_leg()
                leg_started = now
            if now >= next_record:
                with lock:
                    sim, rel = dict(diag['sim']), dict(diag['relay'])
                cpu_now = {n: cpu_seconds(p.pid) for n, p in procs.items()}
                dt = now - t_prev
                row = {'t_s': round(now - t0, 1), 'legs': legs['done'],
                       'samples': int(sim.get('samples', 0)),
                       'missed_samples': int(sim.get('missed_samples', 0)),
                       'watchdog_stops': sum(int(sim.get(f'{s}_watchdog_stops', 0))
                                             for s in ('left', 'right')),
                       'latency_p99_ms': float(sim.get('command_latency_p99_ms', 'nan')),
                       'relay_latency_p99_ms': float(rel.get('command_latency_p99_ms', 'nan')),
                       'relay_missed_samples': int(rel.get('missed_samples', 0)),
                       'dev_shm_mib': round(shm_bytes() / MIB, 3),
                       'host_load_1min': os.getloadavg()[0]}
                for name, p in procs.items():
                    row[f'{name}_cpu_pct'] = round(100.0 * (cpu_now[name] - cpu_prev[name]) / dt, 2)
                    pids = {name: p.pid} | {f'{name}_device': c for c in children(p.pid)}
                    for label, pid in pids.items():
                        f = proc_figures(pid)
                        for key, value in (f or {}).items():
                            row[f'{label}_{key}'] = round(value, 3) if isinstance(value, float) else value
                cpu_prev, t_prev = cpu_now, now
                rows.append(row)
                print(f'soak: {row["t_s"]:6.0f} s, {legs["done"]} legs, missed {row["missed_samples"]}, '
                      f'watchdog {row["watchdog_stops"]}, p99 {row["latency_p99_ms"]:.2f} ms '
                      f'(relay {row["relay_latency_p99_ms"]:.2f}), rover_sim RSS '
                      f'{row.get("rover_sim_rss_mib", float("nan")):.1f} MiB, '
                      f'shm {row["dev_shm_mib"]:.1f} MiB',
                      flush=True)
                next_record += args.every
            time.sleep(0.1)
    finally:
        spinning.clear()
        stop_all(procs.values())
        rclpy.try_shutdown()

    if not rows:
        print('soak: no record was taken (the run is shorter than --every)', file=sys.stderr)
        return 1
    out = ROOT / 'results'
    with open(out / 'soak.csv', 'w', newline='') as fh:
        keys = sorted({k for r in rows for k in r}, key=lambda k: (k not in rows[0], k))
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    # Bounded buffers fill during the warm-up (odometry's trajectory, the I/O nodes'
    # 12 000-sample latency windows: 10 min at 20 Hz); growth is fitted after it.
    warmup = args.warmup if args.warmup is not None else (600.0 if args.duration >= 1800 else 0.0)
    fit = [r for r in rows if r['t_s'] > warmup][1 if warmup == 0 else 0:]
    fit = fit if len(fit) >= 2 else rows
    labels = sorted({k[:-len('_rss_mib')] for r in rows for k in r if k.endswith('_rss_mib')})
    for label in labels:
        pts = [(r['t_s'], r[f'{label}_rss_mib'], r[f'{label}_fds'], r[f'{label}_threads'])
               for r in fit if f'{label}_rss_mib' in r]
        ts = [p[0] for p in pts]
        figures_of[label] = {
            'rss_mib_first': pts[0][1], 'rss_mib_last': pts[-1][1],
            'rss_slope_mib_per_hour': round(slope_per_hour(ts, [p[1] for p in pts]), 3),
            'fds_first_last': [pts[0][2], pts[-1][2]], 'threads_first_last': [pts[0][3], pts[-1][3]],
            'cpu_pct_mean': round(float(np.mean([r[f'{label}_cpu_pct'] for r in rows
                                                 if f'{label}_cpu_pct' in r])), 2)
            if any(f'{label}_cpu_pct' in r for r in rows) else None}
    last, first = rows[-1], fit[0]
    graph = [lb for lb in labels if not lb.startswith(('relay', 'left_relay', 'right_relay'))]
    targets = {
        'missed_samples_0': last['missed_samples'] == 0,
        'watchdog_stops_0_after_start_up': last['watchdog_stops'] == rows[0]['watchdog_stops'],
        'rss_growth_below_1_mib_per_hour': all(figures_of[lb]['rss_slope_mib_per_hour'] < 1.0
                                               for lb in graph),
        'no_fd_growth': all(figures_of[lb]['fds_first_last'][1] <= figures_of[lb]['fds_first_last'][0]
                            for lb in graph),
        'no_thread_growth': all(figures_of[lb]['threads_first_last'][1]
                                <= figures_of[lb]['threads_first_last'][0] for lb in graph),
        'no_shm_growth': fit[-1]['dev_shm_mib'] <= first['dev_shm_mib'],
    }
    result = {
        'duration_s': args.duration, 'records': len(rows), 'host_cores': os.cpu_count(),
        'legs': legs, 'samples': last['samples'], 'missed_samples': last['missed_samples'],
        'watchdog_stops': last['watchdog_stops'],
        'watchdog_stops_at_start_up': rows[0]['watchdog_stops'],
        'warmup_s': warmup, 'fit_from_s': first['t_s'],
        'host_load_1min_max': max(r['host_load_1min'] for r in rows),
        'latency_p99_ms': {'pip_controllers': [r['latency_p99_ms'] for r in rows],
                           'rclpy_relay_baseline': [r['relay_latency_p99_ms'] for r in rows]},
        'dev_shm_mib_first_last': [first['dev_shm_mib'], fit[-1]['dev_shm_mib']],
        'processes': figures_of, 'targets_met': targets,
    }
    plot(rows, labels, out / 'soak.png')
    write_result('soak', result)
    return 0


def plot(rows: list[dict], labels: list[str], path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    t = np.array([r['t_s'] for r in rows]) / 60.0
    fig, ax = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    for label in labels:
        ax[0, 0].plot(t, [r.get(f'{label}_rss_mib', np.nan) for r in rows], label=label)
        ax[1, 1].plot(t, [r.get(f'{label}_fds', np.nan) for r in rows], label=label)
    ax[0, 0].set_ylabel('RSS (MiB)')
    ax[0, 0].legend(fontsize=7, ncol=2)
    ax[0, 1].plot(t, [r['latency_p99_ms'] for r in rows], label='pip_controllers')
    ax[0, 1].plot(t, [r['relay_latency_p99_ms'] for r in rows], label='bare rclpy relays')
    ax[0, 1].set_ylabel('command latency p99 (ms)')
    ax[0, 1].legend(fontsize=8)
    ax[1, 0].plot(t, [r['missed_samples'] for r in rows], label='missed samples')
    ax[1, 0].plot(t, [r['watchdog_stops'] for r in rows], label='watchdog stops')
    ax[1, 0].plot(t, [r['dev_shm_mib'] for r in rows], label='/dev/shm (MiB)')
    ax[1, 0].legend(fontsize=8)
    ax[1, 1].set_ylabel('open file descriptors')
    for a in ax[1]:
        a.set_xlabel('time (min)')
    fig.suptitle('soak: the real-time graph repeating the mission')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == '__main__':
    sys.exit(main())
