"""What every pip-rover command line shares: one-line errors with exit code 2."""

from __future__ import annotations

import argparse
import sys
import warnings
from typing import Callable, NoReturn, Sequence


class OneLineParser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line, exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f'{self.prog}: error: {message} (see {self.prog} --help)\n')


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
