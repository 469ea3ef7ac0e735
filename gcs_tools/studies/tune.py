"""Tune the four controllers' gains by differential evolution over a training set of conditions (section 5).

``python -m gcs_tools tune [--controllers pid,geometric,smc,hybrid] [--population P] [--generations G]
[--seeds N] [--seed S] [--training-size M] [--start air|ground] [--out FILE.toml] [--record FILE.json]``
(``--measure`` flies one generation per controller and prints what a run costs).

The paper tuned every controller with a genetic algorithm minimising ITAE "with rotor speeds within
the design range". Here every controller gets the same optimiser (``scipy.optimize.differential_evolution``,
best1bin, dithered mutation, no polishing) and the same budget: the same population P (not a
multiple of the number of gains: a population of its own Latin hypercube, so that every controller
gets exactly P x (G + 1) objective evaluations per seed), the same generations G and the same
optimiser seeds (N of them, S, S + 1, ...; the spread of the result across seeds is recorded).

Objective (one candidate gain set, smaller is better)::

    J = mean over the training conditions c of J_c
    J_c = ITAE + W_CLIP * time_clipped_s + W_RANGE * (excess_above + excess_below) / Omega_max

* The training set (``gcs_tools.studies.conditions.training_set``): the nominal case (i) and case
  (ii) and conditions drawn by a seeded Latin hypercube (disturbance direction, frequency 0.3-10
  rad/s, phase, amplitude up to |A| = 3, mass and inertia +-10 %). It is never the set compare
  judges out of sample on (``held_out_set``, another seed).
* Start: in the air by default (``--start air``: hovering at the start point, the ground plane
  out of reach), so that the lift-off from the ground, where every controller's rotor requests
  touch the ceiling, does not decide the gains; ``--start ground`` tunes from the ground as the
  paper's mission starts.
* ITAE = integral of t |r_des - r| dt over the flight [m s^2] (gcs_tools.studies.metrics).
* time_clipped_s: time with any rotor speed the law asks for (Eq. 7) outside the design range
  [Omega_min, Omega_max] of the vehicle, i.e. met by force by the mixer [s]; W_CLIP = 1000 per second.
* excess_above = max(0, max requested Omega - Omega_max), excess_below = max(0, Omega_min - min
  requested Omega) [rad/s]; W_RANGE = 100 per Omega_max of excess.
* A flight that is not finite, or whose tracking error ever exceeds DIVERGED_ERROR_M = 50 m, costs
  DIVERGED_COST = 1e6 for that condition.

One batch flight per generation: the candidates of all N seeds, each flown in all M conditions
(``ops=BATCH``, P x N x M vehicles), because a batch's cost is mostly per tick, not per vehicle.
The N searches run in lockstep (each in its own thread, which only does scipy's bookkeeping; the
flights are flown on the calling thread), and each search's result is what it would be alone.
``--workers W`` (a pool), ``--cluster dask`` or ``--scheduler ADDRESS`` (Dask, ``gcs_tools.studies.parallel``)
cut each generation's candidates into one chunk per worker: the same costs bit for bit, the same search.

Search space: every gain between bounds, on a log10 scale where it spans decades. The hybrid's K
is searched as a fraction K/C of its C, so C > K (Eq. 19) holds for every candidate. The
disturbance bound F of Eq. 17 (bound_position, bound_attitude) is fixed at |A| = 3: the controller
is told the bound, as in the paper. PID's tilt clamp ``max_tilt_rad`` is tuned, its integrator
clamp fixed at 2 m s. A bound some gain ends within 5 % of (in the search scale) is reported: a
bound with a reason (``Parameter.low_reason`` / ``high_reason``: the end of what the law means)
stays, any other one is to be widened and the run repeated (the record says which).

Ctrl-C stops the search cleanly: every seed of the controller in progress keeps its best
candidate so far (from whole generations), the controllers before it are finished, the files are
written for what has finished (the record says which). The files are also written after every
controller, so a run that is killed keeps them too.

The record holds the budget and its arithmetic (``--plan``: the output of ``--measure``), the
wall and CPU time, per seed the result and its convergence (the best cost per generation), the
spread across seeds, the gains near bounds, and a SHA-256 of every source file the objective runs:
tuned gains are only optimal for that code.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import queue
import shlex
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from fcu.core.controllers import CONTROLLER_NAMES, GAIN_TYPES
from fcu.core.trajectory import MinimumSnapTrajectory, paper_trajectory
from gcs_tools.studies.closed_loop import fly
from gcs_tools.studies.conditions import (
    DEFAULT_TRAINING_SIZE,
    PAPER_DISTRIBUTION,
    TRAINING_SEED,
    Conditions,
    training_set,
)
from gcs_tools.studies.metrics import FlightMetrics
from gcs_tools.studies.montecarlo import MissionReference
from gcs_tools.studies.parallel import (
    Executor,
    ExecutorUnavailableError,
    InProcess,
    add_executor_arguments,
    executor_from,
    opened,
    run_task,
    run_tasks,
)
from quadrotor import config
from quadrotor.backend import BATCH
from quadrotor.params import DEFAULT_VEHICLE_FILE, VehicleParams, load_vehicle
from quadrotor.scenario import CASE_II_AMPLITUDE

W_CLIP_PER_S = 1000.0  # cost per second with a rotor outside the design range
W_RANGE = 100.0  # cost per Omega_max of requested speed beyond the range
DIVERGED_ERROR_M = 50.0  # tracking error beyond which the vehicle counts as lost
DIVERGED_COST = 1.0e6  # cost of one lost (or non-finite) flight: large but finite
NEAR_BOUND_FRACTION = 0.05  # a gain within 5 % of its search range from a bound is "at the bound"
CONVERGED_IMPROVEMENT = 0.01  # converged: the best cost fell by less than 1 % over the last quarter of the run
POPULATION_NEAR_BEST = 0.10  # ... and the population's median cost is within 10 % of the best

DEFAULT_POPULATION = 40
DEFAULT_GENERATIONS = 39
DEFAULT_SEEDS = 3
DEFAULT_SEED = 20240611
DEFAULT_OUT = "tuned_gains.toml"
OPTIMIZER = ("scipy.optimize.differential_evolution(strategy='best1bin', init=<Latin hypercube of the population, "
             "seeded>, mutation=(0.5, 1.0), recombination=0.7, tol=0, atol=0, polish=False, updating='deferred', "
             "vectorized=True, rng=seed)")


# -- search spaces ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Parameter:
    """One searched quantity: a gain field, or a ratio (``*_over_c``) that sets one.

    ``low_reason`` / ``high_reason``: why that bound is the end of the range (a gain found there is
    kept, with the reason); a bound without one is to be widened if a gain ends near it.
    """

    name: str
    low: float
    high: float
    log: bool = False  # searched as log10(value)
    low_reason: str = ""
    high_reason: str = ""

    @property
    def search_bounds(self) -> tuple[float, float]:
        return (math.log10(self.low), math.log10(self.high)) if self.log else (self.low, self.high)

    def decode(self, u: np.ndarray) -> np.ndarray:
        """The value of search point ``u``, inside [low, high] (10 ** log10(high) may round just above high)."""
        value = np.power(10.0, u) if self.log else np.asarray(u, dtype=float)
        return np.clip(value, self.low, self.high)

    def fraction(self, value: float) -> float:
        """Where ``value`` sits in the range, 0 at ``low`` and 1 at ``high``, in the search scale."""
        lo, hi = self.search_bounds
        u = math.log10(value) if self.log else value
        return (u - lo) / (hi - lo)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "low": self.low, "high": self.high,
                               "scale": "log10" if self.log else "linear"}
        if self.low_reason:
            out["low_reason"] = self.low_reason
        if self.high_reason:
            out["high_reason"] = self.high_reason
        return out


@dataclass(frozen=True)
class SearchSpace:
    """What is searched for one controller, and what is held fixed.

    ``ratios`` maps a gain field to (ratio parameter, base field): gain = ratio * base.
    """

    controller: str
    parameters: tuple[Parameter, ...]
    fixed: dict[str, float] = field(default_factory=dict)
    ratios: dict[str, tuple[str, str]] = field(default_factory=dict)

    @property
    def dimension(self) -> int:
        return len(self.parameters)

    @property
    def bounds(self) -> list[tuple[float, float]]:
        return [p.search_bounds for p in self.parameters]

    def values(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Gain field -> (S,) array for the (dim, S) search points ``x`` (or one (dim,) point)."""
        x = np.asarray(x, dtype=float)
        searched = {p.name: p.decode(x[i]) for i, p in enumerate(self.parameters)}
        ratio_names = {ratio for ratio, _ in self.ratios.values()}
        out = {name: value for name, value in searched.items() if name not in ratio_names}
        for gain, (ratio, base) in self.ratios.items():
            out[gain] = searched[ratio] * out[base]
        shape = np.shape(next(iter(out.values())))
        for name, value in self.fixed.items():
            out[name] = np.full(shape, float(value))
        return out

    def gains(self, x: np.ndarray) -> Any:
        """The gain dataclass with (S,) array fields (floats for one (dim,) point)."""
        values = self.values(x)
        if np.ndim(x) == 1:
            values = {k: float(v) for k, v in values.items()}
        return GAIN_TYPES[self.controller](**values)

    def point(self, gains: dict[str, float]) -> np.ndarray:
        """The search point (dim,) of a gain set (the inverse of :meth:`values`)."""
        derived = {ratio: (gain, base) for gain, (ratio, base) in self.ratios.items()}
        out = []
        for p in self.parameters:
            value = gains[derived[p.name][0]] / gains[derived[p.name][1]] if p.name in derived else gains[p.name]
            out.append(math.log10(value) if p.log else value)
        return np.array(out)

    def near_bounds(self, x: np.ndarray) -> list[dict[str, Any]]:
        """The searched values of the point ``x`` within NEAR_BOUND_FRACTION of a bound, with what is done."""
        out = []
        for p, u in zip(self.parameters, np.asarray(x, dtype=float)):
            value = float(p.decode(u))
            f = p.fraction(value)
            for side, near, reason in (("low", f < NEAR_BOUND_FRACTION, p.low_reason),
                                       ("high", f > 1.0 - NEAR_BOUND_FRACTION, p.high_reason)):
                if near:
                    out.append({"parameter": p.name, "value": value, "bound": side,
                                "bound_value": p.low if side == "low" else p.high,
                                "fraction_of_range": round(f, 4), "kept": bool(reason),
                                "action": f"kept: {reason}" if reason else "widen this bound and re-run"})
        return out

    def as_dict(self) -> dict[str, Any]:
        return {
            "parameters": [p.as_dict() for p in self.parameters],
            "fixed": dict(self.fixed),
            "derived": {gain: f"{ratio} * {base}" for gain, (ratio, base) in self.ratios.items()},
        }


