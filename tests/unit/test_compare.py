"""Tests of gcs_tools.studies.compare (claim verdicts, end to end), gcs_tools.studies.montecarlo and gcs_tools.studies.recording.

The end-to-end runs fly only the first seconds of the mission (``--duration``), so the whole file
takes seconds, not the minutes of the full comparison.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fcu.core.controllers import CONTROLLER_NAMES
from gcs_tools.studies import compare, montecarlo
from gcs_tools.studies.compare import CaseResult, ControllerFigures, RotorRange, Verdict, judge_claims
from gcs_tools.studies.metrics import FlightMetrics

SHORT_S = 3.0  # end-to-end flight time: the take-off transient only
RANGE = RotorRange(0.0, 400.0)
MISSION_S = 25.0


# ----- hand-made figures ----------------------------------------------------------------------


def metrics(**overrides: float) -> FlightMetrics:
    """A well-behaved flight (converges at 3 s, small errors, rotors in range); override fields."""
    base = dict(
        convergence_time_s=3.0, rms_error_after_convergence_m=0.01, max_error_after_convergence_m=0.05,
        steady_state_error_m=0.05, max_error_m=2.83, itae_m_s2=5.0, rotor_speed_max_rad_s=380.0,
        rotor_speed_min_rad_s=150.0, time_clipped_s=0.0, rotor_speed_change_rad_s_per_ms=0.2,
        body_rate_variation_rad_s=80.0,
    )
    base.update(overrides)
    return FlightMetrics(**base)


def figures(m: FlightMetrics | None = None, **overrides: float) -> ControllerFigures:
    base = dict(max_error_after_transient_m=0.05, max_error_after_transient_time_s=4.0, max_error_at_turns_m=0.05,
                max_error_at_turns_time_s=5.0, max_error_between_turns_m=0.05,
                rotor_speed_max_after_transient_rad_s=370.0, rotor_speed_min_after_transient_rad_s=200.0)
    base.update(overrides)
    return ControllerFigures(m or metrics(), **base)


def case(key: str, controllers: dict[str, ControllerFigures], window_s: float = MISSION_S) -> CaseResult:
    title = {"case_i": "Case (i)", "case_ii": "Case (ii)"}[key]
    return CaseResult(key, title, key == "case_ii", window_s, MISSION_S, controllers,
                      (0.0, 5.0, 7.6, 10.3, 12.3, 14.6, 16.4, 18.9, 25.0))


def paper_like(window_s: float = MISSION_S) -> tuple[CaseResult, CaseResult]:
    """Figures the way the paper tells it: every claim should hold."""
    case_i = case("case_i", {
        "pid": figures(metrics(convergence_time_s=math.inf), max_error_at_turns_m=0.5, max_error_after_transient_m=0.5),
        "geometric": figures(metrics(convergence_time_s=12.0)),
        "smc": figures(metrics(rotor_speed_change_rad_s_per_ms=3.0, body_rate_variation_rad_s=800.0)),
        "hybrid": figures(metrics(convergence_time_s=6.0)),
    }, window_s)
    case_ii = case("case_ii", {
        "pid": figures(metrics(convergence_time_s=math.inf), max_error_after_transient_m=1.8),
        "geometric": figures(),
        "smc": figures(metrics(rotor_speed_max_rad_s=450.0, body_rate_variation_rad_s=700.0)),
        "hybrid": figures(metrics(steady_state_error_m=0.15)),  # 5 % of |A| = 3
    }, window_s)
    return case_i, case_ii


def contrary() -> tuple[CaseResult, CaseResult]:
    """Figures that contradict every claim."""
    case_i = case("case_i", {
        "pid": figures(max_error_at_turns_m=0.08),
        "geometric": figures(metrics(convergence_time_s=2.0)),
        "smc": figures(metrics(rotor_speed_change_rad_s_per_ms=0.25, body_rate_variation_rad_s=90.0)),
        "hybrid": figures(metrics(convergence_time_s=math.inf, rms_error_after_convergence_m=math.nan)),
    })
    case_ii = case("case_ii", {
        "pid": figures(max_error_after_transient_m=1.0),
        "geometric": figures(),
        "smc": figures(metrics(body_rate_variation_rad_s=90.0)),
        "hybrid": figures(metrics(steady_state_error_m=0.3, rotor_speed_max_rad_s=581.0)),
    })
    return case_i, case_ii


def verdicts(claims: list[compare.Claim]) -> list[Verdict]:
    return [c.verdict for c in claims]


# ----- the claim verdicts ---------------------------------------------------------------------


def test_claims_hold_on_paper_like_figures():
    # GIVEN figures as the paper describes them WHEN judged
    claims = judge_claims(*paper_like(), RANGE, 3.0)
    # THEN all eight claims hold, each with a reason quoting numbers
    assert len(claims) == 8
    assert verdicts(claims) == [Verdict.HOLDS] * 8, [c.reason for c in claims if c.verdict is not Verdict.HOLDS]
    assert "6.00 s" in claims[0].reason and "6.5" in claims[0].reason
    assert all(any(ch.isdigit() for ch in c.reason) for c in claims)


def test_claims_fail_on_contrary_figures():
    # GIVEN figures contradicting the paper WHEN judged
    claims = judge_claims(*contrary(), RANGE, 3.0)
    # THEN every claim fails, and the reasons say why
    assert verdicts(claims) == [Verdict.FAILS] * 8, [(c.claim, c.reason) for c in claims if c.verdict is not Verdict.FAILS]
    by_claim = {c.claim: c.reason for c in claims}
    gtc = next(r for k, r in by_claim.items() if k.startswith("GTC"))
    assert "2.00 s" in gtc and "not slower" in gtc
    hybrid_ss = next(r for k, r in by_claim.items() if k.startswith("hybrid steady"))
    assert "10.0 %" in hybrid_ss and "outside" in hybrid_ss


def test_short_window_cannot_judge_what_it_does_not_cover():
    # GIVEN paper-like figures from a 4 s window of the 25 s mission
    claims = judge_claims(*paper_like(window_s=4.0), RANGE, 3.0)
    result = {c.claim: c.verdict for c in claims}
    # THEN what a short window can show still holds: PID above 1.5 m, SMC out of range
    assert result["PID error above 1.5 m"] is Verdict.HOLDS
    assert result["SMC rotor speeds leave the design range"] is Verdict.HOLDS
    # AND convergence, turns, chattering and steady state cannot be judged, saying why
    for c in claims:
        if c.claim not in ("PID error above 1.5 m", "SMC rotor speeds leave the design range"):
            assert c.verdict is Verdict.CANNOT_JUDGE, c.claim
            assert "4.0 s of the 25.0 s" in c.reason


def test_short_window_does_not_fail_a_claim_it_cannot_refute():
    # GIVEN case (ii) in a 4 s window where PID is still below 1.5 m and SMC still in range
    case_i, case_ii = paper_like(window_s=4.0)
    controllers = dict(case_ii.controllers)
    controllers["pid"] = figures(max_error_after_transient_m=0.9)
    controllers["smc"] = figures()
    case_ii = dataclasses.replace(case_ii, controllers=controllers)
    result = {c.claim: c.verdict for c in judge_claims(case_i, case_ii, RANGE, 3.0)}
    # THEN neither is called failed: the rest of the mission could still show them
    assert result["PID error above 1.5 m"] is Verdict.CANNOT_JUDGE
    assert result["SMC rotor speeds leave the design range"] is Verdict.CANNOT_JUDGE


def test_window_before_the_transient_ends_cannot_judge_pid_error():
    # GIVEN a window too short to have any sample after the 3 s transient (figures NaN)
    case_i, case_ii = paper_like(window_s=2.0)
    controllers = {**case_ii.controllers, "pid": figures(max_error_after_transient_m=math.nan)}
    claims = judge_claims(case_i, dataclasses.replace(case_ii, controllers=controllers), RANGE, 3.0)
    # THEN the PID claim cannot be judged
    assert next(c for c in claims if c.claim.startswith("PID error above")).verdict is Verdict.CANNOT_JUDGE


def test_missing_controller_cannot_be_judged():
    # GIVEN case (i) without the hybrid WHEN judged
    case_i, case_ii = paper_like()
    case_i = dataclasses.replace(case_i, controllers={k: v for k, v in case_i.controllers.items() if k != "hybrid"})
    claims = judge_claims(case_i, case_ii, RANGE, 3.0)
    # THEN every case (i) claim needing the hybrid cannot be judged and names it; case (ii) is unaffected
    for c in claims[:4]:
        assert c.verdict is Verdict.CANNOT_JUDGE and "hybrid not flown" in c.reason
    assert verdicts(claims[4:]) == [Verdict.HOLDS] * 4


def test_hybrid_steady_state_needs_both_parts():
    # GIVEN a small steady-state error but one requested rotor speed above the design range
    case_i, case_ii = paper_like()
    controllers = {**case_ii.controllers, "hybrid": figures(metrics(steady_state_error_m=0.15, rotor_speed_max_rad_s=401.0))}
    claim = judge_claims(case_i, dataclasses.replace(case_ii, controllers=controllers), RANGE, 3.0)[-1]
    # THEN the claim fails, and the reason says the error part was met
    assert claim.verdict is Verdict.FAILS
    assert "5.0 % of |A|" in claim.reason and "(below 6.6 %)" in claim.reason and "outside" in claim.reason


def test_hybrid_convergence_tolerance():
    # GIVEN hybrid convergence times around the paper's 6.5 s WHEN judged
    def verdict(t: float) -> Verdict:
        case_i, case_ii = paper_like()
        controllers = {**case_i.controllers, "hybrid": figures(metrics(convergence_time_s=t))}
        return judge_claims(dataclasses.replace(case_i, controllers=controllers), case_ii, RANGE, 3.0)[0].verdict

    # THEN sooner and up to 1.5 x 6.5 s holds, later fails
    assert verdict(3.3) is Verdict.HOLDS
    assert verdict(9.7) is Verdict.HOLDS
    assert verdict(9.8) is Verdict.FAILS


# ----- end to end -----------------------------------------------------------------------------


def _run(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str]:
    parser = argparse.ArgumentParser()
    compare.add_arguments(parser)
    code = compare.run(parser.parse_args(argv))
    return code, capsys.readouterr().out


@pytest.fixture(autouse=True)
def _quiet_rerun(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Keep any rerun config, analytics queue or cache out of the user's home (docs/field-notes.md)."""
    base = tmp_path_factory.mktemp("xdg")
    for var in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(var, str(base / var.lower()))


