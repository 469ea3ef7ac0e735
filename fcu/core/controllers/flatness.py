"""From a desired thrust vector and yaw to the desired attitude and body rates.

Shared by the geometric, sliding-mode and hybrid controllers: Eq. 25 (the paper's Z-X-Y
construction of R_des), Lee et al.'s construction for the geometric controller, and the
differential-flatness feed-forward of Mellinger & Kumar (2011) for omega_des and its derivative.
"""

from __future__ import annotations

from typing import NamedTuple

from fcu.core.trajectory import TrajectorySample
from quadrotor.backend import Backend
from quadrotor.rotation import EulerZXY, rotation_from_euler_zxy
from quadrotor.vec import Mat3, Vec3, cross, dot, from_columns


class Orientation(NamedTuple):
    attitude: Mat3
    euler_zxy: EulerZXY


def rotation_des_zxy(thrust_vector: Vec3, yaw_rad, ops: Backend) -> Orientation:
    """Eq. 25: R_des with third column h/|h| and yaw psi_des, in the paper's Z-X-Y angles.

    With b3 = (a1, a2, a3): theta_d = asin(c_psi a1 + s_psi a2), phi_d = atan2(s_psi a1 - c_psi a2, a3)
    (docs/paper.md, "Resolving the equations").
    """
    n = ops.sqrt(dot(thrust_vector, thrust_vector))
    a1, a2, a3 = thrust_vector.x / n, thrust_vector.y / n, thrust_vector.z / n
    c, s = ops.cos(yaw_rad), ops.sin(yaw_rad)
    pitch = ops.asin(ops.clip(c * a1 + s * a2, -1.0, 1.0))
    roll = ops.atan2(s * a1 - c * a2, a3)
    euler = EulerZXY(roll, pitch, yaw_rad)
    return Orientation(rotation_from_euler_zxy(euler, ops), euler)


def rotation_des_lee(thrust_vector: Vec3, yaw_rad, ops: Backend) -> Mat3:
    """Lee, Leok, McClamroch (2010): b3d = h/|h|, b2d = b3d x b1d / |b3d x b1d|, b1 = b2d x b3d,
    with the heading direction b1d = (cos psi, sin psi, 0)."""
    n = ops.sqrt(dot(thrust_vector, thrust_vector))
    b3 = Vec3(thrust_vector.x / n, thrust_vector.y / n, thrust_vector.z / n)
    b1d = Vec3(ops.cos(yaw_rad), ops.sin(yaw_rad), 0.0 * yaw_rad)
    b2 = cross(b3, b1d)
    n2 = ops.sqrt(dot(b2, b2))
    b2 = Vec3(b2.x / n2, b2.y / n2, b2.z / n2)
    return from_columns(cross(b2, b3), b2, b3)


class BodyRates(NamedTuple):
    rate_rad_s: Vec3  # omega_des in the desired body frame
    acceleration_rad_s2: Vec3  # omega_dot_des in the desired body frame


def body_rates_from_flatness(rotation_des: Mat3, thrust_per_mass, ref: TrajectorySample, ops: Backend) -> BodyRates:
    """Mellinger & Kumar (2011), from jerk and snap of the reference (feedback terms ignored).

    h_w = (j - (z_B . j) z_B) / u, p = -h_w . y_B, q = h_w . x_B; the derivative of the same
    relation with snap gives p_dot, q_dot. Deviation: Mellinger's r = psi_dot z_W . z_B drops
    the phi_dot s_theta term of Eq. 3; here r = (s_theta p + c_phi psi_dot) / c_theta, the exact
    Eq. 3 with the Z-X-Y angles of R_des, and r_dot its time derivative.
    ``thrust_per_mass`` u = |h| / m [m/s^2].
    """
    xb = Vec3(rotation_des.m11, rotation_des.m21, rotation_des.m31)
    yb = Vec3(rotation_des.m12, rotation_des.m22, rotation_des.m32)
    zb = Vec3(rotation_des.m13, rotation_des.m23, rotation_des.m33)
    # Z-X-Y angles of R_des from its entries (Eq. 2): s_phi = R32, c_phi s_theta = -R31, c_phi c_theta = R33.
    s_phi = rotation_des.m32
    c_phi = ops.sqrt(ops.maximum(1.0 - s_phi * s_phi, 1e-12))
    s_theta, c_theta = -rotation_des.m31 / c_phi, rotation_des.m33 / c_phi
    psi_dot, psi_ddot = ref.yaw_rate_rad_s, ref.yaw_acceleration_rad_s2

    u = ops.maximum(thrust_per_mass, 1e-6)
    j, s = ref.jerk, ref.snap
    u_dot = dot(zb, j)
    hw = Vec3((j.x - u_dot * zb.x) / u, (j.y - u_dot * zb.y) / u, (j.z - u_dot * zb.z) / u)
    p = -dot(hw, yb)
    q = dot(hw, xb)
    r = (s_theta * p + c_phi * psi_dot) / c_theta  # Eq. 3 solved for r
    omega_w = Vec3(p * xb.x + q * yb.x + r * zb.x, p * xb.y + q * yb.y + r * zb.y, p * xb.z + q * yb.z + r * zb.z)
    w_x_z = cross(omega_w, zb)
    w_x_w_x_z = cross(omega_w, w_x_z)
    u_ddot = dot(zb, s) + dot(w_x_z, j)
    ha = Vec3(
        (s.x - u_ddot * zb.x - 2.0 * u_dot * w_x_z.x - u * w_x_w_x_z.x) / u,
        (s.y - u_ddot * zb.y - 2.0 * u_dot * w_x_z.y - u * w_x_w_x_z.y) / u,
        (s.z - u_ddot * zb.z - 2.0 * u_dot * w_x_z.z - u * w_x_w_x_z.z) / u,
    )
    p_dot, q_dot = -dot(ha, yb), dot(ha, xb)
    phi_dot = (p + c_phi * s_theta * psi_dot) / c_theta  # Eq. 3
    theta_dot = q - s_phi * psi_dot
    r_dot = (c_theta * theta_dot * p + s_theta * p_dot - s_phi * phi_dot * psi_dot + c_phi * psi_ddot) / c_theta + (
        s_theta * p + c_phi * psi_dot
    ) * s_theta * theta_dot / (c_theta * c_theta)
    return BodyRates(Vec3(p, q, r), Vec3(p_dot, q_dot, r_dot))
