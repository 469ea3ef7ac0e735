"""Setpoints in the autopilot's own language: what offboard and manual control ask the loops to fly.

Pure and typed. World ENU (z up), body FLU, SI units, yaw counter-clockwise from east; NED, FRD,
MAVLink's type_mask and degrees stay in the MAVLink edge, which builds these values.

- :class:`TrajectorySetpoint`: PX4's trajectory setpoint (SET_POSITION_TARGET_*). Horizontal and
  vertical parts are separate, as PX4's limits are (MPC_XY_* / MPC_Z_*): each has a position, a
  velocity and an acceleration (feed-forward), any of them absent, so POSCTL can hold the altitude
  while the sticks fly a horizontal velocity. The combinations PX4 accepts over MAVLink: position;
  velocity; acceleration; position + velocity + acceleration feed-forward; yaw or yaw rate.
- :class:`AttitudeSetpoint`: PX4's attitude setpoint (SET_ATTITUDE_TARGET, STABILIZED): an attitude
  with an optional body-rate feed-forward, or body rates alone, and a collective thrust normalised
  0..1 which PX4 hands a multicopter's allocator as the fraction of its maximum collective thrust
  (``thrust_body[2] = -thrust``): :func:`collective_thrust_n`.

Bad input gets a clear answer and loses nothing: :func:`check_trajectory_setpoint` and
:func:`check_attitude_setpoint` return :class:`Accepted` (with what was clamped) or
:class:`Rejected` (with the reason); a rejected setpoint leaves the last good one in force, which is
the caller's to keep (the shaper keeps its own).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from quadrotor.rotation import Quat
from quadrotor.vec import Vec3

XY = tuple[float, float]


class TrajectorySetpoint(NamedTuple):
    """Where the position loop should go. None: not given. ENU [m, m/s, m/s^2], yaw [rad] from east."""

    position_xy_m: XY | None = None
    position_z_m: float | None = None
    velocity_xy_m_s: XY | None = None
    velocity_z_m_s: float | None = None
    acceleration_xy_m_s2: XY | None = None  # feed-forward
    acceleration_z_m_s2: float | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None

    @classmethod
    def from_vectors(cls, position_m: Vec3 | None = None, velocity_m_s: Vec3 | None = None,
                     acceleration_m_s2: Vec3 | None = None, yaw_rad: float | None = None,
                     yaw_rate_rad_s: float | None = None) -> TrajectorySetpoint:
        """The usual offboard form: whole vectors (each given or not), as MAVLink's type_mask groups them."""
        def xy(v):
            return None if v is None else (v[0], v[1])

        def z(v):
            return None if v is None else v[2]

        return cls(xy(position_m), z(position_m), xy(velocity_m_s), z(velocity_m_s), xy(acceleration_m_s2),
                   z(acceleration_m_s2), yaw_rad, yaw_rate_rad_s)

    @property
    def is_empty(self) -> bool:
        return all(v is None for v in self)


class AttitudeSetpoint(NamedTuple):
    """What the attitude loop should fly: ``attitude`` (body FLU to world ENU) with ``body_rate_rad_s`` as
    feed-forward, or ``body_rate_rad_s`` alone (integrated into a desired attitude); thrust 0..1 of the
    maximum collective thrust."""

    thrust_normalised: float
    attitude: Quat | None = None
    body_rate_rad_s: Vec3 | None = None  # FLU: roll, pitch, yaw rate [rad/s]


class Accepted(NamedTuple):
    """The setpoint to use (clamped into its limits where it was beyond them) and the fields clamped."""

    setpoint: object
    clamped: tuple[str, ...] = ()


class Rejected(NamedTuple):
    """Not used: ``reason`` says why, for a STATUSTEXT or a log line; the last good setpoint stays."""

    reason: str


CheckResult = Accepted | Rejected


class TrajectoryLimits(NamedTuple):
    """What a trajectory setpoint may ask for (PX4's absolute limits); beyond them it is clamped."""

    xy_speed_m_s: float = 12.0  # MPC_XY_VEL_MAX
    up_speed_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    down_speed_m_s: float = 1.5  # MPC_Z_VEL_MAX_DN
    xy_acceleration_m_s2: float = 3.0  # MPC_ACC_HOR
    up_acceleration_m_s2: float = 4.0  # MPC_ACC_UP_MAX
    down_acceleration_m_s2: float = 3.0  # MPC_ACC_DOWN_MAX
    yaw_rate_rad_s: float = math.radians(60.0)  # MPC_YAWRAUTO_MAX


class RateLimits(NamedTuple):
    """Body-rate setpoints beyond these are clamped: PX4's MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX."""

    roll_rad_s: float = math.radians(220.0)
    pitch_rad_s: float = math.radians(220.0)
    yaw_rad_s: float = math.radians(200.0)


def _non_finite(values: dict[str, object]) -> list[str]:
    bad = []
    for name, value in values.items():
        if value is None:
            continue
        parts = value if isinstance(value, tuple) else (value,)
        if not all(isinstance(p, (int, float)) and not isinstance(p, bool) and math.isfinite(p) for p in parts):
            bad.append(name)
    return bad


def _clamp_norm(xy: XY, limit: float) -> tuple[XY, bool]:
    n = math.hypot(xy[0], xy[1])
    if n <= limit:
        return (float(xy[0]), float(xy[1])), False
    s = limit / n
    return (xy[0] * s, xy[1] * s), True


def _clamp(value: float, low: float, high: float) -> tuple[float, bool]:
    clamped = min(max(value, low), high)
    return float(clamped), clamped != value


