"""The workspace: four ament_python packages that ``ros2 run`` can find."""

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ['pip_rover_control', 'pip_rover_hw', 'pip_rover_planner', 'pip_rover_sim']


def test_colcon_lists_four_ament_python_packages():
    colcon = shutil.which('colcon')
    assert colcon, 'colcon is not on PATH'
    out = subprocess.run([colcon, 'list'], cwd=ROOT, capture_output=True, text=True, check=True)
    lines = sorted(line.split('\t') for line in out.stdout.strip().splitlines())
    assert [(n, t) for n, _, t in lines] == [(p, '(ros.ament_python)') for p in PACKAGES]


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_xml_is_valid_format3(pkg):
    from catkin_pkg.package import parse_package
    p = parse_package(ROOT / 'src' / pkg / 'package.xml')   # raises on an invalid manifest
    assert p.package_format == 3 and p.name == pkg
    deps = {d.name for d in p.exec_depends}
    assert {'rclpy', 'std_msgs', 'python3-numpy', 'python3-scipy', 'python3-yaml'} <= deps
    assert 'python3-pytest' in {d.name for d in p.test_depends}
    assert p.get_build_type() == 'ament_python'
    assert (ROOT / 'src' / pkg / 'resource' / pkg).exists()


@pytest.mark.parametrize('pkg', PACKAGES)
def test_ament_index_resolves_installed_package(pkg):
    from ament_index_python.packages import get_package_prefix
    prefix = Path(get_package_prefix(pkg))
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg).exists()
