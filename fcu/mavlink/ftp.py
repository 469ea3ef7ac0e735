"""MAVLink FTP at the autopilot's edge (PX4's ``MavlinkFTP``): a pure server machine and its thin glue.

What the clients expect of it is in docs/field-notes.md "MAVLink FTP and log download". The
FILE_TRANSFER_PROTOCOL message carries a 251-byte payload, :class:`FtpPayload`: seq, session,
opcode, size, req_opcode, burst_complete, offset (little-endian, 12 bytes) and up to 239 bytes of
data. :class:`FtpServer` is that protocol as a state machine on bytes in, bytes out, over a
read-only file system passed in (:class:`ReadOnlyFiles`; the autopilot's is
:class:`fcu.served_files.FileTree`). No sockets, clocks or logging: time is an argument.

What it serves, as PX4 does: None, TerminateSession, ResetSessions, ListDirectory, OpenFileRO,
ReadFile, BurstReadFile and CalcFileCRC32, with one session (id 0: MAVSDK assumes it) and the
replies PX4 gives: seq + 1, req_opcode, the request's session and offset; a NAK's data is its
error code (and an errno after FailErrno). Every write (CreateFile, WriteFile, RemoveFile,
CreateDirectory, RemoveDirectory, OpenFileWO, TruncateFile, Rename) is a NAK FileProtected: the
file system is read-only. Where this differs from PX4, on purpose:

- The retry rule: a request repeated by the same client, byte for byte, gets the last reply again
  (PX4 compares only the sequence number; MAVSDK starts every operation at seq 0, so a seq-only
  rule can replay the previous operation's reply, which MAVSDK ignores and then times out).
- An empty listing at offset 0 is a NAK EOF (PX4's directories always hold the skipped entries
  ``.`` and ``..``, so its listing ends with EOF too; pymavlink's mavftp loops on an empty ACK).
- ReadFile honours the requested size (0: as many as fit, PX4's only behaviour).
- CalcFileCRC32 of a large file is computed a slice per call of :meth:`FtpServer.step`, so a
  100 MB log does not stall the control loop; the reply follows when done.
- Paths: a leading ``/`` means the root (PX4 prepends its root directory too); ``..`` anywhere is
  refused (FailErrno EACCES); the file system refuses symbolic links.

A burst (BurstReadFile) streams the session's file from the requested offset, a packet per
:meth:`FtpServer.step`, with seq counting on from the request's; after 35 000 bytes (PX4's chunk)
the packet carries burst_complete and the client asks for the next burst; at the end of the file
a NAK EOF at the file's size. :class:`FtpService` (the glue) decodes the message, answers the
sender, and steps bursts and CRCs within a CPU budget per control tick.
"""

from __future__ import annotations

import errno
import logging
import struct
import time
import zlib
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, NamedTuple, Protocol

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger("fcu.mavlink")

HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, padding, offset
PAYLOAD_LENGTH = 251  # FILE_TRANSFER_PROTOCOL.payload
MAX_DATA_LENGTH = PAYLOAD_LENGTH - HEADER.size  # 239
SESSION_ID = 0  # PX4 has one session, always 0
SESSION_TIMEOUT_S = 10.0  # PX4 closes a session after this long without a request
BURST_CHUNK_BYTES = 35_000  # PX4: a burst is marked complete after this much (then the client asks again)
CRC_SLICE_BYTES = 64 * 1024  # CalcFileCRC32 work per step (zlib: well under 0.1 ms)
TRANSFER_BUDGET_S = 0.0003  # CPU time per control tick for burst packets and CRC slices (as INPUT_BUDGET_S)
MAX_PACKETS_PER_TICK = 16


class Opcode(IntEnum):
    """The payload's opcode (PX4's ``MavlinkFTP::Opcode``)."""

    NONE = 0
    TERMINATE_SESSION = 1
    RESET_SESSIONS = 2
    LIST_DIRECTORY = 3
    OPEN_FILE_RO = 4
    READ_FILE = 5
    CREATE_FILE = 6
    WRITE_FILE = 7
    REMOVE_FILE = 8
    CREATE_DIRECTORY = 9
    REMOVE_DIRECTORY = 10
    OPEN_FILE_WO = 11
    TRUNCATE_FILE = 12
    RENAME = 13
    CALC_FILE_CRC32 = 14
    BURST_READ_FILE = 15
    ACK = 128
    NAK = 129


