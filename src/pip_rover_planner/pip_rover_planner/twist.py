"""A body twist (cmd_vel) as the two wheel references, with diff_drive_controller's limits.

Pure Python (no rclpy).  A stamped command older by its stamp than
``cmd_vel_timeout_s``, or stamped more than ``cmd_vel_stamp_tolerance_s`` ahead of
the node's clock, is refused and counted (``stale``, ``future``), as
diff_drive_controller refuses a command older than its timeout; a stamp of 0 means
"now".  Each tick:

1. the command in force: the newest twist; once none has come for
   ``cmd_vel_timeout_s``, or after :meth:`TwistToWheels.stop` or
   :meth:`TwistToWheels.halt` (a commanded stop, which holds until a zero twist comes),
   a stop (``stopped``):
   the references are 0 at once, and the node sends them as stops, on which the
   controllers drive 0 at once (standstill), so the rover coasts to rest in a few
   samples rather than tracking a ramp down through the wheel loops;
2. velocity limits, keeping the curvature: V and Omega are scaled together so
   that ``|V| <= max_linear`` and ``|Omega| <= max_angular``;
3. acceleration limits: from the twist of the last tick, the largest step along
   the way to the command with ``|dV| <= a_lin T`` and ``|dOmega| <= a_ang T``
   (both move by the same fraction of their way, so the rover eases along the
   line from the old twist to the new one);
4. the wheel-speed limits of :func:`.tracking.limit_twist` (curvature kept above
   the top speed; the turn kept at the bottom, for wheels that do not reverse);
5. eqs. (3)-(4): the wheel speeds;
6. with the wheels' closed loops known (:meth:`TwistToWheels.set_loops`, from the
   controllers' ``ClosedLoop``) and ``equalise``, the faster wheel's reference through
   ``G_slow / G_fast``, the planner's equaliser
   (:func:`.wheel_loops.equalising_prefilters`): both wheels then answer as the slower
   one does, so equal references drive straight and the body follows the twist asked,
   not a turn that two unequal loops would add.

These are the limits of ros2_control's diff_drive_controller
(``linear.x.max_velocity``, ``linear.x.max_acceleration``,
``angular.z.max_velocity``, ``angular.z.max_acceleration``, ``cmd_vel_timeout``).
:attr:`TwistToWheels.limited_by` names the limits the command in force meets (steps
2 and 4), so that the node can say when a command is not driven as asked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pip_rover_common.kinematics import DriveGeometry, wheels_from_twist
from pip_rover_common.lines import INFO, WARN
from pip_rover_common.params import (
    MAX_WHEEL_SPEED_RAD_S,
    MIN_WHEEL_SPEED_RAD_S,
    check,
    setting,
    shared,
)

from .tracking import limit_twist
from .wheel_loops import SIDES, StreamFilter, TrackingError, WheelLoop, equalising_prefilters

#: Below this an equalised reference is taken as 0 once the twist is (its filter's tail).
REST_RAD_S = 1e-3


@dataclass(frozen=True)
class TwistLimits:
    geometry: DriveGeometry = field(default_factory=DriveGeometry)
    max_linear_m_s: float = setting(0.4, 'top forward speed', unit='m/s', range=(0.001, 10.0),
                                    name='linear.x.max_velocity')
    max_angular_rad_s: float = setting(1.0, 'top turn rate', unit='rad/s',
                                       range=(0.001, 100.0), name='angular.z.max_velocity')
    max_linear_accel_m_s2: float = setting(0.2, 'forward acceleration limit', unit='m/s^2',
                                           range=(0.001, 100.0),
                                           name='linear.x.max_acceleration')
    max_angular_accel_rad_s2: float = setting(1.0, 'turn-rate acceleration limit',
                                              unit='rad/s^2', range=(0.001, 1000.0),
                                              name='angular.z.max_acceleration')
    max_wheel_speed_rad_s: float = shared(MAX_WHEEL_SPEED_RAD_S)
    min_wheel_speed_rad_s: float = shared(MIN_WHEEL_SPEED_RAD_S)
    cmd_vel_timeout_s: float = setting(0.5, 'a command older than this stops the rover (the '
                                       'references go out as stops); a TwistStamped older '
                                       'than this by its stamp is refused', unit='s',
                                       range=(0.01, 60.0), name='cmd_vel_timeout')
    cmd_vel_stamp_tolerance_s: float = setting(0.1, 'a TwistStamped stamped more than this '
                                               'ahead of the node\'s clock is refused',
                                               unit='s', range=(0.0, 60.0),
                                               name='cmd_vel_stamp_tolerance')
    equalise: bool = setting(True, 'pass the faster wheel\'s reference through G_slow/G_fast '
                             '(the planner\'s equaliser, from the controllers\' closed loops), '
                             'so that equal references drive straight')

    def __post_init__(self) -> None:
        check(self)
        if self.min_wheel_speed_rad_s >= self.max_wheel_speed_rad_s:
            raise ValueError('min_wheel_speed_rad_s must be below max_wheel_speed_rad_s, found '
                             f'{self.min_wheel_speed_rad_s} and {self.max_wheel_speed_rad_s}')


class TwistToWheels:
    """Wheel references per tick from the newest body twist (see the module docstring)."""

    def __init__(self, limits: TwistLimits) -> None:
        self.limits = limits
        self.twist = (0.0, 0.0)                 # the twist of the last tick, limited
        self._cmd: tuple[float, float] = (0.0, 0.0)
        self._out = {'left': 0.0, 'right': 0.0}   # the references sent last
        #: The references are a stop (the command timed out, or :meth:`stop`).
        self.stopped = True
        self._cmd_s: float | None = None
        self.timed_out = True
        self.rejected = 0                       # not finite
        self.stale = 0                          # older by their stamp than the timeout
        self.future = 0                         # stamped ahead of the clock
        #: A commanded stop (:meth:`halt`) holds: commands that move are refused until a
        #: zero twist comes (``held`` counts them).
        self.halted = False
        self.held = 0
        #: The limits the command in force meets, by their parameters' names, in the
        #: order they apply: ``linear.x.max_velocity``, ``angular.z.max_velocity``,
        #: ``max_wheel_speed_rad_s`` (scaled, the curvature kept) and
        #: ``min_wheel_speed_rad_s`` (a wheel asked below it: a reverse, or a turn on the
        #: spot, that wheels which do not reverse cannot drive).
        self.limited_by: tuple[str, ...] = ()
        #: Why the last command was refused ('' taken), as :meth:`refusal` said it.
        self.refused = ''
        self._limited_said: tuple[str, ...] = ()   # the limits said last
        #: The wheels' closed loops as their controllers publish them, and the
        #: reference prefilters on them once both are known (None: none).
        self.loops: dict[str, WheelLoop] = {}
        self._loop_data: dict[str, tuple] = {}
        self.filters: dict[str, StreamFilter] | None = None
        self.slow = ''

    def set_wheel_loop(self, side: str, num, den, sample_time_s: float) -> list[tuple[str, str]]:
        """A wheel's closed loop as its controller publishes it; the same loop again (a
        standstill change) changes nothing.  With both known, the references are
        equalised on them.  Returns what to say, ``(level, text)`` lines."""
        key = (tuple(num), tuple(den), float(sample_time_s))
        if self._loop_data.get(side) == key:
            return []
        try:
            loop = WheelLoop(list(num), list(den), sample_time_s)
        except ValueError as exc:
            return [(WARN, f'wheel/{side}/closed_loop ignored: {exc}')]
        self.loops[side], self._loop_data[side] = loop, key
        return self.equalise()

    def set_limits(self, limits: TwistLimits) -> list[tuple[str, str]]:
        """New limits (checked); a change of ``equalise`` takes effect at once.  Returns
        what to say."""
        changed = limits.equalise != self.limits.equalise
        self.limits = limits
        return self.equalise() if changed else []

    def equalise(self) -> list[tuple[str, str]]:
        """Equalise on the loops known (both), or not at all; returns what to say of it."""
        if not self.limits.equalise or set(self.loops) != set(SIDES):
            was = self.filters is not None
            self.set_loops(None)
            return [(INFO, 'references unequalised (equalise false)')] if was else []
        try:
            self.set_loops(dict(self.loops))
        except TrackingError as exc:
            self.set_loops(None)
            return [(WARN, f'references unequalised: {exc}')]
        return [(INFO, f'references equalised on the {self.slow} wheel\'s loop (the slower): '
                       'equal references drive straight')]

    def set_loops(self, loops: dict[str, WheelLoop] | None) -> None:
        """Equalise on these wheel loops (None, or ``equalise`` false: not at all).  A new
        pair takes over bumplessly: each prefilter starts where the last one's output was.
        Raises TrackingError if the faster loop cannot be inverted."""
        if loops is None or not self.limits.equalise:
            self.filters, self.slow = None, ''
            return
        slow, prefilters = equalising_prefilters(loops)
        old = self.filters
        self.filters = {s: (old[s].replaced_by(*prefilters[s]) if old else
                            StreamFilter(*prefilters[s], initial=self._out[s]))
                        for s in prefilters}
        self.slow = slow

    def command(self, v_m_s: float, w_rad_s: float, t_s: float,
                age_s: float | None = None) -> str:
        """A new twist at time ``t_s``, ``age_s`` old by its stamp (None: unstamped, or
        stamped 0).  Returns '' if taken, else why not: 'not finite', 'stale', 'future' or
        'halted' (each counted)."""
        if not (math.isfinite(v_m_s) and math.isfinite(w_rad_s) and math.isfinite(t_s)):
            self.rejected += 1
            return 'not finite'
        if age_s is not None:
            if age_s > self.limits.cmd_vel_timeout_s:
                self.stale += 1
                return 'stale'
            if age_s < -self.limits.cmd_vel_stamp_tolerance_s:
                self.future += 1
                return 'future'
        if self.halted:
            if v_m_s != 0.0 or w_rad_s != 0.0:
                self.held += 1
                return 'halted'
            self.halted = False                 # a zero twist: commands drive again
        self._cmd, self._cmd_s = (float(v_m_s), float(w_rad_s)), float(t_s)
        return ''

    def stop(self) -> None:
        """Forget the command in force: from the next tick the references are a stop, as
        after a timeout."""
        self._cmd_s = None

    def halt(self) -> None:
        """A commanded stop: :meth:`stop`, and it holds until a zero twist is commanded
        (as a drive that has been stopped re-arms only on a zero command), so a teleop
        still sending motion does not drive the rover on."""
        self.stop()
        self.halted = True

    @property
    def asked(self) -> tuple[float, float]:
        """The command in force as it was given ((0, 0) once it has timed out)."""
        return (0.0, 0.0) if self.timed_out else self._cmd

    def limits_by_name(self) -> dict[str, float]:
        """:attr:`limited_by`, each with its limit's value."""
        lim = self.limits
        values = {'linear.x.max_velocity': lim.max_linear_m_s,
                  'angular.z.max_velocity': lim.max_angular_rad_s,
                  'max_wheel_speed_rad_s': lim.max_wheel_speed_rad_s,
                  'min_wheel_speed_rad_s': lim.min_wheel_speed_rad_s}
        return {name: values[name] for name in self.limited_by}

    # --- what the node says -----------------------------------------------------------
    def refusal(self, why: str, age_s: float | None) -> list[tuple[str, str]]:
        """What to say of the outcome ``why`` of :meth:`command` ('' taken) for a command
        ``age_s`` old: a refusal once per kind, until the outcome changes (each is
        counted)."""
        said, self.refused = self.refused, why
        if not why or why == said:
            return []
        lim = self.limits
        if why == 'stale':
            text = (f'stamped {age_s:.3f} s ago, older than cmd_vel_timeout '
                    f'{lim.cmd_vel_timeout_s:g} s')
        elif why == 'future':
            text = (f'stamped {-age_s:.3f} s ahead of this node\'s clock (more than '
                    f'cmd_vel_stamp_tolerance {lim.cmd_vel_stamp_tolerance_s:g} s)')
        elif why == 'halted':
            text = 'a stop was commanded (~/stop): send a zero twist to drive again'
        else:
            text = why
        return [(WARN, f'cmd_vel refused: {text} (said once until it changes; counted on '
                       'diagnostics)')]

    def limits_said(self) -> list[tuple[str, str]]:
        """The limits the command in force meets, said once per change."""
        limited = {} if self.timed_out else self.limits_by_name()
        if tuple(limited) == self._limited_said:
            return []
        self._limited_said = tuple(limited)
        if not limited:
            return [(INFO, 'cmd_vel is driven as asked again (within every limit)')]
        v, w = self.asked
        text = (f'cmd_vel ({v:g} m/s, {w:g} rad/s) is limited by '
                + ', '.join(f'{name} {value:g}' for name, value in limited.items()))
        if 'min_wheel_speed_rad_s' in limited:
            return [(WARN, text + ': the wheels do not reverse, so a reverse stops the rover '
                           'and a turn on the spot pivots on the inner wheel')]
        return [(INFO, text)]

    def state(self, enabled: bool, moving: bool) -> tuple[str, str]:
        """The diagnostics' level (INFO: all is well, WARN) and message, with the node
        ``enabled`` or not and the rover ``moving`` by its joint states or not: they say
        whether it is still coming to rest."""
        if not enabled:
            return INFO, 'disabled: coming to rest' if moving else 'disabled'
        if self.halted:
            return INFO, 'stop commanded: coming to rest' if moving else 'stop commanded: at rest'
        if self.timed_out:
            return WARN, ('cmd_vel timed out: coming to rest' if moving
                          else 'cmd_vel timed out: at rest')
        if 'min_wheel_speed_rad_s' in self.limited_by:
            return WARN, 'cmd_vel asks the wheels to reverse: not driven as asked'
        if self.limited_by:
            return INFO, 'driving from cmd_vel, limited'
        return INFO, 'driving from cmd_vel'

    @property
    def at_rest(self) -> bool:
        """The twist is 0 and so are the references sent (the equaliser's included)."""
        return self.twist == (0.0, 0.0) and self._out == {'left': 0.0, 'right': 0.0}

    def step(self, t_s: float, dt_s: float) -> tuple[float, float]:
        """The wheel references ``(omega_L, omega_R)`` for the tick at ``t_s``."""
        lim = self.limits
        self.timed_out = self._cmd_s is None or t_s - self._cmd_s > lim.cmd_vel_timeout_s
        self.stopped = self.timed_out
        if self.stopped:
            self.twist, self.limited_by = (0.0, 0.0), ()
            for f in (self.filters or {}).values():
                f.reset(0.0)
            self._out = {'left': 0.0, 'right': 0.0}
            return 0.0, 0.0
        v_c, w_c = self._cmd
        scale = min(1.0, lim.max_linear_m_s / abs(v_c) if v_c else 1.0,
                    lim.max_angular_rad_s / abs(w_c) if w_c else 1.0)
        limited = [name for name, asked, top in (
            ('linear.x.max_velocity', abs(v_c), lim.max_linear_m_s),
            ('angular.z.max_velocity', abs(w_c), lim.max_angular_rad_s)) if asked > top]
        v_c, w_c = v_c * scale, w_c * scale
        wheels = wheels_from_twist(v_c, w_c, lim.geometry)
        if max(wheels) > lim.max_wheel_speed_rad_s:
            limited.append('max_wheel_speed_rad_s')
        if min(wheels) < lim.min_wheel_speed_rad_s:
            limited.append('min_wheel_speed_rad_s')
        self.limited_by = tuple(limited)
        v0, w0 = self.twist
        dv, dw = v_c - v0, w_c - w0
        frac = min(1.0, lim.max_linear_accel_m_s2 * dt_s / abs(dv) if dv else 1.0,
                   lim.max_angular_accel_rad_s2 * dt_s / abs(dw) if dw else 1.0)
        v1, w1 = v0 + frac * dv, w0 + frac * dw
        v1, w1, _ = limit_twist(v1, w1, lim.geometry, lim.min_wheel_speed_rad_s,
                                lim.max_wheel_speed_rad_s)
        self.twist = (v1, w1)
        wl, wr = wheels_from_twist(v1, w1, lim.geometry)
        if self.filters is not None:
            wl, wr = self.filters['left'](wl), self.filters['right'](wr)
            if self.twist == (0.0, 0.0) and max(abs(wl), abs(wr)) < REST_RAD_S:
                wl = wr = 0.0                 # at rest: exactly (standstill), filters too
                for f in self.filters.values():
                    f.reset(0.0)
        self._out = {'left': wl, 'right': wr}
        return wl, wr
