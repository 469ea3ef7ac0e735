"""Manual control (fcu.core.manual): MANUAL_CONTROL read as PX4 reads it, PX4's stick shaping, and each manual
mode's setpoint as a pure function of the sticks, the vehicle state and the previous hold."""

from __future__ import annotations

import math

import pytest

from fcu.core.manual import (
    INVALID_AXIS,
    AltitudeSetpoint,
    ManualHold,
    ManualSettings,
    Sticks,
    altitude_mode,
    deadzone,
    expo,
    expo_deadzone,
    position_mode,
    stabilized_mode,
    stick_attitude,
    sticks_from_manual_control,
    throttle_curve,
)
from fcu.core.parameters import ParameterTable
from fcu.core.setpoints import Accepted, AttitudeSetpoint, Rejected
from fcu.core.trajectory import TrajectorySample
from quadrotor.rotation import EulerZXY, Quat, euler_zxy_from_rotation, quat_from_euler_zxy, rotation_from_quat
from quadrotor.state import VehicleState, at_rest
from quadrotor.vec import Vec3

ZERO = Vec3(0.0, 0.0, 0.0)
S = ManualSettings()


def hovering(position=(1.0, 2.0, 3.0), velocity=ZERO, yaw=0.0) -> VehicleState:
    return VehicleState(Vec3(*position), Vec3(*velocity), quat_from_euler_zxy(EulerZXY(0.0, 0.0, yaw)), ZERO)


# ---- reading MANUAL_CONTROL ----------------------------------------------------------------------

def test_manual_control_is_read_as_px4_reads_it():
    result = sticks_from_manual_control(x=500, y=-250, z=750, r=1000)
    assert result == Accepted(Sticks(pitch=0.5, roll=-0.25, yaw=1.0, throttle=0.5), ())
    assert sticks_from_manual_control(0, 0, 500, 0).setpoint == Sticks()  # z = 500 is the centre
    assert sticks_from_manual_control(0, 0, 0, 0).setpoint.throttle == -1.0


def test_axes_beyond_their_range_are_clamped_and_named_and_an_absent_axis_is_centred():
    result = sticks_from_manual_control(x=1500, y=-1001, z=INVALID_AXIS, r=0)
    assert result.setpoint == Sticks(pitch=1.0, roll=-1.0, yaw=0.0, throttle=0.0)
    assert result.clamped == ("x", "y")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, None, "500", True])
def test_a_non_finite_or_non_numeric_axis_is_rejected(bad):
    result = sticks_from_manual_control(0, bad, 500, 0)
    assert isinstance(result, Rejected) and "y" in result.reason


# ---- PX4's shaping --------------------------------------------------------------------------------

def test_deadzone_expo_and_their_composition_match_px4_s_functions():
    assert deadzone(0.05, 0.1) == 0.0 and deadzone(-0.1, 0.1) == 0.0
    assert deadzone(0.55, 0.1) == pytest.approx(0.5)  # (0.55 - 0.1) / 0.9
    assert deadzone(-1.0, 0.1) == -1.0 and deadzone(2.0, 0.1) == 1.0
    assert expo(0.5, 0.6) == pytest.approx(0.4 * 0.5 + 0.6 * 0.125)
    assert expo(1.0, 0.6) == 1.0 and expo(-1.0, 1.0) == -1.0
    assert expo_deadzone(0.55, 0.6, 0.1) == pytest.approx(0.4 * 0.5 + 0.6 * 0.125)


def test_the_stabilized_throttle_curve_passes_through_hover_at_centre():
    assert throttle_curve(-1.0, 0.5, 0.08, 1.0) == 0.08
    assert throttle_curve(0.0, 0.5, 0.08, 1.0) == 0.5
    assert throttle_curve(1.0, 0.5, 0.08, 1.0) == 1.0
    assert throttle_curve(0.5, 0.4, 0.08, 1.0) == pytest.approx(0.7)
    assert throttle_curve(-0.5, 0.4, 0.0, 1.0) == pytest.approx(0.2)


def test_settings_come_from_px4_parameters():
    table = ParameterTable.with_gains()
    assert ManualSettings.from_parameters(table) == ManualSettings()
    table.set("MPC_XY_VEL_MAX", 4.0, on_ground=True)
    assert ManualSettings.from_parameters(table).horizontal_speed_m_s == 4.0  # MPC_VEL_MANUAL capped by it


