"""The wheel-I/O core shared by ``wheel_io`` and ``rover_sim`` (pure Python, no rclpy).

* :class:`DeadlineLoop`: the sample clock.  Deadlines are absolute,
  ``t0 + k T``, so sleep errors never accumulate; the last millisecond is
  spun on ``perf_counter`` for sub-millisecond sampling instants.
* :class:`CommandGate`: the valid command of one motor for the newest sample,
  paired by stamp, with the watchdog that drives it to 0 when commands stop.
* :class:`LoopStats`: sampling-instant errors and measurement -> command
  latencies, as percentiles for diagnostics.
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Callable, NamedTuple

import numpy as np


class Tick(NamedTuple):
    """One sampling instant.

    ``k`` is the sample index, ``deadline`` the planned instant and ``lateness``
    how late the loop woke (s).  ``missed`` counts deadlines skipped since the
    previous tick because the loop overran.  (A NamedTuple, as the other records made
    every sample are: it is made in half the time of a frozen dataclass.)
    """

    k: int
    deadline: float
    lateness: float
    missed: int


class DeadlineLoop:
    """Absolute-deadline periodic schedule.

    Parameters
    ----------
    period_s : float
        Sampling interval.
    spin_s : float
        The loop sleeps until ``deadline - spin_s`` and spins the rest, which
        costs about ``spin_s / period_s`` of one core (2 % for the defaults).
    """

    def __init__(self, period_s: float, *, spin_s: float = 0.001,
                 clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f'period_s must be > 0, found {period_s}')
        if not (0 <= spin_s < period_s):
            raise ValueError(f'spin_s must be in [0, period_s), found {spin_s}')
        self.period_s = period_s
        self.spin_s = spin_s
        self._clock = clock
        self._sleep = sleep
        self._t0: float | None = None
        self._k = -1
        self.missed_total = 0

    def start(self, t0: float | None = None) -> None:
        self._t0 = self._clock() if t0 is None else t0
        self._k = -1

    def wait(self) -> Tick:
        """Block until the next deadline and return it."""
        if self._t0 is None:
            self.start()
        assert self._t0 is not None
        k = self._k + 1
        deadline = self._t0 + k * self.period_s
        now = self._clock()
        missed = 0
        if now - deadline > 0.5 * self.period_s:
            # Overran: skip to the next deadline still ahead rather than bursting to
            # catch up; a deadline passed by less than half a period runs late instead.
            missed = int((now - deadline) // self.period_s) + 1
            k += missed
            deadline = self._t0 + k * self.period_s
            self.missed_total += missed
        coarse = deadline - self.spin_s - now
        if coarse > 0:
            self._sleep(coarse)
        while (now := self._clock()) < deadline:
            pass
        self._k = k
        return Tick(k=k, deadline=deadline, lateness=now - deadline, missed=missed)


class CommandGate:
    """The command of one motor: validated, paired by stamp, zero when commands stop.

    Every sample has a stamp (its sampling instant); a controller's command carries
    the stamp of the sample it answers.  The gate accepts a command only for the
    newest sample (:meth:`expect`): one for an older sample, however it was held up,
    is counted in ``old_commands`` and dropped.

    Parameters
    ----------
    u_min, u_max : float
        Valid command range in percent; values outside it (or NaN/Inf) are
        rejected and counted, never applied.
    timeout_samples : int
        When the newest sample answered is ``timeout_samples`` or more samples
        old, :meth:`take` returns 0 and reports the gate stale.
    """

    def __init__(self, *, u_min: float = 0.0, u_max: float = 100.0,
                 timeout_samples: int = 2) -> None:
        if not u_min < u_max:
            raise ValueError(f'u_min must be < u_max, found {u_min} and {u_max}')
        if timeout_samples < 1:
            raise ValueError(f'timeout_samples must be >= 1, found {timeout_samples}')
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.timeout_samples = int(timeout_samples)
        self._u = 0.0
        self._expect: tuple[int, int] | None = None   # (k, stamp) of the newest sample
        self._answers: int | None = None     # the sample the latest command answers
        self._missing = timeout_samples      # stale until the first command
        self.rejected = 0
        self.old_commands = 0
        self.accepted = 0
        self.stale_events = 0
        #: The stamp of the sample at which the watchdog last stopped the motor.
        self.stopped_at_ns: int | None = None

    def expect(self, k: int, stamp_ns: int) -> None:
        """Sample ``k``, stamped ``stamp_ns``, went out: from now on commands answer it."""
        self._expect = (k, stamp_ns)

    def offer(self, value: float, stamp_ns: int) -> bool:
        """A command arrived for the sample stamped ``stamp_ns``; True if it is taken."""
        if not (math.isfinite(value) and self.u_min <= value <= self.u_max):
            self.rejected += 1
            return False
        if self._expect is None or stamp_ns != self._expect[1]:
            self.old_commands += 1
            return False
        self._u = float(value)
        self._answers = self._expect[0]
        self.accepted += 1
        return True

    @property
    def answered(self) -> bool:
        """A valid command for the newest sample has been taken."""
        return self._expect is not None and self._answers == self._expect[0]

    @property
    def stale(self) -> bool:
        return self._missing >= self.timeout_samples

    def take(self, k: int) -> float:
        """The command to apply at sample ``k`` (once per sample, the watchdog applied).

        The count is the samples since the newest one answered, so periods a late
        loop skipped, or a stall somewhere upstream, count in full.
        """
        was_stale = self.stale
        self._missing = (self.timeout_samples if self._answers is None
                         else max(0, k - self._answers))
        if self.stale and not was_stale:
            self.stale_events += 1
            self.stopped_at_ns = self._expect[1] if self._expect is not None else None
        return 0.0 if self.stale else self._u

    def zero(self) -> None:
        """Forget the last command (shutdown, device error): the next take gives 0."""
        self._u = 0.0
        self._answers = None
        self._missing = self.timeout_samples


class LoopStats:
    """Timing statistics of the wheel loop, for diagnostics and benchmarks.

    * the sampling-instant error of each tick (:meth:`record`);
    * the measurement -> command latency of each motor as the I/O node sees it:
      :meth:`sent` when a motor's sample goes out, :meth:`answered` when its
      command for that sample comes back (the caller passes only commands that
      answer the newest sample, by stamp).  Only the first one counts.  Once a
      motor's commands flow (its first answer), a sample whose command has not
      come when the next one goes out is counted in ``unanswered``.

    Percentiles are over the last ``window`` values (10 min at 20 Hz by default).
    """

    def __init__(self, window: int = 12000) -> None:
        self.samples = 0
        self.missed = 0
        self.overruns = 0
        self.max_lateness_s = 0.0
        self.max_latency_s = 0.0
        self.unanswered: dict[str, int] = {}
        self._lateness: deque[float] = deque(maxlen=window)
        self._latency: deque[float] = deque(maxlen=window)
        self._pending: dict[str, float] = {}

    def record(self, tick: Tick) -> None:
        self.samples += 1
        self.missed += tick.missed
        self.overruns += int(tick.missed > 0)
        self.max_lateness_s = max(self.max_lateness_s, tick.lateness)
        self._lateness.append(tick.lateness)

    def sent(self, motor: str, t: float) -> None:
        """``motor``'s sample went out at ``t`` (s, ``perf_counter``)."""
        if motor in self._pending and motor in self.unanswered:
            self.unanswered[motor] += 1
        self._pending[motor] = t

    def answered(self, motor: str, t: float) -> None:
        """A command for ``motor`` arrived at ``t``."""
        self.unanswered.setdefault(motor, 0)
        t0 = self._pending.pop(motor, None)
        if t0 is not None:
            self._latency.append(t - t0)
            self.max_latency_s = max(self.max_latency_s, t - t0)

    def lateness_percentiles_ms(self, qs: tuple[float, ...] = (50.0, 99.0)) -> dict[str, float]:
        """``{'p50': .., 'p99': ..}`` of the sampling-instant error over the window, in ms."""
        return percentiles_ms(self._lateness, qs)

    def latency_percentiles_ms(self, qs: tuple[float, ...] = (50.0, 99.0)) -> dict[str, float]:
        """The same for the measurement -> command latency, both motors pooled."""
        return percentiles_ms(self._latency, qs)


