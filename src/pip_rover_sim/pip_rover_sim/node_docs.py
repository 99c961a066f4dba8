"""``scripts/docs``: the tables of ``docs/nodes/<node>.md``, generated from the code.

Each page is prose written by hand around blocks this module writes, between
``<!-- generated: NAME -->`` and ``<!-- /generated -->``:

* ``parameters``: the node's spec (:mod:`pip_rover_common.params`), one row per
  parameter: name, type, default, range, unit, read-only, description; and the old
  names it still reads;
* ``interfaces``: its subscriptions, publications and services with their types and
  QoS, read off the node itself: each node is started in this process (on its own
  ROS domain, discovery on this host) once per configuration that changes what it
  creates, and its publishers, subscriptions and services are listed as rclpy holds
  them.

``scripts/docs`` rewrites the blocks; ``scripts/docs --check`` exits 1 naming each
page whose blocks differ from what the code gives (``test/test_node_docs.py`` runs
it).  A page that does not exist is made with a heading and the blocks, for the
prose to be written around them.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from pip_rover_common.params import Param, Renamed


@dataclass(frozen=True)
class NodeDoc:
    """One executable node: where its spec is, how to start it, and the configurations
    (``variants``: a label and parameter overrides) whose interfaces differ."""

    executable: str
    package: str
    module: str                       # the node's module: its class and, by default, spec
    cls: str
    spec: tuple[str, ...] = ('PARAMETERS',)   # 'ATTR' of module, or 'module:ATTR', joined
    renamed: str = ''
    variants: tuple[tuple[str, dict[str, Any]], ...] = (('', {}),)
    overrides: dict[str, Any] = field(default_factory=dict)   # for every variant


LOOP = 'pip_rover_hw.device_proc:LOOP_PARAMETERS'
#: Every executable node, in the order of the README's graph.
NODES: tuple[NodeDoc, ...] = (
    NodeDoc('rover_sim', 'pip_rover_sim', 'pip_rover_sim.sim_node', 'RoverSimNode',
            spec=(LOOP, 'pip_rover_sim.sim_spec:PARAMETERS'),
            variants=(('', {}), ('fast:=true', {'fast': True, 'use_sim_time': True}))),
    NodeDoc('wheel_io', 'pip_rover_hw', 'pip_rover_hw.wheel_io_node', 'WheelIONodeU12',
            spec=(LOOP, 'PARAMETERS'),
            overrides={'autostart': False}),
    NodeDoc('pip_controller', 'pip_rover_control', 'pip_rover_control.controller_node',
            'PIPControllerNode', spec=('pip_rover_control.controller_spec:PARAMETERS',)),
    NodeDoc('path_planner', 'pip_rover_planner', 'pip_rover_planner.planner_node',
            'PathPlannerNode', spec=('pip_rover_planner.planner_spec:PARAMETERS',),
            renamed='pip_rover_planner.planner_spec:RENAMED'),
    NodeDoc('odometry', 'pip_rover_planner', 'pip_rover_planner.odometry_node', 'OdometryNode',
            spec=('pip_rover_planner.odometry_spec:PARAMETERS',),
            renamed='pip_rover_planner.odometry_spec:RENAMED',
            variants=(('', {}), ('fix_topic set', {'fix_topic': 'sim/pose_fix'}))),
    NodeDoc('twist_to_wheels', 'pip_rover_planner', 'pip_rover_planner.twist_node',
            'TwistToWheelsNode',
            variants=(('', {}), ('use_stamped:=false', {'use_stamped': False}))),
    NodeDoc('prbs_experiment', 'pip_rover_control', 'pip_rover_control.prbs_node',
            'PRBSExperimentNode'),
)
#: The namespace the nodes are started in, to tell relative names from absolute ones.
NAMESPACE = '/pip_rover_docs'
#: What every node has, left out of the tables (said once under them).
STANDARD_TOPICS = {'/rosout', '/parameter_events'}
PARAMETER_SERVICES = {'describe_parameters', 'get_parameter_types', 'get_parameters',
                      'list_parameters', 'set_parameters', 'set_parameters_atomically',
                      'get_type_description'}
BEGIN = '<!-- generated: {} -->'
END = '<!-- /generated -->'


def _attr(node: NodeDoc, ref: str) -> Any:
    module, _, name = ref.rpartition(':')
    return getattr(importlib.import_module(module or node.module), name)


def spec_of(node: NodeDoc) -> list[Param]:
    return [p for ref in node.spec for p in _attr(node, ref)]


def renamed_of(node: NodeDoc) -> list[Renamed]:
    return list(_attr(node, node.renamed)) if node.renamed else []


# --- parameters ------------------------------------------------------------------------------
def _value(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return f"'{value}'" if value else "''"
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_value(v) for v in value) + ']'
    return f'{value:g}' if isinstance(value, float) else str(value)


def _cell(text: str) -> str:
    return text.replace('|', '\\|').replace('\n', ' ')


def parameter_table(spec: Sequence[Param], renamed: Sequence[Renamed] = ()) -> str:
    lines = ['| name | type | default | range | unit | read-only | description |',
             '|---|---|---|---|---|---|---|']
    for p in spec:
        if p.range is not None:
            span = f'{_value(p.range[0])} .. {_value(p.range[1])}'
        elif p.choices:
            span = ', '.join(p.choices)
        else:
            span = ''
        lines.append(f'| `{p.name}` | {p.kind} | `{_value(p.default)}` | {span} | '
                     f'{p.unit} | {"yes" if p.fixed else ""} | {_cell(p.description)} |')
    if renamed:
        lines += ['', 'Old names still read from a params file, with a warning:', '']
        lines += [f'- `{r.old}`: `{r.new}' + (f'[{r.index}]' if r.index is not None else '')
                  + '`' for r in renamed]
    return '\n'.join(lines)


# --- interfaces ------------------------------------------------------------------------------
def _qos(profile: Any) -> str:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
    parts = ['reliable' if profile.reliability == ReliabilityPolicy.RELIABLE else 'best effort']
    if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL:
        parts.append('transient local')
    parts.append(f'keep last {profile.depth}' if profile.history == HistoryPolicy.KEEP_LAST
                 else 'keep all')
    return ', '.join(parts)


def _type(cls: Any) -> str:
    module = cls.__module__.split('.')
    return f'{module[0]}/{module[1]}/{cls.__name__}'


def _name(resolved: str, node_name: str) -> str:
    private = f'{NAMESPACE}/{node_name}/'
    if resolved.startswith(private):
        return '~/' + resolved[len(private):]
    if resolved.startswith(NAMESPACE + '/'):
        return resolved[len(NAMESPACE) + 1:]
    return resolved


def _sides(name: str) -> str:
    return re.sub(r'(^|/)(left|right)(/|$)', r'\1<side>\3', name)


def node_interfaces(node: Any) -> set[tuple[str, str, str, str]]:
    """``(kind, name, type, qos)`` of each publisher, subscription and service ``node``
    holds, less what every node has."""
    name = node.get_name()
    rows = set()
    for p in node.publishers:
        if p.topic_name not in STANDARD_TOPICS:
            rows.add(('publishes', _sides(_name(p.topic_name, name)), _type(p.msg_type),
                      _qos(p.qos_profile)))
    for s in node.subscriptions:
        if s.topic_name not in STANDARD_TOPICS:
            rows.add(('subscribes', _sides(_name(s.topic_name, name)), _type(s.msg_type),
                      _qos(s.qos_profile)))
    for s in node.services:
        if s.srv_name.rsplit('/', 1)[-1] not in PARAMETER_SERVICES:
            rows.add(('service', _name(s.srv_name, name), _type(s.srv_type), ''))
    return rows


def interfaces_of(doc: NodeDoc, context: Any) -> dict[tuple[str, str, str, str], list[str]]:
    """Each interface of ``doc``'s node and the variants that have it."""
    from rclpy.parameter import Parameter
    cls = getattr(importlib.import_module(doc.module), doc.cls)
    seen: dict[tuple[str, str, str, str], list[str]] = {}
    for label, values in doc.variants:
        overrides = [Parameter(k, value=v) for k, v in {**doc.overrides, **values}.items()]
        node = cls(context=context, namespace=NAMESPACE, parameter_overrides=overrides)
        try:
            for row in node_interfaces(node):
                seen.setdefault(row, []).append(label)
        finally:
            stop = getattr(node, 'safe_stop', None)
            if callable(stop):
                stop()
            node.destroy_node()
    return seen


