"""Health, battery, sensors and failure injection as MAVSDK 4.1 scripts see them (Telemetry and Failure plugins):
the ground tests share one emulator; GPS stuck and delayed in flight get a fresh one each."""

from __future__ import annotations

import math

import pytest
from mavsdk.asyncio.plugins.failure import FailureAsync, FailureError, FailureType, FailureUnit
from mavsdk.asyncio.plugins.telemetry import FlightMode
from test_mavlink_mavsdk import Drone, first, with_drone, with_home

from gcs_tools.sitl.pytest_plugin import EmulatedVehicle

pytestmark = pytest.mark.timeout(90)


@pytest.fixture(scope="module")
def ground(module_emulator_factory) -> EmulatedVehicle:
    return with_home(module_emulator_factory(start="0,0,0", speed=1.0))


@pytest.fixture
def flight_vehicle(emulator_factory) -> EmulatedVehicle:
    """A fresh emulator for a flight (lockstep, as fast as it goes)."""
    return with_home(emulator_factory(start="0,0,0"))


def test_system_ready_health_and_battery(ground: EmulatedVehicle) -> None:
    async def body(d: Drone):
        t = d.telemetry
        # GIVEN a vehicle on the ground: THEN MAVSDK's "system ready" wait ends (it waited forever before)
        assert await first(t.subscribe_health_all_ok(), lambda ok: ok, 10.0, "health_all_ok") is True
        health = await first(t.subscribe_health(), lambda h: h.is_armable, 5.0, "armable")
        assert health.is_magnetometer_calibration_ok and health.is_gyrometer_calibration_ok
        assert health.is_accelerometer_calibration_ok and health.is_global_position_ok
        assert health.is_local_position_ok and health.is_home_position_ok
        # AND the battery is a full 3S pack, not -1
        battery = await first(t.subscribe_battery(), lambda b: b.remaining_percent > 0, 5.0, "battery")
        assert battery.remaining_percent == pytest.approx(100.0, abs=1.0)
        assert 11.0 < battery.voltage_v <= 12.6

    with_drone(ground, body)


def test_imu_and_scaled_pressure(ground: EmulatedVehicle) -> None:
    async def body(d: Drone):
        t = d.telemetry
        await t.set_rate_imu(20.0)  # HIGHRES_IMU is off until asked for, as on PX4's normal link
        try:
            imu = await first(t.subscribe_imu(), lambda i: True, 5.0, "imu")
            assert imu.acceleration_frd.down_m_s2 == pytest.approx(-9.81, abs=0.1)  # at rest: specific force up
            assert abs(imu.angular_velocity_frd.forward_rad_s) < 0.02
            assert math.hypot(imu.magnetic_field_frd.forward_gauss, imu.magnetic_field_frd.right_gauss) > 0.1
        finally:
            await t.set_rate_imu(0.0)
        pressure = await first(t.subscribe_scaled_pressure(), lambda p: True, 5.0, "scaled pressure")
        assert 940.0 < pressure.absolute_pressure_hpa < 960.0  # ISA at the origin's 488 m

    with_drone(ground, body)


def test_failure_plugin_injects_a_motor_off_and_ok_when_enabled(ground: EmulatedVehicle) -> None:
    async def body(d: Drone):
        # MAVSDK's Failure plugin reads SYS_FAILURE_EN when it starts: a script enables it first, as on PX4
        await d.param.set_param_int("SYS_FAILURE_EN", 1)
        try:
            failure = FailureAsync(d.system)
            await failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
            await failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OK, 1)
            with pytest.raises(FailureError, match="DENIED"):  # a motor that does not exist
                await failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 9)
            with pytest.raises(FailureError, match="UNSUPPORTED"):
                await failure.inject(FailureUnit.SENSOR_AIRSPEED, FailureType.OFF, 0)
        finally:
            await d.param.set_param_int("SYS_FAILURE_EN", 0)
        with pytest.raises(FailureError):  # off again: refused (by MAVSDK itself, from the parameter)
            await FailureAsync(d.system).inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)

    with_drone(ground, body)


# ---- GPS stuck and delayed, injected with MAVSDK's Failure plugin, in flight --------------------------------

NORTH_M = 3.0  # the reposition flown under the fault
LOCAL_POSITION_HZ = 50.0  # LOCAL_POSITION_NED's rate per vehicle second: samples count vehicle time


async def _hover_with_failures_enabled(d: Drone, altitude_m: float = 3.0) -> None:
    await d.param.set_param_int("SYS_FAILURE_EN", 1)  # before the Failure plugin starts: it reads it
    await d.action.set_takeoff_altitude(altitude_m)
    await d.action.arm()
    await d.action.takeoff()
    await d.wait_mode(FlightMode.HOLD, 20.0, "HOLD after takeoff")


async def _positions(d: Drone, vehicle_s: float) -> list:
    """The next ``vehicle_s`` of vehicle time of LOCAL_POSITION_NED (MAVSDK's position_velocity_ned)."""
    wanted, got = round(vehicle_s * LOCAL_POSITION_HZ), []
    async for pv in d.telemetry.subscribe_position_velocity_ned():
        got.append(pv)
        if len(got) >= wanted:
            return got
    raise AssertionError("the position stream ended")