def loop_figures(stats: LoopStats, gates: dict[str, CommandGate]) -> dict[str, float | int | bool]:
    """The loop's figures as the I/O nodes report them on ``diagnostics``."""
    late = stats.lateness_percentiles_ms()
    lat = stats.latency_percentiles_ms()
    out: dict[str, float | int | bool] = {
        'samples': stats.samples, 'missed_samples': stats.missed,
        'sampling_lateness_p50_ms': late['p50'], 'sampling_lateness_p99_ms': late['p99'],
        'sampling_lateness_max_ms': 1e3 * stats.max_lateness_s,
        'command_latency_p50_ms': lat['p50'], 'command_latency_p99_ms': lat['p99'],
        'command_latency_max_ms': 1e3 * stats.max_latency_s}
    for s, g in gates.items():
        out[f'{s}_unanswered_samples'] = stats.unanswered.get(s, 0)
        out[f'{s}_rejected_commands'] = g.rejected
        out[f'{s}_old_commands'] = g.old_commands
        out[f'{s}_watchdog_stops'] = g.stale_events
        out[f'{s}_watchdog_stop_stamp_ns'] = g.stopped_at_ns if g.stopped_at_ns is not None else 0
        out[f'{s}_command_stale'] = g.stale
    return out


#: Counters of trouble on an I/O node's diagnostics (per wheel where ``{s}``).
TROUBLE_COUNTERS = ('missed_samples', 'malformed_commands', 'dropped_commands',
                    'skipped_stale_samples', 'lock_step_timeouts', '{s}_rejected_commands',
                    '{s}_old_commands', '{s}_watchdog_stops', '{s}_unanswered_samples')


