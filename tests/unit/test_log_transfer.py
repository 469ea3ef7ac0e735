"""Log download as a pure machine (fcu.mavlink.log_transfer.LogTransfer) and its pacing (LogService): the list,
the data in 90-byte pieces, the ends, erase, and bad requests answered with a STATUSTEXT, nothing else changed.
"""

from __future__ import annotations

from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink.ftp import MemoryFile
from fcu.mavlink.log_transfer import (
    ALL_BYTES,
    LOG_DATA_BYTES,
    MAX_MESSAGES_PER_TICK,
    LogData,
    LogEntry,
    LogService,
    LogTransfer,
)


@dataclass(frozen=True)
class Log:
    time_utc_s: int
    size_bytes: int
    content: bytes


class MemoryLogs:
    def __init__(self, *contents: bytes) -> None:
        self.logs = [Log(1_700_000_000 + 60 * i, len(c), c) for i, c in enumerate(contents)]
        self.opened = 0

    def list(self):
        return list(self.logs)

    def open(self, log: Log):
        self.opened += 1
        return MemoryFile(log.content)

    def erase_all(self) -> int:
        n, self.logs = len(self.logs), []
        return n


LOG_A = bytes(i % 256 for i in range(1000))
LOG_B = bytes((i * 13) % 256 for i in range(LOG_DATA_BYTES * 3))  # a multiple of 90
LOG_C = b"short"


def run(transfer: LogTransfer, limit: int = 100_000) -> list:
    out = []
    for _ in range(limit):
        if not transfer.busy:
            return out
        out.append(transfer.step())
    raise AssertionError("still busy")


def joined(pieces: list[LogData]) -> bytes:
    offset, data = pieces[0].ofs, b""
    for p in pieces:
        assert p.ofs == offset and p.count == len(p.data) <= LOG_DATA_BYTES
        data += p.data
        offset += p.count
    return data


def test_no_logs_is_one_entry_with_num_logs_0_as_the_spec_asks():
    transfer = LogTransfer(MemoryLogs())
    assert transfer.on_request_list(0, 0xFFFF) is None
    assert run(transfer) == [LogEntry(0, 0, 0, 0, 0)]


def test_the_list_is_one_entry_per_log_with_ids_from_0_oldest_first():
    transfer = LogTransfer(MemoryLogs(LOG_A, LOG_B, LOG_C))
    transfer.on_request_list(0, 0xFFFF)
    assert run(transfer) == [LogEntry(0, 3, 2, 1_700_000_000, 1000), LogEntry(1, 3, 2, 1_700_000_060, 270),
                             LogEntry(2, 3, 2, 1_700_000_120, 5)]
    # a part of the list (a client re-asking the entries it missed)
    transfer.on_request_list(1, 1)
    assert run(transfer) == [LogEntry(1, 3, 1, 1_700_000_060, 270)]


@pytest.mark.parametrize(("start", "end", "said"), [(5, 2, "start 5 > end 2"), (3, 10, "no log from id 3")])
def test_a_list_request_out_of_range_is_said_and_sends_nothing(start, end, said):
    transfer = LogTransfer(MemoryLogs(LOG_A, LOG_B, LOG_C))
    assert said in transfer.on_request_list(start, end)
    assert run(transfer) == []


def test_a_log_goes_out_in_90_byte_pieces_and_the_last_is_shorter():
    store = MemoryLogs(LOG_A, LOG_B, LOG_C)
    transfer = LogTransfer(store)
    transfer.on_request_list(0, 0xFFFF)
    run(transfer)
    assert transfer.on_request_data(0, 0, ALL_BYTES) is None
    pieces = run(transfer)
    assert all(p.id == 0 for p in pieces) and [p.count for p in pieces] == [90] * 11 + [10]
    assert joined(pieces) == LOG_A
    # a range inside (a client's chunk, or a gap it re-asks): just those bytes
    transfer.on_request_data(0, 450, 200)
    part = run(transfer)
    assert part[0].ofs == 450 and joined(part) == LOG_A[450:650]
    assert store.opened == 1  # the file stays open across requests for the same log


def test_a_log_of_whole_pieces_ends_with_a_zero_count_when_asked_past_its_end():
    transfer = LogTransfer(MemoryLogs(LOG_A, LOG_B))
    transfer.on_request_list(0, 0xFFFF)
    run(transfer)
    transfer.on_request_data(1, 0, ALL_BYTES)
    pieces = run(transfer)
    assert joined(pieces) == LOG_B and len(pieces) == 3
    # WHEN asked at or past the end THEN one LOG_DATA with count 0 (the spec's end of log)
    for ofs in (270, 271, 2**32 - 1):
        transfer.on_request_data(1, ofs, 90)
        assert run(transfer) == [LogData(1, ofs, 0, b"")]


