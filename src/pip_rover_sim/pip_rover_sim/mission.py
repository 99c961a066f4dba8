"""``mission``: the obstacle-avoidance mission on the simulated rover, end to end.

Starts rover_sim, left_pip, right_pip, path_planner and odometry, each as its
own process exactly as ``ros2 run`` would (no launch files), all with the
same ``--params-file``.  Fast lock-step mode by default (the other nodes then
use sim time); ``--realtime`` runs at 20 Hz of wall-clock time.  It records
every topic of the graph to ``mission.mcap`` (rosbag2's MCAP layout), runs until the
plan has finished and both controllers report standstill (or until
``--max-sim-time``, reported as cut short), stops every process cleanly and
writes summary.json, mission.csv, trajectory.png, wheels.png and velocity.png
to ``--out``, built from the messages the bag holds (``mission_report
mission.mcap`` builds them again from the bag).  ``--headless`` runs the same cores
in the same lock step without ROS (:mod:`.headless`): the same mission.csv and summary,
no bag.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import yaml

from .mission_report import MissionRecord
from .mission_report import param as _param

NODES = [  # (process name, package, executable, node class, node-name remap)
    ('rover_sim', 'pip_rover_sim', 'rover_sim', 'pip_rover_sim.sim_node:RoverSimNode', None),
    ('left_pip', 'pip_rover_control', 'pip_controller',
     'pip_rover_control.controller_node:PIPControllerNode', 'left_pip'),
    ('right_pip', 'pip_rover_control', 'pip_controller',
     'pip_rover_control.controller_node:PIPControllerNode', 'right_pip'),
    ('odometry', 'pip_rover_planner', 'odometry', 'pip_rover_planner.odometry_node:OdometryNode',
     None),
    ('path_planner', 'pip_rover_planner', 'path_planner',
     'pip_rover_planner.planner_node:PathPlannerNode', None),
]

class MissionError(RuntimeError):
    """The mission could not be run; one line says why and where to look."""


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    from pip_rover_common.cli import OneLineParser, nonnegative_float, positive_float
    p = OneLineParser(prog='mission', description=__doc__.splitlines()[0])
    p.add_argument('--config', default=None,
                   help='ROS params file for every node (default: config/rover.yaml here, else '
                        'the one installed in pip_rover_sim\'s share/)')
    p.add_argument('--out', default='results', help='output folder (default results/)')
    p.add_argument('--realtime', action='store_true', help='run at 20 Hz of wall-clock time')
    p.add_argument('--in-process', action='store_true',
                   help='run every node in this process, on one executor (the same nodes and '
                        'parameters; the same mission.csv, faster)')
    p.add_argument('--headless', action='store_true',
                   help='run the nodes\' cores in the lock step without ROS (the same '
                        'mission.csv and summary as --in-process, no bag; fast)')
    p.add_argument('--timeout', type=positive_float, default=300.0,
                   help='wall-clock limit in s (default 300)')
    p.add_argument('--max-sim-time', type=positive_float, default=None, metavar='S',
                   help='end the run after S s of sim time, reported as cut short')
    p.add_argument('--set', action='append', default=[], metavar='NODE:NAME=VALUE',
                   help='override one parameter of one node (as -p on its command line; '
                        'repeatable), e.g. path_planner:tracking.mode=open_loop')
    p.add_argument('--pose-fixes', type=nonnegative_float, default=0.0, metavar='HZ',
                   help='absolute pose fixes at HZ, fused by odometry and tracked by the planner '
                        '(sets rover_sim pose_fix.rate_hz, odometry fix_topic, path_planner '
                        'pose_topic pose and frame_id map)')
    args = p.parse_args(argv)
    if args.headless and (args.realtime or args.in_process):
        p.error('--headless runs the lock step without ROS: not with --realtime or --in-process')
    if args.config is None:
        args.config = str(default_config())
    if args.pose_fixes:
        args.set = [f'{node}:{name}={value}' for node, values in
                    pose_fix_overrides(args.pose_fixes).items()
                    for name, value in values.items()] + args.set
    args.overrides = {}
    names = [n for n, *_ in NODES]
    for item in args.set:
        node, sep, assignment = item.partition(':')
        if not sep or '=' not in assignment or node not in names:
            p.error(f'--set {item!r}: expected NODE:NAME=VALUE with NODE one of {names}')
        args.overrides.setdefault(node, []).append(assignment)
    return args


def pose_fix_overrides(rate_hz: float) -> dict[str, dict[str, object]]:
    """Absolute pose fixes at ``rate_hz``, fused by odometry and tracked by the planner."""
    return {'rover_sim': {'pose_fix.rate_hz': float(rate_hz)},
            'odometry': {'fix_topic': 'sim/pose_fix'},
            'path_planner': {'pose_topic': 'pose', 'frame_id': 'map'}}


def default_config() -> Path:
    """``config/rover.yaml`` in the working folder (the source tree), else the copy
    installed with pip_rover_sim (``share/pip_rover_sim/config/rover.yaml``)."""
    here = Path('config/rover.yaml')
    if here.is_file():
        return here
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory('pip_rover_sim')) / 'config' / 'rover.yaml'


def check_config(path: Path) -> dict:
    from pip_rover_common.fileio import load_yaml, read_text
    data = load_yaml(read_text(path, 'a params file'), f'config {path}')
    if not isinstance(data, dict):
        raise ValueError(f'config {path} must map node names to ros__parameters')
    names = {k.split('/')[-1] for k in data}
    missing = [n for n in ('rover_sim', 'left_pip', 'right_pip', 'path_planner', 'odometry')
               if n not in names]
    if missing:
        raise ValueError(f'config {path} has no section for {missing}')
    return data



def node_specs() -> dict[str, list]:
    """Each mission node's parameter spec (the modules that state them import no ROS)."""
    from pip_rover_control import controller_spec
    from pip_rover_hw.device_proc import LOOP_PARAMETERS
    from pip_rover_planner import odometry_spec, planner_spec

    from . import sim_spec
    return {'rover_sim': LOOP_PARAMETERS + sim_spec.PARAMETERS,
            'left_pip': controller_spec.PARAMETERS, 'right_pip': controller_spec.PARAMETERS,
            'path_planner': planner_spec.PARAMETERS, 'odometry': odometry_spec.PARAMETERS}


