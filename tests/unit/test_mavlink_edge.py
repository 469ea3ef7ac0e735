"""The autopilot's MAVLink edge in pieces: frames of the telemetry, stream pacing, endpoints, text chunks.

The black-box tests (test_mavlink_*.py) fly the real processes; these pin the conversions that a
ground station cannot tell apart from a wrong sign until the vehicle flies the wrong way.
"""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fcu.core.modes import Mode
from fcu.core.parameters import ParameterTable
from fcu.firmware import parse_version
from fcu.mavlink.link import Endpoint, LinkError, parse_endpoint
from fcu.mavlink.parameters import ParameterService
from fcu.mavlink.telemetry import PHASE_TICKS, Builders, StreamTable, first_turn_spacing_s, stream_phase_s
from fcu.mavlink.vocabulary import Px4MainMode, Px4Mode
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame, attitude_ned, euler_ned, rates_frd
from quadrotor.rotation import EulerZXY, quat_from_euler_zxy
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3

ZERO = Vec3(0.0, 0.0, 0.0)


def state_with(roll=0.0, pitch=0.0, yaw=0.0, rates=ZERO, position=ZERO, velocity=ZERO) -> VehicleState:
    return VehicleState(position, velocity, quat_from_euler_zxy(EulerZXY(roll, pitch, yaw)), rates)


@pytest.mark.parametrize(("yaw_enu_deg", "heading_ned_deg"), [(0, 90), (90, 0), (180, -90), (-90, 180)])
def test_the_heading_in_ned_is_measured_from_north_clockwise(yaw_enu_deg, heading_ned_deg):
    (roll, pitch, yaw), _ = attitude_ned(state_with(yaw=math.radians(yaw_enu_deg)))
    assert roll == pytest.approx(0.0, abs=1e-12) and pitch == pytest.approx(0.0, abs=1e-12)
    assert math.degrees(yaw) % 360 == pytest.approx(heading_ned_deg % 360, abs=1e-9)


def test_roll_keeps_its_sign_and_pitch_flips_between_flu_and_frd():
    # GIVEN a right-wing-down roll (FLU +x) and a nose-down pitch (FLU +y points left, so +pitch is nose down)
    (roll, _, _), _ = attitude_ned(state_with(roll=0.2))
    (_, pitch, _), _ = attitude_ned(state_with(pitch=0.2))
    # THEN in FRD the roll is +0.2 (right wing down) and the pitch -0.2 (FRD +pitch is nose up)
    assert roll == pytest.approx(0.2, abs=1e-12)
    assert pitch == pytest.approx(-0.2, abs=1e-12)
    assert rates_frd(state_with(rates=Vec3(0.1, 0.2, 0.3))) == (0.1, -0.2, -0.3)


def test_the_quaternion_and_the_euler_angles_describe_the_same_attitude():
    (roll, pitch, yaw), q = attitude_ned(state_with(roll=0.1, pitch=-0.3, yaw=2.0))
    w, x, y, z = q
    assert math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)) == pytest.approx(roll, abs=1e-9)
    assert math.asin(2 * (w * y - z * x)) == pytest.approx(pitch, abs=1e-9)
    assert math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) == pytest.approx(yaw, abs=1e-9)


@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (0.2, -0.1, 1.0), (-1.2, 0.7, -2.9), (0.0, math.pi / 2, 0.3)])
def test_the_health_checks_angles_are_the_telemetrys_bit_for_bit(angles):
    # GIVEN an attitude
    state = state_with(*angles)
    # WHEN the health check takes its angles alone (euler_ned) and the telemetry its angles and quaternion
    # THEN the angles are the same floats
    assert euler_ned(state) == attitude_ned(state)[0]


