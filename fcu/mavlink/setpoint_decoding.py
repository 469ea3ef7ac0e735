"""Offboard setpoints and their echoes between MAVLink's frames (NED, FRD, 1e7 degrees) and the core's (ENU, FLU).

Pure: no sockets, no clocks. The edge hands in the message's fields and where the vehicle is
(:class:`Here`, for the offset and body frames); the answer is the core's setpoint
(:class:`~fcu.core.setpoints.TrajectorySetpoint`, :class:`~fcu.core.setpoints.AttitudeSetpoint`) or a
:class:`~fcu.core.setpoints.Rejected` with the reason. Limits and non-finite values are the core's to
check (:mod:`fcu.core.setpoints`): a field the type_mask ignores is never read, so a NaN there is harmless.

As PX4's ``MavlinkReceiver`` reads them (``handle_message_set_position_target_local_ned`` and
``_global_int``, ``handle_message_set_attitude_target``):

- SET_POSITION_TARGET_LOCAL_NED. type_mask bits ignore x, y, z (1, 2, 4), vx, vy, vz (8, 16, 32), afx, afy,
  afz (64, 128, 256), yaw (1024), yaw rate (2048); FORCE_SET (512) with an acceleration is refused ("force not
  supported"). Horizontal axes come in pairs here (the core's limits are per plane, as PX4's), so x without y
  is refused with the reason. Frames: LOCAL_NED as given; LOCAL_OFFSET_NED: the position is an offset from
  the vehicle, velocity and acceleration local; BODY_NED: velocity and acceleration in the body frame, turned
  by the vehicle's attitude (PX4: ``R * velocity_body_sp``), a position is refused (PX4 drops it);
  BODY_OFFSET_NED: also the position, an offset in the body frame. Yaw is always the NED heading (PX4 does not
  turn it), yaw rate clockwise from above.
- SET_POSITION_TARGET_GLOBAL_INT. Position only with all of lat, lon, alt (PX4); GLOBAL_INT: alt AMSL,
  GLOBAL_RELATIVE_ALT_INT: alt above home; terrain frames refused (no terrain here). Velocity and
  acceleration NED.
- SET_ATTITUDE_TARGET. q (w, x, y, z) FRD body -> NED unless ATTITUDE_IGNORE (128); body rates FRD unless
  their bits (1, 2, 4) say ignore (with an attitude an ignored rate is 0 feed-forward; without one all three
  are needed); thrust 0..1 (THROTTLE_IGNORE, 64, refused: nothing to fly with); THRUST_BODY_SET (32), a thrust
  vector for vehicles that can push sideways, refused.

Echoes (what is tracked, for POSITION_TARGET_LOCAL_NED / _GLOBAL_INT and ATTITUDE_TARGET) go the other way.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from fcu.core.setpoints import QUATERNION_NORM_TOLERANCE, AttitudeSetpoint, Rejected, TrajectorySetpoint
from fcu.core.trajectory import TrajectorySample
from quadrotor.geodesy import (
    GeoPoint,
    LocalFrame,
    enu_from_ned,
    heading_ned_from_yaw_enu_rad,
    ned_frd_from_enu_flu,
    ned_from_enu,
)
from quadrotor.geodesy import yaw_enu_from_heading_ned_rad as yaw_enu
from quadrotor.rotation import Quat, quat_from_rotation, rotation_from_quat
from quadrotor.vec import Mat3, Vec3

# POSITION_TARGET_TYPEMASK
X, Y, Z = 1, 2, 4
VX, VY, VZ = 8, 16, 32
AX, AY, AZ = 64, 128, 256
FORCE_SET = 512
YAW, YAW_RATE = 1024, 2048
POSITION_IGNORE = X | Y | Z
VELOCITY_IGNORE = VX | VY | VZ
ACCELERATION_IGNORE = AX | AY | AZ
# ATTITUDE_TARGET_TYPEMASK
ROLL_RATE_IGNORE, PITCH_RATE_IGNORE, YAW_RATE_IGNORE = 1, 2, 4
BODY_RATES_IGNORE = ROLL_RATE_IGNORE | PITCH_RATE_IGNORE | YAW_RATE_IGNORE
THRUST_BODY_SET = 32
THROTTLE_IGNORE = 64
ATTITUDE_IGNORE = 128

# MAV_FRAME
LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED = 1, 7, 8, 9
GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT, GLOBAL_TERRAIN_ALT_INT = 5, 6, 11
LOCAL_FRAMES = {LOCAL_NED: "LOCAL_NED", LOCAL_OFFSET_NED: "LOCAL_OFFSET_NED", BODY_NED: "BODY_NED",
                BODY_OFFSET_NED: "BODY_OFFSET_NED"}
GLOBAL_FRAMES = {GLOBAL_INT: "GLOBAL_INT", GLOBAL_RELATIVE_ALT_INT: "GLOBAL_RELATIVE_ALT_INT"}


class Here(NamedTuple):
    """Where the vehicle is, for offset and body frames: ENU position [m], attitude body FLU -> world ENU."""

    position_m: Vec3
    attitude: Quat


def flu_from_frd(v) -> Vec3:
    return Vec3(v[0], -v[1], -v[2])


def _rotate(r: Mat3, v: Vec3) -> Vec3:
    return Vec3(r.m11 * v[0] + r.m12 * v[1] + r.m13 * v[2], r.m21 * v[0] + r.m22 * v[1] + r.m23 * v[2],
                r.m31 * v[0] + r.m32 * v[1] + r.m33 * v[2])


def _pair(mask: int, first: int, second: int, names: str) -> bool | str:
    """True if the pair is given, False if both ignored, a reason if only one is."""
    a, b = not mask & first, not mask & second
    if a != b:
        return f"{names} must be given together (type_mask {mask})"
    return a


def _groups(mask: int) -> tuple[tuple[bool, bool], tuple[bool, bool], tuple[bool, bool]] | str:
    """Which of (xy, z) are given for position, velocity, acceleration; or why the mask is refused."""
    out = []
    for first, second, third, names in ((X, Y, Z, "x and y"), (VX, VY, VZ, "vx and vy"), (AX, AY, AZ, "afx and afy")):
        xy = _pair(mask, first, second, names)
        if isinstance(xy, str):
            return xy
        out.append((xy, not mask & third))
    if (out[2][0] or out[2][1]) and mask & FORCE_SET:
        return "force setpoints not supported (type_mask FORCE_SET)"
    return tuple(out)  # type: ignore[return-value]


def _split(v: Vec3, given: tuple[bool, bool]):
    return ((v[0], v[1]) if given[0] else None), (v[2] if given[1] else None)


def _yaw(mask: int, yaw: float, yaw_rate: float) -> tuple[float | None, float | None]:
    """NED heading and clockwise rate -> ENU yaw and counter-clockwise rate (NaN stays NaN: refused later)."""
    return (None if mask & YAW else (yaw_enu(yaw) if math.isfinite(yaw) else yaw),
            None if mask & YAW_RATE else -yaw_rate)


def decode_local_ned(type_mask: int, frame: int, position_ned, velocity_ned, acceleration_ned, yaw_rad: float,
                     yaw_rate_rad_s: float, here: Here) -> TrajectorySetpoint | Rejected:
    """SET_POSITION_TARGET_LOCAL_NED's fields (module docstring) as a trajectory setpoint in ENU."""
    if frame not in LOCAL_FRAMES:
        return Rejected(f"SET_POSITION_TARGET_LOCAL_NED: frame {frame} not supported "
                        f"({', '.join(LOCAL_FRAMES.values())})")
    groups = _groups(type_mask)
    if isinstance(groups, str):
        return Rejected(f"SET_POSITION_TARGET_LOCAL_NED: {groups}")
    (p_given, v_given, a_given) = groups
    body = frame in (BODY_NED, BODY_OFFSET_NED)
    if frame == BODY_NED and any(p_given):
        return Rejected("SET_POSITION_TARGET_LOCAL_NED: a position in BODY_NED is not used (PX4); "
                        "use BODY_OFFSET_NED or LOCAL_NED")
    r = rotation_from_quat(here.attitude)

    def vector(v_ned, given: tuple[bool, bool]) -> Vec3:
        # an ignored component is 0 when turned (PX4), and dropped again by _split
        v = tuple(float(c) if ok else 0.0 for c, ok in zip(v_ned, (given[0], given[0], given[1])))
        return _rotate(r, flu_from_frd(v)) if body else enu_from_ned(v)

    position = vector(position_ned, p_given)
    if frame in (LOCAL_OFFSET_NED, BODY_OFFSET_NED):
        position = Vec3(*(p + q for p, q in zip(position, here.position_m)))
    if body and (p_given[0] != p_given[1] or v_given[0] != v_given[1] or a_given[0] != a_given[1]):
        return Rejected("SET_POSITION_TARGET_LOCAL_NED: in a body frame give all three axes (turning mixes them)")
    pxy, pz = _split(position, p_given)
    vxy, vz = _split(vector(velocity_ned, v_given), v_given)
    axy, az = _split(vector(acceleration_ned, a_given), a_given)
    yaw, rate = _yaw(type_mask, yaw_rad, yaw_rate_rad_s)
    return TrajectorySetpoint(pxy, pz, vxy, vz, axy, az, yaw, rate)


