"""Test-wide rules: DDS stays on this host, every run has its own ROS domain.

These are set at import time, before any test creates an rclpy context, so a
bare ``pytest`` obeys them as well as ``scripts/test``.
"""

import os

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'   # forced: never off this host
os.environ.pop('ROS_STATIC_PEERS', None)
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
# scripts/test runs the suite in two pytest-xdist workers.  Each takes a band of its own
# of the 100 domains, 50 apart, and a test's private domains lie inside its worker's
# band (helpers.own_domain_env), so the two workers' graphs never discover each other.
from helpers import DOMAIN_BAND  # noqa: E402  (the band is stated once, in helpers)
_worker = os.environ.get('PYTEST_XDIST_WORKER', '')
if _worker:
    _base = int(os.environ['ROS_DOMAIN_ID'])
    os.environ['ROS_DOMAIN_ID'] = str((_base - 1 + DOMAIN_BAND * int(_worker[2:])) % 100 + 1)
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
os.environ.setdefault('MPLBACKEND', 'Agg')


# --- fixtures for in-process ROS tests (CONVENTIONS.md, 11) ------------------------------


@pytest.fixture
def ros_context():
    """A private rclpy Context, shut down in ``finally`` whatever the test did."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture
def executor(ros_context):
    """A single-threaded executor on the test's context; its nodes are destroyed afterwards."""
    from rclpy.executors import SingleThreadedExecutor
    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        for node in list(ex.get_nodes()):
            stop = getattr(node, 'safe_stop', None)
            if callable(stop):
                stop()
            ex.remove_node(node)
            node.destroy_node()
        ex.shutdown(timeout_sec=1.0)



def pytest_configure(config):
    workers = getattr(config.option, 'numprocesses', None)
    if isinstance(workers, int) and workers > 100 // DOMAIN_BAND:
        raise pytest.UsageError(f'each pytest worker has {DOMAIN_BAND} ROS domains of its own: '
                                f'run the suite with at most {100 // DOMAIN_BAND} workers (-n)')


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """A test that takes an rclpy context (``ros_context``, ``executor``) needs DDS: it is
    marked ``ros`` whatever its module says, so ``scripts/test --quick`` (not ros, not
    processes) never starts DDS."""
    for item in items:
        if 'ros_context' in getattr(item, 'fixturenames', ()):
            item.add_marker(pytest.mark.ros)
    # The README's and docs' steps (one ordered test, about 70 s) first: a worker starts on
    # it while the other takes the rest, rather than one waiting for it at the end.
    items.sort(key=lambda item: item.name != 'test_the_readme_runs_on_path_b')