def test_a_new_request_replaces_the_one_under_way_and_end_stops_it():
    transfer = LogTransfer(MemoryLogs(LOG_A))
    transfer.on_request_data(0, 0, ALL_BYTES)  # without a list: the list it would have sent
    first = transfer.step()
    assert first.ofs == 0
    transfer.on_request_data(0, 900, ALL_BYTES)
    assert joined(run(transfer)) == LOG_A[900:]
    transfer.on_request_data(0, 0, ALL_BYTES)
    transfer.step()
    transfer.on_request_end()
    assert run(transfer) == []


def test_a_request_for_a_log_that_is_not_listed_is_said_and_changes_nothing():
    transfer = LogTransfer(MemoryLogs(LOG_A))
    transfer.on_request_list(0, 0xFFFF)
    run(transfer)
    transfer.on_request_data(0, 0, 180)
    assert "no log 7 (1 logs)" in transfer.on_request_data(7, 0, ALL_BYTES)
    assert joined(run(transfer)) == LOG_A[:180]  # the request under way goes on
    assert transfer.on_request_data(0, 0, 0) is None and run(transfer) == []  # zero bytes: nothing


def test_erase_is_refused_while_armed_and_otherwise_removes_every_log():
    store = MemoryLogs(LOG_A, LOG_B)
    transfer = LogTransfer(store)
    assert transfer.on_erase(armed=True) == "Log erase refused: armed"
    assert len(store.logs) == 2
    transfer.on_request_data(0, 0, ALL_BYTES)
    assert transfer.on_erase(armed=False) == "Logs erased (2 files)"
    assert store.logs == [] and run(transfer) == []
    transfer.on_request_list(0, 0xFFFF)
    assert run(transfer) == [LogEntry(0, 0, 0, 0, 0)]


def test_a_log_that_cannot_be_read_is_said():
    class Broken(MemoryLogs):
        def open(self, log):
            raise PermissionError(13, "Permission denied")

    transfer = LogTransfer(Broken(LOG_A))
    transfer.on_request_data(0, 0, ALL_BYTES)
    assert run(transfer) == ["Log 0 not readable: Permission denied"]


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.sampled_from(("list", "data", "end")), st.integers(0, 0xFFFF), st.integers(0, 0xFFFF),
                          st.one_of(st.sampled_from((0, 1, 90, 1000, ALL_BYTES)), st.integers(0, 2**32 - 1))),
                max_size=15))
def test_any_requests_give_only_well_formed_messages_of_listed_logs(requests):
    store = MemoryLogs(LOG_A, LOG_B, LOG_C)
    transfer = LogTransfer(store)
    for kind, a, b, c in requests:
        if kind == "list":
            transfer.on_request_list(a, b)
        elif kind == "data":
            transfer.on_request_data(a % 8, c, b)
        else:
            transfer.on_request_end()
        for out in run(transfer):
            if isinstance(out, LogEntry):
                assert out.id < out.num_logs == 3 and out.last_log_num < 3
            else:
                content = store.logs[out.id].content
                assert out.data == content[out.ofs:out.ofs + out.count] and out.count <= LOG_DATA_BYTES
    assert [log.content for log in store.logs] == [LOG_A, LOG_B, LOG_C]


# ---- the glue: paced over ticks ----------------------------------------------------------------------------


class Request:
    def __init__(self, **fields) -> None:
        self.__dict__.update(fields)


def test_a_large_log_goes_out_over_many_ticks_each_within_its_share():
    big = bytes(range(256)) * 4096  # 1 MiB
    sent, texts = [], []
    service = LogService(MemoryLogs(big), sent.append, lambda severity, text: texts.append(text), lambda: False)
    service.on_request_list(Request(start=0, end=0xFFFF), 0.0)
    assert service.send_pending() == 1 and not service.transfer.busy  # the entry
    service.on_request_data(Request(id=0, ofs=0, count=ALL_BYTES), 0.0)
    ticks = 0
    while service.transfer.busy:
        n = service.send_pending()
        assert 0 < n <= MAX_MESSAGES_PER_TICK
        ticks += 1
    pieces = [m for m in sent if m.get_type() == "LOG_DATA"]
    assert ticks >= len(big) // (LOG_DATA_BYTES * MAX_MESSAGES_PER_TICK)
    assert b"".join(bytes(m.data[:m.count]) for m in pieces) == big and texts == []
    assert sent[0].get_type() == "LOG_ENTRY" and sent[0].num_logs == 1 and sent[0].size == len(big)


def test_the_service_says_refusals_and_erases_only_when_disarmed():
    texts, armed = [], [True]
    store = MemoryLogs(LOG_A)
    service = LogService(store, lambda m: None, lambda severity, text: texts.append((severity, text)),
                         lambda: armed[0])
    service.on_erase(Request(target_system=1, target_component=1), 0.0)
    service.on_request_data(Request(id=3, ofs=0, count=10), 0.0)
    armed[0] = False
    service.on_erase(Request(target_system=1, target_component=1), 0.0)
    assert texts == [(mavlink.MAV_SEVERITY_WARNING, "Log erase refused: armed"),
                     (mavlink.MAV_SEVERITY_WARNING, "Log download refused: no log 3 (1 logs)"),
                     (mavlink.MAV_SEVERITY_INFO, "Logs erased (1 files)")]
    assert store.logs == []