def node_renamed() -> dict[str, list]:
    """The old parameter names each mission node still reads (with a warning)."""
    from pip_rover_planner import odometry_spec, planner_spec
    return {'path_planner': planner_spec.RENAMED, 'odometry': odometry_spec.RENAMED}


def override_value(node: str, name: str, text: str, spec) -> object:
    """``--set NODE:NAME=TEXT`` read as the parameter's own type: a number as Python reads
    one (``1e1``, ``0.5``; an integer for a real one is taken as real), a string as given
    (``on`` stays ``on``), a boolean as true or false, a list as YAML; then within the
    parameter's range.  ValueError (one line) for an unknown name, a wrong type, a number
    that is not finite, or one out of range."""
    param = next((p for p in spec if p.name == name), None)
    if param is None:
        raise ValueError(f'--set {node}:{name}: {node} has no parameter {name!r}')
    d = param.default
    kind = type(d).__name__
    try:
        if isinstance(d, bool):
            value = {'true': True, 'false': False}[text.strip().lower()]
        elif isinstance(d, int):
            x = float(text)
            if not x.is_integer():
                raise ValueError
            value = int(x)
        elif isinstance(d, float):
            value = float(text)
            if not math.isfinite(value):
                raise ValueError
        elif isinstance(d, str):
            value = text
        else:
            value = yaml.safe_load(text)
            if not isinstance(value, list):
                raise ValueError
    except (KeyError, ValueError, OverflowError, yaml.YAMLError):
        raise ValueError(f'--set {node}:{name}={text}: expected a {"finite " if kind == "float" else ""}'
                         f'{kind}') from None
    if param.range is not None and not isinstance(value, (bool, list, str)):
        lo, hi = param.range
        if not lo <= value <= hi:
            raise ValueError(f'--set {node}:{name}={text}: must be within [{lo:g}, {hi:g}]')
    return value


