"""DO_ORBIT, DO_CHANGE_SPEED, DO_SET_HOME, NAV_TAKEOFF while disarmed and DO_FLIGHTTERMINATION with real clients:
MAVSDK 4.1 (Action.do_orbit, set_current_speed, takeoff) and pymavlink (COMMAND_LONG / COMMAND_INT), each
bad input answered with its MAV_RESULT and a STATUSTEXT, nothing changed. GIVEN / WHEN / THEN in each test.

MAVSDK drives the API port; a second link (``gcs_link=True``, where QGroundControl would listen) watches
what a ground station sees (ORBIT_EXECUTION_STATUS, HEARTBEAT, HOME_POSITION).
"""

from __future__ import annotations

import math

import pytest
from mavlink_helpers import local_ned_m, wait_position_ned, wait_until
from mavsdk.asyncio.plugins.action import ActionError, OrbitYawBehavior
from mavsdk.asyncio.plugins.telemetry import FlightMode
from test_mavlink_mavsdk import Drone, first, with_drone, with_home

from gcs_tools.client import connect, mavlink
from gcs_tools.client.commands import MavResult
from gcs_tools.sitl.pytest_plugin import EmulatedVehicle
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

FRAME = LocalFrame(DEFAULT_ORIGIN)
pytestmark = pytest.mark.timeout(120)
PX4_ORBIT_CUSTOM_MODE = (3 << 16) | (1 << 24)  # POSCTL.ORBIT


@pytest.fixture
def flight(emulator_factory) -> EmulatedVehicle:
    return with_home(emulator_factory(start="0,0,0", gcs_link=True))


def gcs_link(vehicle: EmulatedVehicle):
    return connect(vehicle.gcs_url, system_id=vehicle.system_id, timeout_s=10.0, heartbeat_period_s=0.25)


async def take_off(d: Drone, altitude_m: float = 5.0) -> None:
    await first(d.telemetry.subscribe_health_all_ok(), lambda ok: True, 5.0, "health")
    await d.action.set_takeoff_altitude(altitude_m)
    await d.action.arm()
    await d.action.takeoff()
    await first(d.telemetry.subscribe_position(), lambda p: abs(p.relative_altitude_m - altitude_m) < 0.3, 20.0,
                f"{altitude_m} m up")
    await d.wait_mode(FlightMode.HOLD, 10.0, "HOLD after takeoff")


