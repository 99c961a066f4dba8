"""A node's parameters as plain data: one statement per parameter, with no ROS.

Each parameter is stated once, as a :class:`Param`: name, default (which gives the
type), description, unit, range or choices, and whether it is read-only.  Where a
parameter is a field of a core's configuration dataclass, the statement is the
field itself (:func:`setting`): :func:`rows` derives the node's ``Param`` rows from
the dataclass, :func:`build` makes the dataclass from the node's values, and
:func:`check` (called by the dataclass) validates a value by the same range and
choices that rclpy checks on a set.  Quantities more than one node uses (the sample
rate, the wheel geometry, the joint names, the drive limits, the starting pose) are
stated here once and taken by every spec that needs them.

A node declares its rows on itself (:func:`pip_rover_common.ros_util.declare_spec`);
a program that runs the same cores without ROS (the headless mission) takes the
values from a params file through :func:`resolve`, which checks them as rclpy would,
so that a value is refused the same way in both.  The documentation's parameter
tables are generated from the same rows (``scripts/docs``).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import warnings
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

#: The ROS types of an empty-list default (rclpy's ``Parameter.Type`` by name).
EMPTY_TYPES = ('double_array', 'string_array', 'integer_array', 'bool_array')


@dataclass(frozen=True)
class Param:
    """One parameter of a node's spec.

    ``default`` gives the type; an empty-list default takes ``empty_type`` (one of
    :data:`EMPTY_TYPES`).  ``range`` is inclusive, checked by rclpy on every set.
    ``fixed`` parameters are read-only: set at start (params file, ``-p``), a change
    needs a restart.  ``choices`` are the only values a string may take (checked by
    the node's configuration, as rclpy has no such constraint).  ``unit`` is for the
    documentation.
    """

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None
    fixed: bool = False
    empty_type: str = 'double_array'
    unit: str = ''
    choices: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.empty_type not in EMPTY_TYPES:
            raise ValueError(f'{self.name}: empty_type must be one of {EMPTY_TYPES}')

    @property
    def kind(self) -> str:
        """The ROS type's name: ``double``, ``string_array``, ..."""
        if isinstance(self.default, (list, tuple)) and not self.default:
            return self.empty_type
        return kind_of(self.default)

    def named(self, name: str, **changes: Any) -> 'Param':
        """This statement under another name (a prefix), or with ``fixed`` changed."""
        return dataclasses.replace(self, name=name, **changes)


@dataclass(frozen=True)
class Renamed:
    """A parameter's old name, still read from a params file with a warning.

    ``index``: the old parameter is one entry of the new list (``left_joint`` is
    ``joint_names[0]``).
    """

    old: str
    new: str
    index: int | None = None

    def message(self) -> str:
        new = self.new if self.index is None else f'{self.new}[{self.index}]'
        return f'parameter {self.old} is renamed {new}: its value is used; rename it in the ' \
               f'params file'


def apply_renamed(renamed: Sequence[Renamed], given: Mapping[str, Any],
                  defaults: Mapping[str, Any], warn: Callable[[str], None]) -> dict[str, Any]:
    """``given`` with every old name in it moved to its new name, each said once by
    ``warn``; a value given under both names is a ValueError of one line."""
    out = dict(given)
    for r in renamed:
        if r.old not in out:
            continue
        value = out.pop(r.old)
        if r.index is None:
            if r.new in given:
                raise ValueError(f'parameters {r.old} and {r.new} are one parameter, '
                                 f'{r.new}: give only {r.new}')
            out[r.new] = value
        else:
            if r.new in given:
                raise ValueError(f'parameter {r.old} is {r.new}[{r.index}], and {r.new} is '
                                 f'given too: give only {r.new}')
            current = list(out.get(r.new, defaults[r.new]))
            current[r.index] = value
            out[r.new] = current
        warn(r.message())
    return out


# --- a dataclass field that is its parameter's statement -------------------------------------
_META = 'pip_rover_param'


def setting(default: Any, description: str, *, unit: str = '',
            range: tuple[float, float] | None = None,  # noqa: A002 - rclpy's word
            fixed: bool = False, choices: Sequence[str] = (), name: str = '',
            empty_type: str = 'double_array') -> Any:
    """A configuration field that is also a node parameter: its one statement.

    ``name`` is the parameter's name when it is not the field's (before any prefix
    :func:`rows` adds).  A list default is stored as a tuple (the dataclasses are
    frozen); the parameter's default is the list.
    """
    stored = tuple(default) if isinstance(default, list) else default
    meta = Param(name, list(stored) if isinstance(stored, tuple) else stored, description,
                 range, fixed, empty_type, unit, tuple(choices))
    return dataclasses.field(default=stored, metadata={_META: meta})


def shared(param: Param) -> Any:
    """A configuration field whose statement is a quantity stated here (its parameter
    keeps its own name whatever the prefix)."""
    stored = tuple(param.default) if isinstance(param.default, list) else param.default
    return dataclasses.field(default=stored, metadata={_META: param, _SHARED: True})


_SHARED = 'pip_rover_shared'
_FIELDS: dict[type, list[tuple[dataclasses.Field, Param, str]]] = {}


def _settings(cls: Any) -> list[tuple[dataclasses.Field, Param, str]]:
    """``(field, statement, parameter name without the prefix)`` of each setting of
    ``cls`` (an instance or its class); ``'/' + name`` for a shared one."""
    cls = cls if isinstance(cls, type) else type(cls)
    found = _FIELDS.get(cls)
    if found is None:
        found = _FIELDS[cls] = [
            (f, f.metadata[_META], ('/' if f.metadata.get(_SHARED) else '')
             + (f.metadata[_META].name or f.name))
            for f in dataclasses.fields(cls) if _META in f.metadata]
    return found


def _key(prefix: str, name: str) -> str:
    return name[1:] if name.startswith('/') else prefix + name


def rows(cls: Any, prefix: str = '', *, fixed: bool | None = None,
         exclude: Sequence[str] = ()) -> list[Param]:
    """The ``Param`` rows of ``cls``'s settings, named ``prefix + name`` (``fixed``, when
    given, for all of them); fields named in ``exclude`` are left out."""
    out = []
    for f, meta, name in _settings(cls):
        if f.name in exclude:
            continue
        changes = {} if fixed is None else {'fixed': fixed}
        out.append(meta.named(_key(prefix, name), **changes))
    return out


def build(cls: Any, values: Mapping[str, Any], prefix: str = '', **given: Any) -> Any:
    """``cls`` made from a node's parameter ``values`` (its settings, by their names under
    ``prefix``) and the other fields in ``given``; the dataclass validates itself."""
    kwargs = dict(given)
    for f, _meta, name in _settings(cls):
        key = _key(prefix, name)
        if f.name in kwargs or key not in values:
            continue
        value = values[key]
        kwargs[f.name] = tuple(value) if isinstance(value, list) else value
    return cls(**kwargs)


def check(obj: Any, prefix: str = '') -> None:
    """Validate ``obj``'s settings by their statements: a number must be finite and within
    its range, a string one of its choices (ValueError or TypeError naming it)."""
    for f, meta, name in _settings(obj):
        name, value = _key(prefix, name), getattr(obj, f.name)
        if meta.choices and value not in meta.choices:
            raise ValueError(f'{name} must be one of {list(meta.choices)}, found {value!r}')
        if isinstance(meta.default, bool):
            if not isinstance(value, bool):
                raise TypeError(f'{name} must be true or false, found {value!r}')
            continue
        if isinstance(meta.default, (int, float)):
            integral = isinstance(value, numbers.Integral) or (
                isinstance(value, numbers.Real) and float(value).is_integer())
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or (
                    isinstance(meta.default, int) and not integral):
                kind = 'an integer' if isinstance(meta.default, int) else 'a real number'
                raise TypeError(f'{name} must be {kind}, found {type(value).__name__} '
                                f'{value!r}')
            if not math.isfinite(value):
                raise ValueError(f'{name} must be finite, found {value}')
            if meta.range is not None and not meta.range[0] <= value <= meta.range[1]:
                raise ValueError(f'{name} must be in [{meta.range[0]:g}, {meta.range[1]:g}]'
                                 f'{" " + meta.unit if meta.unit else ""}, found {value!r}')


# --- the quantities more than one node uses ---------------------------------------------------
#: The wheel loop's sampling rate: every node that counts samples takes it.
SAMPLE_RATE_HZ = Param('sample_rate_hz', 20.0, 'the wheel loop\'s sampling rate (the I/O '
                       'node\'s; every node that counts samples takes the same value)',
                       (1.0, 1000.0), fixed=True, unit='Hz')
#: The JointState names of the left and right wheel, in that order.
JOINT_NAMES = Param('joint_names', ['left_wheel_joint', 'right_wheel_joint'],
                    'JointState names of the left and right wheel', fixed=True,
                    empty_type='string_array')
#: The drive's wheel-speed limit, and its lowest wheel reference.
MAX_WHEEL_SPEED_RAD_S = Param('max_wheel_speed_rad_s', 5.76, 'highest wheel-speed reference '
                              '(55 rpm, the top of the paper\'s range)', (0.01, 1000.0),
                              unit='rad/s')
MIN_WHEEL_SPEED_RAD_S = Param('min_wheel_speed_rad_s', 0.0, 'lowest wheel-speed reference '
                              '(0: the wheels do not reverse, as in the paper)',
                              (-1000.0, 1000.0), unit='rad/s')
#: How well the wheel radius is known: what odometry's covariance considers and the pass
#: round the obstacle covers (both nodes take it, so a params file states it once, under /**).
WHEEL_RADIUS_STD_REL = Param('wheel_radius_std_rel', 0.0, 'relative standard deviation of '
                             'each wheel\'s true radius about wheel_radius_m, each on its own '
                             '(0.01: known to 1 %); odometry\'s covariance considers it and the '
                             'pass round the obstacle covers it (0: wheel_radius_m is exact)',
                             (0.0, 0.2), fixed=True)
#: Where the rover starts, in the odom frame.
INITIAL_POSE = [
    Param('initial_pose.x', 0.0, 'starting x', (-1e6, 1e6), fixed=True, unit='m'),
    Param('initial_pose.y', 0.0, 'starting y', (-1e6, 1e6), fixed=True, unit='m'),
    Param('initial_pose.yaw', 0.0, 'starting heading (the direction of travel)', (-10.0, 10.0),
          fixed=True, unit='rad'),
]


#: Every node's ``wait_for_nodes`` parameter, stated once.
WAIT_FOR_NODES = Param(
    'wait_for_nodes', [], 'ready (graph/ready) only once these nodes subscribe to this node\'s '
    'topics: the planner and twist_to_wheels publish no reference before, and a lock-step '
    'rover_sim steps only once they say ready too (pip_rover_common.readiness)', fixed=True,
    empty_type='string_array')


def kind_of(value: Any) -> str:
    """The ROS type's name of a parameter value: ``double``, ``string_array``, ..."""
    if isinstance(value, bool):
        return 'bool'
    if isinstance(value, int):
        return 'integer'
    if isinstance(value, float):
        return 'double'
    if isinstance(value, str):
        return 'string'
    if isinstance(value, (list, tuple)):
        kinds = {kind_of(v) for v in value}
        if len(kinds) == 1:
            return kinds.pop() + '_array'
        return 'mixed_array' if kinds else 'empty_array'
    return type(value).__name__


def resolve(spec: Sequence[Param], given: Mapping[str, Any], node: str,
            renamed: Sequence[Renamed] = (),
            warn: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every parameter of ``spec``: its value in ``given`` (a params file's section for
    ``node``), else its default.  A value of another type than the default's, or out
    of its range, is a ValueError of one line, as rclpy refuses it at start; names
    that are not in the spec are left out, as a node ignores them.  Old names
    (``renamed``) are read as the node reads them, said through ``warn``."""
    if renamed:
        say = warn or (lambda m: warnings.warn(f'{node}: {m}', stacklevel=3))
        given = apply_renamed(renamed, given, {p.name: p.default for p in spec}, say)
    out: dict[str, Any] = {}
    for p in spec:
        if p.name not in given:
            out[p.name] = list(p.default) if isinstance(p.default, list) else p.default
            continue
        value = given[p.name]
        want = p.kind
        got = kind_of(value)
        if got != want and not (got == 'empty_array' and want.endswith('_array')):
            raise ValueError(f'{node}: parameter {p.name} is {want}, found {got} ({value!r})')
        if p.range is not None and got in ('integer', 'double'):
            lo, hi = p.range
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f'{node}: parameter {p.name}={value!r} is out of its range '
                                 f'[{lo:g}, {hi:g}]')
        out[p.name] = list(value) if isinstance(value, (list, tuple)) else value
    return out
