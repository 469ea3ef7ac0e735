"""Wire format of the samples on the bus (little-endian, fixed size, version 1).

Version 1 grows by new kinds on new keys only (SENSORS and FAILURE were added so): a sample of a
kind keeps its layout for the life of the version, so an older receiver never meets a layout it
does not know (it does not subscribe to the new keys), and a newer one works with an older peer
(it simply never receives the new kinds).

Every sample starts with the same 16-byte header::

    u8  magic    0x51 ('Q')
    u8  version  WIRE_VERSION
    u8  kind     Kind
    u8  flags    per kind (below)
    u32 seq      the sender's sequence number (a state's tick; a command echoes the state's)
    f64 time_s   vehicle time [s]

then the body of its kind, all f64 (SI units, world ENU / body FLU, as in the pure core):

    STATE    (sim -> fcu, quad/<id>/state)     position (3), velocity (3), attitude quaternion
             w x y z (4), body rates (3), rotor speeds (4) [rad/s];
             flags: 1 on the ground, 2 lockstep (the sim waits for a command to this tick),
             4 a motor failure applied (a FAILURE sample's factors other than healthy; the autopilot
             sends its injection again while this differs from it)
    ROTORS   (fcu -> sim, quad/<id>/rotors)    rotor speed commands (4) [rad/s];
             flags: 1 the autopilot's safe output replaced the law's
    DISTURB  (-> sim, quad/<id>/sim/disturbance) Eq. 30: linear amplitude (3) [m/s^2],
             angular amplitude (3) [rad/s^2], frequency [rad/s], phase [rad]
    SENSORS  (sim -> fcu, quad/<id>/sensors)   battery: voltage [V], current [A], consumed [mAh],
             state of charge [0, 1]; accelerometer: specific force, body FLU (3) [m/s^2]; gyroscope:
             body rates FLU (3) [rad/s]; barometer: altitude above the start plane [m];
             flags: 1 battery present (at the position rate: sim/sensors.py, sim/battery.py)
    FAILURE  (fcu -> sim, quad/<id>/sim/failure) motor thrust factors (4) in [0, 1] (1 healthy,
             0 off; sim/failures.py)
    BUSY     (fcu -> sim, quad/<id>/busy and the local link) no body: a lockstep autopilot still at
             work (a long tick, a plan in it, a long service between ticks), sent every BUSY_PERIOD_S
             while it is; seq: the latest state it took. A vehicle waits on for it, where it would
             free-run after its wall-time bound otherwise (sim/node.py)

A sample that is too short, has another magic or version, or a non-finite number where the
kind forbids it is rejected with :class:`WireError` (the receiver counts it and keeps its last
good value).

Batches (a process serving several vehicles: one sample per direction per process pair per tick,
on the keys ``quad/fleet/<p>/...`` of :class:`bus.session.FleetKeys`, ``p`` the vehicle process's
first instance) carry the per-vehicle samples above, each in its own layout, behind an 8-byte
header and a vehicle instance each::

    u8  magic    0x51
    u8  version  WIRE_VERSION
    u8  kind     STATE_BATCH, ROTOR_BATCH or SENSOR_BATCH
    u8  0
    u32 count    entries
    count x (u32 instance, one STATE / ROTORS / SENSORS sample of that vehicle)

    STATE_BATCH  (sim -> fcu, quad/fleet/<p>/states)   every vehicle of the vehicle process
    ROTOR_BATCH  (fcu -> sim, quad/fleet/<p>/rotors)   the answers of one autopilot process to it
    SENSOR_BATCH (sim -> fcu, quad/fleet/<p>/sensors)  every vehicle's sensors, at the sensor rate

A batch whose header or size is wrong is rejected whole (:func:`split_batch`); an entry is decoded
by its kind's own decoder, so a malformed entry is rejected alone and the others are kept.
"""

from __future__ import annotations

import enum
import math
import struct
from typing import NamedTuple

from quadrotor.rotation import Quat
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3

MAGIC = 0x51
WIRE_VERSION = 1

