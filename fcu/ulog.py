"""ULog, PX4's flight log format, as bytes: a small writer of our own (docs.px4.io, "ULog File Format").

Pure: every function returns the bytes of one part of the file; whoever writes them owns the file
(:mod:`fcu.flight_log`). A file is::

    header(t0)                           16 bytes: "ULog" 01 12 35, version 1, the start timestamp [us]
    flag_bits()                          'B', right after the header: no compat / incompat flags, nothing appended
    format(topic), info(...), parameter(...)     the definitions section
    add_logged(id, topic), data(id, topic, values), logged_string(...), dropout(ms), sync()   the data section

Each message is a ``uint16 msg_size`` (payload bytes, the header's 3 not counted), a ``uint8 msg_type``
and the payload, little-endian. A topic's format is PX4's ``name:type field;type field;...`` with the
``uint64_t timestamp`` [us] first; data are its fields packed without padding, in that order.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import NamedTuple

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
SYNC_MAGIC = b"\x2f\x73\x13\x20\x25\x0c\xbb\x12"
MAX_PAYLOAD_BYTES = 0xFFFF

# ULog's field types and their struct codes (little-endian, no padding).
TYPE_CODES = {
    "int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I",
    "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d", "bool": "?", "char": "c",
}

# 'L' logged strings: PX4's log levels, as the ASCII digits it writes.
LOG_LEVELS = {"emergency": b"0", "alert": b"1", "critical": b"2", "error": b"3", "warning": b"4", "notice": b"5",
              "info": b"6", "debug": b"7"}


class Field(NamedTuple):
    type: str  # one of TYPE_CODES
    name: str
    count: int = 1  # > 1: an array, type[count]


class Topic:
    """A message format: its name and fields (``uint64_t timestamp`` first), and their packing."""

    def __init__(self, name: str, fields: Sequence[Field]) -> None:
        if not fields or fields[0] != Field("uint64_t", "timestamp"):
            raise ValueError(f"{name}: a ULog topic starts with uint64_t timestamp")
        unknown = [f.type for f in fields if f.type not in TYPE_CODES]
        if unknown:
            raise ValueError(f"{name}: unknown field type(s) {unknown}")
        self.name = name
        self.fields = tuple(fields)
        self.format_text = name + ":" + "".join(
            f"{f.type}{f'[{f.count}]' if f.count > 1 else ''} {f.name};" for f in self.fields)
        self.struct = struct.Struct("<" + "".join(f"{f.count if f.count > 1 else ''}{TYPE_CODES[f.type]}"
                                                  for f in self.fields))
        self.value_count = sum(f.count for f in self.fields)

    @classmethod
    def parse(cls, text: str) -> Topic:
        """A topic from PX4's format text, e.g. ``"vehicle_attitude:uint64_t timestamp;float[4] q;"``."""
        name, _, body = text.partition(":")
        fields = []
        for part in filter(None, body.split(";")):
            type_text, field_name = part.split()
            type_name, _, count = type_text.partition("[")
            fields.append(Field(type_name, field_name, int(count.rstrip("]")) if count else 1))
        return cls(name, fields)


def _message(kind: bytes, payload: bytes) -> bytes:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f"a ULog message holds at most {MAX_PAYLOAD_BYTES} bytes, got {len(payload)}")
    return struct.pack("<HB", len(payload), kind[0]) + payload


def header(start_timestamp_us: int) -> bytes:
    return MAGIC + bytes([VERSION]) + struct.pack("<Q", start_timestamp_us)


def flag_bits() -> bytes:
    """'B': compat_flags[8], incompat_flags[8] (all clear: nothing appended), appended_offsets[3]."""
    return _message(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))


def format_message(topic: Topic) -> bytes:
    return _message(b"F", topic.format_text.encode("ascii"))


def _key_value(kind: bytes, key: str, value: bytes) -> bytes:
    key_bytes = key.encode("ascii")
    return _message(kind, bytes([len(key_bytes)]) + key_bytes + value)


def info(name: str, value: str | int | float) -> bytes:
    """'I': a string as ``char[len] name``, an int as ``int32_t name``, a float as ``float name``."""
    if isinstance(value, str):
        data = value.encode("utf-8")
        return _key_value(b"I", f"char[{len(data)}] {name}", data)
    if isinstance(value, bool | int):
        return _key_value(b"I", f"int32_t {name}", struct.pack("<i", int(value)))
    return _key_value(b"I", f"float {name}", struct.pack("<f", value))


def parameter(name: str, value: float, integer: bool) -> bytes:
    """'P': a parameter as PX4 logs it, ``int32_t NAME`` or ``float NAME``."""
    if integer:
        return _key_value(b"P", f"int32_t {name}", struct.pack("<i", int(value)))
    return _key_value(b"P", f"float {name}", struct.pack("<f", value))


def add_logged(msg_id: int, topic: Topic, multi_id: int = 0) -> bytes:
    """'A': ``msg_id`` carries ``topic`` (instance ``multi_id``) in the data messages from here on."""
    return _message(b"A", struct.pack("<BH", multi_id, msg_id) + topic.name.encode("ascii"))


def data(msg_id: int, topic: Topic, values: Sequence) -> bytes:
    """'D': one sample of ``topic`` (its fields' values, arrays flattened, the timestamp [us] first)."""
    return _message(b"D", struct.pack("<H", msg_id) + topic.struct.pack(*values))


def logged_string(level: str, timestamp_us: int, text: str) -> bytes:
    """'L': a line of the autopilot's log (PX4 logs its STATUSTEXTs so), ``level`` one of LOG_LEVELS."""
    return _message(b"L", LOG_LEVELS[level] + struct.pack("<Q", timestamp_us) + text.encode("utf-8"))


def dropout(duration_ms: int) -> bytes:
    """'O': samples were lost for ``duration_ms`` (the writer could not keep up)."""
    return _message(b"O", struct.pack("<H", max(0, min(0xFFFF, duration_ms))))


def sync() -> bytes:
    """'S': a marker a reader can resynchronise on after a damaged part."""
    return _message(b"S", SYNC_MAGIC)
