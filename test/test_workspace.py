"""The workspace: an interface package and five ament_python packages that ``ros2 run``
can find, in one dependency order.

The order docs/design.md states (its layout): each package imports only packages to its
left, and its package.xml names exactly the ones it imports.
"""

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The dependency line docs/design.md states (its layout), which the tests below hold the
#: package.xml files and the imports to.
ORDER = re.search(r'pip_rover_\w+(?: -> pip_rover_\w+)+',
                  (ROOT / 'docs' / 'design.md').read_text()).group(0).split(' -> ')
#: The messages (ament_cmake, rosidl); the rest are Python.
INTERFACES = 'pip_rover_interfaces'
PACKAGES = sorted(set(ORDER) - {INTERFACES})
PYTHON_ORDER = [p for p in ORDER if p != INTERFACES]


def test_colcon_lists_the_interfaces_and_the_five_ament_python_packages():
    colcon = shutil.which('colcon')
    assert colcon, 'colcon is not on PATH'
    out = subprocess.run([colcon, 'list'], cwd=ROOT, capture_output=True, text=True, check=True)
    lines = sorted(line.split('\t') for line in out.stdout.strip().splitlines())
    assert [(n, t) for n, _, t in lines] == sorted(
        [(p, '(ros.ament_python)') for p in PACKAGES] + [(INTERFACES, '(ros.ament_cmake)')])


def test_the_interface_package_is_a_rosidl_package():
    from catkin_pkg.package import parse_package
    p = parse_package(ROOT / 'src' / INTERFACES / 'package.xml')
    assert p.package_format == 3 and p.get_build_type() == 'ament_cmake'
    assert 'rosidl_interface_packages' in {g.name for g in p.member_of_groups}
    msgs = sorted(f.name for f in (ROOT / 'src' / INTERFACES / 'msg').glob('*.msg'))
    cmake = (ROOT / 'src' / INTERFACES / 'CMakeLists.txt').read_text()
    assert msgs and all(f'"msg/{m}"' in cmake for m in msgs)


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_xml_is_valid_format3(pkg):
    from catkin_pkg.package import parse_package
    p = parse_package(ROOT / 'src' / pkg / 'package.xml')   # raises on an invalid manifest
    assert p.package_format == 3 and p.name == pkg
    deps = {d.name for d in p.exec_depends}
    assert {'rclpy', 'python3-numpy'} <= deps       # every package has nodes and numpy cores
    assert 'python3-pytest' in {d.name for d in p.test_depends}
    assert p.get_build_type() == 'ament_python'
    assert (ROOT / 'src' / pkg / 'resource' / pkg).exists()


@pytest.mark.parametrize('pkg', PACKAGES)
def test_ament_index_resolves_installed_package(pkg):
    from ament_index_python.packages import get_package_prefix
    prefix = Path(get_package_prefix(pkg))
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg).exists()


#: A message type named in a string (``'nav_msgs/msg/Odometry'``: the mission's recorder
#: subscribes to its topics by type name and imports the type then).
TYPE_NAME = re.compile(r'^([a-z][a-z0-9_]*)/msg/[A-Z][A-Za-z0-9]*$')


def imported_modules(pkg: str) -> set[str]:
    """The top-level modules that any module of ``pkg`` imports (absolute imports, the
    standard library and the package itself left out), with the packages of the message
    types it names by string."""
    found: set[str] = set()
    for path in (ROOT / 'src' / pkg / pkg).rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            elif (isinstance(node, ast.Constant) and isinstance(node.value, str)
                  and TYPE_NAME.match(node.value)):
                names = [TYPE_NAME.match(node.value).group(1)]
            else:
                continue
            found |= {n.split('.')[0] for n in names}
    return found - set(sys.stdlib_module_names) - {pkg}


def imported_packages(pkg: str) -> set[str]:
    """The pip_rover packages that any module of ``pkg`` imports."""
    return {m for m in imported_modules(pkg) if m.startswith('pip_rover_')}


#: Python modules to their rosdep keys (a ROS package's module is its own key).
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
               'matplotlib': 'python3-matplotlib'}
#: Imported, but with no rosdep key: installed otherwise, as the README says.
NOT_IN_ROSDEP = {'u12',          # LabJackPython, from PyPI
                 'mcap'}         # mcap (the bag writer and reader), from PyPI


@pytest.mark.parametrize('pkg', PYTHON_ORDER)
def test_package_xml_declares_exactly_what_the_package_imports(pkg):
    """What rosdep installs for a package is what its code imports: every imported module
    has its key among the exec_depends, and no exec_depend is left that nothing imports."""
    from catkin_pkg.package import parse_package
    want = {ROSDEP_KEYS.get(m, m) for m in imported_modules(pkg) - NOT_IN_ROSDEP}
    declared = {d.name for d in parse_package(ROOT / 'src' / pkg / 'package.xml').exec_depends}
    assert declared == want, (f'missing {sorted(want - declared)}, '
                              f'not imported {sorted(declared - want)}')


@pytest.mark.parametrize('pkg', PYTHON_ORDER)
def test_dependencies_point_one_way_and_package_xml_says_so(pkg):
    from catkin_pkg.package import parse_package
    used = imported_packages(pkg)
    allowed = set(ORDER[:ORDER.index(pkg)])
    assert used <= allowed, f'{pkg} imports {sorted(used - allowed)}, which come after it'
    declared = {d.name for d in parse_package(ROOT / 'src' / pkg / 'package.xml').exec_depends
                if d.name.startswith('pip_rover_')}
    assert declared == used


def test_the_stated_order_is_the_one_the_package_xml_files_allow():
    """The layout's dependency line (docs/design.md, read into ORDER) names every package
    once, and each package's package.xml depends only on packages to its left."""
    from catkin_pkg.package import parse_package
    assert sorted(ORDER) == sorted(p.parent.name for p in (ROOT / 'src').glob('*/package.xml'))
    for i, pkg in enumerate(ORDER):
        xml = parse_package(ROOT / 'src' / pkg / 'package.xml')
        deps = {d.name for d in xml.build_depends + xml.exec_depends
                if d.name.startswith('pip_rover_')}
        assert deps <= set(ORDER[:i]), f'{pkg} depends on {sorted(deps - set(ORDER[:i]))}' 


def test_the_project_stands_alone():
    """No tracked file points at a folder beside the repository (whatever sits there on
    this machine); the conventions the code cites are in the repository."""
    files = subprocess.run(['git', 'ls-files'], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    siblings = [d.name for d in ROOT.parent.iterdir() if d.is_dir() and d != ROOT]
    outside = [(f, name) for f in files for name in siblings
               if f'../{name}' in (ROOT / f).read_text(errors='replace')]
    assert outside == []
    assert (ROOT / 'CONVENTIONS.md').exists()


def test_load_yaml_refuses_a_duplicate_key_in_one_line():
    from pip_rover_common.fileio import load_yaml
    assert load_yaml('a: 1\nb: {c: 2}\n', 'x.yaml') == {'a': 1, 'b': {'c': 2}}
    with pytest.raises(ValueError, match=r"^x.yaml is not valid YAML \(line 3\): duplicate key 'a'$"):
        load_yaml('a: 1\nb: 2\na: 3\n', 'x.yaml')
    with pytest.raises(ValueError, match="duplicate key 'c'"):
        load_yaml('b: {c: 2, c: 3}\n', 'x.yaml')
    with pytest.raises(ValueError, match='not valid YAML'):
        load_yaml('a: [', 'x.yaml')
