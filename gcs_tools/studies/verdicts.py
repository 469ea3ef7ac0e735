"""The paper's claims under every reading it leaves open: holds, fails, or depends (and on which reading).

The paper never says at which threshold an error has "converged", what its "steady state" is, whether
the lift-off from the ground counts, how "|Delta| <= 3" lies on the axes, or whether its cases are
the only conditions that matter. compare's main reading (``compare.judge_claims`` on the nominal
flights) picks one answer to each; a :class:`Reading` changes one of them and judges the same rules
again on the figures that reading calls for:

- the convergence threshold 0.02, 0.05 or 0.2 m instead of 0.1 m (the convergence claims);
- the steady state as the RMS over the second half instead of its maximum (the hybrid's claim);
- the rotor figures after the lift-off phase (t >= 3 s) instead of over the whole flight;
- started in the air, hovering at the start point: no lift-off at all (every claim);
- |A| = 3 on each axis, (3, 3, 3), instead of along the diagonal (the case (ii) claims);
- out of sample: the held-out set's median and 95th-percentile flights instead of the nominal case
  (each controller's figure at that quantile of its vehicles; the case (ii) claims).

A claim **holds** or **fails** when every reading that bears on it agrees with the main one, and
**depends** otherwise (the readings that flip it are named); each cell keeps its margin (how far
the deciding figure is from flipping the verdict).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_tools.studies.claim_figures import CONVERGENCE_THRESHOLDS_M, TRANSIENT_S, ClaimFigures
from gcs_tools.studies.compare import (
    CASE_II_CLAIMS,
    CLAIM_KEYS,
    CaseResult,
    Claim,
    ControllerFigures,
    RotorRange,
    Verdict,
    judge_claims,
)
from gcs_tools.studies.metrics import FlightMetrics
from gcs_tools.studies.montecarlo import FleetFigures
from quadrotor.scenario import CASE_II_AMPLITUDE

ALL_CLAIMS = frozenset(CLAIM_KEYS)
CONVERGENCE_CLAIMS = frozenset(("hybrid_convergence", "gtc_convergence"))
ROTOR_CLAIMS = frozenset(("smc_range", "hybrid_steady_state"))
DEPENDS = "depends"


@dataclass(frozen=True)
class Reading:
    key: str
    label: str  # a column header
    description: str
    claims: frozenset[str]  # the claims whose figures it changes


BASELINE = Reading("baseline", "main reading",
                   "convergence below 0.1 m, steady state = max over the second half, rotors over the whole flight, "
                   "from the ground, |A| = 3 along the diagonal, the nominal cases", ALL_CLAIMS)
READINGS: tuple[Reading, ...] = (
    BASELINE,
    *(Reading(f"threshold_{t:g}", f"{t:g} m", f"convergence threshold {t:g} m", CONVERGENCE_CLAIMS)
      for t in CONVERGENCE_THRESHOLDS_M if t != 0.1),
    Reading("steady_rms", "SS = RMS", "steady state as the RMS over the second half", frozenset({"hybrid_steady_state"})),
    Reading("rotors_late", f"rotors t >= {TRANSIENT_S:g} s", f"rotor figures after the lift-off phase (t >= {TRANSIENT_S:g} s)",
            ROTOR_CLAIMS),
    Reading("air", "air start", "started hovering in the air at the start point: no lift-off", ALL_CLAIMS),
    Reading("per_axis", "|A| = 3 per axis", "the disturbance at full amplitude on each axis, A = (3, 3, 3)", CASE_II_CLAIMS),
    Reading("held_out_median", "held out, median", "out of sample: the held-out set's median flight per controller",
            CASE_II_CLAIMS),
    Reading("held_out_p95", "held out, p95", "out of sample: the held-out set's 95th-percentile flight per controller",
            CASE_II_CLAIMS),
)
READING_BY_KEY = {r.key: r for r in READINGS}


# ----- the figures each reading calls for ---------------------------------------------------

def with_threshold(case: CaseResult, threshold_m: float) -> CaseResult:
    """Convergence read at another threshold (from each controller's times by threshold)."""
    def read(fig: ControllerFigures) -> ControllerFigures:
        t = fig.convergence_time_by_threshold_s.get(threshold_m, math.nan)
        return dataclasses.replace(fig, metrics=dataclasses.replace(fig.metrics, convergence_time_s=t))

    return dataclasses.replace(case, controllers={n: read(f) for n, f in case.controllers.items()},
                               convergence_threshold_m=threshold_m)


def with_rms_steady_state(case: CaseResult) -> CaseResult:
    def read(fig: ControllerFigures) -> ControllerFigures:
        return dataclasses.replace(fig, metrics=dataclasses.replace(fig.metrics, steady_state_error_m=fig.steady_state_rms_m))

    return dataclasses.replace(case, controllers={n: read(f) for n, f in case.controllers.items()},
                               steady_state="RMS over the second half")


def with_late_rotors(case: CaseResult) -> CaseResult:
    def read(fig: ControllerFigures) -> ControllerFigures:
        m = dataclasses.replace(fig.metrics, rotor_speed_max_rad_s=fig.rotor_speed_max_after_transient_rad_s,
                                rotor_speed_min_rad_s=fig.rotor_speed_min_after_transient_rad_s,
                                time_clipped_s=fig.time_clipped_after_transient_s)
        return dataclasses.replace(fig, metrics=m)

    return dataclasses.replace(case, controllers={n: read(f) for n, f in case.controllers.items()},
                               rotor_window=f"after the lift-off phase (t >= {TRANSIENT_S:g} s)")


def flight_of(template: CaseResult, fleets: Mapping[str, FleetFigures], index: int) -> CaseResult:
    """``template``'s case with each controller's figures from flight ``index`` of its batch."""
    return dataclasses.replace(template, controllers={
        name: ControllerFigures.of(*fleet.at(index), wall_time_s=fleet.wall_time_s) for name, fleet in fleets.items()
        if name in template.controllers})


def quantile_flight(template: CaseResult, fleets: Mapping[str, FleetFigures], q: float) -> CaseResult:
    """``template``'s case with each controller's figures at quantile ``q`` of its vehicles (each figure apart)."""
    return dataclasses.replace(template, controllers={
        name: ControllerFigures.of(*_quantile_figures(fleet, q)) for name, fleet in fleets.items()
        if name in template.controllers})


def _q(values: Any, q: float) -> float:
    v = np.asarray(values, dtype=float).ravel()
    v = v[~np.isnan(v)]
    if len(v) == 0:
        return math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(np.quantile(v, q, method="inverted_cdf"))  # an actual sample: inf stays inf


def _quantile_figures(fleet: FleetFigures, q: float) -> tuple[FlightMetrics, ClaimFigures]:
    m, c = fleet.metrics, fleet.claims
    metrics = dataclasses.replace(m, **{f.name: _q(getattr(m, f.name), q) for f in dataclasses.fields(m)
                                        if f.name != "faults"})
    claims = dataclasses.replace(
        c, convergence_time_s={k: _q(v, q) for k, v in c.convergence_time_s.items()},
        **{f.name: (_q(getattr(c, f.name), q) if f.name != "lost" else bool(_q(c.lost, q) > 0.5))
           for f in dataclasses.fields(c) if f.name not in ("window_s", "convergence_time_s")})
    return metrics, claims


@dataclass(frozen=True)
class ReadingFlights:
    """What compare flew for the readings: the nominal cases and, when flown, the other flights (batches)."""

    case_i: CaseResult
    case_ii: CaseResult
    air: Mapping[str, FleetFigures] | None = None  # flight 0: case (i) from the air, flight 1: case (ii)
    per_axis: Mapping[str, FleetFigures] | None = None  # flight 0: case (ii) with A = (3, 3, 3)
    held_out: Mapping[str, FleetFigures] | None = None  # the held-out vehicles

    def cases(self, reading: Reading) -> tuple[CaseResult, CaseResult] | None:
        """(case (i), case (ii)) as ``reading`` reads them; None when its flights were not flown."""
        i, ii = self.case_i, self.case_ii
        k = reading.key
        if k == "baseline":
            return i, ii
        if k.startswith("threshold_"):
            t = float(k.removeprefix("threshold_"))
            return with_threshold(i, t), with_threshold(ii, t)
        if k == "steady_rms":
            return i, with_rms_steady_state(ii)
        if k == "rotors_late":
            return with_late_rotors(i), with_late_rotors(ii)
        if k == "air":
            return None if self.air is None else (flight_of(i, self.air, 0), flight_of(ii, self.air, 1))
        if k == "per_axis":
            return None if self.per_axis is None else (i, flight_of(ii, self.per_axis, 0))
        if k.startswith("held_out_"):
            q = 0.5 if k.endswith("median") else 0.95
            return None if not self.held_out else (i, quantile_flight(ii, self.held_out, q))
        raise ValueError(f"unknown reading {k!r}")


# ----- the verdict table --------------------------------------------------------------------

@dataclass(frozen=True)
class ClaimVerdict:
    """One claim under every reading: the main verdict, each reading's, and what they add up to."""

    key: str
    case: str
    claim: str
    main: Claim
    cells: dict[str, Claim | None]  # reading key -> its judgement (None: the reading does not bear on it, or not flown)
    overall: str  # holds, fails, depends, cannot be judged
    flips: tuple[str, ...]  # labels of the readings whose verdict differs from the main one

    def as_dict(self) -> dict[str, Any]:
        return {"key": self.key, "case": self.case, "claim": self.claim, "overall": self.overall,
                "flipped_by": list(self.flips), "main": self.main.as_dict(),
                "readings": {k: (c.as_dict() if c is not None else None) for k, c in self.cells.items()}}


def overall_verdict(main: Claim, others: Mapping[str, Claim | None]) -> tuple[str, tuple[str, ...]]:
    """holds / fails as the main verdict when every judged reading agrees, else depends (with the flips)."""
    if main.verdict is Verdict.CANNOT_JUDGE:
        return Verdict.CANNOT_JUDGE.value, ()
    flips = tuple(READING_BY_KEY[k].label for k, c in others.items()
                  if c is not None and c.verdict is not Verdict.CANNOT_JUDGE and c.verdict is not main.verdict)
    return (DEPENDS if flips else main.verdict.value), flips


@dataclass(frozen=True)
class VerdictTable:
    readings: tuple[Reading, ...]  # those flown, the main one first
    rows: tuple[ClaimVerdict, ...]  # one per claim, in the paper's order

    def as_dict(self) -> dict[str, Any]:
        return {"readings": [{"key": r.key, "label": r.label, "description": r.description,
                              "claims": sorted(r.claims)} for r in self.readings],
                "claims": [v.as_dict() for v in self.rows]}


def judge_readings(flights: ReadingFlights, rotor_range: RotorRange, amplitude_m_s2: float = CASE_II_AMPLITUDE,
                   readings: tuple[Reading, ...] = READINGS,
                   judge: Callable[..., list[Claim]] = judge_claims) -> VerdictTable:
    """Every claim under every reading whose flights were flown (module docstring)."""
    judged: dict[str, dict[str, Claim]] = {}
    for reading in readings:
        cases = flights.cases(reading)
        if cases is not None:
            judged[reading.key] = {c.key: c for c in judge(*cases, rotor_range, amplitude_m_s2)}
    flown = tuple(r for r in readings if r.key in judged)
    main = judged[BASELINE.key]
    rows = []
    for key in CLAIM_KEYS:
        claim = main[key]
        cells = {r.key: (judged[r.key][key] if key in r.claims else None) for r in flown if r is not BASELINE}
        overall, flips = overall_verdict(claim, cells)
        rows.append(ClaimVerdict(key, claim.case, claim.claim, claim, cells, overall, flips))
    return VerdictTable(flown, tuple(rows))


def verdict_cell(claim: Claim | None) -> str:
    """A table cell: the verdict and its margin ('n/a' where the reading does not bear on the claim)."""
    if claim is None:
        return "n/a"
    short = {Verdict.HOLDS: "holds", Verdict.FAILS: "fails", Verdict.CANNOT_JUDGE: "cannot judge"}[claim.verdict]
    margin = claim.margin_text
    return f"{short} ({margin})" if margin and claim.verdict is not Verdict.CANNOT_JUDGE else short


def format_verdicts(table: VerdictTable) -> str:
    """The claims under every reading, as text: the overall verdict per claim, then one line per reading."""
    readings = table.readings
    lines = ["Claims under every reading (gcs_tools/studies/verdicts.py; margins: how far from flipping)"]
    for v in table.rows:
        flips = f" - flipped by: {', '.join(v.flips)}" if v.flips else ""
        lines.append(f"  [{v.overall}] {v.case}: {v.claim}{flips}")
        lines.append(f"      {'main reading':<22} {verdict_cell(v.main)}")
        for r in readings:
            if r is BASELINE:
                continue
            cell = v.cells.get(r.key)
            if cell is not None:
                lines.append(f"      {r.label:<22} {verdict_cell(cell)}")
    lines.append("  readings: " + "; ".join(f"{r.label}: {r.description}" for r in readings))
    return "\n".join(lines)
