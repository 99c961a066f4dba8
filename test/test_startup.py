"""A bad start-up parameter is refused before the node runs, for every
node and every ranged parameter of its spec (generated from the spec), and the one main
of every executable turns that into one line and exit code 2 (a process check)."""

import subprocess

import pytest

from helpers import executable, own_domain_env

pytestmark = pytest.mark.ros


def _specs():
    from pip_rover_control import controller_node
    from pip_rover_hw.io_node import WheelIONode
    from pip_rover_hw.wheel_io_node import WheelIONodeU12
    from pip_rover_planner import odometry_node, planner_node, twist_node
    from pip_rover_sim import sim_node
    from pip_rover_sim.sim_node import RoverSimNode
    return [(controller_node.PIPControllerNode, controller_node.PARAMETERS),
            (planner_node.PathPlannerNode, planner_node.PARAMETERS),
            (odometry_node.OdometryNode, odometry_node.PARAMETERS),
            (twist_node.TwistToWheelsNode, twist_node.PARAMETERS),
            (RoverSimNode, WheelIONode.PARAMETERS + sim_node.PARAMETERS),
            (WheelIONodeU12, WheelIONode.PARAMETERS)]


def test_every_ranged_parameter_refuses_a_bad_start_value(ros_context):
    from rclpy.exceptions import ParameterException
    from rclpy.parameter import Parameter
    tried = 0
    for cls, spec in _specs():
        for p in spec:
            if p.range is None or isinstance(p.default, bool):
                continue
            lo, hi = p.range
            bad = hi + abs(hi) + 1 if isinstance(p.default, float) else int(hi) + 1
            with pytest.raises((ParameterException, ValueError)):
                node = cls(f'n{tried}', context=ros_context, use_global_arguments=False,
                           parameter_overrides=[Parameter(p.name, value=bad)])
                node.destroy_node()                 # not reached when refused
            tried += 1
    assert tried > 60


@pytest.mark.parametrize('pkg, exe, arg', [
    ('pip_rover_control', 'pip_controller', 'design.r:=-1.0'),
    ('pip_rover_planner', 'odometry', 'track_m:=0.0'),
    ('pip_rover_hw', 'wheel_io', 'sample_rate_hz:=.nan'),
    ('pip_rover_planner', 'path_planner', 'tracking.mode:=sideways'),
])
def test_a_bad_start_parameter_is_one_line_and_exit_2(pkg, exe, arg):
    res = subprocess.run([executable(pkg, exe), '--ros-args', '-p', arg], env=own_domain_env(35),
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert res.stderr.startswith(f'{exe}: error: ')


def _commands():
    """Every executable of the packages (their setup.py entry points) that is a command,
    not a node (a node's arguments are ROS arguments: the test above): it parses its own."""
    import importlib
    import inspect
    import re

    from helpers import ROOT
    out = []
    for setup in sorted(ROOT.glob('src/*/setup.py')):
        for name, module in re.findall(r"'(\w+) = ([\w.]+):main'", setup.read_text()):
            if 'OneLineParser(' in inspect.getsource(importlib.import_module(module)):
                out.append((setup.parent.name, name))
    return out


COMMANDS = _commands()


def test_the_commands_are_the_ones_named_here():
    assert {exe for _pkg, exe in COMMANDS} == {
        'pip_design', 'identify', 'track_design', 'mission', 'robustness', 'record',
        'mission_report'}


@pytest.mark.processes
@pytest.mark.parametrize('pkg, exe', COMMANDS)
def test_every_command_refuses_an_unknown_option_in_one_line_exit_2(pkg, exe):
    res = subprocess.run([executable(pkg, exe), '--no-such-option'], env=own_domain_env(35),
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert res.stderr.startswith(f'{exe}: error: ') and 'Traceback' not in res.stderr


@pytest.mark.processes
@pytest.mark.parametrize('pkg, exe, args', [
    # identify's SRIV settings: a NaN or negative tolerance was taken (it never converged,
    # exit 0), and --max-iter 0 was an UnboundLocalError traceback.
    ('pip_rover_control', 'identify', ['x.csv', '--input', 'u', '--output', 'y', '--orders',
                                       '1', '1', '1', '--tol', 'nan']),
    ('pip_rover_control', 'identify', ['x.csv', '--input', 'u', '--output', 'y', '--orders',
                                       '1', '1', '1', '--tol', '-1']),
    ('pip_rover_control', 'identify', ['x.csv', '--input', 'u', '--output', 'y', '--orders',
                                       '1', '1', '1', '--max-iter', '0']),
    ('pip_rover_control', 'identify', ['x.csv', '--input', 'u', '--output', 'y', '--orders',
                                       '1', '1', '1', '--sample-time', 'nan']),
    ('pip_rover_control', 'pip_design', ['--a', '-0.25', '--b', '1.26', '--q', '1', '1',
                                         '--r', 'nan']),
    ('pip_rover_planner', 'track_design', ['--bandwidth', 'nan']),
    ('pip_rover_sim', 'mission', ['--max-sim-time', 'nan']),
    ('pip_rover_sim', 'mission', ['--pose-fixes', '-1']),
    ('pip_rover_sim', 'robustness', ['--perturb', 'x.yaml', '--jobs', '0']),
    ('pip_rover_sim', 'robustness', ['--perturb', 'x.yaml', '--runs', '1e1']),
    ('pip_rover_sim', 'robustness', ['--perturb', 'x.yaml', '--tol-heading', 'inf']),
])
def test_a_bad_number_is_one_line_exit_2(pkg, exe, args):
    from helpers import ROOT
    res = subprocess.run([executable(pkg, exe), *args], env=own_domain_env(35), cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert res.stderr.startswith(f'{exe}: error: ') and 'Traceback' not in res.stderr
