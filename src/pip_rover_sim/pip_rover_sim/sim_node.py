"""``rover_sim``: the simulated rover as a wheel-I/O node, plus its true pose.

Besides the wheel-I/O topics (see :mod:`pip_rover_hw.io_node`) it publishes
``sim/ground_truth`` (nav_msgs/Odometry, frame ``odom``, child ``base_link``),
``sim/pose_fix`` (geometry_msgs/PoseWithCovarianceStamped, frame ``map``: the true
pose plus noise at ``pose_fix.rate_hz``, stamped with its sample and out
``pose_fix.latency_s`` later, like a GNSS receiver; off by default) and, in fast
mode, ``/clock`` and ``sim/lock_step`` (pip_rover_interfaces/LockStep, transient
local: the ticks stepped and how many went on without their commands).  The plant (:class:`~pip_rover_sim.device.SimDevice`)
is the device of the same loop as wheel_io's U12: the same gates, watchdog and
statistics, under one of two clocks.

* Real time (default): the absolute-deadline loop in the device process of
  :mod:`pip_rover_hw.device_proc`, at 20 Hz.  This node publishes each sample's
  speeds at once; joint states and ground truth follow once both commands are in
  (``command_wait_s`` at most), so neither delays the controllers' answers.
* Fast mode (``fast:=true``): the lock-step clock, in this process.  Tick k
  publishes ``/clock`` = its stamp, then the sample; the next tick starts as soon as
  both commands stamped for it are in, or after ``fast_timeout_s`` of wall time
  (counted as ``lock_step_timeouts``).  Nodes started with ``use_sim_time:=true``
  follow it, and a run is deterministic for a given seed.  Tick 0 comes once the
  sim is ready by :mod:`pip_rover_common.readiness` (each wheel has a node that
  subscribes to its speed and publishes its command) and every node of
  ``wait_for_nodes`` says ready on ``graph/ready``: the sim is the clock.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any, Sequence

from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from pip_rover_interfaces.msg import LockStep
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from pip_rover_common import msgs
from pip_rover_common import ros_util as ru
from pip_rover_common.readiness import Readiness
from pip_rover_common.kinematics import Pose2D
from pip_rover_hw.device_proc import Sample
from pip_rover_hw.io_node import SIDES, WheelIONode

from .device import EXTRA, SimDevice
from .plant import PoseFixConfig, PoseFixSource, RoverPlant, SimConfig
from .sim_spec import PARAMETERS, config_from_parameters, fix_config_from_parameters

class RoverSimNode(WheelIONode):
    """The simulated plant; see the module docstring."""

    def __init__(self, node_name: str = 'rover_sim', **kwargs: Any) -> None:
        super().__init__(node_name, PARAMETERS, **kwargs)
        values = self.parameters
        self.wait_for_nodes = list(values['wait_for_nodes'] or [])
        self.sim_config = config_from_parameters(values, self.period_s)
        self.fast = bool(values['fast'])
        self.frames = (values['odom_frame'], values['base_frame'])
        self._last_stamp: int | None = None
        self._stale: tuple[bool, ...] | None = None     # the watchdogs, as last reported
        self._sim_k = 0
        self._truth_pub = self.create_publisher(Odometry, 'sim/ground_truth', ru.SAMPLE_DEPTH)
        self._truth_msg = Odometry()                  # filled in place every sample
        self.fixes = PoseFixSource(fix_config_from_parameters(values), self.period_s,
                                   self.sim_config.seed)
        self.fix_frame = values['pose_fix.frame_id']
        self._fix_pub = self.create_publisher(PoseWithCovarianceStamped, 'sim/pose_fix',
                                             ru.SAMPLE_DEPTH)
        ru.validated_parameters(self, self.spec,
                                lambda values: (config_from_parameters(values, self.period_s),
                                                fix_config_from_parameters(values)),
                                self._reconfigure)
        if self.fast:
            clock_qos = QoSProfile(depth=ru.SAMPLE_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.VOLATILE,
                                   history=HistoryPolicy.KEEP_LAST)
            self._clock_pub = self.create_publisher(Clock, '/clock', clock_qos)
            self._lock_step_pub = self.create_publisher(LockStep, 'sim/lock_step', ru.LATCHED)
            self.start_lock_step(SimDevice(self.sim_config), float(values['fast_timeout_s']),
                                 self._on_fast_sample)
            self.readiness = Readiness(self, self.wait_for_nodes, needs=self._controllers,
                                       others=self.wait_for_nodes, on_ready=self._start_stepping)
            self._fast_timer = self.create_timer(min(float(values['fast_timeout_s']) / 5.0, 0.05),
                                                 self._fast_watchdog, clock=ru.steady_clock())
            self.create_timer(1.0, lambda: self._diagnose(self._last_stamp), clock=ru.steady_clock())
            self.get_logger().info('fast lock-step mode: waiting for both controllers'
                                   + (f' and {self.wait_for_nodes}' if self.wait_for_nodes else ''))
        else:
            self.start_device(partial(SimDevice, self.sim_config), self._on_device_sample,
                              lambda _status: self._diagnose(self._last_stamp))
            self.get_logger().info(f'real time at {self.sample_rate_hz:g} Hz')

    @property
    def fix_config(self) -> PoseFixConfig:
        """The pose fixes' configuration in force."""
        return self.fixes.config

    @property
    def plant(self) -> RoverPlant | None:
        """Fast mode: the plant, in this process (in real time it is in the device process)."""
        return self.lock_step.loop.device.plant if self.lock_step is not None else None

    def _reconfigure(self, configs: tuple[SimConfig, PoseFixConfig], _params) -> None:
        config, self.fixes.config = configs
        self.sim_config = config
        if self.lock_step is not None:
            self.lock_step.loop.device.configure(config)
        elif self.device is not None:
            self.device.send(('config', config))

    # --- both clocks: one sample out ----------------------------------------
    def _publish_sample(self, sample: Sample, *, wait: bool) -> None:
        """Speeds first; with ``wait``, the rest once both commands are in."""
        extra = dict(zip(EXTRA, sample.extra, strict=True))
        self.publish_speeds(sample)
        if wait:
            self.wait_answers(self.command_wait_s)
        self.publish_joint_states(dict(zip(SIDES, sample.speeds, strict=True)), sample.stamp_ns,
                                  {'left': extra['applied_left'], 'right': extra['applied_right']})
        pose = Pose2D(extra['x'], extra['y'], extra['yaw'])
        self._truth_pub.publish(msgs.odometry(pose, extra['true_v'], extra['true_w'],
                                              msgs.ns_to_stamp(sample.stamp_ns), *self.frames,
                                              into=self._truth_msg))
        self._sim_k = int(extra['k'])
        self._last_stamp = sample.stamp_ns
        self._pose_fix(self._sim_k, pose, sample.stamp_ns)

    def _pose_fix(self, k: int, truth: Pose2D, stamp_ns: int) -> None:
        """Publish the fixes due at sample ``k`` (:class:`~.plant.PoseFixSource`)."""
        for fix_stamp, pose, covariance in self.fixes.step(k, truth, stamp_ns):
            msg = PoseWithCovarianceStamped()
            msg.header.stamp = msgs.ns_to_stamp(fix_stamp)
            msg.header.frame_id = self.fix_frame
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            p.x, p.y = pose.x, pose.y
            q.z, q.w = math.sin(pose.yaw / 2.0), math.cos(pose.yaw / 2.0)
            msg.pose.covariance = covariance
            self._fix_pub.publish(msg)

    def _diagnose(self, stamp_ns: int | None) -> None:
        """Once a second of wall time (real time: when the device loop reports; fast
        mode: on a timer, and at once after a lock-step timeout)."""
        if stamp_ns is not None:
            self.publish_diagnostics(stamp_ns, ru.OK, 'simulating',
                                     {'sim_k': self._sim_k, 'fast': self.fast},
                                     hardware_id='rover_sim')

    def _on_device_sample(self, sample: Sample) -> None:
        """Real time, relay thread: one sample of the plant in the device process."""
        self._publish_sample(sample, wait=True)

    def _on_fast_sample(self, sample: Sample) -> None:
        """Lock step: ``/clock`` moves to the sample's instant, then the sample goes out."""
        self._clock_pub.publish(Clock(clock=msgs.ns_to_stamp(sample.stamp_ns)))
        self._publish_sample(sample, wait=False)
        if self._sim_k == 0:
            self._publish_lock_step()
        # A motor's watchdog holding it at 0, or letting it go, is reported at once.
        stale = tuple(g.stale for g in self.lock_step.loop.gates.values())
        if stale != self._stale:
            self._stale = stale
            self._diagnose(sample.stamp_ns)

    # --- fast lock-step: the start and the timeout ---------------------------
    def _controllers(self) -> list[str]:
        """What the sim needs besides the readiness rule: for each wheel, a node that
        subscribes to its speed and publishes its command."""
        def nodes(infos) -> set[str]:
            return {i.node_name for i in infos}
        return [f'a controller of the {s} wheel' for s in SIDES if not (
            nodes(self.get_publishers_info_by_topic(self.resolve_topic_name(f'wheel/{s}/command')))
            & nodes(self.get_subscriptions_info_by_topic(self.resolve_topic_name(f'wheel/{s}/speed'))))]

    def _start_stepping(self) -> None:
        self.get_logger().info('graph ready: stepping')
        self.lock_step.start()

    def _fast_watchdog(self) -> None:
        ls = self.lock_step
        if not ls.running:
            return
        k = ls.k
        late = [s for s, g in ls.loop.gates.items() if not g.answered]
        if ls.poll():
            self.get_logger().warn(f'sample {k}: no command from {late} after '
                                   f'{ls.timeout_s:g} s; stepping without')
            self._diagnose(self._last_stamp)          # the count is news: report it now
            self._publish_lock_step()

    def _publish_lock_step(self) -> None:
        ls = self.lock_step
        msg = LockStep(tick=ls.k, timeouts=ls.timeouts)
        msg.header.stamp = msgs.ns_to_stamp(self._last_stamp or 0)
        self._lock_step_pub.publish(msg)

    def safe_stop(self) -> None:
        """Leave both motors at 0 (real time: the device loop writes 0 and exits)."""
        self.stop_device()


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(RoverSimNode, args, prog='rover_sim')


if __name__ == '__main__':
    raise SystemExit(main())
