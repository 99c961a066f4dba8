"""``rover_sim``: the simulated rover as a wheel-I/O node, plus its true pose.

Besides the wheel-I/O topics (see :mod:`pip_rover_hw.io_node`) it publishes
``sim/ground_truth`` (nav_msgs/Odometry, frame ``odom``, child ``base_link``)
and, in fast mode, ``/clock``.

* Real time (default): the plant runs in the device process of
  :mod:`pip_rover_hw.device_proc`, as the U12 does for wheel_io, on a 20 Hz
  absolute-deadline loop with the command watchdog (see
  :class:`~pip_rover_sim.device.SimDevice`).  This node publishes each sample's
  speeds at once; joint states and ground truth follow once both commands are in
  (``command_wait_s`` at most), so neither delays the controllers' answers.
* Fast mode (``fast:=true``): lock-step.  For sample k the sim publishes
  ``/clock`` = (k + 1) T; with ``fast_wait_references`` and a planner up it
  waits for both wheels' reference of this tick; then it publishes the
  measurements and steps as soon as both commands for them have arrived, or
  after ``fast_timeout_s`` of wall time.  Nodes started with
  ``use_sim_time:=true`` follow it.  Deterministic for a given seed.
"""

from __future__ import annotations

import time
from functools import partial
from typing import Any, Sequence

from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from pip_rover_common import ros_util as ru
from pip_rover_control.tdc import TransferFunction
from pip_rover_hw.device_proc import Sample
from pip_rover_hw.io_node import SIDES, WheelIONode
from pip_rover_common import msgs
from pip_rover_common.kinematics import DriveGeometry, Pose2D, body_velocity

from .device import EXTRA, SimDevice
from .plant import PAPER_MODELS, MotorConfig, RoverPlant, SimConfig

#: Plant parameters that may change while running (validated together).
DYNAMIC: list[tuple[str, Any, str, tuple | None]] = []
for _s in SIDES:
    _m = PAPER_MODELS[_s]
    DYNAMIC += [
        (f'{_s}.a', _m.a.tolist(), f'true {_s} motor a1..an (rpm per percent model)', None),
        (f'{_s}.b', _m.b.tolist(), f'true {_s} motor b_delta..', None),
        (f'{_s}.delay', 1, f'true {_s} motor delay in samples', (1, 50)),
        (f'{_s}.gain_mismatch', 1.0, f'factor on the {_s} motor gain (B)', (0.01, 100.0)),
        (f'{_s}.pole_mismatch', 1.0, f'factor on the {_s} motor a coefficients', (0.0, 10.0)),
    ]
DYNAMIC += [
    ('dead_zone_percent', 0.0, 'commands below this magnitude do not move a motor', (0.0, 100.0)),
    ('drive_min', 0.0, 'actuator saturation: lowest drive in percent', (-100.0, 100.0)),
    ('drive_max', 100.0, 'actuator saturation: highest drive in percent', (-100.0, 100.0)),
    ('tach_noise_std_rad_s', 0.0, 'tachometer noise standard deviation in rad/s', (0.0, 100.0)),
    ('tach_quantum_rad_s', 0.0, 'tachometer quantisation step in rad/s (0: none)', (0.0, 100.0)),
    ('wheel_radius_m', 0.1, 'wheel radius r in m', (1e-3, 10.0)),
    ('track_m', 0.5, 'track H between the driven wheels in m', (1e-3, 100.0)),
]
#: Fixed at start: changing them needs a restart.
STATIC: list[tuple[str, Any, str, tuple | None]] = [
    ('fast', False, 'lock-step fast mode publishing /clock', None),
    ('fast_timeout_s', 0.5, 'fast mode: wall time to wait for commands before stepping anyway',
     (0.001, 60.0)),
    ('fast_wait_references', False, 'fast mode: also wait each tick for both wheel references '
     '(set it when a planner drives them; leave it off for references by hand)', None),
    ('seed', 0, 'random seed of the tachometer noise', (0, 2 ** 31 - 1)),
    ('initial_pose.x', 0.0, 'initial x in m', (-1e6, 1e6)),
    ('initial_pose.y', 0.0, 'initial y in m', (-1e6, 1e6)),
    ('initial_pose.yaw', 0.0, 'initial heading in rad', (-10.0, 10.0)),
    ('odom_frame', 'odom', 'frame of the ground-truth pose', None),
    ('base_frame', 'base_link', 'child frame of the ground truth', None),
]
DYNAMIC_NAMES = [p[0] for p in DYNAMIC]
STATIC_NAMES = [p[0] for p in STATIC]


