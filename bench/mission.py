#!/usr/bin/env python3
"""Mission speed benchmark: run with ``scripts/bench mission [--runs N]``.

In one run, alternating, for both configurations:

* the mission as ``scripts/mission`` runs it, a process per node, and with
  ``--in-process`` (every node in one process), each from the command line:
  wall time with everything (interpreter, imports, node start-up, plots);
* the in-process mission inside this process (``mission.run_mission``): the
  wall time to the first sample (start-up) and the steady rate of the lock step;
* the floor: the mission's messages alone (the same types, per tick the same
  publishers and subscribers, callbacks that only pass the tick on) relayed on
  one executor in one process, so the cost of DDS and of rclpy's message
  conversion in this graph, without any of the nodes' own work.

With ``--against CHECKOUT`` (another built checkout, e.g. ``git worktree add`` of the
commit before and its scripts/setup) it first runs both checkouts' missions from the
command line, alternating, in both modes, and gives the ratio of their wall times.

It checks that the two modes give the same mission.csv to the byte, counts the
idle samples before the first reference, and profiles one in-process mission
(where a tick's time goes).  Real-time factor = sim time / wall time: a ratio,
so comparable across the noisy host's moods within one run.  Writes
results/bench_mission.json.
"""

import argparse
import cProfile
import filecmp
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np  # noqa: E402
from _common import ROOT, profile_shares, write_result  # noqa: E402  (the network rule)

from pip_rover_common.procs import executable_path  # noqa: E402


def cli_mission(config: Path, out: Path, in_process: bool,
                checkout: Path | None = None) -> tuple[float, dict]:
    """``mission`` from the command line; ``checkout``: another built checkout's (its
    own workspace and config, through its scripts/env.sh), for a comparison."""
    args = ['--config', str(config), '--out', str(out)] + (['--in-process'] if in_process else [])
    if checkout is None:
        cmd = [str(executable_path('pip_rover_sim', 'mission')), *args]
    else:
        cmd = ['bash', '-c', f'source {checkout}/scripts/env.sh && exec mission "$@"', 'mission',
               *args]
    t = time.monotonic()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.monotonic() - t, json.loads((out / 'summary.json').read_text())


def against(checkout: Path, runs: int) -> dict:
    """This checkout's missions and ``checkout``'s, alternating, from the command line in
    both modes: the wall time of each and their ratio (below 1: this one is faster)."""
    out: dict = {'checkout': str(checkout)}
    for name in ('rover.yaml', 'rover_matched.yaml'):
        walls: dict[str, list[float]] = {}
        for i in range(runs):
            for mode, in_proc in (('process', False), ('in_process', True)):
                for who, root in (('this', None), ('before', checkout)):
                    with tempfile.TemporaryDirectory() as d:
                        cfg = (root or ROOT) / 'config' / name
                        wall, _ = cli_mission(cfg, Path(d), in_proc, root)
                    walls.setdefault(f'{mode}_{who}', []).append(wall)
            print(f'bench: against {checkout.name}, {name} round {i + 1}: '
                  + ', '.join(f'{k} {v[-1]:.1f} s' for k, v in walls.items()), flush=True)
        med = {k: float(np.median(v)) for k, v in walls.items()}
        out[name] = {**{f'{k}_wall_s_median': v for k, v in med.items()},
                     **{f'{mode}_ratio_this_to_before': med[f'{mode}_this'] / med[f'{mode}_before']
                        for mode in ('process', 'in_process')}}
    return out


def idle_start_samples(csv: Path) -> int:
    """Samples before the first non-zero wheel reference (the rover waiting on start-up)."""
    d = np.loadtxt(csv, delimiter=',', skiprows=1)
    moving = np.flatnonzero((d[:, 9] != 0) | (d[:, 10] != 0))
    return int(moving[0]) if moving.size else int(d.shape[0])


def in_process(config: Path, profile: cProfile.Profile | None = None) -> dict:
    from pip_rover_sim.mission import prepare, run_mission
    with tempfile.TemporaryDirectory() as tmp:
        setup = prepare(config, {}, Path(tmp))
        if profile is not None:
            profile.enable()
        t = time.monotonic()
        o = run_mission(setup, in_process=True, out=Path(tmp))
        wall = time.monotonic() - t
        if profile is not None:
            profile.disable()
    sim = o.samples * o.record.sample_time_s
    steady = wall - o.start_wall_s
    return {'wall_s': wall, 'start_s': o.start_wall_s, 'samples': o.samples,
            'ms_per_tick': 1e3 * steady / o.samples, 'steady_rtf': sim / steady}


