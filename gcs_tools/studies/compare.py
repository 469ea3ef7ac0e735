"""``python -m gcs_tools compare``: the four controllers on the paper's mission, judged as the paper claims and beyond.

Flies PID, GTC, SMC (ERL) and the hybrid (section 5) on the minimum-snap mission, case (i) clean
and case (ii) with |Delta| <= 3 and +10 % mass and inertia (``quadrotor.scenario``); prints a
table per case, then each claim of docs/paper.md ("Claims to reproduce") with a verdict computed
from the numbers (:func:`judge_claims`, a pure function over the figures), and the same claims
under the other readings the paper leaves open (``gcs_tools.studies.verdicts``: convergence
threshold, steady state as max or RMS, with and without the lift-off, the disturbance along the
diagonal or at full amplitude per axis, nominal or out of sample).

Beside the nominal cases it flies, in batches spread over ``--workers`` processes (or a Dask cluster:
``--cluster dask``, ``--scheduler ADDRESS``; ``gcs_tools.studies.parallel``): a held-out
Monte Carlo set (``--monte-carlo N``, on by default; never the tuner's training conditions), sweeps
of the disturbance frequency and amplitude with each controller's breaking point
(``gcs_tools.studies.sweeps``), the readings' flights, and an ablation that is not in the paper
(the hybrid with an integral term in its surface, ``fcu.core.controllers.hybrid_integral``). From
the recorded nominal flights: the error per axis split into bias, periodic part and rest, and when
the hybrid's boundary layer acts (``gcs_tools.studies.analysis``).

Writes the paper-like PNG figures (:mod:`gcs_tools.studies.plots`), a Rerun recording
(:mod:`gcs_tools.studies.recording`) and one self-contained HTML page with every table, verdict and
figure (``report.html``, :mod:`gcs_tools.studies.report`); ``--json`` prints the same content.
Ctrl-C keeps what finished: the report covers the flights that were done and says what was not.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from fcu.core.mixer import MIXER_MODES
from fcu.core.trajectory import (
    MAX_TILT_DEG,
    FeasibilityReport,
    MinimumSnapTrajectory,
    TimeAllocation,
)
from gcs_tools.studies.claim_figures import (
    MIN_SETTLED_S,
    TRANSIENT_S,
    TURN_HALF_WINDOW_S,
    ClaimFigures,
    ClaimFiguresAccumulator,
)
from gcs_tools.studies.closed_loop import fly
from gcs_tools.studies.conditions import HELD_OUT_SEED, Conditions
from gcs_tools.studies.metrics import CONVERGENCE_THRESHOLD_M, FlightMetrics
from gcs_tools.studies.montecarlo import DEFAULT_CHUNK_SIZE, ControllerSpec, MissionReference
from gcs_tools.studies.parallel import ExecutorUnavailableError, add_executor_arguments, executor_from, opened
from quadrotor.flight_sample import FlightTable
from quadrotor.params import RPM_PER_RAD_S, VehicleParams, load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.scenario import CASE_I, CASE_II, CASE_II_AMPLITUDE, PAPER_MISSION, Scenario, describe

# ----- what the claims are judged by ----------------------------------------------------------

PAPER_HYBRID_CONVERGENCE_S = 6.5  # case (i), section 5
PAPER_GTC_CONVERGENCE_S = 12.5
CONVERGENCE_TOLERANCE = 0.5  # "about T": within [0.5 T, 1.5 T] (for the hybrid: at most 1.5 T)
RATIO_THRESHOLD = 3.0  # "large", "chatters", "oscillates": more than 3x the hybrid's figure
PAPER_PID_CASE_II_ERROR_M = 1.5
PAPER_HYBRID_STEADY_PERCENT = 6.6
MIN_CHATTER_WINDOW_S = TRANSIENT_S + 2.0  # shorter windows are all start-up transient
RANGE_TOLERANCE_RAD_S = 1e-6
DEFAULT_MONTE_CARLO = 256  # held-out vehicles per controller: one chunk (its cost is mostly per tick, not per vehicle)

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

    def excess(self, lowest_rad_s: float, highest_rad_s: float) -> float:
        """How far the requests leave the range [rad/s]: positive outside, negative = the room left inside."""
        return max(highest_rad_s - self.max_rad_s, self.min_rad_s - lowest_rad_s)


@dataclass(frozen=True)
class ControllerFigures:
    """One controller in one case: the flight's metrics and the figures the claims read besides.

    The figures measure the error against the reference at every attitude tick, as the metrics
    do. NaN where the window has no sample after ``TRANSIENT_S``.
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
    # the other readings (gcs_tools.studies.verdicts)
    convergence_time_by_threshold_s: dict[float, float] = field(default_factory=dict)
    steady_state_rms_m: float = math.nan  # RMS |e| over the second half, m
    time_clipped_after_transient_s: float = math.nan
    lost: bool = False

    @classmethod
    def of(cls, metrics: FlightMetrics, claims: ClaimFigures, wall_time_s: float = 0.0) -> ControllerFigures:
        """One flight's figures (floats) from its metrics and its claim figures."""
        names = ("max_error_after_transient_m", "max_error_after_transient_time_s", "max_error_at_turns_m",
                 "max_error_at_turns_time_s", "max_error_between_turns_m", "rotor_speed_max_after_transient_rad_s",
                 "rotor_speed_min_after_transient_rad_s", "time_clipped_after_transient_s")
        return cls(metrics, wall_time_s=wall_time_s, steady_state_rms_m=float(claims.steady_state_rms_m),
                   convergence_time_by_threshold_s={k: float(v) for k, v in claims.convergence_time_s.items()},
                   lost=bool(claims.lost), **{n: float(getattr(claims, n)) for n in names})


