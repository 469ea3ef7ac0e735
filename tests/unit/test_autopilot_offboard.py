"""OFFBOARD and the stick modes flown by the autopilot core in-process, against the vehicle model.

GIVEN the pure autopilot and the model, WHEN setpoints and sticks arrive as the MAVLink edge hands them
over (already in ENU), THEN the vehicle flies them, the modes change as PX4's would, on vehicle time.
"""

from __future__ import annotations

import math

import pytest

from fcu.core.geofence import FenceBreached, FenceCircle
from fcu.core.modes import Arm, CommandResult, LandedState, Mode, SetMode
from fcu.core.setpoints import AttitudeSetpoint, Rejected, TrajectorySetpoint
from quadrotor.rotation import rotation_from_quat
from quadrotor.vec import Vec3
from tests.unit.test_autopilot import RATES, Flight

STREAM_PERIOD_S = 0.02  # 50 Hz, a MAVSDK script's


def tilt_deg(flight: Flight) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, rotation_from_quat(flight.sim.vehicle.attitude).m33))))


def stream(flight: Flight, setpoint, duration_s: float, each=None) -> None:
    end = flight.t_s + duration_s - 1e-9
    next_s = flight.t_s
    while flight.t_s < end:
        if flight.t_s >= next_s - 1e-9:
            sp = setpoint(flight.t_s) if callable(setpoint) else setpoint
            assert not isinstance(flight.autopilot.offboard_setpoint(sp, flight.t_s), Rejected)
            next_s += STREAM_PERIOD_S
        flight.step()
        if each is not None:
            each(flight)


def run(flight: Flight, duration_s: float, each=None) -> None:
    end = flight.t_s + duration_s - 1e-9
    while flight.t_s < end:
        if each is not None:
            each(flight)
        flight.step()


def hover_at(z: float) -> TrajectorySetpoint:
    return TrajectorySetpoint.from_vectors(position_m=Vec3(0.0, 0.0, z), yaw_rad=0.0)


def offboard_in_the_air(z: float = 2.0, **params) -> Flight:
    """Armed in OFFBOARD on the ground, taken off by a position setpoint and hovering at ``z``."""
    flight = Flight(**params)
    flight.autopilot.offboard_setpoint(hover_at(z), 0.0)
    assert flight.request(SetMode(Mode.OFFBOARD)) is CommandResult.ACCEPTED
    assert flight.mode is Mode.DISARMED
    assert flight.request(Arm()) is CommandResult.ACCEPTED and flight.mode is Mode.OFFBOARD
    stream(flight, hover_at(z), 6.0)
    return flight


def test_arming_in_offboard_takes_off_by_setpoint_and_holds_it():
    flight = offboard_in_the_air(2.0)
    assert flight.mode is Mode.OFFBOARD and flight.autopilot.status.landed_state is LandedState.IN_AIR
    assert flight.position.z == pytest.approx(2.0, abs=0.05)
    assert math.hypot(flight.position.x, flight.position.y) < 0.05


def test_the_switch_to_offboard_is_refused_without_a_stream():
    flight = Flight()
    assert flight.request(Arm()) is CommandResult.ACCEPTED
    assert flight.request(SetMode(Mode.OFFBOARD)) is CommandResult.TEMPORARILY_REJECTED
    assert flight.mode is Mode.IDLE


def test_a_velocity_setpoint_is_flown_and_a_far_position_approached_at_the_speed_limit():
    flight = offboard_in_the_air(2.0, MPC_XY_VEL_MAX=3.0)
    # WHEN 1 m/s east is streamed for 3 s THEN the vehicle moves east at about 1 m/s, at its altitude
    velocity = TrajectorySetpoint(velocity_xy_m_s=(1.0, 0.0), position_z_m=2.0, yaw_rad=0.0)
    start_x = flight.position.x
    stream(flight, velocity, 3.0)
    assert flight.sim.vehicle.velocity_m_s.x == pytest.approx(1.0, abs=0.1)
    assert flight.position.x - start_x > 2.0 and flight.position.z == pytest.approx(2.0, abs=0.1)
    # WHEN a position 30 m away is given THEN approached no faster than MPC_XY_VEL_MAX
    far = TrajectorySetpoint.from_vectors(position_m=Vec3(30.0, 0.0, 2.0), yaw_rad=0.0)
    flight.max_speed_m_s = 0.0
    stream(flight, far, 15.0)
    assert flight.max_speed_m_s < 3.0 * 1.05
    assert flight.position.x == pytest.approx(30.0, abs=0.1)


def test_an_attitude_and_thrust_setpoint_is_flown():
    flight = offboard_in_the_air(3.0)
    # WHEN level at the hover thrust (MPC_THR_HOVER 0.5 for this vehicle) THEN it stays level and nearly at
    # its altitude
    hover = AttitudeSetpoint(0.5, attitude=(1.0, 0.0, 0.0, 0.0))
    z0 = flight.position.z
    stream(flight, hover, 2.0)
    assert tilt_deg(flight) < 1.0 and abs(flight.position.z - z0) < 0.3
    # WHEN more thrust THEN it climbs
    stream(flight, AttitudeSetpoint(0.6, attitude=(1.0, 0.0, 0.0, 0.0)), 1.0)
    assert flight.sim.vehicle.velocity_m_s.z > 0.5