def decode_global_int(type_mask: int, frame: int, lat_int: int, lon_int: int, alt_m: float, velocity_ned,
                      acceleration_ned, yaw_rad: float, yaw_rate_rad_s: float, local: LocalFrame,
                      home_alt_amsl_m: float) -> TrajectorySetpoint | Rejected:
    """SET_POSITION_TARGET_GLOBAL_INT's fields (module docstring) as a trajectory setpoint in ENU."""
    if frame not in GLOBAL_FRAMES:
        return Rejected(f"SET_POSITION_TARGET_GLOBAL_INT: frame {frame} not supported "
                        f"({', '.join(GLOBAL_FRAMES.values())})")
    groups = _groups(type_mask)
    if isinstance(groups, str):
        return Rejected(f"SET_POSITION_TARGET_GLOBAL_INT: {groups}")
    (p_given, v_given, a_given) = groups
    pxy = pz = None
    if p_given == (True, True):
        lat, lon = lat_int * 1e-7, lon_int * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return Rejected(f"SET_POSITION_TARGET_GLOBAL_INT: latitude/longitude {lat:.7f}, {lon:.7f} out of range")
        amsl = alt_m if frame == GLOBAL_INT else home_alt_amsl_m + alt_m
        if not math.isfinite(amsl):
            return Rejected("SET_POSITION_TARGET_GLOBAL_INT: altitude not finite")
        east, north, up = local.enu_from_geodetic(GeoPoint(lat, lon, amsl))
        pxy, pz = (east, north), up
    elif any(p_given):
        return Rejected("SET_POSITION_TARGET_GLOBAL_INT: a position needs lat, lon and alt (PX4)")

    def vector(v_ned, given):
        return enu_from_ned(tuple(float(c) if ok else 0.0 for c, ok in zip(v_ned, (given[0], given[0], given[1]))))

    vxy, vz = _split(vector(velocity_ned, v_given), v_given)
    axy, az = _split(vector(acceleration_ned, a_given), a_given)
    yaw, rate = _yaw(type_mask, yaw_rad, yaw_rate_rad_s)
    return TrajectorySetpoint(pxy, pz, vxy, vz, axy, az, yaw, rate)


