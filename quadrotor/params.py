"""Vehicle parameters (docs/paper.md, "Vehicle (Table 1 reconstruction)") and the rotor geometry of Eq. 5-7."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from quadrotor import config
from quadrotor.config import spec

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


@dataclass(frozen=True, kw_only=True)
class VehicleParams:
    """Rigid body, rotors and limits. SI units; rotor speeds in rad/s."""

    mass_kg: float = spec(low=0.01, high=100.0, unit="kg")
    inertia_kg_m2: tuple[float, float, float] = spec(low=1e-7, high=100.0, length=3, unit="kg m^2 (Ixx, Iyy, Izz)")
    arm_length_m: float = spec(low=0.01, high=5.0, unit="m (centre to rotor)")
    thrust_coefficient: float = spec(low=1e-10, high=1e-2, unit="N/(rad/s)^2 (k_f)")
    torque_coefficient: float = spec(low=1e-12, high=1e-3, unit="N m/(rad/s)^2 (k_m)")
    rotor_speed_max_rad_s: float = spec(low=1.0, high=1e5, unit="rad/s")
    rotor_speed_min_rad_s: float = spec(0.0, low=0.0, high=1e5, unit="rad/s")
    configuration: str = spec("plus", choices=("plus", "cross"))
    motor_time_constant_s: float = spec(0.0, low=0.0, high=1.0, unit="s (0: no motor lag)")
    gravity_m_s2: float = spec(9.81, low=0.0, high=30.0, unit="m/s^2")

    def __post_init__(self) -> None:
        if self.rotor_speed_min_rad_s >= self.rotor_speed_max_rad_s:
            raise ValueError("rotor_speed_min_rad_s must be below rotor_speed_max_rad_s")

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        return math.sqrt(self.weight_n / (4.0 * self.thrust_coefficient))

    @property
    def max_thrust_n(self) -> float:
        return 4.0 * self.thrust_coefficient * self.rotor_speed_max_rad_s**2

    @property
    def max_thrust_to_weight(self) -> float:
        return self.max_thrust_n / self.weight_n

    def with_uncertainty(self, mass_factor: float, inertia_factor: float) -> VehicleParams:
        """The true vehicle when the controller's model is off by these factors."""
        return dataclasses.replace(
            self,
            mass_kg=self.mass_kg * mass_factor,
            inertia_kg_m2=tuple(i * inertia_factor for i in self.inertia_kg_m2),
        )


DEFAULT_VEHICLE_FILE = "paper_vehicle.toml"


def load_vehicle(path: str | Path | None = None) -> VehicleParams:
    """The vehicle from a TOML file; the paper's (shipped) vehicle when ``path`` is None."""
    if path is None:
        with resources.as_file(resources.files("quadrotor") / DEFAULT_VEHICLE_FILE) as p:
            return config.load(VehicleParams, p)
    return config.load(VehicleParams, path)


def allocation_matrix(p: VehicleParams) -> np.ndarray:
    """Eq. 7: [u1, U2x, U2y, U2z] = M @ Omega^2, plus (c = 0) or cross (c = 1) configuration.

    Rotors 1 and 3 lie on the body x axis (plus) and turn clockwise seen from above, so their
    drag torque is +k_m Omega^2 about body z (Eq. 5). For cross, Eq. 5 with c = 1 sums both
    neighbours' lever arms; the arm projected on the body axes is l / sqrt(2) (docs/paper.md).
    """
    kf, km = p.thrust_coefficient, p.torque_coefficient
    if p.configuration == "plus":
        c, arm = 0.0, p.arm_length_m
    else:
        c, arm = 1.0, p.arm_length_m / math.sqrt(2.0)
    kl = kf * arm
    return np.array(
        [
            [kf, kf, kf, kf],
            [c * kl, kl, -c * kl, -kl],
            [-kl, c * kl, kl, -c * kl],
            [km, -km, km, -km],
        ]
    )
