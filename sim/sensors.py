"""What the vehicle's sensors read: accelerometer (specific force), gyroscope, barometer, with seeded noise.

Pure apart from the noise generator handed in (a seeded :class:`numpy.random.Generator`, so a run
is repeatable). Body FLU, world ENU, SI. The specific force is what an accelerometer measures: the
acceleration minus gravity, in the body frame, f = R^T (a + g e3), with a the velocity change over
the step (at rest on the ground: +g along body up). The barometer reads the altitude above the
vehicle's start plane (the autopilot turns it into a pressure at its geodetic origin's altitude).
The sensors do not feed back into the dynamics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from quadrotor.rotation import rotation_from_quat
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3


@dataclass(frozen=True, kw_only=True)
class SensorNoise:
    """Standard deviations of white noise on each axis (0: exact)."""

    accel_m_s2: float = 0.02
    gyro_rad_s: float = 0.002
    baro_m: float = 0.05

    def __post_init__(self) -> None:
        for name in ("accel_m_s2", "gyro_rad_s", "baro_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"sensor noise {name} = {value!r}: must be finite and >= 0")


class SensorReading(NamedTuple):
    specific_force_m_s2: Vec3  # body FLU
    body_rate_rad_s: Vec3  # body FLU
    baro_altitude_m: float  # above the start plane (ENU z = 0)


def specific_force_flu(before: VehicleState, after: VehicleState, dt_s: float, gravity_m_s2: float) -> Vec3:
    """R^T (a + g e3) with a = (v_after - v_before) / dt, in the attitude after the step."""
    ax, ay, az = ((a - b) / dt_s for a, b in zip(after.velocity_m_s, before.velocity_m_s))
    az += gravity_m_s2
    r = rotation_from_quat(after.attitude)  # body -> world; its transpose takes world to body
    return Vec3(r.m11 * ax + r.m21 * ay + r.m31 * az, r.m12 * ax + r.m22 * ay + r.m32 * az,
                r.m13 * ax + r.m23 * ay + r.m33 * az)


class Sensors:
    def __init__(self, noise: SensorNoise, rng: np.random.Generator, gravity_m_s2: float) -> None:
        self.noise = noise
        self.rng = rng
        self.gravity_m_s2 = gravity_m_s2

    def read(self, before: VehicleState, after: VehicleState, dt_s: float) -> SensorReading:
        n = self.noise
        draw = self.rng.standard_normal(7)
        f = specific_force_flu(before, after, dt_s, self.gravity_m_s2)
        w = after.body_rate_rad_s
        return SensorReading(Vec3(*(f[i] + n.accel_m_s2 * draw[i] for i in range(3))),
                             Vec3(*(w[i] + n.gyro_rad_s * draw[3 + i] for i in range(3))),
                             after.position_m[2] + n.baro_m * draw[6])
