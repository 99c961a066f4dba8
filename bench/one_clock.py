#!/usr/bin/env python3
"""The graph's one clock, measured: run with ``scripts/bench one_clock [--duration 60]``.

The default mission's graph, in each mode: rover_sim, odometry and path_planner each
in a process of its own (as ``ros2 run`` starts them), and both controllers in this
process on one executor, so that their own record of how each sample was paired can
be read.  Over ``--duration`` s of samples from the plan's first reference:

* ``own_reference_share``: the share of samples a controller answered with the
  reference stamped for that very sample (the target: at least 99 %);
* ``phase``: samples from the pose a reference was made from to the sample it was
  used at, as a histogram (1: on time; the cascade design assumes 1);
* real time only, the pose loop's latency: ``reference_delay_ms``, from a sample's
  instant to the arrival at the controller of the references made from it (they
  are for the next sample, so on time means under one period, 50 ms), against its
  floor ``joint_states_delay_ms``, from the same instant to that sample's joint
  states arriving here: the I/O node sends them once both commands are in, and the
  chain (odometry, the planner) cannot start before.

Writes results/bench_one_clock.json and results/one_clock.png (the two delays).
"""

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from _common import ROOT, write_result  # noqa: E402  (the network rule)

CONFIG = ROOT / 'config' / 'rover.yaml'


def pct(a) -> dict:
    a = np.asarray(a, dtype=float)
    return {'n': int(a.size), 'min': float(a.min()), 'p1': float(np.percentile(a, 1)),
            'p50': float(np.percentile(a, 50)), 'p99': float(np.percentile(a, 99)),
            'max': float(a.max())}