def cross_check(data: dict) -> list[str]:
    """What the params file gives one node and contradicts in another.

    Raises ValueError (one line) if the nodes would sample at different rates;
    returns one note per wheel whose controller's model is not rover_sim's true
    motor (a reality gap may be meant, so it is said, not refused).
    """
    rates = {n: float(_param(data, n, 'sample_rate_hz'))
             for n in ('rover_sim', 'left_pip', 'right_pip', 'path_planner')}
    if len(set(rates.values())) > 1:
        raise ValueError('the nodes would sample at different rates ('
                         + ', '.join(f'{n} {r:g} Hz' for n, r in rates.items())
                         + '): set sample_rate_hz once, in the /** section')
    if _param(data, 'path_planner', 'enabled') is False:
        raise ValueError('path_planner:enabled is false: no node would send the wheels a '
                         'reference, so the mission could not move; enable the planner')
    notes = []
    for side in ('left', 'right'):
        ctrl = f'{side}_pip'
        if _param(data, ctrl, 'model_file'):
            continue                          # the controller reads and checks it itself
        model = {k: _param(data, ctrl, f'model.{k}') for k in ('a', 'b', 'delay')}
        true = {k: _param(data, 'rover_sim', f'{side}.{k}') for k in ('a', 'b', 'delay')}
        gaps = {k: _param(data, 'rover_sim', f'{side}.{k}')
                for k in ('gain_mismatch', 'pole_mismatch')}
        if model != true or gaps != {'gain_mismatch': 1.0, 'pole_mismatch': 1.0}:
            notes.append(f'{ctrl}\'s model (a={model["a"]}, b={model["b"]}, delay={model["delay"]}) '
                         f'is not rover_sim\'s true {side} motor (a={true["a"]}, b={true["b"]}, '
                         f'delay={true["delay"]}, gain x{gaps["gain_mismatch"]:g}, '
                         f'poles x{gaps["pole_mismatch"]:g})')
    return notes


#: A graph that has not sent its first sample after this long (wall time) is stuck ...
START_LIMIT_S = 60.0
#: ... and so is a lock step whose last this many ticks each timed out.
STALLED_TICKS = 3

#: Which node waits for which before it says ready (``wait_for_nodes``, the rule of
#: :mod:`pip_rover_common.readiness`): the nodes that read its topics.  rover_sim, the
#: clock, steps only once these also say ready; the planner sends no reference before.
WAIT_FOR = {
    'rover_sim': ['left_pip', 'right_pip', 'odometry', 'path_planner', 'mission_monitor'],
    'left_pip': ['rover_sim', 'path_planner', 'mission_monitor'],
    'right_pip': ['rover_sim', 'path_planner', 'mission_monitor'],
    'odometry': ['path_planner', 'mission_monitor'],
    'path_planner': ['left_pip', 'right_pip', 'mission_monitor'],
}

#: Every topic of the mission's graph, as the bag records it: (topic, type, latched).
#: ``pose`` (with fixes) and ``/clock`` (fast mode) are added when the graph has them; the
#: mission warns of any topic the graph carries that is left out, and a test checks it.
GRAPH_TOPICS = [
    ('/wheel/left/reference', 'sensor_msgs/msg/JointState', False),
    ('/wheel/right/reference', 'sensor_msgs/msg/JointState', False),
    ('/wheel/left/command', 'sensor_msgs/msg/JointState', False),
    ('/wheel/right/command', 'sensor_msgs/msg/JointState', False),
    ('/wheel/left/closed_loop', 'pip_rover_interfaces/msg/ClosedLoop', True),
    ('/wheel/right/closed_loop', 'pip_rover_interfaces/msg/ClosedLoop', True),
    ('/odom', 'nav_msgs/msg/Odometry', False),
    ('/trajectory', 'nav_msgs/msg/Path', False),
    ('/tf', 'tf2_msgs/msg/TFMessage', False),
    ('/obstacle', 'geometry_msgs/msg/PolygonStamped', False),
    ('/obstacle/current', 'geometry_msgs/msg/PolygonStamped', True),
    ('/planned_path', 'nav_msgs/msg/Path', True),
    ('/plan/markers', 'visualization_msgs/msg/MarkerArray', True),
    ('/plan/status', 'pip_rover_interfaces/msg/PlanStatus', True),
    ('/plan/finished', 'std_msgs/msg/Bool', True),
    ('/plan/wheel_reference', 'sensor_msgs/msg/JointState', False),
    ('/plan/sample', 'pip_rover_interfaces/msg/PlanSample', False),
    ('/graph/ready', 'pip_rover_interfaces/msg/NodeReady', True),
    ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', False),
    ('/rosout', 'rcl_interfaces/msg/Log', False),
    ('/parameter_events', 'rcl_interfaces/msg/ParameterEvent', False),
]
#: rover_sim's own topics.
SIM_TOPICS = [
    ('/joint_states', 'sensor_msgs/msg/JointState', False),
    ('/sim/ground_truth', 'nav_msgs/msg/Odometry', False),
    ('/wheel/left/speed', 'sensor_msgs/msg/JointState', False),
    ('/wheel/right/speed', 'sensor_msgs/msg/JointState', False),
    ('/sim/pose_fix', 'geometry_msgs/msg/PoseWithCovarianceStamped', False),   # rate 0: none
    ('/io/statistics', 'pip_rover_interfaces/msg/IOStatistics', False),
]
#: rover_sim's topics in fast mode only.
FAST_TOPICS = [
    ('/clock', 'rosgraph_msgs/msg/Clock', False),
    ('/sim/lock_step', 'pip_rover_interfaces/msg/LockStep', True),
]


