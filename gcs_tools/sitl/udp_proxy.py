"""A lossy UDP link between a ground station and the autopilot, on 127.0.0.1 only (tests, benchmarks).

::

    client (udpin:127.0.0.1:C)  <-- to_client --  proxy  <-- autopilot (--api-port V, sends to V)
                                -- to_vehicle -->        --> (the address the autopilot sends from)

The autopilot sends to the proxy's ``vehicle_port`` (start it with ``--api-port <vehicle_port>``); the
proxy forwards to the client's port and the client's replies back to wherever the autopilot last sent
from. Each direction has its own :class:`Impairment` (loss, duplication, reordering), drawn from one
seeded ``random.Random`` so a run can be repeated. One thread moves the datagrams; reordered
datagrams wait in a bounded queue (dropped, counted, when it is full). A context manager::

    with UdpProxy(to_client=Impairment(loss=0.2), to_vehicle=Impairment(loss=0.2), seed=1) as proxy:
        ... start the autopilot with --api-port proxy.vehicle_port; connect(proxy.client_url) ...
        print(proxy.stats())

``python -m gcs_tools.sitl.udp_proxy --vehicle-port 14540 --client-port 14541 --loss 0.2`` runs one until Ctrl-C.
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import random
import select
import socket
import sys
import threading
import time
from dataclasses import asdict, dataclass

LOOPBACK = "127.0.0.1"
MAX_DATAGRAM = 65535


@dataclass(frozen=True)
class Impairment:
    """What happens to each datagram of one direction: dropped with probability ``loss``, sent twice with
    ``duplicate``, held back ``reorder_delay_s`` [s] (so later ones overtake it) with ``reorder``."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: tuple[float, float] = (0.002, 0.030)  # uniform in this range

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {getattr(self, name)}")
        low, high = self.reorder_delay_s
        if not 0.0 <= low <= high:
            raise ValueError(f"reorder_delay_s must be (low, high) with 0 <= low <= high, got {self.reorder_delay_s}")


@dataclass
class DirectionStats:
    received: int = 0
    forwarded: int = 0  # datagrams sent on (duplicates included)
    lost: int = 0  # dropped by the loss draw
    duplicated: int = 0
    reordered: int = 0
    queue_dropped: int = 0  # held back but the queue was full
    send_errors: int = 0
    no_peer: int = 0  # towards the autopilot before it was heard from


def _loopback_socket(port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, port))
    sock.setblocking(False)
    return sock


