"""The sliding-mode family: the paper's robust hybrid (Eq. 8-26) and plain SMC with ERL.

Both use the surfaces S = e_dot + C e (Eq. 13, e = desired - actual), the exponential reaching
law K S, the nonlinear feedback that cancels the known dynamics, and the geometric attitude
error (Eq. 26). They differ only in the switching term: the hybrid uses sat(S/phi) with the
time-varying boundary layer phi of Eq. 19; SMC with ERL uses sign(S) (Eq. 33) and chatters.
"""

from __future__ import annotations

from fcu.core.controllers.base import AttitudeTarget, Controller, SlidingDiagnostics, Wrench
from fcu.core.controllers.flatness import body_rates_from_flatness, rotation_des_zxy
from fcu.core.controllers.gains import SlidingModeGains
from fcu.core.trajectory import TrajectorySample
from quadrotor.backend import Backend
from quadrotor.rotation import log_map
from quadrotor.state import VehicleState
from quadrotor.vec import Mat3, Vec3, column3, cross, dot, mat_t_mat, mat_vec, mul

_NO_LAYER = Vec3(float("inf"), float("inf"), float("inf"))


class SlidingModeController(Controller):
    gains: SlidingModeGains

    def reset(self) -> None:
        zero = Vec3(0.0, 0.0, 0.0)
        self._surface_position = zero
        self._surface_attitude = zero

    def diagnostics(self) -> SlidingDiagnostics:
        return SlidingDiagnostics(self._surface_position, _NO_LAYER, self._surface_attitude, _NO_LAYER)

    # The switching term (eta - phi_dot + gamma_1) sat(S/phi) or (eta + F) sign(S), per axis.
    def _switching_position(self, surface: Vec3, dt_s: float) -> Vec3:
        g = self.gains
        return _sign_term(self.ops, surface, g.eta_position + g.bound_position)

    def _switching_attitude(self, surface: Vec3, dt_s: float) -> Vec3:
        g = self.gains
        return _sign_term(self.ops, surface, g.eta_attitude + g.bound_attitude)

    def _position_law(self, state: VehicleState, rotation: Mat3, ref: TrajectorySample, dt_s: float) -> AttitudeTarget:
        ops, g = self.ops, self.gains
        c, k = g.c_position, g.k_position
        p, v = state.position_m, state.velocity_m_s
        e = Vec3(ref.position.x - p.x, ref.position.y - p.y, ref.position.z - p.z)  # e = r_des - r
        e_dot = Vec3(ref.velocity.x - v.x, ref.velocity.y - v.y, ref.velocity.z - v.z)
        s = Vec3(e_dot.x + c * e.x, e_dot.y + c * e.y, e_dot.z + c * e.z)  # Eq. 13
        self._surface_position = s
        w = self._switching_position(s, dt_s)
        a = ref.acceleration
        m = self.mass_kg
        # Eq. 22 with gamma_2P = 0 (symmetric bounds, docs/paper.md):
        # h = m (r_dd_des + C e_dot + g e3 + K S - gamma_2P + (eta - phi_dot + gamma_1P) sat(S/phi))
        h = Vec3(
            m * (a.x + c * e_dot.x + k * s.x + w.x),
            m * (a.y + c * e_dot.y + k * s.y + w.y),
            m * (a.z + c * e_dot.z + self.gravity + k * s.z + w.z),
        )
        h = self._limited_thrust(h)  # MPC_TILTMAX_AIR when set (off: the paper's law)
        orientation = rotation_des_zxy(h, ref.yaw_rad, ops)  # Eq. 25
        thrust_per_mass = ops.sqrt(dot(h, h)) / m
        rates = body_rates_from_flatness(orientation.attitude, thrust_per_mass, ref, ops)
        return AttitudeTarget(h, orientation.attitude, orientation.euler_zxy, rates.rate_rad_s,
                              rates.acceleration_rad_s2, True)

    def _attitude_law(self, state: VehicleState, rotation: Mat3, target: AttitudeTarget, dt_s: float) -> Wrench:
        g = self.gains
        c, k = g.c_attitude, g.k_attitude
        inertia = self.inertia
        # Eq. 23: u1 = h . (R e3), the thrust vector projected on the current body z axis.
        u1 = dot(target.thrust_vector_n, column3(rotation))
        # Eq. 26: dR = R^T R_des; e_R its rotation vector; e_omega = R^T R_des omega_des - omega.
        d_rotation = mat_t_mat(rotation, target.attitude)
        e_r = log_map(d_rotation, self.ops)
        omega = state.body_rate_rad_s
        omega_des = mat_vec(d_rotation, target.body_rate_rad_s)
        omega_dot_des = mat_vec(d_rotation, target.body_acceleration_rad_s2)
        e_w = Vec3(omega_des.x - omega.x, omega_des.y - omega.y, omega_des.z - omega.z)
        s = Vec3(e_w.x + c * e_r.x, e_w.y + c * e_r.y, e_w.z + c * e_r.z)  # S_R, body frame
        self._surface_attitude = s
        w = self._switching_attitude(s, dt_s)
        # Eq. 24: U2 = w x I w + I (w_dot_des + C_R e_w + K_R S_R - gamma_2R + (eta_R - phi_dot_R + gamma_1R) sat(S_R/phi_R))
        gyro = cross(omega, mul(inertia, omega))
        alpha = Vec3(
            omega_dot_des.x + c * e_w.x + k * s.x + w.x,
            omega_dot_des.y + c * e_w.y + k * s.y + w.y,
            omega_dot_des.z + c * e_w.z + k * s.z + w.z,
        )
        torque = Vec3(gyro.x + inertia.x * alpha.x, gyro.y + inertia.y * alpha.y, gyro.z + inertia.z * alpha.z)
        return Wrench(u1, torque, True)


