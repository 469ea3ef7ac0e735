"""Tune the four controllers' gains by differential evolution on the paper's mission (section 5).

``python -m gcs_tools tune [--controllers pid,geometric,smc,hybrid] [--generations G] [--popsize P]
[--seed S] [--out FILE.toml] [--record FILE.json] [--duration S]``

The paper tuned every controller with a genetic algorithm minimising ITAE "with rotor speeds
within the design range". Here every controller gets the same optimiser
(``scipy.optimize.differential_evolution``, best1bin, Latin-hypercube start, no polishing) and
the same budget (population multiplier, generations, seed), or the comparison is not fair.

Objective (one candidate gain set, smaller is better)::

    J = J_case(i) + J_case(ii)
    J_case = ITAE + W_CLIP * time_clipped_s + W_RANGE * (excess_above + excess_below) / Omega_max

* ITAE = integral of t |r_des - r| dt over the flight [m s^2] (gcs_tools.studies.metrics).
* case (i): no disturbance, exact model; case (ii): Delta(t) = A sin(w t) with |A| = 3 on the
  position and attitude states and mass and inertia 10 % above the controller's model
  (``quadrotor.scenario.CASE_II``).
* time_clipped_s: time with any rotor speed the law asks for (Eq. 7) outside the design range
  [Omega_min, Omega_max] of the vehicle, i.e. clipped by the mixer [s]; W_CLIP = 1000 per second
  (one clipped 2 ms attitude tick costs 2, as much as a large share of a good flight's ITAE).
* excess_above = max(0, max requested Omega - Omega_max), excess_below = max(0, Omega_min - min
  requested Omega) (a negative requested Omega stands for a negative Omega^2) [rad/s]; W_RANGE =
  100 per Omega_max of excess. It grades how far out of range a candidate asks to go.
* A flight that is not finite (any non-finite tracking error sample, which the metrics leave
  out of the ITAE), or whose tracking error ever exceeds DIVERGED_ERROR_M = 50 m (the mission
  spans about 35 m: the vehicle is lost), costs DIVERGED_COST = 1e6 for that case.

So the minimum is the smallest ITAE among the candidates that stay inside the design range,
which is the paper's criterion written as a penalty.

One objective call evaluates a whole generation: the S candidates are stacked twice into one
batched flight of 2 S vehicles (``ops=BATCH``, gains, disturbance and uncertainty as (2 S,)
arrays: zero / exact for the first S, case (ii) values for the second S), so that
``differential_evolution(vectorized=True, updating='deferred')`` costs one flight per generation.

Search space: every gain between bounds, on a log10 scale where it spans decades. The hybrid's
K is searched as a fraction K/C in [0, 0.95] of its C, so C > K (needed by the boundary layer of
Eq. 19) holds for every candidate; SMC with ERL has no such condition and searches K directly
over the same decades as C. The disturbance bound the sliding-mode laws assume (bound_position,
bound_attitude = F of Eq. 17) is fixed at the case (ii) amplitude 3 and not tuned: the controller
is told the bound, as in the paper. PID: its tilt clamp ``max_tilt_rad`` is tuned (the
small-angle law depends on it strongly: 0.6 rad doubles the ITAE of the hand-set gains, 1.0 rad
loses the vehicle in case (i)), its integrator clamp ``integral_limit_m_s`` is fixed at the
default 2 m s (the integral authority is tuned through ki).

Ctrl-C stops the search cleanly: the best candidate found so far is kept for the controller in
progress, and the files are written for what has finished (the record says which).

The record also holds a SHA-256 of every source file the objective runs (the loaded modules of
quadrotor, sim, fcu and gcs_tools, and the vehicle file), taken when the run starts: tuned gains
are only optimal for that code, and the fingerprint tells when a record has gone stale.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from fcu.core.controllers import CONTROLLER_NAMES, GAIN_TYPES
from fcu.core.trajectory import paper_trajectory
from gcs_tools.studies.closed_loop import FlightSetup, flight_setup, fly
from gcs_tools.studies.metrics import FlightMetrics
from quadrotor import config
from quadrotor.backend import BATCH
from quadrotor.disturbance import Disturbance, Uncertainty
from quadrotor.params import DEFAULT_VEHICLE_FILE, VehicleParams, load_vehicle
from quadrotor.scenario import CASE_I, CASE_II, CASE_II_AMPLITUDE
from quadrotor.vec import Vec3

W_CLIP_PER_S = 1000.0  # cost per second with a rotor outside the design range
W_RANGE = 100.0  # cost per Omega_max of requested speed beyond the range
DIVERGED_ERROR_M = 50.0  # tracking error beyond which the vehicle counts as lost
DIVERGED_COST = 1.0e6  # cost of one lost (or non-finite) flight: large but finite

DEFAULT_POPSIZE = 15
DEFAULT_GENERATIONS = 30
DEFAULT_SEED = 20240611
DEFAULT_OUT = "tuned_gains.toml"


# -- search spaces ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Parameter:
    """One searched quantity: a gain field, or a ratio (``*_over_c``) that sets one."""

    name: str
    low: float
    high: float
    log: bool = False  # searched as log10(value)

    @property
    def search_bounds(self) -> tuple[float, float]:
        return (math.log10(self.low), math.log10(self.high)) if self.log else (self.low, self.high)

    def decode(self, u: np.ndarray) -> np.ndarray:
        return np.power(10.0, u) if self.log else np.asarray(u, dtype=float)

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "low": self.low, "high": self.high, "scale": "log10" if self.log else "linear"}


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

    def as_dict(self) -> dict[str, Any]:
        return {
            "parameters": [p.as_dict() for p in self.parameters],
            "fixed": dict(self.fixed),
            "derived": {gain: f"{ratio} * {base}" for gain, (ratio, base) in self.ratios.items()},
        }


def _sliding_space(controller: str) -> SearchSpace:
    fixed = {"bound_position": CASE_II_AMPLITUDE, "bound_attitude": CASE_II_AMPLITUDE}
    position = [Parameter("c_position", 0.3, 20.0, True), Parameter("eta_position", 0.01, 30.0, True)]
    attitude = [Parameter("c_attitude", 2.0, 150.0, True), Parameter("eta_attitude", 0.01, 300.0, True)]
    if controller == "hybrid":  # C > K by construction (Eq. 19)
        ks = [Parameter("k_position_over_c", 0.0, 0.95), Parameter("k_attitude_over_c", 0.0, 0.95)]
        ratios = {"k_position": ("k_position_over_c", "c_position"),
                  "k_attitude": ("k_attitude_over_c", "c_attitude")}
    else:  # SMC with ERL: K free over the decades of C
        ks = [Parameter("k_position", 0.03, 20.0, True), Parameter("k_attitude", 0.2, 150.0, True)]
        ratios = {}
    return SearchSpace(controller, (position[0], ks[0], position[1], attitude[0], ks[1], attitude[1]), fixed, ratios)


def search_space(controller: str) -> SearchSpace:
    """The bounds of the fair comparison (module docstring); PD-equivalents span the same decades."""
    if controller == "pid":
        return SearchSpace("pid", (
            Parameter("kp_xy", 0.3, 60.0, True), Parameter("kd_xy", 0.3, 30.0, True),
            Parameter("ki_xy", 0.01, 20.0, True),
            Parameter("kp_z", 0.3, 60.0, True), Parameter("kd_z", 0.3, 30.0, True),
            Parameter("ki_z", 0.01, 20.0, True),
            Parameter("kp_attitude", 10.0, 8000.0, True), Parameter("kd_attitude", 1.0, 300.0, True),
            Parameter("kp_yaw", 10.0, 8000.0, True), Parameter("kd_yaw", 1.0, 300.0, True),
            Parameter("max_tilt_rad", 0.3, 1.2),
        ), {"integral_limit_m_s": 2.0})
    if controller == "geometric":
        return SearchSpace("geometric", (
            Parameter("k_position", 0.3, 150.0, True), Parameter("k_velocity", 0.3, 60.0, True),
            Parameter("k_rotation", 10.0, 15000.0, True), Parameter("k_angular_velocity", 1.0, 300.0, True),
        ))
    if controller in ("smc", "hybrid"):
        return _sliding_space(controller)
    raise ValueError(f"unknown controller {controller!r}; choose from {', '.join(CONTROLLER_NAMES)}")


# -- objective -------------------------------------------------------------------------------

class Evaluation(NamedTuple):
    """Per-candidate cost and its parts, (S,) arrays; index 0 is case (i), 1 case (ii)."""

    cost: np.ndarray
    itae: tuple[np.ndarray, np.ndarray]
    time_clipped_s: tuple[np.ndarray, np.ndarray]
    range_excess_rad_s: tuple[np.ndarray, np.ndarray]
    diverged: tuple[np.ndarray, np.ndarray]

    def row(self, i: int) -> dict[str, Any]:
        return {
            "cost": float(self.cost[i]),
            "itae_case_i_m_s2": float(self.itae[0][i]), "itae_case_ii_m_s2": float(self.itae[1][i]),
            "time_clipped_case_i_s": float(self.time_clipped_s[0][i]),
            "time_clipped_case_ii_s": float(self.time_clipped_s[1][i]),
            "range_excess_case_i_rad_s": float(self.range_excess_rad_s[0][i]),
            "range_excess_case_ii_rad_s": float(self.range_excess_rad_s[1][i]),
            "diverged_case_i": bool(self.diverged[0][i]), "diverged_case_ii": bool(self.diverged[1][i]),
        }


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


def _stack(a: Any, b: Any, n: int) -> np.ndarray:
    return np.concatenate([np.broadcast_to(np.asarray(a, dtype=float), (n,)),
                           np.broadcast_to(np.asarray(b, dtype=float), (n,))])


@dataclass(frozen=True)
class Cases:
    """The two flights of the objective: case (i) clean, case (ii) disturbed and uncertain."""

    clean: FlightSetup
    disturbed: FlightSetup

    @classmethod
    def paper(cls, duration_s: float | None = None) -> Cases:
        trajectory = paper_trajectory()
        clean = flight_setup(CASE_I, trajectory)
        disturbed = flight_setup(CASE_II, trajectory)
        return cls(dataclasses.replace(clean, duration_s=duration_s),
                   dataclasses.replace(disturbed, duration_s=duration_s))

    def stacked(self, n: int) -> FlightSetup:
        """One scenario for 2 n vehicles: the first n fly case (i), the last n case (ii)."""
        d0, d1 = self.clean.disturbance, self.disturbed.disturbance
        u0, u1 = self.clean.uncertainty, self.disturbed.uncertainty
        disturbance = Disturbance(
            Vec3(*(_stack(a, b, n) for a, b in zip(d0.linear_amplitude_m_s2, d1.linear_amplitude_m_s2))),
            Vec3(*(_stack(a, b, n) for a, b in zip(d0.angular_amplitude_rad_s2, d1.angular_amplitude_rad_s2))),
            _stack(d0.frequency_rad_s, d1.frequency_rad_s, n),
            _stack(d0.phase_rad, d1.phase_rad, n),
        )
        uncertainty = Uncertainty(_stack(u0.mass_factor, u1.mass_factor, n),
                                  _stack(u0.inertia_factor, u1.inertia_factor, n))
        return dataclasses.replace(self.clean, disturbance=disturbance, uncertainty=uncertainty)

    def as_dict(self) -> dict[str, Any]:
        d1, u1 = self.disturbed.disturbance, self.disturbed.uncertainty
        return {
            "duration_s": self.clean.flight_time_s,
            "case_i": "no disturbance, exact model",
            "case_ii": {
                "amplitude": CASE_II_AMPLITUDE,
                "linear_amplitude_m_s2": [float(v) for v in d1.linear_amplitude_m_s2],
                "angular_amplitude_rad_s2": [float(v) for v in d1.angular_amplitude_rad_s2],
                "frequency_rad_s": float(d1.frequency_rad_s), "phase_rad": float(d1.phase_rad),
                "mass_factor": float(u1.mass_factor), "inertia_factor": float(u1.inertia_factor),
            },
        }


def evaluate(controller: str, gains: Any, count: int, cases: Cases, vehicle: VehicleParams | None = None) -> Evaluation:
    """Fly ``count`` candidates (gain fields (count,) arrays or floats) in both cases in one batch."""
    vehicle = vehicle or load_vehicle()
    stacked = type(gains)(**{f.name: _stack(getattr(gains, f.name), getattr(gains, f.name), count)
                             for f in dataclasses.fields(gains)})
    flight = fly(controller, cases.stacked(count), vehicle=vehicle, gains=stacked, ops=BATCH, batch_size=2 * count)
    cost, clipped, excess, diverged = case_cost(flight.metrics, vehicle)
    itae = np.asarray(flight.metrics.itae_m_s2, dtype=float)
    halves = (slice(0, count), slice(count, 2 * count))
    return Evaluation(cost[halves[0]] + cost[halves[1]], tuple(itae[h] for h in halves),
                      tuple(clipped[h] for h in halves), tuple(excess[h] for h in halves),
                      tuple(diverged[h] for h in halves))


class BatchObjective:
    """The vectorised objective for differential evolution; remembers the best candidate seen."""

    def __init__(self, space: SearchSpace, cases: Cases, vehicle: VehicleParams) -> None:
        self.space, self.cases, self.vehicle = space, cases, vehicle
        self.evaluations = 0
        self.batches = 0
        self.population = 0  # size of the first batch: the initial population
        self.best_cost = math.inf
        self.best_x: np.ndarray | None = None
        self.best_parts: dict[str, Any] | None = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            x = x[:, None]
        count = x.shape[1]
        result = evaluate(self.space.controller, self.space.gains(x), count, self.cases, self.vehicle)
        self.evaluations += count
        self.batches += 1
        self.population = self.population or count
        i = int(np.argmin(result.cost))
        if result.cost[i] < self.best_cost:
            self.best_cost = float(result.cost[i])
            self.best_x = x[:, i].copy()
            self.best_parts = result.row(i)
        return result.cost


# -- the search ------------------------------------------------------------------------------

@dataclass
class ControllerResult:
    controller: str
    status: str  # "finished", "interrupted" (best so far kept) or "not run"
    gains: Any = None
    cost: float = math.inf
    parts: dict[str, Any] | None = None
    generations: int = 0
    population: int = 0
    evaluations: int = 0
    wall_time_s: float = 0.0
    message: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "status": self.status, "best_cost": self.cost if math.isfinite(self.cost) else None,
            "best_parts": self.parts, "generations_completed": self.generations, "population": self.population,
            "evaluations": self.evaluations, "flights": 2 * self.evaluations,
            "wall_time_s": round(self.wall_time_s, 1), "optimizer_message": self.message,
            "gains": dataclasses.asdict(self.gains) if self.gains is not None else None,
        }


def tune_controller(space: SearchSpace, cases: Cases, *, popsize: int, generations: int, seed: int,
                    vehicle: VehicleParams | None = None, progress: bool = True) -> ControllerResult:
    """Differential evolution over ``space``; KeyboardInterrupt keeps the best found so far."""
    from scipy.optimize import differential_evolution
    from tqdm import tqdm

    vehicle = vehicle or load_vehicle()
    objective = BatchObjective(space, cases, vehicle)
    result = ControllerResult(space.controller, "interrupted")
    bar = tqdm(total=generations, desc=f"{space.controller:>9}", unit="gen", disable=not progress,
               file=sys.stderr, dynamic_ncols=True)

    def callback(intermediate_result) -> None:  # the name tells scipy to pass an OptimizeResult
        result.generations += 1
        bar.update(1)
        bar.set_postfix(best=f"{intermediate_result.fun:.4g}", evals=objective.evaluations)

    started = time.perf_counter()
    try:
        out = differential_evolution(
            objective, space.bounds, strategy="best1bin", maxiter=generations, popsize=popsize,
            tol=0.0, atol=0.0, mutation=(0.5, 1.0), recombination=0.7, rng=seed, callback=callback,
            polish=False, init="latinhypercube", updating="deferred", vectorized=True,
        )
        result.status, result.message = "finished", str(out.message)
    except KeyboardInterrupt:
        result.message = "interrupted by the user (Ctrl-C)"
    finally:
        bar.close()
    result.wall_time_s = time.perf_counter() - started
    result.evaluations = objective.evaluations
    result.population = objective.population
    if objective.best_x is not None:
        result.gains = space.gains(objective.best_x)
        result.cost = objective.best_cost
        result.parts = objective.best_parts
    elif result.status == "interrupted":
        result.status = "not run"
    return result


@dataclass
class TuningRun:
    results: list[ControllerResult]
    popsize: int
    generations: int
    seed: int
    cases: Cases
    command: str
    started_utc: str
    wall_time_s: float = 0.0
    interrupted: bool = False
    source: dict[str, str] = field(default_factory=dict)
    source_changed: list[str] = field(default_factory=list)

    def record(self) -> dict[str, Any]:
        import scipy

        return {
            "command": self.command,
            "date_utc": self.started_utc,
            "seed": self.seed,
            "budget": {
                "optimizer": "scipy.optimize.differential_evolution(strategy='best1bin', init='latinhypercube', "
                             "mutation=(0.5, 1.0), recombination=0.7, tol=0, polish=False, "
                             "updating='deferred', vectorized=True)",
                "popsize": self.popsize,
                "population": {r.controller: r.population for r in self.results},
                "generations": self.generations,
                "evaluations": {r.controller: r.evaluations for r in self.results},
                "note": "same popsize multiplier, generations and seed for every controller; one evaluation "
                        "= one candidate flown in case (i) and case (ii)",
            },
            "objective": objective_description(),
            "cases": self.cases.as_dict(),
            "bounds": {r.controller: search_space(r.controller).as_dict() for r in self.results},
            "controllers": {r.controller: r.as_dict() for r in self.results},
            "best_cost": {r.controller: (r.cost if math.isfinite(r.cost) else None) for r in self.results},
            "wall_time_s": {"total": round(self.wall_time_s, 1),
                            **{r.controller: round(r.wall_time_s, 1) for r in self.results}},
            "interrupted": self.interrupted,
            "source_sha256": self.source,
            "source_changed_during_run": self.source_changed,
            "versions": {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__},
        }


def objective_description() -> dict[str, Any]:
    return {
        "formula": "J = J_i + J_ii; J_case = ITAE + W_clip * time_clipped_s + W_range * "
                   "(max(0, max_requested - Omega_max) + max(0, Omega_min - min_requested)) / Omega_max; "
                   "J_case = diverged_cost if not finite or max error > diverged_error_m",
        "itae": "integral of t |r_des - r| dt [m s^2]",
        "w_clip_per_s": W_CLIP_PER_S,
        "w_range": W_RANGE,
        "diverged_error_m": DIVERGED_ERROR_M,
        "diverged_cost": DIVERGED_COST,
    }


def tune(controllers: Sequence[str], *, popsize: int, generations: int, seed: int,
         duration_s: float | None = None, progress: bool = True, command: str = "") -> TuningRun:
    """Tune each controller in turn with the same budget; stops at Ctrl-C keeping what finished."""
    cases = Cases.paper(duration_s)
    vehicle = load_vehicle()
    run_ = TuningRun([], popsize, generations, seed, cases, command,
                     datetime.now(UTC).isoformat(timespec="seconds"))
    run_.source = source_fingerprint()
    started = time.perf_counter()
    for name in controllers:
        if run_.interrupted:
            run_.results.append(ControllerResult(name, "not run"))
            continue
        result = tune_controller(search_space(name), cases, popsize=popsize, generations=generations, seed=seed,
                                 vehicle=vehicle, progress=progress)
        run_.results.append(result)
        run_.interrupted = result.status != "finished"
        if progress:
            print(f"{name}: {result.status}, best cost {result.cost:.4g} after {result.generations} generations, "
                  f"{result.evaluations} evaluations, {result.wall_time_s:.0f} s", file=sys.stderr)
    run_.wall_time_s = time.perf_counter() - started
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


# -- output ----------------------------------------------------------------------------------

def gains_toml(run_: TuningRun, record_name: str = "the JSON record") -> str:
    """Tables [pid] [geometric] [smc] [hybrid] (those with a result), loadable by ``load_gains``."""
    budget = (f"differential evolution, popsize {run_.popsize}, generations {run_.generations}, "
              f"seed {run_.seed}, the same for every controller")
    lines = [
        f"# Gains from a recorded tuning run of gcs_tools/studies/tune.py (record: {record_name}).",
        f"# Command: {run_.command}" if run_.command else "# Command: gcs_tools.studies.tune.tune()",
        f"# {budget}; {run_.started_utc}.",
        "# Objective: ITAE case (i) + ITAE case (ii) + penalty on rotor speeds outside the design range.",
    ]
    for r in run_.results:
        if r.status != "finished":
            lines.append(f"# [{r.controller}]: {r.status}" + (" (best found so far)" if r.gains is not None else ""))
    for r in run_.results:
        if r.gains is None:
            continue
        lines += ["", f"[{r.controller}]", f"# best cost {r.cost:.6g}", config.to_toml(r.gains).rstrip("\n")]
    return "\n".join(lines) + "\n"


def write_outputs(run_: TuningRun, out: Path, record: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    record.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(gains_toml(run_, record.name))
    record.write_text(json.dumps(run_.record(), indent=2, default=_json_default) + "\n")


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


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError("must be positive")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controllers", type=_controller_list, default=list(CONTROLLER_NAMES),
                        help="comma-separated list (default: %(default)s)")
    parser.add_argument("--generations", type=_positive_int, default=DEFAULT_GENERATIONS,
                        help="differential-evolution generations per controller (default: %(default)s)")
    parser.add_argument("--popsize", type=_positive_int, default=DEFAULT_POPSIZE,
                        help="population multiplier: population = popsize x searched parameters (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help="optimiser seed (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), help="gains TOML to write (default: %(default)s)")
    parser.add_argument("--record", type=Path, default=None, help="JSON record (default: next to --out, .json)")
    parser.add_argument("--duration", type=_positive_float, default=None,
                        help="flight time [s] (default: the whole 25 s mission)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    record = args.record if args.record is not None else args.out.with_suffix(".json")
    command = command_line(args, record)
    run_ = tune(args.controllers, popsize=args.popsize, generations=args.generations, seed=args.seed,
                duration_s=args.duration, progress=not args.quiet, command=command)
    write_outputs(run_, args.out, record)
    print(f"wrote {args.out} and {record} ({run_.wall_time_s:.0f} s)")
    for r in run_.results:
        cost = f"{r.cost:.4g}" if math.isfinite(r.cost) else "-"
        print(f"  {r.controller:>9}: {r.status:<11} best cost {cost:>10}  {r.evaluations} evaluations, "
              f"{r.wall_time_s:.0f} s")
    return 130 if run_.interrupted else 0


def command_line(args: argparse.Namespace, record: Path) -> str:
    """The command that repeats this run, every option spelled out."""
    words = ["python", "-m", "gcs_tools", "tune", "--controllers", ",".join(args.controllers),
             "--generations", str(args.generations), "--popsize", str(args.popsize), "--seed", str(args.seed),
             "--out", str(args.out), "--record", str(record)]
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
