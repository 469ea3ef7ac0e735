"""Tests of gcs_tools.studies.verdicts: each claim under each reading, on constructed numbers.

A verdict flips exactly where the reading changes the figure it rests on, and an overall verdict
says "depends" naming the reading that flips it; the margins say how far each is from flipping.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from test_compare import metrics  # a well-behaved flight's figures, fields overridden

from gcs_tools.studies import verdicts as vd
from gcs_tools.studies.claim_figures import ClaimFigures
from gcs_tools.studies.compare import CaseResult, ControllerFigures, RotorRange, Verdict, judge_claims
from gcs_tools.studies.metrics import FlightMetrics
from gcs_tools.studies.montecarlo import FleetFigures

RANGE = RotorRange(0.0, 400.0)
MISSION_S = 25.0
THRESHOLDS = (0.02, 0.05, 0.1, 0.2)




def figures(m: FlightMetrics | None = None, conv: dict[float, float] | None = None, **overrides) -> ControllerFigures:
    m = m or metrics()
    base = dict(max_error_after_transient_m=0.05, max_error_after_transient_time_s=4.0, max_error_at_turns_m=0.05,
                max_error_at_turns_time_s=5.0, max_error_between_turns_m=0.05,
                rotor_speed_max_after_transient_rad_s=370.0, rotor_speed_min_after_transient_rad_s=200.0,
                steady_state_rms_m=0.03, time_clipped_after_transient_s=0.0,
                convergence_time_by_threshold_s=conv or {t: float(m.convergence_time_s) for t in THRESHOLDS})
    base.update(overrides)
    return ControllerFigures(m, **base)


def case(key: str, controllers: dict[str, ControllerFigures]) -> CaseResult:
    title = {"case_i": "Case (i)", "case_ii": "Case (ii)"}[key]
    return CaseResult(key, title, key == "case_ii", MISSION_S, MISSION_S, controllers,
                      (0.0, 5.0, 7.6, 10.3, 12.3, 14.6, 16.4, 18.9, 25.0))


def paper_like() -> tuple[CaseResult, CaseResult]:
    """Every claim holds under the main reading."""
    case_i = case("case_i", {
        "pid": figures(metrics(convergence_time_s=math.inf), max_error_at_turns_m=0.5),
        "geometric": figures(metrics(convergence_time_s=12.0)),
        "smc": figures(metrics(rotor_speed_change_rad_s_per_ms=3.0, body_rate_variation_rad_s=800.0)),
        "hybrid": figures(metrics(convergence_time_s=6.0)),
    })
    case_ii = case("case_ii", {
        "pid": figures(max_error_after_transient_m=1.8),
        "geometric": figures(),
        "smc": figures(metrics(rotor_speed_max_rad_s=450.0, body_rate_variation_rad_s=700.0),
                       rotor_speed_max_after_transient_rad_s=450.0),
        "hybrid": figures(metrics(steady_state_error_m=0.15)),  # 5 % of |A| = 3
    })
    return case_i, case_ii


def row(table: vd.VerdictTable, key: str) -> vd.ClaimVerdict:
    return next(r for r in table.rows if r.key == key)


def test_every_claim_holds_when_no_reading_disagrees():
    # GIVEN paper-like figures and only the readings computed from the nominal flights
    table = vd.judge_readings(vd.ReadingFlights(*paper_like()), RANGE)
    # THEN every claim holds overall, nothing flips it, and the readings flown are named
    assert [r.overall for r in table.rows] == ["holds"] * 8
    assert all(not r.flips for r in table.rows)
    assert [r.key for r in table.readings] == ["baseline", "threshold_0.02", "threshold_0.05", "threshold_0.2",
                                               "steady_rms", "rotors_late"]


def test_a_convergence_that_holds_only_at_loose_thresholds_depends_on_the_threshold():
    # GIVEN a hybrid whose error stays below 0.1 m from 6 s but below 0.05 m only from 11 s and never below 0.02 m
    case_i, case_ii = paper_like()
    hybrid = figures(metrics(convergence_time_s=6.0), conv={0.02: math.inf, 0.05: 11.0, 0.1: 6.0, 0.2: 4.0})
    case_i = dataclasses.replace(case_i, controllers={**case_i.controllers, "hybrid": hybrid})
    table = vd.judge_readings(vd.ReadingFlights(case_i, case_ii), RANGE)
    hyb = row(table, "hybrid_convergence")
    # THEN it depends, flipped by the 0.02 and 0.05 m readings, with the margins to the 9.75 s limit
    assert hyb.overall == "depends" and set(hyb.flips) == {"0.02 m", "0.05 m"}
    assert hyb.main.verdict is Verdict.HOLDS and hyb.main.margin == 9.75 - 6.0
    assert hyb.cells["threshold_0.05"].margin == 9.75 - 11.0 and hyb.cells["threshold_0.2"].verdict is Verdict.HOLDS
    assert "0.05 m" in hyb.cells["threshold_0.05"].rule and "one-sided" in hyb.main.rule
    # AND GTC's claim (converging after the hybrid) is judged at each threshold too: at 0.2 m the hybrid's 4 s
    # keeps it holding, at 0.02 m the hybrid never converges
    assert row(table, "gtc_convergence").cells["threshold_0.2"].verdict is Verdict.HOLDS
    assert row(table, "pid_turns").cells["threshold_0.02"] is None  # n/a: the threshold does not bear on it


def test_the_steady_state_as_rms_can_save_a_claim_the_maximum_fails():
    # GIVEN a hybrid whose steady-state maximum is 8 % of |A| (a peak in the landing) but whose RMS is 3 %
    case_i, case_ii = paper_like()
    hybrid = figures(metrics(steady_state_error_m=0.24), steady_state_rms_m=0.09)
    case_ii = dataclasses.replace(case_ii, controllers={**case_ii.controllers, "hybrid": hybrid})
    v = row(vd.judge_readings(vd.ReadingFlights(case_i, case_ii), RANGE), "hybrid_steady_state")
    # THEN it fails under the main reading and holds as RMS: it depends on the steady-state reading
    assert v.main.verdict is Verdict.FAILS and v.cells["steady_rms"].verdict is Verdict.HOLDS
    assert v.overall == "depends" and v.flips == ("SS = RMS",)
    assert math.isclose(v.main.margin, 6.6 - 8.0) and math.isclose(v.cells["steady_rms"].margin, 6.6 - 3.0)
    assert "RMS over the second half" in v.cells["steady_rms"].rule


def test_rotors_after_the_lift_off_flip_a_range_claim():
    # GIVEN SMC asking 450 rad/s at the lift-off only (370 rad/s after 3 s)
    case_i, case_ii = paper_like()
    smc = dataclasses.replace(case_ii.controllers["smc"], rotor_speed_max_after_transient_rad_s=370.0)
    case_ii = dataclasses.replace(case_ii, controllers={**case_ii.controllers, "smc": smc})
    v = row(vd.judge_readings(vd.ReadingFlights(case_i, case_ii), RANGE), "smc_range")
    # THEN it leaves the range over the whole flight, not after the lift-off: depends on that reading
    assert v.main.verdict is Verdict.HOLDS and v.main.margin == 50.0
    assert v.cells["rotors_late"].verdict is Verdict.FAILS and v.cells["rotors_late"].margin == -30.0
    assert v.overall == "depends" and "rotors t >= 3 s" in v.flips


def test_a_dip_below_the_threshold_at_the_end_is_not_a_convergence():
    # GIVEN a hybrid error that gets below 0.1 m only at 24.3 s (0.7 s before the end)
    case_i, case_ii = paper_like()
    hybrid = figures(metrics(convergence_time_s=24.3))
    case_i = dataclasses.replace(case_i, controllers={**case_i.controllers, "hybrid": hybrid})
    claim = judge_claims(case_i, case_ii, RANGE, 3.0)[0]
    # THEN the claim fails and says that it does not settle, not that it converges at 24.3 s
    assert claim.verdict is Verdict.FAILS
    assert "does not settle" in claim.reason and "24.30" in claim.reason and "converges at" not in claim.reason


def _fleet(values: dict[str, np.ndarray], n: int, **metric_overrides) -> FleetFigures:
    """n flights with the paper-like figures, some of them per flight."""
    m = metrics(**{k: np.full(n, v) if np.ndim(v) == 0 else v for k, v in metric_overrides.items()})
    c = ClaimFigures(MISSION_S, {t: np.full(n, 3.0) for t in THRESHOLDS}, np.full(n, 0.05), np.full(n, 0.03),
                     values.get("max_error_after_transient_m", np.full(n, 0.05)), np.full(n, 4.0), np.full(n, 0.05),
                     np.full(n, 5.0), np.full(n, 0.05), np.full(n, 370.0), np.full(n, 200.0), np.zeros(n), np.zeros(n, bool))
    return FleetFigures(m, c)


def test_out_of_sample_and_per_axis_readings_come_from_their_flights():
    # GIVEN held-out flights where PID's max error is 0.2..1.0 m (median 0.6, p95 1.0) and a per-axis flight
    # where it reaches 2.5 m; the nominal case (ii) has 1.8 m
    case_i, case_ii = paper_like()
    n = 21
    pid_errors = np.linspace(0.2, 1.0, n)
    held = {name: _fleet({}, n) for name in ("geometric", "smc", "hybrid")}
    held["pid"] = _fleet({"max_error_after_transient_m": pid_errors}, n)
    per_axis = {name: _fleet({}, 1) for name in ("geometric", "smc", "hybrid")}
    per_axis["pid"] = _fleet({"max_error_after_transient_m": np.array([2.5])}, 1)
    flights = vd.ReadingFlights(case_i, case_ii, per_axis=per_axis, held_out=held)
    v = row(vd.judge_readings(flights, RANGE), "pid_error")
    # THEN PID's claim holds nominal and per axis, fails out of sample: it depends on the held-out readings
    assert v.main.verdict is Verdict.HOLDS and v.cells["per_axis"].verdict is Verdict.HOLDS
    assert math.isclose(v.cells["per_axis"].margin, 1.0)
    assert v.cells["held_out_median"].verdict is Verdict.FAILS
    assert math.isclose(v.cells["held_out_median"].margin, 0.6 - 1.5)
    assert math.isclose(v.cells["held_out_p95"].margin, 0.96 - 1.5)
    assert set(v.flips) == {"held out, median", "held out, p95"} and v.overall == "depends"
    # AND the case (i) claims are not read out of sample
    assert row(vd.judge_readings(flights, RANGE), "hybrid_convergence").cells["held_out_median"] is None


def test_air_start_reading_uses_the_air_flights_of_both_cases():
    # GIVEN air flights where the hybrid converges at 15 s in case (i) (later than from the ground)
    case_i, case_ii = paper_like()
    air = {name: _fleet({}, 2) for name in ("pid", "geometric", "smc", "hybrid")}
    late = air["hybrid"].claims.convergence_time_s
    m = dataclasses.replace(air["hybrid"].metrics, convergence_time_s=np.array([15.0, 3.0]))
    air["hybrid"] = FleetFigures(m, dataclasses.replace(air["hybrid"].claims, convergence_time_s={
        t: np.array([15.0, 3.0]) for t in late}))
    table = vd.judge_readings(vd.ReadingFlights(case_i, case_ii, air=air), RANGE)
    # THEN the hybrid's convergence claim fails from the air and the verdict depends on the start
    v = row(table, "hybrid_convergence")
    assert v.cells["air"].verdict is Verdict.FAILS and "air start" in v.flips
    assert "air" in [r.key for r in table.readings]


def test_cells_and_text_show_verdict_margin_and_not_applicable():
    table = vd.judge_readings(vd.ReadingFlights(*paper_like()), RANGE)
    hyb = row(table, "hybrid_convergence")
    assert vd.verdict_cell(hyb.main) == "holds (+3.75 s)"
    assert vd.verdict_cell(None) == "n/a"
    text = vd.format_verdicts(table)
    assert "[holds] case (i): hybrid error converges" in text and "0.02 m" in text
