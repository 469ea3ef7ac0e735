"""MAVLink FTP as a pure machine (fcu.mavlink.ftp.FtpServer): every opcode, the retry rule, bursts, sessions,
and bad input (unknown opcode, bad session, offsets past the end, paths out of the root, truncated payloads).

The file system is in memory (:class:`MemoryFiles`); each test builds requests as a client would and reads
the replies back with :meth:`FtpPayload.decode`.
"""

from __future__ import annotations

import errno
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcu.mavlink.ftp import (
    BURST_CHUNK_BYTES,
    MAX_DATA_LENGTH,
    PAYLOAD_LENGTH,
    WRITE_OPCODES,
    DirEntry,
    EntryKind,
    FtpError,
    FtpPayload,
    FtpServer,
    MemoryFile,
    Opcode,
    PathRefusedError,
    crc32_mavlink,
    split_path,
)

CLIENT = (255, 190)


class MemoryFiles:
    """A read-only file system of nested dicts (directory) and bytes (file); counts open files."""

    def __init__(self, tree: dict) -> None:
        self.tree = tree
        self.open_files = 0

    def _node(self, parts):
        node = self.tree
        for i, name in enumerate(parts):
            if not isinstance(node, dict):
                raise NotADirectoryError(errno.ENOTDIR, "not a directory", "/".join(parts[:i]))
            if name not in node:
                raise FileNotFoundError(errno.ENOENT, "not found", "/".join(parts[:i + 1]))
            node = node[name]
        return node

    def list_directory(self, parts):
        node = self._node(parts)
        if not isinstance(node, dict):
            raise NotADirectoryError(errno.ENOTDIR, "not a directory", "/".join(parts))
        return [DirEntry(n, EntryKind.DIRECTORY) if isinstance(v, dict) else
                DirEntry(n, EntryKind.OTHER) if v is None else DirEntry(n, EntryKind.FILE, len(v))
                for n, v in sorted(node.items())]

    def open(self, parts):
        node = self._node(parts)
        if isinstance(node, dict):
            raise IsADirectoryError(errno.EISDIR, "is a directory", "/".join(parts))
        if node is None:
            raise PathRefusedError("not a regular file")
        files = self

        class Counted(MemoryFile):
            def close(self) -> None:
                files.open_files -= 1

        self.open_files += 1
        return Counted(node)


BIG = bytes(i * 7 % 251 for i in range(100_000))
TREE = {
    "params.json": b'{"MIS_TAKEOFF_ALT": 2.5}',
    "log": {"2024-01-01": {"12_00_00.ulg": BIG, "empty.ulg": b""}, "link": None},
    "empty": {},
}


def make_server(tree: dict | None = None, **options) -> tuple[FtpServer, MemoryFiles]:
    files = MemoryFiles(TREE if tree is None else tree)
    return FtpServer(files, **options), files


def request(seq: int, opcode: int, data: bytes = b"", *, offset: int = 0, session: int = 0,
            size: int | None = None) -> bytes:
    return FtpPayload(seq, session, opcode, len(data) if size is None else size, 0, 0, offset, data).encode()


def ask(server: FtpServer, raw: bytes, now_s: float = 0.0, client=CLIENT) -> FtpPayload:
    outcome = server.handle(raw, client, now_s)
    assert outcome.reply is not None, "no reply"
    assert len(outcome.reply) == PAYLOAD_LENGTH
    return FtpPayload.decode(outcome.reply)


def nak(reply: FtpPayload) -> tuple[int, ...]:
    assert reply.opcode == Opcode.NAK, f"expected a NAK, got {reply}"
    assert reply.size == len(reply.data) in (1, 2)
    return tuple(reply.data)


def listing(server: FtpServer, path: str) -> list[bytes]:
    """Every entry of ``path``, paging by entry index as MAVSDK does, until the NAK EOF."""
    entries: list[bytes] = []
    seq = 0
    while True:
        reply = ask(server, request(seq, Opcode.LIST_DIRECTORY, path.encode() + b"\0", offset=len(entries)))
        seq += 1
        if reply.opcode == Opcode.NAK:
            assert nak(reply) == (FtpError.EOF,)
            return entries
        assert reply.opcode == Opcode.ACK and reply.size > 0
        entries += reply.data.rstrip(b"\0").split(b"\0")


