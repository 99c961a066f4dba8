"""What ``wheel_io`` and ``rover_sim`` share as ROS nodes (thin rclpy layer over the loop).

Topics (relative names; the wheel loop's messages are sensor_msgs/JointState with one
joint, the wheel's, and the sample's stamp):

* pub ``wheel/<side>/speed``: ``velocity`` in rad/s, once per sample, stamped with
  the sampling instant ``t0 + k T`` on the node's clock;
* pub ``joint_states`` (sensor_msgs/JointState): both wheels' velocity and angle, and as
  effort the drive (percent) applied over the sample period that ends at the stamp;
* pub ``diagnostics`` (diagnostic_msgs/DiagnosticArray): watchdog, rejected and old
  commands, sampling-instant errors and the measurement -> command latency (from
  the sampling instant to that wheel's command reaching the device loop); and with
  each report the same figures typed, on ``io/statistics``
  (pip_rover_interfaces/IOStatistics), for programs;
* sub ``wheel/<side>/command``: ``effort`` in percent, stamped with the sample it
  answers.  A :class:`~pip_rover_hw.io_core.CommandGate` per motor takes only a
  command for the newest sample, and its watchdog drives the motor to 0 when
  commands stop.

One loop (:class:`~pip_rover_hw.device_proc.DeviceLoop`: device, gates, watchdog,
statistics) under either clock.  In real time the absolute-deadline loop runs in a
child process (:mod:`~pip_rover_hw.device_proc`) that never calls DDS, so a
middleware stall in this process cannot hold the motors; this node relays samples
out and commands in.  In rover_sim's fast mode the lock-step clock
(:class:`~pip_rover_hw.device_proc.LockStep`) drives the same loop in this process.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any, Callable

from pip_rover_interfaces.msg import IOStatistics
from rclpy.node import Node
from sensor_msgs.msg import JointState

from pip_rover_common import msgs
from pip_rover_common import ros_util as ru

from .device_proc import (LOOP_PARAMETERS, Device, DeviceLoop, DeviceProcess, DeviceUnavailable,
                          LockStep, Sample, loop_config)
from .io_core import LoopStats, RisingCounters, percentiles_ms

SIDES = ('left', 'right')


class WheelIONode(Node):
    """Base of the two I/O nodes."""

    #: The loop's parameters, shared by both I/O nodes; all fixed at start.
    PARAMETERS: list[ru.Param] = LOOP_PARAMETERS

    def __init__(self, node_name: str, spec: list[ru.Param], **kwargs: Any) -> None:
        """Declare the node's one spec, the loop's :attr:`PARAMETERS` and the node's own
        ``spec``; their values are in :attr:`parameters`."""
        super().__init__(node_name, **kwargs)
        self.spec = self.PARAMETERS + spec
        v = self.parameters = ru.declare_spec(self, self.spec)
        self.sample_rate_hz = v['sample_rate_hz']
        self.joint_names = list(v['joint_names'])
        self.command_wait_s = v['command_wait_s']
        if len(self.joint_names) != 2:
            raise ValueError(f'joint_names must have 2 entries, found {len(self.joint_names)}')
        self.period_s = 1.0 / self.sample_rate_hz
        self._cond = threading.Condition()
        self.loop_config = loop_config(v)
        #: The node's side of the loop: its publish of a sample to the command's arrival.
        self.stats = LoopStats()
        self._angles = {s: 0.0 for s in SIDES}
        self._last_speeds: dict[str, float] | None = None
        self.joint = dict(zip(SIDES, self.joint_names, strict=True))
        self._speed_pubs = {s: self.create_publisher(JointState, f'wheel/{s}/speed', ru.SAMPLE_DEPTH)
                            for s in SIDES}
        self._speed_msgs = {s: msgs.WheelMessage(self.joint[s], 'velocity') for s in SIDES}
        self._joint_msg = JointState(name=list(self.joint_names), position=[0.0, 0.0],
                                     velocity=[0.0, 0.0], effort=[0.0, 0.0])
        self._joint_pub = self.create_publisher(JointState, 'joint_states', ru.SAMPLE_DEPTH)
        self._diag = ru.DiagnosticReporter(self, f'{self.get_name()}: wheel I/O', node_name)
        self._stats_pub = self.create_publisher(IOStatistics, 'io/statistics', 10)
        self._rising = RisingCounters(SIDES)
        for s in SIDES:
            self.create_subscription(JointState, f'wheel/{s}/command',
                                     lambda msg, side=s: self._on_command(side, msg), 10)
        #: Real time: the device process, its latest status and the relay thread.
        self.device: DeviceProcess | None = None
        self.device_status: dict[str, Any] = {}
        #: Fast mode: the lock-step clock over the loop, in this process.
        self.lock_step: LockStep | None = None
        self._answered = {s: False for s in SIDES}
        self._published_stamp: int | None = None
        self._relay_delays: deque[float] = deque(maxlen=12000)
        #: Samples the relay did not publish because a newer one was already waiting;
        #: commands without an effort value.
        self.skipped_samples = 0
        self.malformed_commands = 0
        self._relay_thread: threading.Thread | None = None
        self._stopping = False
        self.finished = False
        self.exit_code = 0

    # --- commands -------------------------------------------------------
    def _on_command(self, side: str, msg: JointState) -> None:
        t = time.perf_counter()
        got = msgs.wheel_value(msg, 'effort')
        if got is None:
            self.malformed_commands += 1
            return
        _joint, stamp, value = got
        if self.lock_step is not None:
            self.lock_step.offer(side, value, stamp)
            return
        if self.device is None:
            return
        # The gate is in the device loop: it takes the command only if its stamp is the
        # newest sample's, however long this node took to pass it on.
        self.device.send(('cmd', side, value, stamp))
        with self._cond:
            if stamp == self._published_stamp and not self._answered[side]:
                self.stats.answered(side, t)
                self._answered[side] = True
                self._cond.notify_all()

    def wait_answers(self, timeout_s: float) -> bool:
        """Block (relay thread) until both controllers have answered the sample just
        published, or ``timeout_s``."""
        with self._cond:
            return self._cond.wait_for(lambda: all(self._answered.values()), timeout=timeout_s)

    # --- measurements --------------------------------------------------
    def publish_speeds(self, sample: Sample) -> None:
        """Publish one sample's wheel speeds, stamped: the time-critical part of a sample.

        Whatever else a sample publishes comes after the commands for it are in
        (:meth:`wait_answers`), so that it holds neither a core nor the GIL
        while the controllers answer.
        """
        relayed = self.device is not None   # the node's round trip: only when it relays
        if relayed:
            with self._cond:
                self._answered = {s: False for s in SIDES}
                self._published_stamp = sample.stamp_ns
        for s, w in zip(SIDES, sample.speeds, strict=True):
            if relayed:
                with self._cond:
                    self.stats.sent(s, time.perf_counter())
            self._speed_pubs[s].publish(self._speed_msgs[s](sample.stamp_ns, w))

    def publish_joint_states(self, speeds: dict[str, float], stamp_ns: int,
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
        js = self._joint_msg                        # set in place (see msgs.WheelMessage)
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        for i, s in enumerate(SIDES):
            js.position[i] = self._angles[s]
            js.velocity[i] = speeds[s]
            js.effort[i] = applied[s]
        self._joint_pub.publish(js)

    def publish_diagnostics(self, stamp_ns: int, level: int, message: str,
                            values: dict[str, Any], hardware_id: str) -> None:
        if self.lock_step is not None:
            base = {k: v for k, v in self.lock_step.loop.status().items()
                    if k not in ('device_ok', 'last_error')}
            base['lock_step_timeouts'] = self.lock_step.timeouts
        else:
            base = {k: v for k, v in self.device_status.items()
                    if k not in ('device_ok', 'last_error')}
        base['malformed_commands'] = self.malformed_commands
        if self.device is not None:
            base['dropped_commands'] = self.device.dropped
            base['skipped_stale_samples'] = self.skipped_samples
            # Where the device loop's latency goes: the hop to this node, and this
            # node's publish to the command's arrival here.
            relay = percentiles_ms(self._relay_delays)
            with self._cond:
                trip = self.stats.latency_percentiles_ms()
            for q in ('p50', 'p99'):
                base[f'relay_delay_{q}_ms'] = relay[q]
                base[f'node_round_trip_{q}_ms'] = trip[q]
        base.update(values)
        rising = self._rising.rose(base)
        if level == ru.OK and any(base.get(f'{s}_command_stale') for s in SIDES):
            level, message = ru.WARN, 'no commands: motor(s) held at 0 by the watchdog'
        elif level == ru.OK and rising:
            level, message = ru.WARN, 'rising since the last report: ' + ', '.join(rising)
        self._diag.publish(msgs.ns_to_stamp(stamp_ns), level, message, base, hardware_id)
        self._stats_pub.publish(msgs.io_statistics(base, SIDES, stamp_ns))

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
                            continue
                        self._relay_delays.append(time.perf_counter() - record[1].t_read)
                        on_sample(record[1])
                    elif kind == 'status':
                        self.device_status = record[1]
                        on_status(record[1])
                    elif kind == 'error':
                        self.get_logger().error(record[1])
                    elif kind == 'warn':
                        self.get_logger().warning(record[1])
                    elif kind in ('stopped', 'ended'):
                        if self._stopping:
                            return
                        if kind == 'stopped' and record[1:] == ('SIGTERM',):
                            # A normal stop (a process group's SIGTERM reaches the child
                            # too): the motors are at 0, the node follows.
                            self.get_logger().info('the device process stopped on SIGTERM, '
                                                   'motors at 0; stopping')
                            self.exit_code, self.finished = 0, True
                        else:
                            self.get_logger().error(
                                f'the device process ended unexpectedly (exit code '
                                f'{self.device.proc.exitcode}); motors at 0, stopping')
                            self.exit_code, self.finished = 1, True
                        return

        self._relay_thread = threading.Thread(target=relay, name=f'{self.get_name()}-relay',
                                              daemon=True)
        self._relay_thread.start()
        return info

    # --- fast mode: the lock-step clock -------------------------------------
    def start_lock_step(self, device: Device, timeout_s: float,
                        on_sample: Callable[[Sample], None]) -> LockStep:
        """The same loop in this process under the lock-step clock (not started yet).

        Sample k is stamped ``(k + 1) T`` of sim time: a node whose timer was made at
        time 0, before the first ``/clock``, then fires on the very first tick.
        """
        try:
            device.open()
        except DeviceUnavailable as exc:
            raise ru.NodeExit(str(exc), code=1) from exc
        loop = DeviceLoop(self.loop_config, device, t0_ns=int(round(self.period_s * 1e9)))
        self.lock_step = LockStep(loop, timeout_s=timeout_s, on_sample=on_sample)
        return self.lock_step

    def stop_device(self) -> None:
        """Have the device loop drive 0 and exit (the motors' safe state), then join."""
        self._stopping = True
        if self.lock_step is not None:
            self.lock_step.loop.shutdown()
        if self.device is not None:
            self.device.stop()
        if self._relay_thread is not None and self._relay_thread is not threading.current_thread():
            self._relay_thread.join(timeout=2.0)
        self._relay_thread = None
