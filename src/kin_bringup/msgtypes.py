"""ROS 2 interface types from their names: 'pkg/msg/Name' (or 'pkg/Name') -> Python class,
and -> the full .msg definition text that MCAP files embed as the ROS 2 schema.

No rclpy node needed: classes come from the generated Python packages of the wheels, the
definition text from their installed share/<pkg>/msg/<Name>.msg files.
"""

from __future__ import annotations

import importlib
import os
import re
import sys
import sysconfig
from functools import cache
from pathlib import Path

from kin_common.errors import KinError

_PART = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
INTERFACE_KINDS = ("msg", "srv", "action")
# gendeps / rosbag2_storage_mcap delimiting: 80 '=' then 'MSG: pkg/Name' before each dependency.
DELIMITER = "=" * 80


class UnknownType(KinError):
    """A type string that does not name an installed message type."""


def split_type(type_str: str) -> tuple[str, str, str]:
    """'pkg/msg/Name' or 'pkg/Name' -> ('pkg', 'msg', 'Name'); raise UnknownType if malformed."""
    parts = type_str.strip().split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or parts[1] not in INTERFACE_KINDS or not all(_PART.match(p) for p in parts):
        raise UnknownType(f"message type {type_str!r}: expected 'package/msg/Name' or 'package/Name'")
    return parts[0], parts[1], parts[2]


def normalize(type_str: str) -> str:
    return "/".join(split_type(type_str))


@cache
def import_type(type_str: str) -> type:
    """The generated Python class for a type string; UnknownType if it is not installed."""
    pkg, kind, name = split_type(type_str)
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
    except ImportError:
        raise UnknownType(f"message type {type_str!r}: no installed interface package {pkg!r}") from None
    cls = getattr(module, name, None)
    # Generated message classes list their field types; services and actions do not.
    if not isinstance(cls, type) or not hasattr(cls, "SLOT_TYPES"):
        raise UnknownType(f"message type {type_str!r}: {pkg}.{kind} has no message {name!r}")
    return cls


def try_import(type_str: str) -> type | None:
    try:
        return import_type(type_str)
    except UnknownType:
        return None


def type_name(cls: type) -> str:
    """'pkg/msg/Name' of a generated message class."""
    pkg, kind = cls.__module__.split(".")[:2]
    return f"{pkg}/{kind}/{cls.__name__}"


def _share_dirs() -> list[Path]:
    # Wheels install share/ next to site-packages' prefix; a sourced ROS install lists its
    # prefixes in AMENT_PREFIX_PATH. Both are searched, the environment first.
    dirs = [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    dirs += [Path(sys.prefix) / "share", Path(sysconfig.get_paths()["data"]) / "share"]
    seen, out = set(), []
    for d in dirs:
        if d not in seen and d.is_dir():
            seen.add(d)
            out.append(d)
    return out


def definition_file(type_str: str) -> Path:
    pkg, kind, name = split_type(type_str)
    for share in _share_dirs():
        p = share / pkg / kind / f"{name}.{kind}"
        if p.is_file():
            return p
    raise UnknownType(f"message type {type_str!r}: no {pkg}/{kind}/{name}.{kind} under "
                      f"{', '.join(map(str, _share_dirs())) or 'any share directory'}")


def dependencies(cls: type) -> list[str]:
    """Nested message types of `cls` ('pkg/msg/Name'), depth first, each once."""
    order: list[str] = []

    def visit(c: type) -> None:
        for t in getattr(c, "SLOT_TYPES", ()):
            t = getattr(t, "value_type", t)  # arrays and sequences wrap their element type
            ns = getattr(t, "namespaces", None)
            if not ns:
                continue
            dep = "/".join([*ns, t.name])
            if dep not in order:
                order.append(dep)
                visit(import_type(dep))

    visit(cls)
    return order


@cache
def message_definition(type_str: str) -> str:
    """The self-contained ROS 2 msg schema: the type's .msg text, then every dependency's
    text after the delimiter line and 'MSG: pkg/Name' (what rosbag2's MCAP storage writes)."""
    full = normalize(type_str)
    cls = import_type(full)
    if split_type(full)[1] != "msg":
        raise UnknownType(f"message type {type_str!r}: only .msg types have a message definition file")
    parts = [definition_file(full).read_text().rstrip("\n")]
    for dep in dependencies(cls):
        pkg, _, name = split_type(dep)
        parts.append(f"{DELIMITER}\nMSG: {pkg}/{name}\n{definition_file(dep).read_text().rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


def has_definition(type_str: str) -> bool:
    try:
        message_definition(type_str)
        return True
    except UnknownType:
        return False
