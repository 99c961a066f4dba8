"""Experiment data in and out: the CSV files ``identify`` reads and the PRBS runner writes."""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from pip_rover_common import validate as v
from pip_rover_common.fileio import atomic_open, read_text

from .sriv import IdentificationError

#: Names a time column is recognised by when none is named.
TIME_COLUMNS = ('t', 'time', 'time_s', 'stamp')
#: Column-name suffixes that tell the output's unit.
UNIT_SUFFIXES = {'_rpm': 'rpm', '_rad_s': 'rad/s'}


@dataclass(frozen=True)
class Experiment:
    """One input-output record at a fixed sampling interval."""

    u: NDArray[np.float64]
    y: NDArray[np.float64]
    sample_time_s: float
    source: str
    input_column: str
    output_column: str
    y_unit: str


def unit_from_column(name: str, default: str = 'rad/s') -> str:
    for suffix, unit in UNIT_SUFFIXES.items():
        if name.endswith(suffix):
            return unit
    return default


def load_csv(path: str | os.PathLike, input_column: str, output_column: str, *,
             time_column: str | None = None, sample_time_s: float | None = None,
             y_unit: str | None = None) -> Experiment:
    """Read ``input_column`` and ``output_column`` of a CSV with a header row.

    The sampling interval comes from a time column (``time_column``, or one
    named t/time/time_s/stamp), whose stamps must be increasing and evenly
    spaced, or else from ``sample_time_s``.

    Raises
    ------
    IdentificationError
        A missing file or column, a row of the wrong length, a non-numeric or
        NaN value, uneven or non-monotonic stamps, or no sampling interval.
    """
    p = Path(path)
    try:
        rows = list(csv.reader(io.StringIO(read_text(p, 'a CSV file'), newline='')))
    except (ValueError, csv.Error) as exc:
        raise IdentificationError(str(exc)) from exc
    if not rows:
        raise IdentificationError(f'{p} is empty; expected a header row and data')
    header = [h.strip() for h in rows[0]]
    if time_column is None:
        time_column = next((c for c in TIME_COLUMNS if c in header), None)
    wanted = [input_column, output_column] + ([time_column] if time_column else [])
    for col in wanted:
        if col not in header:
            raise IdentificationError(f'{p} has no column {col!r}; its columns are {header}')
    idx = {c: header.index(c) for c in wanted}
    values = {c: [] for c in wanted}
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(header):
            raise IdentificationError(f'{p} line {line} has {len(row)} fields, expected '
                                      f'{len(header)} as in the header')
        for c in wanted:
            text = row[idx[c]].strip()
            try:
                x = float(text)
            except ValueError as exc:
                raise IdentificationError(f'{p} line {line}, column {c!r}: {text!r} is not a '
                                          'number') from exc
            if not math.isfinite(x):
                raise IdentificationError(f'{p} line {line}, column {c!r} is {text}; remove or '
                                          'repair that row')
            if abs(x) > v.MAX_MAGNITUDE:
                raise IdentificationError(f'{p} line {line}, column {c!r}: {text} is beyond '
                                          f'+-{v.MAX_MAGNITUDE:g}, where the estimation\'s sums '
                                          f'of squares overflow; scale the column')
            values[c].append(x)
    u = np.array(values[input_column])
    y = np.array(values[output_column])
    if u.size < 2:
        raise IdentificationError(f'{p} has {u.size} data row(s); identification needs many more')
    ts = sample_time_s
    if time_column:
        t = np.array(values[time_column])
        dt = np.diff(t)
        if np.any(dt <= 0):
            bad = int(np.flatnonzero(dt <= 0)[0])
            raise IdentificationError(f'{p}: time column {time_column!r} is not increasing at '
                                      f'line {bad + 3} ({t[bad]} then {t[bad + 1]})')
        step = float(f'{np.median(dt):.12g}')     # stamps written as decimals: drop the float fuzz
        uneven = np.flatnonzero(np.abs(dt - step) > 0.1 * step)
        if uneven.size:
            i = int(uneven[0])
            raise IdentificationError(f'{p}: time stamps are not evenly spaced: step {dt[i]:.6g} s '
                                      f'at line {i + 3}, expected {step:.6g} s (a missed sample?)')
        if ts is not None and abs(ts - step) > 0.01 * step:
            raise IdentificationError(f'--sample-time {ts} disagrees with the time column\'s '
                                      f'step {step:.6g} s')
        ts = step if ts is None else ts
    if ts is None:
        raise IdentificationError(f'{p} has no time column ({"/".join(TIME_COLUMNS)}); give '
                                  '--sample-time')
    if not (math.isfinite(ts) and ts > 0):
        raise IdentificationError(f'the sampling interval must be > 0, found {ts}')
    return Experiment(u=u, y=y, sample_time_s=float(ts), source=str(p),
                      input_column=input_column, output_column=output_column,
                      y_unit=y_unit or unit_from_column(output_column))


def write_csv_atomic(path: str | os.PathLike, header: Sequence[str],
                     rows: Sequence[Sequence[float]]) -> None:
    """Write a CSV through a temporary file and a rename: never half a file."""
    with atomic_open(path, newline='') as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
