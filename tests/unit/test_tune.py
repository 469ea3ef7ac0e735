"""Tests of gcs_tools.studies.tune: the objective, the search spaces, equal budgets, the seeds in lockstep,
convergence and bounds in the record, and the command end to end (tiny budget)."""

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
def short_training(size: int = 3, airborne: bool = False) -> tune.Training:
    return tune.Training.paper(size, airborne=airborne, duration_s=SHORT_S)


def _population(gains_list: list) -> object:
    """Gain dataclasses -> one dataclass with (N,) array fields."""
    cls = type(gains_list[0])
    return cls(**{f.name: np.array([getattr(g, f.name) for g in gains_list]) for f in dataclasses.fields(cls)})


def test_training_flight_holds_every_candidate_in_every_condition():
    # GIVEN 2 candidates and 3 training conditions (case (i), case (ii), one drawn)
    training = short_training()
    setup = training.conditions.setup(training.trajectory, training.duration_s, repeat=2)
    # THEN the batch holds candidate j's condition k at j * 3 + k: case (ii) second in each block
    a = CASE_II_AMPLITUDE / np.sqrt(3.0)
    lin_x = np.asarray(setup.disturbance.linear_amplitude_m_s2.x)
    assert lin_x.shape == (6,)
    np.testing.assert_allclose(lin_x[[0, 3]], 0.0)
    np.testing.assert_allclose(lin_x[[1, 4]], a)
    np.testing.assert_allclose(np.asarray(setup.uncertainty.mass_factor)[[1, 4]], CASE_II.uncertainty.mass_factor)
    assert lin_x[2] == lin_x[5] and lin_x[2] != 0.0
    assert setup.flight_time_s == SHORT_S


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
    # WHEN both are flown in one batch, in every training condition
    training = short_training()
    result = tune.evaluate(name, _population([default, absurd]), 2, training)
    parts = [result.row(i, training.conditions.labels) for i in range(2)]
    # THEN the absurd gains ask for rotor speeds far outside the range, and the penalty makes them
    # cost more than the defaults, more than their ITAE alone
    assert np.all(np.isfinite(result.cost))
    assert result.condition_cost.shape == (2, 3)
    absurd_case_i = parts[1]["per_condition"]["case-i"]
    assert absurd_case_i["range_excess_rad_s"] > 0.0 and absurd_case_i["time_clipped_s"] > 0.0
    assert parts[1]["cost"] - parts[1]["mean_itae_m_s2"] > 0.0
    assert parts[1]["cost"] > parts[0]["cost"]
    # AND the cost is the mean over the conditions
    np.testing.assert_allclose(result.cost, result.condition_cost.mean(axis=1))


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


def test_near_bound_gains_are_named_with_what_is_done():
    # GIVEN a hybrid point with K/C at its ceiling (a bound with a reason) and C at its floor (none)
    space = tune.search_space("hybrid")
    x = np.array([np.mean(b) for b in space.bounds])
    names = [p.name for p in space.parameters]
    x[names.index("k_attitude_over_c")] = 0.985
    x[names.index("c_position")] = space.bounds[names.index("c_position")][0] + 0.01
    # WHEN checked
    found = {b["parameter"]: b for b in space.near_bounds(x)}
    # THEN both are reported; the reasoned bound is kept with its reason, the other is to be widened
    assert set(found) == {"k_attitude_over_c", "c_position"}
    assert found["k_attitude_over_c"]["kept"] and "Eq. 19" in found["k_attitude_over_c"]["action"]
    assert not found["c_position"]["kept"] and "widen" in found["c_position"]["action"]
    assert found["c_position"]["bound"] == "low"


def test_unequal_budgets_are_refused():
    # GIVEN two finished controllers with different numbers of evaluations
    a = tune.ControllerResult("pid", [tune.SeedResult(1, "finished", evaluations=50)])
    b = tune.ControllerResult("hybrid", [tune.SeedResult(1, "finished", evaluations=40)])
    # THEN the check refuses them; equal ones pass, and unfinished ones do not count
    with pytest.raises(AssertionError, match="unequal"):
        tune.check_equal_budgets([a, b])
    tune.check_equal_budgets([a, dataclasses.replace(b, seeds=[tune.SeedResult(1, "finished", evaluations=50)])])
    tune.check_equal_budgets([a, tune.ControllerResult("smc", [tune.SeedResult(1, "interrupted", evaluations=7)])])


