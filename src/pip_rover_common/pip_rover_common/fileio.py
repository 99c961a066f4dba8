"""Files: atomic output (a temporary file beside the target, renamed over it), text and
YAML read with one-line errors, and a params file's sections for one node."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Any, Iterator

import yaml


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


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing a mapping that gives a key twice (the safe loader
    keeps the last silently: a parameter given twice, or a node's section, vanished)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _value in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f'duplicate key {key!r}', key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def load_yaml(text: str, source: str) -> Any:
    """YAML as the safe loader reads it, but a duplicate key is refused: ValueError
    (one line, naming ``source`` and the line) for that or for text that is not YAML."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' (line {mark.line + 1})' if mark is not None else ''
        problem = getattr(exc, 'problem', None) or str(exc).splitlines()[0]
        raise ValueError(f'{source} is not valid YAML{where}: {problem}') from None


def node_parameters(data: dict, node: str) -> dict:
    """The parameters a params file gives ``node``: its ``/**`` section, then ``/**/<node>``,
    then ``<node>``, each over the one before (the order the mission's files use)."""
    out: dict = {}
    for key in ('/**', f'/**/{node}', node):
        out.update((data.get(key) or {}).get('ros__parameters', {}) or {})
    return out
