"""Typed settings from TOML files, with errors that name the file, the field and the range.

A settings class is a frozen dataclass whose fields carry ``spec(...)`` metadata: the allowed
range and the unit. :func:`load` reads a file into it; :func:`from_mapping` does the same for a
mapping already parsed (a table inside a larger file).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A settings file or table that cannot be used as it is."""


def spec(default: Any = dataclasses.MISSING, *, low: float | None = None, high: float | None = None,
         unit: str = "", choices: tuple[str, ...] | None = None, length: int | None = None,
         doc: str = "") -> Any:
    """A dataclass field with its allowed range (inclusive), unit or choices; ``length`` for a
    fixed-length list of numbers (a tuple field)."""
    metadata = {"low": low, "high": high, "unit": unit, "choices": choices, "length": length, "doc": doc}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=metadata)
    if isinstance(default, (list, tuple)):
        return dataclasses.field(default=tuple(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def describe_range(f: dataclasses.Field) -> str:
    md = f.metadata
    if md.get("choices"):
        return "one of " + ", ".join(repr(c) for c in md["choices"])
    low, high, unit = md.get("low"), md.get("high"), md.get("unit", "")
    unit = f" {unit}" if unit else ""
    if low is not None and high is not None:
        return f"a number in [{low:g}, {high:g}]{unit}"
    if low is not None:
        return f"a number >= {low:g}{unit}"
    if high is not None:
        return f"a number <= {high:g}{unit}"
    return f"a number{unit}"


def _check_number(where: str, f: dataclasses.Field, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: field '{f.name}' must be {describe_range(f)}, got {value!r}")
    value = float(value)
    low, high = f.metadata.get("low"), f.metadata.get("high")
    if not math.isfinite(value) or (low is not None and value < low) or (high is not None and value > high):
        raise ConfigError(f"{where}: field '{f.name}' must be {describe_range(f)}, got {value:g}")
    return value


def from_mapping(cls: type[T], table: Mapping[str, Any], where: str) -> T:
    """Build ``cls`` from ``table``; ``where`` names the source in errors (file and table)."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {', '.join(unknown)}; known: {', '.join(fields)}")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{where}: missing field '{name}' ({describe_range(f)})")
            continue
        value = table[name]
        if f.metadata.get("choices"):
            if value not in f.metadata["choices"]:
                raise ConfigError(f"{where}: field '{name}' must be {describe_range(f)}, got {value!r}")
            values[name] = value
        elif f.metadata.get("length"):
            expected = f.metadata["length"]
            if not isinstance(value, list) or len(value) != expected:
                raise ConfigError(
                    f"{where}: field '{name}' must be a list of {expected} numbers "
                    f"(each {describe_range(f)}), got {value!r}")
            values[name] = tuple(_check_number(where, f, v) for v in value)
        else:
            values[name] = _check_number(where, f, value)
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:  # cross-field checks in __post_init__
        raise ConfigError(f"{where}: {exc}") from None


def read_toml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def load(cls: type[T], path: str | Path, table: str | None = None) -> T:
    """Read ``cls`` from the TOML file ``path`` (optionally from its ``[table]``)."""
    data = read_toml(path)
    where = str(path)
    if table is not None:
        if table not in data or not isinstance(data[table], dict):
            raise ConfigError(f"{path}: missing table [{table}]")
        data, where = data[table], f"{path} [{table}]"
    return from_mapping(cls, data, where)


def to_toml(obj: Any) -> str:
    """The fields of a settings dataclass as TOML lines, with units as comments."""
    lines = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, str):
            text = f'"{value}"'
        elif isinstance(value, tuple):
            text = "[" + ", ".join(repr(float(v)) for v in value) + "]"
        else:
            text = repr(float(value))
        unit = f.metadata.get("unit")
        lines.append(f"{f.name} = {text}" + (f"  # {unit}" if unit else ""))
    return "\n".join(lines) + "\n"
