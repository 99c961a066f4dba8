"""``twist_to_wheels``: drive the PIP wheel loops with ``cmd_vel`` (a thin rclpy adapter).

* sub ``cmd_vel``: geometry_msgs/TwistStamped (``use_stamped:=true``, the default,
  as diff_drive_controller in Jazzy), or geometry_msgs/Twist (``use_stamped:=false``,
  as teleop_twist_keyboard and Nav2 can send); ``linear.x`` and ``angular.z`` are
  used, the rest of a planar robot's twist ignored;
* sub ``joint_states`` (sensor_msgs/JointState): the I/O node's samples, the one clock;
* sub ``wheel/<side>/closed_loop`` (pip_rover_interfaces/ClosedLoop): the wheels' loops,
  on which the faster wheel's reference is equalised to the slower's (``equalise``), as
  the planner does; until both are known the references go out unequalised;
* pub ``wheel/left/reference``, ``wheel/right/reference`` (sensor_msgs/JointState,
  one joint): sample k's joint states bring the references of sample k+1, stamped for
  it, as the planner's.  Nothing goes out before the node is ready
  (:mod:`pip_rover_common.readiness`, with ``wait_for_nodes``);
* service ``~/stop`` (std_srvs/Trigger): a commanded stop, at once; it holds, refusing
  commands that move, until a zero twist comes;
* pub ``diagnostics``: what the rover is doing (driving, coming to rest, at rest, by the
  joint states' own wheel speeds), the limits a command meets, commands rejected, and
  publishers of ``cmd_vel`` of the other type.

A command that a limit changes is said once (and again when that changes): which limit,
and its value; a reverse, for wheels that do not reverse, is a WARN. A publisher of
``cmd_vel`` with the type this node does not take is found on the graph and said once
at ERROR, with the parameter to change.

The limits (:mod:`.twist`) are diff_drive_controller's, under its parameter names:
velocity saturation keeps the curvature; a command older than
``cmd_vel_timeout`` (0.5 s) stops the rover: the references go out as stops (0, with
effort 0), on which the controllers drive 0 at once.  A command is taken at the next
sample; its age is measured on the steady clock in real time and on the sample clock
under a lock-step sim (``use_sim_time``), so a lock-step run does not depend on how
fast it runs.

**Who has the wheels.** ``path_planner`` and ``twist_to_wheels`` both publish
wheel references, so one of them at a time may drive (``enabled``, a live parameter
on each; :mod:`pip_rover_common.sources`).  Disabled while driving, a node sends a
stop, then publishes nothing; each keeps its publishers, so a disabled planner and an enabled twist_to_wheels can run side
by side.  Enabling one is refused while the other still sends references; if both
are enabled, the controllers take the first one heard and refuse the other's.
"""

from __future__ import annotations

import math
import time
from typing import Any, Sequence

from geometry_msgs.msg import Twist, TwistStamped
from pip_rover_interfaces.msg import ClosedLoop
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from pip_rover_common import msgs
from pip_rover_common import ros_util as ru
from pip_rover_common.kinematics import DriveGeometry, body_velocity
from pip_rover_common.lines import WARN
from pip_rover_common.params import JOINT_NAMES, SAMPLE_RATE_HZ, build, rows
from pip_rover_common.readiness import WAIT_FOR_NODES, Readiness

from .twist import TwistLimits, TwistToWheels

#: Below these the joint states' wheel speeds say the rover is at rest.
MOVING_M_S, MOVING_RAD_S = 0.02, 0.05

P = ru.Param
#: The node's one parameter spec.
PARAMETERS: list[ru.Param] = [
    P('enabled', True, 'publish wheel references (exactly one of path_planner and '
      'twist_to_wheels may be enabled)'),
    P('use_stamped', True, 'cmd_vel is geometry_msgs/TwistStamped (false: Twist)', fixed=True),
    *rows(TwistLimits),
    *rows(DriveGeometry),
    SAMPLE_RATE_HZ,
    WAIT_FOR_NODES,
    JOINT_NAMES,
]


def limits_from_parameters(v: dict[str, Any]) -> TwistLimits:
    return build(TwistLimits, v, geometry=build(DriveGeometry, v))


