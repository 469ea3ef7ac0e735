"""What the autopilot keeps on disk besides its parameters: the signing key and its newest timestamp,
and the stored mission; all written atomically.

:func:`write_atomic` writes a temporary file next to the target, fsyncs it, renames it over the
target (``os.replace``, atomic on POSIX and Windows) and fsyncs the directory, so a kill -9 or a
power cut at any moment leaves either the previous complete file or the new one, never a mix. A
killed write may leave its temporary file (``.NAME.*.tmp``) behind; nothing reads those.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import tempfile
from pathlib import Path

from fcu.mavlink.mission_protocol import MissionItem


class StoreError(ValueError):
    """A stored file that exists but cannot be used (the message names the file)."""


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
