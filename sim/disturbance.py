"""Disturbances and parameter uncertainty (Eq. 11, 12, 30)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadrotor.backend import SCALAR, Backend
from quadrotor.vec import ZERO3, Vec3, along_diagonal


@dataclass(frozen=True)
class Disturbance:
    """Eq. 30: Delta(t) = A sin(w t + phase), added to the linear (Eq. 11) and angular (Eq. 12) accelerations.

    Fields are floats for one vehicle or (N,) arrays for N vehicles. The paper gives no
    frequency; 1 rad/s is docs/paper.md's choice.
    """

    linear_amplitude_m_s2: Vec3 = ZERO3  # Delta_1, world frame
    angular_amplitude_rad_s2: Vec3 = ZERO3  # Delta_2, body frame
    frequency_rad_s: float = 1.0
    phase_rad: float = 0.0

    def linear(self, t_s, ops: Backend = SCALAR) -> Vec3:
        """Delta_1(t) [m/s^2], world frame."""
        return Vec3(*self.accelerations(t_s, ops)[:3])

    def angular(self, t_s, ops: Backend = SCALAR) -> Vec3:
        """Delta_2(t) [rad/s^2], body frame."""
        return Vec3(*self.accelerations(t_s, ops)[3:])

    def accelerations(self, t_s, ops: Backend = SCALAR) -> tuple:
        """(Delta_1, Delta_2) at ``t_s`` as six components: linear x, y, z then angular x, y, z."""
        s = ops.sin(self.frequency_rad_s * t_s + self.phase_rad)
        a, b = self.linear_amplitude_m_s2, self.angular_amplitude_rad_s2
        return (a.x * s, a.y * s, a.z * s, b.x * s, b.y * s, b.z * s)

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


def uniform_disturbance(magnitude: float, frequency_rad_s: float = 1.0, phase_rad: float = 0.0) -> Disturbance:
    """|A| = ``magnitude`` along (1, 1, 1)/sqrt(3) on every state: the paper's case (ii), |Delta| <= 3."""
    axes = along_diagonal(magnitude)
    return Disturbance(axes, axes, frequency_rad_s, phase_rad)


@dataclass(frozen=True)
class DisturbanceDraws:
    """N random vehicles for a Monte Carlo study."""

    disturbance: Disturbance  # fields are (N,) arrays
    uncertainty: Uncertainty  # fields are (N,) arrays


def draw_disturbances(
    rng: np.random.Generator,
    count: int,
    magnitude: float = 3.0,
    frequency_range_rad_s: tuple[float, float] = (0.5, 2.0),
    parameter_error: float = 0.1,
) -> DisturbanceDraws:
    """Random direction (uniform on the sphere, separately for Delta_1 and Delta_2), frequency,
    phase, and mass and inertia factors uniform in [1 - parameter_error, 1 + parameter_error]."""

    def directions() -> np.ndarray:
        v = rng.normal(size=(count, 3))
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    lin = magnitude * directions()
    ang = magnitude * directions()
    disturbance = Disturbance(
        Vec3(*lin.T),
        Vec3(*ang.T),
        rng.uniform(*frequency_range_rad_s, size=count),
        rng.uniform(0.0, 2.0 * math.pi, size=count),
    )
    uncertainty = Uncertainty(
        rng.uniform(1.0 - parameter_error, 1.0 + parameter_error, size=count),
        rng.uniform(1.0 - parameter_error, 1.0 + parameter_error, size=count),
    )
    return DisturbanceDraws(disturbance, uncertainty)
