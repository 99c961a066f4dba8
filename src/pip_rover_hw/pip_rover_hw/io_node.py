"""What ``wheel_io`` and ``rover_sim`` share as ROS nodes (thin rclpy layer over io_core).

Topics (relative names):

* pub ``wheel/<side>/speed`` (std_msgs/Float64, rad/s), once per sample;
* pub ``joint_states`` (sensor_msgs/JointState): both wheels' velocity and angle, and as
  effort the drive (percent) applied over the sample period that ends at the stamp;
* pub ``diagnostics`` (diagnostic_msgs/DiagnosticArray): watchdog, rejected
  commands, sampling-instant errors and the measurement -> command latency (from
  publishing a wheel's speed to that wheel's next valid command arriving here);
* sub ``wheel/<side>/command`` (std_msgs/Float64, percent): validated by a
  :class:`~pip_rover_hw.io_core.CommandGate` per motor, whose watchdog drives
  the motor to 0 when commands stop.

The I/O node owns the sample clock.  In real time a dedicated thread runs
:class:`~pip_rover_hw.io_core.DeadlineLoop` and calls ``on_tick``; command
callbacks run on the executor and hand over under a lock.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any, Callable

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from pip_rover_control import ros_util as ru

from .io_core import CommandGate, DeadlineLoop, LoopStats, Tick

SIDES = ('left', 'right')


class WheelIONode(Node):
    """Base of the two I/O nodes."""

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.sample_rate_hz = ru.declare(self, 'sample_rate_hz', 20.0,
                                         'sampling rate of the wheel loop in Hz (fixed at start)',
                                         lo=1.0, hi=1000.0)
        timeout = ru.declare(self, 'command_timeout_samples', 2,
                             'drive a motor at 0 after this many sample periods without a '
                             'valid command', lo=1, hi=1000)
        u_min = ru.declare(self, 'command_min', 0.0, 'lowest valid command in percent',
                           lo=-100.0, hi=100.0)
        u_max = ru.declare(self, 'command_max', 100.0, 'highest valid command in percent',
                           lo=-100.0, hi=100.0)
        self.joint_names = ru.declare(self, 'joint_names', ['left_wheel_joint', 'right_wheel_joint'],
                                      'JointState names of the left and right wheel')
        self.spin_s = ru.declare(self, 'spin_s', 0.001,
                                 'busy-wait this long before each deadline (sampling precision)',
                                 lo=0.0, hi=0.01)
        self.command_wait_s = ru.declare(
            self, 'command_wait_s', 0.015, 'after publishing a sample, wait this long at most '
            'for both commands before the rest of the sample (joint states; wheel_io: the '
            'drive write)', lo=0.0, hi=1.0)
        if len(self.joint_names) != 2:
            raise ValueError(f'joint_names must have 2 entries, found {len(self.joint_names)}')
        self.period_s = 1.0 / self.sample_rate_hz
        self._cond = threading.Condition()
        self.gates = {s: CommandGate(u_min=u_min, u_max=u_max, timeout_samples=timeout)
                      for s in SIDES}
        self.stats = LoopStats()
        self._angles = {s: 0.0 for s in SIDES}
        self._last_speeds: dict[str, float] | None = None
        self._speed_pubs = {s: self.create_publisher(Float64, f'wheel/{s}/speed', 10)
                            for s in SIDES}
        self._joint_pub = self.create_publisher(JointState, 'joint_states', 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        for s in SIDES:
            self.create_subscription(Float64, f'wheel/{s}/command',
                                     lambda msg, side=s: self._on_command(side, msg), 10)
        self._thread: threading.Thread | None = None
        self._running = threading.Event()

    # --- commands -------------------------------------------------------
    def _on_command(self, side: str, msg: Float64) -> None:
        t = time.perf_counter()
        with self._cond:
            if self.gates[side].offer(msg.data):
                self.stats.answered(side, t)
            self._cond.notify_all()
        self.on_command(side)

    def on_command(self, side: str) -> None:
        """Hook: a command arrived (after the gate has seen it)."""

    def commands_fresh(self) -> bool:
        with self._cond:
            return all(g.fresh for g in self.gates.values())

    def wait_fresh_commands(self, timeout_s: float) -> bool:
        """Block (I/O thread) until both motors have a new command, or ``timeout_s``."""
        with self._cond:
            return self._cond.wait_for(lambda: all(g.fresh for g in self.gates.values()),
                                       timeout=timeout_s)

    def take_commands(self, periods: int = 1) -> dict[str, float]:
        """This sample's commands, watchdog applied (``periods`` since the last take)."""
        with self._cond:
            return {s: g.take(periods) for s, g in self.gates.items()}

    def zero_commands(self) -> None:
        with self._cond:
            for g in self.gates.values():
                g.zero()

    # --- measurements --------------------------------------------------
    def publish_speeds(self, speeds: dict[str, float]) -> None:
        """Publish one sample's wheel speeds: the time-critical part of a sample.

        Whatever else a sample publishes comes after the commands for it are in
        (:meth:`wait_fresh_commands`), so that it holds neither a core nor the GIL
        while the controllers answer.
        """
        for s in SIDES:
            with self._cond:
                self.stats.sent(s, time.perf_counter())
            self._speed_pubs[s].publish(Float64(data=float(speeds[s])))

    def publish_joint_states(self, speeds: dict[str, float], stamp: Time,
                             applied: dict[str, float]) -> None:
        """Publish the joint states of the sample stamped ``stamp``.

        ``applied`` is the drive (percent) the motors got over the sample period that
        ends here; it goes out as the joints' ``effort``, so a recorder sees exactly
        what was applied, stamped.
        """
        if self._last_speeds is not None:
            for s in SIDES:
                self._angles[s] += 0.5 * (self._last_speeds[s] + speeds[s]) * self.period_s
        self._last_speeds = dict(speeds)
        js = JointState()
        js.header.stamp = stamp
        js.name = list(self.joint_names)
        js.position = [self._angles[s] for s in SIDES]
        js.velocity = [float(speeds[s]) for s in SIDES]
        js.effort = [float(applied[s]) for s in SIDES]
        self._joint_pub.publish(js)

    def publish_diagnostics(self, stamp: Time, level: int, message: str,
                            values: dict[str, Any], hardware_id: str) -> None:
        late = self.stats.lateness_percentiles_ms()
        with self._cond:
            lat = self.stats.latency_percentiles_ms()
            unanswered = dict(self.stats.unanswered)
        base = {'samples': self.stats.samples, 'missed_samples': self.stats.missed,
                'sampling_lateness_p50_ms': late['p50'], 'sampling_lateness_p99_ms': late['p99'],
                'sampling_lateness_max_ms': 1e3 * self.stats.max_lateness_s,
                'command_latency_p50_ms': lat['p50'], 'command_latency_p99_ms': lat['p99'],
                'command_latency_max_ms': 1e3 * self.stats.max_latency_s}
        for s, g in self.gates.items():
            base[f'{s}_unanswered_samples'] = unanswered.get(s, 0)
            base[f'{s}_rejected_commands'] = g.rejected
            base[f'{s}_watchdog_stops'] = g.stale_events
            base[f'{s}_command_stale'] = g.stale
        base.update(values)
        if level == ru.OK and any(g.stale for g in self.gates.values()):
            level, message = ru.WARN, 'no commands: motor(s) held at 0 by the watchdog'
        arr = DiagnosticArray()
        arr.header.stamp = stamp
        arr.status.append(ru.diagnostic_status(f'{self.get_name()}: wheel I/O', hardware_id,
                                               level, message, base))
        self._diag_pub.publish(arr)

    # --- the real-time sample loop ----------------------------------------
    def start_loop(self, on_tick: Callable[[Tick], None],
                   on_idle: Callable[[Tick], None] | None = None) -> None:
        """Run ``on_tick`` at every absolute deadline in a dedicated thread.

        ``on_idle`` (reports, diagnostics) runs half a period after the deadline, once
        the commands for the sample are in: work done just after a sample goes out
        holds the GIL while the command callbacks wait for it (two percentiles over
        10 minutes take 0.7 ms here), which would show up in the command latency.
        """
        loop = DeadlineLoop(self.period_s, spin_s=self.spin_s)
        self._running.set()
        # The loop thread needs the GIL back promptly when its deadline comes while the
        # executor thread runs Python: 0.5 ms instead of CPython's default 5 ms.
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.0005))

        def guarded(fn: Callable[[Tick], None], tick: Tick) -> None:
            try:
                fn(tick)
            except Exception as exc:  # noqa: BLE001 - never let the loop die silently
                self.zero_commands()
                self.get_logger().error(f'sample {tick.k}: {exc}')

        def body() -> None:
            loop.start()
            while self._running.is_set():
                tick = loop.wait()
                if not self._running.is_set():
                    break
                self.stats.record(tick)
                if tick.missed:
                    self.get_logger().warn(f'sample {tick.k}: loop overran, {tick.missed} '
                                           'sample(s) missed')
                guarded(on_tick, tick)
                if on_idle is not None:
                    idle_at = tick.deadline + 0.5 * self.period_s
                    if (wait := idle_at - time.perf_counter()) > 0:
                        time.sleep(wait)
                    guarded(on_idle, tick)

        self._thread = threading.Thread(target=body, name=f'{self.get_name()}-loop', daemon=True)
        self._thread.start()

    def stop_loop(self) -> None:
        self._running.clear()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None
