"""Offboard and manual control flown in closed loop by every controller, in process (offboard_harness.py):
the setpoint shaper, attitude targets, stick mapping and tilt limit around the vehicle model.

GIVEN a controller with the tilt limit of flight over MAVLink (MPC_TILTMAX_AIR 45 deg), WHEN setpoints
arrive as a companion computer or a joystick sends them, THEN the vehicle flies them, on vehicle time.
Figures (RMS and max per controller): ``python tests/unit/offboard_harness.py``.
"""

from __future__ import annotations

import math

import pytest
from offboard_harness import (
    MAVLINK_TILT_LIMIT,
    Flight,
    fly_square,
    liftoff_tilts_deg,
    rms,
    tilt_deg,
)

from fcu.core.controllers import CONTROLLER_NAMES
from fcu.core.manual import ManualHold, Sticks, altitude_mode, expo_deadzone, position_mode, stabilized_mode
from fcu.core.setpoint_shaper import heading_rad
from fcu.core.setpoints import AttitudeSetpoint, TrajectorySetpoint
from quadrotor.rotation import Quat, rotation_from_quat
from quadrotor.vec import Vec3

# How closely each law tracks the shaper's reference (|vehicle - reference|, RMS over the flight).
# SMC's sign(S) chatters at the 100 Hz position loop: it tracks within about 0.15 m but never settles.
REFERENCE_RMS_M = {"pid": 0.03, "geometric": 0.01, "smc": 0.15, "hybrid": 0.015}


def attitude_error_deg(attitude: Quat, desired: Quat) -> float:
    r, d = rotation_from_quat(attitude), rotation_from_quat(desired)
    trace = sum(a * b for a, b in zip(r, d))  # tr(R^T R_d)
    return math.degrees(math.acos(max(-1.0, min(1.0, (trace - 1.0) / 2.0))))


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_a_5_m_square_by_position_setpoints_at_1_m_s_is_tracked(controller):
    # GIVEN a hover at the first corner, WHEN a 50 Hz stream moves the position setpoint round a 5 m square at
    # 1 m/s with its velocity as feed-forward
    r = fly_square(controller, feed_forward=True)
    # THEN the vehicle follows the reference closely, the reference meets the setpoint on every leg once
    # a corner is turned, and the corners (a 90 deg turn of the setpoint's velocity, under MPC_ACC_HOR and
    # MPC_JERK_AUTO) cost less than a metre
    assert rms(r.to_reference_m) < REFERENCE_RMS_M[controller]
    assert max(r.leg_ends_m) < (0.2 if controller == "smc" else 0.02)
    assert max(r.to_setpoint_m) < 1.0
    assert r.max_tilt_deg < MAVLINK_TILT_LIMIT.max_tilt_rad * 180.0 / math.pi


