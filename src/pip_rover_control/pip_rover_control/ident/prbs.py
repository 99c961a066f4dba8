"""PRBS excitation: maximum-length sequences (``scipy.signal.max_len_seq``).

A binary sequence of register length ``nbits`` has period ``2**nbits - 1``
bits; each bit is held for ``clock_period`` samples.  Levels sit around an
operating point; the multi-level form repeats the PRBS at several operating
points (the paper "collected data at different magnitudes").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.signal
from numpy.typing import NDArray

from pip_rover_common import validate as v
from pip_rover_common.params import check, setting


@dataclass(frozen=True)
class PRBSSpec:
    """A PRBS experiment.

    Parameters
    ----------
    nbits : int
        Shift-register length, 2..32: one period is ``2**nbits - 1`` bits.
    clock_period : int
        Samples each bit is held (>= 1): lower clocks excite higher frequencies.
    operating_points : sequence of float
        Centre levels (percent), one PRBS segment each.
    amplitude : float
        Half the step between the two levels of a segment (percent).
    periods : int
        PRBS periods per operating point.
    settle_samples : int
        Samples held at each operating point before its PRBS starts.
    u_min, u_max : float
        Limits the levels must stay within.
    """

    nbits: int = setting(7, 'shift-register length: 2^nbits - 1 bits per period',
                         range=(2, 20), fixed=True)
    clock_period: int = setting(2, 'samples per PRBS bit', range=(1, 1000), fixed=True)
    operating_points: tuple[float, ...] = setting([40.0], 'centre drive levels, one segment '
                                                  'each', unit='%', fixed=True)
    amplitude: float = setting(15.0, 'half the PRBS step', unit='%', range=(0.0, 100.0),
                               fixed=True)
    periods: int = setting(1, 'PRBS periods per operating point', range=(1, 1000), fixed=True)
    settle_samples: int = setting(40, 'samples held at each operating point first',
                                  range=(0, 100000), fixed=True)
    u_min: float = 0.0
    u_max: float = 100.0

    def __post_init__(self) -> None:
        check(self, 'prbs.')
        if not self.operating_points:
            raise ValueError('prbs.operating_points must have at least one level')
        v.real_scalar('prbs.amplitude', self.amplitude, positive=True)
        for op in self.operating_points:
            lo, hi = op - self.amplitude, op + self.amplitude
            if lo < self.u_min or hi > self.u_max:
                raise ValueError(f'operating point {op} +- {self.amplitude} leaves the limits '
                                 f'[{self.u_min}, {self.u_max}]')

    @property
    def length(self) -> int:
        per = (2 ** int(self.nbits) - 1) * int(self.clock_period) * int(self.periods)
        return len(self.operating_points) * (int(self.settle_samples) + per)


def prbs(spec: PRBSSpec, *, state: Sequence[int] | None = None) -> NDArray[np.float64]:
    """The input sequence of ``spec`` in percent, ``spec.length`` samples.

    ``state`` is the initial shift-register state (``max_len_seq``'s), for
    different but equally good sequences on the two wheels.
    """
    bits, _ = scipy.signal.max_len_seq(int(spec.nbits), state=state)
    one = np.repeat(bits.astype(float) * 2.0 - 1.0, int(spec.clock_period))
    seq = np.tile(one, int(spec.periods))
    parts = []
    for op in spec.operating_points:
        parts.append(np.full(int(spec.settle_samples), float(op)))
        parts.append(op + spec.amplitude * seq)
    return np.concatenate(parts)
