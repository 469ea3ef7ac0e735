"""Injected failures as the autopilot lives them (MAV_CMD_INJECT_FAILURE; the MAVLink side is in
fcu/mavlink/failure_injection.py), and the detector of the failures it can see for itself.

Pure. :class:`InjectedFailures` is what is injected now; :class:`StateFaults` turns the vehicle's
true state into what the autopilot is given under it:

- GPS off: the horizontal position and velocity freeze at their last good values (the barometer
  still gives the height) and the estimate is not valid (the autopilot's failsafe lands);
  stuck: frozen but believed; delayed: ``delay_s`` old.
- IMU off (gyro or accelerometer): the whole state freezes and is not valid; stuck: frozen and
  believed; delayed: the whole state ``delay_s`` old.

:class:`MotorFailureDetector` compares the rotor speeds the vehicle reports with those commanded
(as PX4's failure detector reads ESC telemetry): a motor below ``ratio`` of its command for
``trigger_s`` in flight is announced once, and again when it turns as commanded again (only
commands above ``judged_above`` of the top speed are judged). :func:`attitude_failed` is
PX4's FD_FAIL_R / FD_FAIL_P check.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from typing import NamedTuple

from quadrotor.state import VehicleState
from quadrotor.vec import Vec3

HEALTHY = (1.0, 1.0, 1.0, 1.0)
STATE_DELAY_S = 0.5  # how old a "delayed" state is


class Fault(enum.Enum):
    NONE = "ok"
    OFF = "off"
    STUCK = "stuck"
    DELAYED = "delayed"


class InjectedFailures(NamedTuple):
    motor_thrust_factor: tuple[float, float, float, float] = HEALTHY
    gps: Fault = Fault.NONE
    imu: Fault = Fault.NONE
    telemetry_off: bool = False

    @property
    def any(self) -> bool:
        return self != InjectedFailures()


NO_FAILURES = InjectedFailures()


class StateFaults:
    """What the autopilot is given under the injected sensor faults; keeps ``delay_s`` of history."""

    def __init__(self, delay_s: float = STATE_DELAY_S) -> None:
        self.delay_s = delay_s
        self._history: deque[tuple[float, VehicleState]] = deque()
        self._frozen: VehicleState | None = None  # the state when the current fault began
        self._fault: tuple[Fault, Fault] = (Fault.NONE, Fault.NONE)

    def _delayed(self, now_s: float) -> VehicleState:
        while len(self._history) > 1 and self._history[1][0] <= now_s - self.delay_s:
            self._history.popleft()
        return self._history[0][1]

    def apply(self, failures: InjectedFailures, state: VehicleState, now_s: float,
              valid: bool) -> tuple[VehicleState, bool]:
        if self._history and now_s < self._history[-1][0]:  # the vehicle restarted
            self._history.clear()
        self._history.append((now_s, state))
        fault = (failures.gps, failures.imu)
        if fault != self._fault:
            self._fault = fault
            self._frozen = state
        if fault == (Fault.NONE, Fault.NONE):
            while len(self._history) > 1 and self._history[1][0] <= now_s - self.delay_s:
                self._history.popleft()
            return state, valid
        frozen = self._frozen if self._frozen is not None else state
        if failures.imu is not Fault.NONE:
            given = self._delayed(now_s) if failures.imu is Fault.DELAYED else frozen
            return given, valid and failures.imu is not Fault.OFF
        source = self._delayed(now_s) if failures.gps is Fault.DELAYED else frozen
        p, v = state.position_m, state.velocity_m_s
        given = state._replace(position_m=Vec3(source.position_m[0], source.position_m[1], p[2]),
                               velocity_m_s=Vec3(source.velocity_m_s[0], source.velocity_m_s[1], v[2]))
        return given, valid and failures.gps is not Fault.OFF


class MotorEvent(NamedTuple):
    motor: int  # 1..4
    failed: bool  # False: it turns as commanded again


class MotorFailureDetector:
    def __init__(self, ratio: float = 0.85, trigger_s: float = 0.1, slack_rad_s: float = 5.0,
                 judged_above: float = 0.2) -> None:
        self.ratio, self.trigger_s, self.slack_rad_s = ratio, trigger_s, slack_rad_s
        self.judged_above = judged_above  # share of the top speed a command needs to be judged by
        self._low_since: list[float | None] = [None] * 4
        self.failed = [False] * 4

    def update(self, commanded_rad_s, actual_rad_s, rotor_speed_max_rad_s: float, flying: bool,
               now_s: float) -> list[MotorEvent]:
        events = []
        for i, (cmd, actual) in enumerate(zip(commanded_rad_s, actual_rad_s)):
            expected = min(cmd, rotor_speed_max_rad_s)
            if expected < self.judged_above * rotor_speed_max_rad_s:
                continue  # a motor asked to (nearly) stop says nothing either way: its status stays
            low = flying and actual < self.ratio * expected - self.slack_rad_s
            if low:
                since = self._low_since[i] = self._low_since[i] if self._low_since[i] is not None else now_s
                if not self.failed[i] and now_s - since >= self.trigger_s:
                    self.failed[i] = True
                    events.append(MotorEvent(i + 1, True))
            else:
                self._low_since[i] = None
                if self.failed[i] and flying:
                    self.failed[i] = False
                    events.append(MotorEvent(i + 1, False))
        return events

    @property
    def any_failed(self) -> bool:
        return any(self.failed)


def attitude_failed(roll_rad: float, pitch_rad: float, max_roll_deg: float, max_pitch_deg: float) -> bool:
    """PX4's FD_FAIL_R / FD_FAIL_P: roll or pitch beyond the limit."""
    return abs(roll_rad) > math.radians(max_roll_deg) or abs(pitch_rad) > math.radians(max_pitch_deg)
