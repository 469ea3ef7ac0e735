"""The link under the ground-station client: one connection to one autopilot, its reader, typed waits.

:class:`Link` owns the pymavlink connection. Threads: one reader thread owns the socket's receive
side (``recv`` is never called from anywhere else) and hands every message from the autopilot to
the subscriptions that want it, so concurrent waits and telemetry tracking never steal each other's
messages; one thread sends the ground station's HEARTBEAT. Sends are serialised by a lock. Every
wait is bounded by a timeout and raises :class:`LinkTimeoutError` naming what did not arrive.

The commands (:mod:`gcs_tools.client.commands`), the parameters (:mod:`gcs_tools.client.parameters`)
and the mission transfer (:mod:`gcs_tools.client.missions`) are built on it; :class:`VehicleLink`
(:mod:`gcs_tools.client.vehicle_link`, made by :func:`~gcs_tools.client.vehicle_link.connect`) is all
of them together.

Units: SI, degrees for latitude / longitude / headings as MAVLink carries them; vehicle time is the
autopilot's ``time_boot_ms`` [s] (it runs faster than the wall clock in lockstep). Timeouts are
wall-clock seconds.
"""

from __future__ import annotations

import errno
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, NamedTuple, Self

from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink.vocabulary import STATUSTEXT_TEXT_LEN, MavLandedState, Px4Mode, enum_name, is_armed, text_field

GCS_SYSTEM_ID = 255  # QGroundControl's default
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER
AUTOPILOT_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1


# ---- errors -----------------------------------------------------------------------------------------


class MavlinkClientError(Exception):
    """Base class of the client's errors."""


class LinkTimeoutError(MavlinkClientError, TimeoutError):
    """Something awaited did not arrive in time; the message names it."""


class ProtocolError(MavlinkClientError):
    """The autopilot answered, but inconsistently (e.g. two parameter counts)."""


class CommandRejectedError(MavlinkClientError):
    """A command that must succeed for the call to return (e.g. REQUEST_MESSAGE) was not ACCEPTED."""

    def __init__(self, command: int, result: int, message: str) -> None:
        super().__init__(message)
        self.command = command
        self.result = result


class LinkOpenError(MavlinkClientError):
    """The connection could not be opened (e.g. its UDP port is taken): the message says where and why."""

    def __init__(self, url: str, error: OSError) -> None:
        where = url.partition(":")[2].lstrip("/") or url  # udpin:127.0.0.1:14540 -> 127.0.0.1:14540
        if error.errno == errno.EADDRINUSE:
            message = (f"UDP port {where} ({url}) is already in use: another program is listening there (a ground "
                       f"station such as QGroundControl, a MAVSDK or pymavlink script, another gcs_tools command)")
        else:
            message = f"cannot open {url}: {error.strerror or error}"
        super().__init__(message)
        self.url = url
        self.errno = error.errno


# ---- received messages ------------------------------------------------------------------------------


class Stamped(NamedTuple):
    """A received message with its wall arrival time [s, time.monotonic] and the vehicle time then [s]."""

    msg: Any
    wall_s: float
    vehicle_s: float | None


@dataclass(frozen=True)
class StatusText:
    """One STATUSTEXT (chunks joined): MAV_SEVERITY, text, wall arrival time [s, time.monotonic] and
    the vehicle time [s] then (None before any timestamped message)."""

    severity: int
    text: str
    wall_s: float
    vehicle_s: float | None = None


# ---- subscriptions ----------------------------------------------------------------------------------