# ---- POSCTL ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("yaw, sticks, expected", [
    (0.0, Sticks(pitch=1.0), (10.0, 0.0)),  # forward at heading east: +x
    (0.0, Sticks(roll=1.0), (0.0, -10.0)),  # right at heading east: -y (south)
    (math.pi / 2.0, Sticks(pitch=1.0), (0.0, 10.0)),  # forward at heading north: +y
    (math.pi / 2.0, Sticks(roll=-1.0), (-10.0, 0.0)),  # left at heading north: west
])
def test_position_mode_flies_the_sticks_in_the_heading_frame(yaw, sticks, expected):
    out = position_mode(sticks, hovering(yaw=yaw), ManualHold())
    assert out.setpoint.velocity_xy_m_s == pytest.approx(expected, abs=1e-9)
    assert out.setpoint.position_xy_m is None and out.hold.position_xy_m is None


def test_position_mode_shapes_the_sticks_and_limits_a_diagonal_to_the_full_speed():
    out = position_mode(Sticks(pitch=0.5), hovering(), ManualHold())
    assert out.setpoint.velocity_xy_m_s[0] == pytest.approx(10.0 * expo_deadzone(0.5, 0.6, 0.1))
    out = position_mode(Sticks(pitch=1.0, roll=1.0), hovering(), ManualHold())
    assert math.hypot(*out.setpoint.velocity_xy_m_s) == pytest.approx(10.0)
    assert position_mode(Sticks(pitch=0.09, roll=-0.09), hovering(), ManualHold()).setpoint.velocity_xy_m_s is None


def test_position_mode_climbs_and_descends_at_the_px4_rates_and_yaws_clockwise_for_a_right_stick():
    up = position_mode(Sticks(throttle=1.0, yaw=1.0), hovering(), ManualHold()).setpoint
    down = position_mode(Sticks(throttle=-1.0, yaw=-0.5), hovering(), ManualHold()).setpoint
    assert up.velocity_z_m_s == 3.0 and down.velocity_z_m_s == -1.5  # MPC_Z_VEL_MAX_UP / _DN
    assert up.yaw_rate_rad_s == pytest.approx(-math.radians(150.0))  # clockwise: negative about ENU z
    assert down.yaw_rate_rad_s == pytest.approx(math.radians(150.0) * expo_deadzone(0.5, 0.6, 0.1))
    assert up.position_z_m is None and up.yaw_rad is None


def test_centred_sticks_brake_first_then_hold_where_the_vehicle_stops():
    fast = hovering(velocity=(2.0, 0.0, 1.0))
    braking = position_mode(Sticks(), fast, ManualHold())
    assert braking.setpoint.velocity_xy_m_s == (0.0, 0.0) and braking.setpoint.velocity_z_m_s == 0.0
    assert braking.hold == ManualHold(None, None, 0.0, 0.0)
    slow = hovering(velocity=(0.6, 0.0, 0.3))  # below MPC_HOLD_MAX_XY / _Z
    held = position_mode(Sticks(), slow, braking.hold)
    assert held.setpoint.position_xy_m == pytest.approx((1.0 + 0.36 / 6.0, 2.0))  # where braking at MPC_ACC_HOR ends
    assert held.setpoint.position_z_m == pytest.approx(3.0 + 0.09 / 6.0)  # braking downwards at MPC_ACC_DOWN_MAX
    assert held.hold.position_xy_m == held.setpoint.position_xy_m
    # and the hold stays, wherever the vehicle drifts meanwhile
    again = position_mode(Sticks(), hovering(position=(5.0, 5.0, 5.0)), held.hold)
    assert again.setpoint.position_xy_m == held.hold.position_xy_m and again.setpoint.position_z_m == held.hold.altitude_m


def test_with_the_shaper_s_reference_the_hold_begins_where_the_reference_stopped():
    moving = TrajectorySample(Vec3(4.0, 5.0, 6.0), Vec3(0.3, 0.0, 0.0), ZERO, ZERO, ZERO, 0.2, 0.0, 0.0)
    out = position_mode(Sticks(), hovering(velocity=(0.3, 0.0, 0.0)), ManualHold(), reference=moving)
    assert out.setpoint.velocity_xy_m_s == (0.0, 0.0) and out.hold.position_xy_m is None  # still braking
    assert out.setpoint.position_z_m == 6.0  # vertically it has stopped
    stopped = moving._replace(velocity=ZERO)
    out = position_mode(Sticks(), hovering(), out.hold, reference=stopped)
    assert out.setpoint.position_xy_m == (4.0, 5.0) and out.setpoint.yaw_rad == 0.2


