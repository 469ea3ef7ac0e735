"""Tracking figures of a flight, accumulated online so that batches of vehicles need no history.

One implementation for one vehicle (floats) and N vehicles ((N,) arrays): the same update runs
at every attitude tick of the runner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from quadrotor.backend import SCALAR, Backend

CONVERGENCE_THRESHOLD_M = 0.1


@dataclass(frozen=True)
class FlightMetrics:
    """Figures of one flight (floats) or of N flights ((N,) arrays)."""

    convergence_time_s: Any  # error stays below 0.1 m from then on; inf if it never does
    rms_error_after_convergence_m: Any  # nan if not converged
    max_error_after_convergence_m: Any
    steady_state_error_m: Any  # max error over the second half of the flight
    max_error_m: Any
    itae_m_s2: Any  # integral of t |e| dt
    rotor_speed_max_rad_s: Any  # highest speed the law asked for (before clipping)
    rotor_speed_min_rad_s: Any  # lowest (negative: asked for a negative Omega^2)
    time_clipped_s: Any  # time with any rotor clipped to the range
    rotor_speed_change_rad_s_per_ms: Any  # chattering: mean |delta Omega| per ms over rotors and ticks
    body_rate_variation_rad_s: Any  # chattering: total variation of p, q, r summed
    faults: Any = 0  # controller updates replaced by the safe command
    bad_samples: Any = 0  # ticks whose tracking error was not finite (left out of the figures)

    def as_dict(self) -> dict[str, Any]:
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}

    def steady_state_percent_of(self, amplitude: float) -> Any:
        return 100.0 * self.steady_state_error_m / amplitude if amplitude > 0 else math.nan


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    return float(v) if isinstance(v, (float, np.floating, int)) else v


class MetricsAccumulator:
    def __init__(self, duration_s: float, dt_s: float, ops: Backend = SCALAR) -> None:
        self.ops = ops
        self.dt = dt_s
        self.duration = duration_s
        self.steady_from = 0.5 * duration_s
        self.last_above = 0.0 * 0.0  # time of the last sample above the threshold
        self.sum_sq_after = 0.0
        self.time_after = 0.0
        self.max_after = 0.0
        self.steady_max = 0.0
        self.max_error = 0.0
        self.itae = 0.0
        self.w_max = -math.inf
        self.w_min = math.inf
        self.clipped = 0.0
        self.rotor_change = 0.0
        self.rate_variation = 0.0
        self.samples = 0
        self.bad_samples = 0
        self._last_rotors = None
        self._last_rates = None

    def update(self, t_s: float, error_m, requested_rad_s: tuple, sent_rad_s: tuple, saturated, body_rate: tuple) -> None:
        """One attitude tick: position error norm [m], rotor speeds asked and sent [rad/s], body rates."""
        ops, dt = self.ops, self.dt
        select, maximum, fabs = ops.select, ops.maximum, ops.fabs
        # A non-finite error (a glitched sample) counts as not converged and adds nothing.
        bad = ops.logical_not(ops.all_finite(error_m))
        if ops.any(bad):
            self.bad_samples = self.bad_samples + select(bad, 1, 0)
            error_m = select(bad, 0.0, error_m)
            above = ops.logical_or(bad, error_m > CONVERGENCE_THRESHOLD_M)
        else:
            above = error_m > CONVERGENCE_THRESHOLD_M
        self.last_above = select(above, t_s + dt, self.last_above)
        self.sum_sq_after = select(above, 0.0, self.sum_sq_after + error_m * error_m * dt)
        self.time_after = select(above, 0.0, self.time_after + dt)
        self.max_after = select(above, 0.0, maximum(self.max_after, error_m))
        self.max_error = maximum(self.max_error, error_m)
        if t_s >= self.steady_from:
            self.steady_max = maximum(self.steady_max, error_m)
        self.itae = self.itae + t_s * error_m * dt
        self.w_max = ops.max_of(self.w_max, *requested_rad_s)
        self.w_min = ops.min_of(self.w_min, *requested_rad_s)
        self.clipped = self.clipped + select(saturated, dt, 0.0)
        last_rotors, last_rates = self._last_rotors, self._last_rates
        if last_rotors is not None:
            w1, w2, w3, w4 = sent_rad_s
            v1, v2, v3, v4 = last_rotors
            self.rotor_change = self.rotor_change + 0.25 * (fabs(w1 - v1) + fabs(w2 - v2) + fabs(w3 - v3) + fabs(w4 - v4))
            p, q, r = body_rate
            p0, q0, r0 = last_rates
            self.rate_variation = self.rate_variation + fabs(p - p0) + fabs(q - q0) + fabs(r - r0)
            self.samples += 1
        self._last_rotors = sent_rad_s
        self._last_rates = body_rate

    def result(self, faults: int = 0) -> FlightMetrics:
        ops = self.ops
        converged = self.last_above < self.duration
        t_conv = ops.select(converged, self.last_above, math.inf)
        nan = math.nan
        rms = ops.select(ops.logical_and(converged, self.time_after > 0),
                         ops.sqrt(self.sum_sq_after / ops.maximum(self.time_after, 1e-12)), nan)
        return FlightMetrics(
            convergence_time_s=t_conv,
            rms_error_after_convergence_m=rms,
            max_error_after_convergence_m=ops.select(converged, self.max_after, nan),
            steady_state_error_m=self.steady_max,
            max_error_m=self.max_error,
            itae_m_s2=self.itae,
            rotor_speed_max_rad_s=self.w_max,
            rotor_speed_min_rad_s=self.w_min,
            time_clipped_s=self.clipped,
            rotor_speed_change_rad_s_per_ms=self.rotor_change / max(self.samples, 1) / (self.dt * 1000.0),
            body_rate_variation_rad_s=self.rate_variation,
            faults=faults,
            bad_samples=self.bad_samples,
        )