def drain(server: FtpServer, limit: int = 100_000) -> list[FtpPayload]:
    out = []
    for _ in range(limit):
        if not server.busy:
            return out
        packet = server.step()
        if packet is not None:
            assert packet.client == CLIENT and len(packet.payload) == PAYLOAD_LENGTH
            out.append(FtpPayload.decode(packet.payload))
    raise AssertionError("still busy")


# ---- the payload ------------------------------------------------------------------------------------


def test_the_payload_round_trips_and_its_header_is_12_little_endian_bytes():
    p = FtpPayload(0x1234, 0, Opcode.READ_FILE, 3, 0, 1, 0x01020304, b"abc")
    raw = p.encode()
    assert len(raw) == 251 and raw[:12] == bytes([0x34, 0x12, 0, 5, 3, 0, 1, 0, 4, 3, 2, 1]) and raw[12:15] == b"abc"
    assert FtpPayload.decode(raw) == p
    # MAVLink 2 trims trailing zeros: a short payload (header and data) decodes the same
    assert FtpPayload.decode(raw[:15]) == p
    with pytest.raises(ValueError):
        FtpPayload.decode(raw[:11])


def test_mavlink_crc32_is_px4s_table_crc_from_zero_without_final_xor():
    # the reference: PX4's generate_crc.py (reflected 0xEDB88320, register from 0, no final xor)
    table = []
    for i in range(256):
        k = i
        for _ in range(8):
            k = (k >> 1) ^ 0xEDB88320 if k & 1 else k >> 1
        table.append(k)

    def reference(data: bytes) -> int:
        crc = 0
        for b in data:
            crc = (crc >> 8) ^ table[(crc & 0xFF) ^ b]
        return crc

    for data in (b"", b"123456789", BIG[:1000]):
        assert crc32_mavlink(data) == reference(data)
    assert crc32_mavlink(BIG[500:], crc32_mavlink(BIG[:500])) == crc32_mavlink(BIG)  # in parts


@pytest.mark.parametrize(("text", "parts"), [("/", ()), ("", ()), ("/log/a.ulg", ("log", "a.ulg")),
                                              ("log//./a.ulg/", ("log", "a.ulg")), ("@PARAM/param.pck", ("@PARAM", "param.pck"))])
def test_paths_are_names_below_the_root_and_a_leading_slash_is_the_root(text, parts):
    assert split_path(text) == parts


@pytest.mark.parametrize("text", ["..", "/../etc/passwd", "log/../../x", "log/.."])
def test_dot_dot_is_refused_anywhere(text):
    with pytest.raises(PathRefusedError):
        split_path(text)


# ---- opcodes ------------------------------------------------------------------------------------------


def test_none_is_acked_with_the_next_sequence_number():
    server, _ = make_server()
    reply = ask(server, request(41, Opcode.NONE))
    assert (reply.seq, reply.opcode, reply.req_opcode, reply.size) == (42, Opcode.ACK, Opcode.NONE, 0)
    assert ask(server, request(0xFFFF, Opcode.NONE)).seq == 0  # wraps


def test_list_directory_gives_files_with_sizes_directories_and_skipped_entries():
    server, _ = make_server()
    # GIVEN the root and the log directory WHEN listed THEN PX4's entry formats, sorted by name
    assert listing(server, "/") == [b"Dempty", b"Dlog", b"Fparams.json\t24"]
    assert listing(server, "/log") == [b"D2024-01-01", b"S"]  # a link is a skipped entry
    assert listing(server, "log/2024-01-01") == [b"F12_00_00.ulg\t100000", b"Fempty.ulg\t0"]


def test_an_empty_directory_and_an_offset_past_the_end_are_eof():
    server, _ = make_server()
    assert nak(ask(server, request(0, Opcode.LIST_DIRECTORY, b"/empty"))) == (FtpError.EOF,)
    assert nak(ask(server, request(1, Opcode.LIST_DIRECTORY, b"/", offset=3))) == (FtpError.EOF,)
    assert nak(ask(server, request(2, Opcode.LIST_DIRECTORY, b"/", offset=2**32 - 1))) == (FtpError.EOF,)