def test_positions_go_out_in_ned_and_geodetic_around_the_origin():
    view_state = state_with(position=Vec3(10.0, 20.0, 5.0), velocity=Vec3(1.0, 2.0, 3.0))
    builders = Builders(LocalFrame(DEFAULT_ORIGIN))

    class View:  # only the fields these builders read
        time_s, state, home_m = 1.5, view_state, (0.0, 0.0, 0.0)

    local = builders.local_position_ned(View)
    assert (local.x, local.y, local.z) == pytest.approx((20.0, 10.0, -5.0))
    assert (local.vx, local.vy, local.vz) == pytest.approx((2.0, 1.0, -3.0))
    glob = builders.global_position_int(View)
    assert glob.relative_alt == 5000 and glob.alt == round((DEFAULT_ORIGIN.alt_amsl_m + 5.0) * 1000)
    assert glob.lat > DEFAULT_ORIGIN.lat_deg * 1e7 and glob.lon > DEFAULT_ORIGIN.lon_deg * 1e7  # north-east
    assert glob.time_boot_ms == 1500


@pytest.mark.parametrize("mode", list(Mode))
def test_heartbeats_carry_the_px4_mode_and_the_armed_flag(mode):
    class View:
        failsafe, state_valid, selected_mode = False, True, None

    View.mode = mode
    hb = Builders(LocalFrame(DEFAULT_ORIGIN)).heartbeat(View)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    armed = mode not in (Mode.DISARMED, Mode.TERMINATION)
    assert bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) == armed
    main = {Mode.OFFBOARD: Px4MainMode.OFFBOARD, Mode.POSCTL: Px4MainMode.POSCTL, Mode.ALTCTL: Px4MainMode.ALTCTL,
            Mode.STABILIZED: Px4MainMode.STABILIZED, Mode.ORBIT: Px4MainMode.POSCTL,
            Mode.TERMINATION: Px4MainMode.MANUAL}.get(mode, Px4MainMode.AUTO)
    assert Px4Mode.from_custom_mode(hb.custom_mode).main == main
    expected = mavlink.MAV_STATE_STANDBY if mode in (Mode.DISARMED, Mode.IDLE) else mavlink.MAV_STATE_ACTIVE
    if mode is Mode.TERMINATION:
        expected = mavlink.MAV_STATE_FLIGHT_TERMINATION
    assert hb.system_status == expected


def test_the_vehicles_of_a_fleet_take_turns_with_their_streams_at_unchanged_rates():
    """A fleet's vehicles share one vehicle clock: on one grid all of their 50 Hz streams went out in the same
    tick. Each system id's grid is offset by whole ticks (system id 1: none), every rate stays what it was, and a
    vehicle's streams of one rate still leave together."""
    tick_s = 0.002
    assert stream_phase_s(1, tick_s) == 0.0
    tables = {sid: StreamTable(phase_s=stream_phase_s(sid, tick_s), first_turn_spacing_s=first_turn_spacing_s(tick_s))
              for sid in range(1, 9)}
    attitude, position = mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    ticks_of: dict[int, set[int]] = {sid: set() for sid in tables}
    counts: dict[int, int] = dict.fromkeys(tables, 0)
    for k in range(5000):  # 10 s from the start
        t = k * tick_s
        for sid, table in tables.items():
            ids = {s.message_id for s in table.due(t, t)}
            assert (attitude in ids) == (position in ids)  # one rate, one tick
            if attitude in ids:
                ticks_of[sid].add(k)
                counts[sid] += 1
    assert all(499 <= n <= 501 for n in counts.values())  # 50 Hz for 10 s, whatever the offset
    for a in tables:
        for b in tables:
            if a < b:
                assert not ticks_of[a] & ticks_of[b]  # never in the same tick


