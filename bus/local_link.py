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

Where both sides spin and the compiled rings (``bus._cring``, bus/_cring.c) are built, the messages themselves go
through shared memory: two one-way rings in a memfd the vehicle makes and hands over the socket at connection
(``SCM_RIGHTS``: no file, gone with both processes). A send is then a copy into the ring, no system call, and a
spinning read sees it in well under a microsecond; the socket stays the connection (the peer's loss is its end of
file), the blocked read's wait (a one-byte doorbell, rung only while the reader sleeps) and the handshake. At
connection the autopilot says whether it can use rings (:data:`HELLO`), the vehicle answers with the rings or
with the socket alone; ``QUADSITL_LINK_RING=0`` keeps a process to the socket. Measured: docs/field-notes.md,
"The local link's shared-memory rings (issue 15, session 8)".
"""

from __future__ import annotations

import json
import math
import mmap
import os
import secrets
import select
import socket
import struct
import time
from pathlib import Path

from quadrotor.compiled import load_extension

_cring = load_extension("bus._cring")  # None: not built, or QUADSITL_PURE_PYTHON set (the socket alone)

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
RING_ENV = "QUADSITL_LINK_RING"  # 0: the messages go on the socket even where rings could carry them
HELLO = b"quadsitl-link/1 hello"  # the autopilot's first message, with b" rings" where it can use them
ANSWER_RINGS = b"quadsitl-link/1 rings"  # the vehicle's answer, with the memfd of the rings
ANSWER_SOCKET = b"quadsitl-link/1 socket"  # the vehicle's answer: the messages go on the socket
HELLO_WAIT_S = 0.1  # the vehicle waits this long for an accepted autopilot's hello (it sends it right after connect)
DOORBELL = b"\x00"  # on the socket: a message is in the ring (a wire sample is never one byte long)
RING_STRIDE = 36864  # bytes from one ring to the next in the memfd (its _cring.RING_BYTES rounded up to pages)
RINGS_BYTES = 2 * RING_STRIDE  # vehicle -> autopilot at 0, autopilot -> vehicle at RING_STRIDE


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


def rings_available(spin_s: float) -> bool:
    """This process can carry the link's messages in shared-memory rings: they are built, not switched off
    (:data:`RING_ENV`), and its reads spin (a ring read that never spins is a doorbell on the socket each time:
    the socket alone is as fast)."""
    return (_cring is not None and spin_s > 0.0 and hasattr(os, "memfd_create")
            and os.environ.get(RING_ENV, "1") not in ("0", ""))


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
    at once (the shutdown wakes it); :meth:`wake` within a slice (a flag looked at between slices, no eventfd).

    With rings (:meth:`_attach` given the memfd's map) a message is posted to the outgoing ring and read from the
    incoming one; the socket then carries only doorbells, and the messages one side sent there before the rings
    were known to it (the autopilot's busy signal may send one before the vehicle's answer is read)."""

    def __init__(self, spin_s: float | None = None) -> None:
        """``spin_s``: the longest spin of a read before it blocks (None: :func:`default_spin_s`; 0: never)."""
        self._sock: socket.socket | None = None
        self._poll = select.poll()  # the socket alone: for a wait shorter than a slice
        self._closed = False
        self._woken = False
        self._stop = bytearray(1)  # set by wake and close: ends a spin in the rings (read there without the GIL)
        self.spin = SpinBudget(default_spin_s() if spin_s is None else spin_s)
        self._rings: mmap.mmap | None = None
        self._ring_in = self._ring_out = 0  # their offsets in the map
        self.ring_connections = 0  # connections whose messages went through the rings (figures: kept after a close)
        self.dropped = 0  # messages not sent: the peer's buffer was full (it does not read)
        self.spun_reads = 0  # reads answered while spinning
        self.spin_misses = 0  # spins that ended without a message (the read then blocked)

    @property
    def connected(self) -> bool:
        return self._sock is not None

    @property
    def rings(self) -> bool:
        """The messages go through the shared-memory rings (else on the socket)."""
        return self._rings is not None

    def _attach(self, sock: socket.socket, rings: mmap.mmap | None = None, ring_in: int = 0, ring_out: int = 0) -> None:
        self._detach()
        sock.setblocking(True)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _SLICE_TIMEVAL)
        self._sock = sock
        self._poll.register(sock.fileno(), select.POLLIN)
        self._use_rings(rings, ring_in, ring_out)

    def _use_rings(self, rings: mmap.mmap | None, ring_in: int, ring_out: int) -> None:
        self._ring_in, self._ring_out = ring_in, ring_out
        self._rings = rings
        self.ring_connections += rings is not None

    def _detach(self) -> None:
        sock, self._sock = self._sock, None
        self._rings = None  # unmapped once no spin holds it (a spin in another thread may still)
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
        """Send one message (never blocks: if the peer's buffer or ring is full it is dropped and counted)."""
        sock = self._sock
        if sock is None:
            raise LinkLostError("not connected")
        rings = self._rings
        if rings is not None:  # posted with the GIL held: the process's threads post one at a time
            # cut as the socket's reader cuts it, for the decoder to reject
            posted = _cring.post(rings, self._ring_out, payload[:MAX_MESSAGE_BYTES])
            if posted < 0:
                self.dropped += 1
            elif posted:
                self._send_on_socket(sock, DOORBELL)  # the reader sleeps on the socket
            return
        self._send_on_socket(sock, payload)

    def _send_on_socket(self, sock: socket.socket, payload: bytes) -> None:
        try:
            sock.send(payload, _DONTWAIT)
        except BlockingIOError:
            if payload is not DOORBELL:  # a doorbell that finds the buffer full: the reader has one to wake it
                self.dropped += 1
        except OSError as exc:
            raise self._lost(f"send: {exc.strerror or exc}") from None

    def try_recv(self) -> bytes | None:
        """A waiting message, or None; LinkLostError if the peer is gone."""
        sock = self._sock
        if sock is None:
            raise LinkLostError("not connected")
        if self._rings is None:
            return self._read(sock, _DONTWAIT)
        while True:  # the ring, then the socket: the peer's end, a doorbell (look again), a message sent there
            data = self._take()  # before the rings
            if data is not None:
                return data
            data = self._read(sock, _DONTWAIT)
            if data != DOORBELL:
                return data

    def _take(self) -> bytes | None:
        try:
            return _cring.take(self._rings, self._ring_in)
        except ValueError as exc:
            raise self._lost(str(exc)) from None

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
        if self._rings is not None:
            return self._recv_rings(sock, timeout_s)
        if self._woken:  # a wake is for this read only: what is there, no wait
            self._unwake()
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
                self._unwake()
                return None
            if time.monotonic() >= deadline:
                return None
            data = self._read(sock, 0)
            if data is not None:
                return data

    def _recv_rings(self, sock: socket.socket, timeout_s: float) -> bytes | None:
        """:meth:`recv` with rings: the incoming ring, spun on; then asleep on the socket until a doorbell (or a
        message sent there, or the peer's end), the ring looked at again after each slice."""
        data = self._take()
        if self._woken:  # a wake is for this read only: what is there, no wait
            self._unwake()
            return data
        if data is not None or timeout_s <= 0.0:
            return data
        spin = self.spin
        if spin.budget_s > 0.0:
            try:
                data = _cring.spin(self._rings, self._ring_in, self._stop, min(spin.budget_s, timeout_s))
            except ValueError as exc:
                raise self._lost(str(exc)) from None
            if data is not None:
                spin.found()
                self.spun_reads += 1
                return data
            if not self._stop[0]:  # a wake or a close ended it: no miss (nothing was late)
                spin.missed()
                self.spin_misses += 1
        else:
            spin.not_spun()
        deadline = time.monotonic() + timeout_s
        while True:
            if self._closed:
                return None
            if self._woken:
                self._unwake()
                return self._take()
            rings = self._rings
            if rings is None:  # lost meanwhile (a ring found corrupt)
                raise LinkLostError("not connected")
            try:
                data = _cring.sleep(rings, self._ring_in)  # a message that came meanwhile; else a doorbell is rung
            except ValueError as exc:
                raise self._lost(str(exc)) from None
            if data is not None:
                return data
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                _cring.awake(rings, self._ring_in)
                return None
            try:
                if remaining < WAKE_SLICE_S:
                    self._poll.poll(math.ceil(remaining * 1000.0))
                    got = self._read(sock, _DONTWAIT)
                else:
                    got = self._read(sock, 0)
            finally:
                _cring.awake(rings, self._ring_in)
            if got is not None and got != DOORBELL:
                return got  # sent on the socket before the peer knew the rings
            data = self._take()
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
        return {"spin_max_us": 1e6 * self.spin.max_s, "spun_reads": self.spun_reads, "spin_misses": self.spin_misses,
                "ring_connections": self.ring_connections}

    def wake(self) -> None:
        """End a blocked :meth:`recv` (it returns None) within a slice; one not yet begun returns at once."""
        self._stop[0] = 1  # first: a spin that sees it and not the wake counts no miss
        self._woken = True

    def _unwake(self) -> None:
        self._woken = False
        if not self._closed:
            self._stop[0] = 0

    def close(self) -> None:
        """The peer sees the link closed; a blocked :meth:`recv` returns None at once (any thread)."""
        self._closed = True
        self._stop[0] = 1
        sock = self._sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


