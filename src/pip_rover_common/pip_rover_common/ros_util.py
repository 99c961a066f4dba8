"""rclpy helpers shared by every pip-rover node (not part of the numpy core).

* :func:`run_node`: the one ``main`` of every executable: clean shutdown on
  SIGINT and SIGTERM with the node's ``safe_stop()`` run *before* the context
  goes down (so a last zero command can still be published or written), and a
  one-line error with exit code 2 for a bad configuration.
* :class:`Param` and :func:`declare_spec`: a node's parameters as one declarative
  spec (name, default and so type, description, range, fixed); fixed ones are
  declared read-only, so ``ros2 param describe`` says so and rclpy refuses a set.
* :func:`validated_parameters`: the one way a node takes a parameter change.
* :class:`DiagnosticReporter`: the one way a node reports on ``diagnostics``.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import signal
import sys
import threading
import time
from typing import Any, Callable, Iterable, Iterator, Sequence

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from . import lines, sources
from .params import Param, Renamed, apply_renamed, kind_of

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE
#: History depth of every per-sample publisher (speeds, joint states, commands, references,
#: odometry, ground truth, the fast-mode clock).  A reliable KEEP_LAST writer drops what its
#: history cannot hold, whatever the reader's own depth: with 10, a recorder descheduled for
#: 10 ticks of a fast-mode mission lost samples of every topic.  1000 samples is 50 s at
#: 20 Hz, and costs only memory (the history of a reader that keeps up stays short).
SAMPLE_DEPTH = 1000
#: Latched topics (the last message reaches a late subscriber): plans, status, designs.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


class NodeExit(Exception):
    """Raised by a node to end its process with a one-line message and an exit code."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def steady_clock() -> Clock:
    """A monotonic wall clock, for watchdogs that must not stop with sim time."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def descriptor(p: Param) -> ParameterDescriptor:
    """The ROS descriptor of a spec row: its description, read-only if fixed, its range."""
    text = p.description + (' (fixed at start)' if p.fixed else '')
    desc = ParameterDescriptor(description=text, read_only=p.fixed)
    if p.range is not None and not isinstance(p.default, bool):
        lo, hi = p.range
        if isinstance(p.default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        elif isinstance(p.default, float):
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                            to_value=float(hi), step=0.0)]
    return desc


def declare_spec(node: Node, spec: Sequence[Param],
                 renamed: Sequence[Renamed] = ()) -> dict[str, Any]:
    """Declare every parameter of ``spec`` on ``node``; return their values by name.

    An old name (``renamed``) given at start is read as its new name, with one warning;
    it stays declared, read-only, so that a later set of it is refused rather than lost.
    """
    given = {}
    for r in renamed:
        node.declare_parameter(r.old, None, ParameterDescriptor(
            description=f'renamed {r.new}', dynamic_typing=True, read_only=True))
        value = node.get_parameter(r.old).value
        if value is not None:
            given[r.old] = list(value) if isinstance(value, (list, tuple)) else value
    defaults = {p.name: p.default for p in spec}
    start = apply_renamed(renamed, given, defaults, node.get_logger().warning)
    for p in spec:
        default = start.get(p.name, p.default)
        if p.name in start and kind_of(default) != p.kind:
            raise ValueError(f'parameter {p.name} is {p.kind}, found {kind_of(default)} '
                             f'({default!r}, given as {", ".join(r.old for r in renamed if r.new == p.name)})')
        empty = isinstance(default, (list, tuple)) and len(default) == 0
        node.declare_parameter(p.name, Parameter.Type[p.empty_type.upper()] if empty else default,
                               descriptor(p))
    values = parameter_values(node, [p.name for p in spec])
    for name, value in start.items():      # the new names the old ones gave
        held = values[name]
        if isinstance(value, list):
            value, held = list(value), list(held or [])
        if held != value:                 # the new name was given at start too
            old = [r.old for r in renamed if r.new == name]
            raise ValueError(f'parameters {" and ".join(old)} and {name} are given both: '
                             f'give only {name}')
    return values


def names(spec: Sequence[Param], *, fixed: bool | None = None) -> list[str]:
    """The names in ``spec`` (only the fixed or only the changeable ones, if asked)."""
    return [p.name for p in spec if fixed is None or p.fixed == fixed]


def parameter_values(node: Node, names: Iterable[str],
                     overrides: Sequence[Parameter] = ()) -> dict[str, Any]:
    """Current values of ``names``, with ``overrides`` (a pending change) applied on top.

    A parameter declared with a type and no value (an empty-list default) is None.
    """
    def value(name: str) -> Any:
        try:
            return node.get_parameter(name).value
        except ParameterUninitializedException:
            return None
    values = {n: value(n) for n in names}
    for p in overrides:
        if p.name in values:
            values[p.name] = p.value
    return values


class NodeOwned:
    """Parameters that report the node's state (e.g. the gains in force): a set from
    outside is refused; the node sets them with :meth:`set`."""

    def __init__(self, node: Node, owned: Sequence[str]) -> None:
        self.node, self.owned = node, frozenset(owned)
        self._setting = False

    @contextlib.contextmanager
    def _by_node(self) -> Iterator[None]:
        self._setting = True
        try:
            yield
        finally:
            self._setting = False

    def refuses(self, params: Sequence[Parameter]) -> str | None:
        stuck = [p.name for p in params if p.name in self.owned]
        if stuck and not self._setting:
            return f'{", ".join(stuck)} is set by the node itself (it reports its state)'
        return None

    def set(self, params: list[Parameter]) -> None:
        with self._by_node():
            for result in self.node.set_parameters(params):
                if not result.successful:
                    raise RuntimeError(f'could not update {params[0].name}: {result.reason}')


def validated_parameters(node: Node, spec: Sequence[Param], build: Callable[[dict[str, Any]], Any],
                         apply: Callable[[Any, list[Parameter]], None], *,
                         owned: Sequence[str] = ()) -> NodeOwned:
    """Wire the one way every node takes parameter changes.

    Fixed parameters are read-only, so rclpy refuses a change to them (as it does
    a value outside a range).  Any other change is validated as a whole: ``build``
    gets every parameter of ``spec`` with the change applied and must return the
    new configuration (its ValueError/TypeError message becomes the rejection
    reason, and nothing running changes); once the parameters are set,
    ``apply(config, params)`` puts it in force.  ``owned`` parameters report the
    node's state: refused from outside, set by the node through the returned
    :class:`NodeOwned`.
    """
    all_names = [p.name for p in spec]
    configured = set(all_names) - set(owned)          # what the configuration is built from
    guard = NodeOwned(node, owned)
    pending: dict[str, Any] = {}

    def on_set(params: list[Parameter]) -> SetParametersResult:
        pending.clear()
        why = guard.refuses(params)
        if why is not None:
            return rejected(why)
        if not any(p.name in configured for p in params):
            return accepted()
        try:
            pending['config'] = build(parameter_values(node, all_names, params))
        except (ValueError, TypeError) as exc:
            return rejected(str(exc).splitlines()[0])
        return accepted()

    def post_set(params: list[Parameter]) -> None:
        if 'config' in pending:
            apply(pending.pop('config'), params)

    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(post_set)
    # The configuration the parameters held now make: a held parameter is always valid, so
    # this never raises, and it equals the state in force (the fuzz tests check both).
    node.build_held_configuration = lambda: build(parameter_values(node, all_names))
    return guard


def say(node: Node, said: Iterable[lines.Line]) -> None:
    """Log what a core has to say: its ``(level, text)`` lines (:mod:`.lines`)."""
    log = node.get_logger()
    for level, text in said:
        # One call site per severity: rclpy's logger refuses a site whose severity changes.
        if level == lines.ERROR:
            log.error(text)
        elif level == lines.WARN:
            log.warn(text)
        else:
            log.info(text)


def rejected(reason: str) -> SetParametersResult:
    return SetParametersResult(successful=False, reason=reason)


def accepted() -> SetParametersResult:
    return SetParametersResult(successful=True)


class DiagnosticReporter:
    """How a node reports on ``diagnostics``, in diagnostic_updater's rhythm: at once when
    its state (level and message) changes, and as a summary once a ``period_s`` otherwise.
    A watchdog that fires is news within its sample; a parked rover costs one message a
    second, not one a cycle.  Keep numbers out of the message (they go in the values), or
    every new number is a change of state."""

    def __init__(self, node: Node, name: str, hardware_id: str, period_s: float = 1.0) -> None:
        self.name, self.hardware_id = name, hardware_id
        self.period_ns = int(period_s * 1e9)
        self._pub = node.create_publisher(DiagnosticArray, 'diagnostics', 10)
        self.state: tuple[int, str] | None = None
        self._last_ns: int | None = None

    def changed(self, level: int, message: str) -> bool:
        return (level, message) != self.state

    def since_ns(self) -> float:
        """Steady time since the last report (inf before the first)."""
        return math.inf if self._last_ns is None else time.monotonic_ns() - self._last_ns

    def due(self) -> bool:
        """A summary is due: a period has passed since the last report."""
        return self.since_ns() >= self.period_ns

    def publish(self, stamp, level: int, message: str, values: dict[str, Any],
                hardware_id: str | None = None) -> None:
        self.state = (level, message)
        self._last_ns = time.monotonic_ns()
        self._pub.publish(diagnostic_array(stamp, self.name, hardware_id or self.hardware_id,
                                           level, message, values))


def diagnostic_array(stamp, name: str, hardware_id: str, level: int, message: str,
                     values: dict[str, Any]) -> DiagnosticArray:
    """A node's report: one status, with ``values`` as strings, in a stamped array."""
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status.append(diagnostic_status(name, hardware_id, level, message, values))
    return arr


