"""What produced a results folder: provenance.json, written when `kin run` starts.

The record says which code (Kin's version, the git commit of the source tree and whether its
tracked files differ from it), which packages (Python, rclpy, numpy, scipy, scikit-learn,
PyBullet, matplotlib), which ROS middleware, when (UTC), where (host name, cores, the CPU and
the kernels numpy and its BLAS chose for it) and how (the command line, the working
directory). The CPU matters: OpenBLAS and numpy pick their kernels at run time, and goal
babbling with a least-squares model parts at a last-bit difference, so one install can give
other rates on another CPU (docs/results.md section 1). It is kept out of config.yaml on
purpose: config.yaml says what to run and is compared by `--resume`; provenance differs from
one invocation to the next. summary.json carries a short version (short_provenance()).

Anything that cannot be found is null, never an error: an installed (not checked-out) Kin has
no commit, a machine without git neither, a package that is not installed no version.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import socket
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

from kin_common.files import write_json_atomic

PROVENANCE_FILE = "provenance.json"
VERSION = 1
# distributions as pyproject.toml names them (rclpy comes as ros-jazzy-rclpy)
PACKAGES = {
    "rclpy": ("ros-jazzy-rclpy", "ros-rclpy", "rclpy"),
    "numpy": ("numpy",),
    "scipy": ("scipy",),
    "scikit-learn": ("scikit-learn",),
    "pybullet": ("pybullet",),
    "matplotlib": ("matplotlib",),
}
SOURCE_ROOT = Path(__file__).resolve().parents[2]  # the checkout: <root>/src/kin_common/provenance.py
_MAX_DIRTY_FILES = 50


def package_version(*names: str) -> str | None:
    """The version of the first of these distributions that is installed, else None."""
    for name in names:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return None


def _git(root: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):  # no git, or it hung
        return None
    return out.stdout if out.returncode == 0 else None


def git_state(root: str | Path = SOURCE_ROOT) -> dict[str, Any]:
    """{"commit", "dirty", "dirty_files"} of the Kin checkout at `root`; all None when `root`
    is not the top of a git checkout (e.g. Kin installed into site-packages inside another
    repository). dirty: tracked files differ from the commit (untracked files are not code
    that ran unless a tracked file imports them, which makes that file modified)."""
    root = Path(root).resolve()
    none = {"commit": None, "dirty": None, "dirty_files": None}
    top = _git(root, "rev-parse", "--show-toplevel")
    if top is None or Path(top.strip()).resolve() != root:
        return none
    commit = _git(root, "rev-parse", "HEAD")
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    if commit is None:  # a repository without any commit
        return none
    files = None if status is None else [line[3:] for line in status.splitlines() if line.strip()]
    return {"commit": commit.strip(), "dirty": None if files is None else bool(files),
            "dirty_files": None if files is None else files[:_MAX_DIRTY_FILES]}


def rmw_implementation() -> dict[str, str | None]:
    """The ROS middleware the nodes get: RMW_IMPLEMENTATION if set, else rclpy's default."""
    env = os.environ.get("RMW_IMPLEMENTATION")
    if env:
        return {"name": env, "from": "RMW_IMPLEMENTATION"}
    try:
        import rclpy

        return {"name": rclpy.get_rmw_implementation_identifier(), "from": "rclpy default"}
    except Exception:  # rclpy missing or its C extension not loadable: say so, do not fail a run
        return {"name": None, "from": None}


def _cores() -> dict[str, int | None]:
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        usable = None
    return {"total": os.cpu_count(), "usable": usable}


# environment variables that change which kernels numpy and OpenBLAS run
KERNEL_ENV = ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "NPY_ENABLE_CPU_FEATURES")


def _cpu_model() -> str | None:
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
        return None  # Linux without a model name (ARM): uname -p would only say "unknown"
    except OSError:  # not Linux
        return platform.processor() or None


def cpu_kernels() -> dict[str, Any]:
    """{"model", "numpy_simd", "blas", "env"}: the CPU's model name, the SIMD targets numpy
    dispatches to on it, each BLAS/OpenMP library loaded with the kernels it chose
    (threadpoolctl), and the variables that override those choices. Unknowns are None."""
    out: dict[str, Any] = {"model": _cpu_model(), "numpy_simd": None, "blas": None,
                           "env": {k: os.environ.get(k) for k in KERNEL_ENV}}
    try:  # where numpy.show_runtime() reads them: numpy._core from numpy 2, numpy.core before
        try:
            from numpy._core import _multiarray_umath as umath
        except ImportError:
            from numpy.core import _multiarray_umath as umath

        out["numpy_simd"] = [t for t in umath.__cpu_dispatch__ if umath.__cpu_features__.get(t)]
    except (ImportError, AttributeError):
        pass
    try:
        import numpy  # noqa: F401  (its BLAS must be loaded for threadpoolctl to see it)
        from threadpoolctl import threadpool_info

        out["blas"] = [{k: lib.get(k) for k in ("internal_api", "version", "architecture", "num_threads")}
                       for lib in threadpool_info()]
    except Exception:  # threadpoolctl missing or a library it cannot read: say so, do not fail a run
        pass
    return out


def collect(argv: list[str] | None = None, root: str | Path = SOURCE_ROOT) -> dict[str, Any]:
    """The provenance record of this process (json-ready)."""
    return {
        "version": VERSION,
        "kin": package_version("kin"),
        "git": git_state(root),
        "source_dir": str(Path(root).resolve()),
        "python": platform.python_version(),
        "python_executable": sys.executable,
        "packages": {key: package_version(*names) for key, names in PACKAGES.items()},
        "rmw": rmw_implementation(),
        "ros_distro": os.environ.get("ROS_DISTRO") or ("jazzy" if package_version("ros-jazzy-rclpy") else None),
        "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "cores": _cores(),
        "cpu": cpu_kernels(),
        "command": list(sys.argv if argv is None else argv),
        "cwd": os.getcwd(),
    }


def short_provenance(record: dict[str, Any]) -> dict[str, Any]:
    """The part of a record that summary.json carries."""
    git = record.get("git") or {}
    return {"kin": record.get("kin"), "git_commit": git.get("commit"), "git_dirty": git.get("dirty"),
            "date_utc": record.get("date_utc"), "host": record.get("host"), "file": PROVENANCE_FILE}


def write_provenance(folder: str | Path, record: dict[str, Any], keep_earlier: bool = False) -> Path:
    """Write provenance.json into `folder`. keep_earlier (a resumed sweep): the records already
    there move into "earlier", oldest first, so every invocation that added runs is named."""
    path = Path(folder) / PROVENANCE_FILE
    record = dict(record)
    if keep_earlier and path.is_file():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            old = None
        if isinstance(old, dict):
            earlier = old.pop("earlier", [])
            record["earlier"] = [*(earlier if isinstance(earlier, list) else []), old]
    return write_json_atomic(path, record)


def load_provenance(folder: str | Path) -> dict[str, Any] | None:
    """provenance.json of a results folder, or None if there is none (an older folder)."""
    path = Path(folder) / PROVENANCE_FILE
    if not path.is_file():
        return None
    return json.loads(path.read_text())


__all__ = ["PROVENANCE_FILE", "collect", "cpu_kernels", "git_state", "load_provenance", "short_provenance",
           "write_provenance"]