@dataclass(frozen=True)
class CaseResult:
    """One case: the controllers flown in it over a window of ``window_s`` of a ``mission_s`` mission.

    The reading fields say how the figures were read (``gcs_tools.studies.verdicts`` changes them).
    """

    key: str  # "case_i" / "case_ii"
    title: str
    disturbed: bool
    window_s: float
    mission_s: float
    controllers: dict[str, ControllerFigures]
    waypoint_times_s: tuple[float, ...] = ()
    convergence_threshold_m: float = CONVERGENCE_THRESHOLD_M
    steady_state: str = "max over the second half"
    rotor_window: str = "over the whole flight"

    @property
    def covers_mission(self) -> bool:
        return self.window_s >= self.mission_s - 1e-9


@dataclass(frozen=True)
class Claim:
    case: str  # "case (i)" / "case (ii)"
    claim: str
    verdict: Verdict
    reason: str
    key: str = ""  # which claim (see CLAIM_KEYS)
    rule: str = ""  # how it is judged, thresholds included (asymmetric ones say so)
    margin: float = math.nan  # how far from flipping, in margin_unit: positive holds, negative fails
    margin_unit: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"case": self.case, "claim": self.claim, "verdict": self.verdict.value, "reason": self.reason,
                "key": self.key, "rule": self.rule, "margin": self.margin, "margin_unit": self.margin_unit}

    @property
    def margin_text(self) -> str:
        if not math.isfinite(self.margin):  # -inf: the deciding figure does not exist (it never converges)
            return {math.inf: "never flips", -math.inf: "never"}.get(self.margin, "")
        return f"{self.margin:+.3g} {self.margin_unit}".rstrip()


CLAIM_KEYS = ("hybrid_convergence", "gtc_convergence", "pid_turns", "smc_chatter", "pid_error", "smc_range",
              "smc_attitude", "hybrid_steady_state")
CASE_II_CLAIMS = frozenset(CLAIM_KEYS[4:])


# ----- the claims (pure) ----------------------------------------------------------------------