def relay_floor(ticks: int) -> float:
    """ms per tick of the mission's messages alone, on one executor (see the docstring).

    Per tick, as in the mission graph: rover_sim publishes /clock (4 listeners: the sim-time
    nodes), both wheel speeds (a controller each), joint_states (odometry, the recorder) and
    its ground truth (Odometry: the recorder); each controller answers its speed with a
    command (rover_sim); odometry answers joint_states with odom (the planner, the
    recorder); the planner answers odom with both references (a controller each, and
    rover_sim's raw listener), plan/wheel_reference and plan/sample (the recorder).  The
    next tick starts
    when both commands are in.
    """
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.node import Node
    from pip_rover_interfaces.msg import PlanSample
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from pip_rover_common.ros_util import make_executor
    ctx = Context()
    rclpy.init(context=ctx)
    ex = make_executor(ctx)
    nodes = {n: Node(n, context=ctx) for n in ('sim', 'left', 'right', 'odometry', 'planner',
                                                'monitor')}
    for n in nodes.values():
        ex.add_node(n)
    sim, odo, plan, mon = nodes['sim'], nodes['odometry'], nodes['planner'], nodes['monitor']
    pubs = {'clock': sim.create_publisher(Clock, '/clock', 1),
            'joints': sim.create_publisher(JointState, 'joint_states', 100),
            'truth': sim.create_publisher(Odometry, 'sim/ground_truth', 100),
            'odom': odo.create_publisher(Odometry, 'odom', 100),
            'plan_ref': plan.create_publisher(JointState, 'plan/wheel_reference', 100),
            'plan_sample': plan.create_publisher(PlanSample, 'plan/sample', 100)}
    state = {'k': 0, 'answers': 0, 'done': threading.Event()}
    speed_msg = JointState(name=['w'], velocity=[1.0])
    joints_msg = JointState(name=['l', 'r'], position=[0.0, 0.0], velocity=[1.0, 1.0],
                            effort=[1.0, 1.0])
    odom_msg, ref_msg = Odometry(), JointState(name=['l', 'r'], velocity=[1.0, 1.0])
    sample_msg = PlanSample()

    def tick() -> None:
        pubs['clock'].publish(Clock())
        for s in ('left', 'right'):
            pubs[f'speed_{s}'].publish(speed_msg)
        pubs['joints'].publish(joints_msg)
        pubs['truth'].publish(odom_msg)

    def on_command(_msg) -> None:
        state['answers'] += 1
        if state['answers'] == 2:
            state['answers'] = 0
            state['k'] += 1
            if state['k'] >= ticks:
                state['done'].set()
            else:
                tick()

    def on_odom(_msg) -> None:
        for s in ('left', 'right'):
            pubs[f'ref_{s}'].publish(speed_msg)
        pubs['plan_ref'].publish(ref_msg)
        pubs['plan_sample'].publish(sample_msg)

    for s in ('left', 'right'):
        ctrl = nodes[s]
        pubs[f'speed_{s}'] = sim.create_publisher(JointState, f'wheel/{s}/speed', 10)
        pubs[f'ref_{s}'] = plan.create_publisher(JointState, f'wheel/{s}/reference', 10)
        cmd = ctrl.create_publisher(JointState, f'wheel/{s}/command', 10)
        ctrl.create_subscription(JointState, f'wheel/{s}/speed',
                                 lambda _m, p=cmd: p.publish(speed_msg), 10)
        ctrl.create_subscription(JointState, f'wheel/{s}/reference', lambda _m: None, 10)
        sim.create_subscription(JointState, f'wheel/{s}/command', on_command, 10)
        sim.create_subscription(JointState, f'wheel/{s}/reference', lambda _m: None, 1, raw=True)
    for n in ('left', 'right', 'odometry', 'planner'):
        nodes[n].create_subscription(Clock, '/clock', lambda _m: None, 1)
    odo.create_subscription(JointState, 'joint_states', lambda _m: pubs['odom'].publish(odom_msg), 100)
    plan.create_subscription(Odometry, 'odom', on_odom, 100)
    for topic, kind in (('joint_states', JointState), ('sim/ground_truth', Odometry),
                        ('odom', Odometry), ('plan/wheel_reference', JointState),
                        ('plan/sample', PlanSample)):
        mon.create_subscription(kind, topic, lambda _m: None, 100)
    t_end = time.monotonic() + 5.0
    while time.monotonic() < t_end and not all(      # every writer matched its readers
            p.get_subscription_count() >= len(sim.get_subscriptions_info_by_topic(p.topic_name))
            for n in nodes.values() for p in n.publishers):
        ex.spin_once(timeout_sec=0.01)
    t = time.monotonic()
    tick()
    while not state['done'].is_set():
        ex.spin_once(timeout_sec=1.0)
    wall = time.monotonic() - t
    for n in nodes.values():
        n.destroy_node()
    ex.shutdown(timeout_sec=1.0)
    ctx.try_shutdown()
    return 1e3 * wall / ticks


