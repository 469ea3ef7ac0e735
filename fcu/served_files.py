"""What the MAVLink edge serves from disk: a read-only file tree for FTP, and the log directory.

:class:`FileTree` is the file system of :class:`fcu.mavlink.ftp.FtpServer`: a root made of named
entries, each a real directory or file (``log`` -> ``<state dir>/log``, ``params.json``,
``mission.json``) or a file generated in memory (``etc/extras/component_general.json.xz``). Nothing
else of the disk is reachable: names below a real directory are opened one at a time relative to
their parent (``openat``) and never through a symbolic link, so neither ``..`` (refused earlier,
by :func:`fcu.mavlink.ftp.split_path`) nor a link planted in the log directory leads out; only
regular files are read (a FIFO or a device is refused, never blocks).

:class:`LogDirectory` is the store of :mod:`fcu.mavlink.log_transfer`: the regular files of
``<state dir>/log`` and of its subdirectories (PX4's ``log/<date>/<time>.ulg``), oldest first.
"""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from fcu.mavlink.ftp import DirEntry, EntryKind, MemoryFile, PathRefusedError

_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC
_FILE_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC  # NONBLOCK: a FIFO must not block

Generated = Callable[[], bytes]
_Node = dict | Path | Callable  # a directory of the tree, a real path, generated content


class RealFile:
    """A regular file opened read-only (the descriptor); reads at an offset, its size as when opened."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.size_bytes = os.fstat(fd).st_size

    def read(self, offset: int, count: int) -> bytes:
        return os.pread(self.fd, max(count, 0), offset)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


class FileTree:
    """A read-only file system of named real paths and generated files (see the module docstring).

    ``entries`` maps a path in the tree (``"log"``, ``"params.json"``) to a real directory or file; it may
    not exist yet (then it is not listed). ``generated`` maps a path (``"etc/extras/x.json"``) to a function
    giving its content, called when the file is listed or opened.
    """

    def __init__(self, entries: Mapping[str, Path], generated: Mapping[str, Generated] | None = None) -> None:
        self.root: dict = {}
        for where, node in [*entries.items(), *(generated or {}).items()]:
            *parents, name = [p for p in where.split("/") if p]
            directory = self.root
            for parent in parents:
                directory = directory.setdefault(parent, {})
                if not isinstance(directory, dict):
                    raise ValueError(f"{where!r}: {parent!r} is a file of the tree")
            if name in directory:
                raise ValueError(f"{where!r} given twice")
            directory[name] = Path(node) if isinstance(node, (str, os.PathLike)) else node

    # ---- ReadOnlyFiles ------------------------------------------------------------------------------------

    def list_directory(self, parts: tuple[str, ...]) -> list[DirEntry]:
        node, below = self._walk(parts)
        if isinstance(node, dict):
            return [entry for name, child in sorted(node.items()) if (entry := _tree_entry(name, child)) is not None]
        if isinstance(node, Path):
            fd = _open_below(node, below, directory=True)
            try:
                return _list_fd(fd)
            finally:
                os.close(fd)
        raise NotADirectoryError(errno.ENOTDIR, "not a directory", "/".join(parts))

    def open(self, parts: tuple[str, ...]) -> RealFile | MemoryFile:
        node, below = self._walk(parts)
        if isinstance(node, dict):
            raise IsADirectoryError(errno.EISDIR, "is a directory", "/".join(parts))
        if isinstance(node, Path):
            return RealFile(_open_below(node, below, directory=False))
        return MemoryFile(node())

    def _walk(self, parts: tuple[str, ...]) -> tuple[_Node, tuple[str, ...]]:
        """The tree's node for ``parts`` and the names left below it (below a real directory)."""
        node: _Node = self.root
        for i, name in enumerate(parts):
            if isinstance(node, Path):
                return node, parts[i:]
            if not isinstance(node, dict):
                raise NotADirectoryError(errno.ENOTDIR, "not a directory", "/".join(parts[:i]))
            if name not in node:
                raise FileNotFoundError(errno.ENOENT, "no such file or directory", "/".join(parts[:i + 1]))
            node = node[name]
        return node, ()


def _tree_entry(name: str, node: _Node) -> DirEntry | None:
    if isinstance(node, dict):
        return DirEntry(name, EntryKind.DIRECTORY)
    if isinstance(node, Path):
        try:
            st = os.stat(node)  # an entry of the tree itself: ours, followed if it is a link
        except OSError:
            return None  # not there (yet): not listed
        if stat.S_ISDIR(st.st_mode):
            return DirEntry(name, EntryKind.DIRECTORY)
        return DirEntry(name, EntryKind.FILE, st.st_size) if stat.S_ISREG(st.st_mode) else None
    return DirEntry(name, EntryKind.FILE, len(node()))


