"""The real-time device loop, in a process of its own that never calls DDS (no rclpy).

Why a process: rclpy calls into the middleware with the GIL held (``rcl_publish``,
``rcl_take``).  When Fast DDS blocks in such a call (about 1 s after a subscriber
is killed with -9; tens of milliseconds while a new participant is being matched),
every Python thread of the process stops with it, so a sample loop and its
watchdog in a thread of the ROS node stop too.  Here the sample clock, the device,
the command watchdog and the motors' safe state live in a child process; the node
only relays messages.  If the node stalls, the watchdog still stops the motors
after ``timeout_samples``; if the node dies, the child drives 0 and exits.

Protocol (``multiprocessing`` pipes, pickled tuples; the child never blocks on
the node: a record that does not fit in the pipe is dropped and counted):

* node -> child: ``('cmd', side, value, stamp_ns)`` (the stamp of the sample the
  command answers, as the controller sent it), ``('config', obj)``, ``('enable', bool)``
  (motors on, or held at 0: a lifecycle node's activate and deactivate), ``('stop',)``;
* child -> node: ``('ready', info)`` or ``('fatal', message)`` once at start, then
  ``('sample', Sample)`` at every sampling instant, ``('status', dict)`` once a
  second and at once when a watchdog holds or lets go a motor, ``('error', message)`` on
  a device error, ``('warn', message)`` (the real-time priority could not be set),
  ``('stopped', reason)`` at the end (``'SIGTERM'`` when a signal stopped it, as a
  process group's stop does; else ``''``).

A device implements :class:`Device`; :class:`DeviceUnavailable` at open is fatal
(the node exits with code 1), :class:`DeviceIOError` is retried with backoff.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Callable, NamedTuple, Protocol

from pip_rover_common import validate as v
from pip_rover_common.params import JOINT_NAMES, SAMPLE_RATE_HZ, Param, build, check, rows, setting

from .io_core import Backoff, CommandGate, DeadlineLoop, LoopStats, Tick, loop_figures

SIDES = ('left', 'right')


class DeviceUnavailable(RuntimeError):
    """The device cannot be opened at all (library, driver or hardware missing)."""


class DeviceIOError(RuntimeError):
    """A read or write failed on an open device; the loop retries with backoff."""


class Device(Protocol):
    """What the loop needs from a device (the U12 backend, the simulated plant)."""

    def open(self) -> str: ...                         # a one-line description
    def read(self, periods: int) -> tuple[tuple[float, float], tuple[float, ...]]: ...
    def write(self, left: float, right: float) -> None: ...
    def configure(self, config: Any) -> None: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class LoopConfig:
    """The loop's fixed settings (from the I/O node's parameters)."""

    period_s: float = 1.0 / SAMPLE_RATE_HZ.default    # from sample_rate_hz
    timeout_samples: int = setting(2, 'drive a motor at 0 after this many sample periods '
                                   'without a valid command', range=(1, 1000), fixed=True,
                                   name='command_timeout_samples')
    u_min: float = setting(0.0, 'lowest valid command', unit='%', range=(-100.0, 100.0),
                           fixed=True, name='command_min')
    u_max: float = setting(100.0, 'highest valid command', unit='%', range=(-100.0, 100.0),
                           fixed=True, name='command_max')
    spin_s: float = setting(0.001, 'busy-wait this long before each deadline (sampling '
                            'precision)', unit='s', range=(0.0, 0.01), fixed=True)
    command_wait_s: float = setting(0.015, 'after publishing a sample, wait this long at most '
                                    'for both commands before the rest of the sample (joint '
                                    'states; wheel_io: the drive write)', unit='s',
                                    range=(0.0, 1.0), fixed=True)
    #: The kernel's range is the authority (1..99 on Linux), and a priority it refuses is
    #: a warning, not an error (:func:`set_realtime_priority`).
    thread_priority: int = setting(50, 'SCHED_FIFO priority of the real-time device loop (as '
                                   'ros2_control\'s thread_priority; 0: the default '
                                   'scheduler)', range=(0, 99), fixed=True)
    retry_initial_s: float = setting(0.1, 'first retry delay after a device error', unit='s',
                                     range=(0.001, 60.0), fixed=True)
    retry_max_s: float = setting(2.0, 'longest retry delay after device errors', unit='s',
                                 range=(0.001, 600.0), fixed=True)
    #: Whether the motors take commands from the start (a lifecycle node starts held at 0
    #: and enables them on ``activate``: the ``('enable', bool)`` record).
    start_enabled: bool = True

    def __post_init__(self) -> None:
        check(self)
        # Checked here, in the node, so that a bad value is a one-line error before
        # the device process starts, not a dead child.  The loop's own parts check
        # their settings: building them once is the check.
        DeadlineLoop(self.period_s, spin_s=self.spin_s)
        CommandGate(u_min=self.u_min, u_max=self.u_max, timeout_samples=self.timeout_samples)
        Backoff(initial_s=self.retry_initial_s, max_s=self.retry_max_s)


#: The loop's parameters, shared by both I/O nodes (and the headless mission); all fixed
#: at start.
LOOP_PARAMETERS: list[Param] = [SAMPLE_RATE_HZ, *rows(LoopConfig), JOINT_NAMES]


def loop_config(values: dict[str, Any]) -> LoopConfig:
    """The loop's settings from :data:`LOOP_PARAMETERS` values (ValueError if invalid)."""
    return build(LoopConfig, values, period_s=1.0 / values['sample_rate_hz'])


