"""The autopilot's UDP links: sockets on 127.0.0.1, a receiver thread, MAVLink 2 framing.

Like PX4 SITL, an ``udpout`` endpoint sends from the autopilot's own (ephemeral) port to a ground
station's port (14550) or an API's (14540 + instance) and answers whoever replies; an ``udpin``
endpoint listens on a port and answers whoever sends to it. Every outgoing message goes to every
known peer of every link (MAVLink messages carry their targets).

The receiver thread only reads datagrams into a bounded queue (the oldest dropped and counted when
full) and wakes the loop; the control thread parses them when it takes messages
(:meth:`UdpLinks.take`, with pymavlink, one parser per sender address so interleaved senders never
mix their bytes), within the time it gives to input, so a flood costs the loop a bounded share of
each tick. Frames that fail their CRC, their signature or do not parse are counted and dropped.
"""

from __future__ import annotations

import collections
import logging
import select
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink.signing import SigningState, Verdict

log = logging.getLogger("fcu.mavlink")

LOOPBACK = "127.0.0.1"
_LOOPBACK_NAMES = {"127.0.0.1", "localhost"}
MAX_PEERS_PER_LINK = 8  # peers answered per link (the most recent senders)
MAX_DATAGRAM = 65535


class LinkError(ValueError):
    """An endpoint that cannot be used (not loopback, bad port, malformed URL)."""