@pytest.mark.slow
def test_compare_end_to_end_writes_figures_recording_report_and_text(tmp_path: Path, capsys: pytest.CaptureFixture):
    # GIVEN a short budget WHEN compare runs with figures, recording and report, on two worker processes
    out = tmp_path / "compare"
    code, text = _run(["--duration", str(SHORT_S), "--monte-carlo", "8", "--workers", "2", "--out", str(out)], capsys)
    # THEN it succeeds and prints both tables, every controller, every claim and every reading
    assert code == 0
    for needle in ("Case (i)", "Case (ii)", "Feasibility", "Claims of the paper", "Claims under every reading",
                   "Monte Carlo (held out): 8 of 8", *CONTROLLER_NAMES):
        assert needle in text
    assert text.count("[cannot be judged]") >= 6  # 3 s cannot show convergence, turns, steady state
    # AND 7 paper figures per case, the sliding variables per case and the held-out distribution, each a real image
    # (no sweep figure: a 3 s window ends with the transient, before any sweep figure exists)
    pngs = sorted(out.glob("*.png"))
    names = {p.name for p in pngs}
    assert len([n for n in names if "_fig" in n]) == 14
    assert {p.name.split("_fig")[0] for p in pngs if "_fig" in p.name} == {"case_i", "case_ii"}
    assert {"case_i_sliding_variables.png", "case_ii_sliding_variables.png", "held_out_distribution.png"} <= names
    for p in pngs:
        assert p.stat().st_size > 20_000
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # AND the report embeds every one of them
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(pngs)
    # AND the recording holds a subtree per case and controller, in the autopilot's layout (fcu.rerun.layout)
    from rerun.chunk import RrdReader

    rrd = out / "compare.rrd"
    temporal = {chunk.entity_path for chunk in RrdReader(rrd).stream() if not chunk.is_static}
    for key in ("case_i", "case_ii"):
        for name in CONTROLLER_NAMES:
            for leaf in ("world/vehicle", "world/path", "world/desired", "world/desired_path", "error/position",
                         "euler", "body_rate", "rotors", "rotors/requested", "wrench/thrust", "wrench/torque",
                         "disturbance"):
                assert f"/{key}/{name}/{leaf}" in temporal, (key, name, leaf)
            # S and phi only for the sliding-mode laws; no desired velocity is recorded in-process
            assert (f"/{key}/{name}/sliding/position" in temporal) == (name in ("smc", "hybrid"))
            assert f"/{key}/{name}/error/velocity" not in temporal


