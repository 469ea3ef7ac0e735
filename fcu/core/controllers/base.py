"""What every controller takes and returns, and the guard that keeps non-finite values out.

A controller has two loops (PX4's split): ``position_update`` at the position rate turns the
trajectory sample into an :class:`AttitudeTarget` (thrust vector, desired attitude and body
rates), held until the next update; ``attitude_update`` at the attitude rate turns it into a
:class:`Wrench` for the mixer. All values are floats (one vehicle) or (N,) arrays (N vehicles,
``ops=BATCH``); gains may be arrays too (a population in the tuner).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any, NamedTuple

from fcu.core.controllers.tilt_limit import TiltLimit, limit_tilt
from fcu.core.trajectory import TrajectorySample
from quadrotor.backend import SCALAR, Backend
from quadrotor.params import VehicleParams
from quadrotor.rotation import EulerZXY, rotation_from_quat
from quadrotor.state import VehicleState
from quadrotor.vec import IDENTITY3, ZERO3, Mat3, Vec3, column3


class AttitudeTarget(NamedTuple):
    """Position-loop output, world frame unless said otherwise."""

    thrust_vector_n: Vec3  # h_vec (Eq. 22); u1 is its projection on the current body z (Eq. 23)
    attitude: Mat3  # R_des, body to world (Eq. 25)
    euler_zxy: EulerZXY  # R_des as the paper's angles [rad]
    body_rate_rad_s: Vec3  # omega_des, in the desired body frame
    body_acceleration_rad_s2: Vec3  # omega_dot_des, in the desired body frame
    valid: Any  # False (or a per-vehicle mask) where the safe target replaced the law's


class Wrench(NamedTuple):
    """Attitude-loop output: collective thrust u1 [N] along body z and torques U2 [N m] (body)."""

    thrust_n: Any
    torque_nm: Vec3
    valid: Any


class SlidingDiagnostics(NamedTuple):
    """Sliding surfaces S and boundary layers phi (Eq. 13, 19) for logs; phi is inf without a layer."""

    position_surface: Vec3
    position_layer: Vec3
    attitude_surface: Vec3
    attitude_layer: Vec3


# Fraction of the weight commanded when the state cannot be trusted: a slow, level descent
# (the attitude loop still levels the vehicle if only the position is bad; on the ground it stays).
SAFE_THRUST_FRACTION = 0.9


def _finite_state(ops: Backend, state: VehicleState, *more) -> Any:
    p, v, q, w = state
    return ops.all_finite(*p, *v, *q, *w, *more)


class Controller(abc.ABC):
    """Template for the four laws: subclasses write ``_position_law`` and ``_attitude_law``."""

    name: str = ""
    tilt_limit: TiltLimit | None = None  # off: the paper's laws (set for flight over MAVLink, tilt_limit.py)

    def __init__(self, vehicle: VehicleParams, gains: Any, ops: Backend = SCALAR) -> None:
        self.vehicle = vehicle  # the controller's model of the vehicle (nominal parameters)
        self._check_gains(gains)
        self._gains = gains
        self.ops = ops
        self.mass_kg = vehicle.mass_kg
        self.inertia = Vec3(*vehicle.inertia_kg_m2)
        self.gravity = vehicle.gravity_m_s2
        self.faults = 0  # updates where the safe output replaced the law's (vehicles x updates)
        self.reset()

    @property
    def gains(self) -> Any:
        """The gains in force; changed only through :meth:`set_gains` (read-only here)."""
        return self._gains

    def set_gains(self, gains: Any) -> None:
        """New gains, e.g. a PARAM_SET in flight: every value derived from them is rebuilt at once, the state
        of the flight (integrators, boundary-layer widths) is kept. ValueError (old gains kept) if unusable."""
        self._check_gains(gains)
        self._gains = gains
        self._derive_from_gains()

    def _check_gains(self, gains: Any) -> None:
        """Raise ValueError for gains the law cannot fly (subclasses with constraints)."""

    def _derive_from_gains(self) -> None:
        """Rebuild what is computed from the gains (subclasses that keep such values)."""

    def reset(self) -> None:
        """Forget integrators and boundary layers (before a new flight)."""

    def diagnostics(self) -> SlidingDiagnostics | None:
        return None

    def set_tilt_limit(self, limit: TiltLimit | None) -> None:
        """Limit the thrust vector's tilt before the desired attitude is formed (PX4's MPC_TILTMAX_AIR), or
        not (None, the paper's laws)."""
        self.tilt_limit = limit

    def _limited_thrust(self, thrust_vector_n: Vec3) -> Vec3:
        """The law's thrust vector h under the tilt limit, if one is set (:mod:`.tilt_limit`)."""
        if self.tilt_limit is None:
            return thrust_vector_n
        return limit_tilt(thrust_vector_n, self.tilt_limit, self.ops)

    def thrust_vector_for(self, collective_n, attitude: Mat3) -> Vec3:
        """The AttitudeTarget thrust vector that makes this controller's attitude law command ``collective_n``
        along the body z axis of ``attitude`` (attitude and rate setpoints): h = u1 R_des e3, whose
        projection on the body z axis is u1 (Eq. 23) once the attitude is tracked."""
        b3 = column3(attitude)
        return Vec3(collective_n * b3.x, collective_n * b3.y, collective_n * b3.z)

    # -- the laws ---------------------------------------------------------------------------
    @abc.abstractmethod
    def _position_law(self, state: VehicleState, rotation: Mat3, ref: TrajectorySample, dt_s: float) -> AttitudeTarget:
        ...

    @abc.abstractmethod
    def _attitude_law(self, state: VehicleState, rotation: Mat3, target: AttitudeTarget, dt_s: float) -> Wrench:
        ...

    # -- guarded entry points ---------------------------------------------------------------
    def position_update(self, state: VehicleState, ref: TrajectorySample, dt_s: float) -> AttitudeTarget:
        ops = self.ops
        ok = _finite_state(ops, state, *ref.position, *ref.velocity, *ref.acceleration, *ref.jerk, *ref.snap,
                           ref.yaw_rad, ref.yaw_rate_rad_s, ref.yaw_acceleration_rad_s2)
        if ops is SCALAR and not ok:
            self.faults += 1
            return self.safe_target()
        target = self._position_law(state, rotation_from_quat(state.attitude), ref, dt_s)
        ok = ops.logical_and(ok, ops.all_finite(*target.thrust_vector_n, *target.attitude,
                                                *target.body_rate_rad_s, *target.body_acceleration_rad_s2))
        return self._keep_valid(ok, target, self.safe_target)

    def attitude_update(self, state: VehicleState, target: AttitudeTarget, dt_s: float) -> Wrench:
        ops = self.ops
        ok = _finite_state(ops, state)
        if ops is SCALAR and not ok:
            self.faults += 1
            return self.safe_wrench()
        wrench = self._attitude_law(state, rotation_from_quat(state.attitude), target, dt_s)
        ok = ops.logical_and(ok, ops.all_finite(wrench.thrust_n, *wrench.torque_nm))
        valid = ops.logical_and(ok, target.valid)  # a safe target makes the wrench count as safe too
        if valid is not wrench.valid:
            wrench = Wrench(wrench.thrust_n, wrench.torque_nm, valid)
        return self._keep_valid(ok, wrench, self.safe_wrench)

    def safe_target(self) -> AttitudeTarget:
        """Level attitude (yaw 0), SAFE_THRUST_FRACTION of the weight, no rates."""
        thrust = SAFE_THRUST_FRACTION * self.mass_kg * self.gravity
        return AttitudeTarget(Vec3(0.0, 0.0, thrust), IDENTITY3, EulerZXY(0.0, 0.0, 0.0), ZERO3, ZERO3, False)

    def safe_wrench(self) -> Wrench:
        """Equal rotors at SAFE_THRUST_FRACTION of the weight."""
        return Wrench(SAFE_THRUST_FRACTION * self.mass_kg * self.gravity, ZERO3, False)

    def _keep_valid(self, ok: Any, output: NamedTuple, safe: Callable[[], NamedTuple]) -> Any:
        """``output`` where ``ok``, else the safe output (made only when needed), counting faults."""
        ops = self.ops
        if ops is SCALAR:
            if ok:
                return output
            self.faults += 1
            return safe()
        if bool(ok.all()):
            return output
        self.faults += int((~ok).sum())
        return _select_tree(ops, ok, output, safe())


def _select_tree(ops: Backend, ok: Any, a: Any, b: Any) -> Any:
    """Per-vehicle choice between two NamedTuples of (nested) components."""
    if isinstance(a, tuple):
        return type(a)(*(_select_tree(ops, ok, x, y) for x, y in zip(a, b)))
    return ops.select(ok, a, b)

