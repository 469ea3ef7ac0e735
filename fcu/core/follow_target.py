"""Follow-me, PX4's follow-target mode (AUTO.FOLLOW_TARGET): the target's estimate and the setpoint that follows it.

Pure and clock-free (vehicle time is an argument). World ENU [m], [m/s], yaw [rad] counter-clockwise from
east; the MAVLink edge turns FOLLOW_TARGET (1e7 degrees, NED) into :class:`TargetSample` values. PX4 splits
the work in two (docs/field-notes.md "Follow-me (PX4, MAVSDK)"), and so does this module:

1. :class:`TargetEstimator`, PX4's ``TargetEstimator``: an alpha-beta-gamma filter of the target's position,
   velocity and acceleration (constant-acceleration model between samples). FLW_TGT_RS, the responsiveness
   r (clamped to 0.1..1; lower follows the samples more closely and filters less), gives the gains:
   beta = r^(1/3); position fusion G = 1 - beta^3, H = 1.5 (1 - beta)^2 (1 + beta), K = 0.5 (1 - beta)^3;
   velocity fusion, with beta_v = 0.9 beta, G_v = 1 - beta_v^2, H_v = (1 - beta_v)^2. As PX4: a position is
   fused at most every 0.5 s and a velocity every 0.1 s (an unchanged one only after twice that), a sample
   no newer than the last fusion is skipped, a velocity with a NaN is not fused (MAVSDK sends NaN unless its
   user gives one), the acceleration is kept within 20 m/s^2, and after 3 s without a sample the target is
   *lost*: velocity and acceleration zeroed, the estimate stays where the target was last seen.
2. :class:`FollowTargetReference`, PX4's ``FlightTaskAutoFollowTarget``, once per position tick:

   - the estimate through a second-order reference model (1 rad/s, damping 0.7071): a kinematically
     feasible target position and velocity;
   - the target's course (where its velocity points), changed only while both the filtered and the
     estimated speed are at least 1 m/s (a slow target's course is noise);
   - the orbit angle, the bearing from the target to where the vehicle should be, moves to course minus
     FLW_TGT_FA (PX4's angle: 0 in front of the target, 180 behind, clockwise seen from above, so 90 is the
     target's right; in ENU, counter-clockwise, it is subtracted) at no more than FLW_TGT_MAX_VEL / FLW_TGT_DST
     rad/s and 2 / FLW_TGT_DST rad/s^2 (PX4's ORBIT_TRAJECTORY_MAX_ACCELERATION, 2 m/s^2 along the circle);
   - the follow point: the filtered target plus FLW_TGT_DST along the orbit angle, FLW_TGT_HT above home
     (FLW_TGT_ALT_M 0, and 1: without a range finder PX4's ground is home's altitude) or above the target
     (2); its velocity the target's plus the orbit's tangential velocity, its acceleration the orbit's;
   - altitude first: while the vehicle is 3 m or more from the follow height only the height is flown,
     horizontally it holds where that began; lower than 1 m above home it first climbs at 0.5 m/s
     (PX4's emergency ascent: how a follow begun on the ground takes off);
   - the heading faces the target while it is more than 1 m away horizontally.

   Until there is an estimate the vehicle holds where the mode was entered.

:class:`FollowTargetFlight` flies that setpoint through a :class:`~fcu.core.setpoint_shaper.SetpointShaper`
(MPC_XY_VEL_MAX, MPC_ACC_HOR, MPC_JERK_AUTO, MPC_Z_VEL_MAX_UP / _DN ...), as OFFBOARD flies its setpoints,
and says when the target is lost or found again (:class:`FollowTargetLost`, :class:`FollowTargetFound`).

Not as PX4, each for a reason: the orbit angle is limited in rate and acceleration but not in jerk (PX4's
VelocitySmoothing also limits it to 4 / FLW_TGT_DST rad/s^3; here the shaper limits the vehicle's jerk),
and it starts at the vehicle's bearing from the target where PX4 starts it north of the target (so the
vehicle does not swing round a target that has not moved yet); the RC sticks' adjustment of distance,
height and angle and the gimbal are not modelled (no RC in follow-me here, no gimbal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

from fcu.core.loop import ControlLoop
from fcu.core.mixer import RotorCommand
from fcu.core.navigator import heading_rad
from fcu.core.setpoint_shaper import SetpointShaper, ShaperLimits, near_angle
from fcu.core.setpoints import TrajectorySetpoint
from quadrotor.geodesy import wrap_pi
from quadrotor.rates import LoopRates
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3

# TargetEstimator (PX4's TargetEstimator.hpp)
TARGET_LOST_AFTER_S = 3.0  # GPS_MESSAGE_STALE_TIMEOUT_MS: no sample this long, the target is lost
MIN_TIME_BETWEEN_POSITION_FUSIONS_S = 0.5  # MINIMUM_TIME_BETWEEN_POS_FUSIONS_MS
MIN_TIME_BETWEEN_VELOCITY_FUSIONS_S = 0.1  # MINIMUM_TIME_BETWEEN_VEL_FUSIONS_MS
ACCELERATION_LIMIT_M_S2 = 20.0  # ACCELERATION_SATURATION (2 g)
# FlightTaskAutoFollowTarget.hpp
REFERENCE_MODEL_NATURAL_FREQUENCY_RAD_S = 1.0  # TARGET_POS_VEL_FILTER_NATURAL_FREQUENCY
REFERENCE_MODEL_DAMPING = 0.7071  # TARGET_POS_VEL_FILTER_DAMPING_RATIO
COURSE_MIN_SPEED_M_S = 1.0  # TARGET_SPEED_DEADZONE_FOR_ORIENTATION_TRACKING
ORBIT_MAX_ACCELERATION_M_S2 = 2.0  # ORBIT_TRAJECTORY_MAX_ACCELERATION, along the circle
ALTITUDE_FIRST_M = 3.0  # ALT_ACCEPTANCE_THRESHOLD
SAFETY_ALTITUDE_M = 1.0  # MINIMUM_SAFETY_ALTITUDE above home
SAFETY_ASCENT_M_S = 0.5  # EMERGENCY_ASCENT_SPEED
FACE_TARGET_MIN_DISTANCE_M = 1.0  # MINIMUM_DISTANCE_TO_TARGET_FOR_YAW_CONTROL


class AltitudeMode(Enum):
    """FLW_TGT_ALT_M (PX4's values 0, 1, 2)."""

    HOME = "2D tracking: constant height above home"
    TERRAIN = "2D + terrain: constant height above the ground (home's altitude here)"
    TARGET = "3D tracking: constant height above the target"


ALTITUDE_MODES = tuple(AltitudeMode)  # FLW_TGT_ALT_M value = index


@dataclass(frozen=True)
class FollowSettings:
    """The FLW_TGT_* parameters, in SI and radians."""

    distance_m: float = 8.0  # FLW_TGT_DST
    height_m: float = 8.0  # FLW_TGT_HT
    angle_rad: float = math.pi  # FLW_TGT_FA (180 deg: behind), clockwise from the target's course
    responsiveness: float = 0.1  # FLW_TGT_RS
    altitude_mode: AltitudeMode = AltitudeMode.HOME  # FLW_TGT_ALT_M
    max_tangential_m_s: float = 5.0  # FLW_TGT_MAX_VEL: the fastest the vehicle circles the target

    @classmethod
    def from_parameters(cls, params) -> FollowSettings:
        """From a parameter table (anything with ``get(name)``); FLW_TGT_FA wrapped, as PX4 wraps it."""
        g = params.get
        return cls(g("FLW_TGT_DST"), g("FLW_TGT_HT"), wrap_pi(math.radians(g("FLW_TGT_FA"))), g("FLW_TGT_RS"),
                   ALTITUDE_MODES[int(g("FLW_TGT_ALT_M"))], g("FLW_TGT_MAX_VEL"))


class TargetSample(NamedTuple):
    """One FOLLOW_TARGET as the core sees it: where the target is, ENU [m] in the local frame, its velocity
    ENU [m/s] (None: not given), and the vehicle time it arrived [s] (PX4 stamps it on arrival too)."""

    position_m: Vec3
    velocity_m_s: Vec3 | None
    time_s: float


class TargetEstimate(NamedTuple):
    """The estimator's output at one time: ENU [m], [m/s], [m/s^2]; ``lost``: no sample for 3 s (frozen)."""

    position_m: Vec3
    velocity_m_s: Vec3
    acceleration_m_s2: Vec3
    lost: bool


class FilterGains(NamedTuple):
    """The alpha-beta-gamma gains of a responsiveness (PX4's update_filter_gains)."""

    position: float  # G_p
    velocity_from_position: float  # H_p
    acceleration_from_position: float  # K_p
    velocity: float  # G_v
    acceleration_from_velocity: float  # H_v

    @classmethod
    def of(cls, responsiveness: float) -> FilterGains:
        r = min(max(responsiveness, 0.1), 1.0)  # PX4 clamps FLW_TGT_RS to [0.1, 1]
        b = r ** (1.0 / 3.0)
        bv = 0.9 * b  # velocity fusion a little weaker than position fusion (PX4)
        return cls(1.0 - b ** 3, 1.5 * (1.0 - b) ** 2 * (1.0 + b), 0.5 * (1.0 - b) ** 3, 1.0 - bv * bv, (1.0 - bv) ** 2)


def _finite(v) -> bool:
    return v is not None and all(math.isfinite(c) for c in v)


def _axpy(a: float, x: Vec3, y: Vec3) -> Vec3:
    return Vec3(a * x[0] + y[0], a * x[1] + y[1], a * x[2] + y[2])


def _sub(a, b) -> Vec3:
    return Vec3(a[0] - b[0], a[1] - b[1], a[2] - b[2])


_ZERO = Vec3(0.0, 0.0, 0.0)


class TargetEstimator:
    """PX4's follow-target estimator (module docstring, part 1). ``fuse`` each sample, ``estimate(now_s)`` at each
    position tick; times are vehicle times and must not go back (a time that does starts afresh)."""

    def __init__(self, responsiveness: float = 0.1) -> None:
        self.gains = FilterGains.of(responsiveness)
        self.reset()

    def set_responsiveness(self, responsiveness: float) -> None:
        self.gains = FilterGains.of(responsiveness)

    def reset(self) -> None:
        """No target: nothing estimated until the next sample."""
        self._position: Vec3 | None = None
        self._velocity = _ZERO
        self._acceleration = _ZERO
        self._t_s = -math.inf  # the time the state is at
        self._last_sample_s: float | None = None
        self._last_position_fusion_s = -math.inf
        self._last_velocity_fusion_s = -math.inf
        self._previous_position: Vec3 | None = None
        self._previous_velocity: Vec3 | None = None

    @property
    def last_sample_s(self) -> float | None:
        """The vehicle time of the last sample taken [s] (None: none yet)."""
        return self._last_sample_s

    def lost(self, now_s: float) -> bool:
        """There was a target and no sample came for TARGET_LOST_AFTER_S."""
        return self._last_sample_s is not None and now_s - self._last_sample_s >= TARGET_LOST_AFTER_S

    def _advance(self, t_s: float) -> None:
        """Predict to ``t_s``: constant acceleration, until the target is lost; then frozen (PX4 zeroes its
        velocity and acceleration at every update once stale)."""
        if self._position is None or t_s <= self._t_s:
            return
        frozen_from = self._last_sample_s + TARGET_LOST_AFTER_S
        dt = min(t_s, frozen_from) - self._t_s
        if dt > 0.0:
            p, v, a = self._position, self._velocity, self._acceleration
            self._position = Vec3(*(p[i] + v[i] * dt + 0.5 * a[i] * dt * dt for i in range(3)))
            self._velocity = _axpy(dt, a, v)
        if t_s >= frozen_from:
            self._velocity = self._acceleration = _ZERO
        self._t_s = t_s

    def fuse(self, sample: TargetSample) -> bool:
        """Take one sample (finite position, as the edge checks); True if any of it was fused."""
        t = sample.time_s
        if self._last_sample_s is not None and t < self._last_sample_s:
            self.reset()  # vehicle time went back: the vehicle restarted
        if self._last_sample_s is not None and (t == self._last_sample_s or t <= self._last_position_fusion_s):
            return False  # a duplicate, or older than the last fusion (PX4 skips both)
        self._advance(t)
        measured_v = sample.velocity_m_s if _finite(sample.velocity_m_s) else None
        if self._position is None:  # the first sample starts the filter there
            self._position = Vec3(*sample.position_m)
            self._velocity = Vec3(*measured_v) if measured_v is not None else _ZERO
            self._acceleration = _ZERO
            self._previous_position, self._previous_velocity = self._position, measured_v
            self._t_s = t
        self._last_sample_s = t
        g = self.gains
        fused = False
        if self._may_fuse(sample.position_m, self._previous_position, self._last_position_fusion_s, t,
                          MIN_TIME_BETWEEN_POSITION_FUSIONS_S):
            dt = min(max(t - self._last_position_fusion_s, 1e-3), 20.0)
            self._last_position_fusion_s = t
            innovation = _sub(sample.position_m, self._position)
            self._position = _axpy(g.position, innovation, self._position)
            self._velocity = _axpy(g.velocity_from_position / dt, innovation, self._velocity)
            self._acceleration = _axpy(2.0 * g.acceleration_from_position / (dt * dt), innovation, self._acceleration)
            self._previous_position = Vec3(*sample.position_m)
            fused = True
        if measured_v is not None and self._may_fuse(measured_v, self._previous_velocity,
                                                     self._last_velocity_fusion_s, t,
                                                     MIN_TIME_BETWEEN_VELOCITY_FUSIONS_S):
            dt = min(max(t - self._last_velocity_fusion_s, 1e-3), 20.0)
            self._last_velocity_fusion_s = t
            innovation = _sub(measured_v, self._velocity)
            self._velocity = _axpy(g.velocity, innovation, self._velocity)
            self._acceleration = _axpy(g.acceleration_from_velocity / dt, innovation, self._acceleration)
            self._previous_velocity = Vec3(*measured_v)
            fused = True
        norm = math.hypot(*self._acceleration)
        if norm > ACCELERATION_LIMIT_M_S2:
            self._acceleration = _axpy(ACCELERATION_LIMIT_M_S2 / norm - 1.0, self._acceleration, self._acceleration)
        if not (_finite(self._position) and _finite(self._velocity) and _finite(self._acceleration)):
            self.reset()  # PX4 resets a filter whose states are not finite
            return False
        return fused

    @staticmethod
    def _may_fuse(measured, previous, last_fusion_s: float, t_s: float, min_interval_s: float) -> bool:
        """PX4's measurement_can_be_fused: not too soon after the last fusion, and changed (or long unfused)."""
        since = t_s - last_fusion_s
        changed = previous is None or math.dist(measured, previous) > 2.0 * 1.19e-7  # 2 FLT_EPSILON
        return since > min_interval_s and (changed or since > 2.0 * min_interval_s)

    def estimate(self, now_s: float) -> TargetEstimate | None:
        """The target at vehicle time ``now_s`` (predicted from the last sample), or None before the first."""
        if self._position is None:
            return None
        self._advance(now_s)
        return TargetEstimate(self._position, self._velocity, self._acceleration, self.lost(now_s))


class FollowPhase(Enum):
    """What the follow reference is doing at a position tick."""

    NO_TARGET = "no target yet: holding where the mode began"
    SAFETY_ASCENT = "below 1 m above home: climbing at 0.5 m/s first"
    ALTITUDE_FIRST = "3 m or more from the follow height: flying the height first"
    FOLLOWING = "following"


class FollowSetpoint(NamedTuple):
    """One position tick of the follow reference: the setpoint for the shaper and what it was made of."""

    setpoint: TrajectorySetpoint
    phase: FollowPhase
    follow_point_m: Vec3 | None  # where the vehicle should be, ENU [m] (None: no target yet)
    target_m: Vec3 | None  # the filtered target position, ENU [m]
    orbit_angle_rad: float | None  # bearing from the target to the follow point, ENU (-pi, pi]


class FollowTargetReference:
    """PX4's FlightTaskAutoFollowTarget (module docstring, part 2): :meth:`update` once per position tick."""

    def __init__(self, settings: FollowSettings = FollowSettings(), dt_s: float = 0.01) -> None:
        self.settings = settings
        self.dt_s = dt_s
        self.reset(Vec3(0.0, 0.0, 0.0), 0.0)

    def reset(self, position_m: Vec3, yaw_rad: float) -> None:
        """The mode was entered with the vehicle at ``position_m`` heading ``yaw_rad``: no target tracked yet."""
        self._phase = FollowPhase.NO_TARGET
        self._hold_m = Vec3(*position_m)  # where a holding phase holds (the position it began at)
        self._yaw_rad = yaw_rad
        self._target_m: Vec3 | None = None  # the reference model's state
        self._target_v = _ZERO
        self._course_rad = math.pi / 2.0  # PX4 starts its course at north (ENU pi/2)
        self._orbit_rad: float | None = None  # unwrapped; set at the first estimate
        self._orbit_rate_rad_s = 0.0
        self._orbit_acceleration_rad_s2 = 0.0

    def _filter(self, estimate: TargetEstimate) -> None:
        """The second-order reference model (1 rad/s, damping 0.7071), started at the first estimate."""
        if self._target_m is None:
            self._target_m, self._target_v = estimate.position_m, estimate.velocity_m_s
            return
        w, zeta, dt = REFERENCE_MODEL_NATURAL_FREQUENCY_RAD_S, REFERENCE_MODEL_DAMPING, self.dt_s
        p, v = self._target_m, self._target_v
        a = [w * w * (estimate.position_m[i] - p[i]) + 2.0 * zeta * w * (estimate.velocity_m_s[i] - v[i])
             for i in range(3)]
        self._target_v = Vec3(*(v[i] + a[i] * dt for i in range(3)))
        self._target_m = _axpy(dt, self._target_v, p)

    def _update_course(self, estimate: TargetEstimate) -> None:
        v, u = self._target_v, estimate.velocity_m_s
        if math.hypot(v[0], v[1]) >= COURSE_MIN_SPEED_M_S and math.hypot(u[0], u[1]) >= COURSE_MIN_SPEED_M_S:
            self._course_rad = math.atan2(v[1], v[0])

    def _update_orbit(self) -> None:
        """The orbit angle towards course - FLW_TGT_FA, the shorter way round: its rate at most
        FLW_TGT_MAX_VEL / FLW_TGT_DST and no faster than it can brake to the goal, its acceleration at most
        ORBIT_MAX_ACCELERATION_M_S2 / FLW_TGT_DST."""
        s, dt = self.settings, self.dt_s
        goal = self._orbit_rad + wrap_pi(self._course_rad - s.angle_rad - self._orbit_rad)
        max_rate = s.max_tangential_m_s / s.distance_m
        max_acceleration = ORBIT_MAX_ACCELERATION_M_S2 / s.distance_m
        error = goal - self._orbit_rad
        if abs(error) <= 0.5 * max_acceleration * dt * dt and abs(self._orbit_rate_rad_s) <= max_acceleration * dt:
            self._orbit_rad, self._orbit_rate_rad_s, self._orbit_acceleration_rad_s2 = goal, 0.0, 0.0
            return
        wanted = math.copysign(min(math.sqrt(2.0 * max_acceleration * abs(error)), max_rate), error)
        step = max(-max_acceleration * dt, min(max_acceleration * dt, wanted - self._orbit_rate_rad_s))
        self._orbit_acceleration_rad_s2 = step / dt
        self._orbit_rate_rad_s += step
        self._orbit_rad += self._orbit_rate_rad_s * dt

    def update(self, estimate: TargetEstimate | None, state: VehicleState, home_m: Vec3) -> FollowSetpoint:
        """The setpoint for this position tick from the target's estimate (None: no target yet), the vehicle's
        state and home (ENU [m])."""
        s = self.settings
        position = state.position_m
        if estimate is None:
            return self._hold(FollowPhase.NO_TARGET, position)
        self._filter(estimate)
        target = self._target_m
        if self._orbit_rad is None:  # start the orbit at the vehicle's bearing from the target
            dx, dy = position[0] - target[0], position[1] - target[1]
            self._orbit_rad = math.atan2(dy, dx) if math.hypot(dx, dy) > 1e-6 else self._course_rad - s.angle_rad
        self._update_course(estimate)
        self._update_orbit()
        theta, rate, d = self._orbit_rad, self._orbit_rate_rad_s, s.distance_m
        ground_z = target[2] if s.altitude_mode is AltitudeMode.TARGET else home_m[2]
        follow = Vec3(target[0] + d * math.cos(theta), target[1] + d * math.sin(theta), ground_z + s.height_m)
        to_target = (target[0] - position[0], target[1] - position[1])
        if math.hypot(*to_target) > FACE_TARGET_MIN_DISTANCE_M:
            self._yaw_rad = math.atan2(to_target[1], to_target[0])
        if position[2] - home_m[2] < SAFETY_ALTITUDE_M:  # too low: straight up, slowly (PX4's emergency ascent)
            return self._hold(FollowPhase.SAFETY_ASCENT, position, follow, target, climb_m_s=SAFETY_ASCENT_M_S)
        if abs(follow[2] - position[2]) >= ALTITUDE_FIRST_M:
            return self._hold(FollowPhase.ALTITUDE_FIRST, position, follow, target, z_m=follow[2])
        self._phase = FollowPhase.FOLLOWING
        # On the circle of radius d at angle theta turning at `rate` (and its rate of change): the orbit's velocity
        # is tangential, its acceleration centripetal plus tangential; the target's velocity is added.
        radial = (math.cos(theta), math.sin(theta))
        tangent = (-radial[1], radial[0])
        speed = rate * d
        centripetal, along = rate * rate * d, self._orbit_acceleration_rad_s2 * d
        climb = self._target_v[2] if s.altitude_mode is AltitudeMode.TARGET else 0.0
        setpoint = TrajectorySetpoint(
            position_xy_m=(follow[0], follow[1]), position_z_m=follow[2],
            velocity_xy_m_s=(self._target_v[0] + speed * tangent[0], self._target_v[1] + speed * tangent[1]),
            velocity_z_m_s=climb,
            acceleration_xy_m_s2=(along * tangent[0] - centripetal * radial[0],
                                  along * tangent[1] - centripetal * radial[1]),
            yaw_rad=self._yaw_rad)
        return FollowSetpoint(setpoint, FollowPhase.FOLLOWING, follow, target, wrap_pi(theta))

    def _hold(self, phase: FollowPhase, position: Vec3, follow: Vec3 | None = None, target: Vec3 | None = None,
              z_m: float | None = None, climb_m_s: float | None = None) -> FollowSetpoint:
        """Hold horizontally where ``phase`` began; the height at ``z_m``, climbing at ``climb_m_s``, or held."""
        if phase is not self._phase:
            self._phase, self._hold_m = phase, Vec3(*position)
        hold = self._hold_m
        if climb_m_s is not None:
            setpoint = TrajectorySetpoint(position_xy_m=(hold[0], hold[1]), velocity_z_m_s=climb_m_s,
                                          yaw_rad=self._yaw_rad)
        else:
            setpoint = TrajectorySetpoint(position_xy_m=(hold[0], hold[1]),
                                          position_z_m=z_m if z_m is not None else hold[2], yaw_rad=self._yaw_rad)
        orbit = None if self._orbit_rad is None else wrap_pi(self._orbit_rad)
        return FollowSetpoint(setpoint, phase, follow, target, orbit)


class FollowTargetLost(NamedTuple):
    """No FOLLOW_TARGET for TARGET_LOST_AFTER_S in follow-me: the vehicle holds at the last follow point."""

    time_s: float
    silence_s: float


class FollowTargetFound(NamedTuple):
    """FOLLOW_TARGET samples arrive in follow-me (the first, or again after the target was lost)."""

    time_s: float


FollowTargetEvent = FollowTargetLost | FollowTargetFound


class FollowTargetFlight:
    """The estimator, the reference and the shaper in follow-me; one attitude tick at a time (module docstring)."""

    def __init__(self, params, rates: LoopRates = LoopRates()) -> None:
        self.rates = rates
        self.settings = FollowSettings.from_parameters(params)
        self.estimator = TargetEstimator(self.settings.responsiveness)
        self.reference = FollowTargetReference(self.settings, rates.position_dt_s)
        self.shaper = SetpointShaper(ShaperLimits.offboard(params), rates.position_dt_s)
        self.last: FollowSetpoint | None = None  # the last position tick's (for logs and tests)
        self._key: tuple | None = None
        self._announced_lost: bool | None = None  # None: nothing announced since entry

    def apply_parameters(self, params) -> None:
        self.settings = FollowSettings.from_parameters(params)
        self.estimator.set_responsiveness(self.settings.responsiveness)
        self.reference.settings = self.settings
        self.shaper.set_limits(ShaperLimits.offboard(params))

    def set_target(self, sample: TargetSample) -> bool:
        """A FOLLOW_TARGET sample (any mode: a ground station may stream before the switch); True if fused."""
        return self.estimator.fuse(sample)

    def forget(self) -> None:
        """The vehicle restarted (its time went back): no target."""
        self.estimator.reset()
        self._key = None

    def events(self, following: bool, now_s: float) -> tuple[FollowTargetEvent, ...]:
        """At a position tick: the target lost or found, once per change, while following."""
        if not following:
            self._announced_lost = None
            return ()
        if self.estimator.last_sample_s is None:
            return ()
        lost = self.estimator.lost(now_s)
        if lost == self._announced_lost or (lost and self._announced_lost is None):
            return ()  # no change; or lost before the mode began (``tick`` forgets that target)
        self._announced_lost = lost
        if lost:
            return (FollowTargetLost(now_s, now_s - self.estimator.last_sample_s),)
        return (FollowTargetFound(now_s),)

    def tick(self, entered_s: float, loop: ControlLoop, state: VehicleState, now_s: float,
             home_m: Vec3) -> RotorCommand:
        """One attitude tick in follow-me (entered at vehicle time ``entered_s``), home ENU [m]."""
        key = (entered_s, loop.controller)
        if key != self._key:  # entered (or a new controller): start from the vehicle
            self._key = key
            if self.estimator.lost(now_s):  # a target lost before the mode began is no target (PX4 starts afresh)
                self.estimator.reset()
            yaw = heading_rad(state)
            if loop.reference is not None:
                yaw = near_angle(yaw, loop.reference.yaw_rad)
            self.shaper.reset(state, now_s, previous=loop.reference)
            self.reference.reset(state.position_m, yaw)
        if loop.position_due:
            self.last = self.reference.update(self.estimator.estimate(now_s), state, home_m)
            self.shaper.set_setpoint(self.last.setpoint, now_s)
        return loop.tick(state, self.shaper, now_s)