def test_a_long_directory_is_paged_by_entry_index_without_losing_or_repeating_one():
    names = {f"flight_{i:04d}_with_a_long_name.ulg": bytes(i) for i in range(100)}
    server, _ = make_server({"log": names})
    first = ask(server, request(0, Opcode.LIST_DIRECTORY, b"/log"))
    assert 0 < first.size <= MAX_DATA_LENGTH and first.data.endswith(b"\0")
    entries = listing(server, "/log")
    assert entries == [f"F{n}\t{len(v)}".encode() for n, v in sorted(names.items())]


def test_a_name_too_long_for_a_reply_is_a_skipped_entry_not_the_end_of_the_listing():
    server, _ = make_server({"d": {"a" * 300: b"x", "b.txt": b"yy"}})
    assert listing(server, "d") == [b"S", b"Fb.txt\t2"]


@pytest.mark.parametrize(("path", "expected"), [
    (b"/nothing", (FtpError.FILE_NOT_FOUND,)),
    (b"/params.json", (FtpError.FILE_NOT_FOUND,)),  # a file, not a directory (PX4: opendir fails)
    (b"/../etc", (FtpError.FAIL_ERRNO, errno.EACCES)),
])
def test_list_directory_errors(path, expected):
    server, _ = make_server()
    assert nak(ask(server, request(0, Opcode.LIST_DIRECTORY, path))) == expected


def test_a_path_out_of_the_root_is_refused_and_said():
    server, _ = make_server()
    outcome = server.handle(request(0, Opcode.OPEN_FILE_RO, b"../../etc/passwd"), CLIENT, 0.0)
    assert nak(FtpPayload.decode(outcome.reply)) == (FtpError.FAIL_ERRNO, errno.EACCES)
    assert outcome.refusal is not None and "../../etc/passwd" in outcome.refusal
    assert server.session is None


def test_open_gives_the_size_in_session_0_and_read_gives_the_bytes():
    server, files = make_server()
    opened = ask(server, request(3, Opcode.OPEN_FILE_RO, b"/log/2024-01-01/12_00_00.ulg\0"))
    assert (opened.opcode, opened.session, opened.size) == (Opcode.ACK, 0, 4)
    assert struct.unpack("<I", opened.data) == (len(BIG),) and files.open_files == 1
    # WHEN read at offsets with the sizes a client asks THEN exactly those bytes (0: as many as fit)
    for seq, (offset, size) in enumerate([(0, 239), (1000, 10), (99_990, 239), (5, 0)], start=4):
        reply = ask(server, request(seq, Opcode.READ_FILE, offset=offset, size=size))
        want = BIG[offset:offset + (size or MAX_DATA_LENGTH)]
        assert (reply.opcode, reply.offset, reply.data) == (Opcode.ACK, offset, want)
    assert nak(ask(server, request(9, Opcode.READ_FILE, offset=len(BIG), size=10))) == (FtpError.EOF,)
    assert nak(ask(server, request(10, Opcode.READ_FILE, offset=2**32 - 1, size=10))) == (FtpError.EOF,)
    # a read in another session id: InvalidSession, the open session untouched
    assert nak(ask(server, request(11, Opcode.READ_FILE, session=1, size=10))) == (FtpError.INVALID_SESSION,)
    assert ask(server, request(12, Opcode.TERMINATE_SESSION)).opcode == Opcode.ACK
    assert files.open_files == 0


def test_one_session_at_a_time_as_px4():
    server, files = make_server()
    assert ask(server, request(0, Opcode.OPEN_FILE_RO, b"params.json")).opcode == Opcode.ACK
    assert nak(ask(server, request(1, Opcode.OPEN_FILE_RO, b"log/2024-01-01/empty.ulg"))) == \
        (FtpError.NO_SESSIONS_AVAILABLE,)
    # ResetSessions closes whatever is open (always ACKed), then a new open works
    assert ask(server, request(2, Opcode.RESET_SESSIONS)).opcode == Opcode.ACK
    assert ask(server, request(3, Opcode.RESET_SESSIONS)).opcode == Opcode.ACK
    assert ask(server, request(4, Opcode.OPEN_FILE_RO, b"log/2024-01-01/empty.ulg")).opcode == Opcode.ACK
    assert files.open_files == 1


def test_reads_and_terminate_without_a_session_are_invalid_session():
    server, _ = make_server()
    assert nak(ask(server, request(0, Opcode.READ_FILE, size=10))) == (FtpError.INVALID_SESSION,)
    assert nak(ask(server, request(1, Opcode.TERMINATE_SESSION))) == (FtpError.INVALID_SESSION,)
    assert nak(ask(server, request(2, Opcode.BURST_READ_FILE, size=239))) == (FtpError.INVALID_SESSION,)
    assert not server.busy