def judge_claims(
    case_i: CaseResult, case_ii: CaseResult, rotor_range: RotorRange, amplitude_m_s2: float = CASE_II_AMPLITUDE
) -> list[Claim]:
    """Verdict on each claim of docs/paper.md "Claims to reproduce", from the figures alone.

    Rules (thresholds are the module constants; the reading fields of the cases say which figures):

    - convergence (case i) needs the whole mission flown (convergence = the error stays below
      the threshold, 0.1 m, to the end, and for MIN_SETTLED_S = 5 s at least: a dip in the last
      seconds does not settle). Hybrid: holds if it converges by 1.5 x 6.5 s (sooner is at least
      as good: one-sided). GTC: holds if it converges within [0.5, 1.5] x 12.5 s (two-sided) and
      after the hybrid.
    - "PID error is large at sharp turns": PID's max error within 1 s of an interior waypoint
      (r2..r8, after the first 3 s) more than 3x the hybrid's and above 0.1 m; needs the whole
      mission (the turns are spread over it). Not the max over all of t >= 3 s: that one picks
      the tail of the hybrid's own start-up transient, not a turn; the reason still quotes it.
    - "SMC chatters" (case i) / "its attitude oscillates" (case ii): SMC's chattering indices
      more than 3x the hybrid's (rotor-speed change per ms and total variation of p, q, r);
      needs a window of at least 5 s (shorter ones are all start-up transient).
    - case (ii) "PID error above 1.5 m": PID's max error after 3 s; a short window can show it
      holds, only the whole mission can show it fails.
    - "SMC rotor speeds leave the design range": the requested speeds over the window;
      leaving in a short window shows it, staying in range needs the whole mission.
    - hybrid steady state below 6.6 % of |A| with rotor speeds in range: the steady-state error
      (max over the second half of the flight) and the requested speeds; needs the whole mission.

    Each claim carries its rule and a margin: how far the deciding figure is from flipping the
    verdict (positive: holds by that much).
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


def _claim(case: CaseResult, key: str, text: str, rule: str, verdict: Verdict, reason: str, margin: float = math.nan,
           unit: str = "") -> Claim:
    return Claim(_case_label(case), text, verdict, reason, key, rule, margin, unit)


def _missing(case: CaseResult, key: str, text: str, rule: str, *names: str) -> Claim | None:
    absent = [n for n in names if n not in case.controllers]
    if absent:
        return _claim(case, key, text, rule, Verdict.CANNOT_JUDGE, f"{', '.join(absent)} not flown")
    return None


def _short_window(case: CaseResult, key: str, text: str, rule: str, needed: str) -> Claim:
    return _claim(case, key, text, rule, Verdict.CANNOT_JUDGE,
                  f"only {case.window_s:.1f} s of the {case.mission_s:.1f} s mission flown; {needed}")


def _fmt_t(t: float) -> str:
    return f"{t:.2f} s" if math.isfinite(t) else "never"


def _convergence(case: CaseResult, name: str) -> tuple[float, str]:
    """(settled convergence time or inf, how it reads): a dip below the threshold that does not last
    MIN_SETTLED_S before the window ends is shown as such, not as a time."""
    t = float(case.controllers[name].metrics.convergence_time_s)
    thr = case.convergence_threshold_m
    if not math.isfinite(t):
        return math.inf, f"never stays below {thr:g} m"
    left = case.window_s - t
    if left < MIN_SETTLED_S:
        return math.inf, (f"does not settle: below {thr:g} m only from {t:.2f} s, {left:.2f} s before the end "
                          f"(needs {MIN_SETTLED_S:g} s)")
    return t, f"converges at {t:.2f} s"


def _hybrid_convergence(case: CaseResult) -> Claim:
    key, text = "hybrid_convergence", f"hybrid error converges after about {PAPER_HYBRID_CONVERGENCE_S:g} s"
    limit = (1.0 + CONVERGENCE_TOLERANCE) * PAPER_HYBRID_CONVERGENCE_S
    rule = (f"holds if the error settles below {case.convergence_threshold_m:g} m by {limit:.2f} s = "
            f"{1 + CONVERGENCE_TOLERANCE:g} x {PAPER_HYBRID_CONVERGENCE_S:g} s (one-sided: sooner holds too) and stays "
            f"below for {MIN_SETTLED_S:g} s or more")
    if (c := _missing(case, key, text, rule, "hybrid")) is not None:
        return c
    if not case.covers_mission:
        return _short_window(case, key, text, rule, "convergence means staying below the threshold to the end of the mission")
    t, how = _convergence(case, "hybrid")
    if not math.isfinite(t):
        return _claim(case, key, text, rule, Verdict.FAILS,
                      f"hybrid {how} (paper: ~{PAPER_HYBRID_CONVERGENCE_S:g} s)", -math.inf, "s")
    if t <= limit:
        faster = " - sooner than the paper" if t < (1.0 - CONVERGENCE_TOLERANCE / 2) * PAPER_HYBRID_CONVERGENCE_S else ""
        return _claim(case, key, text, rule, Verdict.HOLDS,
                      f"hybrid converges at {t:.2f} s (paper: ~{PAPER_HYBRID_CONVERGENCE_S:g} s){faster}", limit - t, "s")
    return _claim(case, key, text, rule, Verdict.FAILS,
                  f"hybrid converges only at {t:.2f} s (paper: ~{PAPER_HYBRID_CONVERGENCE_S:g} s, limit {limit:.2f} s)",
                  limit - t, "s")


def _gtc_convergence(case: CaseResult) -> Claim:
    key, text = "gtc_convergence", f"GTC error converges after about {PAPER_GTC_CONVERGENCE_S:g} s, later than the hybrid"
    lo, hi = ((1.0 - CONVERGENCE_TOLERANCE) * PAPER_GTC_CONVERGENCE_S, (1.0 + CONVERGENCE_TOLERANCE) * PAPER_GTC_CONVERGENCE_S)
    rule = (f"holds if GTC settles below {case.convergence_threshold_m:g} m within [{lo:.2f}, {hi:.2f}] s = "
            f"[{1 - CONVERGENCE_TOLERANCE:g}, {1 + CONVERGENCE_TOLERANCE:g}] x {PAPER_GTC_CONVERGENCE_S:g} s (two-sided, "
            f"unlike the hybrid's) and later than the hybrid")
    if (c := _missing(case, key, text, rule, "geometric", "hybrid")) is not None:
        return c
    if not case.covers_mission:
        return _short_window(case, key, text, rule, "convergence means staying below the threshold to the end of the mission")
    t_g, how_g = _convergence(case, "geometric")
    t_h, how_h = _convergence(case, "hybrid")
    numbers = (f"GTC {how_g}, hybrid {how_h} (paper: ~{PAPER_GTC_CONVERGENCE_S:g} s and "
               f"~{PAPER_HYBRID_CONVERGENCE_S:g} s)")
    if not math.isfinite(t_g):
        return _claim(case, key, text, rule, Verdict.FAILS, numbers + "; GTC never converges", -math.inf, "s")
    in_band = lo <= t_g <= hi
    later = t_g > t_h
    margin = min(t_g - lo, hi - t_g, t_g - t_h)
    if in_band and later:
        return _claim(case, key, text, rule, Verdict.HOLDS, numbers, margin, "s")
    why = []
    if not in_band:
        why.append(f"outside [{lo:.2f}, {hi:.2f}] s")
    if not later:
        why.append("GTC is not slower than the hybrid")
    return _claim(case, key, text, rule, Verdict.FAILS, f"{numbers}; {', '.join(why)}", margin, "s")


def _nearest_waypoint(case: CaseResult, t: float) -> str:
    if not case.waypoint_times_s or not math.isfinite(t):
        return ""
    times = np.asarray(case.waypoint_times_s)
    k = int(np.argmin(np.abs(times - t)))
    return f", nearest waypoint r{k + 1} at {times[k]:.1f} s"


def _pid_sharp_turns(case: CaseResult) -> Claim:
    key, text = "pid_turns", "PID error is large at sharp turns"
    rule = (f"holds if PID's max error within {TURN_HALF_WINDOW_S:g} s of r2..r8 (after {TRANSIENT_S:g} s) is more "
            f"than {RATIO_THRESHOLD:g} x the hybrid's and above {CONVERGENCE_THRESHOLD_M:g} m")
    if (c := _missing(case, key, text, rule, "pid", "hybrid")) is not None:
        return c
    if not case.covers_mission:
        return _short_window(case, key, text, rule, "the turns are spread over the whole mission")
    pid, hyb = case.controllers["pid"], case.controllers["hybrid"]
    e_p, e_h = pid.max_error_at_turns_m, hyb.max_error_at_turns_m
    if not (math.isfinite(e_p) and math.isfinite(e_h)):
        return _claim(case, key, text, rule, Verdict.CANNOT_JUDGE, "no error figure at the turns after the first 3 s")
    ratio = _ratio(e_p, e_h)
    t_p = pid.max_error_at_turns_time_s
    numbers = (f"max error within {TURN_HALF_WINDOW_S:g} s of r2..r8 (t >= {TRANSIENT_S:g} s): PID {e_p:.3f} m at "
               f"t = {t_p:.1f} s{_nearest_waypoint(case, t_p)}; hybrid {e_h:.3f} m (ratio {ratio:.1f}, threshold "
               f"{RATIO_THRESHOLD:g}x). Between turns PID reaches {pid.max_error_between_turns_m:.3f} m; over all of "
               f"t >= {TRANSIENT_S:g} s PID {pid.max_error_after_transient_m:.3f} m vs hybrid "
               f"{hyb.max_error_after_transient_m:.3f} m at t = {hyb.max_error_after_transient_time_s:.1f} s "
               f"({_ratio(pid.max_error_after_transient_m, hyb.max_error_after_transient_m):.1f}x)")
    verdict = Verdict.HOLDS if ratio > RATIO_THRESHOLD and e_p > CONVERGENCE_THRESHOLD_M else Verdict.FAILS
    return _claim(case, key, text, rule, verdict, numbers, ratio - RATIO_THRESHOLD, "x")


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
    key, text = "smc_chatter", "SMC chatters in p, q, r and in the rotor speeds"
    rule = (f"holds if SMC's mean |dOmega| per ms and its total variation of p, q, r are both more than "
            f"{RATIO_THRESHOLD:g} x the hybrid's")
    if (c := _missing(case, key, text, rule, "smc", "hybrid")) is not None:
        return c
    if case.window_s < MIN_CHATTER_WINDOW_S:
        return _short_window(case, key, text, rule,
                             f"chattering needs at least {MIN_CHATTER_WINDOW_S:g} s (else it is start-up transient)")
    r_rot, r_pqr, numbers = _chatter_ratios(case)
    verdict = Verdict.HOLDS if r_rot > RATIO_THRESHOLD and r_pqr > RATIO_THRESHOLD else Verdict.FAILS
    return _claim(case, key, text, rule, verdict, numbers, min(r_rot, r_pqr) - RATIO_THRESHOLD, "x")


def _smc_attitude(case: CaseResult) -> Claim:
    key, text = "smc_attitude", "SMC attitude oscillates (sign switching)"
    rule = f"holds if SMC's total variation of p, q, r is more than {RATIO_THRESHOLD:g} x the hybrid's"
    if (c := _missing(case, key, text, rule, "smc", "hybrid")) is not None:
        return c
    if case.window_s < MIN_CHATTER_WINDOW_S:
        return _short_window(case, key, text, rule,
                             f"oscillation needs at least {MIN_CHATTER_WINDOW_S:g} s (else it is start-up transient)")
    smc, hyb = case.controllers["smc"].metrics, case.controllers["hybrid"].metrics
    r = _ratio(float(smc.body_rate_variation_rad_s), float(hyb.body_rate_variation_rad_s))
    numbers = (f"total variation of p,q,r: SMC {float(smc.body_rate_variation_rad_s):.1f} vs hybrid "
               f"{float(hyb.body_rate_variation_rad_s):.1f} rad/s ({r:.1f}x, threshold {RATIO_THRESHOLD:g}x)")
    return _claim(case, key, text, rule, Verdict.HOLDS if r > RATIO_THRESHOLD else Verdict.FAILS, numbers,
                  r - RATIO_THRESHOLD, "x")


def _pid_large_error(case: CaseResult) -> Claim:
    key, text = "pid_error", f"PID error above {PAPER_PID_CASE_II_ERROR_M:g} m"
    rule = f"holds if PID's max error after {TRANSIENT_S:g} s exceeds {PAPER_PID_CASE_II_ERROR_M:g} m"
    if (c := _missing(case, key, text, rule, "pid")) is not None:
        return c
    pid = case.controllers["pid"]
    e = pid.max_error_after_transient_m
    if not math.isfinite(e):
        return _claim(case, key, text, rule, Verdict.CANNOT_JUDGE,
                      f"window {case.window_s:.1f} s ends before the transient ({TRANSIENT_S:g} s: initial error 2.83 m)")
    numbers = (f"PID max error after {TRANSIENT_S:g} s: {e:.3f} m at t = {pid.max_error_after_transient_time_s:.1f} s "
               f"(steady state {float(pid.metrics.steady_state_error_m):.3f} m)")
    margin = e - PAPER_PID_CASE_II_ERROR_M
    if e > PAPER_PID_CASE_II_ERROR_M:
        return _claim(case, key, text, rule, Verdict.HOLDS, numbers, margin, "m")
    if not case.covers_mission:
        return _short_window(case, key, text, rule,
                             f"so far {e:.3f} m; the rest of the mission could still exceed {PAPER_PID_CASE_II_ERROR_M:g} m")
    return _claim(case, key, text, rule, Verdict.FAILS, numbers + f" <= {PAPER_PID_CASE_II_ERROR_M:g} m", margin, "m")


def _speeds(lo: float, hi: float) -> str:
    return f"{lo:.0f} .. {hi:.0f} rad/s ({lo * RPM_PER_RAD_S:.0f} .. {hi * RPM_PER_RAD_S:.0f} rpm)"


def _range_text(rotor_range: RotorRange) -> str:
    return f"design {_speeds(rotor_range.min_rad_s, rotor_range.max_rad_s)}"


def _smc_rotor_range(case: CaseResult, rotor_range: RotorRange) -> Claim:
    key, text = "smc_range", "SMC rotor speeds leave the design range"
    rule = (f"holds if SMC asks for a rotor speed outside {rotor_range.min_rad_s:.0f} .. {rotor_range.max_rad_s:.2f} "
            f"rad/s {case.rotor_window}")
    if (c := _missing(case, key, text, rule, "smc")) is not None:
        return c
    smc = case.controllers["smc"]
    lo, hi = float(smc.metrics.rotor_speed_min_rad_s), float(smc.metrics.rotor_speed_max_rad_s)
    numbers = (f"SMC asks for {_speeds(lo, hi)} {case.rotor_window}, {_range_text(rotor_range)}; clipped "
               f"{float(smc.metrics.time_clipped_s):.2f} s")
    if "hybrid" in case.controllers:
        h = case.controllers["hybrid"].metrics
        numbers += (f" (hybrid: {_speeds(float(h.rotor_speed_min_rad_s), float(h.rotor_speed_max_rad_s))}, "
                    f"clipped {float(h.time_clipped_s):.2f} s)")
    margin = rotor_range.excess(lo, hi)
    if not rotor_range.contains(lo, hi):
        return _claim(case, key, text, rule, Verdict.HOLDS, numbers, margin, "rad/s")
    if not case.covers_mission:
        return _short_window(case, key, text, rule, "in range so far")
    return _claim(case, key, text, rule, Verdict.FAILS, numbers, margin, "rad/s")


def _hybrid_steady_state(case: CaseResult, rotor_range: RotorRange, amplitude: float) -> Claim:
    key = "hybrid_steady_state"
    text = f"hybrid steady-state error below {PAPER_HYBRID_STEADY_PERCENT:g} % of |A| with rotor speeds in range"
    rule = (f"holds if the hybrid's steady-state error ({case.steady_state}) is below {PAPER_HYBRID_STEADY_PERCENT:g} % "
            f"of |A| = {amplitude:g} and every rotor speed it asks for {case.rotor_window} is inside "
            f"{rotor_range.min_rad_s:.0f} .. {rotor_range.max_rad_s:.2f} rad/s")
    if (c := _missing(case, key, text, rule, "hybrid")) is not None:
        return c
    if not case.covers_mission:
        return _short_window(case, key, text, rule, "the steady state is the second half of the mission")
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
    # the deciding part: the one that fails, else the error's room (in % of |A|)
    if not small:
        margin, unit = PAPER_HYBRID_STEADY_PERCENT - pct, "% of |A|"
    elif not in_range:
        margin, unit = -rotor_range.excess(lo, hi), "rad/s"
    else:
        margin, unit = PAPER_HYBRID_STEADY_PERCENT - pct, "% of |A|"
        reason += f"; {-rotor_range.excess(lo, hi):.1f} rad/s of room in the range"
    return _claim(case, key, text, rule, Verdict.HOLDS if small and in_range else Verdict.FAILS, reason, margin, unit)


# ----- flying ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecordedFlights:
    """One controller in the paper's two cases, recorded (one vehicle each): figures and records."""

    controller: str
    figures: dict[str, ControllerFigures]  # case key -> figures
    records: dict[str, FlightTable]


