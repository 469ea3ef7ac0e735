"""The parameter file: atomic saves, and loads that name the file when it is unusable.

The I/O edge of :mod:`fcu.core.parameters` (standard library only, cheap to import). Saves are
atomic (:func:`fcu.storage.write_atomic`): a kill -9 or a power cut at any moment leaves either
the previous complete file or the new complete file, never a mix.

File format (JSON, one parameter a line, readable and diffable)::

    {"format": "quadsitl-params", "version": 1, "values": {"FCU_CONTROLLER": 3, "MIS_TAKEOFF_ALT": 2.5, ...}}
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fcu.storage import write_atomic

FORMAT = "quadsitl-params"
VERSION = 1


class ParamStoreError(ValueError):
    """A parameter file that exists but cannot be used (the message names the file)."""


def _encode(values: Mapping[str, float]) -> str:
    clean: dict[str, float] = {}
    for name, value in values.items():
        if not isinstance(name, str) or isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"parameter {name!r}: only str -> int/float can be saved, got {value!r}")
        if not math.isfinite(value):
            raise ValueError(f"parameter {name!r}: {value!r} is not finite")
        clean[name] = value
    body = ",\n".join(f"    {json.dumps(n)}: {json.dumps(v)}" for n, v in clean.items())
    return f'{{\n  "format": "{FORMAT}",\n  "version": {VERSION},\n  "values": {{\n{body}\n  }}\n}}\n'


def save_atomic(path: str | Path, values: Mapping[str, float]) -> None:
    """Write ``values`` (name -> int/float) to ``path`` atomically: temp file, fsync, rename, fsync dir."""
    write_atomic(path, _encode(values))  # encoded first: a bad value never replaces a good file


def load(path: str | Path) -> dict[str, Any]:
    """The values saved in ``path``: {} when there is no file; ParamStoreError when it is unusable."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return {}
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamStoreError(f"{path}: cannot read the parameter file: {exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ParamStoreError(f"{path}: corrupt parameter file (not valid JSON: {exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ParamStoreError(f"{path}: not a parameter file (expected a JSON object with format {FORMAT!r})")
    if data.get("version") != VERSION:
        raise ParamStoreError(f"{path}: parameter file version {data.get('version')!r}, this build reads {VERSION}")
    values = data.get("values")
    if not isinstance(values, dict):
        raise ParamStoreError(f"{path}: corrupt parameter file ('values' is not an object)")
    return values


def load_into(table: Any, path: str | Path) -> list[str]:
    """Load ``path`` into ``table`` (a :class:`fcu.core.parameters.ParameterTable`) at start.

    Unknown or invalid entries keep their defaults; the returned warnings (one per skipped entry,
    prefixed with the file) are for the operator's terminal or a STATUSTEXT. A corrupt file raises
    ParamStoreError (atomic saves never produce one: it was edited or damaged from outside)."""
    return [f"{path}: {w}" for w in table.restore(load(path))]