async def _until(d: Drone, done, vehicle_s: float, what: str) -> list:
    """LOCAL_POSITION_NED until ``done`` holds, at most ``vehicle_s`` of vehicle time."""
    got = []
    async for pv in d.telemetry.subscribe_position_velocity_ned():
        got.append(pv)
        if done(pv):
            return got
        if len(got) > vehicle_s * LOCAL_POSITION_HZ:
            raise AssertionError(f"{what}: not within {vehicle_s} s of vehicle time")
    raise AssertionError("the position stream ended")


async def _reposition_north(d: Drone, north_m: float, up_m: float) -> None:
    home = await d.telemetry.home()
    await d.action.goto_location(home.latitude_deg + north_m / 111_195.0, home.longitude_deg,
                                 home.absolute_altitude_m + up_m, 0.0)


@pytest.mark.timeout(240)
def test_gps_stuck_in_flight_freezes_the_horizontal_position_the_autopilot_flies_on(flight_vehicle) -> None:
    async def body(d: Drone):
        await _hover_with_failures_enabled(d)
        failure = FailureAsync(d.system)
        try:
            # GIVEN a hover at 3 m WHEN the GPS is stuck (MAVSDK's Failure plugin) and a reposition 3 m north, 2 m up
            before = (await _positions(d, 0.1))[-1].position
            await failure.inject(FailureUnit.SENSOR_GPS, FailureType.STUCK, 0)
            await _reposition_north(d, NORTH_M, 5.0)
            stuck = await _positions(d, 2.0)
            mode = await d.telemetry.flight_mode()
            health = await d.telemetry.health()
            # WHEN the GPS is back
            await failure.inject(FailureUnit.SENSOR_GPS, FailureType.OK, 0)
            back = await _positions(d, 0.1)
            returned = await _until(d, lambda p: abs(p.position.north_m - NORTH_M) < 0.5
                                    and abs(p.velocity.north_m_s) < 0.2, 40.0, "back at the reposition target")
        finally:
            failure.destroy()
        return before, stuck, mode, health, back, returned

    before, stuck, mode, health, back, returned = with_drone(flight_vehicle, body, bound_s=150.0)
    norths = [p.position.north_m for p in stuck]
    print(f"GPS stuck: reported north {min(norths):.3f}..{max(norths):.3f} m (before {before.north_m:.3f}), "
          f"down {stuck[0].position.down_m:.2f} -> {stuck[-1].position.down_m:.2f} m; after OK north "
          f"{back[-1].position.north_m:.2f} m, farthest {max(p.position.north_m for p in returned):.2f} m, back at "
          f"the target {len(returned) / LOCAL_POSITION_HZ:.1f} s later")
    # THEN the horizontal position and velocity it flies on stay frozen (believed: no failsafe, health as before,
    # PX4 does not see a stuck receiver either) while the barometer's height still follows the climb
    assert max(abs(n - before.north_m) for n in norths) < 1e-3
    assert all(abs(p.velocity.north_m_s) < 0.05 for p in stuck)
    assert stuck[-1].position.down_m < before.down_m - 0.5
    assert mode == FlightMode.HOLD and health.is_global_position_ok and health.is_local_position_ok
    # AND it flew north blind, accelerating towards a target it never saw come closer: with the GPS back it is
    # past the target, and flies back to it (the wait above)
    assert back[-1].position.north_m > NORTH_M + 1.0


@pytest.mark.timeout(240)
def test_gps_delayed_in_flight_the_autopilot_flies_on_a_half_second_old_position(flight_vehicle) -> None:
    async def body(d: Drone):
        await _hover_with_failures_enabled(d)
        failure = FailureAsync(d.system)
        try:
            # GIVEN a hover at 3 m WHEN the GPS is 0.5 s late (MAVSDK's Failure plugin) and a reposition 3 m north
            await failure.inject(FailureUnit.SENSOR_GPS, FailureType.DELAYED, 0)
            await _reposition_north(d, NORTH_M, 3.0)
            delayed = await _positions(d, 15.0)
            mode = await d.telemetry.flight_mode()
            await failure.inject(FailureUnit.SENSOR_GPS, FailureType.OK, 0)
            settling = await _until(d, lambda p: abs(p.position.north_m - NORTH_M) < 0.3
                                    and abs(p.velocity.north_m_s) < 0.2, 20.0, "holding the target again")
            after = await _positions(d, 3.0)
        finally:
            failure.destroy()
        return delayed, mode, settling, after

    delayed, mode, settling, after = with_drone(flight_vehicle, body, bound_s=150.0)
    norths = [p.position.north_m for p in delayed]
    late = norths[-round(5 * LOCAL_POSITION_HZ):]
    print(f"GPS delayed: reported north peaks at {max(norths):.2f} m (target {NORTH_M} m), in the last 5 s of 15 "
          f"{min(late):.2f}..{max(late):.2f} m; with OK holding again {len(settling) / LOCAL_POSITION_HZ:.1f} s later")
    # THEN the estimate stays valid (no failsafe: PX4 does not see a late receiver either) and the position loop,
    # closed on a half-second-old position, does not settle: it swings across the target and keeps swinging
    assert mode == FlightMode.HOLD
    assert max(norths) > NORTH_M + 1.0
    assert min(late) < NORTH_M - 0.5 and max(late) > NORTH_M + 0.5
    # AND with the GPS on time again it holds the target
    assert all(abs(p.position.north_m - NORTH_M) < 0.3 for p in after)
