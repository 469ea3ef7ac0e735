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
        squares = [a * u1 + b * tx + c * ty + d * tz for a, b, c, d in self._inverse]
        sqrt, fabs, sign, clip = ops.sqrt, ops.fabs, ops.sign, ops.clip
        requested = tuple(sign(w2) * sqrt(fabs(w2)) for w2 in squares)
        clipped = tuple(clip(w2, lo, hi) for w2 in squares)
        saturated = ops.logical_or(
            ops.logical_or(squares[0] != clipped[0], squares[1] != clipped[1]),
            ops.logical_or(squares[2] != clipped[2], squares[3] != clipped[3]),
        )
        return RotorCommand(tuple(sqrt(w2) for w2 in clipped), requested, saturated)
