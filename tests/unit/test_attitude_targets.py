"""Attitude and rate setpoints into the attitude loop (fcu.core.attitude_targets) and ControlLoop.tick_attitude."""

from __future__ import annotations

import math

import pytest

from fcu.core.attitude_targets import (
    AttitudeSetpointTracker,
    altitude_hold_target,
    attitude_target,
    integrate_attitude,
    rotate_by,
    world_yaw_rate_in_body,
)
from fcu.core.controllers import CONTROLLER_NAMES, make_controller
from fcu.core.loop import ControlLoop
from fcu.core.mixer import Mixer
from fcu.core.setpoints import AttitudeSetpoint
from fcu.core.trajectory import TrajectorySample
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.rotation import EulerZXY, Quat, euler_zxy_from_rotation, quat_from_euler_zxy, rotation_from_quat
from quadrotor.state import VehicleState, at_rest
from quadrotor.vec import Vec3, column3, dot

VEHICLE = load_vehicle()
ZERO = Vec3(0.0, 0.0, 0.0)
LEVEL = Quat(1.0, 0.0, 0.0, 0.0)


def test_constant_body_rates_turn_the_attitude_exactly():
    q = integrate_attitude(LEVEL, Vec3(0.0, 0.0, 0.5), 2.0)
    assert euler_zxy_from_rotation(rotation_from_quat(q)).yaw == pytest.approx(1.0)
    # many small steps give the same as one (constant rates)
    small = LEVEL
    for _ in range(1000):
        small = integrate_attitude(small, Vec3(0.3, -0.2, 0.5), 0.002)
    assert small == pytest.approx(integrate_attitude(LEVEL, Vec3(0.3, -0.2, 0.5), 2.0), abs=1e-9)


def test_rotate_by_turns_about_the_body_axes():
    heading = Quat(math.cos(0.5), 0.0, 0.0, math.sin(0.5))  # yaw 1 rad
    tilted = rotation_from_quat(rotate_by(heading, Vec3(0.2, 0.0, 0.0)))  # roll about the body x axis
    euler = euler_zxy_from_rotation(tilted)
    assert (euler.roll, euler.pitch, euler.yaw) == pytest.approx((0.2, 0.0, 1.0))


def test_a_world_yaw_rate_in_the_body_frame_is_r_transpose_e3():
    r = rotation_from_quat(quat_from_euler_zxy(EulerZXY(0.3, -0.2, 1.0)))
    w = world_yaw_rate_in_body(r, 2.0)
    world = (r.m11 * w.x + r.m12 * w.y + r.m13 * w.z, r.m21 * w.x + r.m22 * w.y + r.m23 * w.z,
             r.m31 * w.x + r.m32 * w.y + r.m33 * w.z)
    assert world == pytest.approx((0.0, 0.0, 2.0))


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_an_attitude_target_makes_each_attitude_law_command_the_collective_asked(name):
    # GIVEN the vehicle at the desired attitude, at rest
    controller = make_controller(name, VEHICLE)
    attitude = quat_from_euler_zxy(EulerZXY(0.2, -0.1, 0.5))
    state = VehicleState(Vec3(0.0, 0.0, 2.0), ZERO, attitude, ZERO)
    target = attitude_target(controller, rotation_from_quat(attitude), ZERO, 1.3)
    # WHEN its attitude law runs THEN u1 is the collective, and no torque is asked
    wrench = controller.attitude_update(state, target, 0.002)
    assert wrench.thrust_n == pytest.approx(1.3)
    assert math.hypot(*wrench.torque_nm) < 1e-9


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_the_tracker_maps_normalised_thrust_as_px4_and_keeps_the_attitude_given(name):
    controller = make_controller(name, VEHICLE)
    tracker = AttitudeSetpointTracker(controller)
    q = quat_from_euler_zxy(EulerZXY(0.0, 0.1, -0.4))
    target = tracker.target(AttitudeSetpoint(0.5, q, Vec3(0.0, 0.0, 0.2)), 0.01)
    assert target.attitude == pytest.approx(rotation_from_quat(q))
    assert target.body_rate_rad_s == Vec3(0.0, 0.0, 0.2)
    collective = 0.5 * VEHICLE.max_thrust_n  # 0.5: the paper vehicle's hover
    if name == "pid":
        assert target.thrust_vector_n == pytest.approx((0.0, 0.0, collective))
    else:
        assert dot(target.thrust_vector_n, column3(target.attitude)) == pytest.approx(collective)


