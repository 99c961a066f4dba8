"""A node's parameters as plain data: the one spec each node states, with no ROS.

A node's spec is a list of :class:`Param` rows.  The node declares them on itself
(:func:`pip_rover_common.ros_util.declare_spec`, where rclpy checks types and ranges);
a program that runs the same cores without ROS (the headless mission) takes the
values from a params file through :func:`resolve`, which checks them as rclpy would,
so that a value is refused the same way in both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

#: The ROS types of an empty-list default (rclpy's ``Parameter.Type`` by name).
EMPTY_TYPES = ('double_array', 'string_array', 'integer_array', 'bool_array')


@dataclass(frozen=True)
class Param:
    """One parameter of a node's spec.

    ``default`` gives the type; an empty-list default takes ``empty_type`` (one of
    :data:`EMPTY_TYPES`).  ``range`` is inclusive, checked by rclpy on every set.
    ``fixed`` parameters are read-only: set at start (params file, ``-p``), a change
    needs a restart.
    """

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None
    fixed: bool = False
    empty_type: str = 'double_array'

    def __post_init__(self) -> None:
        if self.empty_type not in EMPTY_TYPES:
            raise ValueError(f'{self.name}: empty_type must be one of {EMPTY_TYPES}')


#: Every node's ``wait_for_nodes`` parameter, stated once.
WAIT_FOR_NODES = Param(
    'wait_for_nodes', [], 'ready (graph/ready) only once these nodes subscribe to this node\'s '
    'topics: the planner and twist_to_wheels publish no reference before, and a lock-step '
    'rover_sim steps only once they say ready too (pip_rover_common.readiness)', fixed=True,
    empty_type='string_array')


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return 'bool'
    if isinstance(value, int):
        return 'integer'
    if isinstance(value, float):
        return 'double'
    if isinstance(value, str):
        return 'string'
    if isinstance(value, (list, tuple)):
        kinds = {_kind(v) for v in value}
        if len(kinds) == 1:
            return kinds.pop() + '_array'
        return 'mixed_array' if kinds else 'empty_array'
    return type(value).__name__


def resolve(spec: Sequence[Param], given: Mapping[str, Any], node: str) -> dict[str, Any]:
    """Every parameter of ``spec``: its value in ``given`` (a params file's section for
    ``node``), else its default.  A value of another type than the default's, or out
    of its range, is a ValueError of one line, as rclpy refuses it at start; names
    that are not in the spec are left out, as a node ignores them."""
    out: dict[str, Any] = {}
    for p in spec:
        if p.name not in given:
            out[p.name] = list(p.default) if isinstance(p.default, list) else p.default
            continue
        value = given[p.name]
        want = _kind(p.default) if not (isinstance(p.default, list) and not p.default) \
            else p.empty_type
        got = _kind(value)
        if got != want and not (got == 'empty_array' and want.endswith('_array')):
            raise ValueError(f'{node}: parameter {p.name} is {want}, found {got} ({value!r})')
        if p.range is not None and got in ('integer', 'double'):
            lo, hi = p.range
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f'{node}: parameter {p.name}={value!r} is out of its range '
                                 f'[{lo:g}, {hi:g}]')
        out[p.name] = list(value) if isinstance(value, (list, tuple)) else value
    return out