def test_a_vehicles_first_stream_turns_are_spread_one_rate_at_a_time_on_its_own_ticks_heartbeat_first():
    """GIVEN a vehicle whose first tick comes at some vehicle time (its process started earlier) WHEN its streams
    take their first turns THEN the streams of one rate go together, HEARTBEAT's rate first, one rate at each of
    the vehicle's own ticks (its grid's offset, every PHASE_TICKS ticks) from its first tick on; after it each
    stream is on its grid at its rate; a vehicle restart spreads them again."""
    tick_s = 0.002
    for system_id in (1, 4, 8):
        table = StreamTable(phase_s=stream_phase_s(system_id, tick_s), first_turn_spacing_s=first_turn_spacing_s(tick_s))
        start = 619  # the vehicle's first tick [ticks of vehicle time], off the 50 Hz grid
        offset = system_id - 1  # the grid's offset in ticks
        sent: dict[int, list[int]] = {}
        for k in range(start, start + 2500):  # 5 s
            for s in table.due(k * tick_s, k * tick_s):
                sent.setdefault(s.message_id, []).append(k)
        own = next(k for k in range(start, start + PHASE_TICKS) if k % PHASE_TICKS == offset)  # its first own tick
        first_by_rate: dict[float, set[int]] = {}
        for message_id, ticks in sent.items():
            first_by_rate.setdefault(table.interval_s[message_id], set()).add(ticks[0])
        assert all(len(ticks) == 1 for ticks in first_by_rate.values())  # one rate, one first tick
        assert sorted(t for ticks in first_by_rate.values() for t in ticks) == \
            [own + PHASE_TICKS * g for g in range(len(first_by_rate))]
        assert sent[mavlink.MAVLINK_MSG_ID_HEARTBEAT][0] == own
        for message_id, ticks in sent.items():
            interval_ticks = table.interval_s[message_id] / tick_s
            # every later turn on the vehicle's grid, one interval apart: its rate
            assert all(round((k - offset) / interval_ticks, 6).is_integer() for k in ticks[1:])
            assert {round((b - a) / interval_ticks, 6) for a, b in zip(ticks[1:], ticks[2:])} <= {1.0}
        table.restart()
        again = {s.message_id for s in table.due(own * tick_s, own * tick_s)}  # vehicle time went back
        assert mavlink.MAVLINK_MSG_ID_HEARTBEAT in again and mavlink.MAVLINK_MSG_ID_ATTITUDE not in again


def test_a_fleet_starting_sends_no_more_frames_in_a_tick_than_it_does_later():
    """GIVEN 8 vehicles of one autopilot process, their first ticks in the slots of the real-time loop (a
    position tick apart, two to a slot) WHEN their streams start, at any vehicle time THEN no tick of the first
    200 carries more frames than the most a tick carries afterwards (all first turns at once: 34 against 18)."""
    tick_s = 0.002
    slots = 5
    for start in range(0, 1000, 37):  # the vehicles' time at the loop's first tick [ticks]
        tables = [StreamTable(phase_s=stream_phase_s(k + 1, tick_s), first_turn_spacing_s=first_turn_spacing_s(tick_s))
                  for k in range(8)]
        per_tick = [sum(len(t.due((start + r) * tick_s, 0.0)) for k, t in enumerate(tables) if r >= k % slots)
                    for r in range(1200)]
        assert max(per_tick[:200]) <= max(per_tick[200:])


