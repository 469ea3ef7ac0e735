"""MAV_CMD_INJECT_FAILURE as PX4 SITL answers it (param1 FAILURE_UNIT, param2 FAILURE_TYPE, param3
instance), refused with DENIED and the reason unless SYS_FAILURE_EN = 1.

What can be injected (and FAILURE_TYPE_OK ends each):

- FAILURE_UNIT_SYSTEM_MOTOR: OFF (no thrust) or SLOW (half the thrust), instance 1..4 one motor,
  0 all of them; the vehicle process applies it (sent over the bus).
- FAILURE_UNIT_SENSOR_GPS: OFF (GPS lost), STUCK, DELAYED; FAILURE_UNIT_SENSOR_GYRO / _ACCEL: OFF
  (the state estimate lost), STUCK, DELAYED (fcu.core.injected_failures.StateFaults).
- FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL: OFF stops the telemetry streams (commands are still
  acknowledged, so OK can end it).

Anything else is UNSUPPORTED; a non-finite or fractional number, or an instance that does not
exist, is DENIED. Each refusal has its reason, for a STATUSTEXT. (MAVSDK's Failure plugin reads
SYS_FAILURE_EN when it starts: docs/field-notes.md, "Health, battery and failure injection".)
"""

from __future__ import annotations

import math
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.injected_failures import Fault, InjectedFailures
from fcu.mavlink.vocabulary import MavResult

MOTOR_COUNT = 4
SLOW_THRUST_FACTOR = 0.5  # FAILURE_TYPE_SLOW on a motor: half its thrust

UNIT_NAMES = {
    mavlink.FAILURE_UNIT_SYSTEM_MOTOR: "motor", mavlink.FAILURE_UNIT_SENSOR_GPS: "GPS",
    mavlink.FAILURE_UNIT_SENSOR_GYRO: "gyro", mavlink.FAILURE_UNIT_SENSOR_ACCEL: "accelerometer",
    mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL: "MAVLink telemetry",
}
TYPE_NAMES = {
    mavlink.FAILURE_TYPE_OK: "ok", mavlink.FAILURE_TYPE_OFF: "off", mavlink.FAILURE_TYPE_STUCK: "stuck",
    mavlink.FAILURE_TYPE_GARBAGE: "garbage", mavlink.FAILURE_TYPE_WRONG: "wrong", mavlink.FAILURE_TYPE_SLOW: "slow",
    mavlink.FAILURE_TYPE_DELAYED: "delayed", mavlink.FAILURE_TYPE_INTERMITTENT: "intermittent",
}
_SENSOR_FAULTS = {mavlink.FAILURE_TYPE_OK: Fault.NONE, mavlink.FAILURE_TYPE_OFF: Fault.OFF,
                  mavlink.FAILURE_TYPE_STUCK: Fault.STUCK, mavlink.FAILURE_TYPE_DELAYED: Fault.DELAYED}
_MOTOR_FACTORS = {mavlink.FAILURE_TYPE_OK: 1.0, mavlink.FAILURE_TYPE_OFF: 0.0,
                  mavlink.FAILURE_TYPE_SLOW: SLOW_THRUST_FACTOR}


class Injection(NamedTuple):
    result: MavResult
    failures: InjectedFailures  # what is injected after the command (unchanged when refused)
    text: str  # what to announce: the refusal's reason or what was injected


def _whole(value: float) -> int | None:
    return int(value) if math.isfinite(value) and value == int(value) else None


def inject(current: InjectedFailures, enabled: bool, unit_param: float, type_param: float,
           instance_param: float) -> Injection:
    if not enabled:
        return Injection(MavResult.DENIED, current, "Failure injection disabled (set SYS_FAILURE_EN to 1)")
    unit, kind, instance = _whole(unit_param), _whole(type_param), _whole(instance_param)
    if unit is None or kind is None or instance is None:
        return Injection(MavResult.DENIED, current, "Failure injection: unit, type and instance must be whole numbers "
                                                    f"(got {unit_param:g}, {type_param:g}, {instance_param:g})")
    if unit not in UNIT_NAMES:
        return Injection(MavResult.UNSUPPORTED, current, f"Failure injection: unit {unit} not supported")
    if kind not in TYPE_NAMES:
        return Injection(MavResult.DENIED, current, f"Failure injection: type {kind} does not exist")
    what = f"{UNIT_NAMES[unit]} {TYPE_NAMES[kind]}"
    if unit == mavlink.FAILURE_UNIT_SYSTEM_MOTOR:
        if kind not in _MOTOR_FACTORS:
            return Injection(MavResult.UNSUPPORTED, current, f"Failure injection: {what} not supported")
        if not 0 <= instance <= MOTOR_COUNT:
            return Injection(MavResult.DENIED, current,
                             f"Failure injection: no motor {instance} (1..{MOTOR_COUNT}, 0 all)")
        factors = list(current.motor_thrust_factor)
        for i in range(MOTOR_COUNT) if instance == 0 else (instance - 1,):
            factors[i] = _MOTOR_FACTORS[kind]
        name = "all motors" if instance == 0 else f"motor {instance}"
        return Injection(MavResult.ACCEPTED, current._replace(motor_thrust_factor=tuple(factors)),
                         f"Failure injected: {name} {TYPE_NAMES[kind]}")
    if instance not in (0, 1):  # one GPS, one IMU, one link
        return Injection(MavResult.DENIED, current, f"Failure injection: no {UNIT_NAMES[unit]} instance {instance}")
    if unit == mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL:
        if kind not in (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_OFF):
            return Injection(MavResult.UNSUPPORTED, current, f"Failure injection: {what} not supported")
        return Injection(MavResult.ACCEPTED, current._replace(telemetry_off=kind == mavlink.FAILURE_TYPE_OFF),
                         f"Failure injected: {what}")
    if kind not in _SENSOR_FAULTS:
        return Injection(MavResult.UNSUPPORTED, current, f"Failure injection: {what} not supported")
    field = "gps" if unit == mavlink.FAILURE_UNIT_SENSOR_GPS else "imu"
    return Injection(MavResult.ACCEPTED, current._replace(**{field: _SENSOR_FAULTS[kind]}), f"Failure injected: {what}")
