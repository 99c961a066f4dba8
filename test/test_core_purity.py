"""The numpy/scipy cores import no ROS (CONVENTIONS.md, 1 and 9) and their docstring examples run."""

import doctest
import importlib
import subprocess
import sys

import pytest

CORE_MODULES = [
    'pip_rover_common.validate',
    'pip_rover_common.kinematics',
    'pip_rover_common.fileio',
    'pip_rover_common.cli',
    'pip_rover_common.procs',
    'pip_rover_common.sources',
    'pip_rover_common.params',
    'pip_rover_common.lines',
    'pip_rover_control.tdc',
    'pip_rover_control.tdc.model',
    'pip_rover_control.tdc.nmss',
    'pip_rover_control.tdc.design',
    'pip_rover_control.tdc.law',
    'pip_rover_control.tdc.modelfile',
    'pip_rover_control.tdc.uncertainty',
    'pip_rover_control.tdc.estimator',
    'pip_rover_control.cli',
    'pip_rover_control.cli.pip_design',
    'pip_rover_control.cli.identify',
    'pip_rover_control.ident',
    'pip_rover_control.ident.sriv',
    'pip_rover_control.ident.prbs',
    'pip_rover_control.ident.data',
    'pip_rover_control.wheel',
    'pip_rover_control.controller_spec',
    'pip_rover_hw.io_core',
    'pip_rover_hw.device_proc',
    'pip_rover_hw.labjack',
    'pip_rover_planner.planner',
    'pip_rover_planner.wheel_loops',
    'pip_rover_planner.cascade',
    'pip_rover_planner.expected_path',
    'pip_rover_planner.tracking',
    'pip_rover_planner.odometry',
    'pip_rover_planner.fusion',
    'pip_rover_planner.twist',
    'pip_rover_planner.session',
    'pip_rover_planner.planner_spec',
    'pip_rover_planner.odometry_spec',
    'pip_rover_sim.plant',
    'pip_rover_sim.sim_spec',
    'pip_rover_sim.device',
    'pip_rover_sim.bag',
    'pip_rover_sim.montecarlo',
    'pip_rover_sim.headless',
    'pip_rover_sim.mission_report',
]
#: Every other module of the packages, and why it is not a core: nodes, the message
#: conversions (they load the message packages), and commands that start rclpy.
NOT_CORE = {
    'pip_rover_common.msgs': 'message conversion',
    'pip_rover_common.ros_util': 'node helpers',
    'pip_rover_common.readiness': 'node helpers (the graph\'s matching)',
    'pip_rover_control.controller_node': 'node',
    'pip_rover_control.prbs_node': 'node',
    'pip_rover_hw.io_node': 'node base',
    'pip_rover_hw.wheel_io_node': 'node',
    'pip_rover_planner.messages': 'message conversion',
    'pip_rover_planner.planner_node': 'node',
    'pip_rover_planner.odometry_node': 'node',
    'pip_rover_planner.twist_node': 'node',
    'pip_rover_planner.track_design': 'a command over the nodes\' parameter specs',
    'pip_rover_sim.sim_node': 'node',
    'pip_rover_sim.record': 'node (the record command)',
    'pip_rover_sim.mission': 'starts the graph',
    'pip_rover_sim.robustness': 'starts missions',
    'pip_rover_sim.node_docs': 'starts every node, to read their topics (scripts/docs)',
}
#: The core modules whose docstrings hold examples; each is run as a doctest.
DOCTESTED = ['pip_rover_common.kinematics', 'pip_rover_control.tdc.model',
             'pip_rover_control.tdc.nmss', 'pip_rover_control.tdc.design', 'pip_rover_sim.bag']


def package_modules() -> set[str]:
    """Every module of the Python packages (a package's ``__init__`` as the package)."""
    from helpers import ROOT
    found = set()
    for pkg in (ROOT / 'src').glob('pip_rover_*/pip_rover_*'):
        for path in pkg.rglob('*.py'):
            parts = path.relative_to(pkg.parent).with_suffix('').parts
            found.add('.'.join(parts[:-1] if parts[-1] == '__init__' else parts))
    return {m for m in found if '.' in m}


def test_every_module_is_a_core_or_says_why_not():
    listed = set(CORE_MODULES) | set(NOT_CORE)
    assert len(CORE_MODULES) == len(set(CORE_MODULES))
    assert package_modules() == listed, (sorted(package_modules() - listed),
                                         sorted(listed - package_modules()))


def test_core_imports_without_rclpy():
    code = ('import sys\n'
            + ''.join(f'import {m}\n' for m in CORE_MODULES)
            + 'bad = [m for m in sys.modules if m == "rclpy" or m.startswith("rclpy.")]\n'
            + 'assert not bad, bad\nprint("clean")\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert 'clean' in out.stdout


@pytest.mark.parametrize('name', DOCTESTED)
def test_docstring_examples(name):
    mod = importlib.import_module(name)
    result = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f'{name} has no examples: it is not tested here'
    assert result.failed == 0


def test_the_doctested_list_is_every_core_with_examples():
    """A core module counts as doctested only if it has examples, and every one that has
    them is run."""
    with_examples = [m for m in CORE_MODULES if any(
        d.examples for d in doctest.DocTestFinder().find(importlib.import_module(m)))]
    assert sorted(with_examples) == sorted(DOCTESTED)
