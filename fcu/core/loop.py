"""The autopilot's inner loops at fixed rates: position every n-th attitude tick, then mix.

Pure and clock-free: the caller (the in-process runner, later the autopilot process) calls
``tick`` at the attitude rate with the vehicle time; everything else follows from the tick count.
"""

from __future__ import annotations

from typing import Protocol

from fcu.core.controllers.base import AttitudeTarget, Controller, Wrench
from fcu.core.mixer import Mixer, RotorCommand
from fcu.core.trajectory import TrajectorySample
from quadrotor.rates import LoopRates
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3


class Reference(Protocol):
    """Where the vehicle should be: a trajectory, later a flight mode's setpoint source."""

    def sample(self, t_s: float) -> TrajectorySample: ...

    def position_at(self, t_s: float) -> Vec3: ...


class ControlLoop:
    """Runs a controller's two loops at their rates and the mixer; holds the attitude target."""

    def __init__(self, controller: Controller, mixer: Mixer, rates: LoopRates = LoopRates()) -> None:
        self.controller = controller
        self.mixer = mixer
        self.rates = rates
        self.reset()

    def reset(self) -> None:
        self.controller.reset()
        self.ticks = 0
        self.target: AttitudeTarget | None = None
        self.reference: TrajectorySample | None = None
        self.wrench: Wrench | None = None

    @property
    def position_due(self) -> bool:
        """The position loop runs at the coming tick (every n-th attitude tick, counted from the reset)."""
        return self.ticks % self.rates.attitude_ticks_per_position == 0

    def tick_attitude(self, state: VehicleState, target: AttitudeTarget,
                      reference: TrajectorySample | None = None) -> RotorCommand:
        """One attitude-rate tick flying a given ``target`` instead of the position loop's (attitude and rate
        setpoints, ALTCTL: :mod:`fcu.core.attitude_targets`). The caller forms a new target when
        :attr:`position_due`; the tick count runs on, so :meth:`tick` takes over in phase. ``reference``:
        the position reference that target flies, if any (for logs)."""
        self.target = target
        self.reference = reference
        self.ticks += 1
        self.wrench = self.controller.attitude_update(state, target, self.rates.attitude_dt_s)
        return self.mixer.mix(self.wrench)

    def tick(self, state: VehicleState, reference: Reference, t_s: float) -> RotorCommand:
        """One attitude-rate tick at vehicle time ``t_s``: the position loop first when it is due."""
        if self.ticks % self.rates.attitude_ticks_per_position == 0:
            self.reference = reference.sample(t_s)
            self.target = self.controller.position_update(state, self.reference, self.rates.position_dt_s)
        self.ticks += 1
        self.wrench = self.controller.attitude_update(state, self.target, self.rates.attitude_dt_s)
        return self.mixer.mix(self.wrench)