def _new_rings() -> tuple[mmap.mmap, int]:
    """The two rings in a fresh memfd (zeroed: both empty, nobody asleep): the map and the descriptor."""
    fd = os.memfd_create("quadsitl-link", os.MFD_CLOEXEC)
    try:
        os.ftruncate(fd, RINGS_BYTES)
        return mmap.mmap(fd, RINGS_BYTES), fd
    except OSError:
        os.close(fd)
        raise


class LocalLinkServer(_Endpoint):
    """The vehicle's side: listens on ``\\0quadsitl/<name>``, one autopilot connected at a time."""

    def __init__(self, name: str | None = None, spin_s: float | None = None) -> None:
        super().__init__(spin_s)
        self.name = name or f"{os.getpid()}-{secrets.token_hex(4)}"
        self.refused = 0  # connections closed at once: no hello within HELLO_WAIT_S, or not a quadsitl link's
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_NONBLOCK | socket.SOCK_CLOEXEC)
        try:
            self._listener.bind(_address(self.name))
            self._listener.listen(1)
        except OSError:
            self._listener.close()
            raise

    def accept(self, timeout_s: float = 0.0) -> bool:
        """Take a waiting connection (replacing the current one) and answer its hello; True if one was taken."""
        if self._closed:
            return False
        if timeout_s > 0 and not select.select([self._listener], [], [], timeout_s)[0]:
            return False
        try:
            sock, _ = self._listener.accept()
        except (BlockingIOError, OSError):
            return False
        try:
            hello = sock.recv(MAX_MESSAGE_BYTES) if select.select([sock], [], [], HELLO_WAIT_S)[0] else None
            if not hello or not hello.startswith(HELLO):
                self.refused += 1
                sock.close()
                return False
            if hello == HELLO + b" rings" and rings_available(self.spin.max_s):
                rings, fd = _new_rings()
                try:
                    socket.send_fds(sock, [ANSWER_RINGS], [fd])
                finally:
                    os.close(fd)
                self._attach(sock, rings, ring_in=RING_STRIDE, ring_out=0)
            else:
                sock.send(ANSWER_SOCKET)
                self._attach(sock)
        except OSError:
            sock.close()
            return False
        return True

    def close(self) -> None:
        super().close()
        self._listener.close()


