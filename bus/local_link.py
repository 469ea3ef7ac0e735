"""The local lockstep link: a vehicle and its autopilot on one host hand each tick over a unix socket.

In lockstep every tick is a round trip (the state out, the rotor command back). Between two processes of one
host a zenoh round trip costs 65-100 us wall and ~75 us CPU of the pair; a seqpacket unix socket 11-16 us and
~13 us (``python -m gcs_tools bench-handover``, docs/field-notes.md). This module is that socket and nothing
of the nodes: bytes in, bytes out, with a timeout, a wake-up and the peer's loss.

- The vehicle's side is a :class:`LocalLinkServer`: an ``AF_UNIX`` ``SOCK_SEQPACKET`` socket bound in the
  abstract namespace (``\\0quadsitl/<name>``: no file, gone with its process, and nothing listens on a network
  address), one autopilot connected at a time (a new one replaces the old).
- The autopilot's side is a :class:`LocalLinkClient`.
- Discovery stays on zenoh: the vehicle answers a query on its key with an :func:`offer` (the name, and the
  host's boot id and network namespace, so an autopilot on another host or namespace never tries), the
  autopilot reads it with :func:`reachable_name`. :func:`announce` and :func:`discover` are the two zenoh ends.

Each message is one sample of bus/wire.py (a seqpacket keeps the boundaries; a longer one is cut at
:data:`MAX_MESSAGE_BYTES` and then rejected by the decoder). A closed or broken peer raises :class:`LinkLostError`;
the caller goes back to zenoh. :meth:`close` (from any thread) ends a blocked :meth:`recv` at once, and
:meth:`wake` ends it without closing, within :data:`WAKE_SLICE_S` (it returns None, as at a timeout);
:meth:`drop` closes the socket itself (the reading thread's: an endpoint holds no other descriptor).

A read first spins (non-blocking reads) for up to :data:`SPIN_MAX_S` before it blocks: with the two processes
on two cores the answer then comes without a wake-up of a sleeping core (tens of microseconds on a VM), and the
vehicle steps while the autopilot reports. Spinning stops while most spins miss (:class:`SpinBudget`: an
oversubscribed machine, a peer that is busy for long) and is tried again now and then. A process that may run
on one core only never spins (the peer could not run meanwhile): :func:`default_spin_s`.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import select
import socket
import struct
import time
from pathlib import Path

ABSTRACT_PREFIX = "quadsitl/"
MAX_MESSAGE_BYTES = 4096  # the largest sample of bus/wire.py is 104 B of body plus 16 of header
WAKE_SLICE_S = 0.005  # a blocked read looks at a wake (and its deadline) this often [s]
_SLICE_TIMEVAL = struct.pack("@ll", 0, round(WAKE_SLICE_S * 1e6))  # struct timeval for SO_RCVTIMEO
_DONTWAIT = socket.MSG_DONTWAIT
SPIN_MAX_S = 200e-6  # longest spin of a read before it blocks: a lockstep answer takes ~60-90 us of the peer's CPU
SPIN_AVERAGE_WEIGHT = 0.1  # of the latest spin in the moving share of misses
SPIN_STOP_SHARE = 0.5  # spinning stops when more than this share of spins miss
SPIN_PROBE_EVERY = 256  # reads without a spin before spinning is tried again
SPIN_ENV = "QUADSITL_LINK_SPIN_US"  # the longest spin [us]; 0: never spin


class LinkLostError(ConnectionError):
    """The peer closed the link or it broke (the other process ended or restarted)."""


def _host_identity() -> dict:
    """Where an abstract unix socket is reachable: this boot of this host, this network namespace."""
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        boot = ""
    try:
        netns = os.stat("/proc/self/ns/net").st_ino
    except OSError:
        netns = 0
    return {"boot_id": boot, "netns": netns}


def offer(name: str) -> bytes:
    """The vehicle's answer to a discovery query: its link's name and where it is reachable."""
    return json.dumps({"name": name, **_host_identity()}).encode()


def reachable_name(payload: bytes) -> str | None:
    """The link's name from an :func:`offer`, or None if it is on another host or network namespace;
    ValueError if it is no offer."""
    try:
        data = json.loads(payload)
        name, boot, netns = data["name"], data["boot_id"], data["netns"]
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"not a local link offer: {payload[:60]!r}") from exc
    if not isinstance(name, str) or not name or "\0" in name:
        raise ValueError(f"not a local link name: {name!r}")
    here = _host_identity()
    if not boot or boot != here["boot_id"] or netns != here["netns"]:
        return None
    return name


def default_spin_s() -> float:
    """The longest spin of this process's reads: :data:`SPIN_ENV` if set, else :data:`SPIN_MAX_S` where the
    process may run on two cores or more, else none (pinned to one core, as ``--cpu`` pins it)."""
    configured = os.environ.get(SPIN_ENV)
    if configured is not None:
        try:
            return max(float(configured), 0.0) * 1e-6
        except ValueError:
            raise ValueError(f"{SPIN_ENV}={configured!r}: a number of microseconds, 0 to never spin") from None
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return SPIN_MAX_S if cores >= 2 else 0.0


class SpinBudget:
    """How long the next read spins before it blocks [s]: the whole budget, or none while most spins miss.

    A spin misses when no message came within it (the read then blocks). The share of misses is a moving average
    over about the last ten spins: above a half, spinning stops (an oversubscribed machine, the peer on this core
    or busy for long). After SPIN_PROBE_EVERY reads without it, spinning is tried again. A miss now and then (a
    slow tick, the position-rate work) changes nothing: each one costs at most the budget."""

    __slots__ = ("max_s", "budget_s", "miss_share", "_reads_without")

    def __init__(self, max_s: float) -> None:
        self.max_s = max_s
        self.budget_s = max_s
        self.miss_share = 0.0  # moving average of the spins that missed
        self._reads_without = 0  # reads since spinning stopped

    def found(self) -> None:
        """A message came while spinning."""
        self.miss_share *= 1.0 - SPIN_AVERAGE_WEIGHT

    def missed(self) -> None:
        """The spin ended without a message."""
        self.miss_share += SPIN_AVERAGE_WEIGHT * (1.0 - self.miss_share)
        if self.miss_share > SPIN_STOP_SHARE:
            self.budget_s = 0.0
            self._reads_without = 0

    def not_spun(self) -> None:
        """A read that blocked without a spin (spinning stopped): after SPIN_PROBE_EVERY of them, tried again
        afresh (seven misses in a row stop it again)."""
        self._reads_without += 1
        if self._reads_without >= SPIN_PROBE_EVERY and self.max_s > 0.0:
            self.budget_s = self.max_s
            self.miss_share = 0.0


def _address(name: str) -> str:
    return "\0" + ABSTRACT_PREFIX + name


class _Endpoint:
    """One side of a connected link: send, receive with a timeout, wake, close.

    The socket blocks on receive, at most :data:`WAKE_SLICE_S` at a time (``SO_RCVTIMEO``), and never on send
    (``MSG_DONTWAIT``): a lockstep tick's read is then one system call, not a poll and a read (measured in a
    ping-pong of two processes on one core, a socketpair, 20,000 rounds: 25 us a round against 32, 5.3 us CPU a
    side against 6.8 at load 1.7;
    ``bench loop --lockstep-only`` shows it in the tick). :meth:`close` ends a blocked read
    at once (the shutdown wakes it); :meth:`wake` within a slice (a flag looked at between slices, no eventfd)."""

    def __init__(self, spin_s: float | None = None) -> None:
        """``spin_s``: the longest spin of a read before it blocks (None: :func:`default_spin_s`; 0: never)."""
        self._sock: socket.socket | None = None
        self._poll = select.poll()  # the socket alone: for a wait shorter than a slice
        self._closed = False
        self._woken = False
        self.spin = SpinBudget(default_spin_s() if spin_s is None else spin_s)
        self.dropped = 0  # messages not sent: the peer's buffer was full (it does not read)
        self.spun_reads = 0  # reads answered while spinning
        self.spin_misses = 0  # spins that ended without a message (the read then blocked)

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def _attach(self, sock: socket.socket) -> None:
        self._detach()
        sock.setblocking(True)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _SLICE_TIMEVAL)
        self._sock = sock
        self._poll.register(sock.fileno(), select.POLLIN)

    def _detach(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                self._poll.unregister(sock.fileno())
            except (KeyError, ValueError):
                pass
            sock.close()

    def drop(self) -> None:
        """Close the current connection (the peer sees it closed); from the thread that reads, not while a read is
        blocked in another (:meth:`close` is for that)."""
        self._detach()

    def _lost(self, why: str) -> LinkLostError:
        self._detach()
        return LinkLostError(why)

    def send(self, payload: bytes) -> None:
        """Send one message (never blocks: if the peer's buffer is full it is dropped and counted)."""
        sock = self._sock
        if sock is None:
            raise LinkLostError("not connected")
        try:
            sock.send(payload, _DONTWAIT)
        except BlockingIOError:
            self.dropped += 1
        except OSError as exc:
            raise self._lost(f"send: {exc.strerror or exc}") from None

    def try_recv(self) -> bytes | None:
        """A waiting message, or None; LinkLostError if the peer is gone."""
        sock = self._sock
        if sock is None:
            raise LinkLostError("not connected")
        return self._read(sock, _DONTWAIT)

    def _read(self, sock: socket.socket, flags: int) -> bytes | None:
        """One read: the message, or None if none came (at once with MSG_DONTWAIT, else within a slice) or our
        own :meth:`close` ended it; LinkLostError if the peer is gone."""
        try:
            data = sock.recv(MAX_MESSAGE_BYTES, flags)
        except BlockingIOError:
            return None
        except OSError as exc:
            if self._closed:
                return None
            raise self._lost(f"receive: {exc.strerror or exc}") from None
        if not data:
            if self._closed:  # our shutdown ended the read
                return None
            raise self._lost("closed by the peer")
        return data

    def recv(self, timeout_s: float) -> bytes | None:
        """The next message, or None after ``timeout_s`` (up to a slice later) or a :meth:`wake` / :meth:`close`;
        LinkLostError if the peer is gone. (The hot path of a lockstep tick, once each way: one blocking read.)"""
        sock = self._sock
        if self._closed:
            return None
        if sock is None:
            raise LinkLostError("not connected")
        if self._woken:  # a wake is for this read only: what is there, no wait
            self._woken = False
            return self._read(sock, _DONTWAIT)
        if timeout_s < WAKE_SLICE_S:  # shorter than a slice: a poll of the socket alone, then a read
            if timeout_s > 0:
                self._poll.poll(math.ceil(timeout_s * 1000.0))
            return self._read(sock, _DONTWAIT)
        spin = self.spin
        if spin.budget_s > 0.0:
            data = self._spin(sock, min(spin.budget_s, timeout_s))
            if data is not None:
                return data
        else:
            spin.not_spun()
        data = self._read(sock, 0)
        if data is not None or self._closed:
            return data
        deadline = time.monotonic() + timeout_s - WAKE_SLICE_S  # a slice has passed
        while True:
            if self._closed:
                return None
            if self._woken:
                self._woken = False
                return None
            if time.monotonic() >= deadline:
                return None
            data = self._read(sock, 0)
            if data is not None:
                return data

    def _spin(self, sock: socket.socket, spin_s: float) -> bytes | None:
        """Non-blocking reads for up to ``spin_s``: the message, or None (the budget told how it went)."""
        read, clock = self._read, time.perf_counter
        data = read(sock, _DONTWAIT)
        if data is not None:
            return data  # it was there: nothing learnt about spinning
        end = clock() + spin_s
        while not (self._closed or self._woken):  # a wake or a close ends the spin: no miss (nothing was late)
            data = read(sock, _DONTWAIT)
            if data is not None:
                self.spin.found()
                self.spun_reads += 1
                return data
            if clock() >= end:
                self.spin.missed()
                self.spin_misses += 1
                return None
        return None

    def spin_figures(self) -> dict:
        return {"spin_max_us": 1e6 * self.spin.max_s, "spun_reads": self.spun_reads, "spin_misses": self.spin_misses}

    def wake(self) -> None:
        """End a blocked :meth:`recv` (it returns None) within a slice; one not yet begun returns at once."""
        self._woken = True

    def close(self) -> None:
        """The peer sees the link closed; a blocked :meth:`recv` returns None at once (any thread)."""
        self._closed = True
        sock = self._sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


class LocalLinkServer(_Endpoint):
    """The vehicle's side: listens on ``\\0quadsitl/<name>``, one autopilot connected at a time."""

    def __init__(self, name: str | None = None, spin_s: float | None = None) -> None:
        super().__init__(spin_s)
        self.name = name or f"{os.getpid()}-{secrets.token_hex(4)}"
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_NONBLOCK | socket.SOCK_CLOEXEC)
        try:
            self._listener.bind(_address(self.name))
            self._listener.listen(1)
        except OSError:
            self._listener.close()
            raise

    def accept(self, timeout_s: float = 0.0) -> bool:
        """Take a waiting connection (replacing the current one); True if one was taken."""
        if self._closed:
            return False
        if timeout_s > 0 and not select.select([self._listener], [], [], timeout_s)[0]:
            return False
        try:
            sock, _ = self._listener.accept()
        except (BlockingIOError, OSError):
            return False
        self._attach(sock)
        return True

    def close(self) -> None:
        super().close()
        self._listener.close()


