"""Zenoh sessions of the two processes: keys per vehicle and a loopback-only default config.

Default topology per vehicle instance i: the vehicle (sim) listens on
``tcp/127.0.0.1:(ZENOH_BASE_PORT + i)``, the autopilot connects there and listens nowhere.
Multicast and gossip scouting are off, so nothing leaves the machine; the connecting side
retries every 50-100 ms, so either process may start first and a restarted peer is found again.
A deployment across hosts passes its own json5 file instead (``--zenoh-config``, README), or names
a zenoh router that both sides reach as clients (``--zenoh-router``: :func:`client_config`; the
router itself is ``python -m bus.router``, :func:`router_config`).

Two routes between a vehicle process and an autopilot process (bus/wire.py's layouts):

- per vehicle (:class:`VehicleKeys`, ``quad/<i>/...``): the contract; a single-vehicle autopilot
  (``--instance i``) subscribes to ``quad/<i>/state`` and answers on ``quad/<i>/rotors``.
- batched (:class:`FleetKeys`, ``quad/fleet/<p>/...``, ``p`` the vehicle process's first instance):
  an autopilot process of several vehicles subscribes to every vehicle process's state batches
  (``quad/fleet/*/states``: the vehicles it does not serve are ignored) and answers each batch with
  one rotor batch on that process's ``quad/fleet/<p>/rotors``.

A vehicle process puts each sample only on a route somebody listens to (zenoh's publisher matching
status): the per-vehicle state of vehicle i only while a single-vehicle autopilot of i is there,
the batch only while an autopilot of several is; it listens on both routes for the commands.
"""

from __future__ import annotations

import json
import threading
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

import zenoh

ZENOH_BASE_PORT = 17447


@dataclass(frozen=True)
class VehicleKeys:
    """Key expressions of vehicle ``instance``: ``quad/<instance>/...``."""

    instance: int

    @property
    def prefix(self) -> str:
        return f"quad/{self.instance}"

    @property
    def state(self) -> str:
        return f"{self.prefix}/state"

    @property
    def rotors(self) -> str:
        return f"{self.prefix}/rotors"

    @property
    def disturbance(self) -> str:
        return f"{self.prefix}/sim/disturbance"

    @property
    def sensors(self) -> str:
        return f"{self.prefix}/sensors"

    @property
    def failure(self) -> str:
        return f"{self.prefix}/sim/failure"

    @property
    def busy(self) -> str:
        """The lockstep autopilot's BUSY samples (bus/wire.py): still at work, wait for it."""
        return f"{self.prefix}/busy"

    @property
    def local_link(self) -> str:
        """Queried by the autopilot: the vehicle's lockstep link on this host (bus/local_link.py)."""
        return f"{self.prefix}/local_link"


@dataclass(frozen=True)
class FleetKeys:
    """Key expressions of the batches of the vehicle process whose first instance is ``process``:
    ``quad/fleet/<process>/...`` (one chunk more than the per-vehicle keys: ``quad/*/state`` does not match them)."""

    process: int

    @property
    def prefix(self) -> str:
        return f"quad/fleet/{self.process}"

    @property
    def states(self) -> str:
        return f"{self.prefix}/states"

    @property
    def rotors(self) -> str:
        return f"{self.prefix}/rotors"

    @property
    def sensors(self) -> str:
        return f"{self.prefix}/sensors"


EVERY_STATE_BATCH = "quad/fleet/*/states"
EVERY_SENSOR_BATCH = "quad/fleet/*/sensors"


def fleet_process(key: str) -> int:
    """The vehicle process (``p``) of a batch key ``quad/fleet/<p>/...``; ValueError if ``p`` is no instance."""
    chunks = key.split("/")
    if len(chunks) != 4 or not chunks[2].isdigit():
        raise ValueError(f"{key!r} is not a batch key quad/fleet/<instance>/...")
    return int(chunks[2])


class Matched:
    """Whether a publisher has a subscriber now (zenoh's matching listener keeps :attr:`matching` up to date:
    no call per put)."""

    def __init__(self, publisher) -> None:
        self.matching = False
        self._listener = publisher.declare_matching_listener(self._changed)
        self.matching = publisher.matching_status.matching  # after the listener: no change is missed

    def _changed(self, status) -> None:
        self.matching = status.matching


