"""The four controllers of the paper's comparison behind one interface (:class:`Controller`)."""

from __future__ import annotations

from fcu.core.controllers.base import AttitudeTarget, Controller, SlidingDiagnostics, Wrench
from fcu.core.controllers.gains import GAIN_TYPES, load_gains
from fcu.core.controllers.geometric import GeometricController
from fcu.core.controllers.pid import PidController
from fcu.core.controllers.sliding_mode import HybridController, SmcErlController
from fcu.core.controllers.tilt_limit import TiltLimit
from quadrotor.backend import SCALAR, Backend
from quadrotor.params import VehicleParams

CONTROLLERS: dict[str, type[Controller]] = {
    "pid": PidController,
    "geometric": GeometricController,
    "smc": SmcErlController,
    "hybrid": HybridController,
}
CONTROLLER_NAMES = tuple(CONTROLLERS)


def make_controller(name: str, vehicle: VehicleParams, gains=None, ops: Backend = SCALAR,
                    tilt_limit: TiltLimit | None = None) -> Controller:
    """Controller ``name`` (pid, geometric, smc, hybrid) with ``gains`` or the shipped defaults, and the tilt
    limit for flight over MAVLink (None: the paper's unlimited law)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
    controller = CONTROLLERS[name](vehicle, gains if gains is not None else load_gains(name), ops)
    controller.set_tilt_limit(tilt_limit)
    return controller


__all__ = [
    "AttitudeTarget", "Controller", "SlidingDiagnostics", "TiltLimit", "Wrench", "CONTROLLERS", "CONTROLLER_NAMES",
    "GAIN_TYPES", "load_gains", "make_controller",
]