def _open_below(root: Path, names: tuple[str, ...], *, directory: bool) -> int:
    """A descriptor of ``root/names...``, each name opened relative to its parent and never through a link."""
    fd = os.open(root, _DIR_FLAGS if names or directory else os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        for i, name in enumerate(names):
            last = i == len(names) - 1
            flags = _FILE_FLAGS | (os.O_DIRECTORY if directory or not last else 0)
            try:
                child = os.open(name, flags, dir_fd=fd)
            except OSError as exc:
                # O_NOFOLLOW says ELOOP for a link; with O_DIRECTORY Linux says ENOTDIR: look again
                if exc.errno in (errno.ELOOP, errno.ENOTDIR) and _is_link(name, fd):
                    raise PathRefusedError(f"{'/'.join(names[:i + 1])} is a symbolic link") from None
                raise
            os.close(fd)
            fd = child
        return _checked(fd, directory, "/".join(names) or root.name)
    except BaseException:
        os.close(fd)
        raise


def _checked(fd: int, directory: bool, where: str) -> int:
    """``fd`` if it is what was asked (a directory, or a regular file); else an error (the caller closes it)."""
    mode = os.fstat(fd).st_mode
    if directory or stat.S_ISREG(mode):
        return fd
    if stat.S_ISDIR(mode):
        raise IsADirectoryError(errno.EISDIR, "is a directory", where)
    raise PathRefusedError(f"{where} is not a regular file")


def _is_link(name: str, dir_fd: int) -> bool:
    try:
        return stat.S_ISLNK(os.stat(name, dir_fd=dir_fd, follow_symlinks=False).st_mode)
    except OSError:
        return False


def _list_fd(fd: int) -> list[DirEntry]:
    entries = []
    with os.scandir(fd) as it:
        for e in it:
            if e.is_symlink():
                entries.append(DirEntry(e.name, EntryKind.OTHER))
            elif e.is_dir(follow_symlinks=False):
                entries.append(DirEntry(e.name, EntryKind.DIRECTORY))
            elif e.is_file(follow_symlinks=False):
                entries.append(DirEntry(e.name, EntryKind.FILE, e.stat(follow_symlinks=False).st_size))
            else:
                entries.append(DirEntry(e.name, EntryKind.OTHER))
    return sorted(entries)


def autopilot_files(state_dir: Path | None, log_dir: Path | None, generated: Mapping[str, Generated]) -> FileTree:
    """The autopilot's FTP root: ``params.json`` and ``mission.json`` of the state dir (never its signing key),
    ``log/`` (the log directory) and the ``generated`` files (component metadata)."""
    entries: dict[str, Path] = {}
    if state_dir is not None:
        entries.update({"params.json": state_dir / "params.json", "mission.json": state_dir / "mission.json"})
    if log_dir is not None:
        entries["log"] = log_dir
    return FileTree(entries, generated)


# ---- the log directory ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class LogFile:
    """One log as LOG_ENTRY tells it: modification time [s since 1970, UTC], size [bytes], where it is."""

    time_utc_s: int
    size_bytes: int
    path: Path


class LogDirectory:
    """The logs of one directory: its regular files and those of its subdirectories (one level, PX4's
    ``log/<date>/``), oldest first; links and anything else skipped. Missing directory (or None): no logs."""

    def __init__(self, path: Path | None) -> None:
        self.path = None if path is None else Path(path)

    def list(self) -> list[LogFile]:
        found: list[LogFile] = []
        try:
            top = list(os.scandir(self.path)) if self.path is not None else []
        except OSError:
            return []
        for entry in top:
            if entry.is_file(follow_symlinks=False):
                found.append(_log_file(entry))
            elif entry.is_dir(follow_symlinks=False):
                try:
                    found += [_log_file(e) for e in os.scandir(entry.path) if e.is_file(follow_symlinks=False)]
                except OSError:
                    continue
        return sorted(found, key=lambda f: (f.time_utc_s, str(f.path)))

    def open(self, log: LogFile) -> RealFile:
        fd = os.open(log.path, _FILE_FLAGS)
        try:
            return RealFile(_checked(fd, False, log.path.name))
        except BaseException:
            os.close(fd)
            raise

    def erase_all(self) -> int:
        """Remove every file below the directory (links themselves, never what they point to) and the emptied
        subdirectories; the directory stays. Returns the number of files removed."""
        removed = 0
        try:
            top = list(os.scandir(self.path)) if self.path is not None else []
        except OSError:
            return 0
        for entry in top:
            if entry.is_dir(follow_symlinks=False):
                removed += LogDirectory(Path(entry.path)).erase_all()
                try:
                    os.rmdir(entry.path)
                except OSError:
                    pass
            else:
                try:
                    os.unlink(entry.path)
                    removed += 1
                except OSError:
                    pass
        return removed


def _log_file(entry: os.DirEntry) -> LogFile:
    st = entry.stat(follow_symlinks=False)
    return LogFile(int(st.st_mtime), st.st_size, Path(entry.path))