class Monitor:
    """An rclpy node in this process that records every topic of the graph to the bag
    (``bag``; None: nothing written) and builds the mission's record from the same
    messages (:class:`~.mission_report.MissionLog`): what the bag holds is what the
    mission reports, and ``mission_report`` rebuilds it.  Its queues are deep enough
    that nothing is dropped.  Receive times are sim time in fast mode (the newest
    ``/clock``), wall-clock time in real time.
    """

    DEPTH = 100_000

    def __init__(self, context, *, bag: Path | None, fast: bool, with_fixes: bool) -> None:
        from rclpy.node import Node

        from pip_rover_common.msgs import stamp_to_ns

        from .bag import BagWriter, QoS
        from .mission_report import LOG_TOPICS, MissionLog
        from .record import Recorder
        self.node = Node('mission_monitor', context=context)
        self.log = MissionLog()
        self.sim_now_ns = 0
        self._stamp_to_ns = stamp_to_ns
        self.with_fixes = with_fixes
        taps = dict(self.log.handlers)
        taps['/clock'] = self._on_clock
        taps['/graph/ready'] = self._on_ready
        self.waiting: dict[str, list[str]] = {}     # node: what it waits for (graph/ready)
        self.recorder = Recorder(self.node, BagWriter(bag) if bag is not None else None,
                                 clock=(lambda: self.sim_now_ns) if fast else time.time_ns,
                                 taps=taps)
        self._qos = {False: QoS(depth=self.DEPTH),
                     True: QoS(durability='transient_local', depth=self.DEPTH)}
        sim = SIM_TOPICS + (FAST_TOPICS if fast else [])
        graph = GRAPH_TOPICS + ([('/pose', 'nav_msgs/msg/Odometry', False)] if with_fixes else [])
        assert set(LOG_TOPICS) - {'/pose', '/sim/lock_step'} <= {t for t, *_ in graph + sim}
        if bag is None:
            # Nothing is written: only what the record is built from is listened to (a topic
            # heard for nothing costs a callback a message, and /tf is built only if heard),
            # and who waits for what, to say why a graph does not start.
            graph = [t for t in graph if t[0] in LOG_TOPICS or t[0] == '/graph/ready']
            sim = [t for t in sim if t[0] in LOG_TOPICS]
        for topic, type_name, latched in graph + sim:
            self.recorder.record(topic, type_name, self._qos[latched])
        # Every subscription is made: the nodes that wait for this one (WAIT_FOR) see it.
        from pip_rover_common.readiness import Readiness
        self.readiness = Readiness(self.node, [])

    def _on_clock(self, msg) -> None:
        self.sim_now_ns = self._stamp_to_ns(msg.clock)

    def _on_ready(self, msg) -> None:
        self.waiting[msg.node] = [] if msg.ready else list(msg.waiting_for)

    def graph_topics(self) -> set[str]:
        """The topics the graph carries now, as this node sees them."""
        return {name for name, _types in self.node.get_topic_names_and_types()}

    def begin(self, metadata: dict[str, str]) -> None:
        """The mission's record as it starts, flushed to the bag at once (the reader takes
        the last record of the name: the one ``close`` adds, when it does)."""
        from .mission_report import MISSION_METADATA
        w = self.recorder.writer
        if w is not None:
            w.add_metadata(MISSION_METADATA, metadata)
            w.flush()

    def close(self, metadata: dict[str, str] | None) -> None:
        """Stop recording; with ``metadata``, add the mission's record to the bag first."""
        from .mission_report import MISSION_METADATA
        w = self.recorder.writer
        if w is not None and metadata is not None and not w.closed and w.error is None:
            w.add_metadata(MISSION_METADATA, metadata)
        self.recorder.close()


