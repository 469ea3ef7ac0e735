"""Unit tests of PX4's orbit as a pure reference (fcu.core.orbit), GIVEN / WHEN / THEN."""

from __future__ import annotations

import math

import pytest

from fcu.core.orbit import (
    ACCELERATION_MAX_M_S2,
    Orbit,
    OrbitCommand,
    OrbitReference,
    YawBehaviour,
    resolve_orbit,
    sanitize,
)

CENTER = (10.0, 20.0, 5.0)


def reference(orbit: Orbit, start=(10.0, 20.0, 5.0), yaw=0.3) -> OrbitReference:
    return OrbitReference(orbit, start, yaw, cruise_m_s=5.0, vertical_speed_m_s=1.5, yaw_rate_rad_s=math.radians(45),
                          acceleration_m_s2=3.0)


def on_circle_after_ramp(ref: OrbitReference, t_s: float):
    return ref.sample(ref.approach_s + 60.0 + t_s)


@pytest.mark.parametrize("velocity", [3.0, -3.0])
def test_on_the_circle_the_radius_speed_and_direction_are_the_commanded_ones(velocity):
    # GIVEN an orbit of 10 m at 3 m/s (clockwise when positive, as PX4 and MAVLink)
    ref = reference(Orbit(CENTER, 10.0, velocity))
    for t in (0.0, 1.3, 7.7):
        s = on_circle_after_ramp(ref, t)
        # THEN the reference is on the circle at its altitude, at the speed, tangent to it
        rx, ry = s.position[0] - CENTER[0], s.position[1] - CENTER[1]
        assert math.hypot(rx, ry) == pytest.approx(10.0) and s.position[2] == pytest.approx(5.0)
        assert math.hypot(s.velocity[0], s.velocity[1]) == pytest.approx(3.0)
        assert rx * s.velocity[0] + ry * s.velocity[1] == pytest.approx(0.0, abs=1e-9)
        # AND clockwise seen from above (ENU: the angular momentum's z is negative) for a positive velocity
        assert math.copysign(1.0, rx * s.velocity[1] - ry * s.velocity[0]) == -math.copysign(1.0, velocity)
        # AND the centripetal acceleration v^2 / r points to the centre
        assert math.hypot(s.acceleration[0], s.acceleration[1]) == pytest.approx(0.9)
        assert rx * s.acceleration[0] + ry * s.acceleration[1] < 0.0


def test_yaw_per_behaviour():
    for behaviour, expected in ((YawBehaviour.HOLD_FRONT_TO_CIRCLE_CENTER, "center"),
                                (YawBehaviour.HOLD_FRONT_TANGENT_TO_CIRCLE, "tangent"),
                                (YawBehaviour.HOLD_INITIAL_HEADING, "initial")):
        ref = reference(Orbit(CENTER, 10.0, 2.0, behaviour), start=(25.0, 20.0, 5.0), yaw=0.3)
        for t in (0.0, 4.0):
            s = on_circle_after_ramp(ref, t)
            rx, ry = s.position[0] - CENTER[0], s.position[1] - CENTER[1]
            if expected == "center":
                want = math.atan2(-ry, -rx)
            elif expected == "tangent":
                want = math.atan2(s.velocity[1], s.velocity[0])
            else:
                want = 0.3
            # THEN the heading is the behaviour's (modulo whole turns)
            assert math.remainder(s.yaw_rad - want, 2 * math.pi) == pytest.approx(0.0, abs=1e-9), behaviour
            # AND the yaw rate feed-forward is -v/r when the heading turns with the circle, 0 otherwise
            assert s.yaw_rate_rad_s == pytest.approx(-0.2 if expected != "initial" else 0.0)


