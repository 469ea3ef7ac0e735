"""The pre-arm checks: may the vehicle arm now, and why not (PX4's commander ``HealthAndArmingChecks``).

Pure: no MAVLink, no clock. One place decides; everyone reads the answer:

- the supervisor (:mod:`fcu.core.modes`) refuses ``Arm`` with these failures (TEMPORARILY_REJECTED, as
  PX4 answers a failed arming check), naming each one;
- the autopilot puts the current failures in its status (:attr:`fcu.core.tick.FlightStatus.arming_failures`),
  from which the MAVLink edge sets SYS_STATUS's pre-arm bit (what MAVSDK's ``is_armable`` and scripts read)
  and words the refusal as PX4 does ("Preflight Fail: ...").

Two kinds of check:

- what the supervisor needs to fly at all (:func:`supervisor_failures`): a valid state estimate, on the
  ground (disarmed). A forced arm does not skip these: without a state there is nothing to fly on.
- health (:func:`health_failures`): the battery at BAT_LOW_THR or below (PX4 refuses from BAT_CRIT_THR and
  only warns at low; kept as it was here, docs/field-notes.md), the GPS lost, and, as PX4's
  ``GeofenceChecks``, the vehicle outside the geofence or beyond GF_MAX_HOR_DIST / GF_MAX_VER_DIST from
  home while GF_ACTION is not none. A forced arm (MAV_CMD_COMPONENT_ARM_DISARM's magic param2) skips them,
  as PX4's forced arming skips its preflight checks.

Frames and units: ENU [m]; a battery's remaining charge as a fraction 0..1.
"""

from __future__ import annotations

from enum import Enum
from typing import NamedTuple

from fcu.core.battery_monitor import BatteryWarning
from fcu.core.geofence import Breach, BreachKind


class ArmingCheck(Enum):
    """One pre-arm check; the value is how the core says its failure."""

    STATE_ESTIMATE = "state estimate not valid"
    NOT_LANDED = "not on the ground"
    MODE_REQUIREMENT = "mode cannot run"  # the mode selected while disarmed (OFFBOARD, a stick mode)
    LOW_BATTERY = "low battery"
    GPS = "GPS lost"
    GEOFENCE_MAX_DISTANCE = "beyond GF_MAX_HOR_DIST from home"
    GEOFENCE_MAX_ALTITUDE = "above GF_MAX_VER_DIST over home"
    GEOFENCE = "outside the geofence"

    @property
    def forceable(self) -> bool:
        """A forced arm skips it (health checks); never the supervisor's own needs."""
        return self not in (ArmingCheck.STATE_ESTIMATE, ArmingCheck.NOT_LANDED, ArmingCheck.MODE_REQUIREMENT)


class ArmingFailure(NamedTuple):
    """A failed check and what a person should know besides its name (e.g. "10 %"), or ""."""

    check: ArmingCheck
    detail: str = ""

    @property
    def text(self) -> str:
        if self.check is ArmingCheck.MODE_REQUIREMENT:
            return self.detail  # "OFFBOARD: no offboard setpoints ..." says it all
        return f"{self.check.value} ({self.detail})" if self.detail else self.check.value


class VehicleHealth(NamedTuple):
    """What the node knows of the vehicle's battery and sensors this tick (the MAVLink edge runs the battery
    monitor and holds the injected failures; it hands the result in with the tick)."""

    battery_present: bool = False
    battery_warning: BatteryWarning = BatteryWarning.NONE
    battery_remaining: float | None = None  # fraction 0..1, None when not reported
    gps_lost: bool = False  # an injected GPS failure (FAILURE_TYPE_OFF)


HEALTHY_VEHICLE = VehicleHealth()

_FENCE_CHECKS = {
    BreachKind.MAX_HORIZONTAL_DISTANCE: ArmingCheck.GEOFENCE_MAX_DISTANCE,
    BreachKind.MAX_VERTICAL_DISTANCE: ArmingCheck.GEOFENCE_MAX_ALTITUDE,
    BreachKind.OUTSIDE_INCLUSION: ArmingCheck.GEOFENCE,
    BreachKind.INSIDE_EXCLUSION: ArmingCheck.GEOFENCE,
}


def supervisor_failures(state_valid: bool, on_ground: bool, armed: bool = False) -> tuple[ArmingFailure, ...]:
    """What the supervisor needs to arm: a valid estimate, on the ground. Armed (in the air), being off the
    ground no longer counts: the answer is then whether it could arm again."""
    failed = []
    if not state_valid:
        failed.append(ArmingFailure(ArmingCheck.STATE_ESTIMATE))
    if not on_ground and not armed:
        failed.append(ArmingFailure(ArmingCheck.NOT_LANDED))
    return tuple(failed)


def health_failures(health: VehicleHealth, fence_breach: Breach | None, geofence_enforced: bool) \
        -> tuple[ArmingFailure, ...]:
    """The health checks, in PX4's order of report (estimator, battery, geofence). ``fence_breach``: the
    geofence limit the vehicle's position breaks now (None inside, or without a valid position);
    ``geofence_enforced``: GF_ACTION is not none (PX4 checks the fence at arming only then)."""
    failed = []
    if health.gps_lost:
        failed.append(ArmingFailure(ArmingCheck.GPS))
    if health.battery_present and health.battery_warning >= BatteryWarning.LOW:
        remaining = health.battery_remaining
        failed.append(ArmingFailure(ArmingCheck.LOW_BATTERY, f"{100.0 * remaining:.0f} %" if remaining is not None
                                    else ""))
    if geofence_enforced and fence_breach is not None:
        failed.append(ArmingFailure(_FENCE_CHECKS[fence_breach.kind],
                                    "" if fence_breach.area_index is None else fence_breach.describe()))
    return tuple(failed)


def refusal(failures: tuple[ArmingFailure, ...]) -> str:
    """The supervisor's reason for refusing to arm."""
    return "Arming denied: " + ", ".join(f.text for f in failures)
