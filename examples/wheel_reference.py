#!/usr/bin/env python3
"""Drive one wheel's PIP loop by hand without ros2cli (path (b)).

    python examples/wheel_reference.py left 3.0 --seconds 5

Publishes `wheel/<side>/reference` (sensor_msgs/JointState, velocity in
rad/s, stamp 0: "from the next sample on") at 20 Hz, as
`ros2 topic pub -r 20 /wheel/left/reference ...` does, and prints each speed
sample and the controller's command, each with its stamp (a command carries
the stamp of the sample it answers), as `ros2 topic echo` of both would.
At the end it sends a reference of 0. A documented rclpy example, not a
ros2cli replacement. Run it after `source scripts/env.sh`, with a
controller and rover_sim (or wheel_io) running.
"""

import argparse
import sys

import rclpy
from sensor_msgs.msg import JointState


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description='publish a constant wheel-speed reference at 20 Hz')
    parser.add_argument('side', choices=('left', 'right'))
    parser.add_argument('speed', type=float, help='reference in rad/s')
    parser.add_argument('--seconds', type=float, default=5.0)
    args = parser.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node('example_wheel_reference')
    joint = f'{args.side}_wheel_joint'
    pub = node.create_publisher(JointState, f'wheel/{args.side}/reference', 10)
    def show(kind: str, value: float, unit: str, msg: JointState) -> None:
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        print(f'{kind:7s} stamp={stamp:.2f} s  {value:8.3f} {unit}', flush=True)

    def on_command(msg: JointState) -> None:
        show('command', msg.effort[0] if msg.effort else float('nan'), '%', msg)

    def on_speed(msg: JointState) -> None:
        show('speed', msg.velocity[0] if msg.velocity else float('nan'), 'rad/s', msg)

    node.create_subscription(JointState, f'wheel/{args.side}/command', on_command, 10)
    node.create_subscription(JointState, f'wheel/{args.side}/speed', on_speed, 10)

    def send(speed: float) -> None:
        pub.publish(JointState(name=[joint], velocity=[speed]))   # stamp 0: from the next sample on

    try:
        # Wait for the controller and the I/O node (a node started just before may still
        # be starting), as `ros2 topic pub` waits for a matching subscription.
        deadline = node.get_clock().now().nanoseconds + 30 * 10**9
        while not (pub.get_subscription_count()
                   and node.count_publishers(f'wheel/{args.side}/speed')):
            if node.get_clock().now().nanoseconds > deadline:
                print(f'wheel_reference.py: error: no controller of the {args.side} wheel, or no '
                      'speed samples, within 30 s; is the graph running?', file=sys.stderr)
                return 1
            rclpy.spin_once(node, timeout_sec=0.05)
        node.create_timer(0.05, lambda: send(args.speed))
        end = node.get_clock().now().nanoseconds + int(args.seconds * 1e9)
        while rclpy.ok() and node.get_clock().now().nanoseconds < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        send(0.0)
        return 0
    except KeyboardInterrupt:
        send(0.0)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
