"""One statement per parameter: every node's rows, the configurations they make and the
params files in config/ agree with it, and an old name is read as its new one."""

from __future__ import annotations

import dataclasses
import re

import pytest
import yaml

from helpers import ROOT
from pip_rover_common import params
from pip_rover_common.params import Param, Renamed, resolve
from pip_rover_sim.node_docs import NODES, renamed_of, spec_of

SPECS = {doc.executable: spec_of(doc) for doc in NODES}


def defaults(spec):
    return {p.name: p.default for p in spec}


@pytest.mark.parametrize('node', sorted(SPECS))
def test_each_parameter_is_stated_once_in_its_node(node):
    names = [p.name for p in SPECS[node]]
    assert len(names) == len(set(names)), [n for n in names if names.count(n) > 1]


@pytest.mark.parametrize('node', sorted(SPECS))
def test_every_default_is_within_its_own_range_and_choices(node):
    for p in SPECS[node]:
        if p.range is not None and not isinstance(p.default, bool):
            assert p.range[0] <= p.default <= p.range[1], p
        if p.choices:
            assert p.default in p.choices, p


def test_a_shared_quantity_is_one_statement_in_every_node():
    """sample_rate_hz, the geometry, the joints, the drive limits and the starting pose:
    the same default, range and unit wherever a node declares them."""
    shared = {p.name: p for p in [params.SAMPLE_RATE_HZ, params.JOINT_NAMES,
                                  params.MAX_WHEEL_SPEED_RAD_S, params.MIN_WHEEL_SPEED_RAD_S,
                                  *params.INITIAL_POSE, *params.rows(
                                      __import__('pip_rover_common.kinematics', fromlist=['x'])
                                      .DriveGeometry)]}
    seen = {}
    for node, spec in SPECS.items():
        for p in spec:
            if p.name in shared:
                s = shared[p.name]
                assert (p.default, p.range, p.unit, p.kind) == (s.default, s.range, s.unit,
                                                                 s.kind), (node, p)
                seen.setdefault(p.name, []).append(node)
    assert len(seen['sample_rate_hz']) == 7
    assert sorted(seen['wheel_radius_m']) == ['odometry', 'path_planner', 'rover_sim',
                                              'twist_to_wheels']
    assert sorted(seen['initial_pose.x']) == ['odometry', 'path_planner', 'rover_sim']


def test_one_name_per_idea():
    """max_wheel_speed_rad_s is the drive limit wherever it is declared; odometry's
    rejection threshold has its own name; the joints are joint_names everywhere."""
    for node, spec in SPECS.items():
        names = {p.name for p in spec}
        assert not names & {'left_joint', 'right_joint', 'start.x'}, node
        if 'max_wheel_speed_rad_s' in names:
            assert next(p for p in spec if p.name == 'max_wheel_speed_rad_s').default == 5.76
    assert 'reject_wheel_speed_rad_s' in {p.name for p in SPECS['odometry']}


def _configs():
    """Each configuration built from its node's defaults, beside the dataclass's own
    default: the two must be the same (no dataclass default disagrees with a row)."""
    from pip_rover_common.kinematics import DriveGeometry
    from pip_rover_control import controller_spec
    from pip_rover_control.ident.prbs import PRBSSpec
    from pip_rover_control.wheel import ControllerConfig
    from pip_rover_hw.device_proc import LoopConfig, loop_config
    from pip_rover_hw.labjack import Calibration
    from pip_rover_hw.wheel_io_node import calibration_from_parameters
    from pip_rover_planner import odometry_spec, planner_spec
    from pip_rover_planner.cascade import TrackingConfig
    from pip_rover_planner.fusion import FusionConfig
    from pip_rover_planner.odometry import OdometryConfig
    from pip_rover_planner.planner import PlannerConfig
    from pip_rover_planner.twist import TwistLimits
    from pip_rover_planner.twist_node import limits_from_parameters
    from pip_rover_sim import sim_spec
    from pip_rover_sim.plant import PoseFixConfig, SimConfig

    sim = defaults(SPECS['rover_sim'])
    odo = odometry_spec.setup_from_parameters({**defaults(SPECS['odometry']), 'fix_topic': 'x'})
    planner, _, _ = planner_spec.config_from_parameters(defaults(SPECS['path_planner']))
    built_sim = sim_spec.config_from_parameters(sim, 0.05)
    return [
        (loop_config(sim), LoopConfig()),
        (controller_spec.config_from_parameters(defaults(SPECS['pip_controller'])),
         ControllerConfig(design=controller_spec.config_from_parameters(
             defaults(SPECS['pip_controller'])).design)),
        (planner_spec.tracking_from_parameters(defaults(SPECS['path_planner'])),
         TrackingConfig()),
        (dataclasses.replace(planner, tracking_budget_m=0.0), PlannerConfig()),
        (odo.odometry, OdometryConfig()),
        (odo.fusion, FusionConfig()),
        (limits_from_parameters(defaults(SPECS['twist_to_wheels'])), TwistLimits()),
        (calibration_from_parameters(defaults(SPECS['wheel_io'])), Calibration()),
        (params.build(PRBSSpec, defaults(SPECS['prbs_experiment']), 'prbs.'), PRBSSpec()),
        (sim_spec.fix_config_from_parameters(sim), PoseFixConfig()),
        (dataclasses.replace(built_sim, left=dataclasses.replace(built_sim.left, side=''),
                             right=dataclasses.replace(built_sim.right, side='')),
         SimConfig()),
        (params.build(DriveGeometry, sim), DriveGeometry()),
    ]


