"""The bus's binary samples (bus.wire): what goes out comes back, bit for bit, and a bad sample is refused."""

from __future__ import annotations

import math
import struct

import pytest

from bus import wire
from quadrotor.rotation import Quat
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3

STATE = VehicleState(Vec3(1.5, -2.25, 3.0e-17), Vec3(-0.0, 0.1, 1e300), Quat(0.5, -0.5, 0.5, -0.5),
                     Vec3(math.pi, -math.e, 1e-308))
ROTORS = (100.0, 200.5, -0.0, 1e-9)


def test_a_state_comes_back_bit_for_bit_with_its_flags():
    # GIVEN a state with awkward floats (a negative zero, a subnormal's neighbour, a huge value)
    payload = wire.encode_state(7, 0.002, STATE, ROTORS, on_ground=True, lockstep=False)
    # WHEN it is decoded
    sample = wire.decode_state(payload)
    # THEN every field is the one sent, down to the sign of zero
    assert len(payload) == wire.STATE_SIZE
    assert (sample.seq, sample.time_s, sample.on_ground, sample.lockstep) == (7, 0.002, True, False)
    sent = struct.pack("<17d", *STATE.position_m, *STATE.velocity_m_s, *STATE.attitude, *STATE.body_rate_rad_s, *ROTORS)
    got = struct.pack("<17d", *sample.vehicle.position_m, *sample.vehicle.velocity_m_s, *sample.vehicle.attitude,
                      *sample.vehicle.body_rate_rad_s, *sample.rotor_speed_rad_s)
    assert got == sent
    assert isinstance(sample.vehicle.attitude, Quat) and isinstance(sample.vehicle.position_m, Vec3)


def test_rotors_come_back_with_the_tick_they_answer():
    sample = wire.decode_rotors(wire.encode_rotors(2**32 + 5, 1.0, ROTORS, safe_output=True))
    assert len(wire.encode_rotors(0, 0.0, ROTORS)) == wire.ROTORS_SIZE
    assert sample.seq == 5 and sample.safe_output and sample.rotor_speed_rad_s == ROTORS  # seq is u32 on the wire


@pytest.mark.parametrize("damage", ["short", "kind", "version", "nan"])
def test_a_bad_state_sample_is_refused_with_the_reason(damage):
    # GIVEN a state sample damaged one way
    payload = bytearray(wire.encode_state(1, 0.0, STATE, ROTORS, False, True))
    if damage == "short":
        payload = payload[:-1]
    elif damage == "kind":
        payload = bytearray(wire.encode_rotors(1, 0.0, ROTORS)) + bytes(wire.STATE_SIZE - wire.ROTORS_SIZE)
    elif damage == "version":
        payload[1] = wire.WIRE_VERSION + 1
    else:
        struct.pack_into("<d", payload, 16, math.nan)
    # WHEN it is decoded THEN it is a WireError saying what is wrong
    with pytest.raises(wire.WireError, match={"short": "bytes", "kind": "expected a STATE", "version": "version",
                                              "nan": "non-finite"}[damage]):
        wire.decode_state(bytes(payload))