def set_realtime_priority(priority: int) -> str | None:
    """Run this process under SCHED_FIFO at ``priority``; why not, if it cannot.

    ros2_control's ``thread_priority`` convention: the real-time loop asks for it
    and carries on under the default scheduler, with a warning, where it is not
    allowed.  Only the device process does this: it is one thread, with no
    middleware threads that a FIFO priority could starve.
    """
    if priority <= 0:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        reason = getattr(exc, 'strerror', None) or str(exc)
        return (f'could not run the device loop at real-time priority {priority} '
                f'({reason}): grant an rtprio limit (see docs/design.md, Timing) or set thread_priority:=0; '
                f'continuing under the default scheduler')
    return None


class Sample(NamedTuple):
    """One sampling instant as the device saw it (a NamedTuple, as :class:`.io_core.Tick`).

    ``stamp_ns`` is the sample's identity: its sampling instant ``t0 + k T`` on the
    node's clock (wall time in real time, sim time in lock step); every command for
    it must carry it.  ``speeds`` are the measured wheel speeds (rad/s), ``applied``
    the drive (percent) over the period that ends here, ``extra`` whatever else the
    device reports (the simulated plant: its true pose and speeds).  ``t_read`` is
    when the read ended on ``time.perf_counter`` (CLOCK_MONOTONIC, the same in every
    process), so the node can time its side of the loop.
    """

    k: int
    missed: int
    stamp_ns: int
    t_read: float
    speeds: tuple[float, float]
    applied: tuple[float, float]
    extra: tuple[float, ...] = ()


