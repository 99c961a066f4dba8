"""Message conversion: the one place it happens.

Poses, odometry and paths (odometry, planner, rover_sim's ground truth), polygons
(the planner's obstacle), the wheel loop's stamped
one-joint JointState messages (speeds, references, commands), a wheel's
closed loop (``pip_rover_interfaces/ClosedLoop``) and the I/O loop's figures
(``pip_rover_interfaces/IOStatistics``).
"""

from __future__ import annotations

import math
from typing import Iterable, NamedTuple, Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import (Point32, PolygonStamped, Pose, PoseStamped, Quaternion,
                               TransformStamped)
from nav_msgs.msg import Odometry, Path
from pip_rover_interfaces.msg import ClosedLoop, IOStatistics
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from .kinematics import Pose2D, quaternion_to_yaw  # noqa: F401 - re-exported with the helpers


def yaw_to_quaternion(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def pose(p: Pose2D) -> Pose:
    """A planar pose as geometry_msgs/Pose (z = 0, yaw about z)."""
    msg = Pose()
    msg.position.x, msg.position.y = float(p.x), float(p.y)
    msg.orientation = yaw_to_quaternion(p.yaw)
    return msg


def pose_stamped(pose: Pose2D, stamp: Time, frame_id: str) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.pose.position.x = float(pose.x)
    msg.pose.position.y = float(pose.y)
    msg.pose.orientation = yaw_to_quaternion(pose.yaw)
    return msg


def transform(pose: Pose2D, stamp: Time, frame_id: str, child_frame_id: str) -> TransformStamped:
    """geometry_msgs/TransformStamped: ``child_frame_id`` at ``pose`` in ``frame_id``."""
    msg = TransformStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.transform.translation.x, msg.transform.translation.y = float(pose.x), float(pose.y)
    msg.transform.rotation = yaw_to_quaternion(pose.yaw)
    return msg


def odometry(pose: Pose2D, v_m_s: float, omega_rad_s: float, stamp: Time, frame_id: str,
             child_frame_id: str, pose_covariance: Sequence[float] | None = None,
             twist_covariance: Sequence[float] | None = None, *,
             into: Odometry | None = None) -> Odometry:
    """nav_msgs/Odometry: pose in ``frame_id``, twist in ``child_frame_id`` (REP-105).

    ``into``: a message to fill in place (a publisher's own, reused every sample, as
    :class:`WheelMessage` does) instead of a new one.
    """
    msg = Odometry() if into is None else into
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    position, q = msg.pose.pose.position, msg.pose.pose.orientation
    position.x, position.y = float(pose.x), float(pose.y)
    q.z, q.w = math.sin(pose.yaw / 2.0), math.cos(pose.yaw / 2.0)
    msg.twist.twist.linear.x = float(v_m_s)
    msg.twist.twist.angular.z = float(omega_rad_s)
    if pose_covariance is not None:
        msg.pose.covariance = [float(c) for c in pose_covariance]
    if twist_covariance is not None:
        msg.twist.covariance = [float(c) for c in twist_covariance]
    return msg


def path(poses: Iterable[Pose2D], stamp: Time, frame_id: str) -> Path:
    msg = Path()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.poses = [pose_stamped(p, stamp, frame_id) for p in poses]
    return msg


def polygon(vertices: Sequence[Sequence[float]], stamp: Time, frame_id: str) -> PolygonStamped:
    """A footprint as geometry_msgs/PolygonStamped (z = 0); no vertices: an empty polygon."""
    msg = PolygonStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.polygon.points = [Point32(x=float(x), y=float(y), z=0.0) for x, y in vertices]
    return msg


def pose_from_odometry(msg: Odometry) -> Pose2D:
    return Pose2D(msg.pose.pose.position.x, msg.pose.pose.position.y,
                  quaternion_to_yaw(msg.pose.pose.orientation))


# --- the wheel loop: one joint per sensor_msgs/JointState, the stamp is the sample's ----


def stamp_to_ns(stamp: Time) -> int:
    """A builtin_interfaces/Time as integer nanoseconds (exact: the sample's identity)."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(ns: int) -> Time:
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


class WheelMessage:
    """One wheel topic's message, made once and set in place for every sample.

    The hot path of the wheel loop: building a JointState (header, time, arrays,
    each setter's checks) costs several times what publishing it does, and rclpy
    serializes a message inside ``publish``, so one object per publisher serves.
    """

    def __init__(self, joint: str, field: str, source: str = '', *, stop: bool = False) -> None:
        self.msg = JointState(name=[joint])
        self.msg.header.frame_id = source          # a reference's source (see sources.py)
        if stop:                                   # a stop: the reference 0, effort 0 now
            self.msg.effort = [0.0]
        setattr(self.msg, field, [0.0])
        self._values = getattr(self.msg, field)       # the message's own array
        self._stamp = self.msg.header.stamp

    def __call__(self, stamp_ns: int, value: float) -> JointState:
        self._stamp.sec, self._stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self._values[0] = value
        return self.msg


def wheel_message(joint: str, stamp_ns: int, *, velocity: float | None = None,
                  effort: float | None = None) -> JointState:
    """One wheel's sample, reference (``velocity``, rad/s) or command (``effort``, %),
    as a new message (see :class:`WheelMessage` for the loop's own publishers)."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = [joint]
    if velocity is not None:
        msg.velocity = [float(velocity)]
    if effort is not None:
        msg.effort = [float(effort)]
    return msg


def is_stop(msg: JointState) -> bool | None:
    """Whether a wheel reference is a stop: ``velocity`` 0 with ``effort`` 0, "the
    reference is 0 and the drive 0 from this sample on" (a controller goes to standstill
    at once). False for a reference without ``effort``; None for one whose effort is
    not 0 (a reference sets no other drive: refused)."""
    if len(msg.effort) < 1:
        return False
    return True if msg.effort[0] == 0.0 else None


def wheel_value(msg: JointState, field: str) -> tuple[str, int, float] | None:
    """``(joint, stamp_ns, value)`` of a one-wheel message's ``field`` ('velocity' or
    'effort'); None if it carries none.  A message without a name (as a hand-typed
    ``ros2 topic pub`` sends) counts as the topic's own wheel."""
    values = getattr(msg, field)
    if len(values) < 1:
        return None
    return (msg.name[0] if msg.name else '', stamp_to_ns(msg.header.stamp), float(values[0]))


# --- a wheel's closed loop ---------------------------------------------------------------


class WheelLoopData(NamedTuple):
    """What a ``ClosedLoop`` message says, as plain values."""

    wheel: str
    num: tuple[float, ...]
    den: tuple[float, ...]
    sample_time_s: float
    settling_samples: int
    max_speed_rad_s: float            # inf: no finite limit
    standstill: bool
    speed_noise_std_rad_s: float      # NaN: not measured yet


def closed_loop(wheel: str, num: Sequence[float], den: Sequence[float], sample_time_s: float, *,
                settling_samples: int, gains: Sequence[float], max_speed_rad_s: float,
                standstill: bool, stamp_ns: int,
                speed_noise_std_rad_s: float = math.nan) -> ClosedLoop:
    """A wheel's closed loop, reference to speed (``num``/``den`` in powers of z^-1)."""
    return ClosedLoop(header=Header(stamp=ns_to_stamp(stamp_ns)), wheel=wheel,
                      num=[float(x) for x in num], den=[float(x) for x in den],
                      sample_time_s=float(sample_time_s), settling_samples=int(settling_samples),
                      gains=[float(x) for x in gains], max_speed_rad_s=float(max_speed_rad_s),
                      standstill=bool(standstill),
                      speed_noise_std_rad_s=float(speed_noise_std_rad_s))


def closed_loop_data(msg: ClosedLoop) -> WheelLoopData:
    return WheelLoopData(msg.wheel, tuple(msg.num), tuple(msg.den), float(msg.sample_time_s),
                         int(msg.settling_samples), float(msg.max_speed_rad_s), bool(msg.standstill),
                         float(msg.speed_noise_std_rad_s))


#: IOStatistics' scalar fields, under the same names as on an I/O node's diagnostics.
IO_FIGURES = ('samples', 'missed_samples', 'sampling_lateness_p50_ms',
              'sampling_lateness_p99_ms', 'sampling_lateness_max_ms', 'command_latency_p50_ms',
              'command_latency_p99_ms', 'command_latency_max_ms', 'relay_delay_p50_ms',
              'relay_delay_p99_ms', 'node_round_trip_p50_ms', 'node_round_trip_p99_ms')
#: ... and its per-wheel counts (``<side>_<name>`` on diagnostics).
IO_WHEEL_COUNTS = ('unanswered_samples', 'rejected_commands', 'old_commands', 'watchdog_stops')


def io_statistics(values: dict, wheels: Sequence[str], stamp_ns: int) -> IOStatistics:
    """The I/O loop's figures from the values an I/O node reports (a figure it does not
    have in this mode is NaN)."""
    msg = IOStatistics(header=Header(stamp=ns_to_stamp(stamp_ns)), wheels=list(wheels))
    for name in IO_FIGURES:
        default = 0 if name in ('samples', 'missed_samples') else math.nan
        setattr(msg, name, type(default)(values.get(name, default)))
    for name in IO_WHEEL_COUNTS:
        setattr(msg, name, [int(values.get(f'{w}_{name}', 0)) for w in wheels])
    return msg


def io_figures(msg: IOStatistics) -> dict[str, float | int]:
    """An IOStatistics as the flat figures of :func:`io_statistics`' ``values``."""
    out: dict[str, float | int] = {name: getattr(msg, name) for name in IO_FIGURES}
    for name in IO_WHEEL_COUNTS:
        out.update({f'{w}_{name}': v for w, v in zip(msg.wheels, getattr(msg, name), strict=True)})
    return out
