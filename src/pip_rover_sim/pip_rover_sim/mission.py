"""``mission``: the obstacle-avoidance mission on the simulated rover, end to end.

Starts rover_sim, left_pip, right_pip, path_planner and odometry, each as its
own process exactly as ``ros2 run`` would (no launch files), all with the
same ``--params-file``.  Fast lock-step mode by default (the other nodes then
use sim time); ``--realtime`` runs at 20 Hz of wall-clock time.  It records
every sample, runs until the plan has finished and both controllers report standstill (or
until ``--max-sim-time``, reported as cut short), stops every process cleanly
and writes summary.json, mission.csv, trajectory.png, wheels.png and
velocity.png to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import yaml

NODES = [  # (process name, package, executable, node-name remap)
    ('rover_sim', 'pip_rover_sim', 'rover_sim', None),
    ('left_pip', 'pip_rover_control', 'pip_controller', 'left_pip'),
    ('right_pip', 'pip_rover_control', 'pip_controller', 'right_pip'),
    ('odometry', 'pip_rover_planner', 'odometry', None),
    ('path_planner', 'pip_rover_planner', 'path_planner', None),
]


class MissionError(RuntimeError):
    """The mission could not be run; one line says why and where to look."""


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    from pip_rover_common.cli import OneLineParser
    p = OneLineParser(prog='mission', description=__doc__.splitlines()[0])
    p.add_argument('--config', default=None,
                   help='ROS params file for every node (default: config/rover.yaml here, else '
                        'the one installed in pip_rover_sim\'s share/)')
    p.add_argument('--out', default='results', help='output folder (default results/)')
    p.add_argument('--realtime', action='store_true', help='run at 20 Hz of wall-clock time')
    p.add_argument('--timeout', type=float, default=300.0, help='wall-clock limit in s (default 300)')
    p.add_argument('--max-sim-time', type=float, default=None, metavar='S',
                   help='end the run after S s of sim time, reported as cut short')
    p.add_argument('--set', action='append', default=[], metavar='NODE:NAME=VALUE',
                   help='override one parameter of one node (as -p on its command line; '
                        'repeatable), e.g. path_planner:tracking.mode=open_loop')
    p.add_argument('--pose-fixes', type=float, default=0.0, metavar='HZ',
                   help='absolute pose fixes at HZ, fused by odometry and tracked by the planner '
                        '(sets rover_sim pose_fix.rate_hz, odometry fix_topic, path_planner '
                        'pose_topic pose and frame_id map)')
    args = p.parse_args(argv)
    if args.config is None:
        args.config = str(default_config())
    if args.pose_fixes < 0:
        p.error('--pose-fixes must be >= 0')
    if args.pose_fixes:
        args.set = [f'rover_sim:pose_fix.rate_hz={float(args.pose_fixes)!r}',
                    'odometry:fix_topic=sim/pose_fix', 'path_planner:pose_topic=pose',
                    'path_planner:frame_id=map'] + args.set
    args.overrides = {}
    names = [n for n, *_ in NODES]
    for item in args.set:
        node, sep, assignment = item.partition(':')
        if not sep or '=' not in assignment or node not in names:
            p.error(f'--set {item!r}: expected NODE:NAME=VALUE with NODE one of {names}')
        args.overrides.setdefault(node, []).append(assignment)
    return args


def default_config() -> Path:
    """``config/rover.yaml`` in the working folder (the source tree), else the copy
    installed with pip_rover_sim (``share/pip_rover_sim/config/rover.yaml``)."""
    here = Path('config/rover.yaml')
    if here.is_file():
        return here
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory('pip_rover_sim')) / 'config' / 'rover.yaml'


def check_config(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ValueError(f'cannot read config {path}: {exc.strerror}') from exc
    except yaml.YAMLError as exc:
        raise ValueError(f'config {path} is not valid YAML: {str(exc).splitlines()[0]}') from exc
    if not isinstance(data, dict):
        raise ValueError(f'config {path} must map node names to ros__parameters')
    names = {k.split('/')[-1] for k in data}
    missing = [n for n in ('rover_sim', 'left_pip', 'right_pip', 'path_planner', 'odometry')
               if n not in names]
    if missing:
        raise ValueError(f'config {path} has no section for {missing}')
    return data


def _param(data: dict, node: str, name: str, default):
    """A node's parameter from a params file, else ``default``."""
    from pip_rover_common.fileio import node_parameters
    return node_parameters(data, node).get(name, default)


def _spec_default(spec, name: str):
    return next(p.default for p in spec if p.name == name)