def interface_table(doc: NodeDoc, seen: dict[tuple[str, str, str, str], list[str]]) -> str:
    labels = [label for label, _ in doc.variants]
    order = {'subscribes': 0, 'publishes': 1, 'service': 2}
    lines = ['| | name | type | QoS | when |', '|---|---|---|---|---|']
    for (kind, name, type_, qos), where in sorted(seen.items(),
                                                  key=lambda kv: (order[kv[0][0]], kv[0][1])):
        when = '' if set(where) == set(labels) else ', '.join(w for w in where if w)
        lines.append(f'| {kind} | `{name}` | {type_} | {qos} | {when} |')
    lines += ['', 'And what every node has: `/rosout`, `/parameter_events` and the parameter '
              'services (`~/get_parameters`, `~/set_parameters`, ...).']
    return '\n'.join(lines)


# --- pages -----------------------------------------------------------------------------------
def blocks_for(doc: NodeDoc, context: Any) -> dict[str, str]:
    return {'parameters': parameter_table(spec_of(doc), renamed_of(doc)),
            'interfaces': interface_table(doc, interfaces_of(doc, context))}


def render(page: str, blocks: dict[str, str]) -> str:
    """``page`` with each generated block replaced by ``blocks``' text."""
    for name, text in blocks.items():
        begin = BEGIN.format(name)
        pattern = re.compile(re.escape(begin) + r'\n.*?' + re.escape(END), re.S)
        if not pattern.search(page):
            raise ValueError(f'the page has no block {begin} ... {END}')
        page = pattern.sub(lambda _m, t=text, b=begin: f'{b}\n{t}\n{END}', page)
    return page