def test_mavsdk_do_orbit_flies_the_radius_and_speed_and_reports_it(flight: EmulatedVehicle) -> None:
    center = FRAME.geodetic_from_enu((8.0, 0.0, 5.0))  # 8 m east of the take-off point, 5 m up

    async def body(d: Drone):
        await take_off(d)
        # WHEN MAVSDK asks for an 8 m orbit at 3 m/s, clockwise, facing the centre, around that point
        await d.action.do_orbit(8.0, 3.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, center.lat_deg,
                                center.lon_deg, center.alt_amsl_m)
        # THEN once circling (after the approach and the ramp) the telemetry stays on the circle at the speed
        await first(d.telemetry.subscribe_position_velocity_ned(),
                    lambda p: math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) > 2.5, 40.0, "circling")
        samples = []
        async for pv in d.telemetry.subscribe_position_velocity_ned():
            samples.append(pv)
            if len(samples) >= 400:
                break
        return samples

    samples = with_drone(flight, body, bound_s=90.0)
    late = samples[len(samples) // 2:]
    radii = [math.hypot(s.position.north_m - 0.0, s.position.east_m - 8.0) for s in late]
    speeds = [math.hypot(s.velocity.north_m_s, s.velocity.east_m_s) for s in late]
    assert min(radii) > 7.4 and max(radii) < 8.6, (min(radii), max(radii))
    assert 2.6 < sum(speeds) / len(speeds) < 3.4, sum(speeds) / len(speeds)
    assert all(abs(s.position.down_m + 5.0) < 0.5 for s in late)
    # AND clockwise seen from above: in NED (z down) r x v about the centre has a positive z
    spin = [(s.position.north_m * s.velocity.east_m_s - (s.position.east_m - 8.0) * s.velocity.north_m_s) for s in late]
    assert sum(spin) / len(spin) > 0.0
    # AND a ground station sees POSCTL.ORBIT and ORBIT_EXECUTION_STATUS with the signed radius and the centre
    with gcs_link(flight) as link:
        hb = link.wait_for("HEARTBEAT", lambda m: m.custom_mode == PX4_ORBIT_CUSTOM_MODE, 5.0)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = link.wait_for("ORBIT_EXECUTION_STATUS", timeout_s=5.0)
        assert status.radius == pytest.approx(8.0) and status.frame == mavlink.MAV_FRAME_GLOBAL
        assert status.x == round(center.lat_deg * 1e7) and status.y == round(center.lon_deg * 1e7)
        assert status.z == pytest.approx(center.alt_amsl_m, abs=0.01)


def test_orbit_bad_input_is_refused_with_a_reason_and_nothing_changes(flight: EmulatedVehicle) -> None:
    with gcs_link(flight) as link:
        # GIVEN a hovering vehicle
        assert link.arm() is MavResult.ACCEPTED
        assert link.takeoff() is MavResult.ACCEPTED
        link.wait_for("HEARTBEAT", lambda m: (m.custom_mode >> 24) == 3 and (m.custom_mode >> 16) & 0xFF == 4,
                      20.0, what="AUTO.LOITER after takeoff")
        orbit = mavlink.MAV_CMD_DO_ORBIT
        nan = math.nan
        cases = [
            ((2000.0, 2.0, nan, nan, nan, nan, nan), False, "Orbit radius limit exceeded"),
            ((0.5, 2.0, nan, nan, nan, nan, nan), False, "Orbit radius limit exceeded"),
            ((math.inf, 2.0, nan, nan, nan, nan, nan), False, "radius must be finite"),
            ((10.0, -2.0, nan, nan, nan, nan, nan), False, "velocity -2"),
            ((10.0, 2.0, 7.0, nan, nan, nan, nan), False, "yaw behaviour 7"),
            ((10.0, 2.0, nan, nan, 95.0, 8.0, nan), False, "latitude 95"),
        ]
        for params, use_int, text in cases:
            before = len(link.statustexts())
            # WHEN the bad orbit is sent THEN DENIED and a STATUSTEXT says why
            assert link.command(orbit, *params, use_int=use_int) is MavResult.DENIED, text
            link.wait_statustext(text, after=before)
        # AND a COMMAND_INT in a local frame is DENIED
        before = len(link.statustexts())
        assert link.command(orbit, 10.0, 2.0, nan, nan, 1.0, 1.0, nan, use_int=True,
                            frame=mavlink.MAV_FRAME_LOCAL_NED) is MavResult.DENIED
        link.wait_statustext("not a global frame", after=before)
        # AND the vehicle still holds (AUTO.LOITER), no orbit status sent
        hb = link.wait_for("HEARTBEAT", timeout_s=3.0)
        assert hb.custom_mode == (4 << 16) | (3 << 24)
        assert link.latest("ORBIT_EXECUTION_STATUS") is None
        # AND a clamped speed is flown and said: 30 m/s on 10 m is lowered to sqrt(2 * 10)
        before = len(link.statustexts())
        assert link.command(orbit, 10.0, 30.0, nan, nan, nan, nan, nan) is MavResult.ACCEPTED
        link.wait_statustext("Orbit velocity lowered to 4.47", after=before)


def test_mavsdk_set_current_speed_changes_the_leg_being_flown(flight: EmulatedVehicle) -> None:
    far = FRAME.geodetic_from_enu((0.0, 40.0, 5.0))  # 40 m north

    async def body(d: Drone):
        await take_off(d)
        # GIVEN a reposition 80 m north at the cruise speed (MPC_XY_CRUISE 5 m/s)
        await d.action.goto_location(far.lat_deg, far.lon_deg, far.alt_amsl_m, 0.0)
        await first(d.telemetry.subscribe_position_velocity_ned(), lambda p: p.velocity.north_m_s > 2.0, 20.0,
                    "moving north")
        # WHEN MAVSDK sets the current speed to 2 m/s (DO_CHANGE_SPEED)
        await d.action.set_current_speed(2.0)
        # THEN the rest of the leg is flown at 2 m/s at most, and it does reach 2 m/s
        speeds = []
        async for pv in d.telemetry.subscribe_position_velocity_ned():
            speeds.append(math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s))
            if pv.position.north_m > 39.0:  # arrived
                break
        return speeds

    speeds = with_drone(flight, body, bound_s=100.0)
    # from the first sample under 2 m/s: the re-planned leg starts from where the vehicle was, and slows it first
    settled = speeds[next(i for i, v in enumerate(speeds) if v < 2.0):]
    assert max(settled) < 2.3, max(settled)
    assert max(settled) > 1.7, max(settled)
    with gcs_link(flight) as link:
        # AND a bad speed is refused with a reason
        before = len(link.statustexts())
        assert link.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1.0, math.nan) is MavResult.DENIED
        link.wait_statustext("not a number", after=before)
        assert link.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1.0, 50.0) is MavResult.DENIED
        # AND -1 goes back to the default
        assert link.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1.0, -1.0) is MavResult.ACCEPTED


