#!/usr/bin/env python3
"""Call a std_srvs/Trigger service without ros2cli (path (b)).

    python examples/trigger.py /odometry/reset   # ros2 service call /odometry/reset std_srvs/srv/Trigger

A documented rclpy example, not a ros2cli replacement. Run it after
`source scripts/env.sh` so that it is on this run's ROS domain.
"""

import os
import sys

import rclpy
from std_srvs.srv import Trigger

DOMAIN = os.environ.get('ROS_DOMAIN_ID', '0')


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print('usage: trigger.py SERVICE', file=sys.stderr)
        return 2
    rclpy.init()
    node = rclpy.create_node('example_trigger')
    try:
        client = node.create_client(Trigger, argv[0])
        if not client.wait_for_service(timeout_sec=30.0):
            print(f'trigger.py: error: no service {argv[0]} on ROS_DOMAIN_ID {DOMAIN}; '
                  'is the graph running?', file=sys.stderr)
            return 1
        future = client.call_async(Trigger.Request())
        rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
        response = future.result()
        if response is None:
            print(f'trigger.py: error: {argv[0]} did not answer within 10 s', file=sys.stderr)
            return 1
        print(f'success: {response.success}  message: {response.message!r}')
        return 0 if response.success else 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