def zenoh_port(instance: int) -> int:
    return ZENOH_BASE_PORT + instance


# The zenoh default backs off to seconds; a restarted peer (or router) must be found at once.
CONNECT_RETRY = {"period_init_ms": 50, "period_max_ms": 100, "period_increase_factor": 1.0}
# Low-latency transport: no batching or priority queues between the processes. Every side of a link
# (peers, clients, the router) must agree on it (a json5 config of a deployment must say the same).
LOW_LATENCY_TRANSPORT = {"unicast": {"lowlatency": True, "qos": {"enabled": False}}}
NO_SCOUTING = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def loopback_config(listen: list[str], connect: list[str]) -> dict:
    """Peer mode, no scouting, only the given endpoints (all on 127.0.0.1)."""
    return {
        "mode": "peer",
        "scouting": NO_SCOUTING,
        "listen": {"endpoints": listen},
        "transport": LOW_LATENCY_TRANSPORT,
        "connect": {"endpoints": connect, "retry": CONNECT_RETRY},
    }


def client_config(router_endpoints: list[str]) -> dict:
    """Client mode: every sample goes through the router at ``router_endpoints``; nothing listens.

    A client's session opens only once it reaches a router (``timeout_ms`` -1: it waits, so either
    side may start first); after that a lost router is looked for again every 50-100 ms
    (``retry``), and the samples flow again as soon as it is back (measured: docs/field-notes.md,
    "Zenoh router").
    """
    return {
        "mode": "client",
        "scouting": NO_SCOUTING,
        "listen": {"endpoints": []},
        "transport": LOW_LATENCY_TRANSPORT,
        "connect": {"endpoints": router_endpoints, "timeout_ms": -1, "retry": CONNECT_RETRY},
    }


def router_config(listen: list[str]) -> dict:
    """Router mode on the given endpoints only (no scouting, no plugins, no admin space).

    ``scouting.delay`` 0: the router opens at once rather than waiting 500 ms (the default) for
    peers it will never scout, which is half of a restarted router's outage otherwise.
    """
    return {
        "mode": "router",
        "scouting": {**NO_SCOUTING, "delay": 0},
        "listen": {"endpoints": listen},
        "transport": LOW_LATENCY_TRANSPORT,
        "connect": {"endpoints": []},
    }


def vehicle_config(instance: int, port: int | None = None) -> dict:
    return loopback_config([f"tcp/127.0.0.1:{port or zenoh_port(instance)}"], [])


def autopilot_config(instance: int, port: int | None = None) -> dict:
    return loopback_config([], [f"tcp/127.0.0.1:{port or zenoh_port(instance)}"])


def open_session(default: dict, config_file: str | Path | None = None) -> zenoh.Session:
    """Open a session with ``default`` or, when given, the user's json5 ``config_file``."""
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such zenoh config file")
        return zenoh.open(zenoh.Config.from_file(str(path)))
    return zenoh.open(zenoh.Config.from_json5(json.dumps(default)))


class _Deadlines:
    """One thread for every :class:`Receiver` of the process: it ends the blocked reads whose timeout has
    passed. One per receiver woke 200 times a second each: a vehicle process of 16 vehicles had 48 of them.
    While no read blocks (the real-time loops only poll) it sleeps until one does, so that it takes the GIL
    from a real-time loop never."""

    PERIOD_S = 0.005
    IDLE_AFTER_POLLS = 20  # 100 ms without a blocked read: wait for one

    def __init__(self) -> None:
        self._receivers: weakref.WeakSet[Receiver] = weakref.WeakSet()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._idle = False
        self._read_blocks = threading.Event()

    def add(self, receiver: Receiver) -> None:
        with self._lock:
            self._receivers.add(receiver)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="recv-timeouts", daemon=True)
                self._thread.start()

    def blocking(self) -> None:
        """A read is about to block (its deadline already set): make sure the thread watches."""
        if self._idle:
            self._read_blocks.set()

    def _expire_all(self) -> bool:
        """End the reads past their deadline; True if some read is blocked."""
        now = time.monotonic()
        with self._lock:
            receivers = list(self._receivers)
        pending = False
        for receiver in receivers:
            pending |= receiver._expire(now)
        return pending

    def _run(self) -> None:
        quiet_polls = 0
        while True:
            if quiet_polls >= self.IDLE_AFTER_POLLS:
                self._idle = True  # set before looking again: a read that blocks after the look sees it
                if not self._expire_all():
                    self._read_blocks.wait()
                self._read_blocks.clear()
                self._idle = False
                quiet_polls = 0
            time.sleep(self.PERIOD_S)
            quiet_polls = 0 if self._expire_all() else quiet_polls + 1