@dataclass(frozen=True)
class RecordTask:
    """Fly one controller in case (i) and case (ii), recorded (a task of ``parallel.run_tasks``)."""

    spec: ControllerSpec
    reference: MissionReference
    duration_s: float | None
    mixer_mode: str = "desaturate"

    def run(self) -> RecordedFlights:
        vehicle, rates = load_vehicle(), LoopRates()
        trajectory = self.reference.trajectory()
        figures, records = {}, {}
        for case, _ in CASES:
            i = 1 if case is CASE_II else 0
            setup = _NOMINAL.single_setup(i, trajectory, self.duration_s)
            claims = ClaimFiguresAccumulator(setup.flight_time_s, rates.attitude_dt_s, trajectory.waypoint_times_s[1:-1])
            flight = fly(self.spec.build(vehicle), setup, vehicle=vehicle, rates=rates, record=True,
                         mixer_mode=self.mixer_mode, observer=claims)
            figures[case.key] = ControllerFigures.of(flight.metrics, claims.result(), flight.wall_time_s)
            if flight.record is not None:
                records[case.key] = flight.record
        return RecordedFlights(self.spec.name, figures, records)

    def __str__(self) -> str:
        return f"{self.spec.name}, recorded"


_NOMINAL = Conditions.concat([Conditions.of(CASE_I), Conditions.of(CASE_II)])