def node_arguments(name: str, remap: str | None, params_file: Path, fast: bool,
                   wait_for: dict[str, list[str]] | None = None) -> list[str]:
    """One mission node's ROS arguments (what follows ``--ros-args``): the same in a
    process of its own and in this one.  ``wait_for``: who waits for whom (default
    :data:`WAIT_FOR`, the mission's graph)."""
    args = ['--params-file', str(params_file)]
    if remap:
        args += ['-r', f'__node:={remap}']
    args += ['-p', f'wait_for_nodes:=[{", ".join((wait_for or WAIT_FOR)[remap or name])}]']
    if fast:
        args += (['-p', 'fast:=true', '-p', 'fast_timeout_s:=2.0'] if name == 'rover_sim'
                 else ['-p', 'use_sim_time:=true'])
        if remap:                                # the controllers
            args += ['-p', 'lock_step:=true']
    return args


@dataclass
class Setup:
    """A mission's configuration, checked: the params file every node gets, and what it
    says to the user."""

    config: Path
    data: dict
    params_file: Path
    notes: list[str]
    label: str


def prepare(config: Path, overrides: dict[str, dict[str, object]], out: Path,
            label_extra: str = '') -> Setup:
    """Check the params file, put ``overrides`` (node -> {name: value}) in the nodes' own
    sections (which come before ``/**`` and ``/**/<node>``) of one params file for the run,
    kept in ``out`` with the results, and cross-check the nodes.  ValueError (one line) if
    the configuration cannot run."""
    config = Path(config).resolve()
    data = check_config(config)
    params_file = config
    if overrides:
        for node, values in overrides.items():
            data.setdefault(node, {}).setdefault('ros__parameters', {}).update(values)
        out.mkdir(parents=True, exist_ok=True)
        params_file = (out / 'params.yaml').resolve()
        params_file.write_text(yaml.safe_dump(data, sort_keys=False))
    return Setup(config=config, data=data, params_file=params_file, notes=cross_check(data),
                 label=str(config) + label_extra)


class ProcessGraph:
    """Each node in a process of its own, started as ``ros2 run`` starts it."""

    mode = 'a process per node'

    def __init__(self, setup: Setup, fast: bool, logs: Path) -> None:
        self.setup, self.fast, self.logs = setup, fast, logs
        self.procs: dict = {}

    def start(self, ctx, executor) -> None:   # noqa: ARG002 - the nodes have their own
        from pip_rover_common.procs import spawn
        for name, pkg, exe, _cls, remap in NODES:
            self.procs[name] = spawn(pkg, exe, node_arguments(name, remap, self.setup.params_file,
                                                              self.fast),
                                     log_path=self.logs / f'{name}.log')

    def check(self) -> None:
        for name, p in self.procs.items():
            if p.poll() is None:
                continue
            log = self.logs / (name + '.log')
            if p.returncode == 2:        # the node refused its parameters: the user's to fix
                lines = [ln for ln in log.read_text(errors='replace').splitlines() if ln.strip()]
                raise ValueError(f'{name} refused its parameters: '
                                 + (lines[-1] if lines else f'see {log}'))
            raise MissionError(f'{name} exited with code {p.returncode}; see {log}')

    def stop(self) -> None:
        from pip_rover_common.procs import stop_all
        stop_all(self.procs.values())