@pytest.mark.parametrize(("path", "expected"), [
    (b"/nothing.bin", (FtpError.FILE_NOT_FOUND,)),
    (b"@PARAM/param.pck", (FtpError.FILE_NOT_FOUND,)),  # MAVProxy's first question: PX4 has no such file
    (b"/log", (FtpError.FAIL_ERRNO, errno.EISDIR)),
    (b"/log/link", (FtpError.FAIL_ERRNO, errno.EACCES)),
    (b"/params.json/x", (FtpError.FILE_NOT_FOUND,)),
])
def test_open_errors_open_no_session(path, expected):
    server, files = make_server()
    assert nak(ask(server, request(0, Opcode.OPEN_FILE_RO, path))) == expected
    assert server.session is None and files.open_files == 0


def test_a_burst_streams_the_file_in_35_kb_bursts_and_ends_with_eof_at_its_size():
    server, _ = make_server()
    ask(server, request(10, Opcode.OPEN_FILE_RO, b"log/2024-01-01/12_00_00.ulg"))
    received = bytearray()
    seq, bursts = 11, 0
    while True:
        # WHEN a burst is asked from where we are THEN no direct reply: packets come from step()
        assert server.handle(request(seq, Opcode.BURST_READ_FILE, offset=len(received), size=239), CLIENT, 0.0) \
            .reply is None
        packets = drain(server)
        bursts += 1
        assert [p.seq for p in packets] == [(seq + 1 + i) & 0xFFFF for i in range(len(packets))]
        for p in packets[:-1]:
            assert (p.opcode, p.req_opcode, p.burst_complete, p.offset) == \
                (Opcode.ACK, Opcode.BURST_READ_FILE, 0, len(received))
            received += p.data
        last = packets[-1]
        seq = last.seq + 1
        if last.opcode == Opcode.NAK:  # the end: EOF at the file's size
            assert nak(last) == (FtpError.EOF,) and last.offset == len(BIG)
            break
        assert last.burst_complete == 1 and last.offset == len(received)
        received += last.data
        assert BURST_CHUNK_BYTES < sum(p.size for p in packets) <= BURST_CHUNK_BYTES + MAX_DATA_LENGTH
    assert bytes(received) == BIG and bursts == 3


def test_a_burst_past_the_end_is_one_eof_and_terminate_stops_a_burst():
    server, _ = make_server()
    ask(server, request(0, Opcode.OPEN_FILE_RO, b"params.json"))
    server.handle(request(1, Opcode.BURST_READ_FILE, offset=10_000), CLIENT, 0.0)
    [only] = drain(server)
    assert nak(only) == (FtpError.EOF,) and only.seq == 2
    ask(server, request(3, Opcode.RESET_SESSIONS))
    ask(server, request(4, Opcode.OPEN_FILE_RO, b"log/2024-01-01/12_00_00.ulg"))
    server.handle(request(5, Opcode.BURST_READ_FILE), CLIENT, 0.0)
    assert server.step() is not None
    assert ask(server, request(6, Opcode.TERMINATE_SESSION)).opcode == Opcode.ACK
    assert not server.busy and server.step() is None


def test_crc32_of_a_small_file_is_answered_at_once_and_of_a_large_one_over_several_steps():
    server, files = make_server()
    small = ask(server, request(0, Opcode.CALC_FILE_CRC32, b"/params.json"))
    assert struct.unpack("<I", small.data) == (crc32_mavlink(TREE["params.json"]),)
    # GIVEN a file larger than a slice WHEN its CRC is asked THEN no reply yet, it comes from step()
    server, files = make_server(crc_slice_bytes=4096)
    outcome = server.handle(request(0, Opcode.CALC_FILE_CRC32, b"log/2024-01-01/12_00_00.ulg"), CLIENT, 0.0)
    assert outcome.reply is None and server.busy
    # ... the client asking again meanwhile does not restart it
    assert server.step() is None
    assert server.handle(request(0, Opcode.CALC_FILE_CRC32, b"log/2024-01-01/12_00_00.ulg"), CLIENT, 0.0).reply is None
    replies = drain(server)
    assert len(replies) == 1 and replies[0].seq == 1 and replies[0].req_opcode == Opcode.CALC_FILE_CRC32
    assert struct.unpack("<I", replies[0].data) == (crc32_mavlink(BIG),)
    assert files.open_files == 0
    # ... and its reply is what a retry gets from then on
    assert ask(server, request(0, Opcode.CALC_FILE_CRC32, b"log/2024-01-01/12_00_00.ulg")) == replies[0]


