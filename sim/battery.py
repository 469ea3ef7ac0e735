"""The vehicle's battery: a Thevenin equivalent circuit (one RC pair) per LiPo cell, drained by the rotors.

Pure and deterministic: :meth:`BatteryModel.step` takes the actual rotor speeds and the step and
returns the next :class:`BatteryState`. The battery does not feed back into the dynamics (the rotor
speeds are what the model flies), so a lockstep run stays bit for bit the in-process runner's flight.

Electrical power drawn: the rotors' shaft power (each rotor's drag torque k_m Omega^2 times its
speed, the same k_m as Eq. 6's yaw torque) over the drive efficiency, plus the avionics. The pack's
terminal voltage under that load::

    V = n (OCV(soc) - V_rc) - I n R0          (series cells, R0 per cell)
    dV_rc/dt = I / C1 - V_rc / (R1 C1)         (the cell's slow polarisation, per cell)

and the current is the root of P = V I (the smaller one: the stable operating point); past the
pack's maximum power (P > E^2 / (4 R)) the current is held at that maximum. The state of charge
is counted in coulombs (what a fuel gauge reports), from ``start_soc``.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import NamedTuple

# A LiPo cell's open-circuit voltage against state of charge (a typical discharge curve) [V].
LIPO_OCV_CURVE = (
    (0.0, 3.27), (0.05, 3.61), (0.1, 3.69), (0.2, 3.73), (0.3, 3.77), (0.4, 3.80),
    (0.5, 3.84), (0.6, 3.87), (0.7, 3.92), (0.8, 3.97), (0.9, 4.07), (1.0, 4.20),
)  # fmt: skip
_OCV_SOCS = tuple(point[0] for point in LIPO_OCV_CURVE)


@dataclass(frozen=True, kw_only=True)
class BatteryParams:
    cells: int = 3  # in series
    capacity_mah: float = 1000.0
    r0_ohm_per_cell: float = 0.015  # ohmic resistance
    r1_ohm_per_cell: float = 0.010  # polarisation resistance
    rc_time_constant_s: float = 20.0  # R1 C1
    drive_efficiency: float = 0.7  # shaft power / electrical power of motor and ESC
    avionics_power_w: float = 2.0
    start_soc: float = 1.0  # state of charge at start [0, 1]

    def __post_init__(self) -> None:
        checks = (("cells", self.cells >= 1), ("capacity_mah", self.capacity_mah > 0.0),
                  ("r0_ohm_per_cell", self.r0_ohm_per_cell > 0.0), ("r1_ohm_per_cell", self.r1_ohm_per_cell >= 0.0),
                  ("rc_time_constant_s", self.rc_time_constant_s > 0.0),
                  ("drive_efficiency", 0.0 < self.drive_efficiency <= 1.0),
                  ("avionics_power_w", self.avionics_power_w >= 0.0), ("start_soc", 0.0 <= self.start_soc <= 1.0))
        for name, ok in checks:
            if not (ok and math.isfinite(float(getattr(self, name)))):
                raise ValueError(f"battery {name} = {getattr(self, name)!r} out of range")


class BatteryState(NamedTuple):
    voltage_v: float  # terminal voltage of the pack under load
    current_a: float
    consumed_mah: float
    soc: float  # state of charge [0, 1] (coulomb counted)
    polarisation_v: float  # V_rc per cell


def open_circuit_voltage_v(soc: float) -> float:
    """One cell's OCV at ``soc`` (clamped to [0, 1]), linear between the points of :data:`LIPO_OCV_CURVE`."""
    soc = min(1.0, max(0.0, soc))
    i = min(len(_OCV_SOCS) - 1, max(1, bisect.bisect_left(_OCV_SOCS, soc)))
    (s0, v0), (s1, v1) = LIPO_OCV_CURVE[i - 1], LIPO_OCV_CURVE[i]
    return v0 + (v1 - v0) * (soc - s0) / (s1 - s0)


def rotor_shaft_power_w(rotor_speed_rad_s, torque_coefficient: float) -> float:
    """Sum over the rotors of drag torque times speed: k_m Omega^3 [W]."""
    return sum(torque_coefficient * abs(w) ** 3 for w in rotor_speed_rad_s)


class BatteryModel:
    def __init__(self, params: BatteryParams, torque_coefficient: float) -> None:
        self.params = params
        self.torque_coefficient = torque_coefficient

    def initial_state(self) -> BatteryState:
        p = self.params
        return BatteryState(p.cells * open_circuit_voltage_v(p.start_soc), 0.0,
                            (1.0 - p.start_soc) * p.capacity_mah, p.start_soc, 0.0)

    def load_current_a(self, state: BatteryState, power_w: float) -> float:
        """The current that delivers ``power_w`` at the terminals (capped at the pack's maximum power)."""
        p = self.params
        emf = p.cells * (open_circuit_voltage_v(state.soc) - state.polarisation_v)
        resistance = p.cells * p.r0_ohm_per_cell
        discriminant = emf * emf - 4.0 * resistance * power_w
        if emf <= 0.0:
            return 0.0
        if discriminant <= 0.0:
            return emf / (2.0 * resistance)
        return (emf - math.sqrt(discriminant)) / (2.0 * resistance)

    def step(self, state: BatteryState, rotor_speed_rad_s, dt_s: float) -> BatteryState:
        return self.step_power(state, rotor_shaft_power_w(rotor_speed_rad_s, self.torque_coefficient), dt_s)

    def step_power(self, state: BatteryState, shaft_power_w: float, dt_s: float) -> BatteryState:
        """``dt_s`` [s] at the rotors' mean shaft power ``shaft_power_w`` [W] (the vehicle steps its battery
        at the sensor rate with the power averaged over the ticks between)."""
        p = self.params
        power = shaft_power_w / p.drive_efficiency
        current = self.load_current_a(state, power + p.avionics_power_w)
        consumed = state.consumed_mah + current * dt_s / 3.6  # A s -> mAh
        soc = max(0.0, 1.0 - consumed / p.capacity_mah)
        decay = math.exp(-dt_s / p.rc_time_constant_s)  # exact for a current held over the step
        polarisation = state.polarisation_v * decay + current * p.r1_ohm_per_cell * (1.0 - decay)
        voltage = p.cells * (open_circuit_voltage_v(soc) - polarisation - current * p.r0_ohm_per_cell)
        return BatteryState(max(0.0, voltage), current, consumed, soc, polarisation)
