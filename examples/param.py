#!/usr/bin/env python3
"""List, get or set a running node's parameters without ros2cli (path (b)).

    python examples/param.py /right_pip                          # list, as `ros2 param list /right_pip`
    python examples/param.py /right_pip design.q                 # get,  as `ros2 param get`
    python examples/param.py /right_pip design.q "[50.0, 1.0]"   # set,  as `ros2 param set`

A documented rclpy example, not a ros2cli replacement: it calls the node's
ListParameters, GetParameters or SetParameters service through rclpy's
AsyncParameterClient, and types VALUE by YAML, as `ros2 param set` does.
Run it after `source scripts/env.sh` so that it is on this run's ROS domain.
"""

import os
import sys

import rclpy
import yaml
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

DOMAIN = os.environ.get('ROS_DOMAIN_ID', '0')


def main(argv: list[str]) -> int:
    if not 1 <= len(argv) <= 3:
        print(__doc__.strip().splitlines()[0], '\nusage: param.py NODE [NAME [VALUE]]', file=sys.stderr)
        return 2
    target, rest = argv[0], argv[1:]
    rclpy.init()
    node = rclpy.create_node('example_param')
    try:
        client = AsyncParameterClient(node, target)
        if not client.wait_for_services(timeout_sec=30.0):
            print(f'param.py: error: no node {target} on ROS_DOMAIN_ID {DOMAIN}; is the graph running?',
                  file=sys.stderr)
            return 1
        if not rest:
            future = client.list_parameters()
        elif len(rest) == 1:
            future = client.get_parameters(rest)
        else:
            future = client.set_parameters([Parameter(rest[0], value=yaml.safe_load(rest[1]))])
        rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
        response = future.result()
        if response is None:
            print(f'param.py: error: {target} did not answer within 10 s', file=sys.stderr)
            return 1
        if not rest:
            print('\n'.join(sorted(response.result.names)))
        elif len(rest) == 1:
            print(parameter_value_to_python(response.values[0]))
        else:
            result = response.results[0]
            print('Set parameter successful' if result.successful
                  else f'Setting parameter failed: {result.reason}')
            return 0 if result.successful else 1
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