class LocalLinkClient(_Endpoint):
    """The autopilot's side: connected to a vehicle's :class:`LocalLinkServer` by its name."""

    def __init__(self, name: str, sock: socket.socket, spin_s: float | None = None) -> None:
        super().__init__(spin_s)
        self.name = name
        self._attach(sock)

    @classmethod
    def connect(cls, name: str, timeout_s: float = 1.0, spin_s: float | None = None) -> LocalLinkClient:
        """Connect to the vehicle's link ``name``; OSError if it is not there (another host, or gone)."""
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_CLOEXEC)
        sock.settimeout(timeout_s)
        try:
            sock.connect(_address(name))
        except OSError:
            sock.close()
            raise
        return cls(name, sock, spin_s)


# ---- discovery over zenoh -------------------------------------------------------------------------

def announce(session, key: str, server: LocalLinkServer, on_query=None):
    """Answer discovery queries on ``key`` with ``server``'s :func:`offer` (and call ``on_query()``: an
    autopilot is about to connect); the queryable (undeclare to stop)."""
    payload = offer(server.name)

    def answer(query) -> None:
        if on_query is not None:
            on_query()
        try:
            query.reply(key, payload)
        except Exception:  # the session is closing: nobody waits for it
            pass

    return session.declare_queryable(key, answer)


def discover(session, key: str, timeout_s: float = 0.5) -> bytes | None:
    """The first answer to a query on ``key`` (a vehicle's :func:`offer`), or None if none came in
    ``timeout_s`` (no vehicle offers one: an older vehicle, or a real-time one)."""
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
    return None