class DeviceLoop:
    """The wheel loop over one device, whatever clock drives it.

    Per sample: :meth:`sample` reads the device and says which stamp the commands
    must carry; :meth:`offer` takes each command (the gates pair it by stamp);
    :meth:`actuate` writes what the watchdog lets through.  The clock is the
    caller's: the absolute-deadline loop of the device process (real time, see
    :func:`run_device`) or :class:`LockStep` (fast mode).  Device errors drive 0 and
    are retried with backoff; the watchdog counts on meanwhile.
    """

    def __init__(self, cfg: LoopConfig, device: Device, *, t0_ns: int) -> None:
        self.cfg, self.device = cfg, device
        self.t0_ns = int(t0_ns)
        self.period_ns = int(round(cfg.period_s * 1e9))
        self.gates = {s: CommandGate(u_min=cfg.u_min, u_max=cfg.u_max,
                                     timeout_samples=cfg.timeout_samples) for s in SIDES}
        self._gates = tuple(self.gates[s] for s in SIDES)     # (left, right), read each sample
        self.stats = LoopStats()
        self.backoff = Backoff(initial_s=cfg.retry_initial_s, max_s=cfg.retry_max_s)
        self.is_open = True
        self.io_errors = 0
        self.last_error = ''
        self.errors: list[str] = []          # for the driver to report, then clear
        self.io_ms = {'read': 0.0, 'write': 0.0}
        self.applied = (0.0, 0.0)
        #: False: both motors are written 0 whatever the commands (a lifecycle node that is
        #: not active); the gates and their watchdog run on.
        self.enabled = cfg.start_enabled

    def stamp_ns(self, k: int) -> int:
        """The stamp of sample ``k``: its sampling instant ``t0 + k T``."""
        return self.t0_ns + k * self.period_ns

    def sample(self, tick: Tick) -> Sample | None:
        """Read sample ``tick.k``; None while the device is failing (backoff)."""
        self.stats.record(tick)
        if not self.backoff.ready(time.monotonic()):
            self.take(tick.k)                        # the watchdog keeps counting
            return None
        try:
            if not self.is_open:
                self.device.open()
                self.is_open = True
            t0 = time.perf_counter()
            speeds, extra = self.device.read(1 + tick.missed)
            t1 = time.perf_counter()
        except DeviceIOError as exc:
            self.failed(exc)
            return None
        self.io_ms['read'] = 1e3 * (t1 - t0)
        stamp = self.stamp_ns(tick.k)
        for s in SIDES:
            self.gates[s].expect(tick.k, stamp)
            self.stats.sent(s, t1)
        return Sample(k=tick.k, missed=tick.missed, stamp_ns=stamp, t_read=t1,
                      speeds=speeds, applied=self.applied, extra=extra)

    def offer(self, side: str, value: float, stamp_ns: int) -> bool:
        """A command for ``side`` answering the sample stamped ``stamp_ns``."""
        if self.gates[side].offer(value, stamp_ns):
            self.stats.answered(side, time.perf_counter())
            return True
        return False

    @property
    def answered(self) -> bool:
        """Both motors have a command for the newest sample."""
        left, right = self._gates
        return left.answered and right.answered

    def take(self, k: int) -> tuple[float, float]:
        left, right = self._gates
        return left.take(k), right.take(k)

    def actuate(self, k: int) -> None:
        """Write the drive for sample ``k``: each motor's command, or 0 by the watchdog
        (or while the motors are not enabled)."""
        u = self.take(k)
        if not self.enabled:
            u = (0.0, 0.0)
        try:
            t2 = time.perf_counter()
            self.device.write(*u)
            self.io_ms['write'] = 1e3 * (time.perf_counter() - t2)
        except DeviceIOError as exc:
            self.failed(exc)
            return
        self.applied = u
        self.backoff.succeeded()

    def status(self) -> dict[str, Any]:
        out: dict[str, Any] = loop_figures(self.stats, self.gates)
        out.update({
            'io_errors': self.io_errors,
            'read_ms': self.io_ms['read'], 'write_ms': self.io_ms['write'],
            'device_ok': self.is_open and not (self.backoff.failures
                                               and not self.backoff.ready(time.monotonic())),
            'last_error': self.last_error})
        return out

    def failed(self, exc: Exception) -> None:
        self.io_errors += 1
        self.last_error = str(exc)
        for g in self.gates.values():
            g.zero()
        self.applied = (0.0, 0.0)
        try:                                       # drive 0 if the device still answers
            self.device.write(0.0, 0.0)
        except DeviceIOError:
            self.device.close()
            self.is_open = False
        delay = self.backoff.failed(time.monotonic())
        self.errors.append(f'{exc}; motors at 0, retrying in {delay:.2f} s')

    def shutdown(self) -> str | None:
        """Motors to 0 and the device closed; why not, if the write failed."""
        for g in self.gates.values():
            g.zero()
        why = None
        try:
            self.device.write(0.0, 0.0)
        except DeviceIOError as exc:
            why = f'could not write 0 at shutdown: {exc}'
        self.device.close()
        return why


