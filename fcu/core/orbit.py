"""PX4's orbit (``FlightTaskOrbit``): a circle around a centre at a tangential speed, as a pure reference.

The MAVLink edge decodes MAV_CMD_DO_ORBIT into an :class:`OrbitCommand` (ENU, SI; ``None`` = keep or the
default); :func:`resolve_orbit` applies it over the orbit being flown (or PX4's activation defaults) with
PX4's limits, and :class:`OrbitReference` is what the navigator flies: first the approach to the closest
point of the circle (rest to rest at MPC_XY_CRUISE, as PX4's circle approach), then the circle, the
tangential speed ramped up smoothly from rest. The heading turns from the vehicle's to the behaviour's
within MPC_YAWRAUTO_MAX meanwhile (PX4 faces the centre during its approach, which for the default
behaviour is the same heading; for the others the behaviour's heading is taken at once).

PX4's conventions kept: a positive velocity (MAVLink's positive radius) orbits clockwise seen from above;
the radius is in [1 m, MC_ORBIT_RAD_MAX] (outside: refused, "Orbit radius limit exceeded"); the speed is
clamped to 10 m/s and to the centripetal limit v^2 < 2 m/s^2 * r (PX4 lowers the speed, never the radius:
a small radius at a low speed is the safer). ORBIT_YAW_BEHAVIOUR: 0 front to the centre (default), 1 the
heading held when the orbit was commanded, 2 uncontrolled and 4 RC controlled (PX4 sends no yaw setpoint
for these; here the heading at the circle's entry is held, since every controller here tracks a yaw),
3 front along the tangent. Yaw rate feed-forward -v/r (ENU, clockwise is negative) when the yaw turns.

Frames and units: ENU [m], yaw [rad] counter-clockwise from east, vehicle time [s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import NamedTuple

from fcu.core.trajectory import TimeAllocation, TrajectorySample, plan_minimum_snap
from quadrotor.vec import Vec3

RADIUS_MIN_M = 1.0  # FlightTaskOrbit::_radius_min
RADIUS_MAX_DEFAULT_M = 1000.0  # MC_ORBIT_RAD_MAX's default
VELOCITY_MAX_M_S = 10.0  # FlightTaskOrbit::_velocity_max
ACCELERATION_MAX_M_S2 = 2.0  # FlightTaskOrbit::_acceleration_max: the centripetal limit v^2 / r
ON_CIRCLE_M = 1.0  # FlightTaskOrbit::_horizontal_acceptance_radius: on the circle within this
_PEAK_TO_MEAN = 35.0 / 16.0  # a rest-to-rest minimum-snap segment peaks at this times its mean speed
_ENTER_TOLERANCE_M = 0.05  # closer than this to the circle point: no approach segment


class YawBehaviour(IntEnum):
    """ORBIT_YAW_BEHAVIOUR (MAVLink common; PX4's orbit_status)."""

    HOLD_FRONT_TO_CIRCLE_CENTER = 0
    HOLD_INITIAL_HEADING = 1
    UNCONTROLLED = 2
    HOLD_FRONT_TANGENT_TO_CIRCLE = 3
    RC_CONTROLLED = 4


class OrbitCommand(NamedTuple):
    """MAV_CMD_DO_ORBIT in the core's terms; ``None`` keeps the orbit's value (or PX4's default)."""

    radius_m: float | None = None  # signed: > 0 clockwise, < 0 counter-clockwise (MAVLink's param1)
    speed_m_s: float | None = None  # tangential speed [m/s], >= 0 (param2)
    yaw_behaviour: YawBehaviour | None = None  # param3
    center_en_m: tuple[float, float] | None = None  # (east, north) [m]; None: the vehicle's position (param5/6)
    center_up_m: float | None = None  # ENU z [m]; None: the vehicle's altitude (param7)


@dataclass(frozen=True)
class Orbit:
    """The orbit flown: centre (ENU [m]), radius [m] > 0, velocity [m/s] signed (> 0 clockwise from above)."""

    center_m: tuple[float, float, float]
    radius_m: float
    velocity_m_s: float
    yaw_behaviour: YawBehaviour = YawBehaviour.HOLD_FRONT_TO_CIRCLE_CENTER

    @property
    def clockwise(self) -> bool:
        return self.velocity_m_s > 0.0

    @property
    def signed_radius_m(self) -> float:
        """MAVLink's radius: negative counter-clockwise (ORBIT_EXECUTION_STATUS)."""
        return self.radius_m if self.velocity_m_s >= 0.0 else -self.radius_m


class OrbitResolution(NamedTuple):
    """The orbit a command asks for, or why it is refused (then nothing changes); ``clamped`` says what was
    lowered (PX4 clamps the speed and says nothing; here it is said)."""

    orbit: Orbit | None
    refused: str | None = None
    clamped: str | None = None


def sanitize(radius_m: float, velocity_m_s: float) -> tuple[float, float]:
    """PX4's ``_sanitizeParams``: radius clamped to [RADIUS_MIN_M, inf) (the caller refused one above the
    maximum), |v| to VELOCITY_MAX_M_S and below the centripetal limit sqrt(a_max r)."""
    radius = max(radius_m, RADIUS_MIN_M)
    velocity = max(-VELOCITY_MAX_M_S, min(VELOCITY_MAX_M_S, velocity_m_s))
    if velocity * velocity >= ACCELERATION_MAX_M_S2 * radius:
        velocity = math.copysign(math.sqrt(ACCELERATION_MAX_M_S2 * radius), velocity)
    return radius, velocity


def resolve_orbit(command: OrbitCommand, previous: Orbit | None, position_m: tuple[float, float, float],
                  radius_max_m: float = RADIUS_MAX_DEFAULT_M) -> OrbitResolution:
    """``command`` over ``previous`` (the orbit flown, or None: PX4's activation defaults, 1 m at 1 m/s
    clockwise around the vehicle's position) from the vehicle at ``position_m`` (ENU [m])."""
    base = previous or Orbit(tuple(position_m), RADIUS_MIN_M, 1.0)
    clockwise = base.clockwise
    radius, speed = base.radius_m, abs(base.velocity_m_s)
    if command.radius_m is not None:
        clockwise = command.radius_m > 0.0
        radius = abs(command.radius_m)
        if not RADIUS_MIN_M <= radius <= radius_max_m:
            return OrbitResolution(None, f"Orbit radius limit exceeded: {radius:g} m outside "
                                         f"[{RADIUS_MIN_M:g}, {radius_max_m:g}] m (MC_ORBIT_RAD_MAX)")
    if command.speed_m_s is not None:
        if command.speed_m_s < 0.0:
            return OrbitResolution(None, f"Orbit velocity {command.speed_m_s:g} m/s is negative "
                                         "(the radius' sign sets the direction)")
        speed = command.speed_m_s
    radius, velocity = sanitize(radius, speed if clockwise else -speed)
    clamped = None
    if abs(velocity) < speed - 1e-9:
        clamped = (f"Orbit velocity lowered to {abs(velocity):.2f} m/s (at most {VELOCITY_MAX_M_S:g} m/s and "
                   f"v^2/r below {ACCELERATION_MAX_M_S2:g} m/s^2 at {radius:g} m)")
    east, north, up = base.center_m  # PX4 keeps the centre; at activation it is the vehicle's position
    if command.center_en_m is not None:
        east, north = command.center_en_m
    if command.center_up_m is not None:
        up = command.center_up_m
    behaviour = base.yaw_behaviour if command.yaw_behaviour is None else command.yaw_behaviour
    return OrbitResolution(replace(base, center_m=(east, north, up), radius_m=radius, velocity_m_s=velocity,
                                   yaw_behaviour=behaviour), None, clamped)


def _near(angle_rad: float, reference_rad: float) -> float:
    return angle_rad + 2.0 * math.pi * round((reference_rad - angle_rad) / (2.0 * math.pi))


def on_circle(orbit: Orbit, position_m, vertical_acceptance_m: float) -> bool:
    """PX4's ``_is_position_on_circle``: within ON_CIRCLE_M of the radius and of the centre's altitude."""
    cx, cy, cz = orbit.center_m
    return (abs(math.hypot(position_m[0] - cx, position_m[1] - cy) - orbit.radius_m) < ON_CIRCLE_M
            and abs(position_m[2] - cz) < vertical_acceptance_m)


class OrbitReference:
    """The loop's reference for an orbit entered at ``position_m`` with heading ``yaw_rad`` (t = 0 at entry):
    the approach, then the circle. The heading turns from the vehicle's to the behaviour's on its own clock
    (at most ``yaw_rate_rad_s``), over the approach and the circle alike, so a vehicle already on the circle
    starts circling at once (PX4 slews its yaw setpoint the same way). ``orbit`` and ``initial_heading_rad``
    are read by the edge (ORBIT_EXECUTION_STATUS)."""

    def __init__(self, orbit: Orbit, position_m, yaw_rad: float, *, cruise_m_s: float, vertical_speed_m_s: float,
                 yaw_rate_rad_s: float, acceleration_m_s2: float) -> None:
        self.orbit = orbit
        self.initial_heading_rad = float(yaw_rad)
        cx, cy, cz = orbit.center_m
        dx, dy = position_m[0] - cx, position_m[1] - cy
        # The closest point of the circle (from the centre itself: the point east of it).
        self._theta0 = math.atan2(dy, dx) if math.hypot(dx, dy) > 1e-6 else 0.0
        entry = Vec3(cx + orbit.radius_m * math.cos(self._theta0), cy + orbit.radius_m * math.sin(self._theta0), cz)
        self._omega = -orbit.velocity_m_s / orbit.radius_m  # ENU angular rate: clockwise is negative [rad/s]
        # Ramp the tangential speed from rest with velocity profile 3 tau^2 - 2 tau^3 (peak accel 1.5 v / T).
        self._ramp_s = max(1.0, 1.5 * abs(orbit.velocity_m_s) / acceleration_m_s2)
        self._entry_yaw = self._yaw_on_circle(self._theta0, float(yaw_rad))
        horizontal = math.hypot(entry[0] - position_m[0], entry[1] - position_m[1])
        vertical = abs(cz - position_m[2])
        if horizontal < _ENTER_TOLERANCE_M and vertical < _ENTER_TOLERANCE_M:
            self._approach = None
            self.approach_s = 0.0
        else:
            duration = _PEAK_TO_MEAN * max(horizontal / cruise_m_s, vertical / vertical_speed_m_s)
            self.approach_s = max(duration, 1.0)
            self._approach = plan_minimum_snap([Vec3(*position_m), entry], [self._entry_yaw, self._entry_yaw],
                                               self.approach_s, TimeAllocation.EQUAL)
        # The turn from the vehicle's heading: 10 tau^3 - 15 tau^4 + 6 tau^5 peaks at 1.875 / T of the turn.
        self._turn_rad = float(yaw_rad) - self._entry_yaw
        self._turn_s = max(1.0, 1.875 * abs(self._turn_rad) / yaw_rate_rad_s)
        self.duration_s = math.inf

    def _yaw_on_circle(self, theta: float, near_rad: float) -> float:
        behaviour = self.orbit.yaw_behaviour
        if behaviour is YawBehaviour.HOLD_FRONT_TO_CIRCLE_CENTER:
            return _near(theta + math.pi, near_rad)
        if behaviour is YawBehaviour.HOLD_FRONT_TANGENT_TO_CIRCLE:
            return _near(theta + math.copysign(math.pi / 2.0, self._omega), near_rad)
        if behaviour is YawBehaviour.HOLD_INITIAL_HEADING:
            return _near(self.initial_heading_rad, near_rad)
        return near_rad  # uncontrolled / RC: hold the heading the orbit was entered with

    @property
    def turning_yaw(self) -> bool:
        """The heading turns with the circle (front to the centre or along the tangent)."""
        return self.orbit.yaw_behaviour in (YawBehaviour.HOLD_FRONT_TO_CIRCLE_CENTER,
                                            YawBehaviour.HOLD_FRONT_TANGENT_TO_CIRCLE)

    def in_approach(self, t_s: float) -> bool:
        return self._approach is not None and t_s < self.approach_s

    def sample(self, t_s: float) -> TrajectorySample:
        if self._approach is not None and t_s < self.approach_s:
            path = self._approach.sample(max(t_s, 0.0))
            base = path._replace(yaw_rad=self._entry_yaw, yaw_rate_rad_s=0.0, yaw_acceleration_rad_s2=0.0)
        else:
            base = self._circle(t_s - self.approach_s)
        return self._with_turn(base, t_s)

    def position_at(self, t_s: float) -> Vec3:
        return self.sample(t_s).position

    def _with_turn(self, s: TrajectorySample, t_s: float) -> TrajectorySample:
        """``s`` plus what is left of the turn from the vehicle's heading at ``t_s``."""
        if self._turn_rad == 0.0 or t_s >= self._turn_s:
            return s
        tau, T = max(t_s, 0.0) / self._turn_s, self._turn_s
        left = 1.0 - (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
        rate = -(30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T
        acc = -(60 * tau - 180 * tau**2 + 120 * tau**3) / T**2
        d = self._turn_rad
        return s._replace(yaw_rad=s.yaw_rad + d * left, yaw_rate_rad_s=s.yaw_rate_rad_s + d * rate,
                          yaw_acceleration_rad_s2=s.yaw_acceleration_rad_s2 + d * acc)

    def _circle(self, t_s: float) -> TrajectorySample:
        """On the circle ``t_s`` after entering it: phase theta(t) = theta0 + omega * s(t), s the ramped time."""
        r, w, ramp = self.orbit.radius_m, self._omega, self._ramp_s
        t_s = max(t_s, 0.0)
        if t_s < ramp:
            tau = t_s / ramp
            s = ramp * (tau**3 - 0.5 * tau**4)  # integral of the ramp 3 tau^2 - 2 tau^3
            ds = 3 * tau**2 - 2 * tau**3
            dds = (6 * tau - 6 * tau**2) / ramp
            ddds = (6 - 12 * tau) / ramp**2
        else:
            s, ds, dds, ddds = t_s - 0.5 * ramp, 1.0, 0.0, 0.0
        theta = self._theta0 + w * s
        th1, th2, th3 = w * ds, w * dds, w * ddds  # d theta / dt and its derivatives
        c, sn = math.cos(theta), math.sin(theta)
        cx, cy, cz = self.orbit.center_m
        position = Vec3(cx + r * c, cy + r * sn, cz)
        velocity = Vec3(-r * sn * th1, r * c * th1, 0.0)
        acceleration = Vec3(-r * (c * th1**2 + sn * th2), r * (-sn * th1**2 + c * th2), 0.0)
        jerk = Vec3(r * (sn * th1**3 - 3 * c * th1 * th2 - sn * th3), r * (-c * th1**3 - 3 * sn * th1 * th2 + c * th3),
                    0.0)
        zero = Vec3(0.0, 0.0, 0.0)
        if self.turning_yaw:  # the heading turns with the phase; yaw-rate feed-forward -v/r on the circle
            return TrajectorySample(position, velocity, acceleration, jerk, zero,
                                    self._entry_yaw + (theta - self._theta0), th1, th2)
        return TrajectorySample(position, velocity, acceleration, jerk, zero, self._entry_yaw, 0.0, 0.0)