def test_lost_setpoints_hold_within_com_of_loss_t_and_one_position_tick():
    flight = offboard_in_the_air(2.0)
    last_s = flight.t_s - STREAM_PERIOD_S
    flight.run_until(lambda: flight.mode is not Mode.OFFBOARD, 3.0)
    # default COM_OBL_RC_ACT position mode, no sticks: PX4's fallback, hold
    assert flight.mode is Mode.HOLD
    assert flight.t_s - last_s <= 1.0 + 0.01 + 0.02 + 1e-6
    run(flight, 2.0)
    texts = [e.reason for e in flight.events if hasattr(e, "reason")]
    assert sum("Failsafe: offboard setpoints lost" in t for t in texts) == 1


@pytest.mark.parametrize("controller", [0, 1, 2, 3])  # pid, geometric, smc, hybrid
def test_the_tilt_limit_holds_in_offboard(controller):
    # GIVEN MPC_TILTMAX_AIR 20 deg, MPC_ACC_HOR 5 m/s^2 (the reference alone would tilt 27 deg)
    flight = Flight(MPC_TILTMAX_AIR=20.0, MPC_ACC_HOR=5.0, FCU_CONTROLLER=controller)
    flight.autopilot.offboard_setpoint(hover_at(3.0), 0.0)
    flight.request(SetMode(Mode.OFFBOARD))
    flight.request(Arm())
    stream(flight, hover_at(3.0), 5.0)
    vehicle, desired = [0.0], [0.0]

    def watch(f):
        vehicle[0] = max(vehicle[0], tilt_deg(f))
        desired[0] = max(desired[0], math.degrees(math.acos(f.telemetry.attitude_target.attitude.m33)))

    # WHEN a position 20 m away is asked for
    stream(flight, TrajectorySetpoint.from_vectors(position_m=Vec3(20.0, 0.0, 3.0), yaw_rad=0.0), 6.0, watch)
    # THEN the desired tilt reaches the limit and no further; the vehicle follows within its attitude transient
    assert desired[0] == pytest.approx(20.0, abs=1e-6)
    assert vehicle[0] < 20.0 + 3.0


def desired_tilt_deg(flight: Flight) -> float:
    return math.degrees(math.acos(flight.telemetry.attitude_target.attitude.m33))


def test_a_controller_change_keeps_the_tilt_limit():
    # GIVEN the hybrid controller, then PID and MPC_TILTMAX_AIR 25 set on the ground (a rebuilt controller)
    flight = Flight(FCU_CONTROLLER=3, MPC_ACC_HOR=5.0)
    for name, value in (("FCU_CONTROLLER", 0), ("MPC_TILTMAX_AIR", 25.0)):
        assert flight.autopilot.params.set(name, value, on_ground=True).accepted
    flight.autopilot.apply_parameters()
    assert flight.autopilot.status.controller == "pid"
    flight.autopilot.offboard_setpoint(hover_at(3.0), 0.0)
    flight.request(SetMode(Mode.OFFBOARD))
    flight.request(Arm())
    stream(flight, hover_at(3.0), 5.0)
    # WHEN a far point is asked for THEN the desired tilt stops at the limit
    most = [0.0]
    far = TrajectorySetpoint.from_vectors(position_m=Vec3(20.0, 0.0, 3.0), yaw_rad=0.0)
    stream(flight, far, 3.0, lambda f: most.__setitem__(0, max(most[0], desired_tilt_deg(f))))
    assert most[0] == pytest.approx(25.0, abs=1e-6)
    # WHEN MPC_TILTMAX_AIR changes in flight THEN the same controller takes it
    assert flight.autopilot.params.set("MPC_TILTMAX_AIR", 20.0, on_ground=False).accepted
    flight.autopilot.apply_parameters()
    most[0] = 0.0
    back = TrajectorySetpoint.from_vectors(position_m=Vec3(0.0, 0.0, 3.0), yaw_rad=0.0)
    stream(flight, back, 3.0, lambda f: most.__setitem__(0, max(most[0], desired_tilt_deg(f))))
    assert most[0] == pytest.approx(20.0, abs=1e-6)


def test_position_mode_moves_with_the_stick_and_holds_when_centred():
    flight = offboard_in_the_air(2.0)
    sp = flight.autopilot
    sp.manual_control(0, 0, 500, 0, flight.t_s)
    assert flight.request(SetMode(Mode.POSCTL)) is CommandResult.ACCEPTED and flight.mode is Mode.POSCTL

    def sticks(x, z=500):
        return lambda f: sp.manual_control(x, 0, z, 0, f.t_s)

    # WHEN the pitch stick is half forward for 3 s (heading east) THEN it flies east
    x0 = flight.position.x
    run(flight, 3.0, sticks(500))
    assert flight.position.x - x0 > 1.0 and flight.mode is Mode.POSCTL
    # WHEN centred THEN it brakes and holds where it stopped
    run(flight, 4.0, sticks(0))
    held = flight.position
    run(flight, 2.0, sticks(0))
    assert math.dist(flight.position, held) < 0.05 and flight.position.z == pytest.approx(2.0, abs=0.15)