_NO_INTEGRATOR = ("below it the integral term is negligible (under 1 mm/s^2 for a 1 m s integral): the floor "
                  "stands for no integral action, which a log scale cannot reach")
_ETA_FLOOR = ("below it eta is negligible next to the told bound F = 3 in the switching gain F + eta (Eq. 16): "
              "the floor stands for eta = 0")
_K_FLOOR_SMC = "below it K S is negligible next to the switching term (F + eta) sign(S): the floor stands for K = 0"
_K_OVER_C_FLOOR = ("K = 0 is the end of the exponential reaching law (K < 0 would push S away); at K = 0 the "
                   "hybrid is its boundary layer's law alone")
_K_OVER_C_CEILING = ("C > K is needed (Eq. 19); towards K/C = 1 the layer's steady width (F + eta)/(C - K) grows "
                     "without bound")
_KD_CEILING = ("kd x the 10 ms position-loop period = 1: beyond, the derivative term corrects more than the whole "
               "velocity error within one period (the discrete loop overreacts)")
_TILT_CEILING = ("1.3 rad = 74 deg is past the 60 deg tilt beyond which a reference counts as infeasible "
                 "(fcu.core.trajectory.MAX_TILT_DEG)")


def _sliding_space(controller: str) -> SearchSpace:
    fixed = {"bound_position": CASE_II_AMPLITUDE, "bound_attitude": CASE_II_AMPLITUDE}
    c_position = Parameter("c_position", 0.1, 50.0, True)
    eta_position = Parameter("eta_position", 0.001, 100.0, True, low_reason=_ETA_FLOOR)
    c_attitude = Parameter("c_attitude", 0.3, 500.0, True)
    eta_attitude = Parameter("eta_attitude", 0.001, 1000.0, True, low_reason=_ETA_FLOOR)
    if controller == "hybrid":  # C > K by construction (Eq. 19)
        ks = [Parameter("k_position_over_c", 0.0, 0.99, low_reason=_K_OVER_C_FLOOR, high_reason=_K_OVER_C_CEILING),
              Parameter("k_attitude_over_c", 0.0, 0.99, low_reason=_K_OVER_C_FLOOR, high_reason=_K_OVER_C_CEILING)]
        ratios = {"k_position": ("k_position_over_c", "c_position"),
                  "k_attitude": ("k_attitude_over_c", "c_attitude")}
    else:  # SMC with ERL: K free over the decades of C
        ks = [Parameter("k_position", 0.001, 50.0, True, low_reason=_K_FLOOR_SMC),
              Parameter("k_attitude", 0.01, 500.0, True, low_reason=_K_FLOOR_SMC)]
        ratios = {}
    return SearchSpace(controller, (c_position, ks[0], eta_position, c_attitude, ks[1], eta_attitude), fixed, ratios)