_HEADER = struct.Struct("<BBBBId")
_STATE = struct.Struct("<BBBBId17d")
_ROTORS = struct.Struct("<BBBBId4d")
_DISTURB = struct.Struct("<BBBBId8d")
_SENSORS = struct.Struct("<BBBBId11d")
_FAILURE = struct.Struct("<BBBBId4d")
STATE_SIZE, ROTORS_SIZE = _STATE.size, _ROTORS.size  # bytes of the two samples a lockstep tick exchanges


class Kind(enum.IntEnum):
    STATE = 1
    ROTORS = 2
    DISTURB = 3
    SENSORS = 4
    FAILURE = 5
    STATE_BATCH = 6
    ROTOR_BATCH = 7
    SENSOR_BATCH = 8
    BUSY = 9


_BATCH = struct.Struct("<BBBBI")
_INSTANCE = struct.Struct("<I")
# A batch's kind -> the size of one entry (its instance and its sample)
_BATCH_ENTRY_SIZE = {Kind.STATE_BATCH: _INSTANCE.size + _STATE.size,
                     Kind.ROTOR_BATCH: _INSTANCE.size + _ROTORS.size,
                     Kind.SENSOR_BATCH: _INSTANCE.size + _SENSORS.size}


STATE_ON_GROUND = 1
STATE_LOCKSTEP = 2
STATE_MOTOR_FAILURE = 4
ROTORS_SAFE_OUTPUT = 1
SENSORS_BATTERY = 1


# The hot path's bound methods and constants (a lockstep tick encodes and decodes a state and a command)
_STATE_PACK, _STATE_UNPACK = _STATE.pack, _STATE.unpack
_ROTORS_PACK, _ROTORS_UNPACK = _ROTORS.pack, _ROTORS.unpack
_KIND_STATE, _KIND_ROTORS, _KIND_SENSORS = int(Kind.STATE), int(Kind.ROTORS), int(Kind.SENSORS)  # an IntEnum packs slower
_STATE_HEAD, _ROTORS_HEAD = (MAGIC, WIRE_VERSION, _KIND_STATE), (MAGIC, WIRE_VERSION, _KIND_ROTORS)
_new = tuple.__new__
_SEQ = struct.Struct("<I")
_isfinite = math.isfinite


class WireError(ValueError):
    """A sample that cannot be decoded."""


class StateSample(NamedTuple):
    seq: int
    time_s: float
    vehicle: VehicleState
    rotor_speed_rad_s: tuple
    on_ground: bool
    lockstep: bool
    motor_failure: bool  # the vehicle turns a motor slower than commanded (an injected failure it applies)


class RotorSample(NamedTuple):
    seq: int
    time_s: float
    rotor_speed_rad_s: tuple
    safe_output: bool


class DisturbanceSample(NamedTuple):
    seq: int
    time_s: float
    linear_amplitude_m_s2: Vec3
    angular_amplitude_rad_s2: Vec3
    frequency_rad_s: float
    phase_rad: float


class SensorSample(NamedTuple):
    seq: int
    time_s: float
    battery_voltage_v: float
    battery_current_a: float
    battery_consumed_mah: float
    battery_soc: float
    specific_force_m_s2: Vec3  # body FLU
    body_rate_rad_s: Vec3  # body FLU (the gyroscope's, with its noise)
    baro_altitude_m: float  # above the start plane
    battery_present: bool


class FailureSample(NamedTuple):
    seq: int
    time_s: float
    motor_thrust_factor: tuple  # (4) in [0, 1]


def encode_state(seq: int, time_s: float, vehicle: VehicleState, rotors: tuple, on_ground: bool, lockstep: bool,
                 motor_failure: bool = False) -> bytes:
    p, v, q, w = vehicle
    flags = ((STATE_ON_GROUND if on_ground else 0) | (STATE_LOCKSTEP if lockstep else 0)
             | (STATE_MOTOR_FAILURE if motor_failure else 0))
    return _STATE_PACK(MAGIC, WIRE_VERSION, _KIND_STATE, flags, seq & 0xFFFFFFFF, time_s, *p, *v, *q, *w, *rotors)