class Subscription:
    """A queue of the messages of some types (and matching a predicate) received since it was made.

    Made by :meth:`Link.subscribe`; filled by the reader thread; use as a context manager
    (or :meth:`close`) so the link stops feeding it.
    """

    def __init__(self, link: Link, types: frozenset[str], predicate: Callable[[Any], bool] | None,
                 maxlen: int) -> None:
        self.types = types
        self._link = link
        self._predicate = predicate
        self._items: deque[Stamped] = deque(maxlen=maxlen)
        self._cond = threading.Condition()
        self._error: BaseException | None = None

    def _offer(self, stamped: Stamped) -> None:
        """Reader thread: queue ``stamped`` if it matches (a predicate that raises fails the waiter)."""
        try:
            if self._predicate is not None and not self._predicate(stamped.msg):
                return
        except Exception as exc:  # surfaced in the waiting thread, never kills the reader
            with self._cond:
                self._error = exc
                self._cond.notify_all()
            return
        with self._cond:
            self._items.append(stamped)
            self._cond.notify_all()

    def _wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def poll(self, timeout_s: float) -> Stamped | None:
        """The next matching message, or None after ``timeout_s`` [s] (wall)."""
        deadline = time.monotonic() + max(timeout_s, 0.0)
        with self._cond:
            while not self._items:
                if self._error is not None:
                    raise self._error
                self._link._raise_if_dead()
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return None
                self._cond.wait(min(left, 0.25))
            return self._items.popleft()

    def get_stamped(self, timeout_s: float, what: str | None = None) -> Stamped:
        """The next matching message with its stamps; LinkTimeoutError naming ``what`` after ``timeout_s``."""
        got = self.poll(timeout_s)
        if got is None:
            raise LinkTimeoutError(f"no {what or '/'.join(sorted(self.types))} from system "
                                   f"{self._link.target_system} within {timeout_s:g} s")
        return got

    def get(self, timeout_s: float, what: str | None = None):
        """The next matching message; LinkTimeoutError naming ``what`` after ``timeout_s`` [s]."""
        return self.get_stamped(timeout_s, what).msg

    def drain(self) -> list[Stamped]:
        """Everything queued now, oldest first (the queue is emptied)."""
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def close(self) -> None:
        self._link._unsubscribe(self)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

# ---- the link ---------------------------------------------------------------------------------------


