"""Attitude and rate setpoints into the attitude loop, and ALTCTL's vertical-only position law.

The position loop usually forms the attitude loop's :class:`~fcu.core.controllers.base.AttitudeTarget`
(thrust vector, desired attitude and body rates). Offboard attitude setpoints (SET_ATTITUDE_TARGET) and
STABILIZED give the attitude and the collective thrust directly; ALTCTL gives the attitude from the
sticks and leaves the collective to an altitude law. These are the pieces that turn them into an
AttitudeTarget the paper's attitude laws track (:meth:`fcu.core.loop.ControlLoop.tick_attitude` flies it):

- :class:`AttitudeSetpointTracker`: an :class:`~fcu.core.setpoints.AttitudeSetpoint` to a target. With an
  attitude, that attitude and its body-rate feed-forward; with body rates alone, a desired attitude
  integrated from them (q_d <- q_d (x) exp(omega dt / 2), from the vehicle's attitude at entry), so the
  attitude laws track the rates as a moving attitude with its rate as feed-forward. The collective is
  the normalised thrust times the maximum collective thrust, as PX4 maps it
  (:func:`~fcu.core.setpoints.collective_thrust_n`).
- :func:`altitude_hold_target`: the controller's own position law on the vertical axis alone (the
  horizontal errors removed: the reference is put where the vehicle is), its vertical thrust kept and
  divided by the cosine of the stick attitude's tilt (as PX4's ALTCTL does), along that attitude.

Pure: time steps are arguments, no clock.
"""

from __future__ import annotations

import math

from fcu.core.controllers.base import AttitudeTarget, Controller
from fcu.core.setpoints import AttitudeSetpoint, collective_thrust_n
from fcu.core.trajectory import TrajectorySample
from quadrotor.rotation import Quat, euler_zxy_from_rotation, quat_from_rotation, rotation_from_quat
from quadrotor.state import VehicleState
from quadrotor.vec import ZERO3, Mat3, Vec3

# Below this cosine of the tilt (89 deg) the collective is no longer divided by it: no thrust can hold
# the altitude there.
_MIN_TILT_COSINE = math.cos(math.radians(89.0))


def attitude_target(controller: Controller, attitude: Mat3, body_rate_rad_s: Vec3, collective_n: float,
                    body_acceleration_rad_s2: Vec3 = ZERO3, valid=True) -> AttitudeTarget:
    """The target that makes ``controller``'s attitude law fly ``attitude`` (body to world) with the given
    body rates [rad/s, desired body frame] and ``collective_n`` along its body z axis."""
    return AttitudeTarget(controller.thrust_vector_for(collective_n, attitude), attitude,
                          euler_zxy_from_rotation(attitude, controller.ops), body_rate_rad_s, body_acceleration_rad_s2,
                          valid)


def world_yaw_rate_in_body(attitude: Mat3, yaw_rate_rad_s: float) -> Vec3:
    """A turn at ``yaw_rate_rad_s`` about the world vertical, in the body frame of ``attitude``: R^T e3 psi_dot."""
    return Vec3(attitude.m31 * yaw_rate_rad_s, attitude.m32 * yaw_rate_rad_s, attitude.m33 * yaw_rate_rad_s)


def rotate_by(attitude: Quat, rotation_vector_rad: Vec3) -> Quat:
    """q (x) exp(r / 2): ``attitude`` turned by the rotation vector ``r`` (axis times angle) about its own
    body axes; normalised, w >= 0."""
    rx, ry, rz = rotation_vector_rad
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return attitude
    s = math.sin(0.5 * angle) / angle
    dw, dx, dy, dz = math.cos(0.5 * angle), rx * s, ry * s, rz * s
    w, x, y, z = attitude
    q = (w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
         w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw)
    n = math.sqrt(sum(c * c for c in q))
    sign = -1.0 if q[0] < 0.0 else 1.0
    return Quat(*(sign * c / n for c in q))


def integrate_attitude(attitude: Quat, body_rate_rad_s: Vec3, dt_s: float) -> Quat:
    """The attitude after turning at constant body rates for ``dt_s`` (exact): q (x) exp(omega dt / 2)."""
    return rotate_by(attitude, Vec3(body_rate_rad_s[0] * dt_s, body_rate_rad_s[1] * dt_s, body_rate_rad_s[2] * dt_s))


class AttitudeSetpointTracker:
    """Attitude setpoints (offboard SET_ATTITUDE_TARGET, STABILIZED) to attitude targets (module docstring)."""

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self.max_thrust_n = controller.vehicle.max_thrust_n
        self.desired: Quat | None = None

    def reset(self, state: VehicleState) -> None:
        """On entry: rates alone turn the desired attitude from where the vehicle is."""
        self.desired = quat_from_rotation(rotation_from_quat(state.attitude))

    def target(self, setpoint: AttitudeSetpoint, dt_s: float) -> AttitudeTarget:
        """The target for ``setpoint`` (checked: :func:`fcu.core.setpoints.check_attitude_setpoint`), ``dt_s``
        after the last one (the rates of a rates-only setpoint are integrated over it)."""
        if setpoint.attitude is not None:
            self.desired = setpoint.attitude
            rates = setpoint.body_rate_rad_s if setpoint.body_rate_rad_s is not None else ZERO3
        else:
            if self.desired is None:
                raise RuntimeError("AttitudeSetpointTracker.reset(state) first: body rates turn the vehicle's attitude")
            rates = setpoint.body_rate_rad_s
            self.desired = integrate_attitude(self.desired, rates, dt_s)
        collective = collective_thrust_n(setpoint.thrust_normalised, self.max_thrust_n)
        return attitude_target(self.controller, rotation_from_quat(self.desired), rates, collective)


def altitude_hold_target(controller: Controller, state: VehicleState, vertical: TrajectorySample, attitude: Quat,
                         yaw_rate_rad_s: float, dt_s: float) -> AttitudeTarget:
    """ALTCTL's target (module docstring): ``vertical``'s z terms (position, velocity, acceleration, jerk,
    snap) flown by ``controller``'s position law, ``attitude`` (from the sticks) and its turn at
    ``yaw_rate_rad_s`` about the vertical. Call it at the position rate (``dt_s`` its period)."""
    p, v = state.position_m, state.velocity_m_s
    r = rotation_from_quat(attitude)
    yaw = euler_zxy_from_rotation(r).yaw
    reference = TrajectorySample(
        Vec3(p.x, p.y, vertical.position.z), Vec3(v.x, v.y, vertical.velocity.z), Vec3(0.0, 0.0, vertical.acceleration.z),
        Vec3(0.0, 0.0, vertical.jerk.z), Vec3(0.0, 0.0, vertical.snap.z), yaw, yaw_rate_rad_s, 0.0)
    law = controller.position_update(state, reference, dt_s)
    collective = law.thrust_vector_n.z / max(r.m33, _MIN_TILT_COSINE)
    return attitude_target(controller, r, world_yaw_rate_in_body(r, yaw_rate_rad_s), collective, valid=law.valid)
