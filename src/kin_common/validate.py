"""Input checks shared by the pure packages (no rclpy): arrays of points and YAML files, with
errors that name the argument or key, what it got and what is allowed."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from kin_common.errors import ConfigError


def finite_rows(a, dim: int, name: str, *, single: bool = False, hint: str = "") -> np.ndarray:
    """`a` as a float array of shape (n, dim), or a ValueError naming `name`.

    single: `a` is one point of shape (dim,), returned as (1, dim). hint is appended to the
    allowed shape in the message (e.g. " as in fit").
    """
    arr = np.asarray(a, dtype=float)
    bad_shape = arr.shape != (dim,) if single else arr.ndim != 2 or arr.shape[1] != dim
    if bad_shape:
        allowed = f"({dim},)" if single else f"(n, {dim})"
        raise ValueError(f"{name}: got shape {arr.shape}; allowed: {allowed}{hint}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: got non-finite values (NaN or inf); allowed: finite numbers only")
    return arr[None] if single else arr


def load_yaml(path: str | Path, key: str, what: str) -> tuple[Any, Path]:
    """The parsed contents of the YAML file at `path` and its Path, or a ConfigError naming
    `key`: `what` says which file was expected (e.g. "arm YAML file (see configs/arms/)")."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(key, str(path), f"a path to an existing {what}")
    try:
        return yaml.safe_load(p.read_text()), p
    except yaml.YAMLError as e:  # one line, with the position the parser gives
        raise ConfigError(key, str(path), f"valid YAML ({' '.join(str(e).split())})") from None
