#!/usr/bin/env python3
"""Drive the rover with a body twist without ros2cli (path (b)).

    python examples/cmd_vel.py 0.3 0.0 --seconds 4

Publishes ``cmd_vel`` (geometry_msgs/TwistStamped, stamped now, as Jazzy's
diff_drive_controller and Nav2 take it) at 20 Hz, as
``ros2 topic pub -r 20 /cmd_vel geometry_msgs/msg/TwistStamped ...`` does, then
stops sending, so that twist_to_wheels' ``cmd_vel_timeout`` brings the rover to
rest. It prints the newest ``odom`` pose once a second. A
documented rclpy example, not a ros2cli replacement. Run it after
``source scripts/env.sh``, with twist_to_wheels, the controllers, odometry and
rover_sim (or wheel_io) running.
"""

import argparse
import math
import sys

import rclpy
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description='publish a constant TwistStamped on cmd_vel '
                                     'at 20 Hz')
    parser.add_argument('linear', type=float, help='linear.x in m/s')
    parser.add_argument('angular', type=float, help='angular.z in rad/s')
    parser.add_argument('--seconds', type=float, default=4.0)
    args = parser.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node('example_cmd_vel')
    pub = node.create_publisher(TwistStamped, 'cmd_vel', 10)
    last: list[Odometry] = []

    def on_odom(msg: Odometry) -> None:
        last[:] = [msg]

    node.create_subscription(Odometry, 'odom', on_odom, 10)

    def send() -> None:
        msg = TwistStamped()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.twist.linear.x, msg.twist.angular.z = args.linear, args.angular
        pub.publish(msg)

    def show() -> None:
        if last:
            p, q = last[0].pose.pose.position, last[0].pose.pose.orientation
            yaw = math.degrees(2.0 * math.atan2(q.z, q.w))
            v = last[0].twist.twist.linear.x
            print(f'odom x={p.x:6.2f} m  y={p.y:6.2f} m  yaw={yaw:6.1f} deg  v={v:5.2f} m/s',
                  flush=True)

    try:
        # Wait for twist_to_wheels and odometry (a node started just before may still be
        # starting), as `ros2 topic pub` waits for a matching subscription.
        deadline = node.get_clock().now().nanoseconds + 30 * 10**9
        while not (pub.get_subscription_count() and last):
            if node.get_clock().now().nanoseconds > deadline:
                print('cmd_vel.py: error: no subscriber of cmd_vel, or no odom, within 30 s; '
                      'is the graph running?', file=sys.stderr)
                return 1
            rclpy.spin_once(node, timeout_sec=0.05)
        node.create_timer(0.05, send)
        node.create_timer(1.0, show)
        end = node.get_clock().now().nanoseconds + int(args.seconds * 1e9)
        while rclpy.ok() and node.get_clock().now().nanoseconds < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
