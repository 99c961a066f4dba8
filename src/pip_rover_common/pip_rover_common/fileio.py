"""Atomic file output: write a temporary file beside the target, then rename over it."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = 'w', **kwargs) -> Iterator[IO]:
    """Open a temporary file for writing; on success it replaces ``path``, on error it vanishes.

    The directory must exist: a mistyped path is refused (ValueError), not created.
    """
    p = Path(path)
    writable_dir(p)
    fd, tmp = tempfile.mkstemp(prefix=f'.{p.name}.', dir=p.parent)
    try:
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def writable_dir(path: str | os.PathLike) -> Path:
    """``path``'s directory, checked up front (before any work whose result goes there):
    ValueError if it does not exist or is not writable."""
    parent = Path(path).parent
    if not parent.is_dir():
        raise ValueError(f'cannot write {path}: no directory {parent} (create it first)')
    if not os.access(parent, os.W_OK):
        raise ValueError(f'cannot write {path}: directory {parent} is not writable')
    return parent


def read_text(path: str | os.PathLike, what: str) -> str:
    """The text of ``path``; ValueError naming the file (and ``what`` it should be) if it
    cannot be read or is not UTF-8 text."""
    p = Path(path)
    try:
        return p.read_text(encoding='utf-8')
    except OSError as exc:
        raise ValueError(f'cannot read {what} {p}: {exc.strerror}') from exc
    except UnicodeDecodeError as exc:
        raise ValueError(f'{what} {p} is not a text file (byte {exc.start} is not UTF-8); '
                         f'expected {what}') from exc


def node_parameters(data: dict, node: str) -> dict:
    """The parameters a params file gives ``node``: its ``/**`` section, then ``/**/<node>``,
    then ``<node>``, each over the one before (the order the mission's files use)."""
    out: dict = {}
    for key in ('/**', f'/**/{node}', node):
        out.update((data.get(key) or {}).get('ros__parameters', {}) or {})
    return out
