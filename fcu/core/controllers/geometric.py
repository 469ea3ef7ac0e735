"""Geometric tracking control on SE(3): Lee, Leok, McClamroch (2010), in the paper's z-up frame.

f = m (k_x e + k_v e_dot + g e3 + r_dd_des) . R e3 with e = r_des - r; b3d along that vector,
b1d from the yaw (Lee's construction); M = -k_R e_R - k_W e_W + W x J W - J (W^ R^T R_d W_d - R^T R_d W_dot_d)
with Lee's e_R = vee(R_d^T R - R^T R_d) / 2 and e_W = W - R^T R_d W_d. Deviation: the gains are
per unit mass and per unit inertia (k_R, k_W multiply J), so one set suits any vehicle size.
"""

from __future__ import annotations

from fcu.core.controllers.base import AttitudeTarget, Controller, Wrench
from fcu.core.controllers.flatness import body_rates_from_flatness, rotation_des_lee
from fcu.core.controllers.gains import GeometricGains
from fcu.core.trajectory import TrajectorySample
from quadrotor.rotation import euler_zxy_from_rotation, vee
from quadrotor.state import VehicleState
from quadrotor.vec import Mat3, Vec3, column3, cross, dot, mat_t_mat, mat_vec, mul


class GeometricController(Controller):
    name = "geometric"
    gains: GeometricGains

    def _position_law(self, state: VehicleState, rotation: Mat3, ref: TrajectorySample, dt_s: float) -> AttitudeTarget:
        ops, g, m = self.ops, self.gains, self.mass_kg
        kx, kv = g.k_position, g.k_velocity
        p, v, a = state.position_m, state.velocity_m_s, ref.acceleration
        h = Vec3(
            m * (kx * (ref.position.x - p.x) + kv * (ref.velocity.x - v.x) + a.x),
            m * (kx * (ref.position.y - p.y) + kv * (ref.velocity.y - v.y) + a.y),
            m * (kx * (ref.position.z - p.z) + kv * (ref.velocity.z - v.z) + a.z + self.gravity),
        )
        h = self._limited_thrust(h)
        attitude = rotation_des_lee(h, ref.yaw_rad, ops)
        rates = body_rates_from_flatness(attitude, ops.sqrt(dot(h, h)) / m, ref, ops)
        return AttitudeTarget(h, attitude, euler_zxy_from_rotation(attitude, ops), rates.rate_rad_s,
                              rates.acceleration_rad_s2, True)

    def _attitude_law(self, state: VehicleState, rotation: Mat3, target: AttitudeTarget, dt_s: float) -> Wrench:
        g, inertia = self.gains, self.inertia
        kr, kw = g.k_rotation, g.k_angular_velocity
        f = dot(target.thrust_vector_n, column3(rotation))
        rt_rd = mat_t_mat(rotation, target.attitude)
        e_r = vee(mat_t_mat(target.attitude, rotation))  # vee(Rd^T R - R^T Rd) / 2
        omega = state.body_rate_rad_s
        omega_des = mat_vec(rt_rd, target.body_rate_rad_s)  # R^T R_d W_d
        omega_dot_des = mat_vec(rt_rd, target.body_acceleration_rad_s2)
        e_w = Vec3(omega.x - omega_des.x, omega.y - omega_des.y, omega.z - omega_des.z)
        w_hat_wd = cross(omega, omega_des)
        gyro = cross(omega, mul(inertia, omega))
        torque = Vec3(
            gyro.x + inertia.x * (-kr * e_r.x - kw * e_w.x - w_hat_wd.x + omega_dot_des.x),
            gyro.y + inertia.y * (-kr * e_r.y - kw * e_w.y - w_hat_wd.y + omega_dot_des.y),
            gyro.z + inertia.z * (-kr * e_r.z - kw * e_w.z - w_hat_wd.z + omega_dot_des.z),
        )
        return Wrench(f, torque, True)