class InProcessGraph:
    """Every node in this process, on the mission's executor: the same node classes with
    the same arguments, so no process start-up and no wake-ups across processes.  The
    nodes' log goes to ``logs/nodes.log`` (the terminal keeps the mission's progress)."""

    mode = 'in process'

    def __init__(self, setup: Setup, fast: bool, logs: Path) -> None:
        self.setup, self.fast, self.logs = setup, fast, logs
        self.nodes: dict = {}
        self.log_path = logs / 'nodes.log'
        self._stderr: int | None = None
        self._executor = None

    def start(self, ctx, executor) -> None:
        import importlib

        from rclpy.exceptions import ParameterException

        from pip_rover_common.ros_util import NodeExit
        self._executor = executor
        sys.stderr.flush()
        self._stderr = os.dup(2)
        with open(self.log_path, 'w') as log:
            os.dup2(log.fileno(), 2)          # rcutils logs to stderr: here, the nodes' log
        for name, _pkg, _exe, cls, remap in NODES:
            module, _, attr = cls.partition(':')
            factory = getattr(importlib.import_module(module), attr)
            args = ['--ros-args', *node_arguments(name, remap, self.setup.params_file, self.fast)]
            try:
                node = factory(context=ctx, cli_args=args)
            except (NodeExit, ValueError, TypeError, ParameterException) as exc:
                # The node refused its parameters: the user's to fix, one line, exit 2.
                raise ValueError(f'{name} refused its parameters: '
                                 f'{str(exc).splitlines()[0]}') from None
            self.nodes[name] = node
            executor.add_node(node)
        # As run_node does in each node's process: what is built so far lives as long as the
        # mission, and frozen, the collector does not walk it again (unfrozen at the end).
        gc.collect()
        gc.freeze()

    def check(self) -> None:
        for name, node in self.nodes.items():
            if getattr(node, 'finished', False):
                raise MissionError(f'{name} stopped (code {getattr(node, "exit_code", 0)}); see '
                                   f'{self.log_path}')

    def stop(self) -> None:
        try:
            from pip_rover_common.ros_util import stop_node
            for name, node in reversed(self.nodes.items()):
                stop_node(node, self._executor, f'mission: {name}')
        finally:
            self.nodes.clear()
            gc.unfreeze()
            if self._stderr is not None:
                sys.stderr.flush()
                os.dup2(self._stderr, 2)
                os.close(self._stderr)
                self._stderr = None


@dataclass
class Outcome:
    """What one mission gave: its record and summary, and how it ran."""

    record: MissionRecord
    summary: dict
    samples: int
    start_wall_s: float        # from the start to the first sample
    plan_status: dict
    graph_topics: set[str]     # what the graph carried at the end
    recorded_topics: set[str]  # what the bag records


