"""Typed gains of the four controllers, and the shipped defaults (``default_gains.toml``).

Fields are floats, or (N,) arrays when a tuner flies a population at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from quadrotor import config
from quadrotor.config import spec


@dataclass(frozen=True, kw_only=True)
class PidGains:
    """Near-hover position PID (per unit mass) and attitude PD on Z-X-Y angles (per unit inertia)."""

    kp_xy: float = spec(low=0.0, high=300.0, unit="1/s^2")
    kd_xy: float = spec(low=0.0, high=100.0, unit="1/s")
    ki_xy: float = spec(0.0, low=0.0, high=50.0, unit="1/s^3")
    kp_z: float = spec(low=0.0, high=300.0, unit="1/s^2")
    kd_z: float = spec(low=0.0, high=100.0, unit="1/s")
    ki_z: float = spec(0.0, low=0.0, high=50.0, unit="1/s^3")
    kp_attitude: float = spec(low=0.0, high=30000.0, unit="1/s^2")
    kd_attitude: float = spec(low=0.0, high=500.0, unit="1/s")
    kp_yaw: float = spec(low=0.0, high=30000.0, unit="1/s^2")
    kd_yaw: float = spec(low=0.0, high=500.0, unit="1/s")
    integral_limit_m_s: float = spec(2.0, low=0.0, high=100.0, unit="m s (per-axis integral clamp)")
    max_tilt_rad: float = spec(0.8, low=0.05, high=1.5, unit="rad (roll/pitch command clamp)")


@dataclass(frozen=True, kw_only=True)
class GeometricGains:
    """Lee et al. (2010), gains normalised by mass and inertia (deviation: Lee's are raw)."""

    k_position: float = spec(low=0.0, high=200.0, unit="1/s^2")
    k_velocity: float = spec(low=0.0, high=100.0, unit="1/s")
    k_rotation: float = spec(low=0.0, high=20000.0, unit="1/s^2")
    k_angular_velocity: float = spec(low=0.0, high=500.0, unit="1/s")


@dataclass(frozen=True, kw_only=True)
class SlidingModeGains:
    """Surfaces S = e_dot + C e (Eq. 13), exponential reaching law K S, switching gain eta, and
    the disturbance bound F = gamma_1 the law assumes (Eq. 17, docs/paper.md: Delta_U = -Delta_L = F).

    The hybrid also needs C > K: the boundary layer of Eq. 19 then settles at (F + eta)/(C - K).
    """

    c_position: float = spec(low=0.01, high=50.0, unit="1/s")
    k_position: float = spec(low=0.0, high=50.0, unit="1/s")
    eta_position: float = spec(low=0.0, high=100.0, unit="m/s^2")
    bound_position: float = spec(low=0.0, high=100.0, unit="m/s^2 (F_P)")
    c_attitude: float = spec(low=0.01, high=500.0, unit="1/s")
    k_attitude: float = spec(low=0.0, high=500.0, unit="1/s")
    eta_attitude: float = spec(low=0.0, high=1000.0, unit="rad/s^2")
    bound_attitude: float = spec(low=0.0, high=1000.0, unit="rad/s^2 (F_R)")


GAIN_TYPES = {"pid": PidGains, "geometric": GeometricGains, "smc": SlidingModeGains, "hybrid": SlidingModeGains}
DEFAULT_GAINS_FILE = "default_gains.toml"


def load_gains(name: str, path: str | Path | None = None):
    """Gains of controller ``name`` from table [name] of a TOML file (the shipped defaults when None)."""
    cls = GAIN_TYPES[name]
    if path is None:
        with resources.as_file(resources.files("fcu.core.controllers") / DEFAULT_GAINS_FILE) as p:
            return config.load(cls, p, table=name)
    return config.load(cls, path, table=name)