class LockStep:
    """Fast mode's clock for a :class:`DeviceLoop`: the next tick starts as soon as both
    commands of this one are in, or after ``timeout_s`` of wall time without them.

    Event driven, in the node's process: :meth:`offer` is called from the command
    callbacks and :meth:`poll` from a timer; each new sample goes to ``on_sample``.
    Sample k is stamped ``t0 + k T`` of sim time.  A tick that ends on the timeout is
    counted in ``timeouts``: such a run is not reproducible.
    """

    def __init__(self, loop: DeviceLoop, *, timeout_s: float,
                 on_sample: Callable[[Sample], None]) -> None:
        v.real_scalar('timeout_s', timeout_s, positive=True)
        self.loop, self.timeout_s, self.on_sample = loop, float(timeout_s), on_sample
        self.k = -1
        self.timeouts = 0
        self._since = 0.0

    @property
    def running(self) -> bool:
        return self.k >= 0

    def start(self) -> None:
        """Tick 0."""
        self._next(0)

    def offer(self, side: str, value: float, stamp_ns: int) -> None:
        if self.loop.offer(side, value, stamp_ns) and self.loop.answered:
            self._step()

    def poll(self) -> bool:
        """Step without the missing commands if the tick has timed out; True if it had."""
        if not self.running or time.monotonic() - self._since < self.timeout_s:
            return False
        self.timeouts += 1
        self._step()
        return True

    def _step(self) -> None:
        self.loop.actuate(self.k)
        self._next(self.k + 1)

    def _next(self, k: int) -> None:
        self.k = k
        self._since = time.monotonic()
        sample = self.loop.sample(Tick(k=k, deadline=0.0, lateness=0.0, missed=0))
        if sample is not None:
            self.on_sample(sample)


class _Child:
    """The real-time driver of a :class:`DeviceLoop`; runs in the child process."""

    def __init__(self, cfg: LoopConfig, device: Device, tx: Connection, rx: Connection) -> None:
        self.cfg, self.tx, self.rx = cfg, tx, rx
        self.loop = DeviceLoop(cfg, device, t0_ns=0)       # t0 is set when the loop starts
        self.running = True
        self.stop_reason = ''
        self.dropped = 0
        self._stale: tuple[bool, ...] | None = None

    def post(self, record: tuple) -> None:
        try:
            self.tx.send(record)
        except OSError:             # full (the node is not reading: never wait) or gone
            self.dropped += 1

    def handle(self, record: tuple) -> None:
        kind = record[0]
        if kind == 'cmd':
            _, side, value, stamp_ns = record
            self.loop.offer(side, value, stamp_ns)
        elif kind == 'config':
            self.loop.device.configure(record[1])
        elif kind == 'enable':
            self.loop.enabled = bool(record[1])
        elif kind == 'stop':
            self.running = False

    def drain(self, until: float | None = None) -> None:
        """Handle what the node sent; with ``until``, wait for both commands until then.

        EOF (the node is gone) stops the loop.
        """
        while self.running:
            timeout = 0.0
            if until is not None:
                if self.loop.answered:
                    return
                timeout = until - time.perf_counter()
                if timeout <= 0.0:
                    return
            try:
                if not self.rx.poll(timeout):
                    return
                self.handle(self.rx.recv())
            except (EOFError, OSError):
                self.running = False

    def status(self) -> dict[str, Any]:
        return {**self.loop.status(), 'dropped_records': self.dropped}

    def run(self, parent_pid: int) -> None:
        clock = DeadlineLoop(self.cfg.period_s, spin_s=self.cfg.spin_s)
        every = max(1, round(1.0 / self.cfg.period_s))
        # Sample k's stamp is its deadline, t0 + k T, on the node's (wall) clock.
        t0 = time.perf_counter()
        self.loop.t0_ns = time.time_ns() + int(round((t0 - time.perf_counter()) * 1e9))
        clock.start(t0)
        while self.running:
            tick = clock.wait()
            self.drain()
            if not self.running or os.getppid() != parent_pid:
                break                          # asked to stop, or orphaned
            sample = self.loop.sample(tick)
            if sample is not None:
                self.post(('sample', sample))
                self.drain(until=sample.t_read + self.cfg.command_wait_s)
                self.loop.actuate(tick.k)
            for message in self.loop.errors:
                self.post(('error', message))
            self.loop.errors.clear()
            # Once a second, and at once when a motor's watchdog holds it at 0 or lets it go
            # (a change of state is news: diagnostic_updater's rhythm).
            stale = tuple(g.stale for g in self.loop.gates.values())
            if tick.k % every == 0 or stale != self._stale:
                self._stale = stale
                self.post(('status', self.status()))

    def shutdown(self) -> None:
        why = self.loop.shutdown()
        if why is not None:
            self.post(('error', why))
        self.post(('stopped', self.stop_reason))