def check_trajectory_setpoint(setpoint: TrajectorySetpoint, limits: TrajectoryLimits = TrajectoryLimits()) -> CheckResult:
    """Rejected if a field is not a finite number or nothing is given; velocities, accelerations and the
    yaw rate beyond ``limits`` are clamped (direction kept) and named in :attr:`Accepted.clamped`."""
    if not isinstance(setpoint, TrajectorySetpoint):
        return Rejected(f"not a trajectory setpoint: {type(setpoint).__name__}")
    bad = _non_finite(setpoint._asdict())
    if bad:
        return Rejected(f"trajectory setpoint not finite in {', '.join(bad)}")
    if setpoint.is_empty:
        return Rejected("trajectory setpoint gives nothing to fly (no position, velocity, acceleration or yaw)")
    clamped = []
    fields = setpoint._asdict()
    for name, value in fields.items():
        if isinstance(value, tuple):
            fields[name] = (float(value[0]), float(value[1]))
        elif value is not None:
            fields[name] = float(value)
    if setpoint.velocity_xy_m_s is not None:
        fields["velocity_xy_m_s"], hit = _clamp_norm(setpoint.velocity_xy_m_s, limits.xy_speed_m_s)
        clamped += ["velocity_xy_m_s"] * hit
    if setpoint.velocity_z_m_s is not None:
        fields["velocity_z_m_s"], hit = _clamp(setpoint.velocity_z_m_s, -limits.down_speed_m_s, limits.up_speed_m_s)
        clamped += ["velocity_z_m_s"] * hit
    if setpoint.acceleration_xy_m_s2 is not None:
        fields["acceleration_xy_m_s2"], hit = _clamp_norm(setpoint.acceleration_xy_m_s2, limits.xy_acceleration_m_s2)
        clamped += ["acceleration_xy_m_s2"] * hit
    if setpoint.acceleration_z_m_s2 is not None:
        fields["acceleration_z_m_s2"], hit = _clamp(setpoint.acceleration_z_m_s2, -limits.down_acceleration_m_s2,
                                                    limits.up_acceleration_m_s2)
        clamped += ["acceleration_z_m_s2"] * hit
    if setpoint.yaw_rate_rad_s is not None:
        fields["yaw_rate_rad_s"], hit = _clamp(setpoint.yaw_rate_rad_s, -limits.yaw_rate_rad_s, limits.yaw_rate_rad_s)
        clamped += ["yaw_rate_rad_s"] * hit
    return Accepted(TrajectorySetpoint(**fields), tuple(clamped))


# A quaternion this far from unit length is not an attitude (a zeroed or garbled field), not rounding.
QUATERNION_NORM_TOLERANCE = 0.1


def check_attitude_setpoint(setpoint: AttitudeSetpoint, rates: RateLimits = RateLimits()) -> CheckResult:
    """Rejected if a field is not finite, neither attitude nor rates are given, or the quaternion is not
    within :data:`QUATERNION_NORM_TOLERANCE` of unit length; otherwise the quaternion is normalised (w >= 0),
    the thrust clamped into 0..1 and the body rates into ``rates`` (each clamp named)."""
    if not isinstance(setpoint, AttitudeSetpoint):
        return Rejected(f"not an attitude setpoint: {type(setpoint).__name__}")
    bad = _non_finite({"thrust_normalised": setpoint.thrust_normalised,
                       "attitude": None if setpoint.attitude is None else tuple(setpoint.attitude),
                       "body_rate_rad_s": None if setpoint.body_rate_rad_s is None else tuple(setpoint.body_rate_rad_s)})
    if bad:
        return Rejected(f"attitude setpoint not finite in {', '.join(bad)}")
    if setpoint.attitude is None and setpoint.body_rate_rad_s is None:
        return Rejected("attitude setpoint gives neither an attitude nor body rates")
    clamped = []
    thrust, hit = _clamp(setpoint.thrust_normalised, 0.0, 1.0)
    clamped += ["thrust_normalised"] * hit
    attitude = None
    if setpoint.attitude is not None:
        w, x, y, z = (float(c) for c in setpoint.attitude)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if abs(n - 1.0) > QUATERNION_NORM_TOLERANCE:
            return Rejected(f"attitude quaternion has norm {n:.3g}, not a rotation")
        sign = -1.0 if w < 0.0 else 1.0
        attitude = Quat(sign * w / n, sign * x / n, sign * y / n, sign * z / n)
    body_rate = None
    if setpoint.body_rate_rad_s is not None:
        p, q, r = setpoint.body_rate_rad_s
        p, hp = _clamp(p, -rates.roll_rad_s, rates.roll_rad_s)
        q, hq = _clamp(q, -rates.pitch_rad_s, rates.pitch_rad_s)
        r, hr = _clamp(r, -rates.yaw_rad_s, rates.yaw_rad_s)
        body_rate = Vec3(p, q, r)
        clamped += ["body_rate_rad_s"] * (hp or hq or hr)
    return Accepted(AttitudeSetpoint(thrust, attitude, body_rate), tuple(clamped))


def collective_thrust_n(thrust_normalised: float, max_thrust_n: float) -> float:
    """PX4's multicopter mapping of a normalised collective thrust: the fraction of the maximum collective
    thrust [N] (mavlink_receiver's ``thrust_body[2] = -thrust``, the allocator scaling to the rotors'
    range). The paper's vehicle makes 2 weights at full speed, so PX4's MPC_THR_HOVER default 0.5 is
    exactly its hover thrust."""
    return thrust_normalised * max_thrust_n


def normalised_thrust(collective_n: float, max_thrust_n: float) -> float:
    """Inverse of :func:`collective_thrust_n` (for ATTITUDE_TARGET echoes)."""
    return collective_n / max_thrust_n
