"""The figures the paper's claims read of a flight besides its metrics, accumulated online under every reading.

compare judges each claim under several readings (docs/paper.md "Claims to reproduce"): convergence
at several thresholds, the steady state as a maximum and as an RMS, figures after the transient and
at the turns, the rotor requests after the lift-off. :class:`ClaimFiguresAccumulator` collects them
at every attitude tick of ``closed_loop.fly`` (pass it as ``observer``), for one vehicle (floats) or
N ((N,) arrays), as :class:`~gcs_tools.studies.metrics.MetricsAccumulator` collects the metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from quadrotor.backend import SCALAR, Backend

TRANSIENT_S = 3.0  # figures "after the transient" ignore the first 3 s (initial error 2.83 m, the lift-off)
TURN_HALF_WINDOW_S = 1.0  # "at a turn": within 1 s of an interior waypoint r2..r8
# Readings of "the error converges": it stays below the threshold from then on (0.1 m is the main one).
CONVERGENCE_THRESHOLDS_M: tuple[float, ...] = (0.02, 0.05, 0.1, 0.2)
# A dip below the threshold in the last seconds (the reference comes to rest at r9 for the landing) is
# not convergence: the error must then stay below it for at least this long before the window ends.
MIN_SETTLED_S = 5.0
LOST_ERROR_M = 5.0  # after the transient, farther than this from the reference: the vehicle is lost


def settled(convergence_time_s: Any, window_s: float) -> Any:
    """Whether a convergence time is one (the error then stays below for MIN_SETTLED_S or more)."""
    return np.asarray(convergence_time_s, dtype=float) <= window_s - MIN_SETTLED_S


@dataclass(frozen=True)
class ClaimFigures:
    """What the claims read of a flight besides :class:`FlightMetrics`: floats, or (N,) arrays for N flights.

    Every figure is over the ticks of the window flown; "after the transient" means t >= TRANSIENT_S;
    the steady state is the second half of the window. NaN where the window holds no such tick.
    """

    window_s: float
    convergence_time_s: dict[float, Any]  # threshold [m] -> time the error stays below it from [s]; inf: never
    steady_state_max_m: Any  # max |e| over the second half
    steady_state_rms_m: Any  # RMS |e| over the second half
    max_error_after_transient_m: Any
    max_error_after_transient_time_s: Any
    max_error_at_turns_m: Any  # within TURN_HALF_WINDOW_S of r2..r8, after the transient
    max_error_at_turns_time_s: Any
    max_error_between_turns_m: Any
    rotor_speed_max_after_transient_rad_s: Any  # requested (Eq. 7), before the range is met
    rotor_speed_min_after_transient_rad_s: Any
    time_clipped_after_transient_s: Any
    lost: Any  # a non-finite error, or farther than LOST_ERROR_M after the transient

    def settled(self, threshold_m: float) -> Any:
        return settled(self.convergence_time_s[threshold_m], self.window_s)

    def at(self, i: int) -> ClaimFigures:
        """Flight ``i`` of a batch, as floats."""
        def pick(v: Any) -> Any:
            a = np.asarray(v)
            return a.item() if a.ndim == 0 else a[i].item()

        values = {f.name: pick(getattr(self, f.name)) for f in fields(self)
                  if f.name not in ("window_s", "convergence_time_s")}
        return ClaimFigures(self.window_s, {k: pick(v) for k, v in self.convergence_time_s.items()}, **values)


class ClaimFiguresAccumulator:
    """Accumulates :class:`ClaimFigures` online: pass it as ``observer`` to ``closed_loop.fly``.

    ``turn_times_s``: the interior waypoint times (r2..r8) of the reference. One implementation for
    one vehicle (floats) and N vehicles ((N,) arrays), like :class:`MetricsAccumulator`.
    """

    def __init__(self, duration_s: float, dt_s: float, turn_times_s: tuple[float, ...], ops: Backend = SCALAR,
                 thresholds_m: tuple[float, ...] = CONVERGENCE_THRESHOLDS_M) -> None:
        self.ops, self.dt, self.duration = ops, dt_s, duration_s
        self.turns = tuple(turn_times_s)
        self.thresholds = tuple(thresholds_m)
        self.last_above = [0.0] * len(self.thresholds)
        self.steady_from = 0.5 * duration_s
        self.steady_max, self.steady_sq, self.steady_time = 0.0, 0.0, 0.0
        nan = math.nan
        self.late_max, self.late_max_t = -math.inf, nan
        self.turn_max, self.turn_max_t = -math.inf, nan
        self.between_max = -math.inf
        self.late_w_max, self.late_w_min = -math.inf, math.inf
        self.late_clipped = 0.0
        self.late_ticks = 0
        self.lost = False

    def __call__(self, t_s: float, state: Any, reference_m: Any, command: Any) -> None:
        ops, dt = self.ops, self.dt
        p = state.position_m
        ex, ey, ez = reference_m.x - p.x, reference_m.y - p.y, reference_m.z - p.z
        error = ops.sqrt(ex * ex + ey * ey + ez * ez)
        finite = ops.all_finite(error)
        bad = ops.logical_not(finite)
        error = ops.select(finite, error, 0.0)
        select, maximum = ops.select, ops.maximum
        for k, threshold in enumerate(self.thresholds):
            self.last_above[k] = select(ops.logical_or(bad, error > threshold), t_s + dt, self.last_above[k])
        if t_s >= self.steady_from:
            self.steady_max = maximum(self.steady_max, error)
            self.steady_sq = self.steady_sq + error * error * dt
            self.steady_time += dt
        self.lost = ops.logical_or(self.lost, bad)
        if t_s < TRANSIENT_S:
            return
        self.lost = ops.logical_or(self.lost, error > LOST_ERROR_M)
        self.late_ticks += 1
        higher = error > self.late_max
        self.late_max, self.late_max_t = select(higher, error, self.late_max), select(higher, t_s, self.late_max_t)
        if self.turns and min(abs(t_s - w) for w in self.turns) <= TURN_HALF_WINDOW_S:
            higher = error > self.turn_max
            self.turn_max, self.turn_max_t = select(higher, error, self.turn_max), select(higher, t_s, self.turn_max_t)
        else:
            self.between_max = maximum(self.between_max, error)
        requested = command.requested_rad_s
        self.late_w_max = ops.max_of(self.late_w_max, *requested)
        self.late_w_min = ops.min_of(self.late_w_min, *requested)
        self.late_clipped = self.late_clipped + select(command.saturated, dt, 0.0)

    def result(self) -> ClaimFigures:
        ops = self.ops
        never = {thr: ops.select(last < self.duration, last, math.inf) for thr, last in zip(self.thresholds, self.last_above)}

        def defined(v: Any) -> Any:  # -inf / inf placeholders of a window without such ticks -> NaN
            return ops.select(np.isfinite(v), v, math.nan) if ops is not SCALAR else (v if math.isfinite(v) else math.nan)

        rms = (ops.sqrt(self.steady_sq / self.steady_time) if self.steady_time > 0 else math.nan * self.steady_sq)
        return ClaimFigures(
            window_s=self.duration,
            convergence_time_s=never,
            steady_state_max_m=self.steady_max,
            steady_state_rms_m=rms,
            max_error_after_transient_m=defined(self.late_max),
            max_error_after_transient_time_s=self.late_max_t,
            max_error_at_turns_m=defined(self.turn_max),
            max_error_at_turns_time_s=self.turn_max_t,
            max_error_between_turns_m=defined(self.between_max),
            rotor_speed_max_after_transient_rad_s=defined(self.late_w_max),
            rotor_speed_min_after_transient_rad_s=defined(self.late_w_min),
            time_clipped_after_transient_s=self.late_clipped if self.late_ticks else math.nan,
            lost=self.lost,
        )
