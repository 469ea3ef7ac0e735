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


def test_a_state_says_whether_its_vehicle_applies_a_motor_failure():
    # the autopilot sends its injection again while this differs from what it holds (a restarted vehicle process)
    assert wire.decode_state(wire.encode_state(1, 0.0, STATE, ROTORS, False, True, motor_failure=True)).motor_failure
    plain = wire.decode_state(wire.encode_state(1, 0.0, STATE, ROTORS, True, True))
    assert not plain.motor_failure and plain.on_ground and plain.lockstep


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


def test_a_state_batch_carries_each_vehicles_sample_unchanged_with_its_instance():
    # GIVEN the states of vehicles 0, 3 and 70000 of one vehicle process
    states = [(i, wire.encode_state(10 + i, 0.02, STATE, ROTORS, on_ground=i == 3, lockstep=True)) for i in (0, 3, 70000)]
    # WHEN they go as one batch
    batch = wire.encode_batch(wire.Kind.STATE_BATCH, states)
    entries = wire.split_batch(wire.Kind.STATE_BATCH, batch)
    # THEN each entry is its vehicle's sample, byte for byte, and decodes as one
    assert entries == states
    assert [wire.decode_state(s).seq for _, s in entries] == [10, 13, 70010]
    assert [wire.decode_state(s).on_ground for _, s in entries] == [False, True, False]
    # THEN an empty batch is a batch of nothing
    assert wire.split_batch(wire.Kind.STATE_BATCH, wire.encode_batch(wire.Kind.STATE_BATCH, [])) == []


def test_rotor_and_sensor_batches_come_back_entry_by_entry():
    rotors = [(5, wire.encode_rotors(7, 0.014, ROTORS, safe_output=True)), (6, wire.encode_rotors(7, 0.014, ROTORS))]
    got = wire.split_batch(wire.Kind.ROTOR_BATCH, wire.encode_batch(wire.Kind.ROTOR_BATCH, rotors))
    assert [(i, wire.decode_rotors(s)) for i, s in got] == [(i, wire.decode_rotors(s)) for i, s in rotors]
    assert wire.decode_rotors(got[0][1]).safe_output and not wire.decode_rotors(got[1][1]).safe_output
    sensors = [(2, wire.encode_sensors(5, 0.01, (12.1, 3.0, 1.5, 0.97), Vec3(0, 0, 9.8), Vec3(0.1, 0, 0), 1.25)),
               (4, wire.encode_sensors(5, 0.01, None, Vec3(0, 0, 9.8), Vec3(0, 0, 0), 0.0))]
    got = wire.split_batch(wire.Kind.SENSOR_BATCH, wire.encode_batch(wire.Kind.SENSOR_BATCH, sensors))
    assert [wire.decode_sensors(s) for _, s in got] == [wire.decode_sensors(s) for _, s in sensors]


@pytest.mark.parametrize("damage", ["short", "header", "kind", "version", "count", "trailing"])
def test_a_bad_batch_is_refused_whole_with_the_reason(damage):
    # GIVEN a batch of two states damaged one way
    payload = bytearray(wire.encode_batch(wire.Kind.STATE_BATCH, [(0, wire.encode_state(1, 0.0, STATE, ROTORS, False, True)),
                                                                  (1, wire.encode_state(1, 0.0, STATE, ROTORS, False, True))]))
    if damage == "short":
        payload = payload[:-1]
    elif damage == "header":
        payload = payload[:5]
    elif damage == "kind":
        payload[2] = wire.Kind.ROTOR_BATCH
    elif damage == "version":
        payload[1] = wire.WIRE_VERSION + 1
    elif damage == "count":
        struct.pack_into("<I", payload, 4, 3)
    else:
        payload += b"\0"
    # WHEN it is split THEN it is a WireError saying what is wrong
    with pytest.raises(wire.WireError, match={"short": "entries in", "header": "header", "kind": "expected a STATE_BATCH",
                                              "version": "version", "count": "3 entries", "trailing": "entries in"}[damage]):
        wire.split_batch(wire.Kind.STATE_BATCH, bytes(payload))


def test_a_bad_entry_of_a_batch_is_refused_alone():
    # GIVEN a batch whose second vehicle's state has a NaN and whose third is a rotor sample padded to size
    good = wire.encode_state(1, 0.0, STATE, ROTORS, False, True)
    nan = bytearray(good)
    struct.pack_into("<d", nan, 16, math.nan)
    wrong = wire.encode_rotors(1, 0.0, ROTORS) + bytes(wire.STATE_SIZE - wire.ROTORS_SIZE)
    batch = wire.encode_batch(wire.Kind.STATE_BATCH, [(0, good), (1, bytes(nan)), (2, wrong), (3, good)])
    # WHEN it is split and each entry decoded THEN the batch is accepted and only the bad entries are refused
    decoded = {}
    for instance, sample in wire.split_batch(wire.Kind.STATE_BATCH, batch):
        try:
            decoded[instance] = wire.decode_state(sample).seq
        except wire.WireError as exc:
            decoded[instance] = str(exc)
    assert decoded[0] == decoded[3] == 1
    assert "non-finite" in decoded[1] and "expected a STATE" in decoded[2]
