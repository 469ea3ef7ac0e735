"""The tilt limit (PX4's MPC_TILTMAX_AIR), applied to the thrust vector before the desired attitude is formed.

PX4's position controller (``PositionControl::_accelerationControl``) turns its acceleration demand into
a thrust direction, limits that direction's angle from vertical (``ControlMath::limitTilt``), keeps the
vertical demand (the collective is divided by the cosine of the limited tilt) and keeps at least the
minimum collective thrust (MPC_THR_MIN). :func:`limit_tilt` does the same to a controller's thrust
vector h (Eq. 22 for SMC and the hybrid, Lee's f b3 for the geometric controller): the vertical part is
kept (at least ``min_thrust_n cos(max_tilt)``), the horizontal part is scaled down, direction kept, until
the tilt is ``max_tilt_rad`` at most. Altitude has priority over the horizontal correction, as in PX4.

The near-hover PID forms no thrust vector: its roll and pitch are the small-angle inversion
``(phi, theta) = R(psi) a_xy / g``; :func:`limit_horizontal_acceleration` scales a_xy so that
``sqrt(phi^2 + theta^2) <= max_tilt``, which bounds the tilt acos(cos phi cos theta) of its desired
attitude by the same angle (a right spherical triangle's hypotenuse is shorter than the plane one's).

Off by default in every controller (the paper's laws, as the in-process comparison flies them); whoever
builds a controller for flight over MAVLink sets it (:meth:`Controller.set_tilt_limit`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadrotor.backend import Backend
from quadrotor.vec import Vec3

MIN_TILT_DEG, MAX_TILT_DEG = 20.0, 89.0  # MPC_TILTMAX_AIR's range in PX4


@dataclass(frozen=True)
class TiltLimit:
    """At most ``max_tilt_rad`` between the thrust and the vertical, and at least ``min_thrust_n`` of it."""

    max_tilt_rad: float
    min_thrust_n: float

    def __post_init__(self) -> None:
        if not (math.radians(MIN_TILT_DEG) - 1e-9 <= self.max_tilt_rad <= math.radians(MAX_TILT_DEG) + 1e-9):
            raise ValueError(f"max_tilt_rad must be within [{MIN_TILT_DEG:g}, {MAX_TILT_DEG:g}] deg "
                             f"(MPC_TILTMAX_AIR), got {math.degrees(self.max_tilt_rad):.3g} deg")
        if not (math.isfinite(self.min_thrust_n) and self.min_thrust_n > 0.0):
            raise ValueError(f"min_thrust_n must be positive (MPC_THR_MIN), got {self.min_thrust_n!r}")

    @property
    def tan_max(self) -> float:
        return math.tan(self.max_tilt_rad)

    @property
    def min_vertical_n(self) -> float:
        return self.min_thrust_n * math.cos(self.max_tilt_rad)

    @classmethod
    def from_parameters(cls, params, max_thrust_n: float) -> TiltLimit:
        """MPC_TILTMAX_AIR [deg] and MPC_THR_MIN (share of ``max_thrust_n``) from a parameter table."""
        return cls(math.radians(params.get("MPC_TILTMAX_AIR")), params.get("MPC_THR_MIN") * max_thrust_n)


def limit_tilt(thrust_vector_n: Vec3, limit: TiltLimit, ops: Backend) -> Vec3:
    """The thrust vector with its tilt at most ``limit.max_tilt_rad`` (module docstring); floats or arrays."""
    h = thrust_vector_n
    vertical = ops.maximum(h.z, limit.min_vertical_n)
    horizontal = ops.sqrt(h.x * h.x + h.y * h.y)
    allowed = vertical * limit.tan_max
    over = horizontal > allowed
    scale = ops.select(over, allowed / ops.maximum(horizontal, 1e-300), 1.0)
    return Vec3(h.x * scale, h.y * scale, vertical)


def limit_horizontal_acceleration(ax, ay, gravity_m_s2: float, limit: TiltLimit, ops: Backend) -> tuple:
    """(ax, ay) scaled so the PID's small-angle roll and pitch ``|a_xy| / g`` stay within the tilt limit."""
    size = ops.sqrt(ax * ax + ay * ay)
    allowed = gravity_m_s2 * limit.max_tilt_rad
    scale = ops.select(size > allowed, allowed / ops.maximum(size, 1e-300), 1.0)
    return ax * scale, ay * scale