def diagnostic_status(name: str, hardware_id: str, level: int, message: str,
                      values: dict[str, Any]) -> DiagnosticStatus:
    """A DiagnosticStatus with ``values`` as key-value strings."""
    return DiagnosticStatus(
        level=level, name=name, message=message, hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=(f'{v:.6g}' if isinstance(v, float) else str(v)))
                for k, v in values.items()])


def make_executor(context=None):
    """The executor every pip-rover process spins on.

    rclpy's EventsExecutor (Jazzy's rclpy 7.1 carries it as experimental) runs the
    callbacks from C++ without rebuilding a wait set each time: here it made the
    lock-step mission about 30 % faster.  Where it is missing, the standard
    SingleThreadedExecutor does the same job.  Spin it with ``spin_once`` and a
    timeout, as :func:`run_node` does: its ``spin()`` kept a core busy here.
    """
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def _runner_pid() -> int | None:
    """The PID of the runner that started this node (:func:`procs.spawn`), or None."""
    from .procs import PARENT_ENV
    text = os.environ.get(PARENT_ENV, '')
    return int(text) if text.isdigit() else None


def stop_node(node: Node, executor, prog: str) -> None:
    """The one way a node ends: its ``safe_stop()`` (if it has one) while the context is
    still up, so that a last zero command can go out; then off the executor and destroyed.
    A failing safe stop is reported as ``prog: warning:`` and the node is destroyed anyway."""
    stop_fn = getattr(node, 'safe_stop', None)
    if callable(stop_fn):
        try:
            stop_fn()
        except Exception as exc:  # noqa: BLE001 - shutting down: report and go on
            print(f'{prog}: warning: safe stop failed: {exc}', file=sys.stderr)
    executor.remove_node(node)
    node.destroy_node()


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None, *,
             prog: str) -> int:
    """Create the node, spin it until SIGINT/SIGTERM, then ``safe_stop()`` and shut down.

    rclpy's own signal handlers would shut the context down before the node
    can act, so they are replaced: a signal sets a flag, the spin loop ends,
    ``node.safe_stop()`` (if the node has one) drives outputs to 0 while the
    context is still up, and only then is the node destroyed.
    """
    rclpy.init(args=list(args) if args is not None else None,
               signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def on_signal(signum, frame):       # noqa: ARG001 - signal handler signature
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    code = 0
    executor = make_executor()
    try:
        try:
            node = factory()
        except NodeExit as exc:
            print(f'{prog}: error: {exc}', file=sys.stderr)
            return exc.code
        except (ValueError, TypeError, ParameterException) as exc:   # a bad configuration
            print(f'{prog}: error: {str(exc).splitlines()[0]}', file=sys.stderr)
            return 2
        executor.add_node(node)
        # Everything built so far (modules, numpy, the node) lives as long as the process:
        # frozen, the collector never walks it again, so a full collection in the middle
        # of a sample costs only what was allocated since.
        gc.collect()
        gc.freeze()
        runner = _runner_pid()
        checked = time.monotonic()
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
            if getattr(node, 'finished', False):
                code = getattr(node, 'exit_code', 0)
                break
            if runner is not None and time.monotonic() - checked > 0.2:
                checked = time.monotonic()
                if os.getppid() != runner:
                    print(f'{prog}: the process that started it ({runner}) has gone: stopping',
                          file=sys.stderr)
                    break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            stop_node(node, executor, prog)
        executor.shutdown(timeout_sec=0.5)
        rclpy.try_shutdown()
        for s, h in previous.items():
            signal.signal(s, h)
    return code


class SourceGuard:
    """A wheel-reference source's side of :mod:`pip_rover_common.sources`: while
    disabled it listens to its reference topics, and an ``enabled`` change to true is
    refused while another source drives.

    ``is_enabled()`` is the node's state; call :meth:`update` after it changes (the
    listening starts or stops: an enabled source does not hear its own references).
    """

    def __init__(self, node: Node, sides: Iterable[str], is_enabled: Callable[[], bool]) -> None:
        self.node, self.sides, self.is_enabled = node, list(sides), is_enabled
        self.name = node.get_fully_qualified_name()
        self.sources = sources.ReferenceSources()
        self._subs: list[Any] = []
        node.add_on_set_parameters_callback(self._on_set)
        self.update()

    def _now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def _on_reference(self, msg: Any) -> None:
        if msg.header.frame_id != self.name:
            self.sources.hear(msg.header.frame_id, self._now_ns())

    def driving(self) -> list[str]:
        """The other sources that drive the wheels now."""
        return [s for s in self.sources.active(self._now_ns()) if s != self.name]

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        turning_on = any(p.name == 'enabled' and p.value is True for p in params)
        others = self.driving() if turning_on and not self.is_enabled() else []
        if others:
            return rejected(
                f'{", ".join(sources.describe(s) for s in others)} drives the wheels (wheel '
                f'references within the last {sources.RELEASE_S:g} s): disable it first, wait '
                'for the rover to stop, then enable this one')
        return accepted()

    def update(self) -> None:
        """Listen while disabled, not while enabled."""
        from sensor_msgs.msg import JointState      # only the sources need it
        if self.is_enabled():
            for sub in self._subs:
                self.node.destroy_subscription(sub)
            self._subs.clear()
        elif not self._subs:
            self._subs = [self.node.create_subscription(
                JointState, f'wheel/{s}/reference', self._on_reference, SAMPLE_DEPTH)
                for s in self.sides]
