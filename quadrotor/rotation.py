"""Rotations: the paper's Z-X-Y Euler angles (Eq. 2, 3), quaternions, and the log map.

Conventions (docs/paper.md, "Frames and units"): world x east, y north, z up; body x forward,
y left, z up along the thrust. ``R`` maps body coordinates to world coordinates. Quaternions
are (w, x, y, z), Hamilton, body to world.
"""

from __future__ import annotations

import math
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
    """Shepperd's method: pivot on the largest of 4w^2, 4x^2, 4y^2, 4z^2; result has w >= 0."""
    if ops is SCALAR:
        return _quat_from_rotation_scalar(r)
    return _quat_from_rotation(r, ops)


def _quat_from_rotation_scalar(r: Mat3) -> Quat:
    """:func:`_quat_from_rotation` on floats, bit for bit: the same pivot, chosen first, and only its candidate
    computed (the other three are thrown away there; telemetry and offboard decoding call this per message)."""
    t0, t1 = 1.0 + r.m11 + r.m22 + r.m33, 1.0 + r.m11 - r.m22 - r.m33
    t2, t3 = 1.0 - r.m11 + r.m22 - r.m33, 1.0 - r.m11 - r.m22 + r.m33
    pivot, best_t = 3, t3
    for i, ti in ((2, t2), (1, t1), (0, t0)):  # ties and NaN as the select chain takes them
        if ti >= best_t:
            pivot, best_t = i, ti
    root = 0.5 * math.sqrt(max((t0, t1, t2, t3)[pivot], 1e-300))
    k = 0.25 / root
    if pivot == 0:
        q = (root, (r.m32 - r.m23) * k, (r.m13 - r.m31) * k, (r.m21 - r.m12) * k)
    elif pivot == 1:
        q = ((r.m32 - r.m23) * k, root, (r.m12 + r.m21) * k, (r.m13 + r.m31) * k)
    elif pivot == 2:
        q = ((r.m13 - r.m31) * k, (r.m12 + r.m21) * k, root, (r.m23 + r.m32) * k)
    else:
        q = ((r.m21 - r.m12) * k, (r.m13 + r.m31) * k, (r.m23 + r.m32) * k, root)
    flip = -1.0 if q[0] < 0.0 else 1.0
    return Quat(flip * q[0], flip * q[1], flip * q[2], flip * q[3])


def _quat_from_rotation(r: Mat3, ops: Backend) -> Quat:
    """Shepperd's method for any backend (element-wise selects: every candidate is computed)."""
    t = (1.0 + r.m11 + r.m22 + r.m33, 1.0 + r.m11 - r.m22 - r.m33,
         1.0 - r.m11 + r.m22 - r.m33, 1.0 - r.m11 - r.m22 + r.m33)  # fmt: skip
    d32, d13, d21 = r.m32 - r.m23, r.m13 - r.m31, r.m21 - r.m12
    s12, s13, s23 = r.m12 + r.m21, r.m13 + r.m31, r.m23 + r.m32
    roots = [0.5 * ops.sqrt(ops.maximum(ti, 1e-300)) for ti in t]
    k = [0.25 / ri for ri in roots]
    candidates = (
        (roots[0], d32 * k[0], d13 * k[0], d21 * k[0]),
        (d32 * k[1], roots[1], s12 * k[1], s13 * k[1]),
        (d13 * k[2], s12 * k[2], roots[2], s23 * k[2]),
        (d21 * k[3], s13 * k[3], s23 * k[3], roots[3]),
    )
    best = candidates[3]
    best_t = t[3]
    for i in (2, 1, 0):
        better = t[i] >= best_t
        best = tuple(ops.select(better, c, b) for c, b in zip(candidates[i], best))
        best_t = ops.select(better, t[i], best_t)
    flip = ops.select(best[0] < 0.0, -1.0, 1.0)
    return Quat(*(flip * c for c in best))


def quat_from_euler_zxy(e: EulerZXY, ops: Backend = SCALAR) -> Quat:
    return quat_from_rotation(rotation_from_euler_zxy(e, ops), ops)


def vee(m: Mat3) -> Vec3:
    """Inverse of the hat map for the skew part: vee(M - M^T) / 2."""
    return Vec3(0.5 * (m.m32 - m.m23), 0.5 * (m.m13 - m.m31), 0.5 * (m.m21 - m.m12))


def log_map(dr: Mat3, ops: Backend = SCALAR) -> Vec3:
    """Rotation vector (axis times angle [rad]) of the rotation dR (Eq. 26, Rodrigues).

    angle = atan2(|v|, (tr dR - 1) / 2) with v = vee(dR - dR^T) / 2 = sin(angle) axis, which
    keeps the angle accurate near 0 and pi. Within 1e-4 of pi, where v no longer gives the
    axis, the axis comes from the symmetric part (dR + dR^T)/2 - cos(angle) I = (1 - cos) a a^T.
    """
    v = vee(dr)
    cos_angle = ops.clip(0.5 * (dr.m11 + dr.m22 + dr.m33 - 1.0), -1.0, 1.0)
    sin_angle = ops.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)
    angle = ops.atan2(sin_angle, cos_angle)
    factor = angle / ops.maximum(sin_angle, 1e-300)  # -> 1 as the angle -> 0 (atan2(s, 1) = s)
    result = Vec3(factor * v.x, factor * v.y, factor * v.z)
    near_pi = (cos_angle < 0.0) & (sin_angle < 1e-4)  # element-wise on bools and masks
    if not ops.any(near_pi):
        return result
    b11, b22, b33 = dr.m11 - cos_angle, dr.m22 - cos_angle, dr.m33 - cos_angle
    b12, b13, b23 = 0.5 * (dr.m12 + dr.m21), 0.5 * (dr.m13 + dr.m31), 0.5 * (dr.m23 + dr.m32)
    first = ops.logical_and(b11 >= b22, b11 >= b33)
    second = b22 >= b33
    column = tuple(ops.select(first, c1, ops.select(second, c2, c3))
                   for c1, c2, c3 in zip((b11, b12, b13), (b12, b22, b23), (b13, b23, b33)))
    diagonal = ops.select(first, b11, ops.select(second, b22, b33))
    scale = 1.0 / ops.sqrt(ops.maximum(diagonal * (1.0 - cos_angle), 1e-300))
    axis = Vec3(column[0] * scale, column[1] * scale, column[2] * scale)
    sign = ops.select(axis.x * v.x + axis.y * v.y + axis.z * v.z < 0.0, -1.0, 1.0)
    near = Vec3(sign * angle * axis.x, sign * angle * axis.y, sign * angle * axis.z)
    return Vec3(*(ops.select(near_pi, n, r) for n, r in zip(near, result)))


def is_rotation(r: Mat3, tolerance: float = 1e-9) -> bool:
    """Orthonormal with determinant +1 (floats only; for tests and input checks)."""
    import numpy as np

    m = np.array(r, dtype=float).reshape(3, 3)
    return bool(np.allclose(m.T @ m, np.eye(3), atol=tolerance) and abs(np.linalg.det(m) - 1.0) < tolerance)