def test_convergence_is_read_off_the_history():
    # GIVEN a search whose best cost still falls 5 % in its last quarter, one that has settled with its
    # population gathered near the best, and one whose best has stalled while its population is spread
    def seed(bests: list[float], median_factor: float = 1.05) -> tune.SeedResult:
        return tune.SeedResult(1, history=[{"generation": g, "best": b, "median": median_factor * b,
                                            "relative_spread": 0.1} for g, b in enumerate(bests)])

    falling = seed([10, 9, 8, 7, 6.6, 6.5, 6.4, 6.3, 6.0])
    settled = seed([10, 9, 8, 7, 6.6, 6.5, 6.499, 6.498, 6.497])
    stalled = seed([10, 9, 8, 7, 6.6, 6.5, 6.499, 6.498, 6.497], median_factor=1.5)
    # THEN only the settled one is converged; the others say which part is missing
    assert settled.convergence()["converged"]
    assert not falling.convergence()["converged"] and not falling.convergence()["plateau"]
    assert not stalled.convergence()["converged"] and stalled.convergence()["plateau"]
    assert not stalled.convergence()["gathered"]
    assert falling.convergence()["best_fall_last_quarter"] == pytest.approx((6.4 - 6.0) / 6.4)


def test_seeds_in_lockstep_give_what_each_gives_alone():
    # GIVEN two optimiser seeds searched together, and the second one alone (tiny budget)
    training = short_training(2)
    space = tune.search_space("geometric")
    both = tune.tune_controller(space, training, population=5, generations=1, seeds=(3, 4), progress=False)
    alone = tune.tune_controller(space, training, population=5, generations=1, seeds=(4,), progress=False)
    # THEN the second seed's search is the same either way (the batch composition does not matter)
    np.testing.assert_array_equal(both.seeds[1].best_x, alone.seeds[0].best_x)
    assert both.seeds[1].cost == alone.seeds[0].cost
    assert [s.evaluations for s in both.seeds] == [10, 10] and both.status == "finished"
    assert [h["generation"] for h in both.seeds[0].history] == [0, 1]