def test_set_home_by_command_long_and_int_then_rtl_goes_there(flight: EmulatedVehicle) -> None:
    with gcs_link(flight) as link:
        set_home = mavlink.MAV_CMD_DO_SET_HOME
        old = link.wait_for("HOME_POSITION", timeout_s=5.0, include_latest=True)
        # WHEN the coordinates are not finite THEN DENIED (PX4), a STATUSTEXT, the home unchanged
        before = len(link.statustexts())
        assert link.command(set_home, 0.0, 0, 0, 0, math.nan, 8.5, 500.0) is MavResult.DENIED
        link.wait_statustext("must be finite", after=before)
        assert link.command(set_home, 0.0, 0, 0, 0, 95.0, 8.5, 500.0) is MavResult.DENIED
        assert link.command(set_home, 0.0, 0, 0, 0, 1.0, 1.0, 500.0, use_int=True,
                            frame=mavlink.MAV_FRAME_LOCAL_NED) is MavResult.DENIED
        assert link.wait_for("HOME_POSITION", timeout_s=5.0).latitude == old.latitude
        # WHEN set by COMMAND_LONG to a point 12 m east THEN ACCEPTED and HOME_POSITION re-sent with it
        home = FRAME.geodetic_from_enu((12.0, 0.0, 0.0))
        assert link.command(set_home, 0.0, 0, 0, 0, home.lat_deg, home.lon_deg, home.alt_amsl_m) is MavResult.ACCEPTED
        got = link.wait_for("HOME_POSITION", lambda m: abs(m.y - 12.0) < 0.05, 3.0)
        assert abs(got.longitude - round(home.lon_deg * 1e7)) <= 10  # 1e-6 deg: the ENU round trip's cm
        # AND by COMMAND_INT (GLOBAL_INT) the same
        assert link.command(set_home, 0.0, 0, 0, 0, home.lat_deg, home.lon_deg, home.alt_amsl_m, use_int=True,
                            frame=mavlink.MAV_FRAME_GLOBAL_INT) is MavResult.ACCEPTED
        # WHEN armed (the manual home kept), flown up and returned THEN it lands at the new home
        assert link.arm() is MavResult.ACCEPTED
        assert link.takeoff() is MavResult.ACCEPTED
        wait_position_ned(link, (None, None, -2.2), 0.4, 20.0)
        assert link.wait_for("HOME_POSITION", timeout_s=5.0).y == pytest.approx(12.0, abs=0.05)
        for name, value in {"RTL_RETURN_ALT": 5.0, "RTL_LAND_DELAY": 0.0}.items():
            assert link.param_set(name, value).accepted
        assert link.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) is MavResult.ACCEPTED
        link.wait_for("EXTENDED_SYS_STATE", lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, 60.0)
        north, east, _ = local_ned_m(link)
        assert abs(east - 12.0) < 1.0 and abs(north) < 1.0, (north, east)
        # AND "use current position" (param1 = 1) sets it where the vehicle is
        assert link.command(set_home, 1.0) is MavResult.ACCEPTED