def run_device(cfg: LoopConfig, factory: Callable[[], Device], tx: Connection,
               rx: Connection, parent_pid: int) -> None:
    """The child process's main: open the device, run the loop, leave the motors at 0."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # Ctrl-C is the node's to handle
    child: _Child | None = None

    def on_term(signum, frame):                       # noqa: ARG001 - handler signature
        if child is not None:
            child.running, child.stop_reason = False, 'SIGTERM'
    signal.signal(signal.SIGTERM, on_term)
    try:
        device = factory()
        info = device.open()
        device.write(0.0, 0.0)
    except DeviceUnavailable as exc:
        tx.send(('fatal', str(exc)))
        return
    except DeviceIOError as exc:
        tx.send(('fatal', f'the device does not answer: {exc}'))
        return
    os.set_blocking(tx.fileno(), False)
    child = _Child(cfg, device, tx, rx)
    tx.send(('ready', info))
    if (why := set_realtime_priority(cfg.thread_priority)) is not None:
        child.post(('warn', why))
    try:
        child.run(parent_pid)
    finally:
        child.shutdown()


class DeviceProcess:
    """The node's handle on the child: start it, relay commands, receive samples."""

    def __init__(self, cfg: LoopConfig, factory: Callable[[], Device], name: str) -> None:
        ctx = mp.get_context('spawn')          # a fresh interpreter: no DDS state is forked
        self._rx, child_tx = ctx.Pipe(duplex=False)
        child_rx, self._tx = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=run_device, name=name, daemon=True,
                                args=(cfg, factory, child_tx, child_rx, os.getpid()))
        self.proc.start()
        child_tx.close()
        child_rx.close()
        os.set_blocking(self._tx.fileno(), False)
        self.dropped = 0

    def wait_ready(self, timeout_s: float = 30.0) -> str:
        """The device's description once it is open; DeviceUnavailable if it cannot be."""
        if not self._rx.poll(timeout_s):
            self.stop()
            raise DeviceUnavailable(f'the device process did not start within {timeout_s:g} s')
        try:
            record = self._rx.recv()
        except EOFError:
            raise DeviceUnavailable(f'the device process exited with code '
                                    f'{self.proc.exitcode}') from None
        if record[0] != 'ready':
            self.proc.join(5.0)
            raise DeviceUnavailable(record[1])
        return record[1]

    def recv_all(self) -> list[tuple]:
        """The next record (blocking without the GIL) and every one already waiting
        behind it; an ``('ended',)`` record closes the list when the child has gone."""
        records: list[tuple] = []
        try:
            records.append(self._rx.recv())
            while self._rx.poll(0):
                records.append(self._rx.recv())
        except (EOFError, OSError):
            records.append(('ended',))
        return records

    def send(self, record: tuple) -> bool:
        """Send without ever blocking; False (and counted) if the pipe is full or gone."""
        try:
            self._tx.send(record)
            return True
        except (BlockingIOError, BrokenPipeError, OSError):
            self.dropped += 1
            return False

    def stop(self, timeout_s: float = 3.0) -> None:
        """Ask the child to drive 0 and exit; terminate it if it does not."""
        self.send(('stop',))
        self.proc.join(timeout_s)
        if self.proc.is_alive():
            self.proc.terminate()              # SIGTERM: the child still writes 0 first
            self.proc.join(timeout_s)
        self._tx.close()
