"""Test-wide rules: DDS stays on this host, every run has its own ROS domain.

These are set at import time, before any test creates an rclpy context, so a
bare ``pytest`` obeys them as well as ``scripts/test``.
"""

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'   # forced: never off this host
os.environ.pop('ROS_STATIC_PEERS', None)
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
os.environ.setdefault('MPLBACKEND', 'Agg')