def enu_flu_from_ned_frd_quat(q_ned_frd) -> Quat:
    """MAVLink's attitude quaternion (w, x, y, z; FRD body -> NED) as the core's (FLU body -> ENU), w >= 0."""
    w, x, y, z = (float(c) for c in q_ned_frd)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    r = ned_frd_from_enu_flu(rotation_from_quat(Quat(w / n, x / n, y / n, z / n)))  # the flip is its own inverse
    return quat_from_rotation(r)


def decode_attitude_target(type_mask: int, q_ned_frd, body_rate_frd_rad_s, thrust: float) -> AttitudeSetpoint | Rejected:
    """SET_ATTITUDE_TARGET's fields (module docstring) as an attitude setpoint (body FLU -> ENU)."""
    if type_mask & THRUST_BODY_SET:
        return Rejected("SET_ATTITUDE_TARGET: a thrust vector (THRUST_BODY_SET) is not supported; give thrust 0..1")
    if type_mask & THROTTLE_IGNORE:
        return Rejected("SET_ATTITUDE_TARGET: thrust ignored (THROTTLE_IGNORE): nothing to fly with")
    attitude = None
    if not type_mask & ATTITUDE_IGNORE:
        q = tuple(q_ned_frd)
        if not all(math.isfinite(c) for c in q):
            return Rejected("SET_ATTITUDE_TARGET: attitude quaternion not finite")
        norm = math.sqrt(sum(c * c for c in q))
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            return Rejected(f"SET_ATTITUDE_TARGET: attitude quaternion has norm {norm:.3g}, not a rotation")
        attitude = enu_flu_from_ned_frd_quat(q)
    rates_given = [not type_mask & bit for bit in (ROLL_RATE_IGNORE, PITCH_RATE_IGNORE, YAW_RATE_IGNORE)]
    body_rate = None
    if any(rates_given):
        if attitude is None and not all(rates_given):
            return Rejected("SET_ATTITUDE_TARGET: without an attitude give all three body rates")
        body_rate = flu_from_frd([float(v) if ok else 0.0 for v, ok in zip(body_rate_frd_rad_s, rates_given)])
    if attitude is None and body_rate is None:
        return Rejected("SET_ATTITUDE_TARGET: neither attitude nor body rates given")
    return AttitudeSetpoint(float(thrust), attitude, body_rate)