def _args(tmp_path, *extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    tune.add_arguments(parser)
    return parser.parse_args(["--population", "5", "--generations", "1", "--seeds", "2", "--duration", "1",
                              "--training-size", "3", "--seed", "7", "--out", str(tmp_path / "gains.toml"), "--quiet",
                              *extra])


def test_tune_end_to_end_writes_loadable_gains_and_record(tmp_path):
    # GIVEN a tiny budget WHEN the command runs for all four controllers
    assert tune.run(_args(tmp_path)) == 0
    # THEN the TOML loads back for every controller
    for name in CONTROLLER_NAMES:
        assert isinstance(load_gains(name, tmp_path / "gains.toml"), GAIN_TYPES[name])
    hybrid = load_gains("hybrid", tmp_path / "gains.toml")
    assert hybrid.c_position > hybrid.k_position and hybrid.c_attitude > hybrid.k_attitude
    # AND the record holds the same budget for every controller, per seed, and what the tuning found
    record = json.loads((tmp_path / "gains.json").read_text())
    assert record["budget"]["population"] == 5 and record["budget"]["generations"] == 1
    assert record["budget"]["seeds"] == [7, 8] and record["budget"]["evaluations_per_seed"] == 10
    assert record["training"]["size"] == 3 and record["training"]["conditions"][1]["label"] == "case-ii"
    for name in CONTROLLER_NAMES:
        c = record["controllers"][name]
        assert c["status"] == "finished" and c["evaluations_per_seed"] == [10, 10]
        assert [s["seed"] for s in c["seeds"]] == [7, 8]
        assert c["shipped_seed"] in (7, 8) and np.isfinite(c["best_cost"])
        assert c["best_cost"] == min(s["best_cost"] for s in c["seeds"])
        assert "relative_cost_spread" in c["spread_across_seeds"] and "converged" in c["seeds"][0]["convergence"]
        assert isinstance(c["near_bounds"], list)
        assert [p["name"] for p in record["bounds"][name]["parameters"]] == [p.name for p in tune.search_space(name).parameters]
    assert record["objective"]["w_clip_per_s"] == tune.W_CLIP_PER_S
    assert {"numpy", "scipy"} <= set(record["versions"]) and record["date_utc"]
    assert record["wall_time_s"]["total"] > 0.0 and record["cpu_time_s"]["total"] > 0.0
    assert "--seed 7" in record["command"] and "--population 5" in record["command"]
    assert "gcs_tools/studies/closed_loop.py" in record["source_sha256"] and record["source_changed_during_run"] == []


def test_interrupt_keeps_every_seed_best_so_far_and_writes_what_finished(tmp_path, monkeypatch):
    # GIVEN a Ctrl-C during the second batch (first generation) of the second controller
    real_evaluate, calls = tune.evaluate, []

    def interrupting(*args, **kwargs):
        calls.append(args[0])
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real_evaluate(*args, **kwargs)

    monkeypatch.setattr(tune, "evaluate", interrupting)
    # WHEN the command runs
    assert tune.run(_args(tmp_path, "--controllers", "geometric,hybrid,pid")) == 130
    # THEN the first controller finished; each seed of the second keeps its best initial candidate; the third never ran
    record = json.loads((tmp_path / "gains.json").read_text())
    status = {name: record["controllers"][name]["status"] for name in ("geometric", "hybrid", "pid")}
    assert status == {"geometric": "finished", "hybrid": "interrupted", "pid": "not run"}
    hybrid_seeds = record["controllers"]["hybrid"]["seeds"]
    assert [s["status"] for s in hybrid_seeds] == ["interrupted", "interrupted"]
    assert all(s["evaluations"] == 5 and s["best_cost"] is not None for s in hybrid_seeds)
    assert record["interrupted"] is True
    for name in ("geometric", "hybrid"):
        assert isinstance(load_gains(name, tmp_path / "gains.toml"), GAIN_TYPES[name])
    with pytest.raises(config.ConfigError):
        load_gains("pid", tmp_path / "gains.toml")


def test_measure_says_what_a_run_costs():
    # GIVEN one controller, a population of 5, 2 seeds and 2 conditions on a short flight
    budget = tune.Budget(5, 9, (1, 2))
    plan = tune.measure(["geometric"], budget, short_training(2), target_s=3600.0, progress=False)
    # THEN one generation of 5 x 2 x 2 vehicles is timed and the arithmetic is spelled out
    assert plan["vehicles_per_generation"] == 20
    assert plan["cpu_s_per_generation"]["geometric"]["cpu_s"] > 0.0
    assert "(9 generations + the initial population)" in plan["arithmetic"]
    assert plan["generations_that_fit"] >= 1


def test_a_bound_past_which_the_objective_is_flat_is_kept_and_another_is_to_be_widened():
    # GIVEN the shipped hybrid with eta_attitude near its ceiling (its attitude surface never leaves the
    # layer, so eta does not enter the law) and GTC with k_position near its floor (it matters)
    training = short_training(2)
    hybrid_space, gtc_space = tune.search_space("hybrid"), tune.search_space("geometric")
    hybrid = dataclasses.asdict(load_gains("hybrid"))
    x = hybrid_space.point(hybrid)
    x[[p.name for p in hybrid_space.parameters].index("eta_attitude")] = np.log10(900.0)
    y = gtc_space.point(dataclasses.asdict(load_gains("geometric")))
    y[0] = np.log10(0.31)
    # WHEN reviewed
    eta = next(b for b in tune.review_near_bounds(hybrid_space, x, training) if b["parameter"] == "eta_attitude")
    k = next(b for b in tune.review_near_bounds(gtc_space, y, training) if b["parameter"] == "k_position")
    # THEN the flat one is kept with its measurement, the other stays to be widened, its costs recorded
    assert eta["kept"] and "flat" in eta["action"] and eta["review"]["relative_spread"] < tune.FLAT_RELATIVE
    assert eta["review"]["values"] == [pytest.approx(900.0), 1000.0, 10000.0]
    assert not k["kept"] and "widen" in k["action"] and k["review"]["relative_spread"] > 1e-6


def test_a_search_point_round_trips_through_its_gains():
    for name in CONTROLLER_NAMES:
        space = tune.search_space(name)
        x = np.array([np.mean(b) for b in space.bounds])
        np.testing.assert_allclose(space.point({k: float(v) for k, v in space.values(x).items()}), x)