def test_compare_json_has_four_controllers_in_two_cases(tmp_path: Path, capsys: pytest.CaptureFixture):
    # GIVEN --json on a short budget without outputs WHEN compare runs
    code, text = _run(["--duration", str(SHORT_S), "--json", "--no-plots", "--no-rerun", "--no-report",
                       "--monte-carlo", "4", "--workers", "1", "--out", str(tmp_path)], capsys)
    # THEN stdout is one strict JSON document (no NaN / Infinity)
    assert code == 0
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert set(doc["cases"]) == {"case_i", "case_ii"}
    for c in doc["cases"].values():
        assert set(c["controllers"]) == set(CONTROLLER_NAMES)
        assert c["window_s"] == SHORT_S
        for fig in c["controllers"].values():
            assert "convergence_time_s" in fig["metrics"] and "wall_time_s" in fig
            assert set(fig["convergence_time_by_threshold_s"]) == {"0.02", "0.05", "0.1", "0.2"}
    assert len(doc["claims"]) == 8
    assert {c["verdict"] for c in doc["claims"]} <= {v.value for v in Verdict}
    assert all(c["rule"] for c in doc["claims"])
    # AND the claims under every reading, the held-out set, the sweeps and the ablation are there
    assert [v["key"] for v in doc["verdicts"]["claims"]] == list(compare.CLAIM_KEYS)
    assert {r["key"] for r in doc["verdicts"]["readings"]} >= {"baseline", "air", "per_axis", "held_out_median"}
    assert doc["monte_carlo"]["vehicles"] == 4 and set(doc["monte_carlo"]["controllers"]) >= set(CONTROLLER_NAMES)
    assert set(doc["sweeps"]) == {"frequency", "amplitude"}
    assert doc["ablation"]["not_in_the_paper"] is True
    # the wall time adds up: each controller's flight time filled in (0.0 is the field's default), the flights
    # within the total; no output was made, so none is timed
    walls = doc["wall_time"]
    assert all(fig["wall_time_s"] > 0.0 for c in doc["cases"].values() for fig in c["controllers"].values())
    assert 0.0 < walls["flights_s"] <= walls["total_s"]
    assert not {"plots_s", "recording_s", "report_s"} & set(walls)
    assert doc["feasibility"]["warnings"] == []
    assert doc["outputs"] == {"plots": [], "rerun": None, "report": None}
    assert not list(tmp_path.iterdir())