def search_space(controller: str) -> SearchSpace:
    """The bounds of the fair comparison (module docstring); PD-equivalents span the same decades.

    Widened after the run of 2026-12-14 left gains at its bounds (PID kd_xy, kp_z; SMC c_attitude,
    k_position, eta_position), and after a pilot of the training-set objective drove PID's kd_z, kp_z,
    kd_xy and kp_yaw towards theirs (the gain files' limits were raised with them).
    """
    if controller == "pid":
        return SearchSpace("pid", (
            Parameter("kp_xy", 0.3, 300.0, True), Parameter("kd_xy", 0.3, 100.0, True, high_reason=_KD_CEILING),
            Parameter("ki_xy", 0.001, 20.0, True, low_reason=_NO_INTEGRATOR),
            Parameter("kp_z", 0.3, 300.0, True), Parameter("kd_z", 0.3, 100.0, True, high_reason=_KD_CEILING),
            Parameter("ki_z", 0.001, 20.0, True, low_reason=_NO_INTEGRATOR),
            Parameter("kp_attitude", 10.0, 30000.0, True), Parameter("kd_attitude", 1.0, 500.0, True),
            Parameter("kp_yaw", 10.0, 30000.0, True), Parameter("kd_yaw", 1.0, 500.0, True),
            Parameter("max_tilt_rad", 0.3, 1.3, high_reason=_TILT_CEILING),
        ), {"integral_limit_m_s": 2.0})
    if controller == "geometric":
        return SearchSpace("geometric", (
            Parameter("k_position", 0.3, 200.0, True), Parameter("k_velocity", 0.3, 100.0, True),
            Parameter("k_rotation", 10.0, 20000.0, True), Parameter("k_angular_velocity", 1.0, 500.0, True),
        ))
    if controller in ("smc", "hybrid"):
        return _sliding_space(controller)
    raise ValueError(f"unknown controller {controller!r}; choose from {', '.join(CONTROLLER_NAMES)}")


# -- objective -------------------------------------------------------------------------------

class Evaluation(NamedTuple):
    """Per-candidate cost (S,) and its parts per condition, (S, M) arrays (M training conditions)."""

    cost: np.ndarray
    condition_cost: np.ndarray
    itae: np.ndarray
    time_clipped_s: np.ndarray
    range_excess_rad_s: np.ndarray
    diverged: np.ndarray

    def row(self, i: int, labels: Sequence[str]) -> dict[str, Any]:
        return {
            "cost": float(self.cost[i]),
            "mean_itae_m_s2": float(np.mean(self.itae[i])),
            "conditions_diverged": int(np.sum(self.diverged[i])),
            "conditions_clipped": int(np.sum(self.time_clipped_s[i] > 0.0)),
            "per_condition": {
                label: {"cost": float(self.condition_cost[i, k]), "itae_m_s2": float(self.itae[i, k]),
                        "time_clipped_s": float(self.time_clipped_s[i, k]),
                        "range_excess_rad_s": float(self.range_excess_rad_s[i, k]), "diverged": bool(self.diverged[i, k])}
                for k, label in enumerate(labels)
            },
        }  # fmt: skip


