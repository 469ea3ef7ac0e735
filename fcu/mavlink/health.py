"""SYS_STATUS's sensor bits and the pre-arm check, as PX4 SITL reports them.

PX4 SITL marks present, enabled and healthy the gyroscope, accelerometer, magnetometer,
barometer, GPS, the AHRS (its estimator), the battery and the control stages, and the pre-arm
check bit (MAV_SYS_STATUS_PREARM_CHECK) healthy while every pre-arm check passes. Clients read
them: MAVSDK's ``health`` (gyro, accel and mag calibration, local and global position from the GPS
bit) and ``health_all_ok``, ``is_armable`` from the pre-arm bit; pymavlink scripts wait on it
(docs/field-notes.md, "Health, battery and failure injection").

Here the simulated sensors are healthy unless a failure is injected: GPS off clears GPS; a gyro or
accelerometer off clears that sensor and the AHRS; no valid state estimate clears the AHRS and
the GPS; a battery at LOW or worse clears BATTERY; a detected motor failure clears MOTOR_OUTPUTS.
"""

from __future__ import annotations

from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.battery_monitor import BatteryWarning
from fcu.core.injected_failures import Fault, InjectedFailures

GYRO = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
ACCEL = mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
MAG = mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
BARO = mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
GPS = mavlink.MAV_SYS_STATUS_SENSOR_GPS
AHRS = mavlink.MAV_SYS_STATUS_AHRS
BATTERY = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
MOTORS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
CONTROL = (mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL)
SENSORS = GYRO | ACCEL | MAG | BARO | GPS | AHRS


class HealthInputs(NamedTuple):
    state_valid: bool
    on_ground: bool
    armed: bool
    battery_present: bool = False
    battery_warning: BatteryWarning = BatteryWarning.NONE
    battery_remaining: float | None = None
    failures: InjectedFailures = InjectedFailures()
    motor_failed: bool = False


class SensorBits(NamedTuple):
    present: int
    enabled: int
    health: int


def prearm_failures(h: HealthInputs) -> list[str]:
    """What stops arming now (empty: armable): the supervisor's checks (fcu.core.modes: a valid state
    estimate, on the ground; armed, the latter no longer applies) and :func:`edge_prearm_failures`."""
    failed = []
    if not h.state_valid:
        failed.append("no valid state estimate")
    if not h.armed and not h.on_ground:
        failed.append("not on the ground")
    return failed + edge_prearm_failures(h)


def edge_prearm_failures(h: HealthInputs) -> list[str]:
    """The pre-arm checks of what only the edge knows (battery, injected GPS loss), as the refusal says them."""
    failed = []
    if h.failures.gps is Fault.OFF:
        failed.append("GPS lost")
    if h.battery_present and h.battery_warning >= BatteryWarning.LOW:
        pct = f" ({100.0 * h.battery_remaining:.0f} %)" if h.battery_remaining is not None else ""
        failed.append(f"low battery{pct}")
    return failed


def sensor_bits(h: HealthInputs) -> SensorBits:
    present = SENSORS | CONTROL | MOTORS | PREARM | (BATTERY if h.battery_present else 0)
    health = present
    f = h.failures
    if f.gps is Fault.OFF:
        health &= ~GPS
    if f.imu is Fault.OFF:
        health &= ~(GYRO | ACCEL | AHRS)
    if not h.state_valid:
        health &= ~(AHRS | GPS | CONTROL)
    if h.battery_present and h.battery_warning >= BatteryWarning.LOW:
        health &= ~BATTERY
    if h.motor_failed:
        health &= ~MOTORS
    if prearm_failures(h):
        health &= ~PREARM
    return SensorBits(present, present, health)
