"""Landing detection, pure: a much simplified PX4 ``MulticopterLandDetector``.

The autopilot calls it once per position tick with the vehicle time ``now_s`` [s]; its verdict is
``Conditions.on_ground`` for the mode supervisor (:mod:`fcu.core.modes`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class LandDetectorSettings:
    max_speed_mps: float = 0.5  # [m/s] |v| below this (PX4 LNDMC_Z_VEL_MAX 0.5 m/s)
    low_thrust_fraction: float = 0.3  # collective thrust below this fraction of hover thrust
    trigger_time_s: float = 1.0  # [s] both held this long -> landed


@dataclass(frozen=True)
class LandDetectorState:
    landed: bool = True
    candidate_since_s: float | None = None  # vehicle time [s] the "slow and low thrust" condition began


def detect_landed(
    prev: LandDetectorState,
    now_s: float,
    *,
    on_ground: bool,
    velocity_mps: Vec3,
    thrust_fraction_of_hover: float,
    settings: LandDetectorSettings = LandDetectorSettings(),
) -> LandDetectorState:
    """Landed when ``on_ground`` (contact reported by the model), or when the speed |v| [m/s] stays below
    ``max_speed_mps`` and the thrust below ``low_thrust_fraction`` of hover for ``trigger_time_s`` of
    vehicle time (a vehicle sitting on the ground needs no thrust and does not move). Otherwise in air.
    Non-finite inputs count as "not a landing candidate"."""
    speed = math.sqrt(sum(v * v for v in velocity_mps))
    candidate = speed < settings.max_speed_mps and thrust_fraction_of_hover < settings.low_thrust_fraction
    since = (prev.candidate_since_s if prev.candidate_since_s is not None else now_s) if candidate else None
    landed = on_ground or (since is not None and now_s - since >= settings.trigger_time_s)
    return LandDetectorState(landed=landed, candidate_since_s=since)
