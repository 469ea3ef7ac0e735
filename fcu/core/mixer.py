"""The mixer (Eq. 7): wrench to rotor speeds, limited to the rotor range, with the clip reported."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from fcu.core.controllers.base import Wrench
from quadrotor.backend import SCALAR, Backend
from quadrotor.params import VehicleParams, allocation_matrix


class RotorCommand(NamedTuple):
    speed_rad_s: tuple  # Omega_1..4 sent to the motors, inside [min, max]
    requested_rad_s: tuple  # what Eq. 7 asked for, sign(Omega^2) sqrt(|Omega^2|): may leave the range
    saturated: Any  # True where any rotor was clipped


class Mixer:
    """Omega^2 = M7^-1 [u1; U2] (Eq. 7), then each Omega^2 clipped to [Omega_min^2, Omega_max^2]."""

    def __init__(self, vehicle: VehicleParams, ops: Backend = SCALAR) -> None:
        self.ops = ops
        self._inverse = tuple(tuple(float(v) for v in row) for row in np.linalg.inv(allocation_matrix(vehicle)))
        self._sq_min = vehicle.rotor_speed_min_rad_s**2
        self._sq_max = vehicle.rotor_speed_max_rad_s**2

    def mix(self, wrench: Wrench) -> RotorCommand:
        ops = self.ops
        u1 = wrench.thrust_n
        tx, ty, tz = wrench.torque_nm
        lo, hi = self._sq_min, self._sq_max
        (a1, b1, c1, d1), (a2, b2, c2, d2), (a3, b3, c3, d3), (a4, b4, c4, d4) = self._inverse
        s1 = a1 * u1 + b1 * tx + c1 * ty + d1 * tz
        s2 = a2 * u1 + b2 * tx + c2 * ty + d2 * tz
        s3 = a3 * u1 + b3 * tx + c3 * ty + d3 * tz
        s4 = a4 * u1 + b4 * tx + c4 * ty + d4 * tz
        sqrt, clip = ops.sqrt, ops.clip
        k1, k2, k3, k4 = clip(s1, lo, hi), clip(s2, lo, hi), clip(s3, lo, hi), clip(s4, lo, hi)
        signed_sqrt = ops.signed_sqrt  # the speed Eq. 7 asks for: negative where it asks for negative thrust
        requested = (signed_sqrt(s1), signed_sqrt(s2), signed_sqrt(s3), signed_sqrt(s4))
        either = ops.logical_or
        saturated = either(either(s1 != k1, s2 != k2), either(s3 != k3, s4 != k4))
        return RotorCommand((sqrt(k1), sqrt(k2), sqrt(k3), sqrt(k4)), requested, saturated)