def test_from_outside_it_approaches_the_closest_point_then_circles():
    # GIVEN the vehicle 30 m east of the centre WHEN it orbits at 10 m
    ref = reference(Orbit(CENTER, 10.0, 2.0), start=(40.0, 20.0, 8.0), yaw=0.0)
    assert ref.approach_s > 0.0
    # THEN the approach starts where the vehicle is and ends at rest on the closest point, at the centre's altitude
    start, end = ref.sample(0.0), ref.sample(ref.approach_s - 1e-9)
    assert tuple(start.position) == pytest.approx((40.0, 20.0, 8.0))
    assert tuple(end.position) == pytest.approx((20.0, 20.0, 5.0), abs=1e-6)
    assert math.hypot(*end.velocity[:2]) == pytest.approx(0.0, abs=1e-6)
    # AND along the approach it never exceeds the cruise speed nor leaves the straight line
    for k in range(50):
        s = ref.sample(ref.approach_s * k / 50)
        assert math.hypot(s.velocity[0], s.velocity[1]) <= 5.0 + 1e-6
        assert s.position[1] == pytest.approx(20.0, abs=1e-6)
    # AND the circle then starts from rest: continuous position, speed ramped up within the acceleration
    first = ref.sample(ref.approach_s)
    assert tuple(first.position) == pytest.approx((20.0, 20.0, 5.0), abs=1e-6)
    assert math.hypot(*first.velocity[:2]) == pytest.approx(0.0, abs=1e-9)


def test_resolve_applies_px4s_limits_and_defaults():
    here = (1.0, 2.0, 3.0)
    # GIVEN no orbit flown WHEN everything is NaN THEN PX4's activation defaults: 1 m at 1 m/s around here
    resolved = resolve_orbit(OrbitCommand(), None, here)
    assert resolved.orbit == Orbit(here, 1.0, 1.0)
    # WHEN the radius is negative THEN counter-clockwise (negative velocity), the signed radius kept
    orbit = resolve_orbit(OrbitCommand(radius_m=-20.0, speed_m_s=3.0), None, here).orbit
    assert orbit.velocity_m_s == -3.0 and orbit.signed_radius_m == -20.0
    # WHEN a radius above MC_ORBIT_RAD_MAX or below 1 m THEN refused with PX4's words, nothing resolved
    for radius in (1500.0, 0.5):
        resolved = resolve_orbit(OrbitCommand(radius_m=radius), orbit, here)
        assert resolved.orbit is None and "Orbit radius limit exceeded" in resolved.refused
    assert resolve_orbit(OrbitCommand(radius_m=50.0), None, here, radius_max_m=40.0).orbit is None
    # WHEN the speed is above the centripetal limit THEN lowered to sqrt(a r), and said
    resolved = resolve_orbit(OrbitCommand(radius_m=2.0, speed_m_s=5.0), None, here)
    assert resolved.orbit.velocity_m_s == pytest.approx(math.sqrt(ACCELERATION_MAX_M_S2 * 2.0))
    assert resolved.clamped is not None
    # AND above 10 m/s THEN 10 m/s on a large circle
    assert sanitize(500.0, 25.0) == (500.0, 10.0)
    # WHEN a new command keeps the centre (NaN) during an orbit THEN the centre is the orbit's, not the vehicle's
    flying = Orbit(CENTER, 10.0, 2.0, YawBehaviour.HOLD_INITIAL_HEADING)
    changed = resolve_orbit(OrbitCommand(speed_m_s=4.0), flying, here).orbit
    assert changed.center_m == CENTER and changed.radius_m == 10.0 and changed.velocity_m_s == 4.0
    assert changed.yaw_behaviour is YawBehaviour.HOLD_INITIAL_HEADING


def test_the_heading_turns_from_the_vehicles_within_the_yaw_rate_and_a_vehicle_on_the_circle_circles_at_once():
    # GIVEN a vehicle already on the circle but facing away from the centre (a half turn to make)
    yaw_rate = math.radians(45)
    ref = OrbitReference(Orbit(CENTER, 10.0, 2.0), (20.0, 20.0, 5.0), 0.0, cruise_m_s=5.0, vertical_speed_m_s=1.5,
                         yaw_rate_rad_s=yaw_rate, acceleration_m_s2=3.0)
    # THEN no approach: it starts circling at once (the speed ramp, not the turn, sets the pace)
    assert ref.approach_s == 0.0
    assert math.hypot(*ref.sample(2.0).velocity[:2]) > 1.0
    # AND the heading starts at the vehicle's, turns no faster than the yaw rate (plus the circle's -v/r)
    assert ref.sample(0.0).yaw_rad == pytest.approx(0.0)
    for k in range(200):
        s = ref.sample(k * 0.05)
        assert abs(s.yaw_rate_rad_s) <= yaw_rate + 0.2 + 1e-9
    # AND once the turn is done it faces the centre
    s = ref.sample(10.0)
    rx, ry = s.position[0] - CENTER[0], s.position[1] - CENTER[1]
    assert math.remainder(s.yaw_rad - math.atan2(-ry, -rx), 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
