"""What the recorder (in the autopilot process) hands the sink process on its stdin.

Messages: kind (1 byte), payload length (u32, little-endian), payload. The first is the
:class:`SinkSetup` (JSON); then, in any order, batches of rows of the flight sample schema
(:data:`quadrotor.flight_sample.COLUMNS`, float64, row-major), texts and plans (JSON).
Standard library only: the autopilot never imports Rerun.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

HEADER = struct.Struct("<cI")
SETUP, ROWS, TEXTS, PLAN = b"S", b"R", b"T", b"P"


@dataclass(frozen=True)
class SinkSetup:
    """What the sink process needs besides the batches (sent once, first)."""

    spec: str  # "save:FILE" or "connect:URL"
    recording_id: str
    instance: int
    instances: tuple[int, ...]
    controller: str
    arm_length_m: float
    configuration: str  # "plus" or "cross"
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float


def message(kind: bytes, payload: bytes) -> bytes:
    return HEADER.pack(kind, len(payload)) + payload
