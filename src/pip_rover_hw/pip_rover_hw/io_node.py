"""What ``wheel_io`` and ``rover_sim`` share as ROS nodes (thin rclpy layer over io_core).

Topics (relative names):

* pub ``wheel/<side>/speed`` (std_msgs/Float64, rad/s), once per sample;
* pub ``joint_states`` (sensor_msgs/JointState): both wheels' velocity and angle, and as
  effort the drive (percent) applied over the sample period that ends at the stamp;
* pub ``diagnostics`` (diagnostic_msgs/DiagnosticArray): watchdog, rejected
  commands, sampling-instant errors and the measurement -> command latency (from
  the sampling instant to that wheel's next valid command reaching the device loop);
* sub ``wheel/<side>/command`` (std_msgs/Float64, percent): validated by a
  :class:`~pip_rover_hw.io_core.CommandGate` per motor, whose watchdog drives
  the motor to 0 when commands stop.

The I/O node owns the sample clock.  In real time the sample loop, the device and
the watchdog run in a child process (:mod:`~pip_rover_hw.device_proc`) that never
calls DDS, so a middleware stall in this process cannot hold the motors; this node
relays samples out and commands in.  rover_sim's fast lock-step mode has no clock
to keep and runs in this process.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any, Callable

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from pip_rover_common import ros_util as ru

from .device_proc import Device, DeviceProcess, DeviceUnavailable, LoopConfig, Sample
from .io_core import CommandGate, LoopStats, loop_figures, percentiles_ms

SIDES = ('left', 'right')


class WheelIONode(Node):
    """Base of the two I/O nodes."""

    #: The parameters declared here, all fixed at start (a change needs a restart).
    FIXED_PARAMETERS = ['sample_rate_hz', 'command_timeout_samples', 'command_min',
                        'command_max', 'joint_names', 'spin_s', 'command_wait_s',
                        'thread_priority']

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
        priority = ru.declare(
            self, 'thread_priority', 50, 'SCHED_FIFO priority of the real-time device loop '
            '(as ros2_control\'s thread_priority; 0: the default scheduler; fixed at start)',
            lo=0, hi=99)
        if len(self.joint_names) != 2:
            raise ValueError(f'joint_names must have 2 entries, found {len(self.joint_names)}')
        self.period_s = 1.0 / self.sample_rate_hz
        self._cond = threading.Condition()
        self.loop_config = LoopConfig(period_s=self.period_s, spin_s=self.spin_s,
                                      command_wait_s=self.command_wait_s,
                                      timeout_samples=timeout, u_min=u_min, u_max=u_max,
                                      thread_priority=priority)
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
        #: Real time: the device process, its latest status and the relay thread.
        self.device: DeviceProcess | None = None
        self.device_status: dict[str, Any] = {}
        self._answered = {s: False for s in SIDES}
        self._published_k: int | None = None
        self._relay_delays: deque[float] = deque(maxlen=12000)
        #: Samples the relay did not publish because a newer one was already waiting,
        #: and commands dropped in the sample period after such a stall.
        self.skipped_samples = 0
        self.stall_dropped_commands = 0
        self._stall_until = 0.0
        self._relay_thread: threading.Thread | None = None
        self._stopping = False
        self.finished = False
        self.exit_code = 0

    # --- commands -------------------------------------------------------
    def _on_command(self, side: str, msg: Float64) -> None:
        t = time.perf_counter()
        if self.device is not None:
            if t < self._stall_until:
                # Just after a stall here the command may be one its controller sent
                # before the stall (even before it died): it could answer a sample long
                # gone, yet it would be tagged with the newest.  Drop it; the watchdog
                # then counts this sample as unanswered.
                self.stall_dropped_commands += 1
                return
            # The gate is in the device loop; the tag lets its watchdog count from the
            # sample answered, not from when a stall here let the command through.
            self.device.send(('cmd', side, msg.data, self._published_k))
            with self._cond:
                self.stats.answered(side, t)
                self._answered[side] = True
                self._cond.notify_all()
            return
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

    def wait_answers(self, timeout_s: float) -> bool:
        """Block (relay thread) until both controllers have answered the sample just
        published, or ``timeout_s``."""
        with self._cond:
            return self._cond.wait_for(lambda: all(self._answered.values()), timeout=timeout_s)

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
        (:meth:`wait_answers`), so that it holds neither a core nor the GIL
        while the controllers answer.
        """
        with self._cond:
            self._answered = {s: False for s in SIDES}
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
        if self.device is not None:
            base = {k: v for k, v in self.device_status.items()
                    if k not in ('device_ok', 'last_error')}
            base['dropped_commands'] = self.device.dropped
            base['skipped_stale_samples'] = self.skipped_samples
            base['stall_dropped_commands'] = self.stall_dropped_commands
            # Where the device loop's latency goes: the hop to this node, and this
            # node's publish to the command's arrival here.
            relay = percentiles_ms(self._relay_delays)
            with self._cond:
                trip = self.stats.latency_percentiles_ms()
            for q in ('p50', 'p99'):
                base[f'relay_delay_{q}_ms'] = relay[q]
                base[f'node_round_trip_{q}_ms'] = trip[q]
        else:
            with self._cond:
                base = loop_figures(self.stats, self.gates)
        base.update(values)
        if level == ru.OK and any(base.get(f'{s}_command_stale') for s in SIDES):
            level, message = ru.WARN, 'no commands: motor(s) held at 0 by the watchdog'
        arr = DiagnosticArray()
        arr.header.stamp = stamp
        arr.status.append(ru.diagnostic_status(f'{self.get_name()}: wheel I/O', hardware_id,
                                               level, message, base))
        self._diag_pub.publish(arr)

    # --- real time: the device process ------------------------------------
    def start_device(self, factory: Callable[[], Device],
                     on_sample: Callable[[Sample], None],
                     on_status: Callable[[dict[str, Any]], None]) -> str:
        """Start the device loop in its own process and relay it; returns the device's
        description.  ``on_sample`` and ``on_status`` run on the relay thread.

        Raises :class:`~pip_rover_common.ros_util.NodeExit` (code 1) if the device
        cannot be opened.
        """
        self.device = DeviceProcess(self.loop_config, factory, name=f'{self.get_name()}-device')
        try:
            info = self.device.wait_ready()
        except DeviceUnavailable as exc:
            self.device = None
            raise ru.NodeExit(str(exc), code=1) from exc

        def relay() -> None:
            assert self.device is not None
            while True:
                records = self.device.recv_all()
                # After a stall here the samples queue up: only the newest goes out, so
                # that the controllers never work through stale ones.
                newest = next((r for r in reversed(records) if r[0] == 'sample'), None)
                for record in records:
                    kind = record[0]
                    if kind == 'sample':
                        if record is not newest:
                            self.skipped_samples += 1
                            self._stall_until = time.perf_counter() + self.period_s
                            continue
                        self._relay_delays.append(time.perf_counter() - record[1].t_read)
                        self._published_k = record[1].k
                        on_sample(record[1])
                    elif kind == 'status':
                        self.device_status = record[1]
                        on_status(record[1])
                    elif kind == 'error':
                        self.get_logger().error(record[1])
                    elif kind == 'warn':
                        self.get_logger().warning(record[1])
                    elif kind in ('stopped', 'ended'):
                        if not self._stopping:
                            self.get_logger().error(
                                f'the device process ended (exit code '
                                f'{self.device.proc.exitcode}); stopping')
                            self.exit_code, self.finished = 1, True
                        return

        self._relay_thread = threading.Thread(target=relay, name=f'{self.get_name()}-relay',
                                              daemon=True)
        self._relay_thread.start()
        return info

    def stop_device(self) -> None:
        """Have the device loop drive 0 and exit (the motors' safe state), then join."""
        self._stopping = True
        if self.device is not None:
            self.device.stop()
        if self._relay_thread is not None and self._relay_thread is not threading.current_thread():
            self._relay_thread.join(timeout=2.0)
        self._relay_thread = None