def test_streams_run_on_vehicle_time_and_with_the_cap_never_faster_than_their_rate_in_wall_time():
    table = StreamTable(wall_cap=True)
    attitude = mavlink.MAVLINK_MSG_ID_ATTITUDE

    def sends(vehicle_s: float, wall_s: float, step_s: float = 0.002) -> int:
        count, t = 0, 0.0
        while t < vehicle_s:
            count += sum(s.message_id == attitude for s in table.due(t, t * wall_s / vehicle_s))
            t += step_s
        return count

    # real time: 50 Hz for 2 s -> about 100
    assert 95 <= sends(2.0, 2.0) <= 101
    # lockstep 10x faster than the wall: 20 s of vehicle time in 2 s of wall -> still about 100 (capped)
    table = StreamTable(wall_cap=True)
    assert 95 <= sends(20.0, 2.0) <= 115
    # by default, as PX4 in lockstep: the rate per vehicle second, however fast the wall clock runs
    table = StreamTable()
    assert 999 <= sends(20.0, 2.0) <= 1001
    assert 999 <= sends(40.0, 0.1) - sends(20.0, 0.05) <= 1001
    # a message sent out of its turn (a heartbeat on a mode change) moves its next turn an interval on
    heartbeat = mavlink.MAVLINK_MSG_ID_HEARTBEAT
    table = StreamTable()
    assert any(s.message_id == heartbeat for s in table.due(0.0, 0.0))
    table.sent(heartbeat, 0.5)
    assert not any(s.message_id == heartbeat for s in table.due(1.0, 1.0))
    assert any(s.message_id == heartbeat for s in table.due(1.5, 1.5))
    # a stream stopped with -1, back to default with 0; an unknown message is refused
    assert table.set_interval(attitude, -1) and table.interval_s[attitude] is None
    assert table.set_interval(attitude, 0) and table.interval_s[attitude] == pytest.approx(0.02)
    assert table.set_interval(attitude, 1000) and table.interval_s[attitude] == pytest.approx(0.01)  # capped 100 Hz
    assert not table.set_interval(999_999, 1000) and not table.set_interval(attitude, math.nan)


@pytest.mark.parametrize("url", ["udpin:0.0.0.0:14550", "udpout:192.168.1.2:14550", "tcp:127.0.0.1:5760",
                                 "udpin:127.0.0.1:0", "udpin:127.0.0.1:http", "udpin:127.0.0.1"])
def test_endpoints_are_loopback_udp_only(url):
    with pytest.raises(LinkError):
        parse_endpoint(url)


def test_endpoint_forms():
    assert parse_endpoint("udpin:127.0.0.1:14600") == Endpoint("udpin", 14600)
    assert parse_endpoint("udpout://localhost:14550") == Endpoint("udpout", 14550)



def test_parameter_values_carry_px4s_types_and_int32s_bytewise():
    # GIVEN the parameter service over the default table (only its table is read to build a PARAM_VALUE)
    service = ParameterService(SimpleNamespace(params=ParameterTable.with_gains()), send=print,
                               statustext=lambda severity, text: None)
    # THEN an INT32 goes out as MAV_PARAM_TYPE_INT32 with the int32's bytes, a REAL32 as the float
    controller = service.value_message("FCU_CONTROLLER")
    assert controller.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.pack("<f", controller.param_value) == struct.pack("<i", 3)  # hybrid
    cruise = service.value_message("MPC_XY_CRUISE")
    assert cruise.param_type == mavlink.MAV_PARAM_TYPE_REAL32 and cruise.param_value == 5.0


def test_autopilot_version_carries_the_build_as_px4_packs_it():
    # GIVEN a release with a known commit
    head = "4a0e65f2331b23b9c8352656e9ccb6edeaea5d6c"
    builders = Builders(LocalFrame(DEFAULT_ORIGIN), parse_version("1.14.3", head))
    # WHEN AUTOPILOT_VERSION is built
    version = builders.autopilot_version(system_id=1)
    # THEN the version is major.minor.patch.type from the most significant byte, in both sw versions
    assert version.flight_sw_version == version.middleware_sw_version == 0x010E_03FF
    # AND the commit fills the custom versions as PX4's memcpy of its masked uint64 does
    assert list(version.flight_custom_version) == [0x00, 0x00, 0x00, 0x33, 0xF2, 0x65, 0x0E, 0x4A]
    assert list(version.middleware_custom_version) == list(version.flight_custom_version)
    assert list(version.os_custom_version) == [0] * 8
    # AND without a commit: zeros, still the version
    unknown = Builders(LocalFrame(DEFAULT_ORIGIN), parse_version("0.1.0")).autopilot_version(system_id=1)
    assert list(unknown.flight_custom_version) == [0] * 8 and unknown.flight_sw_version == 0x0001_00FF