def test_compare_report_holds_what_the_json_holds(tmp_path: Path, capsys: pytest.CaptureFixture):
    # GIVEN --json with the report on (no figures) WHEN compare runs
    code, text = _run(["--duration", str(SHORT_S), "--json", "--no-plots", "--no-rerun", "--monte-carlo", "4",
                       "--workers", "1", "--no-ablation", "--out", str(tmp_path)], capsys)
    assert code == 0
    doc = json.loads(text)
    page = (tmp_path / "report.html").read_text()
    # THEN the page holds every table of the JSON's report, cell by cell, and nothing from outside itself
    import html

    tables = [t for s in doc["report"]["sections"] for t in s["tables"]]
    assert {t["key"] for t in tables} >= {"claims", "readings", "case_i_tracking", "case_ii_rotors", "held_out"}
    for t in tables:
        assert html.escape(t["title"]) in page
        for cell in [*t["columns"], *(c for r in t["rows"] for c in r)]:
            assert html.escape(cell) in page, (t["key"], cell)
    assert "http://" not in page and "https://" not in page and "<script" not in page
    assert doc["outputs"]["report"] == str(tmp_path / "report.html")
    assert "ablation" not in {s["key"] for s in doc["report"]["sections"]}


def test_compare_refuses_the_training_seed_for_the_held_out_set(tmp_path: Path, capsys: pytest.CaptureFixture):
    from gcs_tools.studies.conditions import TRAINING_SEED

    parser = argparse.ArgumentParser()
    compare.add_arguments(parser)
    assert compare.run(parser.parse_args(["--duration", "1", "--seed", str(TRAINING_SEED), "--out", str(tmp_path)])) == 2
    assert "training seed" in capsys.readouterr().err


