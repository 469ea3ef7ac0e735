"""Rotations: the paper's Z-X-Y Euler angles (Eq. 2, 3), quaternions, and the log map.

Conventions (paper.md, "Frames and units"): world x east, y north, z up; body x forward,
y left, z up along the thrust. ``R`` maps body coordinates to world coordinates. Quaternions
are (w, x, y, z), Hamilton, body to world.
"""

from __future__ import annotations

from typing import NamedTuple

from quadrotor.backend import SCALAR, Backend
from quadrotor.vec import Mat3, Vec3


class Quat(NamedTuple):
    w: float
    x: float
    y: float
    z: float


class EulerZXY(NamedTuple):
    """Paper's roll phi, pitch theta, yaw psi [rad] in the Z-X-Y convention of Eq. 2."""

    roll: float
    pitch: float
    yaw: float


QUAT_IDENTITY = Quat(1.0, 0.0, 0.0, 0.0)


def rotation_from_euler_zxy(e: EulerZXY, ops: Backend = SCALAR) -> Mat3:
    """Eq. 2: R(phi, theta, psi), body to world."""
    cf, sf = ops.cos(e.roll), ops.sin(e.roll)
    ct, st = ops.cos(e.pitch), ops.sin(e.pitch)
    cp, sp = ops.cos(e.yaw), ops.sin(e.yaw)
    return Mat3(
        cp * ct - sf * sp * st, -cf * sp, cp * st + ct * sf * sp,
        ct * sp + cp * sf * st, cf * cp, sp * st - cp * ct * sf,
        -cf * st, sf, cf * ct,
    )  # fmt: skip


def euler_zxy_from_rotation(r: Mat3, ops: Backend = SCALAR) -> EulerZXY:
    """Inverse of Eq. 2 (R32 = s_phi, R31/R33 give theta, R12/R22 give psi); singular at phi = 90 deg."""
    roll = ops.asin(ops.clip(r.m32, -1.0, 1.0))
    pitch = ops.atan2(-r.m31, r.m33)
    yaw = ops.atan2(-r.m12, r.m22)
    return EulerZXY(roll, pitch, yaw)


def body_rates_from_euler_rates(e: EulerZXY, euler_rates: Vec3, ops: Backend = SCALAR) -> Vec3:
    """Eq. 3: (p, q, r) from (phi_dot, theta_dot, psi_dot)."""
    cf, sf = ops.cos(e.roll), ops.sin(e.roll)
    ct, st = ops.cos(e.pitch), ops.sin(e.pitch)
    dphi, dtheta, dpsi = euler_rates
    return Vec3(ct * dphi - cf * st * dpsi, dtheta + sf * dpsi, st * dphi + cf * ct * dpsi)


def rotation_from_quat(q: Quat) -> Mat3:
    w, x, y, z = q
    return Mat3(
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )  # fmt: skip


def quat_from_rotation(r: Mat3, ops: Backend = SCALAR) -> Quat:
    """Shepperd's method, branch-free form: w taken non-negative, signs from the skew part.

    Valid for any rotation away from angle pi exactly (then w = 0 and the axis sign is free).
    """
    w = 0.5 * ops.sqrt(ops.maximum(0.0, 1.0 + r.m11 + r.m22 + r.m33))
    x = 0.5 * ops.sqrt(ops.maximum(0.0, 1.0 + r.m11 - r.m22 - r.m33))
    y = 0.5 * ops.sqrt(ops.maximum(0.0, 1.0 - r.m11 + r.m22 - r.m33))
    z = 0.5 * ops.sqrt(ops.maximum(0.0, 1.0 - r.m11 - r.m22 + r.m33))
    return Quat(
        w,
        x * _sign_or_one(r.m32 - r.m23, ops),
        y * _sign_or_one(r.m13 - r.m31, ops),
        z * _sign_or_one(r.m21 - r.m12, ops),
    )


def _sign_or_one(v, ops: Backend):
    return ops.select(v < 0.0, -1.0, 1.0)


def quat_from_euler_zxy(e: EulerZXY, ops: Backend = SCALAR) -> Quat:
    return quat_from_rotation(rotation_from_euler_zxy(e, ops), ops)


def vee(m: Mat3) -> Vec3:
    """Inverse of the hat map for the skew part: vee(M - M^T) / 2."""
    return Vec3(0.5 * (m.m32 - m.m23), 0.5 * (m.m13 - m.m31), 0.5 * (m.m21 - m.m12))


# Below this angle [rad] the log map uses its series; sin(a)/a = 1 - a^2/6 to 1e-12 there.
_SMALL_ANGLE_RAD = 1e-6


def log_map(dr: Mat3, ops: Backend = SCALAR) -> Vec3:
    """Rotation vector (axis times angle [rad]) of the rotation dR (Eq. 26, Rodrigues).

    angle = acos((tr dR - 1) / 2), axis = vee(dR - dR^T) / (2 sin angle). Near angle pi the
    axis direction from the skew part degrades; the error magnitude stays right.
    """
    cos_angle = ops.clip(0.5 * (dr.m11 + dr.m22 + dr.m33 - 1.0), -1.0, 1.0)
    angle = ops.acos(cos_angle)
    sin_angle = ops.sin(angle)
    skew = vee(dr)  # = sin(angle) * axis
    factor = ops.select(angle < _SMALL_ANGLE_RAD, 1.0, angle / ops.maximum(sin_angle, 1e-12))
    return Vec3(factor * skew.x, factor * skew.y, factor * skew.z)


def is_rotation(r: Mat3, tolerance: float = 1e-9) -> bool:
    """Orthonormal with determinant +1 (floats only; for tests and input checks)."""
    import numpy as np

    m = np.array(r, dtype=float).reshape(3, 3)
    return bool(np.allclose(m.T @ m, np.eye(3), atol=tolerance) and abs(np.linalg.det(m) - 1.0) < tolerance)