class FtpError(IntEnum):
    """A NAK's data[0] (PX4's ``MavlinkFTP::ErrorCode``, the MAVLink FTP spec's error codes)."""

    NONE = 0
    FAIL = 1
    FAIL_ERRNO = 2  # errno in data[1]
    INVALID_DATA_SIZE = 3
    INVALID_SESSION = 4
    NO_SESSIONS_AVAILABLE = 5
    EOF = 6
    UNKNOWN_COMMAND = 7
    FILE_EXISTS = 8
    FILE_PROTECTED = 9
    FILE_NOT_FOUND = 10


WRITE_OPCODES = frozenset({Opcode.CREATE_FILE, Opcode.WRITE_FILE, Opcode.REMOVE_FILE, Opcode.CREATE_DIRECTORY,
                           Opcode.REMOVE_DIRECTORY, Opcode.OPEN_FILE_WO, Opcode.TRUNCATE_FILE, Opcode.RENAME})
DIRENT_FILE, DIRENT_DIRECTORY, DIRENT_SKIP = b"F", b"D", b"S"  # ListDirectory entry kinds


class FtpPayload(NamedTuple):
    """The FILE_TRANSFER_PROTOCOL payload. ``data`` holds the ``size`` bytes that count (at most 239)."""

    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int = 0
    burst_complete: int = 0
    offset: int = 0
    data: bytes = b""

    @classmethod
    def decode(cls, raw: bytes) -> FtpPayload:
        """The payload of ``raw`` (the message's 251 bytes; MAVLink 2 may have trimmed trailing zeros, which
        pymavlink restores). ValueError when shorter than the header."""
        if len(raw) < HEADER.size:
            raise ValueError(f"FTP payload of {len(raw)} bytes, shorter than its {HEADER.size}-byte header")
        seq, session, opcode, size, req_opcode, burst_complete, _, offset = HEADER.unpack_from(raw)
        return cls(seq, session, opcode, size, req_opcode, burst_complete, offset,
                   bytes(raw[HEADER.size:HEADER.size + min(size, MAX_DATA_LENGTH)]))

    def encode(self) -> bytes:
        """The 251 bytes on the wire (data zero-padded)."""
        header = HEADER.pack(self.seq & 0xFFFF, self.session, self.opcode, self.size, self.req_opcode,
                             self.burst_complete, 0, self.offset & 0xFFFFFFFF)
        return (header + self.data).ljust(PAYLOAD_LENGTH, b"\x00")

    def text(self) -> str:
        """The data as a path (PX4's ``_data_as_cstring``: up to the first NUL), bytes kept as the OS keeps them."""
        return self.data.split(b"\x00", 1)[0].decode("utf-8", "surrogateescape")

    def key(self) -> tuple:
        """What makes two requests the same request (the retry rule)."""
        return (self.seq, self.session, self.opcode, self.size, self.offset, self.data)


def crc32_mavlink(data: bytes, crc: int = 0) -> int:
    """MAVLink's CRC32 (PX4's ``crc32part``, NuttX's): the reflected 0xEDB88320 polynomial from 0, no final
    xor; ``crc`` continues an earlier part. zlib's CRC-32 is the same register with ~0 in and out."""
    return zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


# ---- the file system the server reads -----------------------------------------------------------


class PathRefusedError(PermissionError):
    """A path that would leave the file system (``..``, a symbolic link) or names something not served."""


class EntryKind(IntEnum):
    FILE = 0
    DIRECTORY = 1
    OTHER = 2  # listed as a skipped entry (PX4: symbolic links, devices, ...)


class DirEntry(NamedTuple):
    name: str
    kind: EntryKind
    size_bytes: int = 0


class OpenedFile(Protocol):
    """A file opened for reading; its size is fixed when opened (as PX4's session keeps it)."""

    size_bytes: int

    def read(self, offset: int, count: int) -> bytes: ...

    def close(self) -> None: ...