def case_result(case: Scenario, trajectory: MinimumSnapTrajectory, window_s: float,
                controllers: dict[str, ControllerFigures]) -> CaseResult:
    return CaseResult(case.key, case.title, case.disturbed, window_s, trajectory.duration_s, controllers,
                      trajectory.waypoint_times_s)


def fly_case(
    case: Scenario, reference: MissionReference, duration_s: float | None,
    *, log: Any = None, mixer_mode: str = "desaturate",
) -> tuple[CaseResult, dict[str, FlightTable]]:
    """Fly the four controllers in one case, recorded (scalar, one vehicle each), in this process."""
    from fcu.core.controllers import CONTROLLER_NAMES

    trajectory = reference.trajectory()
    figures, records = {}, {}
    for name in CONTROLLER_NAMES:
        flown = RecordTask(ControllerSpec(name), reference, duration_s, mixer_mode).run()
        figures[name] = flown.figures[case.key]
        records[name] = flown.records[case.key]
        if log is not None:
            log(f"  {case.title} {name:<9} flown in {figures[name].wall_time_s:.2f} s wall")
    window = duration_s if duration_s is not None else trajectory.duration_s
    return case_result(case, trajectory, window, figures), records


# ----- text output ----------------------------------------------------------------------------


def _f(v: Any, digits: int = 3, width: int = 8) -> str:
    v = float(v)
    if math.isnan(v):
        return f"{'-':>{width}}"
    if math.isinf(v):
        return f"{'never' if v > 0 else '-inf':>{width}}"
    return f"{v:>{width}.{digits}f}"