def profile_groups(prof: cProfile.Profile) -> dict[str, float]:
    """A profile's own time by where it is spent, as fractions."""
    def group_of(path: str, func: str) -> str:
        if 'rclpy._rclpy_pybind11' in func or func.startswith('<built-in method rclpy'):
            g = 'rclpy C++ (DDS publish and take, executor, conversion)'
        elif '/msg/_' in path:
            g = 'message classes (Python construction, field checks)'
        elif '/rclpy/' in path:
            g = 'rclpy Python (publisher, clock, time source, executor)'
        elif path.endswith(('mission.py', 'mission_report.py', 'record.py', 'bag.py')):
            g = 'the recorder (mission monitor and its log)'
        elif any(f'/{m}/' in path for m in ('tdc', 'ident')) or path.endswith(
                ('wheel.py', 'odometry.py', 'tracking.py', 'planner.py', 'plant.py', 'fusion.py',
                 'kinematics.py', 'io_core.py', 'device_proc.py', 'device.py')):
            g = 'the cores (controller, plant, odometry, tracking; numpy)'
        elif '/numpy/' in path or func.startswith(("<method '", '<built-in method numpy')):
            g = 'the cores (controller, plant, odometry, tracking; numpy)'
        elif '/pip_rover_' in path:
            g = 'node adapters (callbacks, message filling)'
        else:
            g = 'other (Python built-ins, imports, logging)'
        return g
    return profile_shares(prof, group_of)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--against', type=Path, default=None, metavar='CHECKOUT',
                    help='also run the missions of another built checkout (e.g. a git worktree '
                    'of the commit before), alternating with this one\'s, and give the ratios')
    args = ap.parse_args()
    result: dict = {}
    if args.against is not None:
        result['against'] = against(args.against.resolve(), args.runs)
    for name in ('rover.yaml', 'rover_matched.yaml'):
        config = ROOT / 'config' / name
        rows: dict[str, list] = {'process': [], 'in_process_cli': [], 'in_process': [], 'floor': []}
        identical, idle = [], []
        for i in range(args.runs):
            with tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b:
                wall_p, s_p = cli_mission(config, Path(a), False)
                wall_i, s_i = cli_mission(config, Path(b), True)
                identical.append(filecmp.cmp(Path(a) / 'mission.csv', Path(b) / 'mission.csv',
                                             shallow=False))
                idle += [idle_start_samples(Path(d) / 'mission.csv') for d in (a, b)]
                samples = sum(1 for _ in open(Path(b) / 'mission.csv')) - 1
            sim = samples * 0.05
            rows['process'].append({'wall_s': wall_p, 'rtf': sim / wall_p,
                                    'summary_rtf': s_p['real_time_factor']})
            rows['in_process_cli'].append({'wall_s': wall_i, 'rtf': sim / wall_i})
            ip = in_process(config)
            rows['in_process'].append(ip)
            rows['floor'].append(relay_floor(ip['samples']))
            print(f'bench: {name} round {i + 1}: process per node {wall_p:.1f} s (RTF '
                  f'{sim / wall_p:.1f}), in process {wall_i:.1f} s (RTF {sim / wall_i:.1f}) from '
                  f'the command line; in this process start {ip["start_s"]:.2f} s, steady '
                  f'{ip["ms_per_tick"]:.2f} ms/tick (RTF {ip["steady_rtf"]:.0f}); floor '
                  f'{rows["floor"][-1]:.2f} ms/tick (RTF {50 / rows["floor"][-1]:.0f}); '
                  f'mission.csv identical: {identical[-1]}', flush=True)

        def med(key: str, field: str | None = None) -> float:
            vals = [r[field] if field else r for r in rows[key]]
            return float(np.median(vals))
        result[name] = {
            'runs': args.runs, 'sim_s': sim,
            'process_wall_s_median': med('process', 'wall_s'),
            'process_rtf_median': med('process', 'rtf'),
            'in_process_cli_wall_s_median': med('in_process_cli', 'wall_s'),
            'in_process_cli_rtf_median': med('in_process_cli', 'rtf'),
            'in_process_start_s_median': med('in_process', 'start_s'),
            'in_process_wall_s_median': med('in_process', 'wall_s'),
            'in_process_rtf_with_start_median': sim / med('in_process', 'wall_s'),
            'in_process_ms_per_tick_median': med('in_process', 'ms_per_tick'),
            'in_process_steady_rtf_median': med('in_process', 'steady_rtf'),
            'floor_ms_per_tick_median': med('floor'),
            'floor_rtf_median': 50.0 / med('floor'),
            'mission_csv_identical': all(identical),
            'idle_start_samples': sorted(set(idle)),
        }
    prof = cProfile.Profile()
    in_process(ROOT / 'config' / 'rover.yaml', prof)
    result['profile_in_process'] = profile_groups(prof)
    write_result('mission', result)
    return 0


if __name__ == '__main__':
    sys.exit(main())