class ReadOnlyFiles(Protocol):
    """What the server reads. Paths are tuples of names below the root; errors are OSErrors:
    FileNotFoundError / NotADirectoryError (not there), IsADirectoryError, :class:`PathRefusedError`."""

    def list_directory(self, parts: tuple[str, ...]) -> Sequence[DirEntry]: ...

    def open(self, parts: tuple[str, ...]) -> OpenedFile: ...


class MemoryFile:
    """An :class:`OpenedFile` over bytes (generated files, tests)."""

    def __init__(self, content: bytes) -> None:
        self.content = content
        self.size_bytes = len(content)

    def read(self, offset: int, count: int) -> bytes:
        return self.content[offset:offset + count]

    def close(self) -> None:
        pass


def split_path(text: str) -> tuple[str, ...]:
    """``text`` as names below the root: ``/`` and ``""`` are the root, empty names and ``.`` drop out,
    ``..`` is refused (never a way out of the root, nor a second spelling of a path)."""
    parts = tuple(p for p in text.split("/") if p not in ("", "."))
    if ".." in parts:
        raise PathRefusedError("'..' is not allowed")
    return parts


# ---- the server ------------------------------------------------------------------------------------


class Outgoing(NamedTuple):
    """A reply payload (251 bytes) for ``client`` (who sent the request)."""

    client: Hashable
    payload: bytes


class Outcome(NamedTuple):
    """What one request gave: the reply (None: none now, e.g. a burst or a CRC in progress, or a payload too
    short to answer) and a refusal a person should hear of (a path outside the file system)."""

    reply: bytes | None
    refusal: str | None = None


class _NakError(Exception):
    def __init__(self, error: FtpError, err: int = 0, refusal: str | None = None) -> None:
        super().__init__(error.name)
        self.error, self.errno, self.refusal = error, err, refusal


@dataclass
class _Session:
    file: OpenedFile


@dataclass
class _Burst:
    client: Hashable
    next_seq: int
    offset: int
    chunk_bytes: int = 0


@dataclass
class _CrcJob:
    client: Hashable
    request: FtpPayload
    file: OpenedFile
    offset: int = 0
    crc: int = 0


