"""Model files: the YAML that ``identify`` writes and ``pip_design`` and the controller read.

Layout (the ``model`` block is the controller node's ``model.*`` parameters)::

    model:
      a: [-0.2507]
      b: [0.9572]
      delay: 1
      sample_time_s: 0.05
      y_unit: rpm
      u_unit: percent
    identification:          # optional: written by identify
      rt2: 0.97
      ...
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from pip_rover_common import validate as v
from pip_rover_common.fileio import atomic_open, read_text

from .model import TransferFunction


def load_model(path: str | os.PathLike) -> TransferFunction:
    """Read the ``model`` block of a model file; errors name the file and what is wrong."""
    p = Path(path)
    text = read_text(p, 'a YAML model file')
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f'model file {p} is not valid YAML: {exc}'.splitlines()[0]) from exc
    if not isinstance(data, dict) or 'model' not in data:
        raise ValueError(f'model file {p} must have a top-level "model:" mapping')
    try:
        return TransferFunction.from_dict(data['model'])
    except (TypeError, ValueError) as exc:
        raise ValueError(f'model file {p}: {exc}') from exc


def load_covariance(path: str | os.PathLike) -> np.ndarray | None:
    """The covariance of ``[a.., b..]`` that identify wrote in the model file (None if the
    file has none); checked against the file's model."""
    p = Path(path)
    model = load_model(p)
    data = yaml.safe_load(read_text(p, 'a YAML model file'))
    cov = (data.get('identification') or {}).get('covariance') if isinstance(data, dict) else None
    if cov is None:
        return None
    size = model.a.size + model.b.size
    try:
        return v.symmetric_psd('covariance', cov, size)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'model file {p}: identification.{exc}') from exc


def write_yaml_atomic(path: str | os.PathLike, data: Any) -> None:
    """Write ``data`` as YAML to ``path`` through a temporary file and a rename."""
    with atomic_open(path) as fh:
        yaml.safe_dump(data, fh, sort_keys=False, default_flow_style=None)


def save_model(path: str | os.PathLike, model: TransferFunction,
               identification: dict | None = None) -> None:
    """Write a model file atomically."""
    data: dict[str, Any] = {'model': model.to_dict()}
    if identification:
        data['identification'] = identification
    write_yaml_atomic(path, data)