def test_a_deflected_stick_releases_that_hold_only():
    held = ManualHold((1.0, 2.0), 3.0, 0.5)
    out = position_mode(Sticks(throttle=0.5), hovering(), held)
    assert out.setpoint.position_xy_m == (1.0, 2.0) and out.setpoint.yaw_rad == 0.5
    assert out.setpoint.velocity_z_m_s > 0.0 and out.hold.altitude_m is None


# ---- ALTCTL and STABILIZED --------------------------------------------------------------------------

def test_the_tilt_sticks_tilt_the_thrust_towards_them_within_the_maximum_tilt():
    right = rotation_from_quat(stick_attitude(Sticks(roll=1.0), 0.0, math.radians(35.0)))
    assert (right.m13, right.m23) == pytest.approx((0.0, -math.sin(math.radians(35.0))))  # body z leans to -y
    forward = rotation_from_quat(stick_attitude(Sticks(pitch=0.5), math.pi / 2.0, math.radians(35.0)))
    assert forward.m23 == pytest.approx(math.sin(math.radians(17.5))) and abs(forward.m13) < 1e-12  # north
    corner = rotation_from_quat(stick_attitude(Sticks(pitch=1.0, roll=1.0), 0.0, math.radians(35.0)))
    assert math.degrees(math.acos(corner.m33)) == pytest.approx(35.0)  # the tilt vector's length is limited


def test_altitude_mode_gives_the_stick_attitude_and_holds_the_altitude_when_the_throttle_is_centred():
    out = altitude_mode(Sticks(roll=0.4), hovering(yaw=1.0), ManualHold(), 0.01)
    assert isinstance(out.setpoint, AltitudeSetpoint)
    assert out.setpoint.vertical.position_z_m == 3.0 and out.hold.altitude_m == 3.0
    euler = euler_zxy_from_rotation(rotation_from_quat(out.setpoint.attitude))
    assert euler.yaw == pytest.approx(1.0) and euler.roll == pytest.approx(0.4 * math.radians(35.0))
    climbing = altitude_mode(Sticks(throttle=0.8), hovering(), out.hold, 0.01)
    assert climbing.setpoint.vertical.velocity_z_m_s == pytest.approx(3.0 * expo_deadzone(0.8, 0.6, 0.1))


def test_altitude_mode_integrates_the_smoothed_yaw_stick_into_the_heading():
    hold = ManualHold()
    state = hovering(yaw=0.2)
    for _ in range(200):  # 2 s of full right yaw
        out = altitude_mode(Sticks(yaw=1.0), state, hold, 0.01)
        hold = out.hold
    rate = math.radians(150.0)
    assert out.setpoint.yaw_rate_rad_s == pytest.approx(-rate, rel=1e-3)  # MPC_MAN_Y_TAU has long passed
    assert hold.yaw_rad == pytest.approx(0.2 - rate * 2.0, abs=rate * 0.08 * 1.2)  # less what the filter lagged


def test_stabilized_mode_maps_the_throttle_to_thrust_and_feeds_the_turn_forward():
    out = stabilized_mode(Sticks(throttle=0.0), hovering(), ManualHold(), 0.01)
    assert isinstance(out.setpoint, AttitudeSetpoint)
    assert out.setpoint.thrust_normalised == 0.5  # MPC_THR_HOVER at centre
    assert out.setpoint.attitude == pytest.approx(Quat(1.0, 0.0, 0.0, 0.0))
    assert stabilized_mode(Sticks(throttle=-1.0), hovering(), ManualHold(), 0.01).setpoint.thrust_normalised == 0.08
    landed = stabilized_mode(Sticks(throttle=-1.0), at_rest(ZERO), ManualHold(), 0.01, landed=True)
    assert landed.setpoint.thrust_normalised == 0.0
    turning = stabilized_mode(Sticks(yaw=-1.0, roll=0.5), hovering(), ManualHold(), 0.01).setpoint
    r = rotation_from_quat(turning.attitude)
    w = turning.body_rate_rad_s  # world z turn in the body frame: R w = (0, 0, psi_dot)
    assert r.m31 * w.x + r.m32 * w.y + r.m33 * w.z == pytest.approx(math.radians(150.0))


def test_stabilized_mode_does_not_shape_the_tilt_sticks():
    out = stabilized_mode(Sticks(pitch=0.05), hovering(), ManualHold(), 0.01)  # inside MPC_HOLD_DZ
    assert euler_zxy_from_rotation(rotation_from_quat(out.setpoint.attitude)).pitch == pytest.approx(
        0.05 * math.radians(35.0))