def config_from_parameters(values: dict[str, Any], sample_time_s: float) -> SimConfig:
    """Validated plant configuration from parameter values (ValueError if invalid)."""
    motors = {}
    for s in SIDES:
        model = TransferFunction(a=values[f'{s}.a'], b=values[f'{s}.b'],
                                 delay=values[f'{s}.delay'], sample_time_s=sample_time_s)
        motors[s] = MotorConfig(model=model, gain_mismatch=values[f'{s}.gain_mismatch'],
                                pole_mismatch=values[f'{s}.pole_mismatch'],
                                dead_zone_percent=values['dead_zone_percent'],
                                u_min=values['drive_min'], u_max=values['drive_max'])
        motors[s].true_model()          # stability check
    return SimConfig(left=motors['left'], right=motors['right'],
                     geometry=DriveGeometry(values['wheel_radius_m'], values['track_m']),
                     tach_noise_std_rad_s=values['tach_noise_std_rad_s'],
                     tach_quantum_rad_s=values['tach_quantum_rad_s'],
                     initial_pose=Pose2D(values['initial_pose.x'], values['initial_pose.y'],
                                         values['initial_pose.yaw']),
                     seed=values['seed'])


class RoverSimNode(WheelIONode):
    """The simulated plant; see the module docstring."""

    def __init__(self, node_name: str = 'rover_sim', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        ru.declare_all(self, DYNAMIC + STATIC)
        self.fast_wait_nodes = list(ru.declare(
            self, 'fast_wait_nodes', [], 'fast mode: also wait until these nodes subscribe to '
            'the sim\'s topics (so that they miss no sample)', empty_type=Parameter.Type.STRING_ARRAY)
            or [])
        values = ru.parameter_values(self, DYNAMIC_NAMES + STATIC_NAMES)
        self.sim_config = config_from_parameters(values, self.period_s)
        self.fast = bool(values['fast'])
        #: The plant: here in fast mode; in real time it is in the device process.
        self.plant: RoverPlant | None = RoverPlant(self.sim_config) if self.fast else None
        self.fast_timeout_s = float(values['fast_timeout_s'])
        self.fast_wait_references = bool(values['fast_wait_references'])
        self.frames = (values['odom_frame'], values['base_frame'])
        self._last_stamp = None
        self._sim_k = 0
        self._truth_pub = self.create_publisher(Odometry, 'sim/ground_truth', 10)
        ru.validated_parameters(
            self, DYNAMIC_NAMES + STATIC_NAMES,
            lambda values: config_from_parameters(values, self.period_s),
            self._reconfigure,
            fixed=STATIC_NAMES + ['fast_wait_nodes', *self.FIXED_PARAMETERS])
        self._diag_every = max(1, int(round(self.sample_rate_hz)))
        if self.fast:
            clock_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.VOLATILE,
                                   history=HistoryPolicy.KEEP_LAST)
            self._clock_pub = self.create_publisher(Clock, '/clock', clock_qos)
            self._ref_seen = {s: False for s in SIDES}
            for s in SIDES:
                self.create_subscription(Float64, f'wheel/{s}/reference',
                                         lambda _m, side=s: self._on_reference(side), 10)
            self._phase = 'idle'
            self._phase_start = time.monotonic()
            self.create_timer(min(self.fast_timeout_s / 5.0, 0.05), self._fast_watchdog,
                              clock=ru.steady_clock())
            self.get_logger().info('fast lock-step mode: waiting for both controllers'
                                   + (f' and {self.fast_wait_nodes}' if self.fast_wait_nodes else ''))
        else:
            self.start_device(partial(SimDevice, self.sim_config), self._on_device_sample,
                              lambda _status: self._diagnose(self._last_stamp))
            self.get_logger().info(f'real time at {self.sample_rate_hz:g} Hz')

    def _reconfigure(self, config: SimConfig, _params) -> None:
        self.sim_config = config
        if self.plant is not None:
            self.plant.reconfigure(config)
        elif self.device is not None:
            self.device.send(('config', config))

    # --- stamps ----------------------------------------------------------
    def _stamp(self):
        if self.fast:
            # Sim time of sample k is (k + 1) T: a node whose timer was made at time 0,
            # before the first /clock, then fires on the very first tick.
            return Time(nanoseconds=int(round((self.plant.k + 1) * self.period_s * 1e9))).to_msg()
        return self.get_clock().now().to_msg()

    def _publish_all(self) -> None:
        """Fast mode: publish the sample, speeds first."""
        stamp = self._stamp()
        self.publish_speeds(self.plant.measured)
        self.publish_joint_states(self.plant.measured, stamp, self.plant.applied)
        g = self.plant.config.geometry
        v, w = body_velocity(self.plant.true_speed_rad_s('left'),
                             self.plant.true_speed_rad_s('right'), g)
        self._truth_pub.publish(msgs.odometry(self.plant.pose, v, w, stamp, *self.frames))
        self._diagnose(stamp)

    def _diagnose(self, stamp) -> None:
        """Once a second of samples (real time: when the device loop reports)."""
        if self.device is not None:
            if stamp is not None:
                self.publish_diagnostics(stamp, ru.OK, 'simulating',
                                         {'sim_k': self._sim_k, 'fast': False},
                                         hardware_id='rover_sim')
        elif self.plant.k % self._diag_every == 0:
            self.publish_diagnostics(stamp, ru.OK, 'simulating',
                                     {'sim_k': self.plant.k, 'fast': True},
                                     hardware_id='rover_sim')

    # --- real time -------------------------------------------------------
    def _on_device_sample(self, sample: Sample) -> None:
        """Relay thread: one sample of the plant in the device process."""
        extra = dict(zip(EXTRA, sample.extra, strict=True))
        stamp = Time(nanoseconds=sample.stamp_ns).to_msg()
        speeds = dict(zip(SIDES, sample.speeds, strict=True))
        self.publish_speeds(speeds)
        self.wait_answers(self.command_wait_s)
        self.publish_joint_states(speeds, stamp, {'left': extra['applied_left'],
                                                  'right': extra['applied_right']})
        g = self.sim_config.geometry
        v, w = body_velocity(extra['true_left_rad_s'], extra['true_right_rad_s'], g)
        pose = Pose2D(extra['x'], extra['y'], extra['yaw'])
        self._truth_pub.publish(msgs.odometry(pose, v, w, stamp, *self.frames))
        self._sim_k = int(extra['k'])
        self._last_stamp = stamp

    # --- fast lock-step ----------------------------------------------------
    def _graph_ready(self) -> bool:
        """Each wheel has a node that both subscribes to its speed and publishes its command,
        every node of ``fast_wait_nodes`` subscribes to one of the sim's topics, and every
        subscription discovered on them is matched by the sim's writer (a discovered but not
        yet matched reader would miss the first sample and break the lock step).
        """
        def nodes(infos) -> set[str]:
            return {i.node_name for i in infos}
        writers = {self.resolve_topic_name(f'wheel/{s}/speed'): self._speed_pubs[s] for s in SIDES}
        writers[self.resolve_topic_name('joint_states')] = self._joint_pub
        writers[self.resolve_topic_name('sim/ground_truth')] = self._truth_pub
        writers['/clock'] = self._clock_pub
        subs: set[str] = set()
        for topic, pub in writers.items():
            infos = self.get_subscriptions_info_by_topic(topic)
            if pub.get_subscription_count() < len(infos):
                return False
            subs |= nodes(infos)
        if not set(self.fast_wait_nodes) <= subs:
            return False
        return all(nodes(self.get_publishers_info_by_topic(self.resolve_topic_name(f'wheel/{s}/command')))
                   & nodes(self.get_subscriptions_info_by_topic(self.resolve_topic_name(f'wheel/{s}/speed')))
                   for s in SIDES)

    def _references_expected(self) -> bool:
        return all(self.count_publishers(f'wheel/{s}/reference') > 0 for s in SIDES)

    def _begin_tick(self) -> None:
        """Phase A of sample k: publish /clock, then wait for the references (if any)."""
        self._ref_seen = {s: False for s in SIDES}
        self._phase_start = time.monotonic()
        self._clock_pub.publish(Clock(clock=self._stamp()))
        if self.fast_wait_references and self._references_expected():
            self._phase = 'references'
        else:
            self._measure_phase()

    def _measure_phase(self) -> None:
        """Phase B: publish the measurements and wait for both commands."""
        self._phase = 'commands'
        self._phase_start = time.monotonic()
        self._publish_all()

    def _on_reference(self, side: str) -> None:
        self._ref_seen[side] = True
        if self._phase == 'references' and all(self._ref_seen.values()):
            self._measure_phase()

    def on_command(self, side: str) -> None:
        if not self.fast:
            return
        if self._phase == 'references':
            # A command before this tick's samples are out is a late one of the last
            # tick: it must not count for this one (that would shift the wheel a sample).
            self.gates[side].take()
            return
        if self._phase == 'commands' and self.commands_fresh():
            self._step_fast()

    def _step_fast(self) -> None:
        self.stats.samples += 1
        self.plant.step(self.take_commands())
        self._begin_tick()

    def _fast_watchdog(self) -> None:
        if self._phase == 'idle':
            if self._graph_ready():
                self.get_logger().info('controllers found: stepping')
                self._begin_tick()
            return
        if time.monotonic() - self._phase_start < self.fast_timeout_s:
            return
        if self._phase == 'references':
            self.get_logger().warn(f'sample {self.plant.k}: no reference after '
                                   f'{self.fast_timeout_s:g} s; going on')
            self._measure_phase()
        else:
            late = [s for s, g in self.gates.items() if not g.fresh]
            self.get_logger().warn(f'sample {self.plant.k}: no command from {late} after '
                                   f'{self.fast_timeout_s:g} s; stepping without')
            self.stats.missed += 1        # stepped on timeout: commands did not come
            self._step_fast()

    def safe_stop(self) -> None:
        """Leave both motors at 0 (real time: the device loop writes 0 and exits)."""
        self.stop_device()
        self.zero_commands()


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(RoverSimNode, args, prog='rover_sim')


if __name__ == '__main__':
    raise SystemExit(main())