_DEADLINES = _Deadlines()


class Receiver:
    """A subscriber read from the calling thread, with a timeout.

    Zenoh's blocking ``recv()`` on a FIFO channel wakes the reader fastest (a callback handing
    over to a queue costs several times the round trip, measured here), but it has no timeout.
    A watchdog thread (one per process, :class:`_Deadlines`) gives it one: when a read has waited
    past its deadline it puts an empty sample on the key, visible to this session only, which ends
    the wait. ``key`` may be a wildcard (``quad/*/state``): :meth:`recv_keyed` then says whose
    sample it is.
    """

    def __init__(self, session: zenoh.Session, key: str, capacity: int = 1024) -> None:
        self._subscriber = session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))
        # A wildcard's wake-up goes to a key it matches (a wildcard key cannot be put on).
        self._wake = session.declare_publisher(key.replace("*", "_wake"),
                                               allowed_destination=zenoh.Locality.SESSION_LOCAL)
        self._deadline: float | None = None
        self._closed = False
        self._woken = False
        _DEADLINES.add(self)

    def recv(self, timeout_s: float) -> bytes | None:
        """The next sample's payload, or None once ``timeout_s`` has passed."""
        keyed = self.recv_keyed(timeout_s)
        return keyed[1] if keyed is not None else None

    def recv_keyed(self, timeout_s: float) -> tuple[str, bytes] | None:
        """The next sample's (key, payload), or None once ``timeout_s`` has passed."""
        keyed = self.try_recv_keyed()
        if keyed is not None:
            return keyed
        deadline = time.monotonic() + timeout_s
        self._woken = False  # a wake before this read was for input the caller has served since
        self._deadline = deadline
        _DEADLINES.blocking()
        try:
            while True:
                sample = self._subscriber.recv()
                payload = sample.payload.to_bytes()
                if payload:
                    return str(sample.key_expr), payload
                if time.monotonic() >= deadline or self._closed or self._woken:
                    self._woken = False
                    return None
        finally:
            self._deadline = None

    def try_recv(self) -> bytes | None:
        """A waiting sample's payload without blocking (wake-ups skipped), or None."""
        while True:
            sample = self._subscriber.try_recv()
            if sample is None:
                return None
            payload = sample.payload.to_bytes()
            if payload:
                return payload

    def try_recv_keyed(self) -> tuple[str, bytes] | None:
        """A waiting sample's (key, payload) without blocking (wake-ups skipped), or None."""
        while True:
            sample = self._subscriber.try_recv()
            if sample is None:
                return None
            payload = sample.payload.to_bytes()
            if payload:
                return str(sample.key_expr), payload

    def _expire(self, now: float) -> bool:
        """Wake the read if it is past its deadline; True if a read is blocked."""
        deadline = self._deadline
        if deadline is None or self._closed:
            return False
        if now >= deadline:
            self._put_wake()
        return True

    def wake(self) -> None:
        """End a blocked :meth:`recv` now (it returns None), e.g. because other input needs the reader."""
        self._woken = True
        self._put_wake()

    def close(self) -> None:
        """End a blocked :meth:`recv` now (it returns None); the watchdog leaves it alone from now on."""
        self._closed = True
        self._put_wake()

    def _put_wake(self) -> None:
        try:
            self._wake.put(b"")
        except Exception:  # the session is closing or closed: nothing is blocked on it
            pass
