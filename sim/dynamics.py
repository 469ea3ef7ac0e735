"""The paper's nonlinear quadrotor: Eq. 1, 4, 6, 7 with the disturbances of Eq. 11, 12.

``QuadrotorModel.step`` advances a :class:`SimState` by one fixed RK4 step. The attitude is
integrated as a unit quaternion (Euler rates of Eq. 3 blow up at theta = 90 deg); the paper's
Z-X-Y angles are derived from it when needed. Works for one vehicle (floats) or N vehicles
((N,) arrays) depending on the backend.

For one vehicle (the scalar backend) ``advance`` runs compiled when the C extension
``sim._cdynamics`` (``sim/_cdynamics.c``, built by pip from setup.py) is there: the same operations
in the same order, so the same numbers bit for bit. The Python below stays the reference
(``advance_python``) and the path for the numpy backend and for whatever the C leaves to it;
``QUADSITL_PURE_PYTHON=1`` selects it for every vehicle.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np

from quadrotor.backend import SCALAR, Backend
from quadrotor.compiled import extension_off, load_extension
from quadrotor.disturbance import EXACT_MODEL, NO_DISTURBANCE, Disturbance, Uncertainty
from quadrotor.params import VehicleParams, allocation_matrix
from quadrotor.rotation import Quat
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3

RotorSpeeds = tuple  # (Omega_1..Omega_4) [rad/s], floats or (N,) arrays


class SimState(NamedTuple):
    vehicle: VehicleState
    rotor_speed_rad_s: RotorSpeeds  # actual rotor speeds (after range limits and motor lag)
    on_ground: bool  # resting on the ground plane (per vehicle in a batch)


def _stage(y: tuple, k: tuple, h, forcing: tuple) -> tuple:
    """Time derivative of the 13 states at y + h k (one RK4 stage), for a wrench held over the step.

    ``forcing`` = (u1/m, U2x/Ixx, U2y/Iyy, U2z/Izz, g, Delta_1 (3), Delta_2 (3), gyroscopic
    coefficients (Iyy - Izz)/Ixx, (Izz - Ixx)/Iyy, (Ixx - Iyy)/Izz). Unrolled on purpose: this
    is the hot path of a single-vehicle run.
    """
    _, _, _, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = y
    _, _, _, kvx, kvy, kvz, kqw, kqx, kqy, kqz, kwx, kwy, kwz = k
    vx, vy, vz = vx + h * kvx, vy + h * kvy, vz + h * kvz
    qw, qx, qy, qz = qw + h * kqw, qx + h * kqx, qy + h * kqy, qz + h * kqz
    wx, wy, wz = wx + h * kwx, wy + h * kwy, wz + h * kwz
    f, ax, ay, az, g, dlx, dly, dlz, dax, day, daz, gx, gy, gz = forcing
    # Eq. 1 / 11: r_dd = -g e3 + (u1/m) R e3 + Delta_1, with R e3 from the quaternion.
    return (
        vx, vy, vz,
        f * 2.0 * (qx * qz + qw * qy) + dlx,
        f * 2.0 * (qy * qz - qw * qx) + dly,
        f * (1.0 - 2.0 * (qx * qx + qy * qy)) - g + dlz,
        # q_dot = q (x) (0, omega) / 2
        -0.5 * (qx * wx + qy * wy + qz * wz),
        0.5 * (qw * wx + qy * wz - qz * wy),
        0.5 * (qw * wy + qz * wx - qx * wz),
        0.5 * (qw * wz + qx * wy - qy * wx),
        # Eq. 4 / 12 with diagonal I: omega_dot = I^-1 (U2 - omega x I omega) + Delta_2.
        ax + gx * wy * wz + dax,
        ay + gy * wz * wx + day,
        az + gz * wx * wy + daz,
    )  # fmt: skip


def _rk4_sum(y: tuple, k1: tuple, k2: tuple, k3: tuple, k4: tuple, h) -> tuple:
    """y + h/6 (k1 + 2 k2 + 2 k3 + k4), unrolled."""
    h6, h3 = h / 6.0, h / 3.0
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12 = y
    b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11, b12 = k1
    c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12 = k2
    d0, d1, d2, d3, d4, d5, d6, d7, d8, d9, d10, d11, d12 = k3
    e0, e1, e2, e3, e4, e5, e6, e7, e8, e9, e10, e11, e12 = k4
    return (
        a0 + h6 * (b0 + e0) + h3 * (c0 + d0), a1 + h6 * (b1 + e1) + h3 * (c1 + d1),
        a2 + h6 * (b2 + e2) + h3 * (c2 + d2), a3 + h6 * (b3 + e3) + h3 * (c3 + d3),
        a4 + h6 * (b4 + e4) + h3 * (c4 + d4), a5 + h6 * (b5 + e5) + h3 * (c5 + d5),
        a6 + h6 * (b6 + e6) + h3 * (c6 + d6), a7 + h6 * (b7 + e7) + h3 * (c7 + d7),
        a8 + h6 * (b8 + e8) + h3 * (c8 + d8), a9 + h6 * (b9 + e9) + h3 * (c9 + d9),
        a10 + h6 * (b10 + e10) + h3 * (c10 + d10), a11 + h6 * (b11 + e11) + h3 * (c11 + d11),
        a12 + h6 * (b12 + e12) + h3 * (c12 + d12),
    )  # fmt: skip


_ZERO13 = (0.0,) * 13


_compiled = load_extension("sim._cdynamics")
if _compiled is not None:
    _compiled.configure(SimState, VehicleState, Vec3, Quat)
COMPILED_PHYSICS = _compiled is not None  # the extension is built and selected: one-vehicle models step in C


def python_reference():
    """Models built inside this block step in Python, the reference (as with QUADSITL_PURE_PYTHON=1)."""
    return extension_off(globals())


def _plain_number(v) -> float:
    """``v`` as a float, for the C's packed constants: only numbers the Python arithmetic treats as one."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise TypeError(f"not a plain number: {v!r}")
    return float(v)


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
        self.ops = ops
        self._c_constants = None  # the C's packed constants (below), None while it does not step this model
        self.set_disturbance(disturbance)
        mass = params.mass_kg * uncertainty.mass_factor
        ixx, iyy, izz = (i * uncertainty.inertia_factor for i in params.inertia_kg_m2)
        self._inv_mass = 1.0 / mass
        self._inv_inertia = (1.0 / ixx, 1.0 / iyy, 1.0 / izz)
        self._gyro = ((iyy - izz) / ixx, (izz - ixx) / iyy, (ixx - iyy) / izz)
        self._allocation = tuple(tuple(float(v) for v in row) for row in allocation_matrix(params))
        self._omega_min = params.rotor_speed_min_rad_s
        self._omega_max = params.rotor_speed_max_rad_s
        self._tau = params.motor_time_constant_s
        self._calm_tail = (0.0,) * 6 + self._gyro  # forcing terms without a disturbance
        self._lag_alpha = (None, 1.0)  # (dt_s, 1 - exp(-dt_s / tau)) of the last advance: dt is fixed in a flight
        self._c_constants = self._compiled_constants() if ops is SCALAR and _compiled is not None else None
        self._c_advance_for(disturbance)

    def set_disturbance(self, disturbance: Disturbance) -> None:
        """Change Eq. 30's disturbance from the next step on (a ground station may set it in flight)."""
        self.disturbance = disturbance
        self._disturbed = not disturbance.is_zero
        self._c_advance_for(disturbance)

    def _compiled_constants(self) -> bytes | None:
        """The constants ``sim._cdynamics.advance`` reads, packed in its order (K_* in sim/_cdynamics.c)."""
        try:
            values = [_plain_number(v) for row in self._allocation for v in row]
            values += [_plain_number(v) for v in (self._inv_mass, *self._inv_inertia, *self._gyro,
                                                  self.params.gravity_m_s2, self._omega_min, self._omega_max)]
        except TypeError:
            return None
        values.append(1.0 if self._tau > 0.0 else 0.0)
        return struct.pack(f"{_compiled.CONSTANTS}d", *values)

    def _c_advance_for(self, disturbance: Disturbance) -> None:
        """Whether ``advance`` runs compiled with this disturbance: only Eq. 30 itself, with plain numbers."""
        self._c_advance = self._c_disturbance = None
        if self._c_constants is None:
            return
        if self._disturbed:
            if type(disturbance) is not Disturbance:
                return
            a, b = disturbance.linear_amplitude_m_s2, disturbance.angular_amplitude_rad_s2
            try:
                values = [_plain_number(v) for v in (*a, *b, disturbance.frequency_rad_s, disturbance.phase_rad)]
            except TypeError:
                return
            self._c_disturbance = struct.pack(f"{_compiled.DISTURBANCE}d", *values)
        self._c_advance = _compiled.advance

    def _motor_lag_alpha(self, dt_s: float) -> float:
        """1 - exp(-dt_s / tau), the motor lag's step response over dt_s (1 without a lag), kept for the next call."""
        alpha = 1.0 - float(np.exp(-dt_s / self._tau)) if self._tau > 0.0 else 1.0
        self._lag_alpha = (dt_s, alpha)
        return alpha

    def initial_state(self, vehicle: VehicleState) -> SimState:
        """A vehicle placed at ``vehicle``; on the ground when at z <= 0, rotors stopped."""
        z = vehicle.position_m.z
        zero = z * 0.0
        return SimState(vehicle, (zero, zero, zero, zero), z <= 0.0)

    def wrench(self, rotor_speed_rad_s: RotorSpeeds) -> tuple:
        """Eq. 6, 7: (u1 [N], U2 [N m]) from rotor speeds."""
        w1, w2, w3, w4 = rotor_speed_rad_s
        s1, s2, s3, s4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
        (a1, b1, c1, d1), (a2, b2, c2, d2), (a3, b3, c3, d3), (a4, b4, c4, d4) = self._allocation
        return (
            a1 * s1 + b1 * s2 + c1 * s3 + d1 * s4,
            a2 * s1 + b2 * s2 + c2 * s3 + d2 * s4,
            a3 * s1 + b3 * s2 + c3 * s3 + d3 * s4,
            a4 * s1 + b4 * s2 + c4 * s3 + d4 * s4,
        )

    def step(self, state: SimState, rotor_command_rad_s: RotorSpeeds, t_s: float, dt_s: float) -> SimState:
        """Advance by ``dt_s`` with the rotor command held (zero-order hold), RK4."""
        return self.advance(state, rotor_command_rad_s, t_s, 1, dt_s)

    def advance(self, state: SimState, rotor_command_rad_s: RotorSpeeds, t_s: float, steps: int, dt_s: float) -> SimState:
        """``steps`` RK4 steps of ``dt_s`` from vehicle time ``t_s`` with the command held (one autopilot tick).

        The in-process runner and the vehicle process both advance through here, so that a
        lockstep flight over the bus gives the in-process numbers bit for bit. One vehicle runs
        compiled (``sim._cdynamics``) where it is built; the C returns None for what it leaves to
        :meth:`advance_python`, the reference.
        """
        compiled = self._c_advance
        if compiled is not None:
            last_dt, alpha = self._lag_alpha
            if dt_s != last_dt:
                alpha = self._motor_lag_alpha(dt_s)
            out = compiled(state, rotor_command_rad_s, t_s, steps, dt_s, alpha, self._c_constants, self._c_disturbance)
            if out is not None:
                return out
        return self.advance_python(state, rotor_command_rad_s, t_s, steps, dt_s)

    def advance_python(self, state: SimState, rotor_command_rad_s: RotorSpeeds, t_s: float, steps: int,
                       dt_s: float) -> SimState:
        """:meth:`advance` in Python, the reference (sim/_cdynamics.c mirrors it operation for operation).

        The state stays a flat tuple between the steps (the single-vehicle hot path).
        """
        ops = self.ops
        lo, hi, clip = self._omega_min, self._omega_max, ops.clip
        c1, c2, c3, c4 = rotor_command_rad_s
        command = n1, n2, n3, n4 = (clip(c1, lo, hi), clip(c2, lo, hi), clip(c3, lo, hi), clip(c4, lo, hi))
        lag = self._tau > 0.0
        alpha = 1.0
        if lag:  # first-order motor lag, exact when held
            last_dt, alpha = self._lag_alpha
            if dt_s != last_dt:
                alpha = self._motor_lag_alpha(dt_s)
        rotors = state.rotor_speed_rad_s
        v = state.vehicle
        y = (*v.position_m, *v.velocity_m_s, *v.attitude, *v.body_rate_rad_s)
        on_ground = state.on_ground
        inv_ixx, inv_iyy, inv_izz = self._inv_inertia
        gravity, gyro, h = self.params.gravity_m_s2, self._gyro, dt_s
        held = None
        end_t = end_delta = None  # Eq. 30 at the last step's end: the same time is this step's start
        for j in range(steps):
            if lag:
                w1, w2, w3, w4 = rotors
                rotors = (w1 + alpha * (n1 - w1), w2 + alpha * (n2 - w2), w3 + alpha * (n3 - w3), w4 + alpha * (n4 - w4))
            elif held is None:
                rotors = command
            if lag or held is None:
                u1, tx, ty, tz = self.wrench(rotors)
                held = (u1 * self._inv_mass, tx * inv_ixx, ty * inv_iyy, tz * inv_izz, gravity)
            if self._disturbed:  # Eq. 30 at the start, middle and end of the step
                t = t_s + j * dt_s
                dist = self.disturbance
                forcing0 = held + (end_delta if t == end_t else dist.accelerations(t, ops)) + gyro
                forcing1 = held + dist.accelerations(t + 0.5 * h, ops) + gyro
                end_t = t + h
                end_delta = dist.accelerations(end_t, ops)
                forcing2 = held + end_delta + gyro
            else:
                forcing0 = forcing1 = forcing2 = held + self._calm_tail
            k1 = _stage(y, _ZERO13, 0.0, forcing0)
            k2 = _stage(y, k1, 0.5 * h, forcing1)
            k3 = _stage(y, k2, 0.5 * h, forcing1)
            k4 = _stage(y, k3, h, forcing2)
            new = _rk4_sum(y, k1, k2, k3, k4, h)
            y, on_ground = self._ground(y, new, forcing0, on_ground)
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = y
        vehicle = VehicleState(Vec3(px, py, pz), Vec3(vx, vy, vz), Quat(qw, qx, qy, qz), Vec3(wx, wy, wz))
        return SimState(vehicle, rotors, on_ground)

    def _ground(self, old: tuple, new: tuple, forcing: tuple, on_ground):
        """Normalise the quaternion, then the ground plane z = 0 (flat states, before and after a step).

        A vehicle resting there stays at rest while its net vertical force points down (thrust
        below weight), its landing gear holding it level at its heading (no tip-over modelled);
        one that reaches it stops (inelastic, with friction). Skipped while every vehicle is airborne.
        """
        ops = self.ops
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = new
        inv_norm = 1.0 / ops.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw * inv_norm, qx * inv_norm, qy * inv_norm, qz * inv_norm
        ox, oy, _, _, _, _, ow, oqx, oqy, oqz, _, _, _ = old
        body_z_up = 1.0 - 2.0 * (oqx * oqx + oqy * oqy)
        # & and | work element-wise on bools and on numpy masks alike.
        resting = on_ground & (forcing[0] * body_z_up - forcing[4] + forcing[7] <= 0.0)
        touching = resting | (pz <= 0.0)
        if not ops.any(touching):
            return (px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz), touching
        sel = ops.select
        zero = 0.0 * px
        lw, lx, ly, lz = _level_at_heading(Quat(ow, oqx, oqy, oqz), ops)
        return (
            sel(resting, ox, px), sel(resting, oy, py), sel(touching, zero, pz),
            sel(touching, zero, vx), sel(touching, zero, vy), sel(touching, zero, vz),
            sel(resting, lw, qw), sel(resting, lx, qx), sel(resting, ly, qy), sel(resting, lz, qz),
            sel(touching, zero, wx), sel(touching, zero, wy), sel(touching, zero, wz),
        ), touching  # fmt: skip