def test_no_dataclass_default_disagrees_with_its_parameter():
    for built, default in _configs():
        assert built == default, type(default).__name__


def test_a_setting_is_validated_by_its_statement():
    """The dataclass refuses what rclpy's range refuses, by the parameter's name."""
    from pip_rover_planner.cascade import TrackingConfig
    with pytest.raises(ValueError, match=r'tracking.damping must be in \[0.05, 10\], found 20'):
        TrackingConfig(damping=20.0)
    with pytest.raises(ValueError, match=r"tracking.mode must be one of \['closed_loop', "):
        TrackingConfig(mode='sideways')
    with pytest.raises(TypeError, match='tracking.max_replans must be an integer'):
        TrackingConfig(max_replans=2.5)


# --- the params files --------------------------------------------------------------------
#: The node each section of a params file configures, by its name in config/.
NODE_OF = {'rover_sim': 'rover_sim', 'left_pip': 'pip_controller',
           'right_pip': 'pip_controller', 'path_planner': 'path_planner',
           'odometry': 'odometry', 'wheel_io': 'wheel_io', 'twist_to_wheels': 'twist_to_wheels',
           'prbs_experiment': 'prbs_experiment'}
PARAMS_FILES = sorted(p for p in (ROOT / 'config').glob('*.yaml')
                      if 'ros__parameters' in p.read_text())
DELIBERATE = '# = default:'


def _lines(path, key):
    """The lines of ``path`` that set ``key``."""
    return [line for line in path.read_text().splitlines()
            if re.match(rf'^\s+{re.escape(key)}:', line)]


@pytest.mark.parametrize('path', PARAMS_FILES, ids=lambda p: p.name)
def test_a_params_file_holds_only_what_differs_from_the_defaults(path):
    """Every key is a parameter of the node it is given to (the /** section: of some
    node); a value equal to its default carries a comment saying why it is there."""
    assert len(PARAMS_FILES) >= 2
    data = yaml.safe_load(path.read_text())
    for section, body in data.items():
        name = section.split('/')[-1]
        given = (body or {}).get('ros__parameters') or {}
        if name == '**':
            specs = list(SPECS.values())
        else:
            assert name in NODE_OF, f'{path.name}: section {section} is no node'
            specs = [SPECS[NODE_OF[name]]]
        for key, value in given.items():
            rows = [p for spec in specs for p in spec if p.name == key]
            assert rows, f'{path.name}: {section}: {key} is no parameter of that node'
            if all(value == p.default for p in rows):
                assert all(DELIBERATE in line for line in _lines(path, key)), (
                    f'{path.name}: {section}: {key}: {value!r} is the default; drop it or say '
                    f'why it is stated ({DELIBERATE} ...)')


def test_the_check_of_params_files_fails_on_a_bare_default(tmp_path, monkeypatch):
    """The test above can fail: a file that states a default without a reason."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**/path_planner:\n  ros__parameters:\n    cruise_speed_m_s: 0.4\n')
    with pytest.raises(AssertionError, match='cruise_speed_m_s: 0.4 is the default'):
        test_a_params_file_holds_only_what_differs_from_the_defaults(bad)


# --- old names -------------------------------------------------------------------------------
def test_an_old_name_is_read_as_its_new_one_with_one_warning():
    from pip_rover_planner.odometry_spec import PARAMETERS, RENAMED
    said = []
    v = resolve(PARAMETERS, {'right_joint': 'rj', 'max_wheel_speed_rad_s': 30.0}, 'odometry',
                RENAMED, said.append)
    assert v['joint_names'] == ['left_wheel_joint', 'rj']
    assert v['reject_wheel_speed_rad_s'] == 30.0
    assert said == ['parameter right_joint is renamed joint_names[1]: its value is used; '
                    'rename it in the params file',
                    'parameter max_wheel_speed_rad_s is renamed reject_wheel_speed_rad_s: its '
                    'value is used; rename it in the params file']
    with pytest.raises(ValueError, match='give only reject_wheel_speed_rad_s'):
        resolve(PARAMETERS, {'max_wheel_speed_rad_s': 30.0, 'reject_wheel_speed_rad_s': 9.0},
                'odometry', RENAMED, said.append)


def test_every_rename_names_a_parameter_of_its_node():
    for doc in NODES:
        names = {p.name for p in spec_of(doc)}
        for r in renamed_of(doc):
            assert isinstance(r, Renamed) and r.new in names and r.old not in names, r
            assert all(isinstance(p, Param) for p in spec_of(doc))


@pytest.mark.ros
def test_a_node_reads_an_old_name_warns_once_and_refuses_to_set_it(ros_context):
    from rclpy.parameter import Parameter

    from pip_rover_planner.planner_node import PathPlannerNode
    node = PathPlannerNode(context=ros_context, parameter_overrides=[
        Parameter('start.x', value=1.5), Parameter('tracking.min_wheel_speed_rad_s', value=-1.0)])
    try:
        assert node.get_parameter('initial_pose.x').value == 1.5
        assert node.get_parameter('min_wheel_speed_rad_s').value == -1.0
        result = node.set_parameters([Parameter('start.x', value=2.0)])[0]
        assert not result.successful and 'read-only' in result.reason
        assert node.get_parameter('initial_pose.x').value == 1.5
    finally:
        node.destroy_node()
    with pytest.raises(ValueError, match='are given both: give only initial_pose.x'):
        PathPlannerNode(context=ros_context, parameter_overrides=[
            Parameter('start.x', value=1.5), Parameter('initial_pose.x', value=2.0)])
