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
    'pip_rover_control.tdc',
    'pip_rover_control.tdc.model',
    'pip_rover_control.tdc.nmss',
    'pip_rover_control.tdc.design',
    'pip_rover_control.tdc.law',
    'pip_rover_control.tdc.modelfile',
    'pip_rover_control.cli.pip_design',
    'pip_rover_control.cli.identify',
    'pip_rover_control.ident',
    'pip_rover_control.ident.sriv',
    'pip_rover_control.ident.prbs',
    'pip_rover_control.ident.data',
    'pip_rover_control.wheel',
    'pip_rover_hw.io_core',
    'pip_rover_hw.device_proc',
    'pip_rover_hw.labjack',
    'pip_rover_sim.plant',
    'pip_rover_sim.device',
    'pip_rover_sim.bag',
    'pip_rover_sim.mission_report',
    'pip_rover_common.kinematics',
]


def test_core_imports_without_rclpy():
    code = ('import sys\n'
            + ''.join(f'import {m}\n' for m in CORE_MODULES)
            + 'bad = [m for m in sys.modules if m == "rclpy" or m.startswith("rclpy.")]\n'
            + 'assert not bad, bad\nprint("clean")\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert 'clean' in out.stdout


@pytest.mark.parametrize('name', CORE_MODULES)
def test_docstring_examples(name):
    mod = importlib.import_module(name)
    result = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
