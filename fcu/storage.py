"""What the autopilot keeps on disk: its parameters, the stored mission, the signing key and its newest
timestamps; all written atomically, and one error type for a file that exists but cannot be used.

:func:`write_atomic` writes a temporary file next to the target, fsyncs it, renames it over the
target (``os.replace``, atomic on POSIX and Windows) and fsyncs the directory, so a kill -9 or a
power cut at any moment leaves either the previous complete file or the new one, never a mix. A
killed write may leave its temporary file (``.NAME.*.tmp``) behind; nothing reads those.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fcu.mavlink.mission_protocol import MissionItem


class StoreError(ValueError):
    """A stored file (parameters, mission, signing state) that exists but cannot be used; the message names
    the file and what is wrong with it."""


def _fsync_directory(directory: Path) -> None:
    """Make the rename durable. Not possible on Windows (directories cannot be opened): skipped."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on a directory; the rename itself is still atomic
    finally:
        os.close(fd)


def write_atomic(path: str | Path, text: str) -> None:
    """Replace ``path`` by ``text`` atomically: temp file in the same directory, fsync, rename, fsync dir."""
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        raise
    _fsync_directory(directory)


def _read_json(path: Path, what: str) -> object | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StoreError(f"{path}: unusable {what} file: {exc}") from None


# ---- signing ----------------------------------------------------------------------------------


def save_signing_key(path: str | Path, key: bytes) -> None:
    write_atomic(path, key.hex() + "\n")


def save_signing_state(path: str | Path, timestamp: int, streams: dict[tuple[int, int, int], int]) -> None:
    """The newest timestamp and each stream's last one ((link id, system, component) -> timestamp)."""
    rows = [[*stream, ts] for stream, ts in sorted(streams.items())]
    write_atomic(path, json.dumps({"format": "quadsitl-signing", "timestamp": int(timestamp), "streams": rows}) + "\n")


def load_signing_state(path: str | Path) -> tuple[int, dict[tuple[int, int, int], int]]:
    """(newest timestamp, streams) saved; (0, {}) without a file."""
    data = _read_json(Path(path), "signing state")
    if data is None:
        return 0, {}
    try:
        timestamp = int(data["timestamp"])
        streams = {(int(a), int(b), int(c)): int(t) for a, b, c, t in data.get("streams", [])}
    except (TypeError, KeyError, ValueError) as exc:
        raise StoreError(f"{path}: unusable signing state file ({exc})") from None
    return timestamp, streams


# ---- mission ----------------------------------------------------------------------------------

_ITEM_FIELDS = tuple(f.name for f in dataclasses.fields(MissionItem))


def save_mission(path: str | Path, items: tuple[MissionItem, ...]) -> None:
    """The mission as received (so a download after a restart gives back exactly what was uploaded)."""
    rows = [{name: getattr(item, name) for name in _ITEM_FIELDS} for item in items]
    write_atomic(path, json.dumps({"format": "quadsitl-mission", "version": 1, "items": rows}, allow_nan=True) + "\n")


def load_mission(path: str | Path) -> tuple[MissionItem, ...]:
    """The stored mission (empty without a file); StoreError when the file is unusable."""
    data = _read_json(Path(path), "mission")
    if data is None:
        return ()
    if not isinstance(data, dict) or data.get("format") != "quadsitl-mission" or not isinstance(data.get("items"), list):
        raise StoreError(f"{path}: not a mission file")
    try:
        return tuple(MissionItem(**{name: row[name] for name in _ITEM_FIELDS}) for row in data["items"])
    except (TypeError, KeyError) as exc:
        raise StoreError(f"{path}: corrupt mission item ({exc})") from None


# ---- parameters -------------------------------------------------------------------------------
# The I/O edge of fcu.core.parameters. JSON, one parameter a line (readable and diffable):
#     {"format": "quadsitl-params", "version": 1, "values": {"FCU_CONTROLLER": 3, "MIS_TAKEOFF_ALT": 2.5, ...}}

PARAMS_FORMAT = "quadsitl-params"
PARAMS_VERSION = 1


def _encode_params(values: Mapping[str, float]) -> str:
    clean: dict[str, float] = {}
    for name, value in values.items():
        if not isinstance(name, str) or isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"parameter {name!r}: only str -> int/float can be saved, got {value!r}")
        if not math.isfinite(value):
            raise ValueError(f"parameter {name!r}: {value!r} is not finite")
        clean[name] = value
    body = ",\n".join(f"    {json.dumps(n)}: {json.dumps(v)}" for n, v in clean.items())
    return f'{{\n  "format": "{PARAMS_FORMAT}",\n  "version": {PARAMS_VERSION},\n  "values": {{\n{body}\n  }}\n}}\n'


def save_params(path: str | Path, values: Mapping[str, float]) -> None:
    """Write ``values`` (name -> int/float) to ``path`` atomically; a bad value raises before any write, so it
    never replaces a good file."""
    write_atomic(path, _encode_params(values))


def load_params(path: str | Path) -> dict[str, Any]:
    """The values saved in ``path``: {} when there is no file; StoreError when it is unusable."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return {}
    except (OSError, UnicodeDecodeError) as exc:
        raise StoreError(f"{path}: cannot read the parameter file: {exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise StoreError(f"{path}: corrupt parameter file (not valid JSON: {exc})") from None
    if not isinstance(data, dict) or data.get("format") != PARAMS_FORMAT:
        raise StoreError(f"{path}: not a parameter file (expected a JSON object with format {PARAMS_FORMAT!r})")
    if data.get("version") != PARAMS_VERSION:
        raise StoreError(f"{path}: parameter file version {data.get('version')!r}, this build reads {PARAMS_VERSION}")
    values = data.get("values")
    if not isinstance(values, dict):
        raise StoreError(f"{path}: corrupt parameter file ('values' is not an object)")
    return values


def load_params_into(table: Any, path: str | Path) -> list[str]:
    """Load ``path`` into ``table`` (a :class:`fcu.core.parameters.ParameterTable`) at start.

    Unknown or invalid entries keep their defaults; the returned warnings (one per skipped entry,
    prefixed with the file) are for the operator's terminal or a STATUSTEXT. A corrupt file raises
    StoreError (atomic saves never produce one: it was edited or damaged from outside)."""
    return [f"{path}: {w}" for w in table.restore(load_params(path))]