class FtpServer:
    """PX4's MAVLink FTP server over a read-only file system.

    GIVEN a request payload (bytes), WHEN handled, THEN its reply payload comes back (or None while a burst or
    a CRC is under way: :meth:`step` gives those packets); a repeated request gets the same reply again.
    """

    def __init__(self, files: ReadOnlyFiles, *, burst_chunk_bytes: int = BURST_CHUNK_BYTES,
                 session_timeout_s: float = SESSION_TIMEOUT_S, crc_slice_bytes: int = CRC_SLICE_BYTES) -> None:
        self.files = files
        self.burst_chunk_bytes = burst_chunk_bytes
        self.session_timeout_s = session_timeout_s
        self.crc_slice_bytes = crc_slice_bytes
        self.session: _Session | None = None
        self.burst: _Burst | None = None
        self.crc_job: _CrcJob | None = None
        self._last_request_s = 0.0
        self._last: tuple[Hashable, tuple, bytes] | None = None  # (client, request key, reply): the retry rule
        # What each opcode does (the writes are refused before: WRITE_OPCODES).
        self._operations: dict[int, Callable[[FtpPayload, Hashable], FtpPayload | None]] = {
            Opcode.NONE: self._none,
            Opcode.TERMINATE_SESSION: self._terminate,
            Opcode.RESET_SESSIONS: self._reset,
            Opcode.LIST_DIRECTORY: self._list,
            Opcode.OPEN_FILE_RO: self._open,
            Opcode.READ_FILE: self._read,
            Opcode.BURST_READ_FILE: self._burst_start,
            Opcode.CALC_FILE_CRC32: self._crc_start,
        }

    # ---- requests ---------------------------------------------------------------------------------

    def handle(self, raw: bytes, client: Hashable, now_s: float) -> Outcome:
        """One request from ``client`` at ``now_s`` (any clock, the same as :meth:`expire`'s)."""
        try:
            request = FtpPayload.decode(raw)
        except ValueError:
            return Outcome(None)  # nothing to answer: no sequence number to answer to
        self._last_request_s = now_s
        if request.size > MAX_DATA_LENGTH:  # PX4 checks this first, before the retry rule
            return Outcome(self._nak(request, FtpError.INVALID_DATA_SIZE).encode())
        if self._last is not None and self._last[0] == client and self._last[1] == request.key():
            return Outcome(self._last[2])  # our reply was lost: the same answer again
        job = self.crc_job
        if job is not None and job.client == client and job.request.key() == request.key():
            return Outcome(None)  # asked again while we compute it: the reply is on its way
        self._cancel_crc()  # any other request: the client gave up waiting for that CRC
        refusal = None
        try:
            reply = self._dispatch(request, client)
        except _NakError as nak:
            reply, refusal = self._nak(request, nak.error, nak.errno), nak.refusal
        if reply is None:  # burst started or CRC under way: no reply to keep for a retry
            self._last = None
            return Outcome(None, refusal)
        encoded = reply.encode()
        self._last = (client, request.key(), encoded)
        return Outcome(encoded, refusal)

    def _dispatch(self, request: FtpPayload, client: Hashable) -> FtpPayload | None:
        """The operation of the request's opcode: its reply, or None (a burst or a CRC under way)."""
        if request.opcode in WRITE_OPCODES:
            raise _NakError(FtpError.FILE_PROTECTED)  # the file system is read-only
        operation = self._operations.get(request.opcode)
        if operation is None:
            raise _NakError(FtpError.UNKNOWN_COMMAND)
        return operation(request, client)

    def _none(self, request: FtpPayload, client: Hashable) -> FtpPayload:
        return self._ack(request)

    def _terminate(self, request: FtpPayload, client: Hashable) -> FtpPayload:
        self._require_session(request)
        self._close_session()
        return self._ack(request)

    def _reset(self, request: FtpPayload, client: Hashable) -> FtpPayload:
        self._close_session()
        return self._ack(request)

    def _burst_start(self, request: FtpPayload, client: Hashable) -> None:
        self._require_session(request)
        self.burst = _Burst(client, (request.seq + 1) & 0xFFFF, request.offset)
        return None

    def _crc_start(self, request: FtpPayload, client: Hashable) -> FtpPayload | None:
        self.crc_job = _CrcJob(client, request, self._open_path(request.text()))
        if self.crc_job.file.size_bytes <= self.crc_slice_bytes:
            return self._advance_crc()  # small: answered at once
        return None  # the rest in step()

    def _list(self, request: FtpPayload, client: Hashable) -> FtpPayload:
        try:
            entries = self.files.list_directory(split_path(request.text()))
        except OSError as exc:
            raise self._nak_for(exc, request.text(), not_a_directory=FtpError.FILE_NOT_FOUND) from None
        data = bytearray()
        for entry in entries[request.offset:]:
            encoded = _dirent(entry)
            if len(data) + len(encoded) > MAX_DATA_LENGTH:
                break
            data += encoded
        if not data:  # asked beyond the last entry (or an empty directory): the end
            raise _NakError(FtpError.EOF)
        return self._ack(request, bytes(data))

    def _open(self, request: FtpPayload, client: Hashable) -> FtpPayload:
        if self.session is not None:
            raise _NakError(FtpError.NO_SESSIONS_AVAILABLE)
        file = self._open_path(request.text())
        self.session = _Session(file)
        self.burst = None
        return self._ack(request, struct.pack("<I", file.size_bytes), session=SESSION_ID)

    def _read(self, request: FtpPayload, client: Hashable) -> FtpPayload:
        session = self._require_session(request)
        size = session.file.size_bytes
        if request.offset >= size:
            raise _NakError(FtpError.EOF)
        count = request.size if 0 < request.size <= MAX_DATA_LENGTH else MAX_DATA_LENGTH
        try:
            data = session.file.read(request.offset, min(count, size - request.offset))
        except OSError as exc:
            raise self._nak_for(exc, "the open file") from None
        return self._ack(request, data)

    # ---- work between requests ---------------------------------------------------------------------

    @property
    def busy(self) -> bool:
        """A burst or a CRC is under way (call :meth:`step`)."""
        return self.burst is not None or self.crc_job is not None

    def step(self) -> Outgoing | None:
        """One unit of work: the next burst packet, or a slice of a CRC (its reply when done, else None)."""
        job = self.crc_job
        if job is not None:
            reply = self._advance_crc()
            if reply is None:
                return None
            encoded = reply.encode()
            self._last = (job.client, job.request.key(), encoded)
            return Outgoing(job.client, encoded)
        if self.burst is not None:
            return self._burst_packet()
        return None

    def expire(self, now_s: float) -> bool:
        """Close a session without a request for ``session_timeout_s`` (a client that went away); True if it did."""
        if self.session is None or now_s - self._last_request_s <= self.session_timeout_s:
            return False
        self._close_session()
        self._last = None
        return True

    def _burst_packet(self) -> Outgoing | None:
        burst, session = self.burst, self.session
        if burst is None or session is None:  # closed under the burst (terminate, reset, expiry)
            self.burst = None
            return None
        seq = burst.next_seq
        burst.next_seq = (seq + 1) & 0xFFFF
        header = FtpPayload(seq, SESSION_ID, Opcode.ACK, 0, Opcode.BURST_READ_FILE, 0, burst.offset)
        size = session.file.size_bytes
        try:
            data = session.file.read(burst.offset, min(MAX_DATA_LENGTH, size - burst.offset)) \
                if burst.offset < size else b""
        except OSError as exc:
            self.burst = None
            return Outgoing(burst.client, _nak_payload(header, FtpError.FAIL_ERRNO, exc.errno or errno.EIO).encode())
        if not data:  # the end (or the file shrank under us): EOF at the offset reached
            self.burst = None
            return Outgoing(burst.client, _nak_payload(header, FtpError.EOF).encode())
        burst.offset += len(data)
        burst.chunk_bytes += len(data)
        complete = burst.chunk_bytes > self.burst_chunk_bytes
        if complete:
            self.burst = None
        return Outgoing(burst.client, header._replace(size=len(data), data=data, burst_complete=int(complete)).encode())

    def _advance_crc(self) -> FtpPayload | None:
        """A slice of the CRC job; its reply (ACK with the CRC, or a NAK) when it is done, else None."""
        job = self.crc_job
        if job is None:
            return None
        try:
            data = job.file.read(job.offset, min(self.crc_slice_bytes, job.file.size_bytes - job.offset))
        except OSError as exc:
            self._cancel_crc()
            return self._nak(job.request, FtpError.FAIL_ERRNO, (exc.errno or errno.EIO) & 0xFF)
        job.crc = crc32_mavlink(data, job.crc)
        job.offset += len(data)
        if data and job.offset < job.file.size_bytes:
            return None
        self._cancel_crc()
        return self._ack(job.request, struct.pack("<I", job.crc))

    def _cancel_crc(self) -> None:
        if self.crc_job is not None:
            self.crc_job.file.close()
        self.crc_job = None

    # ---- helpers ----------------------------------------------------------------------------------------

    def _require_session(self, request: FtpPayload) -> _Session:
        if request.session != SESSION_ID or self.session is None:
            raise _NakError(FtpError.INVALID_SESSION)
        return self.session

    def _close_session(self) -> None:
        if self.session is not None:
            self.session.file.close()
        self.session = None
        self.burst = None

    def _open_path(self, text: str) -> OpenedFile:
        try:
            return self.files.open(split_path(text))
        except OSError as exc:
            raise self._nak_for(exc, text) from None

    @staticmethod
    def _nak_for(exc: OSError, path: str, not_a_directory: FtpError = FtpError.FILE_NOT_FOUND) -> _NakError:
        """The NAK for a file-system error (PX4 turns ENOENT into FileNotFound, other errnos go as FailErrno)."""
        if isinstance(exc, PathRefusedError):
            return _NakError(FtpError.FAIL_ERRNO, errno.EACCES, f"FTP: refused {path!r}: {exc}")
        if isinstance(exc, FileNotFoundError):
            return _NakError(FtpError.FILE_NOT_FOUND)
        if isinstance(exc, NotADirectoryError):
            return _NakError(not_a_directory)
        if isinstance(exc, IsADirectoryError):
            return _NakError(FtpError.FAIL_ERRNO, errno.EISDIR)
        return _NakError(FtpError.FAIL_ERRNO, (exc.errno or errno.EIO) & 0xFF)

    @staticmethod
    def _ack(request: FtpPayload, data: bytes = b"", *, session: int | None = None) -> FtpPayload:
        return FtpPayload((request.seq + 1) & 0xFFFF, request.session if session is None else session, Opcode.ACK,
                          len(data), request.opcode, 0, request.offset, data)

    @staticmethod
    def _nak(request: FtpPayload, error: FtpError, err: int = 0) -> FtpPayload:
        reply = FtpPayload((request.seq + 1) & 0xFFFF, request.session, Opcode.NAK, 0, request.opcode, 0,
                           request.offset)
        return _nak_payload(reply, error, err)