def convergence_text(fig: ControllerFigures, window_s: float) -> str:
    """The convergence time as a reader should take it: 'never', or 'unsettled (24.3)' for a late dip."""
    t = float(fig.metrics.convergence_time_s)
    if not math.isfinite(t):
        return "never"
    if window_s - t < MIN_SETTLED_S:
        return f"unsettled ({t:.1f})"
    return f"{t:.2f}"


def format_case(case: CaseResult, rotor_range: RotorRange, amplitude: float = CASE_II_AMPLITUDE) -> str:
    """Two tables for one case (tracking; rotors and chattering), one row per controller."""
    desc = CASE_DESCRIPTIONS.get(case.key, "")
    window = f"{case.window_s:.1f} s of the {case.mission_s:.1f} s mission"
    tr = f"{TRANSIENT_S:g} s"
    lines = [f"{case.title}: {desc} [{window}]", ""]
    lines.append(f"  Tracking      conv.              RMS after  max after  max after {tr:<4}   max at turns   steady   "
                 "steady   steady     ITAE")
    lines.append("  controller    time               conv.      conv.      (at)                (at)         max      "
                 "max      RMS")
    lines.append("                 [s]                [m]        [m]        [m]     [s]       [m]     [s]     [m]   "
                 "[% |A|]    [m]    [m s^2]")
    for name, fig in case.controllers.items():
        m = fig.metrics
        lines.append(
            f"  {name:<10} {convergence_text(fig, case.window_s):>16} {_f(m.rms_error_after_convergence_m, 4, 11)}"
            f" {_f(m.max_error_after_convergence_m, 4, 10)} {_f(fig.max_error_after_transient_m, 3, 10)}"
            f" {_f(fig.max_error_after_transient_time_s, 1, 5)} {_f(fig.max_error_at_turns_m, 3, 9)}"
            f" {_f(fig.max_error_at_turns_time_s, 1, 5)} {_f(m.steady_state_error_m, 3, 8)}"
            f" {_f(m.steady_state_percent_of(amplitude), 1, 7)} {_f(fig.steady_state_rms_m, 3, 8)}"
            f" {_f(m.itae_m_s2, 2, 9)}"
        )
    lines.append("")
    lines.append("  Rotors and    highest requested      lowest requested       time     after the lift-off (t >= 3 s)   "
                 "chattering")
    lines.append("  chattering    Omega                  Omega                  clipped  highest   lowest   clipped     "
                 "mean |dOmega|  TV(p,q,r)")
    lines.append("                [rad/s]  [rpm]         [rad/s]  [rpm]         [s]      [rad/s]   [rad/s]  [s]         "
                 "[rad/s/ms]     [rad/s]")
    for name, fig in case.controllers.items():
        m = fig.metrics
        hi, lo = float(m.rotor_speed_max_rad_s), float(m.rotor_speed_min_rad_s)
        hi_flag = "ABOVE" if hi > rotor_range.max_rad_s + RANGE_TOLERANCE_RAD_S else "ok"
        lo_flag = "BELOW" if lo < rotor_range.min_rad_s - RANGE_TOLERANCE_RAD_S else "ok"
        lines.append(
            f"  {name:<10} {_f(hi, 1, 9)} {_f(hi * RPM_PER_RAD_S, 0, 6)} {hi_flag:<5}"
            f" {_f(lo, 1, 9)} {_f(lo * RPM_PER_RAD_S, 0, 6)} {lo_flag:<5}"
            f" {_f(m.time_clipped_s, 3, 8)} {_f(fig.rotor_speed_max_after_transient_rad_s, 1, 9)}"
            f" {_f(fig.rotor_speed_min_after_transient_rad_s, 1, 8)} {_f(fig.time_clipped_after_transient_s, 3, 8)}"
            f" {_f(m.rotor_speed_change_rad_s_per_ms, 3, 14)} {_f(m.body_rate_variation_rad_s, 1, 12)}"
        )
    lines.append("")
    lines.append(f"  Design rotor range {_speeds(rotor_range.min_rad_s, rotor_range.max_rad_s)}. Requested = what Eq. 7 "
                 "asks before clipping; negative = a negative Omega^2 (signed root).")
    lines.append(f"  conv. time: error below {CONVERGENCE_THRESHOLD_M:g} m from then to the end ('never': it does not stay "
                 f"below; 'unsettled (t)': below only for the last {MIN_SETTLED_S:g} s or less, not convergence). "
                 "steady state: over the second half of the window.")
    lines.append(f"  % |A|: of |A| = {amplitude:g} m/s^2" + (" (case (i) is undisturbed: the same |A| serves only as a scale)."
                                                            if not case.disturbed else "."))
    lines.append(f"  'max after {tr}' and 'at turns' (within {TURN_HALF_WINDOW_S:g} s of r2..r8) are taken against the "
                 "reference at every tick, like the other columns.")
    return "\n".join(lines)


