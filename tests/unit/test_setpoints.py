"""Setpoints in the autopilot's language (fcu.core.setpoints): their checks and the thrust mapping."""

from __future__ import annotations

import math

import pytest

from fcu.core.setpoints import (
    Accepted,
    AttitudeSetpoint,
    RateLimits,
    Rejected,
    TrajectoryLimits,
    TrajectorySetpoint,
    check_attitude_setpoint,
    check_trajectory_setpoint,
    collective_thrust_n,
    normalised_thrust,
)
from quadrotor.params import load_vehicle
from quadrotor.rotation import Quat
from quadrotor.vec import Vec3

NOT_FINITE = (math.nan, math.inf, -math.inf)


def test_whole_vectors_split_into_horizontal_and_vertical_parts():
    sp = TrajectorySetpoint.from_vectors(position_m=Vec3(1.0, 2.0, 3.0), velocity_m_s=Vec3(4.0, 5.0, 6.0), yaw_rad=0.5)
    assert sp.position_xy_m == (1.0, 2.0) and sp.position_z_m == 3.0
    assert sp.velocity_xy_m_s == (4.0, 5.0) and sp.velocity_z_m_s == 6.0
    assert sp.acceleration_xy_m_s2 is None and sp.acceleration_z_m_s2 is None and sp.yaw_rate_rad_s is None


@pytest.mark.parametrize("setpoint", [
    TrajectorySetpoint.from_vectors(position_m=Vec3(1.0, 2.0, 3.0)),
    TrajectorySetpoint.from_vectors(velocity_m_s=Vec3(1.0, 0.0, -1.0)),
    TrajectorySetpoint.from_vectors(acceleration_m_s2=Vec3(1.0, 0.0, -1.0)),
    TrajectorySetpoint.from_vectors(Vec3(1.0, 2.0, 3.0), Vec3(1.0, 0.0, 0.0), Vec3(0.1, 0.0, 0.0)),
    TrajectorySetpoint(yaw_rad=1.0),
    TrajectorySetpoint(yaw_rate_rad_s=0.3),
    TrajectorySetpoint(velocity_xy_m_s=(1.0, 0.0), position_z_m=2.0),  # POSCTL: move while holding the altitude
])
def test_every_combination_px4_accepts_is_accepted_unchanged_within_the_limits(setpoint):
    result = check_trajectory_setpoint(setpoint)
    assert result == Accepted(setpoint, ())


@pytest.mark.parametrize("field", TrajectorySetpoint._fields)
@pytest.mark.parametrize("bad", NOT_FINITE)
def test_a_non_finite_field_anywhere_is_rejected_with_its_name(field, bad):
    value = (1.0, bad) if field.endswith("xy_m") or "xy_m_s" in field else bad
    sp = TrajectorySetpoint(**{field: value, "yaw_rad": 0.0} if field != "yaw_rad" else {field: value})
    result = check_trajectory_setpoint(sp)
    assert isinstance(result, Rejected) and field in result.reason


def test_an_empty_setpoint_and_a_wrong_type_are_rejected():
    assert isinstance(check_trajectory_setpoint(TrajectorySetpoint()), Rejected)
    assert isinstance(check_trajectory_setpoint(TrajectorySetpoint(position_z_m="2")), Rejected)
    assert isinstance(check_trajectory_setpoint({"position_z_m": 2.0}), Rejected)


def test_setpoints_beyond_the_limits_are_clamped_direction_kept_and_named():
    limits = TrajectoryLimits()
    sp = TrajectorySetpoint(velocity_xy_m_s=(30.0, 40.0), velocity_z_m_s=-5.0, acceleration_xy_m_s2=(0.0, 10.0),
                            acceleration_z_m_s2=9.0, yaw_rate_rad_s=-4.0)
    result = check_trajectory_setpoint(sp, limits)
    assert isinstance(result, Accepted)
    clamped = result.setpoint
    assert clamped.velocity_xy_m_s == pytest.approx((12.0 * 0.6, 12.0 * 0.8))
    assert clamped.velocity_z_m_s == -limits.down_speed_m_s
    assert clamped.acceleration_xy_m_s2 == pytest.approx((0.0, limits.xy_acceleration_m_s2))
    assert clamped.acceleration_z_m_s2 == limits.up_acceleration_m_s2
    assert clamped.yaw_rate_rad_s == -limits.yaw_rate_rad_s
    assert set(result.clamped) == {"velocity_xy_m_s", "velocity_z_m_s", "acceleration_xy_m_s2", "acceleration_z_m_s2",
                                   "yaw_rate_rad_s"}


def test_an_attitude_setpoint_is_normalised_and_its_thrust_and_rates_clamped():
    q = Quat(-0.99, 0.0, 0.0, -0.1)  # a little off unit length, w < 0: the same rotation as its negation
    result = check_attitude_setpoint(AttitudeSetpoint(1.2, q, Vec3(10.0, 0.0, 0.0)))
    assert isinstance(result, Accepted)
    sp = result.setpoint
    n = math.hypot(0.99, 0.1)
    assert sp.attitude == pytest.approx(Quat(0.99 / n, 0.0, 0.0, 0.1 / n))
    assert sp.thrust_normalised == 1.0
    assert sp.body_rate_rad_s.x == RateLimits().roll_rad_s
    assert set(result.clamped) == {"thrust_normalised", "body_rate_rad_s"}


@pytest.mark.parametrize("setpoint", [
    AttitudeSetpoint(math.nan, Quat(1.0, 0.0, 0.0, 0.0)),
    AttitudeSetpoint(0.5, Quat(1.0, math.inf, 0.0, 0.0)),
    AttitudeSetpoint(0.5, None, Vec3(0.0, math.nan, 0.0)),
    AttitudeSetpoint(0.5, Quat(1.0, 0.0, 0.0, 0.0), Vec3(-math.inf, 0.0, 0.0)),
])
def test_a_non_finite_attitude_setpoint_is_rejected(setpoint):
    assert isinstance(check_attitude_setpoint(setpoint), Rejected)


def test_an_attitude_setpoint_with_nothing_to_fly_or_no_rotation_is_rejected():
    assert "neither" in check_attitude_setpoint(AttitudeSetpoint(0.5)).reason
    assert "norm" in check_attitude_setpoint(AttitudeSetpoint(0.5, Quat(0.0, 0.0, 0.0, 0.0))).reason
    assert "norm" in check_attitude_setpoint(AttitudeSetpoint(0.5, Quat(2.0, 0.0, 0.0, 0.0))).reason


def test_rates_alone_are_a_valid_attitude_setpoint():
    result = check_attitude_setpoint(AttitudeSetpoint(0.4, body_rate_rad_s=Vec3(0.0, 0.0, 1.0)))
    assert result == Accepted(AttitudeSetpoint(0.4, None, Vec3(0.0, 0.0, 1.0)), ())


def test_normalised_thrust_is_the_share_of_the_maximum_collective_and_half_hovers_the_paper_vehicle():
    vehicle = load_vehicle()
    assert collective_thrust_n(0.5, vehicle.max_thrust_n) == pytest.approx(vehicle.weight_n, rel=1e-3)
    assert collective_thrust_n(1.0, vehicle.max_thrust_n) == vehicle.max_thrust_n
    assert normalised_thrust(collective_thrust_n(0.37, 3.0), 3.0) == pytest.approx(0.37)