# ---- echoes: what is tracked, in MAVLink's frames --------------------------------------------------------


class LocalTargetNed(NamedTuple):
    """POSITION_TARGET_LOCAL_NED's fields."""

    type_mask: int
    position_m: Vec3
    velocity_m_s: Vec3
    acceleration_m_s2: Vec3
    yaw_rad: float
    yaw_rate_rad_s: float


def local_target_ned(sample: TrajectorySample) -> LocalTargetNed:
    """The position loop's reference as POSITION_TARGET_LOCAL_NED (all fields used: type_mask 0)."""
    return LocalTargetNed(0, ned_from_enu(sample.position), ned_from_enu(sample.velocity),
                          ned_from_enu(sample.acceleration), heading_ned_from_yaw_enu_rad(sample.yaw_rad),
                          -sample.yaw_rate_rad_s)


def global_target_int(sample: TrajectorySample, local: LocalFrame) -> tuple[int, int, float, LocalTargetNed]:
    """The reference as POSITION_TARGET_GLOBAL_INT (GLOBAL_INT frame): lat_int, lon_int, alt AMSL [m], the rest."""
    lat_deg, lon_deg, alt_amsl_m = local.geodetic_tuple_from_enu(sample.position)
    return round(lat_deg * 1e7), round(lon_deg * 1e7), alt_amsl_m, local_target_ned(sample)


def attitude_target_ned(attitude_enu_flu: Mat3, body_rate_flu_rad_s: Vec3, thrust: float):
    """ATTITUDE_TARGET's q (w, x, y, z; FRD -> NED), body rates FRD [rad/s] and thrust 0..1."""
    q = quat_from_rotation(ned_frd_from_enu_flu(attitude_enu_flu))
    return tuple(q), tuple(flu_from_frd(body_rate_flu_rad_s)), float(thrust)