def encode_rotors(seq: int, time_s: float, rotors: tuple, safe_output: bool = False) -> bytes:
    return _ROTORS_PACK(MAGIC, WIRE_VERSION, _KIND_ROTORS, ROTORS_SAFE_OUTPUT if safe_output else 0,
                        seq & 0xFFFFFFFF, time_s, *rotors)


def encode_disturbance(seq: int, time_s: float, linear: Vec3, angular: Vec3, frequency_rad_s: float, phase_rad: float) -> bytes:
    return _DISTURB.pack(MAGIC, WIRE_VERSION, Kind.DISTURB, 0, seq & 0xFFFFFFFF, time_s, *linear, *angular,
                         frequency_rad_s, phase_rad)


def sample_seq(data: bytes) -> int | None:
    """The sequence number in a sample's header (a state's tick), without decoding it; None if it is too short."""
    return _SEQ.unpack_from(data, 4)[0] if len(data) >= _HEADER.size else None


def _unpack(layout: struct.Struct, kind: Kind, data: bytes) -> tuple:
    if len(data) != layout.size:
        raise WireError(f"{kind.name} sample of {len(data)} bytes, expected {layout.size}")
    values = layout.unpack(data)
    if values[0] != MAGIC or values[1] != WIRE_VERSION:
        raise WireError(f"not a version-{WIRE_VERSION} sample (magic {values[0]:#x}, version {values[1]})")
    if values[2] != kind:
        raise WireError(f"expected a {kind.name} sample, got kind {values[2]}")
    if not math.isfinite(sum(values[5:])):
        raise WireError(f"{kind.name} sample with a non-finite value")
    return values


def decode_state(data: bytes) -> StateSample:
    # Once per lockstep tick each way: the checks of _unpack inline, and the typed values made from slices of the
    # unpacked tuple (tuple.__new__: a NamedTuple's own __new__ is a Python function, 0.13 us more each).
    if len(data) != STATE_SIZE:
        raise WireError(f"STATE sample of {len(data)} bytes, expected {STATE_SIZE}")
    values = _STATE_UNPACK(data)
    if values[:3] != _STATE_HEAD:
        _unpack(_STATE, Kind.STATE, data)  # raises, saying what is wrong
    if not _isfinite(sum(values[5:])):
        raise WireError("STATE sample with a non-finite value")
    flags = values[3]
    vehicle = _new(VehicleState, (_new(Vec3, values[6:9]), _new(Vec3, values[9:12]), _new(Quat, values[12:16]),
                                  _new(Vec3, values[16:19])))
    return _new(StateSample, (values[4], values[5], vehicle, values[19:23], (flags & STATE_ON_GROUND) != 0,
                              (flags & STATE_LOCKSTEP) != 0, (flags & STATE_MOTOR_FAILURE) != 0))


def decode_rotors(data: bytes) -> RotorSample:
    if len(data) != ROTORS_SIZE:
        raise WireError(f"ROTORS sample of {len(data)} bytes, expected {ROTORS_SIZE}")
    values = _ROTORS_UNPACK(data)
    if values[:3] != _ROTORS_HEAD:
        _unpack(_ROTORS, Kind.ROTORS, data)  # raises, saying what is wrong
    if not _isfinite(sum(values[5:])):
        raise WireError("ROTORS sample with a non-finite value")
    return _new(RotorSample, (values[4], values[5], values[6:10], (values[3] & ROTORS_SAFE_OUTPUT) != 0))


def decode_disturbance(data: bytes) -> DisturbanceSample:
    _, _, _, _, seq, t, *f = _unpack(_DISTURB, Kind.DISTURB, data)
    return DisturbanceSample(seq, t, Vec3(f[0], f[1], f[2]), Vec3(f[3], f[4], f[5]), f[6], f[7])


