"""Offboard setpoints from MAVLink's frames to the core's (fcu.mavlink.setpoint_decoding): signs pinned.

A wrong sign here flies the vehicle the wrong way, so each frame and each field is pinned on a case
whose answer is obvious: north is ENU +y, down is -z, a body-forward velocity of a vehicle facing east
is +x, a clockwise yaw rate is negative counter-clockwise.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fcu.core.setpoints import Rejected, TrajectorySetpoint
from fcu.core.trajectory import TrajectorySample
from fcu.mavlink import setpoint_decoding as sd
from quadrotor.geodesy import DEFAULT_ORIGIN, GeoPoint, LocalFrame, attitude_ned
from quadrotor.rotation import EulerZXY, quat_from_euler_zxy, rotation_from_quat
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3

ZERO = Vec3(0.0, 0.0, 0.0)
NAN3 = (math.nan, math.nan, math.nan)
POSITION_ONLY = sd.VELOCITY_IGNORE | sd.ACCELERATION_IGNORE | sd.YAW_RATE
VELOCITY_ONLY = sd.POSITION_IGNORE | sd.ACCELERATION_IGNORE | sd.YAW
FACING_EAST = sd.Here(Vec3(10.0, 20.0, 5.0), quat_from_euler_zxy(EulerZXY(0.0, 0.0, 0.0)))  # ENU yaw 0 = east
FACING_NORTH = sd.Here(Vec3(10.0, 20.0, 5.0), quat_from_euler_zxy(EulerZXY(0.0, 0.0, math.pi / 2)))


def local(mask, frame=sd.LOCAL_NED, p=NAN3, v=NAN3, a=NAN3, yaw=math.nan, rate=math.nan, here=FACING_EAST):
    return sd.decode_local_ned(mask, frame, p, v, a, yaw, rate, here)


def test_the_mask_constants_are_mavlinks():
    assert sd.POSITION_IGNORE == (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                                  | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
    assert sd.FORCE_SET == mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
    assert (sd.YAW, sd.YAW_RATE) == (mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE,
                                     mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
    assert (sd.ATTITUDE_IGNORE, sd.THROTTLE_IGNORE) == (mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
                                                        mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
    assert (sd.LOCAL_OFFSET_NED, sd.BODY_NED, sd.BODY_OFFSET_NED) == (
        mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
    assert sd.GLOBAL_RELATIVE_ALT_INT == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def test_a_local_ned_position_is_north_east_down():
    # GIVEN 1 m north, 2 m east, 3 m down, heading east (90 deg) WHEN decoded
    sp = local(POSITION_ONLY, p=(1.0, 2.0, 3.0), yaw=math.pi / 2)
    # THEN ENU (east, north, up) = (2, 1, -3), yaw 0 (east), nothing else given
    assert sp == TrajectorySetpoint(position_xy_m=(2.0, 1.0), position_z_m=-3.0, yaw_rad=pytest.approx(0.0))


def test_a_local_ned_velocity_and_clockwise_yaw_rate():
    sp = local(sd.POSITION_IGNORE | sd.ACCELERATION_IGNORE | sd.YAW, v=(1.0, 0.0, -0.5), rate=0.3)
    assert sp.velocity_xy_m_s == (0.0, 1.0) and sp.velocity_z_m_s == 0.5  # north, climbing
    assert sp.yaw_rate_rad_s == -0.3 and sp.yaw_rad is None and sp.position_xy_m is None


def test_position_velocity_and_acceleration_feed_forward_together():
    sp = local(sd.YAW_RATE, p=(1.0, 2.0, -3.0), v=(0.5, 0.0, 0.0), a=(0.0, 0.2, 0.1), yaw=0.0)
    assert sp.position_xy_m == (2.0, 1.0) and sp.position_z_m == 3.0
    assert sp.velocity_xy_m_s == (0.0, 0.5) and sp.acceleration_xy_m_s2 == (0.2, 0.0)
    assert sp.acceleration_z_m_s2 == -0.1 and sp.yaw_rad == pytest.approx(math.pi / 2)  # north


def test_an_ignored_field_is_never_read():
    # GIVEN NaN in every ignored field WHEN a position-only setpoint arrives THEN no NaN in the setpoint
    sp = local(POSITION_ONLY | sd.YAW, p=(0.0, 0.0, -2.0), v=NAN3, a=NAN3)
    assert all(v is None or not (isinstance(v, float) and math.isnan(v)) for v in sp)


def test_local_offset_ned_is_from_the_vehicle():
    sp = local(POSITION_ONLY | sd.YAW, frame=sd.LOCAL_OFFSET_NED, p=(1.0, 0.0, -1.0))
    assert sp.position_xy_m == (10.0, 21.0) and sp.position_z_m == 6.0  # 1 m north of it, 1 m higher


@pytest.mark.parametrize(("here", "expected_xy"), [(FACING_EAST, (1.0, 0.0)), (FACING_NORTH, (0.0, 1.0))])
def test_a_body_forward_velocity_goes_where_the_vehicle_faces(here, expected_xy):
    sp = local(VELOCITY_ONLY | sd.YAW_RATE, frame=sd.BODY_NED, v=(1.0, 0.0, 0.0), here=here)
    assert sp.velocity_xy_m_s == pytest.approx(expected_xy, abs=1e-12)
    assert sp.velocity_z_m_s == pytest.approx(0.0, abs=1e-12)


def test_a_body_right_velocity_and_down_of_a_vehicle_facing_east_is_south_and_down():
    sp = local(VELOCITY_ONLY | sd.YAW_RATE, frame=sd.BODY_NED, v=(0.0, 1.0, 0.5))
    assert sp.velocity_xy_m_s == pytest.approx((0.0, -1.0), abs=1e-12) and sp.velocity_z_m_s == pytest.approx(-0.5)


def test_body_offset_ned_position_is_ahead_of_the_vehicle():
    sp = local(POSITION_ONLY | sd.YAW, frame=sd.BODY_OFFSET_NED, p=(2.0, 0.0, 0.0), here=FACING_NORTH)
    assert sp.position_xy_m == pytest.approx((10.0, 22.0)) and sp.position_z_m == pytest.approx(5.0)


@pytest.mark.parametrize(("mask", "frame", "why"), [
    (POSITION_ONLY | sd.Y, sd.LOCAL_NED, "x and y must be given together"),
    (sd.POSITION_IGNORE | sd.VELOCITY_IGNORE | sd.FORCE_SET, sd.LOCAL_NED, "force setpoints not supported"),
    (POSITION_ONLY, sd.BODY_NED, "a position in BODY_NED is not used"),
    (POSITION_ONLY, mavlink.MAV_FRAME_LOCAL_ENU, "frame 4 not supported"),
    (VELOCITY_ONLY | sd.VZ, sd.BODY_NED, "give all three axes"),
])
def test_what_px4_would_not_fly_is_refused_with_the_reason(mask, frame, why):
    result = local(mask, frame, p=(1.0, 2.0, 3.0), v=(1.0, 0.0, 0.0), a=(0.1, 0.1, 0.1))
    assert isinstance(result, Rejected) and why in result.reason


def test_a_global_int_position_relative_to_home_and_amsl():
    # GIVEN the local frame at PX4's default origin and home 488 m AMSL there
    frame = LocalFrame(DEFAULT_ORIGIN)
    target = frame.geodetic_from_enu((3.0, 4.0, 0.0))
    lat, lon = round(target.lat_deg * 1e7), round(target.lon_deg * 1e7)
    # WHEN 2 m above home THEN 2 m up (ENU z), 3 m east, 4 m north (1e7 degrees round to ~1 cm)
    sp = sd.decode_global_int(POSITION_ONLY | sd.YAW, sd.GLOBAL_RELATIVE_ALT_INT, lat, lon, 2.0, NAN3, NAN3,
                              math.nan, math.nan, frame, DEFAULT_ORIGIN.alt_amsl_m)
    assert sp.position_xy_m == pytest.approx((3.0, 4.0), abs=0.02) and sp.position_z_m == pytest.approx(2.0, abs=1e-3)
    amsl = sd.decode_global_int(POSITION_ONLY | sd.YAW, sd.GLOBAL_INT, lat, lon, DEFAULT_ORIGIN.alt_amsl_m + 5.0,
                                NAN3, NAN3, math.nan, math.nan, frame, DEFAULT_ORIGIN.alt_amsl_m)
    assert amsl.position_z_m == pytest.approx(5.0, abs=1e-3)
    terrain = sd.decode_global_int(POSITION_ONLY, sd.GLOBAL_TERRAIN_ALT_INT, lat, lon, 2.0, NAN3, NAN3, 0.0, 0.0,
                                   frame, 488.0)
    assert isinstance(terrain, Rejected) and "frame 11 not supported" in terrain.reason


def test_an_attitude_target_quaternion_and_rates_turn_into_enu_flu():
    # GIVEN the FRD body rolled 10 deg right and heading east, as MAVLink's NED quaternion (from the telemetry's
    # own conversion, whose signs test_mavlink_edge pins)
    vehicle = quat_from_euler_zxy(EulerZXY(math.radians(10.0), 0.0, 0.0))
    _, q_ned = attitude_ned(VehicleState(ZERO, ZERO, vehicle, ZERO))
    sp = sd.decode_attitude_target(0, q_ned, (0.1, 0.2, 0.3), 0.6)
    # THEN the same attitude back, rates FRD -> FLU (pitch and yaw flip), thrust as given
    r_in, r_out = rotation_from_quat(vehicle), rotation_from_quat(sp.attitude)
    assert all(a == pytest.approx(b, abs=1e-12) for a, b in zip(r_in, r_out))
    assert sp.body_rate_rad_s == (0.1, -0.2, -0.3) and sp.thrust_normalised == 0.6


def test_a_level_attitude_facing_north_in_ned_is_enu_yaw_90():
    sp = sd.decode_attitude_target(sd.BODY_RATES_IGNORE, (1.0, 0.0, 0.0, 0.0), NAN3, 0.5)
    r = rotation_from_quat(sp.attitude)
    assert (r.m11, r.m21) == pytest.approx((0.0, 1.0), abs=1e-12)  # body x points north
    assert sp.body_rate_rad_s is None


@pytest.mark.parametrize(("mask", "q", "why"), [
    (sd.THROTTLE_IGNORE, (1.0, 0.0, 0.0, 0.0), "thrust ignored"),
    (sd.THRUST_BODY_SET, (1.0, 0.0, 0.0, 0.0), "THRUST_BODY_SET"),
    (0, (0.0, 0.0, 0.0, 0.0), "norm 0"),
    (0, (math.nan, 0.0, 0.0, 0.0), "not finite"),
    (sd.ATTITUDE_IGNORE | sd.BODY_RATES_IGNORE, (1.0, 0.0, 0.0, 0.0), "neither attitude nor body rates"),
    (sd.ATTITUDE_IGNORE | sd.YAW_RATE_IGNORE, (1.0, 0.0, 0.0, 0.0), "give all three body rates"),
])
def test_an_attitude_target_that_cannot_be_flown_is_refused(mask, q, why):
    result = sd.decode_attitude_target(mask, q, (0.0, 0.0, 0.0), 0.5)
    assert isinstance(result, Rejected) and why in result.reason


def test_rates_alone():
    sp = sd.decode_attitude_target(sd.ATTITUDE_IGNORE, (math.nan,) * 4, (0.0, 0.0, 0.5), 0.5)
    assert sp.attitude is None and sp.body_rate_rad_s == (0.0, -0.0, -0.5)


def test_the_echo_is_the_decoding_inverted():
    # GIVEN a reference WHEN echoed as POSITION_TARGET_LOCAL_NED and decoded again THEN the same
    sample = TrajectorySample(Vec3(1.0, 2.0, 3.0), Vec3(0.1, 0.2, 0.3), Vec3(0.01, 0.02, 0.03), ZERO, ZERO, 0.4, 0.5,
                              0.0)
    echo = sd.local_target_ned(sample)
    back = local(0, p=echo.position_m, v=echo.velocity_m_s, a=echo.acceleration_m_s2, yaw=echo.yaw_rad,
                 rate=echo.yaw_rate_rad_s)
    assert back.position_xy_m == pytest.approx((1.0, 2.0)) and back.position_z_m == pytest.approx(3.0)
    assert back.velocity_xy_m_s == pytest.approx((0.1, 0.2)) and back.acceleration_z_m_s2 == pytest.approx(0.03)
    assert back.yaw_rad == pytest.approx(0.4) and back.yaw_rate_rad_s == pytest.approx(0.5)
    lat, lon, alt, _ = sd.global_target_int(sample, LocalFrame(DEFAULT_ORIGIN))
    assert LocalFrame(DEFAULT_ORIGIN).enu_from_geodetic(GeoPoint(lat * 1e-7, lon * 1e-7, alt)) == pytest.approx(
        (1.0, 2.0, 3.0), abs=0.02)


def test_the_attitude_echo_is_the_decoding_inverted():
    attitude = quat_from_euler_zxy(EulerZXY(0.1, -0.2, 0.3))
    q, rates, thrust = sd.attitude_target_ned(rotation_from_quat(attitude), Vec3(0.1, 0.2, 0.3), 0.4)
    back = sd.decode_attitude_target(0, q, rates, thrust)
    assert all(a == pytest.approx(b, abs=1e-12) for a, b in zip(rotation_from_quat(back.attitude),
                                                                rotation_from_quat(attitude)))
    assert back.body_rate_rad_s == pytest.approx((0.1, 0.2, 0.3)) and back.thrust_normalised == 0.4