def run_mission(setup: Setup, *, in_process: bool = False, fast: bool = True,
                out: Path = Path('results'), bag: Path | None = None, timeout_s: float = 300.0,
                max_sim_time: float | None = None, stop: threading.Event | None = None,
                progress: Callable[[str], None] | None = None, tty: bool = False) -> Outcome:
    """Run the mission of ``setup`` (the graph in processes or in this one) to its end,
    recording every topic to ``bag`` (None: no bag), and return its record and summary,
    built from the same messages (nothing else written).  MissionError if it cannot."""
    import rclpy
    from rclpy.context import Context

    from pip_rover_common.ros_util import make_executor

    from .mission_report import mission_metadata, report

    data = setup.data
    logs = out / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    domain = mission_environment()
    stop = stop or threading.Event()
    t_start = time.monotonic()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    ex = make_executor(ctx)
    mon = Monitor(ctx, bag=bag, fast=fast,
                  with_fixes=bool(_param(data, 'odometry', 'fix_topic')))
    log = mon.log
    # The mission's record as it starts (ended: not yet), so that a bag cut short holds it.
    mon.begin(mission_metadata(params=data, config=setup.label, ended='', end_stamp_ns=None,
                               wall_time_s=None, fast=fast))
    ex.add_node(mon.node)
    graph = (InProcessGraph if in_process else ProcessGraph)(setup, fast, logs)
    metadata = None
    try:
        graph.start(ctx, ex)
        last_print = 0.0
        end_stamp = None
        ended = 'at rest'
        first_sample_wall = None
        travelled, last_xy = 0.0, (0.0, 0.0)
        while not stop.is_set():
            spin_for(ex, 0.01)
            wall = time.monotonic() - t_start
            if first_sample_wall is None and log.first_stamp is not None:
                first_sample_wall = wall
            graph.check()
            if mon.recorder.error is not None:
                raise MissionError(f'the bag: {mon.recorder.error}')
            travelled += math.hypot(log.truth[0] - last_xy[0], log.truth[1] - last_xy[1])
            last_xy = log.truth[:2]
            if progress is not None and wall - last_print >= (0.5 if tty else 2.0):
                progress(progress_line(log, wall, tty, travelled))
                last_print = wall
            if wall > timeout_s:
                raise MissionError(f'not finished after {timeout_s:g} s of wall time')
            if first_sample_wall is None and wall > START_LIMIT_S:
                waiting = {n: w for n, w in mon.waiting.items() if w}
                raise MissionError(f'no sample after {START_LIMIT_S:g} s: the graph is not ready ('
                                   + ('; '.join(f'{n} waits for {", ".join(w)}'
                                                for n, w in sorted(waiting.items()))
                                      or 'no node said what it waits for') + ')')
            if fast and log.lock_step_stalled(STALLED_TICKS):
                raise MissionError(f'the lock step made no progress: {STALLED_TICKS} ticks in a '
                                   'row went on without their commands (a controller is gone, '
                                   'or waits for references no node sends)')
            if max_sim_time is not None and log.sim_time_s >= max_sim_time:
                ended = 'max sim time'
                end_stamp = log.first_stamp + int(round(max_sim_time * 1e9))
                break
            if log.at_rest():
                end_stamp = log.finished_stamp      # a sample: the same in every run
                break
        if stop.is_set():
            raise MissionError('interrupted')
        # Let the recorder take what is still on its way, up to the last sample.
        t_end = time.monotonic()
        while not log.complete(end_stamp, fast) and time.monotonic() - t_end < 2.0:
            spin_for(ex, 0.01)
        wall_time = time.monotonic() - t_start
        graph_topics = mon.graph_topics()
        metadata = mission_metadata(params=data, config=setup.label, ended=ended,
                                    end_stamp_ns=end_stamp, wall_time_s=wall_time, fast=fast)
    finally:
        try:
            mon.close(metadata)          # the bag is complete, with or without the record
        finally:
            try:
                graph.stop()
            finally:
                ex.shutdown(timeout_sec=1.0)
                mon.node.destroy_node()
                ctx.try_shutdown()
    try:
        rec, summary = report(log, metadata)
    except ValueError as exc:
        where = graph.log_path if in_process else f'{logs}/'
        raise MissionError(f'{exc} (see {where})') from None
    return Outcome(record=rec, summary=summary, samples=rec.rows.shape[0],
                   start_wall_s=first_sample_wall or wall_time, plan_status=log.plan_status,
                   graph_topics=graph_topics, recorded_topics=set(mon.recorder.types))