class Link:
    """A MAVLink connection to one autopilot: the reader and heartbeat threads, subscriptions, waits.

    ``conn`` is an open pymavlink connection; :meth:`attach` waits for the autopilot's HEARTBEAT."""

    def __init__(self, conn, *, heartbeat_period_s: float = 1.0) -> None:
        self._conn = conn
        self.source_system: int = conn.mav.srcSystem
        self.source_component: int = conn.mav.srcComponent
        self.target_system: int | None = None
        self.target_component: int = AUTOPILOT_COMPONENT_ID
        self.heartbeat_period_s = heartbeat_period_s
        self.autopilot_type: int | None = None  # MAV_AUTOPILOT of its HEARTBEAT
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._subs: list[Subscription] = []
        self._latest: dict[str, Stamped] = {}
        self._counts: dict[str, int] = {}
        self._statustexts: list[StatusText] = []
        self._chunks: dict[int, list[str]] = {}
        self._vehicle_s: float | None = None
        self._reader_error: BaseException | None = None
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read_loop, name="mavlink-reader", daemon=True)
        self._heartbeat = threading.Thread(target=self._heartbeat_loop, name="mavlink-heartbeat", daemon=True)
        self._reader.start()

    # -- lifecycle --
    def attach(self, system_id: int | None, timeout_s: float):
        """Wait for an autopilot's HEARTBEAT (component 1; of ``system_id`` if given), talk to it from now on
        and start our own HEARTBEAT; returns its HEARTBEAT. LinkTimeoutError if none within ``timeout_s``."""
        def is_autopilot(m) -> bool:
            return (m.get_srcComponent() == AUTOPILOT_COMPONENT_ID and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID
                    and m.type != mavlink.MAV_TYPE_GCS and (system_id is None or m.get_srcSystem() == system_id))

        with self.subscribe("HEARTBEAT", is_autopilot) as sub:
            which = "an autopilot" if system_id is None else f"autopilot system {system_id}"
            try:
                hb = sub.get(timeout_s)
            except LinkTimeoutError:
                raise LinkTimeoutError(f"no HEARTBEAT from {which} (component 1) on {self._conn.address} "
                                       f"within {timeout_s:g} s") from None
        with self._state_lock:
            self.target_system = hb.get_srcSystem()
            self._latest = {k: v for k, v in self._latest.items() if v.msg.get_srcSystem() == self.target_system}
        self.autopilot_type = hb.autopilot
        self._send_heartbeat()
        self._heartbeat.start()
        return hb

    def sequence_counts(self) -> tuple[int, int]:
        """(frames received, frames lost) so far, as pymavlink counts them from the gaps in each sender's
        sequence numbers (what a ground station's link-quality figure is made of)."""
        return self._conn.mav_count, self._conn.mav_loss

    def close(self) -> None:
        """Stop the threads and close the socket (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        for t in (self._heartbeat, self._reader):
            if t.is_alive() and t is not threading.current_thread():
                t.join(2.0)
        self._conn.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _raise_if_dead(self) -> None:
        if self._reader_error is not None:
            raise MavlinkClientError(f"the link's reader stopped: {self._reader_error!r}")
        if self._stop.is_set():
            raise MavlinkClientError("the link is closed")

    # -- threads --
    def _read_loop(self) -> None:
        conn = self._conn
        try:
            while not self._stop.is_set():
                msg = conn.recv_msg()
                if msg is None:
                    conn.select(0.05)
                    continue
                self._dispatch(msg)
        except Exception as exc:  # a closed socket at close() is normal; anything else is reported to waiters
            if not self._stop.is_set():
                self._reader_error = exc
        finally:
            with self._state_lock:
                subs = list(self._subs)
            for s in subs:
                s._wake()

    def _dispatch(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        if self.target_system is not None and msg.get_srcSystem() != self.target_system:
            return
        now = time.monotonic()
        boot_ms = getattr(msg, "time_boot_ms", None)
        with self._state_lock:
            if boot_ms is not None and msg.get_srcComponent() == self.target_component:
                self._vehicle_s = boot_ms / 1000.0
            stamped = Stamped(msg, now, self._vehicle_s)
            self._latest[kind] = stamped
            self._counts[kind] = self._counts.get(kind, 0) + 1
            if kind == "STATUSTEXT":
                self._collect_statustext(msg, now)
            self._on_message(kind, msg)
            subs = [s for s in self._subs if kind in s.types]
        for s in subs:
            s._offer(stamped)

    def _on_message(self, kind: str, msg) -> None:
        """Reader thread, under the state lock: a message from the autopilot arrived (for what keeps its own
        record of some messages, e.g. the parameter cache)."""

    def _collect_statustext(self, msg, now: float) -> None:
        text = text_field(msg.text)
        chunk_id = getattr(msg, "id", 0)
        if chunk_id == 0:
            self._statustexts.append(StatusText(msg.severity, text, now, self._vehicle_s))
            return
        parts = self._chunks.setdefault(chunk_id, [])
        parts.append(text)
        if len(text) < STATUSTEXT_TEXT_LEN:  # the last chunk of a long text is shorter than the field
            self._statustexts.append(StatusText(msg.severity, "".join(parts), now, self._vehicle_s))
            del self._chunks[chunk_id]

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(self.heartbeat_period_s):
            self._send_heartbeat()

    def _send_heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    mavlink.MAV_STATE_ACTIVE, 3))

    # -- raw access --
    def send(self, msg) -> None:
        """Send a pymavlink message object (e.g. ``mavlink.MAVLink_mission_count_message(...)``) with our ids."""
        with self._send_lock:
            self._conn.mav.send(msg)

    def subscribe(self, types: str | Iterable[str], predicate: Callable[[Any], bool] | None = None, *,
                  maxlen: int = 100_000) -> Subscription:
        """Queue, from now on, every message of ``types`` from the autopilot for which ``predicate`` holds."""
        names = frozenset([types] if isinstance(types, str) else types)
        sub = Subscription(self, names, predicate, maxlen)
        with self._state_lock:
            self._subs.append(sub)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        with self._state_lock:
            if sub in self._subs:
                self._subs.remove(sub)

    # -- telemetry --
    def latest(self, msg_type: str):
        """The last message of ``msg_type`` received from the autopilot, or None."""
        with self._state_lock:
            got = self._latest.get(msg_type)
        return None if got is None else got.msg

    def latest_stamped(self, msg_type: str) -> Stamped | None:
        with self._state_lock:
            return self._latest.get(msg_type)

    def count(self, msg_type: str) -> int:
        """How many messages of ``msg_type`` arrived from the autopilot so far."""
        with self._state_lock:
            return self._counts.get(msg_type, 0)

    def vehicle_time_s(self) -> float | None:
        """The autopilot's latest ``time_boot_ms`` [s] (vehicle time; faster than the wall in lockstep)."""
        with self._state_lock:
            return self._vehicle_s

    def wait_for(self, msg_type: str, predicate: Callable[[Any], bool] | None = None, timeout_s: float = 5.0, *,
                 include_latest: bool = False, what: str | None = None):
        """The next ``msg_type`` message for which ``predicate`` holds (or the latest one already received
        when ``include_latest``). LinkTimeoutError naming ``what`` (default the type) after ``timeout_s``."""
        with self.subscribe(msg_type, predicate) as sub:
            if include_latest:
                last = self.latest(msg_type)
                if last is not None and (predicate is None or predicate(last)):
                    return last
            return sub.get(timeout_s, what or msg_type)

    def statustexts(self) -> list[StatusText]:
        """Every STATUSTEXT received so far, in order."""
        with self._state_lock:
            return list(self._statustexts)

    def wait_statustext(self, contains: str, timeout_s: float = 5.0, *, after: int = 0) -> StatusText:
        """The first STATUSTEXT (from index ``after`` of :meth:`statustexts`) containing ``contains``
        (case-insensitive); LinkTimeoutError if none does within ``timeout_s``."""
        needle = contains.lower()
        deadline = time.monotonic() + timeout_s
        with self.subscribe("STATUSTEXT") as sub:
            while True:
                for t in self.statustexts()[after:]:
                    if needle in t.text.lower():
                        return t
                if sub.poll(deadline - time.monotonic()) is None:
                    seen = [t.text for t in self.statustexts()[after:]]
                    raise LinkTimeoutError(f"no STATUSTEXT containing {contains!r} within {timeout_s:g} s (got {seen})")

    def mode(self) -> Px4Mode | None:
        """The PX4 mode of the latest HEARTBEAT, or None."""
        hb = self.latest("HEARTBEAT")
        return None if hb is None else Px4Mode.from_custom_mode(hb.custom_mode)

    def is_armed(self) -> bool | None:
        hb = self.latest("HEARTBEAT")
        return None if hb is None else is_armed(hb.base_mode)

    def wait_mode(self, mode: Px4Mode | tuple[int, int], timeout_s: float = 5.0):
        """The first HEARTBEAT (the latest counts) whose custom_mode is ``mode``; LinkTimeoutError otherwise."""
        want = Px4Mode(*mode)
        try:
            return self.wait_for("HEARTBEAT", lambda m: Px4Mode.from_custom_mode(m.custom_mode) == want, timeout_s,
                                 include_latest=True)
        except LinkTimeoutError:
            now = self.mode()
            raise LinkTimeoutError(f"mode {want.name} not reported within {timeout_s:g} s "
                                   f"(HEARTBEAT says {now.name if now else 'nothing'})") from None

    def wait_armed(self, armed: bool = True, timeout_s: float = 5.0):
        """The first HEARTBEAT (the latest counts) saying armed == ``armed``."""
        try:
            return self.wait_for("HEARTBEAT", lambda m: is_armed(m.base_mode) == armed, timeout_s,
                                 include_latest=True)
        except LinkTimeoutError:
            raise LinkTimeoutError(f"not {'armed' if armed else 'disarmed'} within {timeout_s:g} s") from None

    def wait_landed_state(self, *states: MavLandedState | int, timeout_s: float = 10.0):
        """The first EXTENDED_SYS_STATE (the latest counts) whose landed_state is one of ``states``."""
        wanted = {int(s) for s in states}
        try:
            return self.wait_for("EXTENDED_SYS_STATE", lambda m: m.landed_state in wanted, timeout_s,
                                 include_latest=True)
        except LinkTimeoutError:
            last = self.latest("EXTENDED_SYS_STATE")
            now = "nothing" if last is None else enum_name(MavLandedState, last.landed_state)
            names = "/".join(enum_name(MavLandedState, s) for s in sorted(wanted))
            raise LinkTimeoutError(f"landed state {names} not reported within {timeout_s:g} s (last: {now})") from None

    def _addressed_to_us(self, msg) -> bool:
        target = getattr(msg, "target_system", 0)
        return target in (0, self.source_system)