def test_mavsdk_takeoff_while_disarmed_is_accepted_and_arming_takes_off(flight: EmulatedVehicle) -> None:
    async def body(d: Drone):
        await first(d.telemetry.subscribe_health_all_ok(), lambda ok: True, 5.0, "health")
        await d.action.set_takeoff_altitude(3.0)
        # WHEN MAVSDK asks a disarmed vehicle to take off THEN it succeeds (PX4 switches to AUTO.TAKEOFF)
        await d.action.takeoff()
        await d.wait_mode(FlightMode.TAKEOFF, 5.0, "TAKEOFF selected while disarmed")
        assert await d.telemetry.armed() is False
        # WHEN armed THEN it climbs to MIS_TAKEOFF_ALT and holds
        await d.action.arm()
        await first(d.telemetry.subscribe_position(), lambda p: abs(p.relative_altitude_m - 3.0) < 0.3, 20.0,
                    "3 m up")
        await d.wait_mode(FlightMode.HOLD, 10.0, "HOLD after takeoff")

    with_drone(flight, body, bound_s=60.0)


def test_mavsdk_orbit_while_disarmed_is_selected_and_prevents_arming(flight: EmulatedVehicle) -> None:
    async def body(d: Drone):
        await first(d.telemetry.subscribe_health_all_ok(), lambda ok: True, 5.0, "health")
        # WHEN a disarmed vehicle is asked to orbit THEN accepted (PX4 allows any mode change disarmed)
        await d.action.do_orbit(5.0, 2.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, math.nan, math.nan,
                                math.nan)
        # AND arming in ORBIT is refused (PX4's mode requirement)
        with pytest.raises(ActionError):
            await d.action.arm()
        assert await d.telemetry.armed() is False

    with_drone(flight, body, bound_s=30.0)


def test_flight_termination_needs_cbrk_flightterm_then_stops_the_rotors_for_good(flight: EmulatedVehicle) -> None:
    with gcs_link(flight) as link:
        terminate = mavlink.MAV_CMD_DO_FLIGHTTERMINATION
        # GIVEN PX4's default CBRK_FLIGHTTERM (121212: disabled) WHEN termination is asked THEN DENIED and said
        assert link.param_get("CBRK_FLIGHTTERM").value == 121212
        before = len(link.statustexts())
        assert link.command(terminate, 1.0) is MavResult.DENIED
        link.wait_statustext("CBRK_FLIGHTTERM", after=before)
        # GIVEN it enabled WHEN disarmed THEN still DENIED (PX4); param1 0 DENIED too
        assert link.param_set("CBRK_FLIGHTTERM", 0).accepted
        assert link.command(terminate, 1.0) is MavResult.DENIED
        assert link.command(terminate, 0.0) is MavResult.DENIED
        # WHEN hovering at 2.5 m and terminated THEN ACCEPTED, FLIGHT_TERMINATION, and it falls to the ground
        assert link.arm() is MavResult.ACCEPTED
        assert link.takeoff() is MavResult.ACCEPTED
        wait_position_ned(link, (None, None, -2.2), 0.4, 20.0)
        before = len(link.statustexts())
        assert link.command(terminate, 1.0) is MavResult.ACCEPTED
        link.wait_statustext("Flight termination active", after=before)
        hb = link.wait_for("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_FLIGHT_TERMINATION, 3.0)
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        wait_until(link, lambda: local_ned_m(link)[2] > -0.2, 10.0, "on the ground after the fall")
        servo = link.wait_for("SERVO_OUTPUT_RAW", timeout_s=3.0)
        assert servo.servo1_raw == servo.servo2_raw == servo.servo3_raw == servo.servo4_raw
        # AND it cannot be armed again (until the autopilot restarts)
        assert link.arm() is MavResult.TEMPORARILY_REJECTED
        assert link.wait_for("HEARTBEAT", timeout_s=3.0).system_status == mavlink.MAV_STATE_FLIGHT_TERMINATION