def _sign_term(ops: Backend, s: Vec3, gain) -> Vec3:
    sign = ops.sign
    return Vec3(gain * sign(s.x), gain * sign(s.y), gain * sign(s.z))


class SmcErlController(SlidingModeController):
    """Conventional SMC with the exponential reaching law: switching term (F + eta) sign(S) (Eq. 16, 33)."""

    name = "smc"


class BoundaryLayer:
    """Eq. 19: phi_dot = (K - C) phi + (F + eta), per axis; phi tends to (F + eta) / (C - K).

    Integrated exactly over each loop period (it is linear). phi(0) = max(|S(0)|, steady value),
    so S starts inside the layer (section 4.3: phi_0 >= S_0).
    """

    def __init__(self, c, k, eta, bound, ops: Backend) -> None:
        self.ops = ops
        self.phi: Vec3 | None = None
        self.set_constants(c, k, eta, bound)

    def set_constants(self, c, k, eta, bound) -> None:
        """Eq. 19's constants from the gains. phi, the layer's state, is kept: from here it follows Eq. 19
        with the new constants towards the new steady width (no jump in the switching term)."""
        self.rate = c - k  # C - K > 0
        self.drive = bound + eta  # F + eta
        self.steady = self.drive / self.rate

    def switching(self, s: Vec3, dt_s: float) -> Vec3:
        """(eta - phi_dot + gamma_1) sat(S / phi) with gamma_1 = F, then advance phi by dt."""
        ops = self.ops
        if self.phi is None:
            # A non-finite first S (a batch vehicle the guard rejects) must not poison phi for good.
            self.phi = Vec3(*(ops.maximum(ops.select(ops.all_finite(si), ops.fabs(si), 0.0), self.steady) for si in s))
        px, py, pz = self.phi
        rate, drive, steady, clip = self.rate, self.drive, self.steady, ops.clip
        # Eq. 19: phi_dot = (K - C) phi + (F + eta); the switching gain (eta - phi_dot + gamma_1)
        # with gamma_1 = F. sat (Eq. 10, missing in the text): z for |z| <= 1, sign(z) otherwise.
        dx, dy, dz = drive - rate * px, drive - rate * py, drive - rate * pz
        out = Vec3(
            (drive - dx) * clip(s.x / px, -1.0, 1.0),
            (drive - dy) * clip(s.y / py, -1.0, 1.0),
            (drive - dz) * clip(s.z / pz, -1.0, 1.0),
        )
        decay = ops.exp(-rate * dt_s)
        self.phi = Vec3(steady + (px - steady) * decay, steady + (py - steady) * decay, steady + (pz - steady) * decay)
        return out


def _layer_constants(g: SlidingModeGains) -> tuple[tuple, tuple]:
    """(C, K, eta, F) of the position and the attitude loop's boundary layers (Eq. 19)."""
    return ((g.c_position, g.k_position, g.eta_position, g.bound_position),
            (g.c_attitude, g.k_attitude, g.eta_attitude, g.bound_attitude))


class HybridController(SlidingModeController):
    """The paper's robust hybrid: SMC + ERL with the time-varying boundary layer, GTC attitude
    error and nonlinear feedback (Eq. 13-26). Inside the layer the switching term plus K S is
    exactly C S (docs/paper.md), so the loop is e'' + 2 C e' + C^2 e = -Delta: critically damped."""

    name = "hybrid"

    def _check_gains(self, gains: SlidingModeGains) -> None:
        import numpy as np

        if np.any(np.asarray(gains.c_position) <= np.asarray(gains.k_position)) or np.any(
            np.asarray(gains.c_attitude) <= np.asarray(gains.k_attitude)
        ):
            raise ValueError("hybrid gains need C > K in both loops, or the boundary layer of Eq. 19 grows without bound")

    def reset(self) -> None:
        super().reset()
        position, attitude = _layer_constants(self.gains)
        self._layer_position = BoundaryLayer(*position, self.ops)
        self._layer_attitude = BoundaryLayer(*attitude, self.ops)

    def _derive_from_gains(self) -> None:
        position, attitude = _layer_constants(self.gains)
        self._layer_position.set_constants(*position)
        self._layer_attitude.set_constants(*attitude)

    def diagnostics(self) -> SlidingDiagnostics:
        lp, la = self._layer_position.phi, self._layer_attitude.phi
        return SlidingDiagnostics(self._surface_position, lp if lp is not None else _NO_LAYER,
                                  self._surface_attitude, la if la is not None else _NO_LAYER)

    def _switching_position(self, surface: Vec3, dt_s: float) -> Vec3:
        return self._layer_position.switching(surface, dt_s)

    def _switching_attitude(self, surface: Vec3, dt_s: float) -> Vec3:
        return self._layer_attitude.switching(surface, dt_s)