# ----- Monte Carlo ----------------------------------------------------------------------------


def test_quantiles_keep_infinity_and_skip_nan():
    q = montecarlo.quantiles(np.array([1.0, 2.0, 3.0, math.inf, math.nan]))
    assert q.samples == 4
    assert q.median == 2.0
    assert q.p95 == math.inf


def test_monte_carlo_reports_median_and_p95_for_every_controller():
    # GIVEN 4 random vehicles on a 1 s flight WHEN the study runs in chunks of 2
    result = montecarlo.run_monte_carlo(4, seed=1, duration_s=1.0, chunk_size=2, progress=False)
    # THEN every controller has the 4 vehicles and a median and p95 of each figure
    assert (result.vehicles, result.chunks_done, result.chunks_total, result.interrupted) == (4, 2, 2, False)
    assert set(result.controllers) == set(CONTROLLER_NAMES)
    for study in result.controllers.values():
        assert study.vehicles == 4
        for key, q in study.figures.items():
            assert not math.isnan(q.median) or key == "rms_error_after_convergence_m", key
            assert q.p95 >= q.median or math.isnan(q.median)
        assert study.figures["itae_m_s2"].median > 0
    assert "Monte Carlo (held out): 4 of 4 vehicles" in montecarlo.format_monte_carlo(result)
    json.dumps(compare._json_safe(result.as_dict()), allow_nan=False)


def test_monte_carlo_vehicles_do_not_depend_on_chunk_size():
    a = montecarlo.run_monte_carlo(3, seed=7, duration_s=0.3, chunk_size=1, controllers=("hybrid",), progress=False)
    b = montecarlo.run_monte_carlo(3, seed=7, duration_s=0.3, chunk_size=3, controllers=("hybrid",), progress=False)
    assert a.controllers["hybrid"].figures["itae_m_s2"] == b.controllers["hybrid"].figures["itae_m_s2"]


def test_monte_carlo_interrupt_reports_finished_chunks(monkeypatch: pytest.MonkeyPatch):
    # GIVEN a study of 2 chunks whose second chunk is interrupted (Ctrl-C) mid-way
    real_fly = montecarlo.fly
    calls = {"n": 0}

    def fly_then_interrupt(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == len(CONTROLLER_NAMES) + 2:  # second chunk, second controller
            raise KeyboardInterrupt
        return real_fly(*args, **kwargs)

    monkeypatch.setattr(montecarlo, "fly", fly_then_interrupt)
    result = montecarlo.run_monte_carlo(4, seed=0, duration_s=0.3, chunk_size=2, progress=False)
    # THEN it reports on the finished chunk only, for every controller alike, and says so
    assert result.interrupted and (result.chunks_done, result.chunks_total, result.vehicles) == (1, 2, 2)
    assert all(s.vehicles == 2 for s in result.controllers.values())
    assert "INTERRUPTED" in montecarlo.format_monte_carlo(result)


def test_compare_interrupted_reports_what_finished(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                   monkeypatch: pytest.MonkeyPatch):
    # GIVEN a Ctrl-C while SMC's recorded flights are flown (the batches and PID's and GTC's are done)
    real_run = compare.RecordTask.run

    def interrupted(self):
        if self.spec.name == "smc":
            raise KeyboardInterrupt
        return real_run(self)

    monkeypatch.setattr(compare.RecordTask, "run", interrupted)
    # WHEN compare runs
    code, text = _run(["--duration", "1", "--json", "--no-plots", "--no-rerun", "--monte-carlo", "4", "--workers", "1",
                       "--out", str(tmp_path)], capsys)
    # THEN it says so (exit 130) and reports what finished: the claims that need SMC or the hybrid cannot be judged
    assert code == 130
    doc = json.loads(text)
    assert doc["interrupted"] is True and "smc (recorded)" in doc["not_flown"]
    assert set(doc["cases"]["case_i"]["controllers"]) == {"pid", "geometric"}
    assert {c["verdict"] for c in doc["claims"]} == {Verdict.CANNOT_JUDGE.value}
    assert doc["monte_carlo"]["vehicles"] == 4  # the batches had finished: the held-out set is there
    page = (tmp_path / "report.html").read_text()
    assert "INTERRUPTED" in page and "smc (recorded)" in page
