"""What the world does to the vehicle: the harmonic disturbance of Eq. 30 and the parameter error.

Eq. 11 and 12 add Delta_1(t) to the linear and Delta_2(t) to the angular acceleration; Eq. 30
makes both harmonic. The evaluation lives here, in the vocabulary both processes share, and
nowhere else: the vehicle integrates it (``sim.dynamics``), the in-process runner records it,
and the autopilot, which forwards SIM_DIST_AMP / SIM_DIST_FREQ to the vehicle, can log exactly
what the vehicle applies by building the same :func:`uniform_disturbance` and calling
:meth:`Disturbance.linear`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadrotor.backend import SCALAR, Backend
from quadrotor.vec import ZERO3, Vec3, along_diagonal

# The paper gives no frequency for Eq. 30; 1 rad/s is docs/paper.md's choice ("Resolving the equations").
DEFAULT_FREQUENCY_RAD_S = 1.0


@dataclass(frozen=True)
class Disturbance:
    """Eq. 30: Delta(t) = A sin(w t + phase), added to the linear (Eq. 11) and angular (Eq. 12) accelerations.

    Fields are floats for one vehicle or (N,) arrays for N vehicles. The phase is not in the
    paper (it is 0 there); a Monte Carlo study draws it.
    """

    linear_amplitude_m_s2: Vec3 = ZERO3  # A of Delta_1, world frame (ENU)
    angular_amplitude_rad_s2: Vec3 = ZERO3  # A of Delta_2, body frame (FLU)
    frequency_rad_s: float = DEFAULT_FREQUENCY_RAD_S
    phase_rad: float = 0.0

    def accelerations(self, t_s, ops: Backend = SCALAR) -> tuple:
        """(Delta_1, Delta_2) at vehicle time ``t_s`` [s] as six components: linear x, y, z [m/s^2],
        then angular x, y, z [rad/s^2]. Eq. 30, the one place it is evaluated."""
        s = ops.sin(self.frequency_rad_s * t_s + self.phase_rad)
        a, b = self.linear_amplitude_m_s2, self.angular_amplitude_rad_s2
        return (a.x * s, a.y * s, a.z * s, b.x * s, b.y * s, b.z * s)

    def linear(self, t_s, ops: Backend = SCALAR) -> Vec3:
        """Delta_1(t) [m/s^2], world frame."""
        return Vec3(*self.accelerations(t_s, ops)[:3])

    def angular(self, t_s, ops: Backend = SCALAR) -> Vec3:
        """Delta_2(t) [rad/s^2], body frame."""
        return Vec3(*self.accelerations(t_s, ops)[3:])

    @property
    def is_zero(self) -> bool:
        return not any(np.any(np.asarray(v) != 0.0) for v in (*self.linear_amplitude_m_s2, *self.angular_amplitude_rad_s2))


@dataclass(frozen=True)
class Uncertainty:
    """How far the true vehicle is from the model the controller assumes (factors, 1 = exact)."""

    mass_factor: float = 1.0
    inertia_factor: float = 1.0


NO_DISTURBANCE = Disturbance()
EXACT_MODEL = Uncertainty()


def uniform_disturbance(amplitude, frequency_rad_s=DEFAULT_FREQUENCY_RAD_S, phase_rad=0.0) -> Disturbance:
    """|A| = ``amplitude`` [m/s^2 on Delta_1, rad/s^2 on Delta_2] along (1, 1, 1)/sqrt(3), the same on both:
    the shape of the paper's case (ii) ("|Delta| <= 3, affecting all states") and of the autopilot's
    SIM_DIST_AMP / SIM_DIST_FREQ."""
    axes = along_diagonal(amplitude)
    return Disturbance(axes, axes, frequency_rad_s, phase_rad)