class LocalLinkClient(_Endpoint):
    """The autopilot's side: connected to a vehicle's :class:`LocalLinkServer` by its name.

    It says hello at once and reads the vehicle's answer (the rings or the socket) with its first read: the
    vehicle answers when it next looks for a connection, between two of its ticks, and meanwhile it may wait for
    this autopilot's answer on zenoh."""

    def __init__(self, name: str, sock: socket.socket, spin_s: float | None = None) -> None:
        super().__init__(spin_s)
        self.name = name
        self._answered = False  # the vehicle's answer to the hello has been read
        self._attach(sock)

    @classmethod
    def connect(cls, name: str, timeout_s: float = 1.0, spin_s: float | None = None) -> LocalLinkClient:
        """Connect to the vehicle's link ``name`` and say hello; OSError if it is not there (another host, or
        gone)."""
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_CLOEXEC)
        sock.settimeout(timeout_s)
        try:
            sock.connect(_address(name))
            client = cls(name, sock, spin_s)
            sock.send(HELLO + (b" rings" if rings_available(client.spin.max_s) else b""), _DONTWAIT)
        except OSError:
            sock.close()
            raise
        return client

    def recv(self, timeout_s: float) -> bytes | None:
        if not self._answered:
            deadline = time.monotonic() + timeout_s
            if not self._read_answer(timeout_s):
                return None
            timeout_s = max(deadline - time.monotonic(), 0.0)
        return super().recv(timeout_s)

    def try_recv(self) -> bytes | None:
        if not self._answered and not self._read_answer(0.0):
            return None
        return super().try_recv()

    def _read_answer(self, timeout_s: float) -> bool:
        """The vehicle's answer to the hello, waited for up to ``timeout_s``: True once read (the rings mapped if it
        sent them); LinkLostError if the peer is gone or sent something else."""
        sock = self._sock
        if sock is None:
            raise LinkLostError("not connected")
        if self._closed or (timeout_s > 0 and not self._poll.poll(math.ceil(timeout_s * 1000.0))):
            return False
        try:
            data, fds, _, _ = socket.recv_fds(sock, MAX_MESSAGE_BYTES, 1, _DONTWAIT)
        except BlockingIOError:
            return False
        except OSError as exc:
            raise self._lost(f"receive: {exc.strerror or exc}") from None
        try:
            if not data:
                raise self._lost("closed by the peer")
            if data == ANSWER_RINGS and len(fds) == 1 and os.fstat(fds[0]).st_size == RINGS_BYTES:
                self._use_rings(mmap.mmap(fds[0], RINGS_BYTES), ring_in=0, ring_out=RING_STRIDE)
            elif data != ANSWER_SOCKET:
                raise self._lost(f"not a quadsitl link's answer: {data[:40]!r}")
        finally:
            for fd in fds:
                os.close(fd)
        self._answered = True
        return True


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
