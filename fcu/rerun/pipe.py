"""What the recorder (in the autopilot process) hands the sink process on its stdin.

Messages: kind (1 byte), payload length (u32, little-endian), payload. The first is the
:class:`SinkSetup` (JSON); then, in any order, batches of rows (float64, row-major,
:data:`ROW_WIDTH` wide: the flight sample schema's :data:`~quadrotor.flight_sample.COLUMNS`,
then the wall-clock time the autopilot took the sample), texts and plans (JSON). Nothing here
imports Rerun: the autopilot never does.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from quadrotor.flight_sample import COLUMNS

HEADER = struct.Struct("<cI")
SETUP, ROWS, TEXTS, PLAN = b"S", b"R", b"T", b"P"
ROW_WIDTH = len(COLUMNS) + 1  # a flight sample, then its log time: Unix time when it was taken [s]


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