def free_udp_port() -> int:
    """A UDP port of 127.0.0.1 free now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


class UdpProxy:
    """The proxy: ``vehicle_port`` (0: a free one) is where the autopilot sends; ``client_port`` (0: a free
    one) is where the client listens. ``queue_limit`` bounds the held-back datagrams of both directions."""

    def __init__(self, *, client_port: int = 0, vehicle_port: int = 0, to_client: Impairment = Impairment(),
                 to_vehicle: Impairment = Impairment(), seed: int = 0, queue_limit: int = 1024) -> None:
        self.client_port = client_port or free_udp_port()
        self.to_client = to_client
        self.to_vehicle = to_vehicle
        self.queue_limit = queue_limit
        self._rng = random.Random(seed)
        self._vehicle_sock = _loopback_socket(vehicle_port)  # the autopilot sends here
        self._client_sock = _loopback_socket(0)  # we send to the client from here; it answers here
        self.vehicle_port: int = self._vehicle_sock.getsockname()[1]
        self._autopilot_address: tuple[str, int] | None = None
        self._stats = {"to_client": DirectionStats(), "to_vehicle": DirectionStats()}
        self._held: list[tuple[float, int, str, bytes]] = []  # (release time, tie-break, direction, datagram)
        self._order = itertools.count()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-proxy", daemon=True)

    @property
    def client_url(self) -> str:
        """pymavlink URL for the client (it listens where the proxy sends)."""
        return f"udpin:{LOOPBACK}:{self.client_port}"

    def start(self) -> UdpProxy:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self._vehicle_sock.close()
        self._client_sock.close()

    def __enter__(self) -> UdpProxy:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def set_impairments(self, *, to_client: Impairment | None = None, to_vehicle: Impairment | None = None) -> None:
        """Change the impairments while running (e.g. a clean link for a check, then a lossy one again)."""
        with self._lock:
            if to_client is not None:
                self.to_client = to_client
            if to_vehicle is not None:
                self.to_vehicle = to_vehicle

    def reseed(self, seed: int) -> None:
        """Start a new loss / duplication / reordering pattern from ``seed``."""
        with self._lock:
            self._rng.seed(seed)

    def stats(self) -> dict[str, dict[str, int]]:
        """Counters per direction (``to_client``, ``to_vehicle``)."""
        with self._lock:
            return {k: asdict(v) for k, v in self._stats.items()}

    # ---- the thread -------------------------------------------------------------------------------

    def _run(self) -> None:
        socks = [self._vehicle_sock, self._client_sock]
        while not self._stop.is_set():
            timeout = 0.05
            if self._held:
                timeout = min(timeout, max(self._held[0][0] - time.monotonic(), 0.0))
            try:
                readable, _, _ = select.select(socks, [], [], timeout)
            except (OSError, ValueError):
                return
            for sock in readable:
                while True:
                    try:
                        data, address = sock.recvfrom(MAX_DATAGRAM)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:  # ICMP unreachable from a peer that is gone
                        break
                    if sock is self._vehicle_sock:
                        self._autopilot_address = address
                        self._impair("to_client", data)
                    else:
                        self._impair("to_vehicle", data)
            self._release_due()

    def _impair(self, direction: str, data: bytes) -> None:
        with self._lock:
            impairment = self.to_client if direction == "to_client" else self.to_vehicle
            stats = self._stats[direction]
            stats.received += 1
            rng = self._rng
            if rng.random() < impairment.loss:
                stats.lost += 1
                return
            copies = 2 if rng.random() < impairment.duplicate else 1
            stats.duplicated += copies - 1
            for _ in range(copies):
                if rng.random() < impairment.reorder:
                    if len(self._held) >= self.queue_limit:
                        stats.queue_dropped += 1
                        continue
                    stats.reordered += 1
                    delay = rng.uniform(*impairment.reorder_delay_s)
                    heapq.heappush(self._held, (time.monotonic() + delay, next(self._order), direction, data))
                else:
                    self._forward(direction, data)

    def _release_due(self) -> None:
        now = time.monotonic()
        with self._lock:
            while self._held and self._held[0][0] <= now:
                _, _, direction, data = heapq.heappop(self._held)
                self._forward(direction, data)

    def _forward(self, direction: str, data: bytes) -> None:
        stats = self._stats[direction]
        if direction == "to_client":
            target: tuple[str, int] | None = (LOOPBACK, self.client_port)
            sock = self._client_sock
        else:
            target = self._autopilot_address
            sock = self._vehicle_sock
        if target is None:
            stats.no_peer += 1
            return
        try:
            sock.sendto(data, target)
            stats.forwarded += 1
        except OSError:  # the client is not listening yet (ICMP) or a full buffer
            stats.send_errors += 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcs_tools.sitl.udp_proxy", description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle-port", type=int, required=True, help="the autopilot sends here (its --api-port)")
    parser.add_argument("--client-port", type=int, required=True, help="the client listens here (udpin)")
    parser.add_argument("--loss", type=float, default=0.0, help="loss probability each way")
    parser.add_argument("--duplicate", type=float, default=0.0, help="duplication probability each way")
    parser.add_argument("--reorder", type=float, default=0.0, help="reordering probability each way")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    impairment = Impairment(args.loss, args.duplicate, args.reorder)
    with UdpProxy(client_port=args.client_port, vehicle_port=args.vehicle_port, to_client=impairment,
                  to_vehicle=impairment, seed=args.seed) as proxy:
        print(f"proxy: autopilot -> 127.0.0.1:{proxy.vehicle_port}, client at {proxy.client_url}; Ctrl-C to stop",
              file=sys.stderr)
        try:
            while True:
                time.sleep(5.0)
                print(proxy.stats(), file=sys.stderr)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
