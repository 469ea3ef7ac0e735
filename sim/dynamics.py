"""The paper's nonlinear quadrotor: Eq. 1, 4, 6, 7 with the disturbances of Eq. 11, 12.

``QuadrotorModel.step`` advances a :class:`SimState` by one fixed RK4 step. The attitude is
integrated as a unit quaternion (Euler rates of Eq. 3 blow up at theta = 90 deg); the paper's
Z-X-Y angles are derived from it when needed. Works for one vehicle (floats) or N vehicles
((N,) arrays) depending on the backend.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from quadrotor.backend import SCALAR, Backend
from quadrotor.params import VehicleParams, allocation_matrix
from quadrotor.rotation import Quat
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3
from sim.disturbance import EXACT_MODEL, NO_DISTURBANCE, Disturbance, Uncertainty

RotorSpeeds = tuple  # (Omega_1..Omega_4) [rad/s], floats or (N,) arrays


class SimState(NamedTuple):
    vehicle: VehicleState
    rotor_speed_rad_s: RotorSpeeds  # actual rotor speeds (after range limits and motor lag)
    on_ground: bool  # resting on the ground plane (per vehicle in a batch)


def _derivative(
    px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz,
    thrust_per_mass, ax_body, ay_body, az_body, gravity, dlin: Vec3, dang: Vec3, ixx_c, iyy_c, izz_c,
):  # fmt: skip
    """Time derivative of the 13 states for a constant wrench over the step.

    ``a*_body`` are U2 / I per axis [rad/s^2]; ``i*_c`` the gyroscopic coefficients
    (Iyy - Izz)/Ixx etc., so that (omega x I omega) / I needs no division here.
    """
    # Eq. 1 / 11: r_dd = -g e3 + (u1/m) R e3 + Delta_1; R e3 from the quaternion.
    bx = 2.0 * (qx * qz + qw * qy)
    by = 2.0 * (qy * qz - qw * qx)
    bz = 1.0 - 2.0 * (qx * qx + qy * qy)
    dvx = thrust_per_mass * bx + dlin.x
    dvy = thrust_per_mass * by + dlin.y
    dvz = thrust_per_mass * bz - gravity + dlin.z
    # q_dot = q (x) (0, omega) / 2
    dqw = -0.5 * (qx * wx + qy * wy + qz * wz)
    dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
    dqy = 0.5 * (qw * wy + qz * wx - qx * wz)
    dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
    # Eq. 4 / 12 with diagonal I: omega_dot = I^-1 (U2 - omega x I omega) + Delta_2.
    dwx = ax_body + ixx_c * wy * wz + dang.x
    dwy = ay_body + iyy_c * wz * wx + dang.y
    dwz = az_body + izz_c * wx * wy + dang.z
    return (vx, vy, vz, dvx, dvy, dvz, dqw, dqx, dqy, dqz, dwx, dwy, dwz)


def _axpy(y: tuple, k: tuple, h) -> tuple:
    """y + h k for the 13 states (unrolled: this is the hot path of a single-vehicle run)."""
    y0, y1, y2, y3, y4, y5, y6, y7, y8, y9, y10, y11, y12 = y
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11, k12 = k
    return (
        y0 + h * k0, y1 + h * k1, y2 + h * k2, y3 + h * k3, y4 + h * k4, y5 + h * k5, y6 + h * k6,
        y7 + h * k7, y8 + h * k8, y9 + h * k9, y10 + h * k10, y11 + h * k11, y12 + h * k12,
    )  # fmt: skip


def _level_at_heading(q: Quat, ops: Backend) -> Quat:
    """The level attitude with the heading of ``q`` (Z-X-Y yaw psi = atan2(-R12, R22))."""
    w, x, y, z = q
    yaw = ops.atan2(-2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z))
    zero = 0.0 * yaw
    return Quat(ops.cos(0.5 * yaw), zero, zero, ops.sin(0.5 * yaw))


class QuadrotorModel:
    """The true vehicle: its parameters (possibly off from the nominal ones), disturbance and ground."""

    def __init__(
        self,
        params: VehicleParams,
        disturbance: Disturbance = NO_DISTURBANCE,
        uncertainty: Uncertainty = EXACT_MODEL,
        ops: Backend = SCALAR,
    ) -> None:
        self.params = params
        self.disturbance = disturbance
        self.ops = ops
        self._disturbed = not disturbance.is_zero
        mass = params.mass_kg * uncertainty.mass_factor
        ixx, iyy, izz = (i * uncertainty.inertia_factor for i in params.inertia_kg_m2)
        self._inv_mass = 1.0 / mass
        self._inv_inertia = (1.0 / ixx, 1.0 / iyy, 1.0 / izz)
        self._gyro = ((iyy - izz) / ixx, (izz - ixx) / iyy, (ixx - iyy) / izz)
        self._allocation = tuple(tuple(float(v) for v in row) for row in allocation_matrix(params))
        self._omega_min = params.rotor_speed_min_rad_s
        self._omega_max = params.rotor_speed_max_rad_s
        self._tau = params.motor_time_constant_s

    def initial_state(self, vehicle: VehicleState) -> SimState:
        """A vehicle placed at ``vehicle``; on the ground when at z <= 0, rotors stopped."""
        z = vehicle.position_m.z
        zero = z * 0.0
        return SimState(vehicle, (zero, zero, zero, zero), z <= 0.0)

    def wrench(self, rotor_speed_rad_s: RotorSpeeds) -> tuple:
        """Eq. 6, 7: (u1 [N], U2 [N m]) from rotor speeds."""
        s1, s2, s3, s4 = (w * w for w in rotor_speed_rad_s)
        return tuple(a * s1 + b * s2 + c * s3 + d * s4 for a, b, c, d in self._allocation)

    def step(self, state: SimState, rotor_command_rad_s: RotorSpeeds, t_s: float, dt_s: float) -> SimState:
        """Advance by ``dt_s`` with the rotor command held (zero-order hold), RK4."""
        ops = self.ops
        lo, hi = self._omega_min, self._omega_max
        command = tuple(ops.clip(w, lo, hi) for w in rotor_command_rad_s)
        if self._tau > 0.0:  # first-order motor lag, exact for a held command
            alpha = 1.0 - float(np.exp(-dt_s / self._tau))
            rotors = tuple(w + alpha * (c - w) for w, c in zip(state.rotor_speed_rad_s, command))
        else:
            rotors = command
        u1, tx, ty, tz = self.wrench(rotors)
        inv_ixx, inv_iyy, inv_izz = self._inv_inertia
        gx, gy, gz = self._gyro
        f = u1 * self._inv_mass
        ax, ay, az = tx * inv_ixx, ty * inv_iyy, tz * inv_izz
        g = self.params.gravity_m_s2
        dist = self.disturbance
        if self._disturbed:
            lin0, ang0 = dist.linear(t_s, ops), dist.angular(t_s, ops)
            lin1, ang1 = dist.linear(t_s + 0.5 * dt_s, ops), dist.angular(t_s + 0.5 * dt_s, ops)
            lin2, ang2 = dist.linear(t_s + dt_s, ops), dist.angular(t_s + dt_s, ops)
        else:
            lin0 = ang0 = lin1 = ang1 = lin2 = ang2 = Vec3(0.0, 0.0, 0.0)

        v = state.vehicle
        y0 = (*v.position_m, *v.velocity_m_s, *v.attitude, *v.body_rate_rad_s)
        h = dt_s
        k1 = _derivative(*y0, f, ax, ay, az, g, lin0, ang0, gx, gy, gz)
        k2 = _derivative(*_axpy(y0, k1, 0.5 * h), f, ax, ay, az, g, lin1, ang1, gx, gy, gz)
        k3 = _derivative(*_axpy(y0, k2, 0.5 * h), f, ax, ay, az, g, lin1, ang1, gx, gy, gz)
        k4 = _derivative(*_axpy(y0, k3, h), f, ax, ay, az, g, lin2, ang2, gx, gy, gz)
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = _axpy(
            y0, _axpy(_axpy(k1, k2, 2.0), _axpy(k4, k3, 2.0), 1.0), h / 6.0)
        inv_norm = 1.0 / ops.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw * inv_norm, qx * inv_norm, qy * inv_norm, qz * inv_norm

        # Ground plane z = 0: a vehicle resting there stays at rest while its net vertical
        # force points down (thrust below weight), its landing gear holding it level at its
        # heading (no tip-over modelled); one that reaches it stops (inelastic, with friction).
        # Skipped entirely while every vehicle is airborne.
        position, velocity = Vec3(px, py, pz), Vec3(vx, vy, vz)
        attitude, rates = Quat(qw, qx, qy, qz), Vec3(wx, wy, wz)
        body_z_up = 1.0 - 2.0 * (v.attitude.x * v.attitude.x + v.attitude.y * v.attitude.y)
        resting = ops.logical_and(state.on_ground, f * body_z_up - g + lin0.z <= 0.0)
        touching = ops.logical_or(resting, pz <= 0.0)
        if ops.any(touching):
            sel = ops.select
            zero = 0.0 * px
            position = Vec3(sel(resting, v.position_m.x, px), sel(resting, v.position_m.y, py), sel(touching, zero, pz))
            velocity = Vec3(sel(touching, zero, vx), sel(touching, zero, vy), sel(touching, zero, vz))
            level = _level_at_heading(v.attitude, ops)
            attitude = Quat(*(sel(resting, old, new) for old, new in zip(level, attitude)))
            rates = Vec3(sel(touching, zero, wx), sel(touching, zero, wy), sel(touching, zero, wz))
        return SimState(VehicleState(position, velocity, attitude, rates), rotors, touching)