def run(fast: bool, duration_s: float, logs: Path) -> dict:
    """One mode: the graph for ``duration_s`` s of samples after the plan starts."""
    import rclpy
    from rclpy.context import Context
    from sensor_msgs.msg import JointState

    from pip_rover_common import msgs
    from pip_rover_common.procs import spawn, stop_all
    from pip_rover_common.ros_util import make_executor
    from pip_rover_control.controller_node import PIPControllerNode
    from pip_rover_sim.mission import NODES, WAIT_FOR, node_arguments, prepare

    # The mission's graph without its recorder: who waits for whom, less mission_monitor.
    wait_for = {n: [m for m in ws if m != 'mission_monitor'] for n, ws in WAIT_FOR.items()}
    with tempfile.TemporaryDirectory() as tmp:
        setup = prepare(CONFIG, {}, Path(tmp))
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    ex = make_executor(ctx)
    procs, ctrls = [], {}
    used: dict[str, dict[int, int]] = {'left': {}, 'right': {}}      # sample: reference used
    arrived: dict[str, dict[int, int]] = {'left': {}, 'right': {}}   # reference: arrival ns
    joints: dict[int, int] = {}                                       # sample: arrival ns
    try:
        for name, pkg, exe, _cls, remap in NODES:
            args = node_arguments(name, remap, setup.params_file, fast, wait_for)
            if remap:                          # a controller: here, its record readable
                node = PIPControllerNode(context=ctx, cli_args=['--ros-args', *args])
                side = node.core.config.wheel
                book = node.core.references
                at = book.at

                def record_at(stamp, at=at, side=side):
                    got = at(stamp)
                    if got is not None:
                        used[side].setdefault(stamp, got[1])
                    return got
                book.at = record_at
                on_ref = node._on_reference

                def record_ref(msg, on_ref=on_ref, side=side):
                    arrived[side].setdefault(msgs.stamp_to_ns(msg.header.stamp), time.time_ns())
                    on_ref(msg)
                node._on_reference = record_ref
                node.destroy_subscription(next(s for s in node.subscriptions
                                               if s.topic_name.endswith('/reference')))
                node.create_subscription(JointState, f'wheel/{side}/reference',
                                         lambda m, f=record_ref: f(m), 10)
                ctrls[side] = node
                ex.add_node(node)
            else:
                procs.append(spawn(pkg, exe, args, log_path=logs / f'{name}.log'))
        probe = rclpy.create_node('one_clock_probe', context=ctx)
        probe.create_subscription(JointState, 'joint_states', lambda m: joints.setdefault(
            msgs.stamp_to_ns(m.header.stamp), time.time_ns()), 1000)
        ex.add_node(probe)
        stop = threading.Event()

        def spin():
            while not stop.is_set():
                ex.spin_once(timeout_sec=0.05)
        spinner = threading.Thread(target=spin, daemon=True)
        spinner.start()
        period = int(round(ctrls['left'].core.config.model.sample_time_s * 1e9))
        start = None
        wall0 = time.monotonic()
        last_print = wall0
        while time.monotonic() - wall0 < duration_s * (1 if fast else 1.5) + 60:
            time.sleep(0.2)
            for p in procs:
                if p.poll() is not None:
                    raise RuntimeError(f'a node exited ({p.args[0]}); see {logs}')
            refs = [s for s, r in list(used['left'].items()) if s == r]
            if start is None and refs:
                start = min(refs)
            newest = max(used['left'], default=0)
            if time.monotonic() - last_print > 5:
                last_print = time.monotonic()
                done = 0.0 if start is None else (newest - start) * 1e-9
                print(f'bench: {"lock step" if fast else "real time"}: {done:5.1f} of '
                      f'{duration_s:g} s of samples', flush=True)
            if start is not None and newest - start >= duration_s * 1e9:
                break
        else:
            raise RuntimeError(f'{duration_s:g} s of samples did not come; see {logs}')
        stop.set()
        spinner.join()
    finally:
        stop_all(procs)
        for node in list(ex.get_nodes()):
            ex.remove_node(node)
            node.destroy_node()
        ex.shutdown(timeout_sec=1.0)
        ctx.try_shutdown()
    end = start + int(duration_s * 1e9)
    out: dict = {'mode': 'lock step, a process per node' if fast else
                 'real time at 20 Hz, a process per node'}
    for side in ('left', 'right'):
        window = {s: r for s, r in used[side].items() if start <= s <= end}
        samples = len(window)
        own = sum(1 for s, r in window.items() if s == r)
        phases = [1 + (s - r) // period for s, r in window.items()]
        out[side] = {'samples': samples, 'own_reference_share': own / samples,
                     'phase_samples': {str(k): phases.count(k) for k in sorted(set(phases))}}
        if not fast:
            # The references made from sample k are for k+1 and arrive before or after
            # its instant: their delay from sample k's.
            delay = [(t - (s - period)) * 1e-6 for s, t in arrived[side].items()
                     if start <= s <= end]
            out[side]['reference_delay_ms'] = pct(delay)
            out[side]['reference_delay_over_one_period'] = sum(d >= period * 1e-6 for d in delay)
    if not fast:
        out['joint_states_delay_ms'] = pct([(t - s) * 1e-6 for s, t in joints.items()
                                            if start <= s <= end])
        out['_delays'] = {'reference': [(t - (s - period)) * 1e-6 for s, t in
                                        arrived['left'].items() if start <= s <= end],
                          'joint_states': [(t - s) * 1e-6 for s, t in joints.items()
                                           if start <= s <= end]}
    return out


def plot(delays: dict, period_ms: float, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 4))
    top = max(max(delays['reference']), period_ms) * 1.05
    bins = np.linspace(0, top, 120)
    ax.hist(delays['joint_states'], bins=bins, alpha=0.6,
            label='sample instant to its joint_states (the floor)')
    ax.hist(delays['reference'], bins=bins, alpha=0.6,
            label='sample instant to the references made from it, at the controller')
    ax.axvline(period_ms, color='k', ls='--', label='one sample period: the next sample')
    ax.set_xlabel('ms after the sample instant')
    ax.set_ylabel('samples')
    ax.set_yscale('log')
    ax.set_title('The pose loop in real time: references made from sample k, for sample k+1')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=60.0, help='s of samples per mode (60)')
    args = ap.parse_args()
    logs = ROOT / 'results' / 'one_clock_logs'
    logs.mkdir(parents=True, exist_ok=True)
    print(f'bench: one clock, ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]}', flush=True)
    result = {'date': time.strftime('%Y-%m-%d'), 'duration_s': args.duration,
              'host_cores': os.cpu_count()}
    result['real_time'] = run(False, args.duration, logs)
    result['lock_step'] = run(True, args.duration, logs)
    delays = result['real_time'].pop('_delays')
    png = ROOT / 'results' / 'one_clock.png'
    plot(delays, 50.0, png)
    result['plot'] = str(png.relative_to(ROOT))
    write_result('one_clock', result)
    worst = min(result[m][s]['own_reference_share'] for m in ('real_time', 'lock_step')
                for s in ('left', 'right'))
    return 0 if worst >= 0.99 else 1


if __name__ == '__main__':
    sys.exit(main())
