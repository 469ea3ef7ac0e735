"""Injected motor failures as the vehicle applies them (MAV_CMD_INJECT_FAILURE, FAILURE_UNIT_SYSTEM_MOTOR).

Each motor has a thrust factor in [0, 1] (1 healthy, 0 off, 0.5 PX4's "slow" as this emulator
reads it: half the thrust). Thrust goes with the square of the rotor speed (Eq. 5), so a motor at
factor k turns at sqrt(k) of the commanded speed. Pure.
"""

from __future__ import annotations

import math
from typing import NamedTuple

HEALTHY = (1.0, 1.0, 1.0, 1.0)


class MotorFailures(NamedTuple):
    thrust_factor: tuple[float, float, float, float] = HEALTHY

    @property
    def any(self) -> bool:
        return self.thrust_factor != HEALTHY

    def apply(self, rotor_speed_rad_s: tuple) -> tuple:
        """The speeds the motors really turn at, for these commanded speeds."""
        if not self.any:
            return rotor_speed_rad_s
        return tuple(w * math.sqrt(k) for w, k in zip(rotor_speed_rad_s, self.thrust_factor))


def checked_factors(values) -> tuple[float, float, float, float]:
    """Four finite factors in [0, 1], or ValueError naming the bad one."""
    factors = tuple(float(v) for v in values)
    if len(factors) != 4:
        raise ValueError(f"{len(factors)} motor thrust factors, expected 4")
    for i, k in enumerate(factors):
        if not (math.isfinite(k) and 0.0 <= k <= 1.0):
            raise ValueError(f"motor {i + 1} thrust factor {k!r} outside [0, 1]")
    return factors  # type: ignore[return-value]