@dataclass(frozen=True)
class Endpoint:
    """``udpin:127.0.0.1:PORT`` (listen there) or ``udpout:127.0.0.1:PORT`` (send there from our own port)."""

    mode: str
    port: int
    host: str = LOOPBACK

    def url(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_endpoint(url: str) -> Endpoint:
    """``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` (also ``udpin://HOST:PORT``); HOST must be loopback."""
    text = url.strip().replace("://", ":")
    parts = text.split(":")
    if len(parts) != 3 or parts[0] not in ("udpin", "udpout"):
        raise LinkError(f"MAVLink endpoint {url!r}: expected udpin:127.0.0.1:PORT or udpout:127.0.0.1:PORT")
    mode, host, port_text = parts
    if host not in _LOOPBACK_NAMES:
        raise LinkError(f"MAVLink endpoint {url!r}: only 127.0.0.1 is allowed (loopback only)")
    try:
        port = int(port_text)
    except ValueError:
        raise LinkError(f"MAVLink endpoint {url!r}: port {port_text!r} is not a number") from None
    if not 1 <= port <= 65535:
        raise LinkError(f"MAVLink endpoint {url!r}: port {port} outside 1..65535")
    return Endpoint(mode, port)


class Received(NamedTuple):
    link: int  # index of the link it came in on
    message: Any  # a pymavlink message


@dataclass
class LinkStats:
    received: int = 0
    bad_frames: int = 0  # CRC errors and unparsable bytes
    dropped: int = 0  # queue full (flood): the oldest went
    rejected_unsigned: int = 0  # signing on: unsigned (but HEARTBEAT, RADIO_STATUS), badly signed, replayed
    sent: int = 0
    send_errors: int = 0


class _Link:
    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        if endpoint.mode == "udpin":
            self.sock.bind((LOOPBACK, endpoint.port))
            self.peers: list[tuple[str, int]] = []
        else:
            self.sock.bind((LOOPBACK, 0))
            self.peers = [(LOOPBACK, endpoint.port)]
        self.parsers: dict[tuple[str, int], mavlink.MAVLink] = {}

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def heard_from(self, address: tuple[str, int]) -> None:
        if address in self.peers:
            return
        self.peers.append(address)
        if len(self.peers) > MAX_PEERS_PER_LINK:
            keep_target = self.endpoint.mode == "udpout"
            del self.peers[1 if keep_target else 0]


def pack_next(message: Any, encoder: mavlink.MAVLink) -> bytes:
    """``message`` as a frame from ``encoder``'s system and component, with its next sequence number.

    ``message.pack`` reads the sequence number but only ``MAVLink.send`` advances it: a ground station counts
    lost packets from the gaps (QGroundControl's and MAVProxy's link-loss figures), so every frame takes the next.
    """
    frame = message.pack(encoder)
    encoder.seq = (encoder.seq + 1) % 256
    return frame


class UdpLinks:
    """All MAVLink endpoints of one autopilot, sending as (``system_id``, ``component_id``)."""

    def __init__(self, endpoints: list[Endpoint], system_id: int, component_id: int = 1,
                 queue_capacity: int = 4096) -> None:
        self.on_receive: Callable[[], None] = lambda: None  # called (rx thread) after messages were queued
        self.signing: SigningState | None = None  # see set_signing
        self.system_id = system_id
        self.component_id = component_id
        self.stats = LinkStats()
        self._links = [_Link(e) for e in endpoints]
        self._encoder = mavlink.MAVLink(None, system_id, component_id)
        # datagrams as received (receiver thread), and messages parsed from them (control thread)
        self._datagrams: collections.deque[tuple[int, bytes, tuple[str, int]]] = collections.deque(maxlen=queue_capacity)
        self._parsed: collections.deque[Received] = collections.deque()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive_loop, name="mavlink-rx", daemon=True)

    def start(self, receiver: SharedReceiver | None = None) -> None:
        """Start receiving: on a thread of its own, or on ``receiver``'s (one thread for the links of every
        autopilot of a process)."""
        if receiver is None:
            self._thread.start()
        else:
            receiver.add(self)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)
        for link in self._links:
            link.sock.close()

    @property
    def closed(self) -> bool:
        return self._stop.is_set()

    def describe(self) -> str:
        return " ".join(f"{link.endpoint.url()}(from :{link.local_port})" for link in self._links)

    def set_signing(self, state: SigningState | None, send_timestamp: int = 0) -> None:
        """Sign everything sent from now on and accept only what :mod:`fcu.mavlink.signing` accepts; None:
        signing off. ``send_timestamp`` starts our own timestamps (never below the newest known)."""
        with self._send_lock:
            signing = self._encoder.signing
            if state is None:
                signing.secret_key, signing.sign_outgoing = None, False
            else:
                signing.secret_key, signing.sign_outgoing = state.key, True
                signing.timestamp = max(signing.timestamp, state.timestamp, send_timestamp)
            self.signing = state

    def newest_signing_timestamp(self) -> int:
        """The newest timestamp seen or sent (what must survive a restart so old frames cannot be replayed)."""
        state = self.signing
        return max(self._encoder.signing.timestamp, state.timestamp if state is not None else 0)

    # ---- sending (control thread) -------------------------------------------------------------

    @property
    def has_peers(self) -> bool:
        """Anybody to send to (an udpout target, or somebody heard on an udpin port)."""
        for link in self._links:  # a loop, not any() over a generator: every send and tick asks
            if link.peers:
                return True
        return False

    def send(self, message: Any) -> None:
        """Pack once (next sequence number) and send to every peer of every link."""
        if not self.has_peers:  # nobody to tell (yet): skip the packing
            return
        with self._send_lock:
            frame = pack_next(message, self._encoder)
            for link in self._links:
                for peer in link.peers:
                    try:
                        link.sock.sendto(frame, peer)
                        self.stats.sent += 1
                    except OSError:  # a peer that went away (ICMP unreachable) or a full buffer
                        self.stats.send_errors += 1

    # ---- receiving -----------------------------------------------------------------------------

    def take(self) -> Received | None:
        """The oldest received message, or None. Parsing happens here, on the caller's (control) thread and
        within its budget: the receiver thread only queues datagrams, so a flood costs the loop no more
        than the budget it gives to input (the queue drops the oldest datagrams, counted)."""
        while not self._parsed:
            try:
                index, data, address = self._datagrams.popleft()
            except IndexError:
                return None
            self._parse(index, data, address)
        return self._parsed.popleft()

    def pending(self) -> int:
        return len(self._datagrams) + len(self._parsed)

    def _receive_loop(self) -> None:
        socks = {link.sock: i for i, link in enumerate(self._links)}
        while not self._stop.is_set():
            try:
                readable, _, _ = select.select(list(socks), [], [], 0.2)
            except (OSError, ValueError):  # closed under us at shutdown
                return
            for sock in readable:
                self._read(socks[sock])

    def _read(self, index: int) -> None:
        """Queue every datagram waiting on link ``index`` (receiver thread), then wake the loop."""
        sock, datagrams = self._links[index].sock, self._datagrams
        while True:
            try:
                data, address = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable from a peer that left, or closed at shutdown
                break
            if len(datagrams) == datagrams.maxlen:
                self.stats.dropped += 1
            datagrams.append((index, data, address))
        self.on_receive()

    def _parse(self, index: int, data: bytes, address: tuple[str, int]) -> None:
        link = self._links[index]
        parser = link.parsers.get(address)
        if parser is None:
            if len(link.parsers) >= 64:  # do not let spoofed source ports grow this without bound
                link.parsers.clear()
            parser = link.parsers[address] = mavlink.MAVLink(None, self.system_id, self.component_id)
            parser.robust_parsing = True
        try:
            messages = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed payloads despite robust parsing
            self.stats.bad_frames += 1
            parser.buf = bytearray()
            parser.buf_index = 0
            return
        good = False
        signing = self.signing
        for message in messages:
            if message.get_type() == "BAD_DATA":
                self.stats.bad_frames += 1
                continue
            if signing is not None and signing.check(message.get_msgbuf(), message.get_msgId(),
                                                     message.get_srcSystem(), message.get_srcComponent()) \
                    not in (Verdict.ACCEPTED, Verdict.UNSIGNED_ALLOWED):
                self.stats.rejected_unsigned += 1
                continue
            good = True
            self.stats.received += 1
            self._parsed.append(Received(index, message))
        if good:
            link.heard_from(address)


class SharedReceiver:
    """One receiver thread for the links of several autopilots (a process serving several vehicles): it
    selects on every socket and queues what arrives on the links it belongs to, as each link's own thread
    would."""

    def __init__(self) -> None:
        self._sockets: dict[socket.socket, tuple[UdpLinks, int]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-rx", daemon=True)

    def add(self, links: UdpLinks) -> None:
        with self._lock:
            for index, link in enumerate(links._links):
                self._sockets[link.sock] = (links, index)
        if not self._thread.is_alive():
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                owners = {s: o for s, o in self._sockets.items() if not o[0].closed}
            try:
                readable, _, _ = select.select(list(owners), [], [], 0.2)
            except (OSError, ValueError):  # a socket closed under us at shutdown: look again
                if self._stop.wait(0.01):
                    return
                continue
            for sock in readable:
                links, index = owners[sock]
                if not links.closed:
                    links._read(index)
