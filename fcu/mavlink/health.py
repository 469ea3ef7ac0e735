"""SYS_STATUS's sensor bits and the pre-arm check, as PX4 SITL reports them.

PX4 SITL marks present, enabled and healthy the gyroscope, accelerometer, magnetometer,
barometer, GPS, the AHRS (its estimator), the battery and the control stages, and the pre-arm
check bit (MAV_SYS_STATUS_PREARM_CHECK) healthy while every pre-arm check passes. Clients read
them: MAVSDK's ``health`` (gyro, accel and mag calibration, local and global position from the GPS
bit) and ``health_all_ok``, ``is_armable`` from the pre-arm bit; pymavlink scripts wait on it
(docs/field-notes.md, "Health, battery and failure injection").

Here the simulated sensors are healthy unless a failure is injected: GPS off clears GPS; a gyro or
accelerometer off clears that sensor and the AHRS; no valid state estimate clears the AHRS and
the GPS; a battery at LOW or worse clears BATTERY; a detected motor failure clears MOTOR_OUTPUTS. The
pre-arm bit is the core's answer (:mod:`fcu.core.arming_checks`, in the telemetry's status): cleared while
any pre-arm check fails; :func:`arming_refusal_texts` words a refused arm as PX4 does.
"""

from __future__ import annotations

from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.arming_checks import ArmingCheck, ArmingFailure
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
    arming_failures: tuple[ArmingFailure, ...] = ()  # the core's pre-arm checks failing now (FlightStatus)
    battery_present: bool = False
    battery_warning: BatteryWarning = BatteryWarning.NONE
    failures: InjectedFailures = InjectedFailures()
    motor_failed: bool = False


class SensorBits(NamedTuple):
    present: int
    enabled: int
    health: int


# How PX4 says each failed pre-arm check in a STATUSTEXT (its HealthAndArmingChecks' mavlink_log lines, or
# "Preflight Fail: " and the check's event text where it has no line of its own), and the severity
# (docs/field-notes.md, "Pre-arm checks and flight logs (PX4)").
PREFLIGHT_TEXTS: dict[ArmingCheck, tuple[int, str]] = {
    ArmingCheck.STATE_ESTIMATE: (mavlink.MAV_SEVERITY_CRITICAL, "Preflight Fail: No valid local position estimate"),
    ArmingCheck.NOT_LANDED: (mavlink.MAV_SEVERITY_CRITICAL, "Preflight Fail: vehicle not landed"),
    ArmingCheck.MODE_REQUIREMENT: (mavlink.MAV_SEVERITY_CRITICAL, "Preflight Fail:"),  # + the mode's need
    ArmingCheck.LOW_BATTERY: (mavlink.MAV_SEVERITY_EMERGENCY, "Preflight Fail: low battery"),
    ArmingCheck.GPS: (mavlink.MAV_SEVERITY_CRITICAL, "Preflight Fail: Estimator not using GPS"),
    ArmingCheck.GEOFENCE_MAX_DISTANCE: (mavlink.MAV_SEVERITY_CRITICAL, "Geofence: exceeding maximum distance to Home"),
    ArmingCheck.GEOFENCE_MAX_ALTITUDE: (mavlink.MAV_SEVERITY_CRITICAL,
                                        "Geofence: exceeding maximum altitude above Home"),
    ArmingCheck.GEOFENCE: (mavlink.MAV_SEVERITY_CRITICAL, "Geofence: approaching or outside geofence"),
}
ARMING_DENIED = "Arming denied: Resolve system health failures first"  # PX4 commander's, after the checks' lines


def arming_refusal_texts(failures: tuple[ArmingFailure, ...]) -> list[tuple[int, str]]:
    """A refused arm as PX4 says it: a line per failed check, then commander's "Arming denied" line."""
    texts = []
    for failure in failures:
        severity, text = PREFLIGHT_TEXTS[failure.check]
        if failure.detail:
            text = f"{text} {failure.detail}" if failure.check is ArmingCheck.MODE_REQUIREMENT \
                else f"{text} ({failure.detail})"
        texts.append((severity, text))
    return texts + [(mavlink.MAV_SEVERITY_CRITICAL, ARMING_DENIED)]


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
    if h.arming_failures:  # one source of truth: the core's checks (fcu.core.arming_checks)
        health &= ~PREARM
    return SensorBits(present, present, health)
