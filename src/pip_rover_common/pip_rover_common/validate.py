"""Input checks shared by every pip-rover core (no rclpy).

Every public routine checks its inputs here, once, before any maths runs, so
that a bad value is reported with its name, what was expected and what was
found (the scipy.signal convention).
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: The largest magnitude taken: the designs, filters and estimates form squares and
#: products of their inputs, and beyond this they overflow a double (1e308).
MAX_MAGNITUDE = 1e150


def _too_large(name: str, found: Any) -> ValueError:
    return ValueError(f'{name} must be within +-{MAX_MAGNITUDE:g} (the maths squares it, and '
                      f'beyond that a double overflows: scale the units), found {found}')


def real_scalar(name: str, value: Any, *, positive: bool = False,
                nonnegative: bool = False) -> float:
    """Return ``value`` as a finite float, or raise a ValueError/TypeError naming it."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.floating, np.integer)):
        raise TypeError(f'{name} must be a real number, found {type(value).__name__} {value!r}')
    x = float(value)
    if not np.isfinite(x):
        raise ValueError(f'{name} must be finite, found {x}')
    if abs(x) > MAX_MAGNITUDE:
        raise _too_large(name, f'{x:g}')
    if positive and not x > 0.0:
        raise ValueError(f'{name} must be > 0, found {x}')
    if nonnegative and not x >= 0.0:
        raise ValueError(f'{name} must be >= 0, found {x}')
    return x


def integer(name: str, value: Any, *, minimum: int | None = None) -> int:
    """Return ``value`` as an int, or raise naming it."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Integral, np.integer)):
        if isinstance(value, (float, np.floating)) and float(value).is_integer():
            value = int(value)
        else:
            raise TypeError(f'{name} must be an integer, found {type(value).__name__} {value!r}')
    i = int(value)
    if minimum is not None and i < minimum:
        raise ValueError(f'{name} must be >= {minimum}, found {i}')
    return i


def real_vector(name: str, value: Any, *, length: int | None = None,
                min_length: int = 0) -> NDArray[np.float64]:
    """Return ``value`` as a finite 1-D float array, or raise naming it."""
    if isinstance(value, (str, bytes)):
        raise TypeError(f'{name} must be a sequence of real numbers, found a string {value!r}')
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f'{name} must be a sequence of real numbers, found {value!r}') from exc
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise ValueError(f'{name} must be one-dimensional, found shape {arr.shape}')
    if length is not None and arr.size != length:
        raise ValueError(f'{name} must have {length} entries, found {arr.size}')
    if arr.size < min_length:
        raise ValueError(f'{name} must have at least {min_length} entries, found {arr.size}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be finite, found {arr.tolist()}')
    if arr.size and float(np.max(np.abs(arr))) > MAX_MAGNITUDE:
        raise _too_large(name, f'{float(np.max(np.abs(arr))):g} among its entries')
    return arr


def square_matrix(name: str, value: Any, size: int) -> NDArray[np.float64]:
    """Return ``value`` as a finite ``size`` x ``size`` float array, or raise naming it."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size, size):
        raise ValueError(f'{name} must be {size}x{size}, found shape {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be finite')
    if arr.size and float(np.max(np.abs(arr))) > MAX_MAGNITUDE:
        raise _too_large(name, f'{float(np.max(np.abs(arr))):g} among its entries')
    return arr


def symmetric_psd(name: str, value: Any, size: int, *, rtol: float = 1e-10) -> NDArray[np.float64]:
    """Return ``value`` as a symmetric positive semi-definite matrix, or raise naming it."""
    arr = square_matrix(name, value, size)
    scale = max(1.0, float(np.max(np.abs(arr))))
    if not np.allclose(arr, arr.T, rtol=0.0, atol=rtol * scale):
        raise ValueError(f'{name} must be symmetric, found max |{name} - {name}^T| = '
                         f'{float(np.max(np.abs(arr - arr.T))):.3g}')
    arr = 0.5 * (arr + arr.T)
    lo = float(np.min(np.linalg.eigvalsh(arr)))
    if lo < -rtol * scale:
        raise ValueError(f'{name} must be positive semi-definite, found smallest eigenvalue {lo:.6g}')
    return arr
