"""``python -m gcs_tools compare``: the four controllers on the paper's mission, cases (i) and (ii).

Flies PID, GTC, SMC (ERL) and the hybrid (section 5) on the minimum-snap mission, case (i) clean
and case (ii) with |Delta| <= 3 and +10 % mass and inertia (``quadrotor.scenario``); prints a
table per case, then each claim of docs/paper.md ("Claims to reproduce") with a verdict computed from the numbers
(:func:`judge_claims`, a pure function over the metrics). Writes the paper-like PNG figures
(:mod:`gcs_tools.studies.plots`) and a Rerun recording (:mod:`gcs_tools.studies.recording`), and optionally runs
a Monte Carlo study (:mod:`gcs_tools.studies.montecarlo`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from fcu.core.controllers import CONTROLLER_NAMES
from fcu.core.mixer import MIXER_MODES
from fcu.core.trajectory import (
    MAX_TILT_DEG,
    FeasibilityReport,
    MinimumSnapTrajectory,
    TimeAllocation,
    feasibility,
    paper_trajectory,
)
from gcs_tools.studies.closed_loop import Flight, flight_setup, fly
from gcs_tools.studies.metrics import CONVERGENCE_THRESHOLD_M, FlightMetrics
from gcs_tools.studies.montecarlo import DEFAULT_CHUNK_SIZE
from quadrotor.flight_sample import FlightTable
from quadrotor.params import RPM_PER_RAD_S, VehicleParams, load_vehicle
from quadrotor.scenario import CASE_I, CASE_II, CASE_II_AMPLITUDE, PAPER_MISSION, Scenario, describe

# ----- what the claims are judged by ----------------------------------------------------------

TRANSIENT_S = 3.0  # figures "after the transient" ignore the first 3 s (initial error 2.83 m)
TURN_HALF_WINDOW_S = 1.0  # "at a turn": within 1 s of an interior waypoint r2..r8
PAPER_HYBRID_CONVERGENCE_S = 6.5  # case (i), section 5
PAPER_GTC_CONVERGENCE_S = 12.5
CONVERGENCE_TOLERANCE = 0.5  # "about T": within [0.5 T, 1.5 T] (for the hybrid: at most 1.5 T)
RATIO_THRESHOLD = 3.0  # "large", "chatters", "oscillates": more than 3x the hybrid's figure
PAPER_PID_CASE_II_ERROR_M = 1.5
PAPER_HYBRID_STEADY_PERCENT = 6.6
MIN_CHATTER_WINDOW_S = TRANSIENT_S + 2.0  # shorter windows are all start-up transient
RANGE_TOLERANCE_RAD_S = 1e-6

CASES: tuple[tuple[Scenario, int], ...] = (
    # the case (quadrotor.scenario), the paper's figure number of its 3D plot
    (CASE_I, 5),
    (CASE_II, 12),
)
CASE_DESCRIPTIONS = {case.key: describe(case) for case, _ in CASES}


class Verdict(StrEnum):
    HOLDS = "holds"
    FAILS = "fails"
    CANNOT_JUDGE = "cannot be judged"


@dataclass(frozen=True)
class RotorRange:
    """The rotor design range [rad/s] (vehicle ``rotor_speed_min/max_rad_s``)."""

    min_rad_s: float
    max_rad_s: float

    @classmethod
    def of(cls, vehicle: VehicleParams) -> RotorRange:
        return cls(vehicle.rotor_speed_min_rad_s, vehicle.rotor_speed_max_rad_s)

    def contains(self, lowest_rad_s: float, highest_rad_s: float) -> bool:
        return (lowest_rad_s >= self.min_rad_s - RANGE_TOLERANCE_RAD_S
                and highest_rad_s <= self.max_rad_s + RANGE_TOLERANCE_RAD_S)


@dataclass(frozen=True)
class ControllerFigures:
    """One controller in one case: the flight's metrics and figures read off its record.

    The record-derived figures measure the error against the reference at every attitude tick,
    as the metrics do. NaN where the window has no sample after ``TRANSIENT_S``.
    """

    metrics: FlightMetrics
    max_error_after_transient_m: float = math.nan  # max |e| for t >= TRANSIENT_S, m
    max_error_after_transient_time_s: float = math.nan  # when it happens, s
    max_error_at_turns_m: float = math.nan  # max |e| within TURN_HALF_WINDOW_S of r2..r8 (t >= TRANSIENT_S), m
    max_error_at_turns_time_s: float = math.nan
    max_error_between_turns_m: float = math.nan  # max |e| farther than TURN_HALF_WINDOW_S from r2..r8, m
    rotor_speed_max_after_transient_rad_s: float = math.nan  # highest requested Omega for t >= TRANSIENT_S
    rotor_speed_min_after_transient_rad_s: float = math.nan
    wall_time_s: float = 0.0


@dataclass(frozen=True)
class CaseResult:
    """One case: the controllers flown in it over a window of ``window_s`` of a ``mission_s`` mission."""

    key: str  # "case_i" / "case_ii"
    title: str
    disturbed: bool
    window_s: float
    mission_s: float
    controllers: dict[str, ControllerFigures]
    waypoint_times_s: tuple[float, ...] = ()

    @property
    def covers_mission(self) -> bool:
        return self.window_s >= self.mission_s - 1e-9


@dataclass(frozen=True)
class Claim:
    case: str  # "case (i)" / "case (ii)"
    claim: str
    verdict: Verdict
    reason: str

    def as_dict(self) -> dict[str, str]:
        return {"case": self.case, "claim": self.claim, "verdict": self.verdict.value, "reason": self.reason}


def figures_of(flight: Flight, trajectory: MinimumSnapTrajectory, window_s: float) -> ControllerFigures:
    """Metrics plus the record-derived figures of a recorded scalar flight (NaN without a record)."""
    rec = flight.record
    if rec is None:
        return ControllerFigures(flight.metrics, wall_time_s=flight.wall_time_s)
    t = rec.t_s
    error = np.linalg.norm(trajectory.sample_many(t).position - rec.position_m, axis=1)
    late = t >= TRANSIENT_S
    turns = np.asarray(trajectory.waypoint_times_s[1:-1])
    near = (np.min(np.abs(t[:, None] - turns[None, :]), axis=1) <= TURN_HALF_WINDOW_S) if len(turns) else np.zeros_like(late)
    extra: dict[str, float] = {}

    def peak(mask: np.ndarray, value: str, when: str | None = None) -> None:
        if np.any(mask):
            i = int(np.argmax(np.where(mask, error, -np.inf)))
            extra[value] = float(error[i])
            if when is not None:
                extra[when] = float(t[i])

    peak(late, "max_error_after_transient_m", "max_error_after_transient_time_s")
    peak(late & near, "max_error_at_turns_m", "max_error_at_turns_time_s")
    peak(late & ~near, "max_error_between_turns_m")
    if np.any(late):
        w = rec.rotor_speed_requested_rad_s[late]
        extra["rotor_speed_max_after_transient_rad_s"] = float(np.max(w))
        extra["rotor_speed_min_after_transient_rad_s"] = float(np.min(w))
    return ControllerFigures(flight.metrics, wall_time_s=flight.wall_time_s, **extra)


# ----- the claims (pure) ----------------------------------------------------------------------


def judge_claims(
    case_i: CaseResult, case_ii: CaseResult, rotor_range: RotorRange, amplitude_m_s2: float = CASE_II_AMPLITUDE
) -> list[Claim]:
    """Verdict on each claim of docs/paper.md "Claims to reproduce", from the figures alone.

    Rules (thresholds are the module constants):

    - convergence (case i) needs the whole mission flown (convergence = the error stays below
      0.1 m to the end). Hybrid: holds if it converges by 1.5 x 6.5 s (sooner is at least as
      good). GTC: holds if it converges within [0.5, 1.5] x 12.5 s and after the hybrid.
    - "PID error is large at sharp turns": PID's max error within 1 s of an interior waypoint
      (r2..r8, after the first 3 s) more than 3x the hybrid's and above 0.1 m; needs the whole
      mission (the turns are spread over it). Not the max over all of t >= 3 s: that one picks
      the tail of the hybrid's own start-up transient (it converges at ~3.3 s), not a turn; the
      reason still quotes it.
    - "SMC chatters" (case i) / "its attitude oscillates" (case ii): SMC's chattering indices
      more than 3x the hybrid's (rotor-speed change per ms and total variation of p, q, r);
      needs a window of at least 5 s (shorter ones are all start-up transient).
    - case (ii) "PID error above 1.5 m": PID's max error after 3 s; a short window can show it
      holds, only the whole mission can show it fails.
    - "SMC rotor speeds leave the design range": the requested speeds over the whole window;
      leaving in a short window shows it, staying in range needs the whole mission.
    - hybrid steady state below 6.6 % of |A| with rotor speeds in range: the steady-state error
      (max over the second half of the flight) and the requested speeds over the whole flight;
      needs the whole mission.
    """
    return [
        _hybrid_convergence(case_i),
        _gtc_convergence(case_i),
        _pid_sharp_turns(case_i),
        _smc_chatter(case_i),
        _pid_large_error(case_ii),
        _smc_rotor_range(case_ii, rotor_range),
        _smc_attitude(case_ii),
        _hybrid_steady_state(case_ii, rotor_range, amplitude_m_s2),
    ]


def _case_label(case: CaseResult) -> str:
    """"Case (i)" -> "case (i)"."""
    return case.title[:1].lower() + case.title[1:]


def _missing(case: CaseResult, text: str, *names: str) -> Claim | None:
    absent = [n for n in names if n not in case.controllers]
    if absent:
        return Claim(_case_label(case), text, Verdict.CANNOT_JUDGE, f"{', '.join(absent)} not flown")
    return None


def _short_window(case: CaseResult, text: str, needed: str) -> Claim:
    return Claim(_case_label(case), text, Verdict.CANNOT_JUDGE,
                 f"only {case.window_s:.1f} s of the {case.mission_s:.1f} s mission flown; {needed}")


def _fmt_t(t: float) -> str:
    return f"{t:.2f} s" if math.isfinite(t) else "never"


def _hybrid_convergence(case: CaseResult) -> Claim:
    text = f"hybrid error converges after about {PAPER_HYBRID_CONVERGENCE_S:g} s"
    if (c := _missing(case, text, "hybrid")) is not None:
        return c
    if not case.covers_mission:
        return _short_window(case, text, "convergence means staying below 0.1 m to the end of the mission")
    t = float(case.controllers["hybrid"].metrics.convergence_time_s)
    limit = (1.0 + CONVERGENCE_TOLERANCE) * PAPER_HYBRID_CONVERGENCE_S
    if not math.isfinite(t):
        return Claim(_case_label(case), text, Verdict.FAILS,
                     f"hybrid never stays below {CONVERGENCE_THRESHOLD_M:g} m (paper: ~{PAPER_HYBRID_CONVERGENCE_S:g} s)")
    if t <= limit:
        faster = " - sooner than the paper" if t < (1.0 - CONVERGENCE_TOLERANCE / 2) * PAPER_HYBRID_CONVERGENCE_S else ""
        return Claim(_case_label(case), text, Verdict.HOLDS,
                     f"hybrid converges at {t:.2f} s (paper: ~{PAPER_HYBRID_CONVERGENCE_S:g} s){faster}")
    return Claim(_case_label(case), text, Verdict.FAILS,
                 f"hybrid converges only at {t:.2f} s (paper: ~{PAPER_HYBRID_CONVERGENCE_S:g} s, limit {limit:.2f} s)")


def _gtc_convergence(case: CaseResult) -> Claim:
    text = f"GTC error converges after about {PAPER_GTC_CONVERGENCE_S:g} s, later than the hybrid"
    if (c := _missing(case, text, "geometric", "hybrid")) is not None:
        return c
    if not case.covers_mission:
        return _short_window(case, text, "convergence means staying below 0.1 m to the end of the mission")
    t_g = float(case.controllers["geometric"].metrics.convergence_time_s)
    t_h = float(case.controllers["hybrid"].metrics.convergence_time_s)
    lo, hi = ((1.0 - CONVERGENCE_TOLERANCE) * PAPER_GTC_CONVERGENCE_S, (1.0 + CONVERGENCE_TOLERANCE) * PAPER_GTC_CONVERGENCE_S)
    numbers = f"GTC converges at {_fmt_t(t_g)}, hybrid at {_fmt_t(t_h)} (paper: ~{PAPER_GTC_CONVERGENCE_S:g} s and ~{PAPER_HYBRID_CONVERGENCE_S:g} s)"
    if not math.isfinite(t_g):
        return Claim(_case_label(case), text, Verdict.FAILS, numbers + "; GTC never converges")
    in_band = lo <= t_g <= hi
    later = t_g > t_h
    if in_band and later:
        return Claim(_case_label(case), text, Verdict.HOLDS, numbers)
    why = []
    if not in_band:
        why.append(f"outside [{lo:.2f}, {hi:.2f}] s")
    if not later:
        why.append("GTC is not slower than the hybrid")
    return Claim(_case_label(case), text, Verdict.FAILS, f"{numbers}; {', '.join(why)}")


def _nearest_waypoint(case: CaseResult, t: float) -> str:
    if not case.waypoint_times_s or not math.isfinite(t):
        return ""
    times = np.asarray(case.waypoint_times_s)
    k = int(np.argmin(np.abs(times - t)))
    return f", nearest waypoint r{k + 1} at {times[k]:.1f} s"


def _pid_sharp_turns(case: CaseResult) -> Claim:
    text = "PID error is large at sharp turns"
    if (c := _missing(case, text, "pid", "hybrid")) is not None:
        return c
    if not case.covers_mission:
        return _short_window(case, text, "the turns are spread over the whole mission")
    pid, hyb = case.controllers["pid"], case.controllers["hybrid"]
    e_p, e_h = pid.max_error_at_turns_m, hyb.max_error_at_turns_m
    if not (math.isfinite(e_p) and math.isfinite(e_h)):
        return Claim(_case_label(case), text, Verdict.CANNOT_JUDGE, "no error figure at the turns after the first 3 s")
    ratio = _ratio(e_p, e_h)
    t_p = pid.max_error_at_turns_time_s
    numbers = (f"max error within {TURN_HALF_WINDOW_S:g} s of r2..r8 (t >= {TRANSIENT_S:g} s): PID {e_p:.3f} m at "
               f"t = {t_p:.1f} s{_nearest_waypoint(case, t_p)}; hybrid {e_h:.3f} m (ratio {ratio:.1f}, threshold "
               f"{RATIO_THRESHOLD:g}x). Between turns PID reaches {pid.max_error_between_turns_m:.3f} m; over all of "
               f"t >= {TRANSIENT_S:g} s PID {pid.max_error_after_transient_m:.3f} m vs hybrid "
               f"{hyb.max_error_after_transient_m:.3f} m at t = {hyb.max_error_after_transient_time_s:.1f} s "
               f"({_ratio(pid.max_error_after_transient_m, hyb.max_error_after_transient_m):.1f}x)")
    verdict = Verdict.HOLDS if ratio > RATIO_THRESHOLD and e_p > CONVERGENCE_THRESHOLD_M else Verdict.FAILS
    return Claim(_case_label(case), text, verdict, numbers)


def _chatter_ratios(case: CaseResult) -> tuple[float, float, str]:
    smc, hyb = case.controllers["smc"].metrics, case.controllers["hybrid"].metrics
    r_rot = _ratio(float(smc.rotor_speed_change_rad_s_per_ms), float(hyb.rotor_speed_change_rad_s_per_ms))
    r_pqr = _ratio(float(smc.body_rate_variation_rad_s), float(hyb.body_rate_variation_rad_s))
    numbers = (f"mean |dOmega|: SMC {float(smc.rotor_speed_change_rad_s_per_ms):.3f} vs hybrid "
               f"{float(hyb.rotor_speed_change_rad_s_per_ms):.3f} rad/s per ms ({r_rot:.1f}x); "
               f"total variation of p,q,r: SMC {float(smc.body_rate_variation_rad_s):.1f} vs hybrid "
               f"{float(hyb.body_rate_variation_rad_s):.1f} rad/s ({r_pqr:.1f}x); threshold {RATIO_THRESHOLD:g}x")
    return r_rot, r_pqr, numbers


def _ratio(a: float, b: float) -> float:
    if b > 0:
        return a / b
    return math.inf if a > 0 else math.nan


def _smc_chatter(case: CaseResult) -> Claim:
    text = "SMC chatters in p, q, r and in the rotor speeds"
    if (c := _missing(case, text, "smc", "hybrid")) is not None:
        return c
    if case.window_s < MIN_CHATTER_WINDOW_S:
        return _short_window(case, text, f"chattering needs at least {MIN_CHATTER_WINDOW_S:g} s (else it is start-up transient)")
    r_rot, r_pqr, numbers = _chatter_ratios(case)
    if r_rot > RATIO_THRESHOLD and r_pqr > RATIO_THRESHOLD:
        return Claim(_case_label(case), text, Verdict.HOLDS, numbers)
    return Claim(_case_label(case), text, Verdict.FAILS, numbers)


def _smc_attitude(case: CaseResult) -> Claim:
    text = "SMC attitude oscillates (sign switching)"
    if (c := _missing(case, text, "smc", "hybrid")) is not None:
        return c
    if case.window_s < MIN_CHATTER_WINDOW_S:
        return _short_window(case, text, f"oscillation needs at least {MIN_CHATTER_WINDOW_S:g} s (else it is start-up transient)")
    smc, hyb = case.controllers["smc"].metrics, case.controllers["hybrid"].metrics
    r = _ratio(float(smc.body_rate_variation_rad_s), float(hyb.body_rate_variation_rad_s))
    numbers = (f"total variation of p,q,r: SMC {float(smc.body_rate_variation_rad_s):.1f} vs hybrid "
               f"{float(hyb.body_rate_variation_rad_s):.1f} rad/s ({r:.1f}x, threshold {RATIO_THRESHOLD:g}x)")
    return Claim(_case_label(case), text, Verdict.HOLDS if r > RATIO_THRESHOLD else Verdict.FAILS, numbers)


def _pid_large_error(case: CaseResult) -> Claim:
    text = f"PID error above {PAPER_PID_CASE_II_ERROR_M:g} m"
    if (c := _missing(case, text, "pid")) is not None:
        return c
    pid = case.controllers["pid"]
    e = pid.max_error_after_transient_m
    if not math.isfinite(e):
        return Claim(_case_label(case), text, Verdict.CANNOT_JUDGE,
                     f"window {case.window_s:.1f} s ends before the transient ({TRANSIENT_S:g} s: initial error 2.83 m)")
    numbers = (f"PID max error after {TRANSIENT_S:g} s: {e:.3f} m at t = {pid.max_error_after_transient_time_s:.1f} s "
               f"(steady state {float(pid.metrics.steady_state_error_m):.3f} m)")
    if e > PAPER_PID_CASE_II_ERROR_M:
        return Claim(_case_label(case), text, Verdict.HOLDS, numbers)
    if not case.covers_mission:
        return _short_window(case, text, f"so far {e:.3f} m; the rest of the mission could still exceed {PAPER_PID_CASE_II_ERROR_M:g} m")
    return Claim(_case_label(case), text, Verdict.FAILS, numbers + f" <= {PAPER_PID_CASE_II_ERROR_M:g} m")


def _speeds(lo: float, hi: float) -> str:
    return f"{lo:.0f} .. {hi:.0f} rad/s ({lo * RPM_PER_RAD_S:.0f} .. {hi * RPM_PER_RAD_S:.0f} rpm)"


def _range_text(rotor_range: RotorRange) -> str:
    return f"design {_speeds(rotor_range.min_rad_s, rotor_range.max_rad_s)}"


def _smc_rotor_range(case: CaseResult, rotor_range: RotorRange) -> Claim:
    text = "SMC rotor speeds leave the design range"
    if (c := _missing(case, text, "smc")) is not None:
        return c
    smc = case.controllers["smc"]
    lo, hi = float(smc.metrics.rotor_speed_min_rad_s), float(smc.metrics.rotor_speed_max_rad_s)
    numbers = (f"SMC asks for {_speeds(lo, hi)}, {_range_text(rotor_range)}; clipped "
               f"{float(smc.metrics.time_clipped_s):.2f} s")
    if "hybrid" in case.controllers:
        h = case.controllers["hybrid"].metrics
        numbers += (f" (hybrid: {_speeds(float(h.rotor_speed_min_rad_s), float(h.rotor_speed_max_rad_s))}, "
                    f"clipped {float(h.time_clipped_s):.2f} s)")
    if not rotor_range.contains(lo, hi):
        return Claim(_case_label(case), text, Verdict.HOLDS, numbers)
    if not case.covers_mission:
        return _short_window(case, text, "in range so far")
    return Claim(_case_label(case), text, Verdict.FAILS, numbers)


def _hybrid_steady_state(case: CaseResult, rotor_range: RotorRange, amplitude: float) -> Claim:
    text = f"hybrid steady-state error below {PAPER_HYBRID_STEADY_PERCENT:g} % of |A| with rotor speeds in range"
    if (c := _missing(case, text, "hybrid")) is not None:
        return c
    if not case.covers_mission:
        return _short_window(case, text, "the steady state is the second half of the mission")
    hyb = case.controllers["hybrid"]
    m = hyb.metrics
    pct = float(m.steady_state_percent_of(amplitude))
    lo, hi = float(m.rotor_speed_min_rad_s), float(m.rotor_speed_max_rad_s)
    in_range = rotor_range.contains(lo, hi)
    small = pct < PAPER_HYBRID_STEADY_PERCENT
    reason = (f"steady-state error {float(m.steady_state_error_m):.3f} m = {pct:.1f} % of |A| = {amplitude:g} "
              f"({'below' if small else 'not below'} {PAPER_HYBRID_STEADY_PERCENT:g} %); requested rotor speeds "
              f"{_speeds(lo, hi)} {'inside' if in_range else 'outside'} the {_range_text(rotor_range)}, clipped "
              f"{float(m.time_clipped_s):.2f} s")
    late_lo, late_hi = hyb.rotor_speed_min_after_transient_rad_s, hyb.rotor_speed_max_after_transient_rad_s
    if not in_range and math.isfinite(late_lo) and math.isfinite(late_hi):
        inside_late = rotor_range.contains(late_lo, late_hi)
        reason += f"; after {TRANSIENT_S:g} s: {_speeds(late_lo, late_hi)} ({'inside' if inside_late else 'outside'})"
    return Claim(_case_label(case), text, Verdict.HOLDS if small and in_range else Verdict.FAILS, reason)


# ----- flying ---------------------------------------------------------------------------------


@dataclass
class CaseRun:
    result: CaseResult
    records: dict[str, FlightTable] = field(default_factory=dict)


def fly_case(
    case: Scenario, trajectory: MinimumSnapTrajectory, duration_s: float | None,
    *, log: Any = None, mixer_mode: str = "desaturate",
) -> CaseRun:
    """Fly every controller in one case, recorded (scalar, one vehicle each)."""
    setup = dataclasses.replace(flight_setup(case, trajectory), duration_s=duration_s)
    figures: dict[str, ControllerFigures] = {}
    records: dict[str, FlightTable] = {}
    for name in CONTROLLER_NAMES:
        flight = fly(name, setup, record=True, mixer_mode=mixer_mode)
        figures[name] = figures_of(flight, trajectory, setup.flight_time_s)
        if flight.record is not None:
            records[name] = flight.record
        if log is not None:
            log(f"  {case.title} {name:<9} flown in {flight.wall_time_s:.2f} s wall")
    result = CaseResult(case.key, case.title, case.disturbed, setup.flight_time_s, trajectory.duration_s, figures,
                        trajectory.waypoint_times_s)
    return CaseRun(result, records)


# ----- text output ----------------------------------------------------------------------------


def _f(v: Any, digits: int = 3, width: int = 8) -> str:
    v = float(v)
    if math.isnan(v):
        return f"{'-':>{width}}"
    if math.isinf(v):
        return f"{'never' if v > 0 else '-inf':>{width}}"
    return f"{v:>{width}.{digits}f}"


def format_case(case: CaseResult, rotor_range: RotorRange, amplitude: float = CASE_II_AMPLITUDE) -> str:
    """Two tables for one case (tracking; rotors and chattering), one row per controller, and a
    check of the tracking figures against the per-tick reference."""
    desc = CASE_DESCRIPTIONS.get(case.key, "")
    window = f"{case.window_s:.1f} s of the {case.mission_s:.1f} s mission"
    tr = f"{TRANSIENT_S:g} s"
    lines = [f"{case.title}: {desc} [{window}]", ""]
    lines.append(f"  Tracking      conv.  RMS after  max after  max after {tr:<4}   max at turns   steady   steady     ITAE")
    lines.append("  controller    time   conv.      conv.      (at)                (at)         state    state")
    lines.append("                 [s]     [m]        [m]        [m]     [s]       [m]     [s]     [m]   [% |A|]  [m s^2]")
    for name, fig in case.controllers.items():
        m = fig.metrics
        lines.append(
            f"  {name:<10} {_f(m.convergence_time_s, 2, 7)} {_f(m.rms_error_after_convergence_m, 4, 8)}"
            f" {_f(m.max_error_after_convergence_m, 4, 10)} {_f(fig.max_error_after_transient_m, 3, 10)}"
            f" {_f(fig.max_error_after_transient_time_s, 1, 5)} {_f(fig.max_error_at_turns_m, 3, 9)}"
            f" {_f(fig.max_error_at_turns_time_s, 1, 5)} {_f(m.steady_state_error_m, 3, 8)}"
            f" {_f(m.steady_state_percent_of(amplitude), 1, 7)} {_f(m.itae_m_s2, 2, 9)}"
        )
    lines.append("")
    lines.append("  Rotors and    highest requested      lowest requested       time     chattering")
    lines.append("  chattering    Omega                  Omega                  clipped  mean |dOmega|  TV(p,q,r)")
    lines.append("                [rad/s]  [rpm]         [rad/s]  [rpm]         [s]      [rad/s/ms]     [rad/s]")
    for name, fig in case.controllers.items():
        m = fig.metrics
        hi, lo = float(m.rotor_speed_max_rad_s), float(m.rotor_speed_min_rad_s)
        hi_flag = "ABOVE" if hi > rotor_range.max_rad_s + RANGE_TOLERANCE_RAD_S else "ok"
        lo_flag = "BELOW" if lo < rotor_range.min_rad_s - RANGE_TOLERANCE_RAD_S else "ok"
        lines.append(
            f"  {name:<10} {_f(hi, 1, 9)} {_f(hi * RPM_PER_RAD_S, 0, 6)} {hi_flag:<5}"
            f" {_f(lo, 1, 9)} {_f(lo * RPM_PER_RAD_S, 0, 6)} {lo_flag:<5}"
            f" {_f(m.time_clipped_s, 3, 8)} {_f(m.rotor_speed_change_rad_s_per_ms, 3, 11)}"
            f" {_f(m.body_rate_variation_rad_s, 1, 12)}"
        )
    lines.append("")
    lines.append(f"  Design rotor range {_speeds(rotor_range.min_rad_s, rotor_range.max_rad_s)}. Requested = what Eq. 7 "
                 "asks before clipping; negative = a negative Omega^2 (signed root).")
    lines.append(f"  conv. time: error below {CONVERGENCE_THRESHOLD_M:g} m from then to the end ('never': it does not stay "
                 "below). steady state: max error over the second half of the window.")
    lines.append(f"  % |A|: of |A| = {amplitude:g} m/s^2" + (" (case (i) is undisturbed: the same |A| serves only as a scale)."
                                                            if not case.disturbed else "."))
    lines.append(f"  'max after {tr}' and 'at turns' (within {TURN_HALF_WINDOW_S:g} s of r2..r8) are read off the record "
                 "against the reference at every tick, like the other columns.")
    return "\n".join(lines)


def format_claims(claims: list[Claim]) -> str:
    width = max(len(c.verdict.value) for c in claims) + 2
    lines = ['Claims of the paper (docs/paper.md, "Claims to reproduce")']
    for c in claims:
        lines.append(f"  {('[' + c.verdict.value + ']'):<{width}} {c.case}: {c.claim}")
        lines.append(f"  {'':<{width}}   {c.reason}")
    return "\n".join(lines)


def format_feasibility(report: FeasibilityReport, vehicle: VehicleParams, warnings: list[str]) -> str:
    head = (f"Feasibility of the reference: peak speed {report.peak_speed_m_s:.1f} m/s, peak acceleration "
            f"{report.peak_acceleration_m_s2:.1f} m/s^2, peak thrust/weight {report.peak_thrust_to_weight:.2f} "
            f"(vehicle {vehicle.max_thrust_to_weight:.2f}), peak tilt {report.peak_tilt_deg:.1f} deg "
            f"(limit {MAX_TILT_DEG:g} deg)")
    if not warnings:
        return head + ": feasible"
    return head + "\n" + "\n".join(f"  WARNING: {w}" for w in warnings)


# ----- JSON -----------------------------------------------------------------------------------


def _json_safe(v: Any) -> Any:
    """Strict JSON: NaN and infinities become null (convergence time null = never converged)."""
    if isinstance(v, dict):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.ndarray):
        return _json_safe(v.tolist())
    return v


def case_as_dict(case: CaseResult, amplitude: float = CASE_II_AMPLITUDE) -> dict[str, Any]:
    return {
        "title": case.title, "disturbed": case.disturbed, "window_s": case.window_s, "mission_s": case.mission_s,
        "controllers": {
            name: {
                "metrics": fig.metrics.as_dict(),
                "converged": bool(math.isfinite(float(fig.metrics.convergence_time_s))),
                "steady_state_percent_of_A": float(fig.metrics.steady_state_percent_of(amplitude)),
                "max_error_after_transient_m": fig.max_error_after_transient_m,
                "max_error_after_transient_time_s": fig.max_error_after_transient_time_s,
                "max_error_at_turns_m": fig.max_error_at_turns_m,
                "max_error_at_turns_time_s": fig.max_error_at_turns_time_s,
                "max_error_between_turns_m": fig.max_error_between_turns_m,
                "rotor_speed_max_after_transient_rad_s": fig.rotor_speed_max_after_transient_rad_s,
                "rotor_speed_min_after_transient_rad_s": fig.rotor_speed_min_after_transient_rad_s,
                "wall_time_s": fig.wall_time_s,
            }
            for name, fig in case.controllers.items()
        },
    }  # fmt: skip


# ----- CLI ------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("out/compare"), help="output directory (default out/compare)")
    parser.add_argument("--json", action="store_true", help="print one JSON document instead of the text report")
    parser.add_argument("--monte-carlo", type=int, default=0, metavar="N",
                        help="also fly N random disturbed vehicles per controller (batched)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo draws (default 0)")
    parser.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE, metavar="K",
                        help=f"Monte Carlo vehicles per batch flight (default {DEFAULT_CHUNK_SIZE}; larger chunks are "
                             "faster, the per-tick Python cost dominates: 1024 vehicles take ~2x less wall time in one "
                             "chunk than in four)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="fly only the first S seconds of the mission (quick checks; claims that need the whole "
                             "mission then say 'cannot be judged')")
    parser.add_argument("--mixer", choices=MIXER_MODES, default="desaturate",
                        help="meet the rotor range by desaturating (thrust and roll/pitch before yaw, as PX4 and the "
                             "autopilot) or by clipping each rotor (default desaturate)")
    parser.add_argument("--mission-duration", type=float, default=PAPER_MISSION.duration_s, metavar="S",
                        help="fly the paper's waypoints in S seconds instead of 25 (shorter: harder, the rotors saturate)")
    parser.add_argument("--allocation", choices=[a.value for a in TimeAllocation], default=TimeAllocation.SNAP_OPTIMAL.value,
                        help="time allocation of the minimum-snap reference (default snap_optimal)")
    parser.add_argument("--no-plots", action="store_true", help="do not write the PNG figures")
    parser.add_argument("--no-rerun", action="store_true", help="do not write compare.rrd")
    parser.add_argument("--rerun-stride", type=int, default=1, metavar="N",
                        help="keep every N-th 500 Hz tick in the recording (default 1: all)")


def run(args: argparse.Namespace) -> int:
    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        log(f"compare: --duration must be a positive number of seconds, got {args.duration}")
        return 2
    if args.monte_carlo < 0:
        log(f"compare: --monte-carlo must be >= 0, got {args.monte_carlo}")
        return 2
    started = time.perf_counter()
    vehicle = load_vehicle()
    rotor_range = RotorRange.of(vehicle)
    if not (math.isfinite(args.mission_duration) and args.mission_duration > 0):
        log(f"compare: --mission-duration must be a positive number of seconds, got {args.mission_duration}")
        return 2
    trajectory = paper_trajectory(args.allocation, args.mission_duration)
    duration = None if args.duration is None or args.duration >= trajectory.duration_s else float(args.duration)

    report = feasibility(trajectory, vehicle.gravity_m_s2)
    warnings = report.violations(vehicle.max_thrust_to_weight, MAX_TILT_DEG)
    feas_text = format_feasibility(report, vehicle, warnings)
    for w in warnings:  # always on stderr too, so that --json users see them
        log(f"compare: WARNING: {w} (peak thrust/weight {report.peak_thrust_to_weight:.2f}, "
            f"peak tilt {report.peak_tilt_deg:.1f} deg)")

    runs: dict[str, CaseRun] = {}
    t0 = time.perf_counter()
    for case, _ in CASES:
        runs[case.key] = fly_case(case, trajectory, duration, log=log, mixer_mode=args.mixer)
    flights_wall = time.perf_counter() - t0
    case_i, case_ii = runs["case_i"].result, runs["case_ii"].result
    claims = judge_claims(case_i, case_ii, rotor_range, CASE_II_AMPLITUDE)

    out_dir: Path = args.out
    plot_paths: list[Path] = []
    plots_wall = 0.0
    if not args.no_plots:
        from gcs_tools.studies.plots import plot_case

        t0 = time.perf_counter()
        for case, first_fig in CASES:
            key, title = case.key, case.title
            run_ = runs[key]
            conv = {n: float(f.metrics.convergence_time_s) for n, f in run_.result.controllers.items()}
            plot_paths += plot_case(run_.records, trajectory, (rotor_range.min_rad_s, rotor_range.max_rad_s), out_dir,
                                    key, title, first_fig, convergence_time_s=conv,
                                    hover_rad_s=vehicle.hover_rotor_speed_rad_s)
        plots_wall = time.perf_counter() - t0
        log(f"compare: {len(plot_paths)} figures in {out_dir} ({plots_wall:.1f} s)")

    rrd_path: Path | None = None
    rerun_wall = 0.0
    if not args.no_rerun:
        from fcu.rerun.layout import CONTROLLER_COLORS
        from gcs_tools.studies.recording import flight_entity, log_flight, open_recording, send_layout

        t0 = time.perf_counter()
        rrd_path = out_dir / "compare.rrd"
        with open_recording(rrd_path) as stream:
            send_layout(stream, [flight_entity(key, name) for key, run_ in runs.items() for name in run_.records])
            for key, run_ in runs.items():
                for name, rec in run_.records.items():
                    log_flight(stream, flight_entity(key, name), rec, vehicle, label=f"{key} {name}",
                               color=CONTROLLER_COLORS.get(name), stride=args.rerun_stride)
        rerun_wall = time.perf_counter() - t0
        log(f"compare: recording {rrd_path} ({rrd_path.stat().st_size / 1e6:.1f} MB, {rerun_wall:.1f} s)")

    mc = None
    mc_wall = 0.0
    if args.monte_carlo > 0:
        from gcs_tools.studies.montecarlo import run_monte_carlo

        t0 = time.perf_counter()
        mc = run_monte_carlo(args.monte_carlo, args.seed, trajectory=trajectory, duration_s=duration,
                             chunk_size=args.chunk_size, progress=True)
        mc_wall = time.perf_counter() - t0

    total_wall = time.perf_counter() - started
    walls = {"flights_s": flights_wall, "plots_s": plots_wall, "recording_s": rerun_wall, "monte_carlo_s": mc_wall,
             "total_s": total_wall}
    if args.json:
        doc = {
            "vehicle": {"rotor_speed_min_rad_s": rotor_range.min_rad_s, "rotor_speed_max_rad_s": rotor_range.max_rad_s,
                        "max_thrust_to_weight": vehicle.max_thrust_to_weight,
                        "hover_rotor_speed_rad_s": vehicle.hover_rotor_speed_rad_s},
            "amplitude_m_s2": CASE_II_AMPLITUDE,
            "trajectory": {"allocation": str(args.allocation), "duration_s": trajectory.duration_s, "window_s": case_i.window_s},
            "feasibility": {**dataclasses.asdict(report), "max_tilt_deg": MAX_TILT_DEG, "warnings": warnings},
            "cases": {key: case_as_dict(r.result) for key, r in runs.items()},
            "claims": [c.as_dict() for c in claims],
            "outputs": {"plots": [str(p) for p in plot_paths], "rerun": str(rrd_path) if rrd_path else None},
            "monte_carlo": mc.as_dict() if mc else None,
            "wall_time": walls,
        }  # fmt: skip
        print(json.dumps(_json_safe(doc), indent=2, allow_nan=False))
        return 0

    from gcs_tools.studies.montecarlo import format_monte_carlo

    sections = [feas_text, format_case(case_i, rotor_range), format_case(case_ii, rotor_range), format_claims(claims)]
    if mc is not None:
        sections.append(format_monte_carlo(mc))
    outputs = []
    if plot_paths:
        outputs.append(f"figures: {len(plot_paths)} PNG in {out_dir}")
    if rrd_path:
        outputs.append(f"rerun: {rrd_path} (open with: rerun {rrd_path})")
    if outputs:
        sections.append("Outputs: " + "; ".join(outputs))
    sections.append(f"Wall time: flights {flights_wall:.1f} s, plots {plots_wall:.1f} s, recording {rerun_wall:.1f} s"
                    + (f", Monte Carlo {mc_wall:.1f} s" if mc else "") + f"; total {total_wall:.1f} s")
    print("\n\n".join(sections))
    return 0

