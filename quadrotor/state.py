"""The vehicle's kinematic state, as the vehicle integrates it and the autopilot receives it."""

from __future__ import annotations

from typing import NamedTuple

from quadrotor.rotation import QUAT_IDENTITY, Quat
from quadrotor.vec import ZERO3, Vec3


class VehicleState(NamedTuple):
    """Position and velocity in the world frame (ENU), attitude body (FLU) to world, body rates."""

    position_m: Vec3
    velocity_m_s: Vec3
    attitude: Quat
    body_rate_rad_s: Vec3



def at_rest(position_m: Vec3, attitude: Quat = QUAT_IDENTITY) -> VehicleState:
    return VehicleState(Vec3(*position_m), ZERO3, attitude, ZERO3)
