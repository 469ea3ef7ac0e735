"""The pre-arm checks in the core (fcu/core/arming_checks.py), the supervisor's use of them, the autopilot's
status that carries them, and the edge's PX4 wording (fcu/mavlink/health.py).

GIVEN a vehicle's state, health and geofence WHEN it is asked to arm THEN the checks decide, each failure
named, the same failures in the status SYS_STATUS's pre-arm bit is made of.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink
from test_autopilot import Flight

from fcu.core.arming_checks import (
    ArmingCheck,
    ArmingFailure,
    VehicleHealth,
    health_failures,
    refusal,
    supervisor_failures,
)
from fcu.core.battery_monitor import BatteryWarning
from fcu.core.geofence import Breach, BreachKind, FenceCircle, FencePolygon
from fcu.core.modes import Arm, CommandResult, Conditions, Mode, initial_state, next_state
from fcu.core.tick import TickInput
from fcu.mavlink import health

LOW = VehicleHealth(battery_present=True, battery_warning=BatteryWarning.LOW, battery_remaining=0.104)


# ---- the checks ---------------------------------------------------------------------------------------------

def test_a_healthy_vehicle_on_the_ground_passes_every_check():
    assert supervisor_failures(True, True) == ()
    assert health_failures(VehicleHealth(battery_present=True), None, True) == ()


def test_the_supervisor_needs_a_valid_estimate_and_the_ground_but_armed_in_the_air_it_could_arm_again():
    assert [f.check for f in supervisor_failures(False, False)] == [ArmingCheck.STATE_ESTIMATE,
                                                                    ArmingCheck.NOT_LANDED]
    assert supervisor_failures(True, False, armed=True) == ()


def test_the_battery_at_low_or_below_fails_with_what_is_left_and_no_battery_heard_does_not():
    (failure,) = health_failures(LOW, None, True)
    assert failure == ArmingFailure(ArmingCheck.LOW_BATTERY, "10 %") and failure.text == "low battery (10 %)"
    assert health_failures(LOW._replace(battery_present=False), None, True) == ()
    assert health_failures(LOW._replace(battery_warning=BatteryWarning.NONE), None, True) == ()


def test_a_lost_gps_fails():
    assert health_failures(VehicleHealth(gps_lost=True), None, True) == (ArmingFailure(ArmingCheck.GPS),)


@pytest.mark.parametrize("breach, check", [
    (Breach(BreachKind.MAX_HORIZONTAL_DISTANCE), ArmingCheck.GEOFENCE_MAX_DISTANCE),
    (Breach(BreachKind.MAX_VERTICAL_DISTANCE), ArmingCheck.GEOFENCE_MAX_ALTITUDE),
    (Breach(BreachKind.OUTSIDE_INCLUSION), ArmingCheck.GEOFENCE),
    (Breach(BreachKind.INSIDE_EXCLUSION, 1), ArmingCheck.GEOFENCE),
])
def test_outside_the_geofence_fails_as_px4s_geofence_check_only_while_gf_action_is_not_none(breach, check):
    (failure,) = health_failures(VehicleHealth(), breach, True)
    assert failure.check is check and failure.check.forceable
    assert health_failures(VehicleHealth(), breach, False) == ()  # GF_ACTION none: PX4 does not check


def test_a_force_skips_the_health_checks_but_never_what_the_supervisor_needs():
    assert {c for c in ArmingCheck if not c.forceable} == {ArmingCheck.STATE_ESTIMATE, ArmingCheck.NOT_LANDED,
                                                           ArmingCheck.MODE_REQUIREMENT}


# ---- the supervisor refuses with them -------------------------------------------------------------------------

def _arm(cond: Conditions, force: bool = False):
    step = next_state(initial_state(), cond, 0.0, (Arm(force=force),))
    return step.replies[0], step.state


def test_arming_is_refused_for_now_naming_every_failed_check_and_the_state_kept():
    failures = health_failures(LOW._replace(gps_lost=True), Breach(BreachKind.OUTSIDE_INCLUSION), True)
    reply, state = _arm(Conditions(on_ground=False, health_failures=failures))
    assert reply.result is CommandResult.TEMPORARILY_REJECTED and state.mode is Mode.DISARMED
    assert [f.check for f in reply.arming_failures] == [ArmingCheck.NOT_LANDED, ArmingCheck.GPS,
                                                        ArmingCheck.LOW_BATTERY, ArmingCheck.GEOFENCE]
    assert reply.reason == refusal(reply.arming_failures) == \
        "Arming denied: not on the ground, GPS lost, low battery (10 %), outside the geofence"


def test_a_forced_arm_skips_the_health_checks_only():
    failures = health_failures(LOW, Breach(BreachKind.OUTSIDE_INCLUSION), True)
    reply, state = _arm(Conditions(health_failures=failures), force=True)
    assert reply.result is CommandResult.ACCEPTED and state.armed
    reply, state = _arm(Conditions(state_valid=False, health_failures=failures), force=True)
    assert reply.result is CommandResult.TEMPORARILY_REJECTED and not state.armed
    assert reply.arming_failures == (ArmingFailure(ArmingCheck.STATE_ESTIMATE),)


# ---- the autopilot: the geofence at arming, the status --------------------------------------------------------

OUTSIDE = (FencePolygon(((10.0, 10.0), (20.0, 10.0), (20.0, 20.0))),)  # an inclusion area away from the vehicle


def _arm_in_process(flight: Flight, health_in: VehicleHealth = VehicleHealth()):
    flight.run_for(0.012)  # a position tick: home, the checks
    result = flight.autopilot.tick(TickInput(flight.sim.vehicle, flight.t_s, True, True, (Arm(),), False, health_in))
    return result.replies[0]


def test_arming_outside_the_inclusion_fence_is_refused_and_the_status_says_so():
    # GIVEN a vehicle on the ground outside the only inclusion area, GF_ACTION hold (PX4's default)
    flight = Flight()
    flight.autopilot.set_geofence_areas(OUTSIDE)
    flight.run_for(0.012)
    # THEN the status (SYS_STATUS's pre-arm bit) already says it cannot arm, and why
    assert flight.autopilot.status.arming_failures == (ArmingFailure(ArmingCheck.GEOFENCE),)
    # WHEN asked to arm THEN refused for now, naming the fence
    reply = _arm_in_process(flight)
    assert reply.result is CommandResult.TEMPORARILY_REJECTED
    assert reply.arming_failures == (ArmingFailure(ArmingCheck.GEOFENCE),)
    assert flight.mode is Mode.DISARMED
    # WHEN the fence includes it THEN the status clears at the next position tick and it arms
    flight.autopilot.set_geofence_areas((FenceCircle((0.0, 0.0), 5.0),))
    flight.run_for(0.012)
    assert flight.autopilot.status.arming_failures == ()
    assert _arm_in_process(flight).result is CommandResult.ACCEPTED


def test_arming_inside_an_exclusion_area_is_refused_unless_gf_action_is_none():
    exclusion = (FenceCircle((0.0, 0.0), 3.0, inclusion=False),)
    flight = Flight()
    flight.autopilot.set_geofence_areas(exclusion)
    assert _arm_in_process(flight).arming_failures[0].check is ArmingCheck.GEOFENCE
    flight = Flight(GF_ACTION=0)
    flight.autopilot.set_geofence_areas(exclusion)
    assert _arm_in_process(flight).result is CommandResult.ACCEPTED


def test_the_health_the_node_reports_reaches_the_checks_and_the_status():
    flight = Flight()
    reply = _arm_in_process(flight, LOW)
    assert reply.arming_failures == (ArmingFailure(ArmingCheck.LOW_BATTERY, "10 %"),)
    assert flight.autopilot.status.arming_failures == reply.arming_failures


def test_before_any_state_the_status_is_not_armable():
    assert Flight().autopilot.status.arming_failures == (ArmingFailure(ArmingCheck.STATE_ESTIMATE),)


# ---- the edge says it as PX4 -----------------------------------------------------------------------------------

def test_a_refusal_is_a_preflight_fail_line_per_check_then_px4s_arming_denied():
    failures = (ArmingFailure(ArmingCheck.STATE_ESTIMATE), ArmingFailure(ArmingCheck.LOW_BATTERY, "10 %"),
                ArmingFailure(ArmingCheck.GEOFENCE_MAX_DISTANCE),
                ArmingFailure(ArmingCheck.MODE_REQUIREMENT, "OFFBOARD: no offboard setpoints"))
    assert health.arming_refusal_texts(failures) == [
        (mavlink.MAV_SEVERITY_CRITICAL, "Preflight Fail: No valid local position estimate"),
        (mavlink.MAV_SEVERITY_EMERGENCY, "Preflight Fail: low battery (10 %)"),
        (mavlink.MAV_SEVERITY_CRITICAL, "Geofence: exceeding maximum distance to Home"),
        (mavlink.MAV_SEVERITY_CRITICAL, "Preflight Fail: OFFBOARD: no offboard setpoints"),
        (mavlink.MAV_SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first"),
    ]


def test_every_check_has_its_px4_text():
    assert set(health.PREFLIGHT_TEXTS) == set(ArmingCheck)
