"""What every pip-rover command line shares: one-line errors with exit code 2."""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from typing import Callable, NoReturn, Sequence


class OneLineParser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line, exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f'{self.prog}: error: {message} (see {self.prog} --help)\n')


def _real(text: str, *, low: float, strict: bool, what: str) -> float:
    """``text`` as Python's float reads it (``1e1``, ``0.5``), finite and above ``low``
    (``strict``) or at least ``low``; else argparse's one-line error."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not math.isfinite(x) or (x <= low if strict else x < low):
        raise argparse.ArgumentTypeError(f'{text!r} must be {what}')
    return x


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    return _real(text, low=0.0, strict=True, what='a finite number > 0')


def nonnegative_float(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    return _real(text, low=0.0, strict=False, what='a finite number >= 0')


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from None
    if n < 1:
        raise argparse.ArgumentTypeError(f'{text!r} must be an integer >= 1')
    return n


def run(prog: str, body: Callable[[Sequence[str] | None], int],
        argv: Sequence[str] | None = None) -> int:
    """Run ``body(argv)``; a user mistake (ValueError, TypeError, OSError) is one line, exit 2.
    A warning is one line too (``prog: warning: ...``), without file and line."""
    warnings.formatwarning = lambda msg, *_a, **_k: f'{prog}: warning: {msg}\n'
    try:
        return body(argv)
    except (ValueError, TypeError, OSError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f'{prog}: error: {message}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'{prog}: interrupted', file=sys.stderr)
        return 130
