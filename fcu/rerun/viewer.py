"""The ``rerun`` CLI's web viewer on 127.0.0.1 (``--rerun serve``), and the private environment Rerun runs in.

Standard library only. The viewer runs in its own process group with its config, data and cache
(and so its analytics state, disabled) in a private directory; :meth:`WebViewer.stop` ends the group.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from bus.process import die_with_parent
from fcu.rerun.spec import grpc_url, viewer_page_url


def rerun_cli() -> str:
    """The ``rerun`` viewer binary itself where rerun-sdk ships it (``rerun_cli/rerun``), so the process started is
    the viewer and no Python wrapper stands between (a killed wrapper leaves its native child running); else the
    ``rerun`` command next to the interpreter, else the one on PATH."""
    try:
        import rerun_cli as package

        native = Path(package.__file__).with_name("rerun")
        if native.is_file() and os.access(native, os.X_OK):
            return str(native)
    except ImportError:
        pass
    local = Path(sys.executable).with_name("rerun")
    return str(local) if local.exists() else (shutil.which("rerun") or "rerun")


def rerun_environment(home: Path) -> dict[str, str]:
    """This process's environment with Rerun's config, data and cache (XDG dirs) under ``home``, so nothing
    lands in the user's home and ``rerun analytics disable`` there stays in force."""
    env = dict(os.environ)
    for var, sub in (("XDG_CONFIG_HOME", "config"), ("XDG_DATA_HOME", "data"), ("XDG_CACHE_HOME", "cache")):
        path = home / sub
        path.mkdir(parents=True, exist_ok=True)
        env[var] = str(path)
    return env


class WebViewer:
    """``rerun --serve-web`` on 127.0.0.1 in its own process group, analytics off; a context manager
    (``with WebViewer(...) as viewer``, or ``with viewer.start()``: entering a running viewer uses it).

    ``home`` keeps the CLI's config, data and cache (:func:`rerun_environment`). One process per viewer:
    starting a running one is refused (a second would lose the first, left running)."""

    def __init__(self, grpc_port: int, web_port: int, home: Path) -> None:
        self.grpc_port, self.web_port, self.home = grpc_port, web_port, home
        self.process: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return viewer_page_url(self.grpc_port, self.web_port)

    @property
    def grpc_url(self) -> str:
        return grpc_url(self.grpc_port)

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def start(self, timeout_s: float = 20.0) -> WebViewer:
        """Start the viewer and wait until both ports listen; RuntimeError if it is running already or does not
        come up (then nothing is left running)."""
        if self.running:
            raise RuntimeError(f"the rerun web viewer on 127.0.0.1:{self.grpc_port} / :{self.web_port} is already "
                               f"running (pid {self.process.pid})")
        self.stop()  # one that exited by itself: end what is left of its group
        env = rerun_environment(self.home)
        subprocess.run([rerun_cli(), "analytics", "disable"], env=env, stdin=subprocess.DEVNULL,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=30, check=False)
        self.process = subprocess.Popen(
            [rerun_cli(), "--serve-web", "--bind", "127.0.0.1", "--port", str(self.grpc_port),
             "--web-viewer-port", str(self.web_port)],
            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True, preexec_fn=die_with_parent)  # noqa: PLW1509 (prctl only: async-signal-safe)
        deadline = time.monotonic() + timeout_s
        while not (_listening(self.grpc_port) and _listening(self.web_port)):
            if self.process.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"the rerun web viewer did not start on 127.0.0.1:{self.grpc_port} / "
                                   f":{self.web_port} (ports in use?)")
            time.sleep(0.05)
        return self

    def stop(self, grace_s: float = 2.0) -> None:
        """End the viewer's whole process group (the CLI wrapper leaves its native child otherwise)."""
        process, self.process = self.process, None
        if process is None:
            return
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(process.pid, sig)
            except (ProcessLookupError, PermissionError):
                break
            try:
                process.wait(grace_s)
            except subprocess.TimeoutExpired:
                continue
            if sig == signal.SIGTERM:
                try:
                    os.killpg(process.pid, signal.SIGKILL)  # anything left in its group
                except (ProcessLookupError, PermissionError):
                    pass
            break

    def __enter__(self) -> WebViewer:
        return self if self.running else self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def viewer_processes(home: Path) -> list[int]:
    """The pids of web viewer processes (``--serve-web``) running with their config under ``home``, e.g. any
    left behind by a test (Linux /proc; [] where there is none)."""
    needles = tuple(f"XDG_CONFIG_HOME={h}".encode() for h in {str(home), str(Path(home).resolve())})
    found = []
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            if b"--serve-web" not in (entry / "cmdline").read_bytes().split(b"\0"):
                continue
            if any(var.startswith(needles) for var in (entry / "environ").read_bytes().split(b"\0")):
                found.append(int(entry.name))
        except OSError:  # gone meanwhile, or not ours to read
            continue
    return sorted(found)


def _listening(port: int) -> bool:
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0
