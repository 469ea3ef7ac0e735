"""Tests of gcs_tools.studies.tune: the objective, the search spaces and the command end to end (tiny budget)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from functools import cache

import numpy as np
import pytest

from fcu.core.controllers import CONTROLLER_NAMES, GAIN_TYPES, load_gains
from gcs_tools.studies import tune
from gcs_tools.studies.metrics import FlightMetrics
from quadrotor import config
from quadrotor.params import load_vehicle
from quadrotor.scenario import CASE_II, CASE_II_AMPLITUDE

SHORT_S = 2.0  # flight time of these tests: the take-off transient, where rotors saturate first

ABSURD = {  # every gain at the top of its allowed range
    "pid": dict(kp_xy=100.0, kd_xy=50.0, ki_xy=50.0, kp_z=100.0, kd_z=50.0, ki_z=50.0,
                kp_attitude=10000.0, kd_attitude=500.0, kp_yaw=10000.0, kd_yaw=500.0),
    "geometric": dict(k_position=200.0, k_velocity=100.0, k_rotation=20000.0, k_angular_velocity=500.0),
    "smc": dict(c_position=50.0, k_position=50.0, eta_position=100.0, c_attitude=500.0, k_attitude=500.0,
                eta_attitude=1000.0),
    "hybrid": dict(c_position=50.0, k_position=45.0, eta_position=100.0, c_attitude=500.0, k_attitude=450.0,
                   eta_attitude=1000.0),
}


@cache
def short_cases() -> tune.Cases:
    return tune.Cases.paper(SHORT_S)


def _population(gains_list: list) -> object:
    """Gain dataclasses -> one dataclass with (N,) array fields."""
    cls = type(gains_list[0])
    return cls(**{f.name: np.array([getattr(g, f.name) for g in gains_list]) for f in dataclasses.fields(cls)})


def test_cases_stack_clean_then_disturbed():
    # GIVEN the paper's two cases WHEN stacked for 3 candidates
    scenario = short_cases().stacked(3)
    # THEN the first 3 vehicles fly case (i), the last 3 case (ii)
    a = CASE_II_AMPLITUDE / np.sqrt(3.0)
    for component in (*scenario.disturbance.linear_amplitude_m_s2, *scenario.disturbance.angular_amplitude_rad_s2):
        np.testing.assert_allclose(component, [0, 0, 0, a, a, a])
    np.testing.assert_allclose(scenario.uncertainty.mass_factor, [1, 1, 1] + [CASE_II.uncertainty.mass_factor] * 3)
    assert scenario.flight_time_s == SHORT_S


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_search_space_corners_are_valid_gains(name):
    # GIVEN a controller's search space WHEN decoded at its lower and upper corners
    space = tune.search_space(name)
    lo, hi = np.array(space.bounds).T
    for corner in (lo, hi, 0.5 * (lo + hi)):
        values = {k: float(v) for k, v in space.values(corner).items()}
        # THEN the gains pass the range checks of the gain dataclass (as load_gains would)
        gains = config.from_mapping(GAIN_TYPES[name], values, f"{name} corner")
        if name in ("smc", "hybrid"):
            assert gains.bound_position == gains.bound_attitude == CASE_II_AMPLITUDE  # told, not tuned
        if name == "hybrid":
            assert gains.c_position > gains.k_position and gains.c_attitude > gains.k_attitude  # Eq. 19


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_objective_penalises_out_of_range_rotor_speeds(name):
    # GIVEN the shipped gains and absurd ones (every gain at the top of its range)
    default = load_gains(name)
    absurd = dataclasses.replace(default, **ABSURD[name])
    # WHEN both are flown in one batch, both cases
    result = tune.evaluate(name, _population([default, absurd]), 2, short_cases())
    parts = [result.row(0), result.row(1)]
    # THEN the absurd gains ask for rotor speeds far outside the range, and the penalty makes them
    # cost more than the defaults, more than their ITAE alone
    assert np.all(np.isfinite(result.cost))
    absurd_penalty = parts[1]["cost"] - parts[1]["itae_case_i_m_s2"] - parts[1]["itae_case_ii_m_s2"]
    assert parts[1]["range_excess_case_i_rad_s"] > 0.0 and parts[1]["time_clipped_case_i_s"] > 0.0
    assert absurd_penalty > 0.0
    assert parts[1]["cost"] > parts[0]["cost"]


def test_lost_or_non_finite_flights_get_a_large_finite_cost():
    # GIVEN four flights: fine, a non-finite error sample (left out of the ITAE), lost (60 m), NaN ITAE
    vehicle = load_vehicle()
    n = 4
    metrics = FlightMetrics(
        convergence_time_s=np.full(n, 3.0), rms_error_after_convergence_m=np.full(n, 0.05),
        max_error_after_convergence_m=np.full(n, 0.1), steady_state_error_m=np.full(n, 0.1),
        max_error_m=np.array([2.8, 2.8, 60.0, 2.8]), itae_m_s2=np.array([10.0, 10.0, 500.0, np.nan]),
        rotor_speed_max_rad_s=np.full(n, 300.0), rotor_speed_min_rad_s=np.full(n, 200.0),
        time_clipped_s=np.zeros(n), rotor_speed_change_rad_s_per_ms=np.zeros(n),
        body_rate_variation_rad_s=np.zeros(n), bad_samples=np.array([0, 3, 0, 0]),
    )
    # WHEN costed
    cost, clipped, excess, diverged = tune.case_cost(metrics, vehicle)
    # THEN only the first is costed by its ITAE; the others are diverged, at the finite diverged cost
    np.testing.assert_array_equal(diverged, [False, True, True, True])
    np.testing.assert_allclose(cost, [10.0, tune.DIVERGED_COST, tune.DIVERGED_COST, tune.DIVERGED_COST])
    np.testing.assert_array_equal(excess, 0.0)


def _args(tmp_path, *extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    tune.add_arguments(parser)
    return parser.parse_args(["--popsize", "3", "--generations", "1", "--duration", "2", "--seed", "7",
                              "--out", str(tmp_path / "gains.toml"), "--quiet", *extra])


def test_tune_end_to_end_writes_loadable_gains_and_record(tmp_path):
    # GIVEN a tiny budget WHEN the command runs for all four controllers
    assert tune.run(_args(tmp_path)) == 0
    # THEN the TOML loads back for every controller, inside the search bounds
    for name in CONTROLLER_NAMES:
        gains = load_gains(name, tmp_path / "gains.toml")
        assert isinstance(gains, GAIN_TYPES[name])
    hybrid = load_gains("hybrid", tmp_path / "gains.toml")
    assert hybrid.c_position > hybrid.k_position and hybrid.c_attitude > hybrid.k_attitude
    # AND the JSON record next to it holds the budget, bounds, objective, costs and versions
    record = json.loads((tmp_path / "gains.json").read_text())
    assert record["seed"] == 7
    assert record["budget"]["popsize"] == 3 and record["budget"]["generations"] == 1
    for name in CONTROLLER_NAMES:
        space = tune.search_space(name)
        assert record["budget"]["population"][name] == 3 * space.dimension
        assert record["budget"]["evaluations"][name] == 2 * 3 * space.dimension  # initial + 1 generation
        assert record["controllers"][name]["status"] == "finished"
        assert np.isfinite(record["best_cost"][name])
        assert [p["name"] for p in record["bounds"][name]["parameters"]] == [p.name for p in space.parameters]
    assert record["objective"]["w_clip_per_s"] == tune.W_CLIP_PER_S
    assert {"numpy", "scipy"} <= set(record["versions"]) and record["date_utc"]
    walls = record["wall_time_s"]  # [s], rounded to 0.1: the total covers each controller's tuning
    assert set(walls) == {"total", *CONTROLLER_NAMES}
    assert sum(walls[name] for name in CONTROLLER_NAMES) <= walls["total"] + 0.05 * (len(CONTROLLER_NAMES) + 1)
    assert "--seed 7" in record["command"]
    assert "gcs_tools/studies/closed_loop.py" in record["source_sha256"] and record["source_changed_during_run"] == []


def test_interrupt_keeps_best_so_far_and_writes_what_finished(tmp_path, monkeypatch):
    # GIVEN a Ctrl-C during the second batch of the second controller
    real_evaluate, calls = tune.evaluate, []

    def interrupting(*args, **kwargs):
        calls.append(args[0])
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real_evaluate(*args, **kwargs)

    monkeypatch.setattr(tune, "evaluate", interrupting)
    # WHEN the command runs
    assert tune.run(_args(tmp_path, "--controllers", "geometric,hybrid,pid")) == 130
    # THEN the first controller finished, the second keeps its best initial candidate, the third never ran
    record = json.loads((tmp_path / "gains.json").read_text())
    status = {name: record["controllers"][name]["status"] for name in ("geometric", "hybrid", "pid")}
    assert status == {"geometric": "finished", "hybrid": "interrupted", "pid": "not run"}
    assert record["interrupted"] is True
    for name in ("geometric", "hybrid"):
        assert isinstance(load_gains(name, tmp_path / "gains.toml"), GAIN_TYPES[name])
    with pytest.raises(config.ConfigError):
        load_gains("pid", tmp_path / "gains.toml")