def encode_sensors(seq: int, time_s: float, battery: tuple[float, float, float, float] | None,
                   specific_force_m_s2: Vec3, body_rate_rad_s: Vec3, baro_altitude_m: float) -> bytes:
    """``battery``: (voltage [V], current [A], consumed [mAh], state of charge), or None without a battery."""
    flags = SENSORS_BATTERY if battery is not None else 0
    return _SENSORS.pack(MAGIC, WIRE_VERSION, _KIND_SENSORS, flags, seq & 0xFFFFFFFF, time_s,
                         *(battery if battery is not None else (0.0, 0.0, 0.0, 0.0)), *specific_force_m_s2,
                         *body_rate_rad_s, baro_altitude_m)


def decode_sensors(data: bytes) -> SensorSample:
    _, _, _, flags, seq, t, *f = _unpack(_SENSORS, Kind.SENSORS, data)
    return SensorSample(seq, t, f[0], f[1], f[2], f[3], Vec3(f[4], f[5], f[6]), Vec3(f[7], f[8], f[9]), f[10],
                        bool(flags & SENSORS_BATTERY))


class BusySample(NamedTuple):
    seq: int  # the latest state the autopilot took
    time_s: float


BUSY_KIND = int(Kind.BUSY)


def encode_busy(seq: int, time_s: float) -> bytes:
    return _HEADER.pack(MAGIC, WIRE_VERSION, BUSY_KIND, 0, seq & 0xFFFFFFFF, time_s)


def decode_busy(data: bytes) -> BusySample:
    _, _, _, _, seq, t = _unpack(_HEADER, Kind.BUSY, data)
    return BusySample(seq, t)


def is_busy(data: bytes) -> bool:
    """Whether a message on the local link (or the command key) is a BUSY, by its kind alone."""
    return len(data) == _HEADER.size and data[2] == BUSY_KIND


def encode_failure(seq: int, time_s: float, motor_thrust_factor: tuple) -> bytes:
    return _FAILURE.pack(MAGIC, WIRE_VERSION, Kind.FAILURE, 0, seq & 0xFFFFFFFF, time_s, *motor_thrust_factor)


def decode_failure(data: bytes) -> FailureSample:
    """A FAILURE sample; a factor outside [0, 1] is a :class:`WireError` too."""
    _, _, _, _, seq, t, *f = _unpack(_FAILURE, Kind.FAILURE, data)
    if not all(0.0 <= k <= 1.0 for k in f):
        raise WireError(f"FAILURE sample with a thrust factor outside [0, 1]: {f}")
    return FailureSample(seq, t, tuple(f))


def encode_batch(kind: Kind, entries: list[tuple[int, bytes]]) -> bytes:
    """A batch of ``kind`` from (vehicle instance, that vehicle's encoded sample) pairs."""
    parts = [_BATCH.pack(MAGIC, WIRE_VERSION, kind, 0, len(entries))]
    for instance, sample in entries:
        parts.append(_INSTANCE.pack(instance))
        parts.append(sample)
    return b"".join(parts)


def split_batch(kind: Kind, data: bytes) -> list[tuple[int, bytes]]:
    """A batch's (vehicle instance, sample) entries, each sample to be decoded by its kind's decoder; a batch of
    another kind, magic or version, or whose size is not its count's, is a :class:`WireError`."""
    if len(data) < _BATCH.size:
        raise WireError(f"{kind.name} sample of {len(data)} bytes, shorter than its header")
    magic, version, got, _, count = _BATCH.unpack_from(data)
    if magic != MAGIC or version != WIRE_VERSION:
        raise WireError(f"not a version-{WIRE_VERSION} sample (magic {magic:#x}, version {version})")
    if got != kind:
        raise WireError(f"expected a {kind.name} sample, got kind {got}")
    size = _BATCH_ENTRY_SIZE[kind]
    if len(data) != _BATCH.size + count * size:
        raise WireError(f"{kind.name} of {count} entries in {len(data)} bytes, expected {_BATCH.size + count * size}")
    return [(_INSTANCE.unpack_from(data, at)[0], data[at + _INSTANCE.size:at + size])
            for at in range(_BATCH.size, len(data), size)]