@pytest.mark.parametrize("controller", ["hybrid", "pid"])
def test_a_square_by_positions_alone_lags_by_the_braking_distance_and_the_vehicle_keeps_to_the_reference(controller):
    # GIVEN the same square WHEN only positions are streamed (no velocity)
    r = fly_square(controller, feed_forward=False)
    # THEN the reference lags the moving setpoint by about the distance it could stop in at 1 m/s (PX4's own
    # position loop lags by v / MPC_XY_P, about 1 m), and the vehicle keeps to the reference
    assert 0.5 < max(r.leg_ends_m) < 1.0
    assert rms(r.to_reference_m) < REFERENCE_RMS_M[controller]


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_velocity_setpoints_are_flown_and_a_zero_velocity_stops(controller):
    flight = Flight(controller, start_m=(0.0, 0.0, 2.0))
    flight.hover((0.0, 0.0, 2.0), 2.0)
    wanted = Vec3(1.0, -0.5, 0.5)
    # WHEN a velocity alone is streamed for 7 s
    flight.stream(lambda t: TrajectorySetpoint.from_vectors(velocity_m_s=wanted), 3.0)
    start, t_start = flight.state.position_m, flight.t_s
    errors = []
    flight.stream(lambda t: TrajectorySetpoint.from_vectors(velocity_m_s=wanted), 4.0,
                  lambda f: errors.append(math.dist(f.state.position_m, f.shaper.position_at(f.t_s))))
    # THEN the vehicle moves at that velocity (on average over the last 4 s: SMC's position loop has a limit cycle
    # near 1 Hz, +-0.06 m horizontally, which a 2 s window reads as up to +-0.06 m/s)
    elapsed = flight.t_s - t_start
    mean = [(b - a) / elapsed for a, b in zip(start, flight.state.position_m)]
    assert math.dist(mean, wanted) < 0.05
    assert rms(errors) < REFERENCE_RMS_M[controller]
    # WHEN the velocity becomes zero THEN it stops where it can and stays there
    flight.stream(lambda t: TrajectorySetpoint.from_vectors(velocity_m_s=Vec3(0.0, 0.0, 0.0)), 3.0)
    stopped = flight.state.position_m
    flight.stream(lambda t: TrajectorySetpoint.from_vectors(velocity_m_s=Vec3(0.0, 0.0, 0.0)), 2.0)
    assert math.dist(stopped, flight.state.position_m) < (0.3 if controller == "smc" else 0.05)


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_an_attitude_and_thrust_setpoint_is_held(controller):
    flight = Flight(controller, start_m=(0.0, 0.0, 2.0))
    flight.hover((0.0, 0.0, 2.0), 3.0)
    hover = 0.5  # the paper's vehicle: 2 weights at full thrust (setpoints.collective_thrust_n)
    level = AttitudeSetpoint(hover, Quat(1.0, 0.0, 0.0, 0.0))
    # WHEN a level attitude at hover thrust is sent for 3 s
    worst = 0.0
    for _ in range(1500):
        flight.step_attitude(level)
        worst = max(worst, attitude_error_deg(flight.state.attitude, level.attitude))
    # THEN the attitude is held and the vehicle neither climbs nor sinks much
    assert worst < 1.0
    assert abs(flight.state.velocity_m_s.z) < 0.15
    # WHEN 10 deg of right roll with the thrust that keeps the weight up
    half = math.radians(10.0) / 2.0
    roll_right = AttitudeSetpoint(hover / math.cos(2.0 * half), Quat(math.cos(half), math.sin(half), 0.0, 0.0))
    for _ in range(1000):
        flight.step_attitude(roll_right)
    errors = []
    for _ in range(500):
        flight.step_attitude(roll_right)
        errors.append(attitude_error_deg(flight.state.attitude, roll_right.attitude))
    # THEN it is held and the vehicle accelerates to its right (ENU -y at heading 0) at about g tan(10 deg)
    assert max(errors) < 1.0
    assert flight.state.velocity_m_s.y < -0.9 * 9.81 * math.tan(math.radians(10.0)) * 2.5


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_body_rates_alone_turn_the_vehicle(controller):
    flight = Flight(controller, start_m=(0.0, 0.0, 2.0))
    flight.hover((0.0, 0.0, 2.0), 3.0)
    yaw0 = heading_rad(flight.state)
    turn = AttitudeSetpoint(0.5, body_rate_rad_s=Vec3(0.0, 0.0, 0.5))
    # WHEN a yaw rate of 0.5 rad/s alone is sent for 2 s
    for _ in range(1000):
        flight.step_attitude(turn)
    # THEN the heading has turned by 1 rad and the vehicle stayed level
    assert heading_rad(flight.state) - yaw0 == pytest.approx(1.0, abs=0.03)
    assert tilt_deg(flight.state) < 2.0


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_a_take_off_by_setpoint_from_the_ground(controller):
    # GIVEN the vehicle at rest on the ground WHEN a position 2.5 m up is sent
    flight = Flight(controller)
    flight.shaper.set_setpoint(TrajectorySetpoint.from_vectors(position_m=Vec3(0.0, 0.0, 2.5), yaw_rad=0.0), 0.0)
    highest, steepest = 0.0, 0.0

    def watch(f: Flight) -> None:
        nonlocal highest, steepest
        highest = max(highest, f.state.position_m.z)
        steepest = max(steepest, f.state.velocity_m_s.z)

    flight.run_for(6.0, watch)
    # THEN it climbs no faster than MPC_Z_VEL_MAX_UP (and a little for the law's lag), arrives without
    # overshooting and stays above its start
    p = flight.state.position_m
    assert p.z == pytest.approx(2.5, abs=0.03)
    assert highest < 2.55 and steepest < 3.0 * 1.05
    assert math.hypot(p.x, p.y) < 0.02


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_centred_sticks_hold_the_position_and_a_released_stick_brakes_then_holds(controller):
    flight = Flight(controller, start_m=(0.0, 0.0, 2.0))
    flight.hover((0.0, 0.0, 2.0), 2.0)
    hold = ManualHold()
    sticks = Sticks()

    def fly_sticks(duration_s: float) -> list[Vec3]:
        nonlocal hold
        path = []
        end = flight.t_s + duration_s - 1e-9
        while flight.t_s < end:
            if flight.loop.position_due:
                out = position_mode(sticks, flight.state, hold, reference=flight.shaper.sample(flight.t_s))
                hold = out.hold
                flight.shaper.set_setpoint(out.setpoint, flight.t_s)
            flight.step()
            path.append(flight.state.position_m)
        return path

    # WHEN the sticks stay centred THEN the vehicle holds where it is
    start = flight.state.position_m
    path = fly_sticks(5.0)
    assert max(math.dist(p, start) for p in path) < (0.05 if controller == "smc" else 0.01)
    # WHEN the pitch stick is held half forward for 6 s THEN the vehicle flies forward (+x at heading 0) at
    # MPC_VEL_MANUAL times the shaped stick, 2.3 m/s (on average over the last 4 s: SMC's position loop has a
    # limit cycle near 1 Hz, +-0.06 m, which a 1 s window would read as +-0.13 m/s)
    sticks = Sticks(pitch=0.5)
    path = fly_sticks(6.0)
    last_seconds = path[-2000:]
    forward = (last_seconds[-1].x - last_seconds[0].x) / (1999 * 0.002)
    assert forward == pytest.approx(10.0 * expo_deadzone(0.5, 0.6, 0.1), abs=0.05)
    assert abs(flight.state.position_m.z - start.z) < 0.05
    # WHEN it is released THEN the vehicle brakes and holds the point it stopped at
    sticks = Sticks()
    fly_sticks(3.0)
    stopped = flight.state.position_m
    path = fly_sticks(3.0)
    # (the hybrid's shipped gains leave a slow ~1 Hz mode of a few mm/s after a manoeuvre; SMC's position loop
    # keeps a ~1 Hz limit cycle of about 0.4 m/s per horizontal axis, so for it only the average is still)
    assert math.dist(path[0], path[-1]) / 3.0 < 0.05
    if controller != "smc":
        assert math.hypot(*flight.state.velocity_m_s) < 0.05
    assert hold.position_xy_m is not None and hold.altitude_m is not None
    if controller == "smc":  # it circles the held point (radius 0.15-0.18 m measured)
        hx, hy = hold.position_xy_m
        assert max(math.hypot(p.x - hx, p.y - hy) for p in path) < 0.2
    else:
        assert max(math.dist(p, stopped) for p in path) < 0.02


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_altitude_mode_tilts_with_the_sticks_and_holds_the_altitude(controller):
    flight = Flight(controller, start_m=(0.0, 0.0, 2.0))
    flight.hover((0.0, 0.0, 2.0), 2.0)
    hold = ManualHold()
    altitudes, tilts = [], []
    # WHEN the roll stick is held half right for 2 s, throttle centred
    for _ in range(1000):
        if flight.loop.position_due:
            out = altitude_mode(Sticks(roll=0.5), flight.state, hold, 0.01, reference=flight.shaper.sample(flight.t_s))
            hold = out.hold
        flight.step_altitude(out.setpoint)
        altitudes.append(flight.state.position_m.z)
        tilts.append(tilt_deg(flight.state))
    # THEN the vehicle tilts to the right by half MPC_MAN_TILT_MAX, moves right, and keeps its altitude
    assert tilts[-1] == pytest.approx(17.5, abs=1.0)
    assert flight.state.velocity_m_s.y < -3.0
    assert max(abs(z - 2.0) for z in altitudes) < 0.1
    assert hold.altitude_m == pytest.approx(2.0, abs=0.05)


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_stabilized_mode_with_centred_sticks_keeps_level_and_heading(controller):
    flight = Flight(controller, start_m=(0.0, 0.0, 2.0))
    flight.hover((0.0, 0.0, 2.0), 2.0)
    hold = ManualHold()
    # WHEN all sticks are centred for 2 s (the throttle at centre is MPC_THR_HOVER)
    for _ in range(1000):
        if flight.loop.position_due:
            out = stabilized_mode(Sticks(), flight.state, hold, 0.01)
            hold = out.hold
        flight.step_attitude(out.setpoint)
    # THEN the vehicle stays level, keeps its heading, and hovers
    assert tilt_deg(flight.state) < 1.0
    assert abs(heading_rad(flight.state)) < 0.01
    assert abs(flight.state.velocity_m_s.z) < 0.2


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_the_tilt_limit_holds_at_lift_off_from_the_paper_start(controller):
    # GIVEN the paper's start, 2.83 m from the mission's first point, WHEN the mission's reference is flown
    before_vehicle, before_desired = liftoff_tilts_deg(controller, None)
    after_vehicle, after_desired = liftoff_tilts_deg(controller, MAVLINK_TILT_LIMIT)
    # THEN the unlimited law asks for more than 45 deg; with MPC_TILTMAX_AIR neither the desired attitude
    # nor the vehicle tilts beyond it
    limit_deg = math.degrees(MAVLINK_TILT_LIMIT.max_tilt_rad)
    assert before_desired > limit_deg + 10.0
    assert after_desired <= limit_deg + 1e-6
    assert after_vehicle < limit_deg
    # AND the limit never makes the vehicle tilt more (SMC's attitude loop follows too slowly to tilt past 31 deg
    # either way: with it the two are equal)
    assert after_vehicle <= before_vehicle
