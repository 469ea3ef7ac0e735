"""Two hosts on one machine: two Linux network namespaces joined by a veth pair.

For tests and benchmarks that put vehicles and autopilots on different "hosts" without leaving the
machine: each namespace has its own loopback and one end of the pair with a private address
(10.99.0.1/24 and 10.99.0.2/24 by default), and nothing else: no default route, no NAT, no link to
the machine's own network, so whatever listens there is reachable from the other namespace only.
The names are unique per :class:`TwoHosts` (two runs at once do not meet; the addresses live inside
the namespaces, so they may repeat); :meth:`TwoHosts.close` deletes both namespaces, and with them
the pair, also after a failed set-up.

Needs root and iproute2's ``ip`` (:func:`unavailable` says why not). A process runs on a host with
:meth:`Host.command` (``ip netns exec NAME ...``, which execs the command: its pid is the process's)
and :meth:`Host.spawn` (its own process group, for :func:`kill_group`); :meth:`Host.call` runs a
function on a thread inside the namespace, so the sockets it opens (a ground station's) are there.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import secrets
import shutil
import signal
import subprocess
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

T = TypeVar("T")
_CLONE_NEWNET = 0x40000000  # sched.h: setns() into a network namespace
_IP_TIMEOUT_S = 10.0


def unavailable() -> str | None:
    """Why network namespaces cannot be made here (not Linux, not root, no ``ip``), or None if they can."""
    if not os.path.isdir("/proc/self/ns"):
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    if shutil.which("ip") is None:
        return "network namespaces need iproute2's ip"
    return None


def _ip(*args: str) -> None:
    result = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=_IP_TIMEOUT_S)
    if result.returncode != 0:
        raise OSError(f"ip {' '.join(args)}: {result.stderr.strip() or f'exit {result.returncode}'}")


@dataclass(frozen=True)
class Host:
    """One namespace: its name and its address on the pair."""

    namespace: str
    address: str

    def command(self, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside this namespace."""
        return ["ip", "netns", "exec", self.namespace, *argv]

    def spawn(self, argv: Sequence[str], **popen) -> subprocess.Popen:
        """Start ``argv`` here in a process group of its own (end it with :func:`kill_group`)."""
        return subprocess.Popen(self.command(argv), start_new_session=True, **popen)

    def call(self, function: Callable[..., T], *args, **kwargs) -> T:
        """``function(*args, **kwargs)`` on a thread that has entered this namespace; its result, or its error.

        A socket belongs to the namespace it was opened in for good, so one opened here (a pymavlink
        connection, say) can then be used from any thread of this process."""
        outcome: list = []

        def enter_and_call() -> None:
            try:
                with open(f"/run/netns/{self.namespace}", "rb") as ns:
                    libc = ctypes.CDLL(None, use_errno=True)
                    if libc.setns(ns.fileno(), _CLONE_NEWNET) != 0:  # this thread only; it ends after the call
                        raise OSError(ctypes.get_errno(), f"setns into {self.namespace}")
                outcome.append((True, function(*args, **kwargs)))
            except BaseException as exc:  # handed to the caller
                outcome.append((False, exc))

        thread = threading.Thread(target=enter_and_call, name=f"netns {self.namespace}")
        thread.start()
        thread.join()
        ok, value = outcome[0]
        if not ok:
            raise value
        return value


class TwoHosts:
    """Namespaces ``a`` and ``b`` joined by a veth pair (``with TwoHosts() as hosts: hosts.a.spawn(...)``)."""

    def __init__(self, subnet: str = "10.99.0", prefix_length: int = 24, tag: str = "qs") -> None:
        token = f"{os.getpid() % 100000}{secrets.token_hex(2)}"
        self.a = Host(f"{tag}-{token}-a", f"{subnet}.1")
        self.b = Host(f"{tag}-{token}-b", f"{subnet}.2")
        self.prefix_length = prefix_length
        self._veth = (f"{tag}{token}a"[:15], f"{tag}{token}b"[:15])  # interface names: 15 characters at most
        self._made: list[str] = []

    def __enter__(self) -> TwoHosts:
        try:
            self.open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        for host in (self.a, self.b):
            _ip("netns", "add", host.namespace)
            self._made.append(host.namespace)
        _ip("link", "add", self._veth[0], "type", "veth", "peer", "name", self._veth[1])
        for host, veth in zip((self.a, self.b), self._veth):
            _ip("link", "set", veth, "netns", host.namespace)
            _ip("-n", host.namespace, "addr", "add", f"{host.address}/{self.prefix_length}", "dev", veth)
            _ip("-n", host.namespace, "link", "set", veth, "up")
            _ip("-n", host.namespace, "link", "set", "lo", "up")

    def close(self) -> None:
        """Delete the namespaces (their processes must have ended) and any end of the pair left outside."""
        errors = []
        for name in reversed(self._made):
            try:
                _ip("netns", "del", name)
            except (OSError, subprocess.TimeoutExpired) as exc:
                errors.append(str(exc))
        self._made.clear()
        for veth in self._veth:  # only if set-up stopped before moving it into its namespace
            if os.path.exists(f"/sys/class/net/{veth}"):
                subprocess.run(["ip", "link", "del", veth], capture_output=True, timeout=_IP_TIMEOUT_S)
        if errors:
            raise OSError("; ".join(errors))

    def exists(self) -> bool:
        """Whether either namespace is still there (after :meth:`close`: False)."""
        return any(os.path.exists(f"/run/netns/{h.namespace}") for h in (self.a, self.b))


def kill_group(process: subprocess.Popen, sig: int = signal.SIGKILL, wait_s: float = 5.0) -> None:
    """Signal ``process``'s whole process group (it was started in its own) and reap it."""
    try:
        os.killpg(process.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass
    try:
        process.wait(wait_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait(wait_s)