def test_stick_loss_returns_by_default():
    flight = offboard_in_the_air(2.0)
    flight.autopilot.manual_control(0, 0, 500, 0, flight.t_s)
    flight.request(SetMode(Mode.POSCTL))
    last = flight.t_s
    flight.run_until(lambda: flight.mode is not Mode.POSCTL, 2.0)
    assert flight.mode is Mode.RTL and flight.t_s - last <= 0.5 + 0.02


@pytest.mark.parametrize("phase", range(5))  # the arrival at each attitude tick of a position period
def test_a_setpoint_is_used_by_the_next_position_tick(phase):
    # GIVEN hovering in offboard
    flight = offboard_in_the_air(2.0)
    for _ in range(phase):
        flight.step()
    # WHEN a velocity setpoint arrives (before this tick, as the edge hands it over)
    arrived = flight.t_s
    flight.autopilot.offboard_setpoint(TrajectorySetpoint(velocity_xy_m_s=(1.0, 0.0), position_z_m=2.0), arrived)
    # THEN the position loop's reference answers it (its jerk) within one position period (10 ms)
    while abs(flight.telemetry.reference.jerk.x) < 1e-9:
        flight.step()
        assert flight.t_s - arrived < 0.02, "the setpoint was not used within a position period"
    used = flight.t_s - RATES.attitude_dt_s  # the tick that sampled it
    assert used - arrived <= 0.01 - RATES.attitude_dt_s + 1e-9


def in_stick_mode(mode: Mode) -> Flight:
    flight = offboard_in_the_air(3.0)
    flight.autopilot.manual_control(0, 0, 500, 0, flight.t_s)
    assert flight.request(SetMode(mode)) is CommandResult.ACCEPTED and flight.mode is mode
    return flight


def test_altitude_mode_tilts_with_the_stick_and_holds_the_altitude():
    flight = in_stick_mode(Mode.ALTCTL)
    sp = flight.autopilot
    # WHEN the roll stick is a quarter right for 2 s (MPC_MAN_TILT_MAX 35 deg: about 9 deg), throttle centred
    run(flight, 2.0, lambda f: sp.manual_control(0, 250, 500, 0, f.t_s))
    # THEN it tilts towards its right (south, heading east) and keeps its altitude
    assert tilt_deg(flight) == pytest.approx(35.0 * 0.25, abs=1.5)
    assert flight.sim.vehicle.velocity_m_s.y < -0.5 and flight.position.z == pytest.approx(3.0, abs=0.2)
    # WHEN the throttle is pushed up THEN it climbs
    run(flight, 1.5, lambda f: sp.manual_control(0, 0, 1000, 0, f.t_s))
    assert flight.sim.vehicle.velocity_m_s.z > 1.0


def test_stabilized_flies_the_throttle_as_thrust():
    flight = in_stick_mode(Mode.STABILIZED)
    sp = flight.autopilot
    # centred throttle is MPC_THR_HOVER (0.5, this vehicle's hover): nearly level flight, no large climb or fall
    run(flight, 2.0, lambda f: sp.manual_control(0, 0, 500, 0, f.t_s))
    assert tilt_deg(flight) < 1.0 and abs(flight.sim.vehicle.velocity_m_s.z) < 0.3
    # throttle down: it descends
    run(flight, 1.0, lambda f: sp.manual_control(0, 0, 200, 0, f.t_s))
    assert flight.sim.vehicle.velocity_m_s.z < -0.5


def test_an_offboard_setpoint_outside_the_geofence_meets_the_breach_action():
    # GIVEN a hover in OFFBOARD inside an inclusion circle of 6 m (GF_ACTION 3, return)
    flight = offboard_in_the_air(2.0, GF_ACTION=3, RTL_RETURN_ALT=3.0, RTL_DESCEND_ALT=3.0, RTL_LAND_DELAY=0.0)
    flight.autopilot.set_geofence_areas((FenceCircle((0.0, 0.0), 6.0),))
    # WHEN the companion streams a position 15 m east (PX4 flies it and its breach check acts)
    far = TrajectorySetpoint.from_vectors(position_m=Vec3(15.0, 0.0, 2.0), yaw_rad=0.0)
    stream(flight, far, 8.0)
    # THEN the breach is said once, OFFBOARD is left for RTL where it crossed, and it comes back home
    breaches = [e for e in flight.events if isinstance(e, FenceBreached)]
    assert len(breaches) == 1 and breaches[0].action == "return"
    assert Mode.RTL in flight.modes() and flight.mode is not Mode.OFFBOARD
    run(flight, 40.0)
    assert flight.mode is Mode.DISARMED and math.hypot(flight.position.x, flight.position.y) < 0.5
