"""Sweeps of the disturbance per controller: its frequency (0.3-10 rad/s) and its amplitude (0 until the vehicle is lost).

Each sweep is case (ii) with one thing changed: the frequency at |A| = 3, or |A| at w = 1 rad/s
(along the diagonal, phase 0, mass and inertia +10 %, from the ground). The flights are conditions of
a batch (``conditions.Conditions``) flown by ``montecarlo.fly_conditions`` with compare's other
batched flights. A point breaks when, after the transient (t >= 3 s: the lift-off, where every
controller's requests touch the ceiling, is left out), the vehicle is lost (farther than 5 m, or not
finite), clips (a rotor request outside the design range), or its error exceeds 1 m; the breaking
point is the first swept value at which one of them happens, with which.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gcs_tools.studies.claim_figures import LOST_ERROR_M, TRANSIENT_S
from gcs_tools.studies.conditions import Conditions
from gcs_tools.studies.montecarlo import FleetFigures
from quadrotor.disturbance import uniform_disturbance
from quadrotor.scenario import CASE_II, CASE_II_AMPLITUDE, CASE_II_FREQUENCY_RAD_S

FREQUENCIES_RAD_S: tuple[float, ...] = tuple(float(round(w, 3)) for w in np.geomspace(0.3, 10.0, 12))
AMPLITUDES: tuple[float, ...] = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 15.0, 18.0, 22.0, 27.0, 33.0, 40.0)
BREAK_ERROR_M = 1.0  # a point breaks beyond this error (after the transient)


def frequency_conditions(frequencies_rad_s: tuple[float, ...] = FREQUENCIES_RAD_S) -> Conditions:
    """Case (ii) at each frequency (|A| = 3 along the diagonal)."""
    return Conditions.concat([
        Conditions.of_disturbance(uniform_disturbance(CASE_II_AMPLITUDE, w), CASE_II.uncertainty, label=f"w = {w:g} rad/s")
        for w in frequencies_rad_s])


def amplitude_conditions(amplitudes: tuple[float, ...] = AMPLITUDES) -> Conditions:
    """Case (ii) at each |A| (w = 1 rad/s, along the diagonal)."""
    return Conditions.concat([
        Conditions.of_disturbance(uniform_disturbance(a, CASE_II_FREQUENCY_RAD_S), CASE_II.uncertainty,
                                  label=f"|A| = {a:g}") for a in amplitudes])


@dataclass(frozen=True)
class SweepPoint:
    value: float  # the swept quantity: w [rad/s] or |A| [m/s^2 and rad/s^2]
    max_error_m: float  # max |e| after the transient
    steady_state_m: float  # max |e| over the second half
    rotor_speed_max_rad_s: float  # highest request after the transient
    time_clipped_s: float  # after the transient
    lost: bool

    @property
    def breaks(self) -> str:
        """Why this point breaks ("" if it does not, or if the window ends before the transient does)."""
        if self.lost:
            return "lost"
        if self.time_clipped_s > 0.0:
            return "clips"
        if self.max_error_m > BREAK_ERROR_M:
            return f"> {BREAK_ERROR_M:g} m"
        return ""


@dataclass(frozen=True)
class Sweep:
    """One controller along one swept quantity."""

    quantity: str  # "frequency_rad_s" or "amplitude"
    controller: str
    points: tuple[SweepPoint, ...]

    @property
    def breaking_point(self) -> SweepPoint | None:
        """The first point that breaks, or None."""
        return next((p for p in self.points if p.breaks), None)

    def as_dict(self) -> dict:
        b = self.breaking_point
        return {"quantity": self.quantity, "controller": self.controller,
                "breaking_point": None if b is None else {"value": b.value, "why": b.breaks},
                "points": [{"value": p.value, "max_error_m": p.max_error_m, "steady_state_m": p.steady_state_m,
                            "rotor_speed_max_rad_s": p.rotor_speed_max_rad_s, "time_clipped_s": p.time_clipped_s,
                            "lost": p.lost, "breaks": p.breaks} for p in self.points]}


def sweep_of(quantity: str, controller: str, values: tuple[float, ...], fleet: FleetFigures) -> Sweep:
    """The sweep read off ``fleet``: one flight per value, in order."""
    if len(fleet) != len(values):
        raise ValueError(f"{len(fleet)} flights for {len(values)} swept values")
    c, m = fleet.claims, fleet.metrics
    points = tuple(SweepPoint(
        value=float(v), max_error_m=float(c.max_error_after_transient_m[i]),
        steady_state_m=float(m.steady_state_error_m[i]),
        rotor_speed_max_rad_s=float(c.rotor_speed_max_after_transient_rad_s[i]),
        time_clipped_s=float(np.nan_to_num(c.time_clipped_after_transient_s[i])), lost=bool(c.lost[i]),
    ) for i, v in enumerate(values))
    return Sweep(quantity, controller, points)


def describe_breaking_point(sweep: Sweep, unit: str) -> str:
    b = sweep.breaking_point
    if b is None:
        last = sweep.points[-1].value if sweep.points else math.nan
        return f"none up to {last:g} {unit}"
    return f"{b.value:g} {unit} ({b.breaks})"


RULE = (f"breaks: lost (farther than {LOST_ERROR_M:g} m or not finite), clips (a rotor request outside the design "
        f"range) or exceeds {BREAK_ERROR_M:g} m, all after the first {TRANSIENT_S:g} s")
