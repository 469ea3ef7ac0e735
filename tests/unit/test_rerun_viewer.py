"""``serve``'s web viewer process: started once, ended with its whole group, nothing left behind.

A fake ``rerun`` CLI stands in for the real one (it listens on the two ports and waits), so this needs
neither the viewer's wasm nor a browser.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

from fcu.rerun import viewer as viewer_module
from fcu.rerun.viewer import WebViewer, viewer_processes
from gcs_tools.sitl.launcher import free_port

FAKE_CLI = """#!{python}
import socket, sys, time
args = sys.argv[1:]
if args[:1] == ["analytics"]:
    sys.exit(0)
listening = []
for flag in ("--port", "--web-viewer-port"):
    s = socket.socket()
    s.bind(("127.0.0.1", int(args[args.index(flag) + 1])))  # fails when another viewer has the port
    s.listen()
    listening.append(s)
time.sleep(600)
"""




@pytest.fixture
def fake_cli(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    cli = tmp_path / "rerun"
    cli.write_text(FAKE_CLI.format(python=sys.executable))
    cli.chmod(0o755)
    monkeypatch.setattr(viewer_module, "rerun_cli", lambda: str(cli))
    return cli


@pytest.fixture(autouse=True)
def _no_viewer_left_behind(tmp_path: Path):
    yield
    left = viewer_processes(tmp_path)
    for pid in left:  # clean up first, then fail loudly
        os.kill(pid, signal.SIGKILL)
    assert not left, f"viewer processes left running after the test: {left}"


def test_a_started_viewer_is_not_started_twice(fake_cli: Path, tmp_path: Path) -> None:
    # GIVEN a viewer started and used as a context manager, as the browser test does
    viewer = WebViewer(free_port("tcp"), free_port("tcp"), tmp_path / "viewer")
    with viewer.start() as same:
        # THEN the with-statement used the running viewer: one process, the same object
        assert same is viewer
        assert viewer_processes(tmp_path) == [viewer.process.pid]
        # AND starting it again is refused, saying why, and starts nothing
        with pytest.raises(RuntimeError, match="already running"):
            viewer.start()
        assert viewer_processes(tmp_path) == [viewer.process.pid]
    # WHEN the with-statement ends THEN no viewer process is left
    assert viewer.process is None and viewer_processes(tmp_path) == []


def test_a_viewer_can_be_started_again_after_it_stopped(fake_cli: Path, tmp_path: Path) -> None:
    viewer = WebViewer(free_port("tcp"), free_port("tcp"), tmp_path / "viewer")
    with viewer:
        first = viewer.process.pid
    with viewer:
        assert viewer.process.pid != first and viewer_processes(tmp_path) == [viewer.process.pid]
    assert viewer_processes(tmp_path) == []
