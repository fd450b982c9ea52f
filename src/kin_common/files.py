"""Atomic file writes: a reader (another process, a later `kin plot`, a resume) sees either the
old file or the whole new one, never half a file, whatever kills the writer.

The data goes to a temporary file in the same folder (a rename is atomic only within one file
system), is fsynced, then os.replace'd over the target; the folder is fsynced too so the
rename itself survives a power cut.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """Write `data` (str as UTF-8) to `path` atomically; returns the Path."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else bytes(data)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; results are meant to be read by others
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def write_json_atomic(path: str | Path, obj: Any, **dumps_kwargs: Any) -> Path:
    """json.dumps(obj, indent=2, **dumps_kwargs) plus a newline, written atomically."""
    dumps_kwargs.setdefault("indent", 2)
    return write_atomic(path, json.dumps(obj, **dumps_kwargs) + "\n")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems refuse fsync on a directory; the rename still happened
        pass
    finally:
        os.close(fd)


__all__ = ["write_atomic", "write_json_atomic"]
