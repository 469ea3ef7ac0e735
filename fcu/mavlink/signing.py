"""MAVLink 2 message signing on the autopilot's side, as PX4 does it (``MavlinkSignControl``).

A signed frame ends in 13 bytes: link id (1), timestamp (6, little-endian, 10 us units since
2015-01-01), signature (6) = the first 6 bytes of SHA-256(key + the frame up to the signature).

With a key, an incoming frame is accepted when its signature is right and its timestamp is newer
than the last one from the same (link id, system, component) stream; a stream never seen must not
be more than a minute older than the newest timestamp we know (so old captured traffic cannot be
replayed, also after a restart: the newest timestamp is persisted). Unsigned frames are accepted
only for HEARTBEAT and RADIO_STATUS. Unlike pymavlink's own check, a stream's timestamp moves only
when the signature verifies, so a forged frame cannot lock a sender out.

Pure: no sockets, no files; the caller keeps the key and the timestamp on disk.
"""

from __future__ import annotations

import enum
import hashlib
from dataclasses import dataclass, field

SIGNATURE_BLOCK_LEN = 13
IFLAG_SIGNED = 0x01
ALLOWED_UNSIGNED = frozenset({0, 109})  # HEARTBEAT, RADIO_STATUS (PX4's accept_unsigned)
NEW_STREAM_WINDOW = 60 * 100_000  # 1 minute in 10 us units
EPOCH_2015_S = 1420070400


def timestamp_now(unix_s: float) -> int:
    """The signing timestamp for wall-clock time ``unix_s`` [s since 1970] (10 us units since 2015)."""
    return max(0, int((unix_s - EPOCH_2015_S) * 100_000))


class Verdict(enum.Enum):
    ACCEPTED = "accepted"  # signed and verified
    UNSIGNED_ALLOWED = "unsigned, allowed"  # HEARTBEAT / RADIO_STATUS without a signature
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad signature"
    REPLAY = "old timestamp"  # replayed, or a new stream far in the past


@dataclass
class SigningState:
    key: bytes
    timestamp: int = 0  # the newest timestamp seen or sent (10 us since 2015)
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    counts: dict[Verdict, int] = field(default_factory=lambda: dict.fromkeys(Verdict, 0))

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise ValueError(f"a MAVLink signing key has 32 bytes, got {len(self.key)}")

    def check(self, frame: bytes, message_id: int, system: int, component: int) -> Verdict:
        verdict = self._check(frame, message_id, system, component)
        self.counts[verdict] += 1
        return verdict

    def _check(self, frame: bytes, message_id: int, system: int, component: int) -> Verdict:
        signed = len(frame) > 2 and frame[0] == 0xFD and frame[2] & IFLAG_SIGNED
        if not signed:
            return Verdict.UNSIGNED_ALLOWED if message_id in ALLOWED_UNSIGNED else Verdict.UNSIGNED
        if len(frame) < 12 + SIGNATURE_BLOCK_LEN:
            return Verdict.BAD_SIGNATURE
        link_id = frame[-13]
        timestamp = int.from_bytes(frame[-12:-6], "little")
        if hashlib.sha256(self.key + frame[:-6]).digest()[:6] != frame[-6:]:
            return Verdict.BAD_SIGNATURE
        stream = (link_id, system, component)
        last = self.streams.get(stream)
        if (last is not None and timestamp <= last) or (last is None and timestamp + NEW_STREAM_WINDOW < self.timestamp):
            return Verdict.REPLAY
        self.streams[stream] = timestamp
        self.timestamp = max(self.timestamp, timestamp)
        return Verdict.ACCEPTED


def parse_key(text: str | bytes) -> bytes:
    """A key file's contents: 64 hex digits (optionally with whitespace), or the 32 raw bytes."""
    if isinstance(text, bytes):
        if len(text) == 32:
            return text
        text = text.decode("ascii", "replace")
    digits = "".join(text.split())
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise ValueError("a signing key file holds 64 hex digits (32 bytes)") from None
    if len(key) != 32:
        raise ValueError(f"a signing key has 32 bytes (64 hex digits), got {len(key)}")
    return key