class TwistToWheelsNode(Node):
    def __init__(self, node_name: str = 'twist_to_wheels', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        v = ru.declare_spec(self, PARAMETERS)
        self.enabled = bool(v['enabled'])
        self.core = TwistToWheels(limits_from_parameters(v))
        self.period_s = 1.0 / v['sample_rate_hz']
        if len(v['joint_names']) != 2:
            raise ValueError(f'joint_names must have 2 entries, found {len(v["joint_names"])}')
        joints = dict(zip(('left', 'right'), v['joint_names'], strict=True))
        self._pubs = {s: self.create_publisher(JointState, f'wheel/{s}/reference',
                                                     ru.SAMPLE_DEPTH)
                      for s in joints}
        self._msgs = {s: msgs.WheelMessage(j, 'velocity', self.get_fully_qualified_name())
                      for s, j in joints.items()}
        self._stops = {s: msgs.WheelMessage(j, 'velocity', self.get_fully_qualified_name(),
                                            stop=True) for s, j in joints.items()}
        self._diag = ru.DiagnosticReporter(self, f'{self.get_name()}: twist to wheels', 'cmd_vel')
        self._moving = (0.0, 0.0)            # the body twist the joint states measure
        self.cmd_vel_type = 'geometry_msgs/msg/' + ('TwistStamped' if v['use_stamped'] else 'Twist')
        self.use_stamped = bool(v['use_stamped'])
        self.mismatched: dict[str, str] = {}  # publisher -> its cmd_vel type, said once each
        if v['use_stamped']:
            self.create_subscription(TwistStamped, 'cmd_vel', self._on_stamped, 10)
        else:
            self.create_subscription(Twist, 'cmd_vel', self._on_twist, 10)
        self.period_ns = int(round(self.period_s * 1e9))
        self.sim_time = bool(self.get_parameter('use_sim_time').value)
        self._last_tick_ns: int | None = None
        self.readiness = Readiness(self, v['wait_for_nodes'] or [])
        self.create_subscription(JointState, 'joint_states', self._on_joints, ru.SAMPLE_DEPTH)
        for side in joints:
            self.create_subscription(ClosedLoop, f'wheel/{side}/closed_loop',
                                     lambda m, side=side: self._on_closed_loop(side, m),
                                     ru.LATCHED)
        self.create_service(Trigger, '~/stop', self._on_stop)
        self.create_timer(1.0, self._check, clock=ru.steady_clock())
        ru.validated_parameters(self, PARAMETERS, limits_from_parameters, self._apply)
        self._sources = ru.SourceGuard(self, joints, lambda: self.enabled)

    def _now_s(self) -> float:
        """The time a command's age is measured on: the sample clock under a lock-step
        sim (its /clock), the steady clock in real time."""
        return (self.get_clock().now().nanoseconds if self.sim_time
                else time.monotonic_ns()) * 1e-9

    def _on_stamped(self, msg: TwistStamped) -> None:
        stamp = msgs.stamp_to_ns(msg.header.stamp)
        # Its age by the stamp, on the node's clock (ROS time, or sim time in lock step), as
        # diff_drive_controller measures it; a stamp of 0 is "now".
        age = None if stamp == 0 else (self.get_clock().now().nanoseconds - stamp) * 1e-9
        self._on_twist(msg.twist, age)

    def _on_twist(self, msg: Twist, age_s: float | None = None) -> None:
        if not self.enabled:
            return                            # disabled: commands are not taken
        why = self.core.command(msg.linear.x, msg.angular.z, self._now_s(), age_s)
        ru.say(self, self.core.refusal(why, age_s))

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self.enabled:
            response.success, response.message = False, 'disabled: not driving'
            return response
        self.core.halt()
        self.get_logger().info('stop commanded (~/stop): the references are stops until a '
                               'zero twist comes')
        response.success = True
        response.message = ('stopping now: the references are stops from the next sample; '
                            'cmd_vel drives again after a zero twist')
        return response

    def _on_closed_loop(self, side: str, msg: ClosedLoop) -> None:
        data = msgs.closed_loop_data(msg)
        ru.say(self, self.core.set_wheel_loop(side, data.num, data.den, data.sample_time_s))

    def _on_joints(self, msg: JointState) -> None:
        if len(msg.velocity) >= 2 and all(math.isfinite(w) for w in msg.velocity[:2]):
            self._moving = body_velocity(msg.velocity[0], msg.velocity[1],
                                         self.core.limits.geometry)
        self._tick(msgs.stamp_to_ns(msg.header.stamp))

    def _tick(self, stamp_ns: int) -> None:
        """Sample ``stamp_ns``: the references of the next sample."""
        # Disabled, it still ticks until the rover is at rest, then publishes nothing.
        if (not self.enabled and self.core.at_rest) or (self._last_tick_ns is not None
                                                        and stamp_ns <= self._last_tick_ns):
            return
        # Nothing goes out until the node is ready (as the planner: a reference reaching
        # one wheel and not the other would turn the rover).
        if not self.readiness.check():
            return
        dt = self.period_s if self._last_tick_ns is None else (stamp_ns - self._last_tick_ns) * 1e-9
        self._last_tick_ns = stamp_ns
        out_ns = stamp_ns + self.period_ns
        wl, wr = self.core.step(out_ns * 1e-9 if self.sim_time else self._now_s(),
                                min(dt, 10 * self.period_s))
        out = self._stops if self.core.stopped else self._msgs
        for side, w in (('left', wl), ('right', wr)):
            self._pubs[side].publish(out[side](out_ns, w))
        ru.say(self, self.core.limits_said())
        if self._diag.changed(*self._state()):
            self._check()

    def _state(self) -> tuple[int, str]:
        if self.mismatched:
            return ru.ERROR, f'cmd_vel publishers of another type than {self.cmd_vel_type}'
        moving = abs(self._moving[0]) > MOVING_M_S or abs(self._moving[1]) > MOVING_RAD_S
        level, message = self.core.state(self.enabled, moving)
        return (ru.WARN if level == WARN else ru.OK), message

    def _find_mismatched(self) -> None:
        """Publishers of cmd_vel with the other type, each said once at ERROR."""
        topic = self.resolve_topic_name('cmd_vel')
        found = {f'{i.node_namespace.rstrip("/")}/{i.node_name}': i.topic_type
                 for i in self.get_publishers_info_by_topic(topic)
                 if i.topic_type != self.cmd_vel_type}
        for who, kind in found.items():
            if self.mismatched.get(who) != kind:
                self.get_logger().error(
                    f'{topic}: {who} publishes {kind}, but this node takes {self.cmd_vel_type} '
                    f'(use_stamped {str(self.use_stamped).lower()}), so its commands are not '
                    f'heard: start twist_to_wheels with -p use_stamped:='
                    f'{str(not self.use_stamped).lower()}, or have the publisher send '
                    f'{self.cmd_vel_type} (teleop_twist_keyboard: -p stamped:='
                    f'{str(self.use_stamped).lower()})')
        self.mismatched = found

    def _check(self) -> None:
        """Diagnostics: once a second, and at once on a change of state (each tick); the
        graph's cmd_vel publishers are looked at once a second, outside the sample path."""
        self._find_mismatched()
        self._diag.publish(
            self.get_clock().now().to_msg(), *self._state(),
            {'enabled': self.enabled, 'timed_out': self.core.timed_out,
             'rejected': self.core.rejected, 'stale': self.core.stale,
             'future': self.core.future, 'halted': self.core.halted,
             'held': self.core.held, 'linear_m_s': self.core.twist[0],
             'angular_rad_s': self.core.twist[1], 'measured_linear_m_s': self._moving[0],
             'measured_angular_rad_s': self._moving[1],
             'limited_by': ', '.join(self.core.limited_by),
             'mismatched_publishers': ', '.join(f'{w} ({t})'
                                                for w, t in self.mismatched.items())})

    def _apply(self, limits: TwistLimits, params) -> None:
        ru.say(self, self.core.set_limits(limits))
        enabled = bool(self.get_parameter('enabled').value)
        if self.enabled and not enabled:
            self.core.stop()                  # to rest under the ramps, then silent
            self.get_logger().info('disabled: a stop, then no references')
        self.enabled = enabled
        self._sources.update()

    def safe_stop(self) -> None:
        """References of 0 from now on (stamped 0)."""
        if self.enabled:
            for side in self._pubs:
                self._pubs[side].publish(self._msgs[side](0, 0.0))


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(TwistToWheelsNode, args, prog='twist_to_wheels')


if __name__ == '__main__':
    raise SystemExit(main())