def test_rates_alone_are_integrated_from_the_vehicle_attitude_at_entry():
    controller = make_controller("hybrid", VEHICLE)
    tracker = AttitudeSetpointTracker(controller)
    start = quat_from_euler_zxy(EulerZXY(0.0, 0.0, 0.7))
    tracker.reset(VehicleState(ZERO, ZERO, start, ZERO))
    turn = AttitudeSetpoint(0.5, body_rate_rad_s=Vec3(0.0, 0.0, -0.5))
    for _ in range(100):
        target = tracker.target(turn, 0.01)
    assert euler_zxy_from_rotation(target.attitude).yaw == pytest.approx(0.7 - 0.5)
    assert target.body_rate_rad_s == Vec3(0.0, 0.0, -0.5)


def test_rates_alone_without_a_reset_are_refused():
    tracker = AttitudeSetpointTracker(make_controller("pid", VEHICLE))
    with pytest.raises(RuntimeError, match="reset"):
        tracker.target(AttitudeSetpoint(0.5, body_rate_rad_s=Vec3(0.0, 0.0, 1.0)), 0.01)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_altitude_hold_at_its_altitude_asks_for_the_weight_divided_by_the_tilt_cosine(name):
    # GIVEN the vehicle at rest at the reference altitude, tilted 20 deg as the sticks ask
    controller = make_controller(name, VEHICLE)
    tilted = quat_from_euler_zxy(EulerZXY(math.radians(20.0), 0.0, 0.3))
    state = VehicleState(Vec3(1.0, 2.0, 5.0), ZERO, tilted, ZERO)
    vertical = TrajectorySample(Vec3(0.0, 0.0, 5.0), ZERO, ZERO, ZERO, ZERO, 0.0, 0.0, 0.0)
    target = altitude_hold_target(controller, state, vertical, tilted, 0.0, 0.01)
    # THEN the collective holds the weight up (PX4's ALTCTL divides by the tilt's cosine), along the sticks' attitude
    collective = VEHICLE.weight_n / math.cos(math.radians(20.0))
    wrench = controller.attitude_update(state, target, 0.002)
    assert wrench.thrust_n == pytest.approx(collective, rel=1e-6)
    assert target.attitude == pytest.approx(rotation_from_quat(tilted))
    assert bool(target.valid)


def test_altitude_hold_climbs_when_below_its_reference():
    controller = make_controller("geometric", VEHICLE)
    state = at_rest(Vec3(0.0, 0.0, 4.0))
    vertical = TrajectorySample(Vec3(9.0, 9.0, 5.0), ZERO, ZERO, ZERO, ZERO, 0.0, 0.0, 0.0)  # its x, y are ignored
    target = altitude_hold_target(controller, state, vertical, LEVEL, 0.0, 0.01)
    assert target.thrust_vector_n.z > VEHICLE.weight_n
    assert target.thrust_vector_n.x == 0.0 and target.thrust_vector_n.y == 0.0


def test_tick_attitude_flies_a_given_target_and_keeps_the_position_loop_in_phase():
    rates = LoopRates()
    controller = make_controller("hybrid", VEHICLE)
    loop = ControlLoop(controller, Mixer(VEHICLE), rates)
    state = at_rest(Vec3(0.0, 0.0, 2.0))
    target = attitude_target(controller, rotation_from_quat(LEVEL), ZERO, VEHICLE.weight_n)
    assert loop.position_due
    command = loop.tick_attitude(state, target)
    assert loop.target is target and loop.reference is None and loop.ticks == 1 and not loop.position_due
    hover = VEHICLE.hover_rotor_speed_rad_s
    assert command.speed_rad_s == pytest.approx((hover,) * 4)
    for _ in range(rates.attitude_ticks_per_position - 1):
        loop.tick_attitude(state, target)
    assert loop.position_due  # the position loop may take over at its own tick
