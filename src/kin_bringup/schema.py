"""A small declarative checker for YAML configs: every key known, every value typed and in
range, defaults filled in. Errors name the key path, the value and what is allowed."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from kin_common.errors import ConfigError

REQUIRED = object()


@dataclass(frozen=True)
class Field:
    kind: type | tuple[type, ...]
    default: Any = REQUIRED
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    nullable: bool = False
    help: str = ""

    def allowed(self) -> str:
        if self.choices:
            return "one of " + ", ".join(map(repr, self.choices))
        names = {int: "an integer", float: "a number", str: "a string", bool: "true or false",
                 list: "a list", dict: "a mapping"}
        kinds = self.kind if isinstance(self.kind, tuple) else (self.kind,)
        text = " or ".join(names.get(k, k.__name__) for k in kinds)
        if self.lo is not None or self.hi is not None:
            text += f" in [{self.lo if self.lo is not None else '-inf'}, {self.hi if self.hi is not None else 'inf'}]"
        if self.nullable:
            text += " (or null)"
        return text


def check_value(path: str, value: Any, f: Field, source: str | None) -> Any:
    if value is None and f.nullable:
        return None
    kinds = f.kind if isinstance(f.kind, tuple) else (f.kind,)
    if float in kinds and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    ok = isinstance(value, kinds) and not (isinstance(value, bool) and bool not in kinds)
    if not ok:
        raise ConfigError(path, value, f.allowed(), source)
    if f.choices and value not in f.choices:
        raise ConfigError(path, value, f.allowed(), source)
    if isinstance(value, int | float) and not isinstance(value, bool):
        if value != value or (f.lo is not None and value < f.lo) or (f.hi is not None and value > f.hi):
            raise ConfigError(path, value, f.allowed(), source)
    return value


def check_mapping(path: str, data: Any, fields: dict[str, Field], source: str | None) -> dict:
    """Validate `data` against `fields` (unknown keys rejected) and return it with defaults."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path or "<root>", data, "a mapping with keys " + ", ".join(fields), source)
    for k in data:
        if k not in fields:
            raise ConfigError(f"{path}.{k}" if path else str(k), data[k],
                              "a known key: " + ", ".join(fields), source)
    out = {}
    for k, f in fields.items():
        p = f"{path}.{k}" if path else k
        if k not in data:
            if f.default is REQUIRED:
                raise ConfigError(p, None, "a required key: " + f.allowed(), source)
            out[k] = f.default
        else:
            out[k] = check_value(p, data[k], f, source)
    return out
