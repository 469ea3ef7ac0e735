"""The loop rates vehicle and autopilot agree on: physics, attitude and position."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property


@dataclass(frozen=True)
class LoopRates:
    """Physics 1 kHz, attitude 500 Hz, position 100 Hz (PX4-like); each an integer multiple of the next.

    The derived figures are computed once (read in every tick of both processes)."""

    physics_hz: float = 1000.0
    attitude_hz: float = 500.0
    position_hz: float = 100.0

    def __post_init__(self) -> None:
        for name in ("physics_hz", "attitude_hz", "position_hz"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be positive")
        for fast, slow in (("physics_hz", "attitude_hz"), ("attitude_hz", "position_hz")):
            ratio = getattr(self, fast) / getattr(self, slow)
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(f"{fast} must be an integer multiple of {slow} (got ratio {ratio:g})")

    @cached_property
    def physics_steps_per_attitude(self) -> int:
        return round(self.physics_hz / self.attitude_hz)

    @cached_property
    def attitude_ticks_per_position(self) -> int:
        return round(self.attitude_hz / self.position_hz)

    @cached_property
    def physics_dt_s(self) -> float:
        return 1.0 / self.physics_hz

    @cached_property
    def attitude_dt_s(self) -> float:
        return 1.0 / self.attitude_hz

    @cached_property
    def position_dt_s(self) -> float:
        return 1.0 / self.position_hz
