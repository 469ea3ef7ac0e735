"""The files the MAVLink edge serves (fcu.served_files): the FTP tree never leads out of what it names (no
``..``, no symbolic link, no FIFO, nothing of the state dir but what is listed), and the log directory.
"""

from __future__ import annotations

import os
import threading

import pytest

from fcu.mavlink.ftp import EntryKind, FtpError, FtpPayload, FtpServer, Opcode, PathRefusedError, split_path
from fcu.served_files import FileTree, LogDirectory, autopilot_files


@pytest.fixture
def state(tmp_path):
    """A state dir as the autopilot leaves it, with a log directory, a secret, and traps planted in the logs."""
    state = tmp_path / "state"
    (state / "log" / "2024-01-01").mkdir(parents=True)
    (state / "params.json").write_text('{"MIS_TAKEOFF_ALT": 2.5}')
    (state / "signing.key").write_text("00" * 32)
    (state / "log" / "2024-01-01" / "12_00_00.ulg").write_bytes(b"U" * 1000)
    (tmp_path / "outside.txt").write_text("secret")
    os.symlink(tmp_path / "outside.txt", state / "log" / "escape.txt")
    os.symlink(tmp_path, state / "log" / "escape_dir")
    os.mkfifo(state / "log" / "pipe")
    return state


def tree_of(state) -> FileTree:
    return autopilot_files(state, state / "log", {"etc/extras/x.json": lambda: b'{"a": 1}'})


def test_the_root_lists_what_is_served_and_nothing_else_of_the_state_dir(state):
    tree = tree_of(state)
    # GIVEN no mission.json yet WHEN the root is listed THEN it is not there; signing.key never is
    assert tree.list_directory(()) == [("etc", EntryKind.DIRECTORY, 0), ("log", EntryKind.DIRECTORY, 0),
                                       ("params.json", EntryKind.FILE, 24)]
    assert tree.list_directory(("etc", "extras")) == [("x.json", EntryKind.FILE, 8)]
    with pytest.raises(FileNotFoundError):
        tree.open(("signing.key",))
    (state / "mission.json").write_text("[]")
    assert ("mission.json", EntryKind.FILE, 2) in tree.list_directory(())


def test_files_are_read_at_offsets_and_generated_files_from_memory(state):
    tree = tree_of(state)
    f = tree.open(("log", "2024-01-01", "12_00_00.ulg"))
    assert f.size_bytes == 1000 and f.read(990, 100) == b"U" * 10 and f.read(1000, 5) == b""
    f.close()
    assert tree.open(("etc", "extras", "x.json")).read(0, 100) == b'{"a": 1}'
    with pytest.raises(IsADirectoryError):
        tree.open(("log",))
    with pytest.raises(NotADirectoryError):
        tree.list_directory(("params.json",))
    with pytest.raises(NotADirectoryError):
        tree.list_directory(("etc", "extras", "x.json"))


def test_links_and_special_files_in_a_served_directory_are_listed_skipped_and_refused(state):
    tree = tree_of(state)
    listed = {e.name: e.kind for e in tree.list_directory(("log",))}
    assert listed == {"2024-01-01": EntryKind.DIRECTORY, "escape.txt": EntryKind.OTHER,
                      "escape_dir": EntryKind.OTHER, "pipe": EntryKind.OTHER}
    with pytest.raises(PathRefusedError):
        tree.open(("log", "escape.txt"))
    with pytest.raises(PathRefusedError):  # a link as a directory on the way
        tree.open(("log", "escape_dir", "outside.txt"))
    with pytest.raises(PathRefusedError):
        tree.list_directory(("log", "escape_dir"))
    # a FIFO is refused at once (a blocking open would stop the control loop)
    done = threading.Event()

    def open_pipe():
        with pytest.raises(PathRefusedError):
            tree.open(("log", "pipe"))
        done.set()

    threading.Thread(target=open_pipe, daemon=True).start()
    assert done.wait(2.0), "opening a FIFO blocked"


@pytest.mark.parametrize("path", ["/../outside.txt", "log/../../outside.txt", "log/escape.txt",
                                  "log/escape_dir/outside.txt", "/signing.key", "//signing.key", "./signing.key"])
def test_no_path_reaches_a_file_outside_or_the_signing_key_over_ftp(state, path):
    server = FtpServer(tree_of(state))
    reply = FtpPayload.decode(server.handle(FtpPayload(0, 0, Opcode.OPEN_FILE_RO, len(path), data=path.encode())
                                            .encode(), (1, 1), 0.0).reply)
    assert reply.opcode == Opcode.NAK and reply.data[0] in (FtpError.FAIL_ERRNO, FtpError.FILE_NOT_FOUND)
    assert server.session is None


def test_split_path_and_the_tree_agree_on_the_root(state):
    tree = tree_of(state)
    assert tree.list_directory(split_path("/")) == tree.list_directory(split_path(""))


def test_the_tree_refuses_to_be_built_ambiguous(tmp_path):
    with pytest.raises(ValueError):
        FileTree({"a": tmp_path}, {"a": lambda: b""})
    with pytest.raises(ValueError):
        FileTree({}, {"a": lambda: b"", "a/b": lambda: b""})


# ---- the log directory ---------------------------------------------------------------------------------


def test_logs_are_the_regular_files_of_the_log_directory_and_its_subdirectories_oldest_first(state):
    (state / "log" / "loose.bin").write_bytes(b"L" * 7)
    os.utime(state / "log" / "loose.bin", (1_000_000_000, 1_000_000_000))
    os.utime(state / "log" / "2024-01-01" / "12_00_00.ulg", (1_700_000_000, 1_700_000_000))
    logs = LogDirectory(state / "log").list()
    assert [(f.path.name, f.size_bytes, f.time_utc_s) for f in logs] == [
        ("loose.bin", 7, 1_000_000_000), ("12_00_00.ulg", 1000, 1_700_000_000)]  # no link, no FIFO
    assert LogDirectory(state / "missing").list() == [] and LogDirectory(None).list() == []
    f = LogDirectory(state / "log").open(logs[1])
    assert f.read(995, 90) == b"U" * 5
    f.close()


def test_erasing_removes_the_logs_but_never_what_a_link_points_to(state, tmp_path):
    removed = LogDirectory(state / "log").erase_all()
    assert removed == 4  # the log, the two links, the FIFO
    assert list((state / "log").iterdir()) == []
    assert (tmp_path / "outside.txt").read_text() == "secret" and (state / "params.json").exists()
