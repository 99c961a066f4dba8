#!/usr/bin/env python3
"""Watch the rover's odometry without ros2cli (path (b)).

    python examples/echo_odom.py                 # as `ros2 topic echo /odom`, one line per message
    python examples/echo_odom.py --count 5 --topic pose

Prints the stamp, x, y, yaw, and the body's forward speed and turn rate of
each nav_msgs/Odometry message. A documented rclpy example, not a ros2cli
replacement. Run it after `source scripts/env.sh` so that it is on this run's
ROS domain.
"""

import argparse
import math
import os
import sys

import rclpy
from nav_msgs.msg import Odometry

DOMAIN = os.environ.get('ROS_DOMAIN_ID', '0')


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description='print nav_msgs/Odometry as one line each')
    parser.add_argument('--topic', default='odom')
    parser.add_argument('--count', type=int, default=0, help='stop after N messages (0: never)')
    parser.add_argument('--timeout', type=float, default=30.0, help='seconds to wait for the first one')
    args = parser.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node('example_echo_odom')
    seen = []

    def show(msg: Odometry) -> None:
        p, q, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
        yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        print(f't={stamp:.3f} s  x={p.x:.3f} m  y={p.y:.3f} m  yaw={math.degrees(yaw):.2f} deg  '
              f'v={t.linear.x:.3f} m/s  w={t.angular.z:.3f} rad/s', flush=True)
        seen.append(stamp)

    node.create_subscription(Odometry, args.topic, show, 10)
    try:
        deadline = node.get_clock().now().nanoseconds + int(args.timeout * 1e9)
        while rclpy.ok() and (args.count == 0 or len(seen) < args.count):
            rclpy.spin_once(node, timeout_sec=0.1)
            if not seen and node.get_clock().now().nanoseconds > deadline:
                print(f'echo_odom.py: error: nothing on {args.topic} within {args.timeout:g} s; '
                      f'is the graph running on ROS_DOMAIN_ID {DOMAIN}?', file=sys.stderr)
                return 1
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
