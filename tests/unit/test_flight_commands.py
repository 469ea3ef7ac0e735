"""Unit tests of the DO_ORBIT / DO_CHANGE_SPEED / DO_SET_HOME / DO_FLIGHTTERMINATION decoding
(fcu.mavlink.flight_commands), GIVEN / WHEN / THEN."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fcu.core.orbit import YawBehaviour
from fcu.mavlink.flight_commands import (
    HomeChange,
    Refusal,
    SpeedChange,
    decode_change_speed,
    decode_orbit,
    decode_set_home,
    termination_refusal,
)
from fcu.mavlink.vocabulary import INT32_MAX, INT32_MIN, MavResult, Px4Mode
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

FRAME = LocalFrame(DEFAULT_ORIGIN)
NAN = math.nan
EAST_10 = FRAME.geodetic_from_enu((10.0, 0.0, 0.0))


def test_orbit_from_command_long_and_int_gives_the_same_centre_in_enu():
    # GIVEN the centre 10 m east, 5 m above the origin, as COMMAND_LONG (degrees) and COMMAND_INT (1e7 degrees)
    alt = DEFAULT_ORIGIN.alt_amsl_m + 5.0
    long_form = decode_orbit((-8.0, 2.0, 3.0, 0.0), EAST_10.lat_deg, EAST_10.lon_deg, alt, None, FRAME, 0.0)
    int_form = decode_orbit((-8.0, 2.0, 3.0, 0.0), round(EAST_10.lat_deg * 1e7), round(EAST_10.lon_deg * 1e7), alt,
                            mavlink.MAV_FRAME_GLOBAL_INT, FRAME, 0.0)
    for command in (long_form, int_form):
        # THEN the signed radius, the speed, the behaviour and the centre in ENU
        assert command.radius_m == -8.0 and command.speed_m_s == 2.0
        assert command.yaw_behaviour is YawBehaviour.HOLD_FRONT_TANGENT_TO_CIRCLE
        assert command.center_en_m == pytest.approx((10.0, 0.0), abs=0.02)
        assert command.center_up_m == pytest.approx(5.0, abs=0.01)
    # AND the altitude is AMSL in a relative frame too (PX4's orbit reads param7 so; MAVSDK sends it so)
    relative = decode_orbit((8.0, 2.0, NAN, 0.0), INT32_MAX, INT32_MAX, alt, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                            FRAME, 0.0)
    assert relative.center_up_m == pytest.approx(5.0, abs=0.01) and relative.center_en_m is None


def test_orbit_yaw_behaviour_unchanged_keeps_it():
    assert decode_orbit((5.0, 1.0, 5.0, 0.0), NAN, NAN, NAN, None, FRAME, 0.0).yaw_behaviour is None


def test_orbit_nans_keep_and_a_nan_cast_to_int_is_not_a_position():
    # GIVEN everything NaN (COMMAND_LONG) or INT32_MAX / INT32_MIN (COMMAND_INT; MAVSDK casts NaN to INT32_MIN)
    for x, y, frame in ((NAN, NAN, None), (INT32_MAX, INT32_MAX, mavlink.MAV_FRAME_GLOBAL_INT),
                        (INT32_MIN, INT32_MIN, mavlink.MAV_FRAME_GLOBAL_INT)):
        command = decode_orbit((NAN, NAN, NAN, NAN), x, y, NAN, frame, FRAME, 0.0)
        # THEN nothing is set: the core keeps the orbit's values or takes the vehicle's position
        assert command.radius_m is None and command.speed_m_s is None and command.yaw_behaviour is None
        assert command.center_en_m is None and command.center_up_m is None


@pytest.mark.parametrize("params,x,y,frame,why", [
    ((math.inf, 1.0, 0.0, 0.0), NAN, NAN, None, "radius must be finite"),
    ((5.0, -1.0, 0.0, 0.0), NAN, NAN, None, "velocity -1"),
    ((5.0, math.inf, 0.0, 0.0), NAN, NAN, None, "velocity inf"),
    ((5.0, 1.0, 6.0, 0.0), NAN, NAN, None, "yaw behaviour 6"),
    ((5.0, 1.0, 1.5, 0.0), NAN, NAN, None, "yaw behaviour 1.5"),
    ((5.0, 1.0, 0.0, 0.0), 91.0, 8.0, None, "latitude 91"),
    ((5.0, 1.0, 0.0, 0.0), 47.0, 181.0, None, "longitude 181"),
    ((5.0, 1.0, 0.0, 0.0), 47.0, NAN, None, "both latitude and longitude"),
    ((5.0, 1.0, 0.0, 0.0), 10, 10, mavlink.MAV_FRAME_LOCAL_NED, "not a global frame"),
])
def test_orbit_bad_input_is_denied_with_the_reason(params, x, y, frame, why):
    refusal = decode_orbit(params, x, y, NAN, frame, FRAME, 0.0)
    assert isinstance(refusal, Refusal) and refusal.result is MavResult.DENIED and why in refusal.reason


def test_change_speed_as_px4s_navigator():
    assert decode_change_speed((1.0, 3.5, -1.0, 0.0)) == SpeedChange(3.5)
    for back_to_default in (-1.0, -2.0, 0.0):  # PX4: not > 0 resets the cruising speed
        assert decode_change_speed((1.0, back_to_default, -1.0, 0.0)) == SpeedChange(None)
    for bad, why in ((NAN, "not a number"), (math.inf, "not a number"), (25.0, "above 20")):
        refusal = decode_change_speed((1.0, bad, -1.0, 0.0))
        assert isinstance(refusal, Refusal) and refusal.result is MavResult.DENIED and why in refusal.reason


def test_set_home_current_or_coordinates_and_bad_coordinates_denied():
    assert decode_set_home((1.0, 0, 0, 0), NAN, NAN, NAN, None, FRAME, 0.0) == HomeChange(None, False)
    home = decode_set_home((0.0, 0, 0, 0), EAST_10.lat_deg, EAST_10.lon_deg, DEFAULT_ORIGIN.alt_amsl_m + 2.0, None,
                           FRAME, 0.0)
    assert home.manual and home.position_m == pytest.approx((10.0, 0.0, 2.0), abs=0.02)
    # a relative frame: above the old home (here 1 m up)
    rel = decode_set_home((0.0, 0, 0, 0), round(EAST_10.lat_deg * 1e7), round(EAST_10.lon_deg * 1e7), 3.0,
                          mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, FRAME, 1.0)
    assert rel.position_m[2] == pytest.approx(4.0)
    for x, y, z in ((NAN, 8.5, 500.0), (47.0, NAN, 500.0), (47.0, 8.5, NAN), (95.0, 8.5, 500.0)):
        refusal = decode_set_home((0.0, 0, 0, 0), x, y, z, None, FRAME, 0.0)
        assert isinstance(refusal, Refusal) and refusal.result is MavResult.DENIED


def test_flight_termination_gate():
    assert termination_refusal((1.0, 0, 0, 0), enabled=True) is None
    for params, enabled, why in (((1.0, 0, 0, 0), False, "CBRK_FLIGHTTERM"), ((0.0, 0, 0, 0), True, "param1"),
                                 ((NAN, 0, 0, 0), True, "param1")):
        refusal = termination_refusal(params, enabled)
        assert refusal.result is MavResult.DENIED and why in refusal.reason


def test_the_orbit_mode_has_its_px4_name():
    assert Px4Mode(3, 1).name == "POSCTL.ORBIT"
