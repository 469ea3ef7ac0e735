"""Health, battery, sensors and failure injection as MAVSDK 4.1 scripts see them (Telemetry and Failure plugins)."""

from __future__ import annotations

import math

import pytest
from mavsdk.asyncio.plugins.failure import FailureAsync, FailureError, FailureType, FailureUnit
from test_mavlink_mavsdk import Drone, first, with_drone, with_home

from gcs_tools.sitl.pytest_plugin import EmulatedVehicle

pytestmark = pytest.mark.timeout(90)


@pytest.fixture(scope="module")
def ground(module_emulator_factory) -> EmulatedVehicle:
    return with_home(module_emulator_factory(start="0,0,0", speed=1.0))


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