def format_claims(claims: list[Claim]) -> str:
    width = max(len(c.verdict.value) for c in claims) + 2
    lines = ['Claims of the paper (docs/paper.md, "Claims to reproduce")']
    for c in claims:
        margin = f" (margin {c.margin_text})" if c.margin_text else ""
        lines.append(f"  {('[' + c.verdict.value + ']'):<{width}} {c.case}: {c.claim}{margin}")
        lines.append(f"  {'':<{width}}   {c.reason}")
        if c.rule:
            lines.append(f"  {'':<{width}}   rule: {c.rule}")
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
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.ndarray):
        return _json_safe(v.tolist())
    return v


def figures_as_dict(fig: ControllerFigures, window_s: float, amplitude: float = CASE_II_AMPLITUDE) -> dict[str, Any]:
    t = float(fig.metrics.convergence_time_s)
    return {
        "metrics": fig.metrics.as_dict(),
        "converged": bool(math.isfinite(t)),
        "settled": bool(math.isfinite(t) and window_s - t >= MIN_SETTLED_S),
        "steady_state_percent_of_A": float(fig.metrics.steady_state_percent_of(amplitude)),
        "steady_state_rms_m": fig.steady_state_rms_m,
        "convergence_time_by_threshold_s": fig.convergence_time_by_threshold_s,
        "max_error_after_transient_m": fig.max_error_after_transient_m,
        "max_error_after_transient_time_s": fig.max_error_after_transient_time_s,
        "max_error_at_turns_m": fig.max_error_at_turns_m,
        "max_error_at_turns_time_s": fig.max_error_at_turns_time_s,
        "max_error_between_turns_m": fig.max_error_between_turns_m,
        "rotor_speed_max_after_transient_rad_s": fig.rotor_speed_max_after_transient_rad_s,
        "rotor_speed_min_after_transient_rad_s": fig.rotor_speed_min_after_transient_rad_s,
        "time_clipped_after_transient_s": fig.time_clipped_after_transient_s,
        "lost": fig.lost,
        "wall_time_s": fig.wall_time_s,
    }