class RisingCounters:
    """Which trouble counters rose since the last report (as diagnostic_updater's
    frequency and counter checks do): a node's diagnostics stay at WARN for as long as
    one keeps rising, and go back to OK once none has for a report."""

    def __init__(self, sides: tuple[str, ...]) -> None:
        self.names = [n.format(s=s) for n in TROUBLE_COUNTERS for s in sides if '{s}' in n] \
            + [n for n in TROUBLE_COUNTERS if '{s}' not in n]
        self._last: dict[str, float] = {}

    def rose(self, values: dict) -> list[str]:
        out = []
        for name in self.names:
            if name not in values:
                continue
            now = float(values[name])
            if now > self._last.get(name, now):
                out.append(name)
            self._last[name] = now
        return out


def percentiles_ms(values: deque[float],
                   qs: tuple[float, ...] = (50.0, 99.0)) -> dict[str, float]:
    """``{'p50': .., 'p99': ..}`` of durations in s, in ms (NaN when there are none)."""
    if not values:
        return {f'p{q:g}': float('nan') for q in qs}
    out = np.percentile(np.fromiter(values, float), qs) * 1e3
    return {f'p{q:g}': float(x) for q, x in zip(qs, out, strict=False)}


class Backoff:
    """Retry schedule after a device error: ``initial_s``, doubling up to ``max_s``."""

    def __init__(self, *, initial_s: float = 0.1, max_s: float = 2.0) -> None:
        if not 0 < initial_s <= max_s:
            raise ValueError(f'need 0 < initial_s <= max_s, found {initial_s} and {max_s}')
        self.initial_s, self.max_s = initial_s, max_s
        self._delay = initial_s
        self._next = -math.inf
        self.failures = 0

    def ready(self, now: float) -> bool:
        return now >= self._next

    def failed(self, now: float) -> float:
        """Record a failure at ``now``; returns the delay before the next try."""
        self.failures += 1
        delay = self._delay
        self._next = now + delay
        self._delay = min(2 * self._delay, self.max_s)
        return delay

    def succeeded(self) -> None:
        self._delay = self.initial_s
        self._next = -math.inf
