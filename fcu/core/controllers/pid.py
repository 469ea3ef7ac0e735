"""Near-hover cascaded PID (paper section 5, controller 1), as in the UPenn course model.

Position PID per axis gives a desired acceleration; small-angle inversion of Eq. 1 in the Z-X-Y
convention gives roll and pitch commands (phi_d = (a_x s_psi - a_y c_psi)/g,
theta_d = (a_x c_psi + a_y s_psi)/g) and u1 = m (g + a_z); attitude PD on the Z-X-Y angles.
Deviation: roll/pitch commands are clamped to ``max_tilt_rad`` and integrators to
``integral_limit_m_s`` (anti-windup), which the text does not mention.
"""

from __future__ import annotations

from fcu.core.controllers.base import AttitudeTarget, Controller, Wrench
from fcu.core.controllers.tilt_limit import limit_horizontal_acceleration
from fcu.core.trajectory import TrajectorySample
from quadrotor.rotation import EulerZXY, euler_zxy_from_rotation, rotation_from_euler_zxy
from quadrotor.state import VehicleState
from quadrotor.vec import Mat3, Vec3, mul


class PidController(Controller):
    name = "pid"

    def reset(self) -> None:
        self._integral = Vec3(0.0, 0.0, 0.0)

    def _position_law(self, state: VehicleState, rotation: Mat3, ref: TrajectorySample, dt_s: float) -> AttitudeTarget:
        ops, g = self.ops, self.gains
        p, v = state.position_m, state.velocity_m_s
        e = Vec3(ref.position.x - p.x, ref.position.y - p.y, ref.position.z - p.z)
        e_dot = Vec3(ref.velocity.x - v.x, ref.velocity.y - v.y, ref.velocity.z - v.z)
        lim = g.integral_limit_m_s
        i = self._integral
        i = Vec3(ops.clip(i.x + e.x * dt_s, -lim, lim), ops.clip(i.y + e.y * dt_s, -lim, lim),
                 ops.clip(i.z + e.z * dt_s, -lim, lim))
        # Keep the last good integral where the error is not finite (a batch vehicle whose input
        # the guard rejects still passes through here; one vehicle never does).
        ok = ops.all_finite(e.x, e.y, e.z)
        self._integral = Vec3(*(ops.select(ok, new, old) for new, old in zip(i, self._integral)))
        a = ref.acceleration
        ax = a.x + g.kp_xy * e.x + g.kd_xy * e_dot.x + g.ki_xy * i.x
        ay = a.y + g.kp_xy * e.y + g.kd_xy * e_dot.y + g.ki_xy * i.y
        az = a.z + g.kp_z * e.z + g.kd_z * e_dot.z + g.ki_z * i.z
        limit = self.tilt_limit
        if limit is not None:  # MPC_TILTMAX_AIR on the small-angle inversion (tilt_limit.py)
            ax, ay = limit_horizontal_acceleration(ax, ay, self.gravity, limit, ops)
        psi = ref.yaw_rad
        c, s = ops.cos(psi), ops.sin(psi)
        grav = self.gravity
        tilt = g.max_tilt_rad
        roll = ops.clip((ax * s - ay * c) / grav, -tilt, tilt)
        pitch = ops.clip((ax * c + ay * s) / grav, -tilt, tilt)
        euler = EulerZXY(roll, pitch, psi)
        attitude = rotation_from_euler_zxy(euler, ops)
        thrust = self.mass_kg * (grav + az)
        if limit is not None:
            thrust = ops.maximum(thrust, limit.min_thrust_n)  # and PX4's minimum collective (MPC_THR_MIN)
        zero = 0.0 * psi
        return AttitudeTarget(Vec3(zero, zero, thrust), attitude, euler, Vec3(zero, zero, ref.yaw_rate_rad_s),
                              Vec3(zero, zero, zero), True)

    def thrust_vector_for(self, collective_n, attitude: Mat3) -> Vec3:
        """This attitude law takes u1 from the thrust vector's z component (not projected): (0, 0, u1)."""
        zero = 0.0 * collective_n
        return Vec3(zero, zero, collective_n)

    def _attitude_law(self, state: VehicleState, rotation: Mat3, target: AttitudeTarget, dt_s: float) -> Wrench:
        ops, g, inertia = self.ops, self.gains, self.inertia
        angles = euler_zxy_from_rotation(rotation, ops)
        des = target.euler_zxy
        yaw_error = des.yaw - angles.yaw
        yaw_error = ops.atan2(ops.sin(yaw_error), ops.cos(yaw_error))  # wrap to (-pi, pi]
        omega = state.body_rate_rad_s
        wd = target.body_rate_rad_s
        alpha = Vec3(
            g.kp_attitude * (des.roll - angles.roll) + g.kd_attitude * (wd.x - omega.x),
            g.kp_attitude * (des.pitch - angles.pitch) + g.kd_attitude * (wd.y - omega.y),
            g.kp_yaw * yaw_error + g.kd_yaw * (wd.z - omega.z),
        )
        torque = mul(inertia, alpha)  # plain PD: no gyroscopic feed-forward
        # u1 = m (g + a_z): the vertical demand (thrust_vector_n.z), not divided by the tilt.
        return Wrench(target.thrust_vector_n.z, torque, True)