def test_another_request_cancels_a_crc_under_way():
    server, files = make_server(crc_slice_bytes=4096)
    server.handle(request(0, Opcode.CALC_FILE_CRC32, b"log/2024-01-01/12_00_00.ulg"), CLIENT, 0.0)
    assert ask(server, request(5, Opcode.NONE)).opcode == Opcode.ACK
    assert not server.busy and files.open_files == 0


@pytest.mark.parametrize("opcode", sorted(WRITE_OPCODES))
def test_every_write_is_refused_file_protected_and_changes_nothing(opcode):
    tree = {"params.json": b"keep", "log": {}}
    server, _ = make_server(tree)
    data = b"params.json\0new.json\0" if opcode == Opcode.RENAME else b"params.json"
    assert nak(ask(server, request(0, opcode, data))) == (FtpError.FILE_PROTECTED,)
    assert tree == {"params.json": b"keep", "log": {}} and server.session is None


@pytest.mark.parametrize("opcode", [16, 99, 127, Opcode.ACK, Opcode.NAK, 255])
def test_an_unknown_opcode_is_unknown_command(opcode):
    server, _ = make_server()
    reply = ask(server, request(7, opcode))
    assert nak(reply) == (FtpError.UNKNOWN_COMMAND,) and reply.req_opcode == opcode and reply.seq == 8


def test_a_size_beyond_239_is_invalid_data_size():
    server, _ = make_server()
    raw = bytearray(request(0, Opcode.OPEN_FILE_RO, b"params.json"))
    raw[4] = 240
    assert nak(ask(server, bytes(raw))) == (FtpError.INVALID_DATA_SIZE,)
    assert server.session is None


def test_a_truncated_payload_is_not_answered():
    server, _ = make_server()
    assert server.handle(b"\x01\x00\x00\x04", CLIENT, 0.0).reply is None
    assert server.handle(b"", CLIENT, 0.0).reply is None


# ---- the retry rule and sessions -------------------------------------------------------------------------


def test_a_repeated_request_gets_the_same_reply_without_doing_it_again():
    server, files = make_server()
    raw = request(5, Opcode.OPEN_FILE_RO, b"params.json")
    first = ask(server, raw)
    # WHEN the client did not hear the ACK and sends the same open again THEN the same ACK, not NoSessions
    assert ask(server, raw) == first and files.open_files == 1
    # ... and a repeated terminate the same ACK, not InvalidSession
    close = request(6, Opcode.TERMINATE_SESSION)
    assert ask(server, close).opcode == Opcode.ACK
    assert ask(server, close).opcode == Opcode.ACK and files.open_files == 0


def test_the_same_sequence_number_with_another_request_is_a_new_request():
    # MAVSDK starts every operation at seq 0: a seq-only rule would answer its CRC with the last listing
    server, _ = make_server()
    ask(server, request(0, Opcode.LIST_DIRECTORY, b"/"))
    crc = ask(server, request(0, Opcode.CALC_FILE_CRC32, b"params.json"))
    assert crc.req_opcode == Opcode.CALC_FILE_CRC32 and crc.opcode == Opcode.ACK


def test_the_same_bytes_from_another_client_are_a_new_request():
    server, _ = make_server()
    raw = request(0, Opcode.OPEN_FILE_RO, b"params.json")
    assert ask(server, raw, client=(1, 1)).opcode == Opcode.ACK
    assert nak(ask(server, raw, client=(2, 1))) == (FtpError.NO_SESSIONS_AVAILABLE,)


def test_a_session_idle_for_10_s_is_closed():
    server, files = make_server()
    ask(server, request(0, Opcode.OPEN_FILE_RO, b"params.json"), now_s=100.0)
    assert not server.expire(109.9) and server.session is not None
    ask(server, request(1, Opcode.READ_FILE, size=4), now_s=105.0)  # activity keeps it
    assert not server.expire(114.9)
    assert server.expire(115.1) and server.session is None and files.open_files == 0
    assert ask(server, request(2, Opcode.OPEN_FILE_RO, b"params.json"), now_s=116.0).opcode == Opcode.ACK