def skeleton(doc: NodeDoc) -> str:
    return (f'# {doc.executable}\n\n`ros2 run {doc.package} {doc.executable}`\n\n'
            f'## Topics and services\n\n{BEGIN.format("interfaces")}\n{END}\n\n'
            f'## Parameters\n\n{BEGIN.format("parameters")}\n{END}\n\n## Diagnostics\n')


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='docs', description=__doc__.split('\n\n')[0])
    parser.add_argument('--check', action='store_true',
                        help='change nothing; exit 1 if a page is not what the code gives')
    parser.add_argument('--dir', default='docs/nodes', help='the pages (default docs/nodes)')
    args = parser.parse_args(argv)
    import os

    import rclpy
    from rclpy.context import Context
    out = Path(args.dir)
    context = Context()
    # The nodes' own start-up lines are not the tool's output.
    rclpy.init(args=['--ros-args', '--log-level', 'warn'], context=context,
               domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    stale = []
    try:
        for doc in NODES:
            path = out / f'{doc.executable}.md'
            page = path.read_text() if path.is_file() else skeleton(doc)
            new = render(page, blocks_for(doc, context))
            if new != page or not path.is_file():
                stale.append(str(path))
                if not args.check:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    path.write_text(new)
    finally:
        context.try_shutdown()
    if args.check and stale:
        print(f'docs: {", ".join(stale)} differ from the code: run scripts/docs',
              file=sys.stderr)
        return 1
    print(f'docs: {len(NODES)} pages {"checked" if args.check else "written"}'
          + (f'; rewrote {", ".join(stale)}' if stale and not args.check else ''))
    return 0


if __name__ == '__main__':
    sys.exit(main())