def mission_environment() -> int:
    """The network rule for this process and the nodes it starts: DDS stays on this host,
    on ``ROS_DOMAIN_ID`` (one of its own if unset).  Returns the domain."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
    return int(os.environ['ROS_DOMAIN_ID'])


def spin_for(executor, seconds: float) -> None:
    """Spin ``executor`` for about ``seconds`` (one callback per ``spin_once``)."""
    end = time.monotonic() + seconds
    while True:
        executor.spin_once(timeout_sec=seconds)
        if time.monotonic() >= end:
            return


def progress_line(log, wall: float, tty: bool, travelled: float) -> str:
    x, y, yaw = log.truth[:3]
    line = (f'mission: sim {log.sim_time_s:6.1f} s, wall {wall:5.1f} s, {travelled:6.2f} m '
            f'travelled, pose ({x:6.2f}, {y:5.2f}, {math.degrees(yaw):6.1f} deg)')
    return ('\r' + line) if tty else line


def run(args: argparse.Namespace) -> int:
    from .mission_report import table, write_outputs

    out = Path(args.out)
    specs = node_specs()
    overrides: dict[str, dict[str, object]] = {}
    for node, assignments in args.overrides.items():
        for assignment in assignments:
            key, _, text = assignment.partition('=')
            overrides.setdefault(node, {})[key] = override_value(node, key, text, specs[node])
    setup = prepare(Path(args.config), overrides, out, ''.join(f' --set {x}' for x in args.set))
    if args.headless:
        return run_headless_command(setup, out, args)
    fast = not args.realtime
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    tty = sys.stdout.isatty()
    graph = InProcessGraph if args.in_process else ProcessGraph
    logs = out / 'logs' / ('nodes.log' if args.in_process else '')
    print(f'mission: {setup.config.name}' + (f' with {", ".join(args.set)}' if args.set else '')
          + f', {"fast lock-step" if fast else "real time"}, {graph.mode}, '
          f'ROS_DOMAIN_ID={mission_environment()}, '
          f'logs in {logs}', flush=True)
    for note in setup.notes:
        print(f'mission: note: {note}', flush=True)
    try:
        result = run_mission(setup, in_process=args.in_process, fast=fast, out=out,
                             bag=out / 'mission.mcap', timeout_s=args.timeout,
                             max_sim_time=args.max_sim_time, stop=stop,
                             progress=lambda line: print(line, end='' if tty else '\n', flush=True),
                             tty=tty)
    finally:
        if tty:
            print()
        for s, h in old.items():
            signal.signal(s, h)
    summary = result.summary
    files = write_outputs(out, result.record, summary)
    print(plan_line(result.plan_status, result.samples, summary, args.max_sim_time))
    print(table(summary))
    print('mission: wrote ' + ', '.join(str(f) for f in [out / 'mission.mcap', *files]))
    missing = sorted(result.graph_topics - result.recorded_topics)
    if missing:
        print(f'mission: warning: the graph carried topics the bag does not record: {missing}',
              file=sys.stderr)
    timeouts = summary['lock_step_timeouts']
    if timeouts:
        print(f'mission: warning: the lock step went on without a command or a pose '
              f'{timeouts} time(s) (lock-step timeout), so this run is not reproducible; see '
              f'{logs}', file=sys.stderr)
    return 0


def plan_line(status: dict, samples: int, summary: dict, max_sim_time: float | None) -> str:
    """The run's one line: its plan, and how it ended if not at the goal."""
    return (f'mission: plan {status["status"]}, {status["length_m"]:.2f} m, {samples} samples'
            + (f'; cut short at {max_sim_time:g} s of sim time'
               if summary['ended'] != 'at rest' else '')
            + (f'; stopped short of the goal: {summary["stop_reason"]}'
               if summary['stop_reason'] else ''))


def run_headless_command(setup: Setup, out: Path, args: argparse.Namespace) -> int:
    """``mission --headless``: the same outputs as the graph's, but the bag."""
    from .headless import run_headless
    from .mission_report import report, table, write_outputs
    print(f'mission: {setup.config.name}' + (f' with {", ".join(args.set)}' if args.set else '')
          + ', headless lock step (no ROS, no bag)', flush=True)
    for note in setup.notes:
        print(f'mission: note: {note}', flush=True)
    tty = sys.stdout.isatty()

    def progress(log, wall: float) -> None:
        line = (f'mission: sim {log.sim_time_s:6.1f} s, wall {wall:5.1f} s, pose '
                f'({log.truth[0]:6.2f}, {log.truth[1]:5.2f})')
        print(('\r' + line) if tty else line, end='' if tty else '\n', flush=True)
    out.mkdir(parents=True, exist_ok=True)
    try:
        result = run_headless(setup.data, config=setup.label, max_sim_time=args.max_sim_time,
                              progress=progress, wall_timeout_s=args.timeout)
    except RuntimeError as exc:
        raise MissionError(str(exc)) from None
    finally:
        if tty:
            print()
    rec, summary = report(result.log, result.metadata)
    files = write_outputs(out, rec, summary)
    status = result.log.plan_status
    print(plan_line(status, rec.rows.shape[0], summary, args.max_sim_time))
    print(table(summary))
    print('mission: wrote ' + ', '.join(str(f) for f in files))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    from pip_rover_common.cli import run as run_cli
    try:
        return run_cli('mission', lambda a: run(parse_args(a)), argv)
    except MissionError as exc:
        # After a progress line still open on a terminal, the error starts a line of its own.
        print(('\n' if sys.stdout.isatty() else '') + f'mission: error: {exc}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