def case_as_dict(case: CaseResult, amplitude: float = CASE_II_AMPLITUDE) -> dict[str, Any]:
    return {
        "title": case.title, "disturbed": case.disturbed, "window_s": case.window_s, "mission_s": case.mission_s,
        "controllers": {name: figures_as_dict(fig, case.window_s, amplitude) for name, fig in case.controllers.items()},
    }


# ----- CLI ------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("out/compare"), help="output directory (default out/compare)")
    parser.add_argument("--json", action="store_true", help="print one JSON document instead of the text report")
    parser.add_argument("--monte-carlo", type=int, default=DEFAULT_MONTE_CARLO, metavar="N",
                        help=f"held-out vehicles per controller, flown in batches (default {DEFAULT_MONTE_CARLO}; 0: none)")
    parser.add_argument("--seed", type=int, default=HELD_OUT_SEED,
                        help=f"seed of the held-out draws (default {HELD_OUT_SEED}; never the tuner's training seed)")
    parser.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE, metavar="K",
                        help=f"vehicles per batch flight (default {DEFAULT_CHUNK_SIZE}; a batch costs mostly per tick, "
                             "so fewer, larger chunks are faster)")
    add_executor_arguments(parser)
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
    parser.add_argument("--no-sweeps", action="store_true", help="do not fly the frequency and amplitude sweeps")
    parser.add_argument("--no-ablation", action="store_true",
                        help="do not fly the ablation (the hybrid with an integral term, not in the paper)")
    parser.add_argument("--no-plots", action="store_true", help="do not write the PNG figures")
    parser.add_argument("--no-rerun", action="store_true", help="do not write compare.rrd")
    parser.add_argument("--no-report", action="store_true", help="do not write report.html")
    parser.add_argument("--rerun-stride", type=int, default=1, metavar="N",
                        help="keep every N-th 500 Hz tick in the recording (default 1: all)")


def run(args: argparse.Namespace) -> int:
    from gcs_tools.studies import report as report_module
    from gcs_tools.studies.study import StudyOptions, run_study

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        log(f"compare: --duration must be a positive number of seconds, got {args.duration}")
        return 2
    if args.monte_carlo < 0:
        log(f"compare: --monte-carlo must be >= 0, got {args.monte_carlo}")
        return 2
    if args.chunk_size < 1:
        log(f"compare: --chunk-size must be >= 1, got {args.chunk_size}")
        return 2
    try:
        executor = executor_from(args)
    except (ValueError, ExecutorUnavailableError) as exc:
        log(f"compare: {exc}")
        return 2
    if not (math.isfinite(args.mission_duration) and args.mission_duration > 0):
        log(f"compare: --mission-duration must be a positive number of seconds, got {args.mission_duration}")
        return 2
    try:
        options = StudyOptions(
            allocation=args.allocation, mission_duration_s=args.mission_duration, duration_s=args.duration,
            mixer_mode=args.mixer, monte_carlo=args.monte_carlo, seed=args.seed, chunk_size=args.chunk_size,
            executor=executor, sweeps=not args.no_sweeps, ablation=not args.no_ablation,
        )
    except ValueError as exc:
        log(f"compare: {exc}")
        return 2
    started = time.perf_counter()
    vehicle = load_vehicle()
    try:
        with opened(executor):  # one pool or cluster for the flights and the figures
            study = run_study(options, vehicle, log=log)
            for w in study.feasibility_warnings:  # always on stderr too, so that --json users see them
                log(f"compare: WARNING: {w} (peak thrust/weight {study.feasibility.peak_thrust_to_weight:.2f}, "
                    f"peak tilt {study.feasibility.peak_tilt_deg:.1f} deg)")

            out_dir: Path = args.out
            outputs = study.write_outputs(out_dir, plots=not args.no_plots, rerun=not args.no_rerun,
                                          rerun_stride=args.rerun_stride, log=log)
    except ExecutorUnavailableError as exc:
        log(f"compare: {exc}")
        return 2
    page = report_module.build(study)
    report_path = None
    if not args.no_report:
        t0 = time.perf_counter()
        report_path = report_module.write_html(page, out_dir / "report.html", images=outputs.plots)
        study.wall["report_s"] = time.perf_counter() - t0
        log(f"compare: report {report_path}")
    study.wall["total_s"] = time.perf_counter() - started
    if args.json:
        doc = study.as_dict()
        doc["outputs"] = {"plots": [str(p) for p in outputs.plots],
                          "rerun": str(outputs.rerun) if outputs.rerun else None,
                          "report": str(report_path) if report_path else None}
        doc["report"] = report_module.as_dict(page)
        doc["wall_time"] = dict(study.wall)
        print(json.dumps(_json_safe(doc), indent=2, allow_nan=False))
        return 130 if study.interrupted else 0
    print(report_module.render_text(study, page, outputs, report_path))
    return 130 if study.interrupted else 0