# ---- anything at all ----------------------------------------------------------------------------------------


@settings(max_examples=400, deadline=None, derandomize=True)
@given(st.lists(st.one_of(
    st.binary(max_size=260),
    st.builds(lambda seq, session, op, size, offset, data: FtpPayload(seq, session, op, size, 0, 0, offset,
                                                                      data).encode(),
              st.integers(0, 0xFFFF), st.sampled_from((0, 0, 1, 255)), st.one_of(st.sampled_from(list(Opcode)),
                                                                                 st.integers(0, 255)),
              st.integers(0, 255), st.one_of(st.sampled_from((0, 1, 239, 35_000, 100_000, 2**32 - 1)),
                                             st.integers(0, 2**32 - 1)),
              st.one_of(st.sampled_from((b"/", b"params.json", b"log/2024-01-01/12_00_00.ulg", b"../x", b"/log",
                                         b"log/link", b"\xff\xfe")), st.binary(max_size=239))),
), min_size=1, max_size=20))
def test_any_requests_get_a_well_formed_answer_and_change_no_file(raws):
    tree = {"params.json": b'{"A": 1}', "log": {"2024-01-01": {"12_00_00.ulg": BIG[:5000]}, "link": None}}
    server, files = make_server(tree, crc_slice_bytes=1024)
    for raw in raws:
        outcome = server.handle(raw, CLIENT, 0.0)
        if outcome.reply is not None:
            req, reply = FtpPayload.decode(raw), FtpPayload.decode(outcome.reply)
            assert reply.seq == (req.seq + 1) & 0xFFFF and reply.req_opcode == req.opcode
            assert reply.opcode in (Opcode.ACK, Opcode.NAK) and reply.size <= MAX_DATA_LENGTH
        for _ in range(50):
            server.step()
    server.handle(request(0xFFFF, Opcode.RESET_SESSIONS), CLIENT, 0.0)
    drain(server)
    assert tree == {"params.json": b'{"A": 1}', "log": {"2024-01-01": {"12_00_00.ulg": BIG[:5000]}, "link": None}}
    assert files.open_files == 0


# ---- the glue: answers to the sender, bursts paced over ticks ------------------------------------------------


class FakeMessage:
    """What FtpService reads of a pymavlink FILE_TRANSFER_PROTOCOL message."""

    def __init__(self, payload: bytes, system: int = 255, component: int = 190) -> None:
        self.payload = list(payload)
        self._src = (system, component)

    def get_srcSystem(self) -> int:  # noqa: N802 (pymavlink's name)
        return self._src[0]

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._src[1]


def test_the_service_answers_the_sender_and_paces_a_burst_over_ticks():
    from fcu.mavlink.ftp import MAX_PACKETS_PER_TICK, FtpService

    sent, texts = [], []
    service = FtpService(MemoryFiles(TREE), sent.append, lambda severity, text: texts.append(text), clock=lambda: 0.0)
    service.on_message(FakeMessage(request(0, Opcode.OPEN_FILE_RO, b"log/2024-01-01/12_00_00.ulg"), 42, 7), 0.0)
    [opened] = sent
    assert (opened.target_system, opened.target_component) == (42, 7)
    assert FtpPayload.decode(bytes(opened.payload)).opcode == Opcode.ACK
    sent.clear()
    service.on_message(FakeMessage(request(1, Opcode.BURST_READ_FILE), 42, 7), 0.0)
    assert sent == []  # the burst goes out in the ticks
    ticks = 0
    while service.server.busy:
        n = service.send_pending()
        assert 0 < n <= MAX_PACKETS_PER_TICK
        ticks += 1
    packets = [FtpPayload.decode(bytes(m.payload)) for m in sent]
    assert ticks >= len(packets) / MAX_PACKETS_PER_TICK and packets[-1].burst_complete == 1
    assert b"".join(p.data for p in packets) == BIG[:sum(p.size for p in packets)]
    service.on_message(FakeMessage(request(2, Opcode.LIST_DIRECTORY, b"/log/../..")), 0.0)
    assert texts == ["FTP: refused '/log/../..': '..' is not allowed"]