def case_cost(metrics: FlightMetrics, vehicle: VehicleParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(cost, time_clipped_s, range_excess_rad_s, diverged) of a batch of flights (module docstring)."""
    w_lo, w_hi = vehicle.rotor_speed_min_rad_s, vehicle.rotor_speed_max_rad_s
    itae = np.asarray(metrics.itae_m_s2, dtype=float)
    clipped = np.asarray(metrics.time_clipped_s, dtype=float)
    excess = (np.maximum(0.0, np.asarray(metrics.rotor_speed_max_rad_s, dtype=float) - w_hi)
              + np.maximum(0.0, w_lo - np.asarray(metrics.rotor_speed_min_rad_s, dtype=float)))
    max_error = np.asarray(metrics.max_error_m, dtype=float)
    bad_samples = np.asarray(getattr(metrics, "bad_samples", 0))  # non-finite errors, left out of the ITAE
    cost = itae + W_CLIP_PER_S * clipped + W_RANGE * excess / w_hi
    with np.errstate(invalid="ignore"):
        diverged = (~np.isfinite(cost) | ~np.isfinite(max_error) | (max_error > DIVERGED_ERROR_M)
                    | (bad_samples > 0))
    return np.where(diverged, DIVERGED_COST, cost), clipped, excess, diverged


@dataclass(frozen=True)
class Training:
    """What every candidate is flown in: the training conditions along the mission's reference (its recipe: a
    worker process plans it again, a planned trajectory does not pickle)."""

    conditions: Conditions
    reference: MissionReference = MissionReference()
    duration_s: float | None = None  # default: the whole mission

    @classmethod
    def paper(cls, size: int = DEFAULT_TRAINING_SIZE, seed: int = TRAINING_SEED, *, airborne: bool = True,
              duration_s: float | None = None) -> Training:
        return cls(training_set(size, seed, airborne=airborne), MissionReference(), duration_s)

    @property
    def trajectory(self) -> MinimumSnapTrajectory:
        return self.reference.trajectory()

    @property
    def flight_time_s(self) -> float:
        return self.duration_s if self.duration_s is not None else self.trajectory.duration_s

    def as_dict(self) -> dict[str, Any]:
        return {"size": len(self.conditions), "seed": self.conditions.seed, "duration_s": self.flight_time_s,
                "distribution": PAPER_DISTRIBUTION.as_dict(), "conditions": self.conditions.rows()}


def evaluate(controller: str, gains: Any, count: int, training: Training, vehicle: VehicleParams | None = None) -> Evaluation:
    """Fly ``count`` candidates (gain fields (count,) arrays or floats) in every training condition, one batch."""
    vehicle = vehicle or load_vehicle()
    m = len(training.conditions)
    # vehicle j * M + k: candidate j in condition k
    stacked = type(gains)(**{f.name: np.repeat(np.broadcast_to(np.asarray(getattr(gains, f.name), dtype=float),
                                                                (count,)), m)
                             for f in dataclasses.fields(gains)})
    setup = training.conditions.setup(training.trajectory, training.duration_s, repeat=count)
    flight = fly(controller, setup, vehicle=vehicle, gains=stacked, ops=BATCH, batch_size=count * m)
    cost, clipped, excess, diverged = case_cost(flight.metrics, vehicle)
    itae = np.asarray(flight.metrics.itae_m_s2, dtype=float)
    shape = (count, m)
    per = cost.reshape(shape)
    return Evaluation(per.mean(axis=1), per, itae.reshape(shape), clipped.reshape(shape), excess.reshape(shape),
                      diverged.reshape(shape))


@dataclass(frozen=True)
class EvaluationTask:
    """Some candidates of one generation, flown in every training condition (a task of ``parallel.run_tasks``)."""

    controller: str
    gains: Any  # the controller's gain type, fields (count,) arrays
    count: int
    training: Training
    vehicle: VehicleParams

    def run(self) -> Evaluation:
        return evaluate(self.controller, self.gains, self.count, self.training, self.vehicle)

    def __str__(self) -> str:
        return f"{self.controller}, {self.count} candidates"


def evaluate_on(executor: Executor) -> Callable[..., Evaluation]:
    """:func:`evaluate` with the candidates cut into one contiguous chunk per worker of ``executor``. A
    vehicle's flight depends on its own gains and condition only, so the costs are those of one batch, bit for
    bit (tests/unit/test_dask.py), and the search goes the same way on any executor. In this process: one batch.
    """
    if isinstance(executor, InProcess):
        return evaluate

    def spread(controller: str, gains: Any, count: int, training: Training,
               vehicle: VehicleParams | None = None) -> Evaluation:
        vehicle = vehicle or load_vehicle()
        edges = np.linspace(0, count, min(count, executor.workers) + 1).round().astype(int)
        columns = {f.name: np.broadcast_to(np.asarray(getattr(gains, f.name), dtype=float), (count,))
                   for f in dataclasses.fields(gains)}
        tasks = [EvaluationTask(controller, type(gains)(**{k: v[lo:hi].copy() for k, v in columns.items()}), int(hi - lo),
                                training, vehicle) for lo, hi in zip(edges[:-1], edges[1:])]
        done = run_tasks(run_task, tasks, executor=executor, desc="candidates", progress=False)
        if done.interrupted:
            raise KeyboardInterrupt
        parts = [done.results[i] for i in range(len(tasks))]
        return Evaluation(*(np.concatenate([p[k] for p in parts]) for k in range(len(Evaluation._fields))))

    return spread


FLAT_RELATIVE = 1e-9  # the objective counts as flat past a bound when the costs differ by less than this


def review_near_bounds(space: SearchSpace, x: np.ndarray, training: Training,
                       vehicle: VehicleParams | None = None) -> list[dict[str, Any]]:
    """``space.near_bounds(x)``, where each bound without a reason is tried: the gain at its value, at the
    bound and a decade (a half range, on a linear scale) past it, flown in one batch over ``training``. If
    the cost does not move (the gain has stopped mattering: e.g. a boundary layer so wide that the surface
    never leaves it, where eta no longer enters the law), the bound is kept with that measurement;
    otherwise it is to be widened and the run repeated."""
    found = space.near_bounds(x)
    for entry in found:
        if entry["kept"] or entry["parameter"] not in {f.name for f in dataclasses.fields(GAIN_TYPES[space.controller])}:
            continue
        p = next(q for q in space.parameters if q.name == entry["parameter"])
        bound = entry["bound_value"]
        past = (bound * 10.0 if entry["bound"] == "high" else bound / 10.0) if p.log else (
            bound + (0.5 if entry["bound"] == "high" else -0.5) * (p.high - p.low))
        tried = [entry["value"], bound, past]
        values = {k: float(v) for k, v in space.values(np.asarray(x, dtype=float)).items()}
        gains = GAIN_TYPES[space.controller](**{k: np.array([v] * len(tried)) for k, v in values.items()})
        gains = dataclasses.replace(gains, **{p.name: np.array(tried)})
        cost = evaluate(space.controller, gains, len(tried), training, vehicle).cost
        spread = float((np.max(cost) - np.min(cost)) / max(abs(float(np.min(cost))), 1e-300))
        entry["review"] = {"values": tried, "costs": [float(c) for c in cost], "relative_spread": spread}
        if spread < FLAT_RELATIVE:
            entry["kept"] = True
            entry["action"] = (f"kept: the objective is flat past this bound (cost {cost[0]:.6g} at {tried[0]:.4g}, at the "
                               f"bound {bound:g} and at {past:g}): beyond it the gain changes nothing")
    return found


# -- the searches ----------------------------------------------------------------------------

@dataclass
class SeedResult:
    """One optimiser seed of one controller."""

    seed: int
    status: str = "not run"  # "finished", "interrupted" (best of the whole generations so far), "failed", "not run"
    best_x: np.ndarray | None = None
    cost: float = math.inf
    parts: dict[str, Any] | None = None
    generations: int = 0
    evaluations: int = 0
    history: list[dict[str, float]] = field(default_factory=list)  # per generation: best, median, spread
    message: str = ""

    def see(self, x: np.ndarray, evaluation: Evaluation, labels: Sequence[str]) -> None:
        """A whole generation was evaluated (x: (dim, S)); the first one is the initial population (generation 0)."""
        if self.evaluations == 0:
            self.history.append({"generation": 0, "best": float(np.min(evaluation.cost)),
                                 "median": float(np.median(evaluation.cost)),
                                 "relative_spread": float(np.std(evaluation.cost)
                                                          / max(abs(np.mean(evaluation.cost)), 1e-300))})
        self.evaluations += x.shape[1]
        i = int(np.argmin(evaluation.cost))
        if evaluation.cost[i] < self.cost:
            self.cost = float(evaluation.cost[i])
            self.best_x = x[:, i].copy()
            self.parts = evaluation.row(i, labels)

    def on_generation(self, intermediate_result: Any) -> None:
        """scipy's callback after each generation (the name makes scipy pass an OptimizeResult)."""
        self.generations += 1
        energies = np.asarray(intermediate_result.population_energies, dtype=float)
        self.history.append({"generation": self.generations, "best": float(intermediate_result.fun),
                             "median": float(np.median(energies)),
                             "relative_spread": float(np.std(energies) / max(abs(np.mean(energies)), 1e-300))})

    def convergence(self) -> dict[str, Any]:
        """Did the search settle? Its best cost no longer falls (by less than CONVERGED_IMPROVEMENT over the last
        quarter of its generations) and most of its population is near it (median within POPULATION_NEAR_BEST)."""
        h = self.history
        if len(h) < 4:
            return {"converged": False, "reason": f"only {len(h)} generations"}
        q = max(1, len(h) // 4)
        before, after = h[-q - 1]["best"], h[-1]["best"]
        fall = (before - after) / before if before > 0 else 0.0
        median_above = (h[-1]["median"] - after) / after if after > 0 else math.inf
        plateau = fall < CONVERGED_IMPROVEMENT
        gathered = median_above < POPULATION_NEAR_BEST
        return {"converged": bool(plateau and gathered), "best_fall_last_quarter": fall, "last_quarter_generations": q,
                "population_median_above_best": median_above, "plateau": bool(plateau), "gathered": bool(gathered),
                "rule": f"converged if the best cost fell by less than {100 * CONVERGED_IMPROVEMENT:g} % over the last "
                        f"quarter of the generations and the population's median cost is within "
                        f"{100 * POPULATION_NEAR_BEST:g} % of the best"}

    def as_dict(self, space: SearchSpace) -> dict[str, Any]:
        gains = space.gains(self.best_x) if self.best_x is not None else None
        return {
            "seed": self.seed, "status": self.status, "best_cost": self.cost if math.isfinite(self.cost) else None,
            "generations_completed": self.generations, "evaluations": self.evaluations,
            "gains": dataclasses.asdict(gains) if gains is not None else None,
            "near_bounds": space.near_bounds(self.best_x) if self.best_x is not None else [],
            "convergence": self.convergence(), "best_parts": self.parts, "history": self.history,
            "optimizer_message": self.message,
        }  # fmt: skip


@dataclass
class ControllerResult:
    controller: str
    seeds: list[SeedResult]
    population: int = 0
    wall_time_s: float = 0.0
    cpu_time_s: float = 0.0
    batch_wall_s: list[float] = field(default_factory=list)
    bound_review: list[dict[str, Any]] | None = None  # review_near_bounds of the shipped seed, once done

    @property
    def status(self) -> str:
        states = {s.status for s in self.seeds}
        if states == {"finished"}:
            return "finished"
        if "failed" in states:
            return "failed"
        return "not run" if states == {"not run"} else "interrupted"

    @property
    def best(self) -> SeedResult | None:
        """The seed shipped: the lowest cost among finished seeds (any seed if none finished)."""
        ran = [s for s in self.seeds if s.best_x is not None]
        finished = [s for s in ran if s.status == "finished"] or ran
        return min(finished, key=lambda s: s.cost) if finished else None

    @property
    def evaluations(self) -> int:
        return sum(s.evaluations for s in self.seeds)

    def spread(self) -> dict[str, Any]:
        """How far the seeds' results lie apart: best costs and each searched value's position in its range."""
        ran = [s for s in self.seeds if s.best_x is not None]
        if not ran:
            return {}
        costs = [s.cost for s in ran]
        space = search_space(self.controller)
        positions = {p.name: [round(p.fraction(float(p.decode(s.best_x[i]))), 3) for s in ran]
                     for i, p in enumerate(space.parameters)}
        return {"best_costs": costs, "relative_cost_spread": (max(costs) - min(costs)) / min(costs),
                "positions_in_range": positions,
                "note": "relative_cost_spread = (max - min) / min of the seeds' best costs; positions: 0 = low bound, "
                        "1 = high bound, in the search scale"}

    def as_dict(self) -> dict[str, Any]:
        space = search_space(self.controller)
        best = self.best
        gains = space.gains(best.best_x) if best is not None else None
        return {
            "status": self.status, "shipped_seed": best.seed if best else None,
            "best_cost": best.cost if best else None, "gains": dataclasses.asdict(gains) if gains else None,
            "near_bounds": (self.bound_review if self.bound_review is not None
                            else space.near_bounds(best.best_x) if best else []),
            "population": self.population, "evaluations": self.evaluations,
            "evaluations_per_seed": [s.evaluations for s in self.seeds],
            "wall_time_s": round(self.wall_time_s, 1), "cpu_time_s": round(self.cpu_time_s, 1),
            "batch_wall_s": {"count": len(self.batch_wall_s),
                             "median": float(np.median(self.batch_wall_s)) if self.batch_wall_s else None},
            "spread_across_seeds": self.spread(),
            "seeds": [s.as_dict(space) for s in self.seeds],
        }  # fmt: skip


class _StopSearch(Exception):  # noqa: N818 - a signal, not an error
    """Sent to the searches waiting for their costs when the run is interrupted."""


def _send_stop(answer: queue.Queue) -> None:
    """Stop a search at its next request (an answer it has not read yet comes first: it then asks again)."""
    answer.put(_StopSearch())


def initial_population(space: SearchSpace, population: int, seed: int) -> np.ndarray:
    """(population, dim) search points: a seeded Latin hypercube over the bounds, the same size for all."""
    from scipy.stats import qmc

    lo, hi = np.array(space.bounds).T
    return lo + (hi - lo) * qmc.LatinHypercube(d=space.dimension, rng=np.random.default_rng(seed)).random(population)


def tune_controller(space: SearchSpace, training: Training, *, population: int, generations: int,
                    seeds: Sequence[int], vehicle: VehicleParams | None = None, progress: bool = True,
                    evaluate_fn: Callable[..., Evaluation] | None = None) -> ControllerResult:
    """Differential evolution over ``space`` for every seed in lockstep (module docstring).

    KeyboardInterrupt keeps every seed's best of the whole generations so far.
    """
    from scipy.optimize import differential_evolution
    from tqdm import tqdm

    vehicle = vehicle or load_vehicle()
    evaluate_fn = evaluate_fn or evaluate
    labels = training.conditions.labels
    results = [SeedResult(seed) for seed in seeds]
    controller = ControllerResult(space.controller, results, population)
    requests: queue.Queue = queue.Queue()
    answers: list[queue.Queue] = [queue.Queue() for _ in seeds]

    def search(k: int) -> None:
        def objective(x: np.ndarray) -> np.ndarray:
            requests.put((k, np.atleast_2d(np.asarray(x, dtype=float).T).T))
            reply = answers[k].get()
            if isinstance(reply, BaseException):
                raise reply
            return reply

        try:
            out = differential_evolution(
                objective, space.bounds, strategy="best1bin", maxiter=generations,
                init=initial_population(space, population, seeds[k]), tol=0.0, atol=0.0, mutation=(0.5, 1.0),
                recombination=0.7, rng=seeds[k], callback=results[k].on_generation, polish=False,
                updating="deferred", vectorized=True,
            )
            results[k].status, results[k].message = "finished", str(out.message)
        except _StopSearch:
            results[k].message = "interrupted by the user (Ctrl-C)"
        except Exception as exc:  # noqa: BLE001 - reported in the record and on stderr; the other seeds go on
            results[k].status, results[k].message = "failed", f"error: {exc!r}"
        finally:
            requests.put((k, None))

    bar = tqdm(total=generations + 1, desc=f"{space.controller:>9}", unit="batch", disable=not progress,
               file=sys.stderr, dynamic_ncols=True)
    threads = [threading.Thread(target=search, args=(k,), name=f"de-{space.controller}-{s}", daemon=True)
               for k, s in enumerate(seeds)]
    started, cpu_started = time.perf_counter(), time.process_time()
    live = set(range(len(seeds)))
    for t in threads:
        t.start()
    try:
        while live:
            batch: dict[int, np.ndarray] = {}
            while len(batch) < len(live):
                try:
                    k, x = requests.get(timeout=0.2)
                except queue.Empty:
                    continue
                if x is None:
                    live.discard(k)
                else:
                    batch[k] = x
            if not batch:
                break
            order = sorted(batch)
            x_all = np.concatenate([batch[k] for k in order], axis=1)
            t0 = time.perf_counter()
            evaluation = evaluate_fn(space.controller, space.gains(x_all), x_all.shape[1], training, vehicle)
            controller.batch_wall_s.append(time.perf_counter() - t0)
            at = 0
            for k in order:
                n = batch[k].shape[1]
                part = Evaluation(*(a[at:at + n] for a in evaluation))
                results[k].see(batch[k], part, labels)
                answers[k].put(part.cost)
                at += n
            bar.update(1)
            bar.set_postfix_str(" ".join(f"{r.cost:.4g}" for r in results))
    except KeyboardInterrupt:
        for q in answers:
            _send_stop(q)
        for r in results:
            r.message = r.message or "interrupted by the user (Ctrl-C)"
    finally:
        for q in answers:  # a search still waiting (an error elsewhere) must not hang the join
            _send_stop(q)
        for t in threads:
            t.join(timeout=10.0)
        bar.close()
        controller.wall_time_s = time.perf_counter() - started
        controller.cpu_time_s = time.process_time() - cpu_started
    for r in results:
        if r.status not in ("finished", "failed"):
            r.status = "interrupted" if r.best_x is not None else "not run"
    return controller


@dataclass(frozen=True)
class Budget:
    """The same for every controller: population, generations, optimiser seeds."""

    population: int
    generations: int
    seeds: tuple[int, ...]

    @property
    def evaluations_per_seed(self) -> int:
        return self.population * (self.generations + 1)  # the initial population, then one per generation

    def as_dict(self) -> dict[str, Any]:
        return {"optimizer": OPTIMIZER, "population": self.population, "generations": self.generations,
                "seeds": list(self.seeds), "evaluations_per_seed": self.evaluations_per_seed,
                "evaluations_per_controller": self.evaluations_per_seed * len(self.seeds),
                "note": "the same population, generations and seeds for every controller; one evaluation = one "
                        "candidate flown in every training condition"}


def check_equal_budgets(results: Sequence[ControllerResult]) -> None:
    """Raise if two finished controllers were given different numbers of objective evaluations."""
    finished = {r.controller: r.evaluations for r in results if r.status == "finished"}
    if len(set(finished.values())) > 1:
        raise AssertionError(f"unequal tuning budgets: {finished}")


@dataclass
class TuningRun:
    results: list[ControllerResult]
    budget: Budget
    training: Training
    command: str
    started_utc: str
    wall_time_s: float = 0.0
    cpu_time_s: float = 0.0
    interrupted: bool = False
    plan: dict[str, Any] | None = None
    source: dict[str, str] = field(default_factory=dict)
    source_changed: list[str] = field(default_factory=list)
    executor: str = "this process"  # where the flights ran (the numbers do not depend on it)

    def record(self) -> dict[str, Any]:
        import scipy

        return {
            "command": self.command,
            "date_utc": self.started_utc,
            "budget": self.budget.as_dict(),
            "plan": self.plan,
            "objective": objective_description(),
            "training": self.training.as_dict(),
            "bounds": {r.controller: search_space(r.controller).as_dict() for r in self.results},
            "controllers": {r.controller: {**r.as_dict(), "flights": r.evaluations * len(self.training.conditions)}
                            for r in self.results},
            "best_cost": {r.controller: (r.best.cost if r.best else None) for r in self.results},
            "wall_time_s": {"total": round(self.wall_time_s, 1),
                            **{r.controller: round(r.wall_time_s, 1) for r in self.results}},
            "cpu_time_s": {"total": round(self.cpu_time_s, 1),
                           **{r.controller: round(r.cpu_time_s, 1) for r in self.results}},
            "interrupted": self.interrupted,
            "executor": self.executor,
            "source_sha256": self.source,
            "source_changed_during_run": self.source_changed,
            "versions": {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__},
        }


def objective_description() -> dict[str, Any]:
    return {
        "formula": "J = mean over the training conditions c of J_c; J_c = ITAE + W_clip * time_clipped_s + W_range * "
                   "(max(0, max_requested - Omega_max) + max(0, Omega_min - min_requested)) / Omega_max; "
                   "J_c = diverged_cost if not finite or max error > diverged_error_m",
        "itae": "integral of t |r_des - r| dt [m s^2]",
        "w_clip_per_s": W_CLIP_PER_S,
        "w_range": W_RANGE,
        "diverged_error_m": DIVERGED_ERROR_M,
        "diverged_cost": DIVERGED_COST,
    }


def tune(controllers: Sequence[str], budget: Budget, training: Training, *, progress: bool = True,
         command: str = "", plan: dict[str, Any] | None = None,
         checkpoint: Callable[[TuningRun], None] | None = None, executor: Executor = InProcess()) -> TuningRun:
    """Tune each controller in turn with the same budget; Ctrl-C keeps what finished (module docstring).

    ``checkpoint(run)`` is called after every controller (and at the end): write the files there. Each
    generation's flights are spread over ``executor`` (:func:`evaluate_on`: the same numbers on any).
    """
    with opened(executor):  # one pool or cluster for the whole run
        return _tune(controllers, budget, training, progress=progress, command=command, plan=plan,
                     checkpoint=checkpoint, executor=executor)


def _tune(controllers: Sequence[str], budget: Budget, training: Training, *, progress: bool, command: str,
          plan: dict[str, Any] | None, checkpoint: Callable[[TuningRun], None] | None,
          executor: Executor) -> TuningRun:
    vehicle = load_vehicle()
    run_ = TuningRun([], budget, training, command, datetime.now(UTC).isoformat(timespec="seconds"), plan=plan,
                     executor=str(executor))
    run_.source = source_fingerprint()
    started, cpu_started = time.perf_counter(), time.process_time()
    for name in controllers:
        if run_.interrupted:
            run_.results.append(ControllerResult(name, [SeedResult(s) for s in budget.seeds], budget.population))
            continue
        result = tune_controller(search_space(name), training, population=budget.population,
                                 generations=budget.generations, seeds=budget.seeds, vehicle=vehicle,
                                 progress=progress, evaluate_fn=evaluate_on(executor))
        if result.status == "finished" and result.best is not None:
            result.bound_review = review_near_bounds(search_space(name), result.best.best_x, training, vehicle)
        run_.results.append(result)
        run_.interrupted = result.status == "interrupted"
        for seed in result.seeds:
            if seed.status == "failed":
                print(f"{name}, seed {seed.seed}: {seed.message}", file=sys.stderr)
        if progress:
            best = result.best
            print(f"{name}: {result.status}, best cost {best.cost if best else math.nan:.4g} (seeds: "
                  + ", ".join(f"{s.cost:.4g}" for s in result.seeds) + f") after {result.seeds[0].generations} "
                  f"generations, {result.evaluations} evaluations, {result.wall_time_s:.0f} s", file=sys.stderr)
        run_.wall_time_s = time.perf_counter() - started
        run_.cpu_time_s = time.process_time() - cpu_started
        if checkpoint is not None:
            checkpoint(run_)
    check_equal_budgets(run_.results)
    now = source_fingerprint()
    run_.source_changed = sorted(f for f in set(now) | set(run_.source) if now.get(f) != run_.source.get(f))
    if run_.source_changed and progress:
        print("warning: source files changed during the run (the run used the code as loaded at its start): "
              + ", ".join(run_.source_changed), file=sys.stderr)
    return run_


_SOURCE_PACKAGES = ("quadrotor", "sim", "fcu", "gcs_tools")


def source_fingerprint() -> dict[str, str]:
    """SHA-256 of the loaded modules of the objective's packages and of the vehicle file."""
    import hashlib

    root = Path(__file__).resolve().parents[2]  # the repository
    files = {Path(m.__file__).resolve() for name, m in list(sys.modules.items())
             if name.split(".")[0] in _SOURCE_PACKAGES and getattr(m, "__file__", None)}
    files.add(Path(sys.modules["quadrotor"].__file__).resolve().parent / DEFAULT_VEHICLE_FILE)
    out = {}
    for path in sorted(files):
        if path.is_file():
            key = str(path.relative_to(root)) if path.is_relative_to(root) else str(path)
            out[key] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


# -- what a run costs ------------------------------------------------------------------------

def measure(controllers: Sequence[str], budget: Budget, training: Training, *, target_s: float | None = None,
            progress: bool = True) -> dict[str, Any]:
    """Fly one generation (population x seeds candidates, every training condition) per controller and
    say what the whole run costs, and how many generations fit in ``target_s`` of one core."""
    vehicle = load_vehicle()
    candidates = budget.population * len(budget.seeds)
    per_generation = {}
    for name in controllers:
        space = search_space(name)
        x = initial_population(space, candidates, budget.seeds[0]).T
        cpu, wall = time.process_time(), time.perf_counter()
        evaluate(name, space.gains(x), candidates, training, vehicle)
        per_generation[name] = {"cpu_s": round(time.process_time() - cpu, 2), "wall_s": round(time.perf_counter() - wall, 2)}
        if progress:
            print(f"{name}: one generation ({candidates} candidates x {len(training.conditions)} conditions = "
                  f"{candidates * len(training.conditions)} vehicles, {training.flight_time_s:g} s flights): "
                  f"{per_generation[name]['cpu_s']:.1f} s CPU, {per_generation[name]['wall_s']:.1f} s wall", file=sys.stderr)
    per_run = sum(v["cpu_s"] for v in per_generation.values())
    out: dict[str, Any] = {
        "measured_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "vehicles_per_generation": candidates * len(training.conditions),
        "flight_s": training.flight_time_s, "cpu_s_per_generation": per_generation,
        "cpu_s_per_generation_all_controllers": round(per_run, 2),
        "arithmetic": (f"({budget.generations} generations + the initial population) x {per_run:.1f} s CPU per "
                       f"generation of all {len(controllers)} controllers = "
                       f"{(budget.generations + 1) * per_run / 60.0:.1f} min of one core"),
    }
    if target_s is not None:
        fit = int(target_s // per_run) - 1
        out["target_s"] = target_s
        out["generations_that_fit"] = fit
        out["arithmetic_target"] = (f"{target_s:g} s / {per_run:.1f} s per generation = {target_s / per_run:.1f} batches "
                                    f"-> {fit} generations after the initial population")
    return out


# -- output ----------------------------------------------------------------------------------

def gains_toml(run_: TuningRun, record_name: str = "the JSON record") -> str:
    """Tables [pid] [geometric] [smc] [hybrid] (those with a result), loadable by ``load_gains``."""
    b = run_.budget
    lines = [
        f"# Gains from a recorded tuning run of gcs_tools/studies/tune.py (record: {record_name}).",
        f"# Command: {run_.command}" if run_.command else "# Command: gcs_tools.studies.tune.tune()",
        f"# Differential evolution, population {b.population}, generations {b.generations}, seeds "
        f"{', '.join(map(str, b.seeds))}: {b.evaluations_per_seed} evaluations per seed for every controller; "
        f"{run_.started_utc}.",
        f"# Objective: mean over {len(run_.training.conditions)} training conditions (case (i), case (ii) and drawn "
        f"ones, seed {run_.training.conditions.seed}, {'air' if run_.training.conditions.airborne.all() else 'ground'} "
        "start) of ITAE + penalties on rotor speeds outside the design range. Each table: the best seed.",
    ]
    for r in run_.results:
        if r.status != "finished":
            lines.append(f"# [{r.controller}]: {r.status}" + (" (best found so far)" if r.best is not None else ""))
    for r in run_.results:
        best = r.best
        if best is None:
            continue
        gains = search_space(r.controller).gains(best.best_x)
        lines += ["", f"[{r.controller}]",
                  f"# best cost {best.cost:.6g} (seed {best.seed}; seeds: {', '.join(f'{s.cost:.6g}' for s in r.seeds)})",
                  config.to_toml(gains).rstrip("\n")]
    return "\n".join(lines) + "\n"


def write_outputs(run_: TuningRun, out: Path, record: Path) -> None:
    """The gains TOML and the JSON record, each written whole (a temporary file renamed over the old one)."""
    for path, text in ((out, gains_toml(run_, record.name)),
                       (record, json.dumps(run_.record(), indent=2, default=_json_default) + "\n")):
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        tmp.replace(path)


def _json_default(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


# -- command line ----------------------------------------------------------------------------

def _controller_list(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in CONTROLLER_NAMES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"unknown controller(s) {', '.join(unknown) or '(none)'}; choose from {', '.join(CONTROLLER_NAMES)}")
    return list(dict.fromkeys(names))


def _population(text: str) -> int:
    value = int(text)
    if value < 5:
        raise argparse.ArgumentTypeError("must be at least 5 (differential evolution needs 5 or more candidates)")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return value


def _at_least_two(text: str) -> int:
    value = int(text)
    if value < 2:
        raise argparse.ArgumentTypeError("must be at least 2 (the nominal case (i) and case (ii))")
    return value


def _nonnegative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError("must be at least 0")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError("must be positive")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controllers", type=_controller_list, default=list(CONTROLLER_NAMES),
                        help="comma-separated list (default: %(default)s)")
    parser.add_argument("--population", type=_population, default=DEFAULT_POPULATION,
                        help="candidates per generation, the same for every controller (default: %(default)s)")
    parser.add_argument("--generations", type=_nonnegative_int, default=DEFAULT_GENERATIONS,
                        help="generations after the initial population (default: %(default)s)")
    parser.add_argument("--seeds", type=_positive_int, default=DEFAULT_SEEDS,
                        help="optimiser seeds per controller, --seed, --seed + 1, ... (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help="first optimiser seed (default: %(default)s)")
    parser.add_argument("--training-size", type=_at_least_two, default=DEFAULT_TRAINING_SIZE,
                        help="training conditions: case (i), case (ii) and drawn ones (default: %(default)s)")
    parser.add_argument("--training-seed", type=int, default=TRAINING_SEED,
                        help="seed of the drawn training conditions (default: %(default)s)")
    parser.add_argument("--start", choices=("air", "ground"), default="air",
                        help="start hovering at the start point (air) or on the ground as the paper (default: air)")
    parser.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), help="gains TOML to write (default: %(default)s)")
    parser.add_argument("--record", type=Path, default=None, help="JSON record (default: next to --out, .json)")
    parser.add_argument("--duration", type=_positive_float, default=None,
                        help="flight time [s] (default: the whole 25 s mission)")
    parser.add_argument("--measure", action="store_true",
                        help="fly one generation per controller, print what the run costs (JSON) and stop")
    parser.add_argument("--target-minutes", type=_positive_float, default=None,
                        help="with --measure: how many generations fit in this much of one core")
    parser.add_argument("--plan", type=Path, default=None, help="a --measure output to keep in the record")
    parser.add_argument("--review-record", type=Path, default=None, metavar="RECORD",
                        help="review the gains of RECORD left near a bound (review_near_bounds) and write the result "
                             "into it, then stop")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    add_executor_arguments(parser, default_workers=1)


def _training(args: argparse.Namespace) -> Training:
    return Training.paper(args.training_size, args.training_seed, airborne=args.start == "air",
                          duration_s=args.duration)


def run(args: argparse.Namespace) -> int:
    budget = Budget(args.population, args.generations, tuple(args.seed + k for k in range(args.seeds)))
    training = _training(args)
    if args.review_record is not None:
        return review_record(args.review_record)
    if args.measure:
        target = args.target_minutes * 60.0 if args.target_minutes else None
        print(json.dumps(measure(args.controllers, budget, training, target_s=target, progress=not args.quiet), indent=2))
        return 0
    plan = None
    if args.plan is not None:
        try:
            plan = json.loads(args.plan.read_text())
        except (OSError, ValueError) as exc:
            print(f"tune: cannot read --plan {args.plan}: {exc}", file=sys.stderr)
            return 2
    try:
        executor = executor_from(args, default_workers=1)
    except (ValueError, ExecutorUnavailableError) as exc:
        print(f"tune: {exc}", file=sys.stderr)
        return 2
    record = args.record if args.record is not None else args.out.with_suffix(".json")
    command = command_line(args, record)
    try:
        run_ = tune(args.controllers, budget, training, progress=not args.quiet, command=command, plan=plan,
                    checkpoint=lambda r: write_outputs(r, args.out, record), executor=executor)
    except ExecutorUnavailableError as exc:
        print(f"tune: {exc}", file=sys.stderr)
        return 2
    write_outputs(run_, args.out, record)
    print(f"wrote {args.out} and {record} ({run_.wall_time_s:.0f} s wall, {run_.cpu_time_s:.0f} s CPU)")
    for r in run_.results:
        best = r.best
        cost = f"{best.cost:.4g}" if best is not None else "-"
        seeds = ", ".join(f"{s.cost:.4g}" for s in r.seeds)
        print(f"  {r.controller:>9}: {r.status:<11} best cost {cost:>10} (seeds {seeds})  {r.evaluations} evaluations, "
              f"{r.wall_time_s:.0f} s")
        for nb in search_space(r.controller).near_bounds(best.best_x) if best is not None else []:
            print(f"             {nb['parameter']} = {nb['value']:.4g} at its {nb['bound']} bound "
                  f"{nb['bound_value']:g}: {nb['action']}")
    if any(r.status == "failed" for r in run_.results):
        return 1
    return 130 if run_.interrupted else 0


def review_record(path: Path) -> int:
    """``--review-record``: :func:`review_near_bounds` on the shipped gains of a finished run's record, on the
    record's own training set; the record gets the reviewed entries and a note of when and how."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        print(f"tune: cannot read {path}: {exc}", file=sys.stderr)
        return 2
    t = record["training"]
    training = Training.paper(t["size"], t["seed"], airborne=all(c["start"] == "air" for c in t["conditions"]),
                              duration_s=None if t["duration_s"] == paper_trajectory().duration_s else t["duration_s"])
    for name, c in record["controllers"].items():
        if c.get("status") != "finished" or not c.get("gains"):
            continue
        space = search_space(name)
        c["near_bounds"] = review_near_bounds(space, space.point(c["gains"]), training)
        for nb in c["near_bounds"]:
            print(f"{name}: {nb['parameter']} = {nb['value']:.4g} at its {nb['bound']} bound: {nb['action']}")
    record["bound_review"] = {"date_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                              "command": f"python -m gcs_tools tune --review-record {path}",
                              "note": "the shipped gains' near-bound entries reviewed after the run by review_near_bounds "
                                      "(the objective flown at the gain, at the bound and past it); the gains themselves "
                                      "are the run's, unchanged"}
    path.write_text(json.dumps(record, indent=2, default=_json_default) + "\n")
    return 0


def command_line(args: argparse.Namespace, record: Path) -> str:
    """The command that repeats this run, every option spelled out."""
    words = ["python", "-m", "gcs_tools", "tune", "--controllers", ",".join(args.controllers),
             "--population", str(args.population), "--generations", str(args.generations), "--seeds", str(args.seeds),
             "--seed", str(args.seed), "--training-size", str(args.training_size), "--training-seed",
             str(args.training_seed), "--start", args.start, "--out", str(args.out), "--record", str(record)]
    if args.duration is not None:
        words += ["--duration", f"{args.duration:g}"]
    return " ".join(shlex.quote(w) for w in words)


def main(argv: list[str] | None = None) -> int:
    """``python -m gcs_tools.studies.tune``: the same command without the dispatcher."""
    parser = argparse.ArgumentParser(prog="python -m gcs_tools.studies.tune", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