def _nak_payload(reply: FtpPayload, error: FtpError, err: int = 0) -> FtpPayload:
    data = bytes((error, err)) if error == FtpError.FAIL_ERRNO else bytes((error,))
    return reply._replace(opcode=Opcode.NAK, size=len(data), data=data, burst_complete=0)


def _dirent(entry: DirEntry) -> bytes:
    """One ListDirectory entry: ``F<name>\\t<size>\\0``, ``D<name>\\0`` or ``S\\0`` (skipped: not a file or
    directory, or a name that cannot travel: with a tab or too long for a reply)."""
    name = entry.name.encode("utf-8", "surrogateescape")
    if entry.kind == EntryKind.FILE:
        encoded = DIRENT_FILE + name + b"\t" + str(entry.size_bytes).encode() + b"\x00"
    elif entry.kind == EntryKind.DIRECTORY:
        encoded = DIRENT_DIRECTORY + name + b"\x00"
    else:
        return DIRENT_SKIP + b"\x00"
    if b"\t" in name or len(encoded) > MAX_DATA_LENGTH:
        return DIRENT_SKIP + b"\x00"
    return encoded


# ---- the glue ------------------------------------------------------------------------------------------


class FtpService:
    """FILE_TRANSFER_PROTOCOL in and out for the inbound switch of :mod:`fcu.mavlink.edge`: each request is
    answered to its sender at once; bursts and CRCs go out in :meth:`send_pending`, each control tick."""

    def __init__(self, files: ReadOnlyFiles, send: Callable[[Any], None], statustext: Callable[[int, str], None],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.server = FtpServer(files)
        self.send = send
        self.statustext = statustext
        self.clock = clock  # wall time: a session expires after a client's silence, whatever the vehicle's clock

    def on_message(self, m: Any, now_s: float) -> None:
        client = (m.get_srcSystem(), m.get_srcComponent())
        outcome = self.server.handle(bytes(m.payload), client, self.clock())
        if outcome.refusal is not None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, outcome.refusal)
        if outcome.reply is not None:
            self._send(client, outcome.reply)

    def send_pending(self, budget_s: float = TRANSFER_BUDGET_S, max_packets: int = MAX_PACKETS_PER_TICK) -> int:
        """Burst packets and CRC slices for at most ``budget_s`` of CPU time; the number of packets sent."""
        if self.server.session is None and not self.server.busy:  # no session, no work: most ticks
            return 0
        if self.server.expire(self.clock()):
            log.info("FTP: session closed after %.0f s without a request", self.server.session_timeout_s)
        sent = 0
        ends = time.perf_counter() + budget_s
        for _ in range(max_packets):
            if not self.server.busy:
                break
            out = self.server.step()
            if out is not None:
                self._send(out.client, out.payload)
                sent += 1
            if time.perf_counter() > ends:
                break
        return sent

    def _send(self, client: Hashable, payload: bytes) -> None:
        system, component = client  # type: ignore[misc]
        self.send(mavlink.MAVLink_file_transfer_protocol_message(0, system, component, payload))
