"""Log download at the autopilot's edge (PX4's ``MavlinkLogHandler``): LOG_REQUEST_LIST / DATA / END, LOG_ERASE.

:class:`LogTransfer` is the protocol as a pure machine over a log store passed in (:class:`LogStore`;
the autopilot's is :class:`fcu.served_files.LogDirectory`, the files of ``<state dir>/log``):

- LOG_REQUEST_LIST (start, end) takes a snapshot of the logs (ids 0..n-1, oldest first, as PX4) and
  queues a LOG_ENTRY (id, num_logs, last_log_num, time_utc, size) for each id in [start, min(end, n-1)];
  with no logs, the one LOG_ENTRY the MAVLink spec asks for (id 0, num_logs 0).
- LOG_REQUEST_DATA (id, ofs, count) queues LOG_DATA of 90 bytes (the last one shorter) from ``ofs`` for
  ``count`` bytes (0xFFFFFFFF: to the end); a request at or past the end gets one LOG_DATA with count 0
  (the spec's end of log). A new request replaces the one under way (how clients re-request gaps).
- LOG_REQUEST_END stops what is queued; LOG_ERASE removes every log, refused while armed.

Nothing is sent from the handlers: :meth:`LogTransfer.step` gives one message at a time, and
:class:`LogService` (the glue) sends them within a CPU budget per control tick, so a large range goes
out over many ticks and a flood of requests costs the loop no more than that budget. Bad requests (an
id that is not listed, start > end) are answered with a STATUSTEXT, nothing else changes. What MAVSDK
and PX4 do is in docs/field-notes.md "MAVLink FTP and log download".
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger("fcu.mavlink")

LOG_DATA_BYTES = 90  # LOG_DATA.data
ALL_BYTES = 0xFFFFFFFF  # LOG_REQUEST_DATA.count: to the end of the log
TRANSFER_BUDGET_S = 0.0003  # CPU time per control tick for LOG_ENTRY / LOG_DATA (as the edge's INPUT_BUDGET_S)
MAX_MESSAGES_PER_TICK = 32


class Readable(Protocol):
    size_bytes: int

    def read(self, offset: int, count: int) -> bytes: ...

    def close(self) -> None: ...


class LogStore(Protocol):
    def list(self) -> list[Any]: ...  # oldest first, each with time_utc_s [s since 1970] and size_bytes

    def open(self, log: Any) -> Readable: ...

    def erase_all(self) -> int: ...


class LogEntry(NamedTuple):
    id: int
    num_logs: int
    last_log_num: int
    time_utc: int
    size: int


class LogData(NamedTuple):
    id: int
    ofs: int
    count: int
    data: bytes


@dataclass
class _Listing:
    next_id: int
    last_id: int


@dataclass
class _Sending:
    id: int
    offset: int
    end: int  # one past the last byte to send


class LogTransfer:
    """GIVEN a log store, WHEN a request arrives THEN what it asks for is queued (or the refusal returned as
    text), and :meth:`step` gives the messages one by one."""

    def __init__(self, store: LogStore) -> None:
        self.store = store
        self.logs: list[Any] | None = None  # the snapshot of the last LOG_REQUEST_LIST
        self.listing: _Listing | None = None
        self.sending: _Sending | None = None
        self._no_logs_entry = False
        self._open: tuple[int, Readable] | None = None  # (id, file) of the log being read

    # ---- requests (each returns a refusal for a STATUSTEXT, or None) --------------------------------

    def on_request_list(self, start: int, end: int) -> str | None:
        if start > end:
            return f"Log list refused: start {start} > end {end}"
        self._close()
        self.logs = self.store.list()
        self.sending = None
        count = len(self.logs)
        if count == 0:
            self.listing, self._no_logs_entry = None, True
            return None
        if start >= count:
            self.listing = None
            return f"Log list: no log from id {start} ({count} logs)"
        self.listing = _Listing(start, min(end, count - 1))
        return None

    def on_request_data(self, log_id: int, ofs: int, count: int) -> str | None:
        if self.logs is None:  # PX4 ignores a request before a list; ids mean the list we would have sent
            self.logs = self.store.list()
        if log_id >= len(self.logs):
            return f"Log download refused: no log {log_id} ({len(self.logs)} logs)"
        size = self.logs[log_id].size_bytes
        self.listing = None  # PX4: a data request stops a listing
        if count == 0:
            self.sending = None
            return None
        end = size if count == ALL_BYTES else min(size, ofs + count)
        self.sending = _Sending(log_id, ofs, max(end, ofs))
        return None

    def on_request_end(self) -> None:
        self.listing = self.sending = None
        self._no_logs_entry = False
        self._close()

    def on_erase(self, armed: bool) -> str:
        """The text to say: what was erased, or why not."""
        if armed:
            return "Log erase refused: armed"
        self.on_request_end()
        self.logs = None
        removed = self.store.erase_all()
        return f"Logs erased ({removed} files)"

    # ---- output --------------------------------------------------------------------------------------

    @property
    def busy(self) -> bool:
        return self._no_logs_entry or self.listing is not None or self.sending is not None

    def step(self) -> LogEntry | LogData | str | None:
        """The next message to send; a string: a failure to say (the log could not be read); None: nothing."""
        if self._no_logs_entry:
            self._no_logs_entry = False
            return LogEntry(0, 0, 0, 0, 0)
        if self.listing is not None:
            return self._next_entry()
        if self.sending is not None:
            return self._next_data()
        return None

    def _next_entry(self) -> LogEntry:
        listing, logs = self.listing, self.logs or []
        log_id = listing.next_id
        info = logs[log_id]
        if log_id >= listing.last_id:
            self.listing = None
        else:
            listing.next_id += 1
        return LogEntry(log_id, len(logs), listing.last_id, int(info.time_utc_s), int(info.size_bytes))

    def _next_data(self) -> LogData | str:
        sending = self.sending
        if sending.offset >= sending.end:  # at or past the end: the spec's "zero for end of log"
            self.sending = None
            return LogData(sending.id, sending.offset, 0, b"")
        try:
            file = self._file(sending.id)
            data = file.read(sending.offset, min(LOG_DATA_BYTES, sending.end - sending.offset))
        except OSError as exc:
            self.sending = None
            self._close()
            return f"Log {sending.id} not readable: {exc.strerror or exc}"
        out = LogData(sending.id, sending.offset, len(data), data)
        sending.offset += len(data)
        if sending.offset >= sending.end or len(data) < LOG_DATA_BYTES:
            self.sending = None  # done (or the file ended early: the short packet says so)
        return out

    def _file(self, log_id: int) -> Readable:
        if self._open is None or self._open[0] != log_id:
            self._close()
            self._open = (log_id, self.store.open(self.logs[log_id]))
        return self._open[1]

    def _close(self) -> None:
        if self._open is not None:
            self._open[1].close()
            self._open = None


class LogService:
    """LOG_* in and out for the inbound switch of :mod:`fcu.mavlink.edge`."""

    def __init__(self, store: LogStore, send: Callable[[Any], None], statustext: Callable[[int, str], None],
                 armed: Callable[[], bool]) -> None:
        self.transfer = LogTransfer(store)
        self.send = send
        self.statustext = statustext
        self.armed = armed

    def on_request_list(self, m: Any, now_s: float) -> None:
        self._refused(self.transfer.on_request_list(m.start, m.end))

    def on_request_data(self, m: Any, now_s: float) -> None:
        self._refused(self.transfer.on_request_data(m.id, m.ofs, m.count))

    def on_request_end(self, m: Any, now_s: float) -> None:
        self.transfer.on_request_end()

    def on_erase(self, m: Any, now_s: float) -> None:
        armed = self.armed()
        text = self.transfer.on_erase(armed)
        self.statustext(mavlink.MAV_SEVERITY_WARNING if armed else mavlink.MAV_SEVERITY_INFO, text)

    def send_pending(self, budget_s: float = TRANSFER_BUDGET_S, max_messages: int = MAX_MESSAGES_PER_TICK) -> int:
        """LOG_ENTRY / LOG_DATA for at most ``budget_s`` of CPU time; the number sent."""
        if not self.transfer.busy:  # nothing asked for: most ticks (and no clock read)
            return 0
        sent = 0
        ends = time.perf_counter() + budget_s
        for _ in range(max_messages):
            if not self.transfer.busy:
                break
            out = self.transfer.step()
            if isinstance(out, LogEntry):
                self.send(mavlink.MAVLink_log_entry_message(*out))
            elif isinstance(out, LogData):
                self.send(mavlink.MAVLink_log_data_message(out.id, out.ofs, out.count,
                                                           out.data.ljust(LOG_DATA_BYTES, b"\x00")))
            elif isinstance(out, str):
                self.statustext(mavlink.MAV_SEVERITY_WARNING, out)
                continue
            sent += 1
            if time.perf_counter() > ends:
                break
        return sent

    def _refused(self, text: str | None) -> None:
        if text is not None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, text)
