"""``odometry``: rebuild the rover's trajectory from its wheel speeds (thin rclpy adapter).

* sub ``joint_states`` (sensor_msgs/JointState): both wheel speeds of each
  sample in one stamped message, from rover_sim or wheel_io;
* pub ``odom`` (nav_msgs/Odometry, frame ``odom``, child ``base_link``; twist
  in base_link; covariance from ``wheel_speed_noise_std_rad_s``);
* pub ``trajectory`` (nav_msgs/Path): the pose history (the newest
  ``trajectory_max_poses``), the paper's Figure 11;
* srv ``reset`` (std_srvs/Trigger): back to the initial pose, history cleared.
"""

from __future__ import annotations

from typing import Any, Sequence

from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from pip_rover_common import msgs
from pip_rover_common import ros_util as ru
from pip_rover_common.kinematics import DriveGeometry, Pose2D

from .odometry import OdometryConfig, OdometryIntegrator

P = ru.Param
#: The node's one parameter spec (all fixed at start).
PARAMETERS: list[ru.Param] = [
    P('wheel_radius_m', 0.1, 'wheel radius r in m', (1e-3, 10.0), fixed=True),
    P('track_m', 0.5, 'track H between the driven wheels in m', (1e-3, 100.0), fixed=True),
    P('wheel_speed_noise_std_rad_s', 0.05, 'per-wheel speed noise for the covariance',
      (0.0, 100.0), fixed=True),
    P('left_joint', 'left_wheel_joint', 'JointState name of the left wheel', fixed=True),
    P('right_joint', 'right_wheel_joint', 'JointState name of the right wheel', fixed=True),
    P('odom_frame', 'odom', 'frame of the pose', fixed=True),
    P('base_frame', 'base_link', 'child frame (of the twist)', fixed=True),
    P('initial_pose.x', 0.0, 'initial x in m', (-1e6, 1e6), fixed=True),
    P('initial_pose.y', 0.0, 'initial y in m', (-1e6, 1e6), fixed=True),
    P('initial_pose.yaw', 0.0, 'initial heading in rad', (-10.0, 10.0), fixed=True),
    P('trajectory_every', 20, 'publish trajectory every this many samples', (1, 100000), fixed=True),
    P('trajectory_max_poses', 12000, 'trajectory keeps the newest this many poses (12000: '
     '10 min at 20 Hz), so that a long run neither grows without bound nor slows down',
     (1, 10_000_000), fixed=True),
]
#: joint_states queue: a lock-step sim can run ahead of this node for a moment (another
#: process takes the core), and every sample dropped from the queue is distance lost.
JOINT_STATES_DEPTH = 1000


class OdometryNode(Node):
    def __init__(self, node_name: str = 'odometry', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        v = ru.declare_spec(self, PARAMETERS)
        self.core = OdometryIntegrator(OdometryConfig(
            geometry=DriveGeometry(v['wheel_radius_m'], v['track_m']),
            wheel_speed_noise_std_rad_s=v['wheel_speed_noise_std_rad_s']))
        self.initial = Pose2D(v['initial_pose.x'], v['initial_pose.y'], v['initial_pose.yaw'])
        self.core.reset(self.initial)
        self.joints = (v['left_joint'], v['right_joint'])
        self.frames = (v['odom_frame'], v['base_frame'])
        self.every = int(v['trajectory_every'])
        self.max_poses = int(v['trajectory_max_poses'])
        self._path = Path()
        self._path.header.frame_id = self.frames[0]
        self._n = 0
        self._odom_pub = self.create_publisher(Odometry, 'odom', 10)
        self._path_pub = self.create_publisher(Path, 'trajectory', 10)
        self.create_subscription(JointState, 'joint_states', self._on_joints, JOINT_STATES_DEPTH)
        self.create_service(Trigger, 'reset', self._on_reset)

    def _on_joints(self, msg: JointState) -> None:
        try:
            il, ir = msg.name.index(self.joints[0]), msg.name.index(self.joints[1])
            wl, wr = msg.velocity[il], msg.velocity[ir]
        except (ValueError, IndexError):
            return                           # another robot's joints, or no velocities
        t = Time.from_msg(msg.header.stamp).nanoseconds * 1e-9
        pose = self.core.update(wl, wr, t)
        poses = self._path.poses
        poses.append(msgs.pose_stamped(pose, msg.header.stamp, self.frames[0]))
        if len(poses) > self.max_poses:
            del poses[:len(poses) - self.max_poses]
        self._odom_pub.publish(msgs.odometry(
            pose, self.core.v, self.core.w, msg.header.stamp, *self.frames,
            pose_covariance=self.core.pose_covariance(),
            twist_covariance=self.core.twist_covariance()))
        self._n += 1
        if self._n % self.every == 0:
            self._path.header.stamp = msg.header.stamp
            self._path_pub.publish(self._path)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.core.reset(self.initial)
        self._path.poses = []
        response.success = True
        response.message = (f'odometry reset to ({self.initial.x:g}, {self.initial.y:g}, '
                            f'{self.initial.yaw:g})')
        return response


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(OdometryNode, args, prog='odometry')


if __name__ == '__main__':
    raise SystemExit(main())
