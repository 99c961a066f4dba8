"""Atomic file output: write a temporary file beside the target, then rename over it."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = 'w', **kwargs) -> Iterator[IO]:
    """Open a temporary file for writing; on success it replaces ``path``, on error it vanishes."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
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


def node_parameters(data: dict, node: str) -> dict:
    """The parameters a params file gives ``node``: its ``/**`` section, then ``/**/<node>``,
    then ``<node>``, each over the one before (the order the mission's files use)."""
    out: dict = {}
    for key in ('/**', f'/**/{node}', node):
        out.update((data.get(key) or {}).get('ros__parameters', {}) or {})
    return out