def node_specs() -> dict[str, list]:
    """Each mission node's parameter spec."""
    from pip_rover_control import controller_node
    from pip_rover_hw.io_node import WheelIONode
    from pip_rover_planner import odometry_node, planner_node

    from . import sim_node
    return {'rover_sim': WheelIONode.PARAMETERS + sim_node.PARAMETERS,
            'left_pip': controller_node.PARAMETERS, 'right_pip': controller_node.PARAMETERS,
            'path_planner': planner_node.PARAMETERS, 'odometry': odometry_node.PARAMETERS}


def override_value(node: str, name: str, text: str, spec) -> object:
    """``--set NODE:NAME=TEXT`` as the parameter's own type (an integer for a real one is
    taken as real); ValueError (one line) for an unknown name or a wrong type."""
    param = next((p for p in spec if p.name == name), None)
    if param is None:
        raise ValueError(f'--set {node}:{name}: {node} has no parameter {name!r}')
    value = yaml.safe_load(text)
    if isinstance(param.default, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if type(value) is not type(param.default) and not (isinstance(param.default, list)
                                                         and isinstance(value, list)):
        raise ValueError(f'--set {node}:{name}={text}: expected a {type(param.default).__name__}')
    return value


def cross_check(data: dict) -> list[str]:
    """What the params file gives one node and contradicts in another.

    Raises ValueError (one line) if the nodes would sample at different rates;
    returns one note per wheel whose controller's model is not rover_sim's true
    motor (a reality gap may be meant, so it is said, not refused).
    """
    from pip_rover_control import controller_node
    from pip_rover_hw.io_node import WheelIONode
    from pip_rover_planner import planner_node

    from . import sim_node
    specs = {'rover_sim': WheelIONode.PARAMETERS, 'left_pip': controller_node.PARAMETERS,
             'right_pip': controller_node.PARAMETERS, 'path_planner': planner_node.PARAMETERS}
    rates = {n: float(_param(data, n, 'sample_rate_hz', _spec_default(spec, 'sample_rate_hz')))
             for n, spec in specs.items()}
    if len(set(rates.values())) > 1:
        raise ValueError('the nodes would sample at different rates ('
                         + ', '.join(f'{n} {r:g} Hz' for n, r in rates.items())
                         + '): set sample_rate_hz once, in the /** section')
    notes = []
    for side in ('left', 'right'):
        ctrl = f'{side}_pip'
        if _param(data, ctrl, 'model_file', ''):
            continue                          # the controller reads and checks it itself
        model = {k: _param(data, ctrl, f'model.{k}', _spec_default(controller_node.PARAMETERS,
                                                                    f'model.{k}'))
                 for k in ('a', 'b', 'delay')}
        true = {k: _param(data, 'rover_sim', f'{side}.{k}',
                          _spec_default(sim_node.PARAMETERS, f'{side}.{k}'))
                for k in ('a', 'b', 'delay')}
        gaps = {k: _param(data, 'rover_sim', f'{side}.{k}', 1.0)
                for k in ('gain_mismatch', 'pole_mismatch')}
        if model != true or gaps != {'gain_mismatch': 1.0, 'pole_mismatch': 1.0}:
            notes.append(f'{ctrl}\'s model (a={model["a"]}, b={model["b"]}, delay={model["delay"]}) '
                         f'is not rover_sim\'s true {side} motor (a={true["a"]}, b={true["b"]}, '
                         f'delay={true["delay"]}, gain x{gaps["gain_mismatch"]:g}, '
                         f'poles x{gaps["pole_mismatch"]:g})')
    return notes


#: How long the recorder waits, once it sees odometry's writers, before it lets the
#: lock step start (the writers' side of the match completes a moment later).
MATCH_SETTLE_S = 1.0


class Monitor:
    """An rclpy node in this process that records every sample (like ``ros2 topic echo``).

    Everything it records is stamped (ground truth, joint states with the applied
    drive as effort, odometry, the planner's stamped references), so it is joined
    by stamp afterwards however far behind the recorder runs; its queues are deep
    enough that nothing is dropped.
    """

    DEPTH = 100_000

    def __init__(self, context) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from nav_msgs.msg import Path as PathMsg
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, String

        from pip_rover_common.msgs import quaternion_to_yaw
        from pip_rover_common.ros_util import LATCHED
        self._yaw = quaternion_to_yaw
        self.node = Node('mission_monitor', context=context)
        latched = LATCHED
        self.truth_rows: dict[int, tuple] = {}
        self.joint_rows: dict[int, tuple] = {}
        self.odom_rows: dict[int, tuple] = {}
        self.ref_rows: dict[int, tuple] = {}
        self.truth = (0.0, 0.0, 0.0, 0.0, 0.0)
        self.last_stamp = 0
        self.first_stamp: int | None = None
        self.plan_status: dict | None = None
        self.planned_path = np.zeros((0, 3))
        self.plan_finished = False
        self.controllers: dict[str, dict[str, str]] = {}
        self.sim_status: dict[str, str] = {}
        self.last_message = time.monotonic()
        n = self.node
        self._types = (JointState, Odometry)
        n.create_subscription(JointState, 'plan/wheel_reference', self._on_ref, self.DEPTH)
        self._odom_sub = n.create_subscription(Odometry, 'odom', self._on_odom, self.DEPTH)
        self._pose_sub = n.create_subscription(Odometry, 'pose', self._on_fused, self.DEPTH)
        self.recording = False
        self._matched_at: float | None = None
        self.fused: tuple[float, float, float] | None = None
        n.create_subscription(String, 'plan/status', self._on_status, latched)
        n.create_subscription(Bool, 'plan/finished', self._on_finished, latched)
        n.create_subscription(PathMsg, 'planned_path', self._on_path, latched)
        n.create_subscription(DiagnosticArray, 'diagnostics', self._on_diag, 50)

    def start_recording(self, expect_fused: bool) -> bool:
        """Subscribe to rover_sim's own topics once the odometry's are matched (and its
        fused pose, with fixes).  A lock-step sim waits for this node to subscribe to its
        topics (``fast_wait_nodes``), so tick 0 comes only when every sample will be
        recorded.  Returns whether recording has begun."""
        if self.recording:
            return True
        if self._odom_sub.get_publisher_count() == 0 or (
                expect_fused and self._pose_sub.get_publisher_count() == 0):
            self._matched_at = None
            return False
        # This reader sees the writer before the writer has matched the reader, and a
        # sample published in between would not reach it: give the other side a moment.
        now = time.monotonic()
        self._matched_at = self._matched_at or now
        if now - self._matched_at < MATCH_SETTLE_S:
            return False
        JointState, Odometry = self._types
        self.node.create_subscription(JointState, 'joint_states', self._on_joints, self.DEPTH)
        self.node.create_subscription(Odometry, 'sim/ground_truth', self._on_truth, self.DEPTH)
        self.recording = True
        return True

    @staticmethod
    def _ns(stamp) -> int:
        return stamp.sec * 1_000_000_000 + stamp.nanosec

    def _on_joints(self, msg) -> None:
        self.last_message = time.monotonic()
        if len(msg.velocity) >= 2:
            eff = tuple(msg.effort[:2]) if len(msg.effort) >= 2 else (math.nan, math.nan)
            self.joint_rows[self._ns(msg.header.stamp)] = (msg.velocity[0], msg.velocity[1], *eff)

    def _on_ref(self, msg) -> None:
        self.last_message = time.monotonic()
        self.ref_rows[self._ns(msg.header.stamp)] = (msg.velocity[0], msg.velocity[1])

    def _on_odom(self, msg) -> None:
        self.last_message = time.monotonic()
        p = msg.pose.pose
        self.odom_rows[self._ns(msg.header.stamp)] = (p.position.x, p.position.y,
                                                      self._yaw(p.orientation))

    def _on_fused(self, msg) -> None:
        self.last_message = time.monotonic()
        p = msg.pose.pose
        self.fused = (p.position.x, p.position.y, self._yaw(p.orientation))

    def _on_truth(self, msg) -> None:
        self.last_message = time.monotonic()
        p = msg.pose.pose
        self.truth = (p.position.x, p.position.y, self._yaw(p.orientation),
                      msg.twist.twist.linear.x, msg.twist.twist.angular.z)
        ns = self._ns(msg.header.stamp)
        self.truth_rows[ns] = self.truth
        self.last_stamp = max(self.last_stamp, ns)
        if self.first_stamp is None:
            self.first_stamp = ns

    def _on_status(self, msg) -> None:
        self.plan_status = json.loads(msg.data)

    def _on_finished(self, msg) -> None:
        self.plan_finished = bool(msg.data)

    def _on_path(self, msg) -> None:
        self.planned_path = np.array([[p.pose.position.x, p.pose.position.y,
                                       self._yaw(p.pose.orientation)] for p in msg.poses])

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            name = st.name.split(':')[0]
            if name in ('left_pip', 'right_pip'):
                self.controllers[name[:-4]] = {kv.key: kv.value for kv in st.values}
            elif name == 'rover_sim':
                self.sim_status = {kv.key: kv.value for kv in st.values}

    def at_rest(self) -> bool:
        """The planner says finished: its references are 0 for good and both controllers
        have reported standstill since (their state, not a threshold on noisy speeds)."""
        return self.plan_finished

    @property
    def sim_time_s(self) -> float:
        return 0.0 if self.first_stamp is None else (self.last_stamp - self.first_stamp) * 1e-9

    def rows(self, until_ns: int | None = None) -> np.ndarray:
        """One row per ground-truth sample, the other signals joined by stamp.

        Odometry and joint states share the sample's stamp; the command of sample k
        is the effort reported with sample k + 1; the reference is the latest one
        stamped at or before the sample (in fast mode: the one of the same tick).
        """
        stamps = sorted(t for t in self.truth_rows if until_ns is None or t <= until_ns)
        ref_t = np.array(sorted(self.ref_rows), dtype=np.int64)
        ref_v = np.array([self.ref_rows[t] for t in ref_t]) if ref_t.size else np.zeros((0, 2))
        out = []
        nan3 = (math.nan,) * 3
        for i, ns in enumerate(stamps):
            j = int(np.searchsorted(ref_t, ns + 1_000_000, side='right')) - 1   # 1 ms slack
            ref = tuple(ref_v[j]) if j >= 0 else (0.0, 0.0)
            js = self.joint_rows.get(ns, (math.nan,) * 4)
            nxt = self.joint_rows.get(stamps[i + 1]) if i + 1 < len(stamps) else None
            cmd = nxt[2:4] if nxt else (math.nan, math.nan)
            out.append([(ns - stamps[0]) * 1e-9, *self.truth_rows[ns], *self.odom_rows.get(ns, nan3),
                        *ref, js[0], js[1], *cmd])
        return np.array(out)


def progress(mon: Monitor, wall: float, tty: bool, travelled: float) -> str:
    x, y, yaw = mon.truth[:3]
    line = (f'mission: sim {mon.sim_time_s:6.1f} s, wall {wall:5.1f} s, {travelled:6.2f} m '
            f'travelled, pose ({x:6.2f}, {y:5.2f}, {math.degrees(yaw):6.1f} deg)')
    return ('\r' + line) if tty else line


def run(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.context import Context

    from pip_rover_common.kinematics import DriveGeometry
    from pip_rover_common.procs import spawn, stop_all
    from pip_rover_common.ros_util import make_executor

    from .mission_report import SUMMARY_KEYS, MissionRecord, summarize, table, trim_idle_tail, write_outputs

    config = Path(args.config).resolve()
    data = check_config(config)
    out = Path(args.out)
    logs = out / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    params_file = config
    if args.overrides:
        # One params file for the run, the overrides in the nodes' own sections (which come
        # before /** and /**/<node>), kept with the results.
        specs = node_specs()
        for node, assignments in args.overrides.items():
            section = data.setdefault(node, {}).setdefault('ros__parameters', {})
            for assignment in assignments:
                key, _, text = assignment.partition('=')
                section[key] = override_value(node, key, text, specs[node])
        params_file = (out / 'params.yaml').resolve()
        params_file.write_text(yaml.safe_dump(data, sort_keys=False))
    notes = cross_check(data)
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')})
    fast = not args.realtime
    t_start = time.monotonic()
    procs = {}
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(env['ROS_DOMAIN_ID']))
    ex = make_executor(ctx)
    mon = Monitor(ctx)
    ex.add_node(mon.node)
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    tty = sys.stdout.isatty()
    mode = 'fast lock-step' if fast else 'real time'
    print(f'mission: {config.name}' + (f' with {", ".join(args.set)}' if args.set else '')
          + f', {mode}, ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}, logs in {logs}/',
          flush=True)
    for note in notes:
        print(f'mission: note: {note}', flush=True)
    try:
        for name, pkg, exe, remap in NODES:
            ros_args = ['--params-file', str(params_file)]
            if remap:
                ros_args += ['-r', f'__node:={remap}']
            if name == 'path_planner':
                ros_args += ['-p', 'wait_for_nodes:=[left_pip, right_pip, mission_monitor]']

            if fast:
                ros_args += (['-p', 'fast:=true', '-p', 'fast_timeout_s:=2.0', '-p',
                              'fast_wait_nodes:=[odometry, path_planner, mission_monitor]']
                             if name == 'rover_sim' else ['-p', 'use_sim_time:=true'])
                if remap or name == 'path_planner':  # the controllers and the planner
                    ros_args += ['-p', 'lock_step:=true']
            procs[name] = spawn(pkg, exe, ros_args, env=env, log_path=logs / f'{name}.log')
        last_print = 0.0
        stopped_since = None
        end_stamp = None
        ended = 'at rest'
        travelled, last_xy = 0.0, (0.0, 0.0)
        expect_fused = bool(_param(data, 'odometry', 'fix_topic', ''))
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.02)
            mon.start_recording(expect_fused)
            wall = time.monotonic() - t_start
            for name, p in procs.items():
                if p.poll() is not None:
                    raise MissionError(f'{name} exited with code {p.returncode}; see '
                                       f'{logs / (name + ".log")}')
            travelled += math.hypot(mon.truth[0] - last_xy[0], mon.truth[1] - last_xy[1])
            last_xy = mon.truth[:2]
            if wall - last_print >= (0.5 if tty else 2.0):
                print(progress(mon, wall, tty, travelled), end='' if tty else '\n', flush=True)
                last_print = wall
            if wall > args.timeout:
                raise MissionError(f'not finished after {args.timeout:g} s of wall time')
            if args.max_sim_time is not None and mon.sim_time_s >= args.max_sim_time:
                ended = 'max sim time'
                end_stamp = mon.first_stamp + int(round(args.max_sim_time * 1e9))
                break
            moving = abs(mon.truth[3]) > 1e-4 or abs(mon.truth[4]) > 1e-4
            if mon.at_rest() and not moving:
                stopped_since = stopped_since or time.monotonic()
                if time.monotonic() - stopped_since > (0.3 if fast else 1.0):
                    end_stamp = mon.last_stamp
                    break
            else:
                stopped_since = None
        if stop.is_set():
            raise MissionError('interrupted')
        # Let the recorder drain what is still queued for it.
        t_end = time.monotonic()
        while time.monotonic() - t_end < 2.0 and time.monotonic() - mon.last_message < 0.1:
            ex.spin_once(timeout_sec=0.02)
        wall_time = time.monotonic() - t_start
    finally:
        stop_all(procs.values())
        if tty:
            print()
        ex.shutdown(timeout_sec=1.0)
        mon.node.destroy_node()
        ctx.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    rows = trim_idle_tail(mon.rows(until_ns=end_stamp))
    if mon.plan_status is None or len(rows) < 2 or set(mon.controllers) != {'left', 'right'}:
        raise MissionError(f'the mission recorded too little (see {logs}/)')
    geometry = DriveGeometry(_param(data, 'rover_sim', 'wheel_radius_m', 0.1),
                             _param(data, 'rover_sim', 'track_m', 0.5))
    rec = MissionRecord(rows=rows, plan_status=mon.plan_status,
                        planned_path=mon.planned_path,
                        sample_time_s=1.0 / _param(data, 'rover_sim', 'sample_rate_hz', 20.0),
                        geometry=geometry)
    limits = {s: (_param(data, f'{s}_pip', 'limits.u_min', 0.0),
                  _param(data, f'{s}_pip', 'limits.u_max', 100.0)) for s in ('left', 'right')}
    # Ticks that went on without a command (rover_sim) or without their pose (the planner).
    timeouts = (int(mon.sim_status['lock_step_timeouts'])
                + int(mon.plan_status.get('pose_wait_timeouts') or 0)
                if fast and mon.sim_status else None)
    summary = summarize(rec, controllers=mon.controllers, limits=limits, wall_time_s=wall_time,
                        fused=mon.fused,
                        config=str(config) + ''.join(f' --set {x}' for x in args.set),
                        ended=ended, lock_step_timeouts=timeouts)
    assert tuple(summary) == SUMMARY_KEYS
    files = write_outputs(out, rec, summary)
    print(f'mission: plan {mon.plan_status["status"]}, {mon.plan_status["length_m"]:.2f} m, '
          f'{len(rows)} samples' + ('' if ended == 'at rest' else
                                    f'; cut short at {args.max_sim_time:g} s of sim time'))
    print(table(summary))
    print('mission: wrote ' + ', '.join(str(f) for f in files))
    if timeouts:
        print(f'mission: warning: the lock step went on without a command or a pose '
              f'{timeouts} time(s) (lock-step timeout), so this run is not reproducible; see '
              f'{logs / "rover_sim.log"} and {logs / "path_planner.log"}', file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    from pip_rover_common.cli import run as run_cli
    try:
        return run_cli('mission', lambda a: run(parse_args(a)), argv)
    except MissionError as exc:
        print(f'\nmission: error: {exc}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
