"""Batched studies: every controller flown in a set of conditions, and the Monte Carlo summary of a held-out set.

:func:`fly_conditions` flies a :class:`~gcs_tools.studies.conditions.Conditions` set (the held-out
Monte Carlo vehicles, compare's sweeps and its other readings of the claims) with every controller:
in chunks, each chunk one BATCH flight per controller ((N,) arrays, no per-tick history: the
figures are accumulated online, ``metrics.MetricsAccumulator`` and ``metrics.ClaimFiguresAccumulator``),
the controllers' flights spread over worker processes or a Dask cluster (``gcs_tools.studies.parallel``). Every
controller flies the same chunk: an interrupted study keeps the chunks every controller finished,
so the controllers are still compared on the same vehicles.

:func:`run_monte_carlo` draws ``count`` conditions (``conditions.held_out_set``: direction,
frequency 0.3-10 rad/s, phase, amplitude up to |A|, mass and inertia +-10 %, never the training
seed) and summarises them per controller: median, p95 and worst of each figure, the fraction of
vehicles lost and the fraction that clipped. Vehicle k is the same whatever the count and the
chunk size.

Ctrl-C (KeyboardInterrupt) stops at once; the result covers the chunks that finished and says how many.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from fcu.core.controllers import CONTROLLER_NAMES, Controller, load_gains, make_controller
from fcu.core.controllers.hybrid_integral import NAME as HYBRID_INTEGRAL
from fcu.core.controllers.hybrid_integral import HybridIntegralController, HybridIntegralGains
from fcu.core.trajectory import MinimumSnapTrajectory, TimeAllocation, paper_trajectory
from gcs_tools.studies.claim_figures import ClaimFigures, ClaimFiguresAccumulator
from gcs_tools.studies.closed_loop import fly
from gcs_tools.studies.conditions import HELD_OUT_SEED, PAPER_DISTRIBUTION, Conditions, held_out_set
from gcs_tools.studies.metrics import FlightMetrics
from gcs_tools.studies.parallel import Executor, InProcess, ProcessPool, run_task, run_tasks
from quadrotor.backend import BATCH, SCALAR, Backend
from quadrotor.params import VehicleParams, load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.scenario import CASE_II_AMPLITUDE, PAPER_MISSION

DEFAULT_CHUNK_SIZE = 512
# Figures summarised per controller: FlightMetrics field -> (label, unit). Larger is worse for each.
FIGURES: dict[str, tuple[str, str]] = {
    "convergence_time_s": ("convergence time", "s"),
    "rms_error_after_convergence_m": ("RMS error after convergence", "m"),
    "steady_state_error_m": ("steady-state error", "m"),
    "max_error_m": ("max error", "m"),
    "itae_m_s2": ("ITAE", "m s^2"),
    "rotor_speed_max_rad_s": ("max requested rotor speed", "rad/s"),
    "time_clipped_s": ("time clipped", "s"),
}


# ----- which reference, which controllers -----------------------------------------------------

@dataclass(frozen=True)
class MissionReference:
    """The paper's reference by its recipe: a worker process plans it again (once: it is cached), because a
    planned trajectory does not pickle."""

    allocation: str = TimeAllocation.SNAP_OPTIMAL.value
    duration_s: float = PAPER_MISSION.duration_s

    def trajectory(self) -> MinimumSnapTrajectory:
        return _planned(str(self.allocation), float(self.duration_s))


@functools.lru_cache(maxsize=8)
def _planned(allocation: str, duration_s: float) -> MinimumSnapTrajectory:
    return paper_trajectory(allocation, duration_s)


# ----- which controllers --------------------------------------------------------------------

@dataclass(frozen=True)
class ControllerSpec:
    """A controller a study flies: one of the four by name (shipped gains unless given), or the ablation."""

    name: str
    gains: Any = None

    def build(self, vehicle: VehicleParams, ops: Backend = SCALAR) -> Controller:
        if self.name == HYBRID_INTEGRAL:  # not in the paper: the shipped hybrid gains and its own K_I
            gains = self.gains or HybridIntegralGains.shipped(load_gains("hybrid"))
            return HybridIntegralController(vehicle, gains, ops)
        return make_controller(self.name, vehicle, self.gains, ops)


PAPER_CONTROLLERS: tuple[ControllerSpec, ...] = tuple(ControllerSpec(n) for n in CONTROLLER_NAMES)
ABLATION = ControllerSpec(HYBRID_INTEGRAL)


# ----- figures of many flights --------------------------------------------------------------

def _take(value: Any, index: Any, n: int) -> Any:
    a = np.asarray(value)
    return np.broadcast_to(a, (n,))[index] if a.ndim <= 1 else a[index]


@dataclass(frozen=True)
class FleetFigures:
    """One controller's figures over N flights: (N,) arrays, vehicle k = condition k."""

    metrics: FlightMetrics
    claims: ClaimFigures
    wall_time_s: float = 0.0

    def __post_init__(self) -> None:
        sizes = [np.size(getattr(self.metrics, f)) for f in _METRIC_ARRAYS]
        sizes += [np.size(getattr(self.claims, f)) for f in _CLAIM_ARRAYS]
        n = max(sizes)  # a figure the whole batch shares (a window without late ticks) is broadcast
        object.__setattr__(self, "metrics", _broadcast_metrics(self.metrics, n))
        object.__setattr__(self, "claims", _broadcast_claims(self.claims, n))

    def __len__(self) -> int:
        return len(self.metrics.itae_m_s2)

    def take(self, index: Any) -> FleetFigures:
        n = len(self)
        m = dataclasses.replace(self.metrics, **{f: _take(getattr(self.metrics, f), index, n) for f in _METRIC_ARRAYS})
        c = self.claims
        claims = dataclasses.replace(c, convergence_time_s={k: _take(v, index, n) for k, v in c.convergence_time_s.items()},
                                     **{f: _take(getattr(c, f), index, n) for f in _CLAIM_ARRAYS})
        return FleetFigures(m, claims, self.wall_time_s)

    def at(self, i: int) -> tuple[FlightMetrics, ClaimFigures]:
        """Flight ``i`` as floats."""
        m = dataclasses.replace(self.metrics, **{f: float(np.asarray(getattr(self.metrics, f))[i]) for f in _METRIC_ARRAYS})
        return m, self.claims.at(i)

    @classmethod
    def concat(cls, parts: Sequence[FleetFigures]) -> FleetFigures:
        first = parts[0]
        m = dataclasses.replace(first.metrics, **{f: np.concatenate([getattr(p.metrics, f) for p in parts])
                                                  for f in _METRIC_ARRAYS},
                                faults=sum(int(np.sum(p.metrics.faults)) for p in parts))
        c = first.claims
        claims = dataclasses.replace(
            c, convergence_time_s={k: np.concatenate([p.claims.convergence_time_s[k] for p in parts])
                                   for k in c.convergence_time_s},
            **{f: np.concatenate([getattr(p.claims, f) for p in parts]) for f in _CLAIM_ARRAYS})
        return cls(m, claims, sum(p.wall_time_s for p in parts))


_METRIC_ARRAYS = tuple(f.name for f in fields(FlightMetrics) if f.name != "faults")
_CLAIM_ARRAYS = tuple(f.name for f in fields(ClaimFigures) if f.name not in ("window_s", "convergence_time_s"))


def _broadcast_metrics(m: FlightMetrics, n: int) -> FlightMetrics:
    return dataclasses.replace(m, **{f: np.broadcast_to(np.asarray(getattr(m, f), dtype=float), (n,)).copy()
                                     for f in _METRIC_ARRAYS})


def _broadcast_claims(c: ClaimFigures, n: int) -> ClaimFigures:
    return dataclasses.replace(
        c, convergence_time_s={k: np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()
                               for k, v in c.convergence_time_s.items()},
        **{f: np.broadcast_to(np.asarray(getattr(c, f), dtype=bool if f == "lost" else float), (n,)).copy()
           for f in _CLAIM_ARRAYS})


@dataclass(frozen=True)
class ChunkTask:
    """One batch flight: one controller in some conditions, or the hybrid and its ablation together
    (a task of ``parallel.run_tasks``)."""

    specs: tuple[ControllerSpec, ...]
    chunk: int
    first: int  # index of its first condition in the whole set
    conditions: Conditions
    reference: MissionReference
    duration_s: float | None
    mixer_mode: str

    def run(self) -> dict[str, FleetFigures]:
        vehicle = load_vehicle()
        rates = LoopRates()
        trajectory = self.reference.trajectory()
        n, copies = len(self.conditions), len(self.specs)
        setup = self.conditions.setup(trajectory, self.duration_s, repeat=copies)
        claims = ClaimFiguresAccumulator(setup.flight_time_s, rates.attitude_dt_s, trajectory.waypoint_times_s[1:-1],
                                         BATCH)
        controller = self.specs[0].build(vehicle, BATCH) if copies == 1 else _hybrid_with_ablation(self.specs, n, vehicle)
        started = time.perf_counter()
        flight = fly(controller, setup, vehicle=vehicle, rates=rates, ops=BATCH, batch_size=n * copies,
                     mixer_mode=self.mixer_mode, observer=claims)
        fleet = FleetFigures(flight.metrics, claims.result(), (time.perf_counter() - started) / copies)
        return {spec.name: fleet.take(slice(k * n, (k + 1) * n)) for k, spec in enumerate(self.specs)}

    def __str__(self) -> str:
        return f"{'+'.join(s.name for s in self.specs)}, vehicles {self.first}-{self.first + len(self.conditions) - 1}"


def batch_groups(controllers: Sequence[ControllerSpec]) -> list[tuple[ControllerSpec, ...]]:
    """Which controllers fly in one batch: each alone, but the hybrid with its ablation when both fly. The
    ablation with K_I = 0 is the hybrid exactly, so one batch of the ablation's law flies both, for the cost
    of one (a batch costs mostly per tick)."""
    by_name = {s.name: s for s in controllers}
    together = "hybrid" in by_name and HYBRID_INTEGRAL in by_name
    groups: list[tuple[ControllerSpec, ...]] = []
    for s in controllers:
        if together and s.name == HYBRID_INTEGRAL:
            continue
        groups.append((s, by_name[HYBRID_INTEGRAL]) if together and s.name == "hybrid" else (s,))
    return groups


def _hybrid_with_ablation(specs: tuple[ControllerSpec, ...], n: int, vehicle: VehicleParams) -> Controller:
    """One controller for 2 n vehicles: the hybrid's (K_I = 0) for the first n, the ablation's for the others."""
    hybrid, ablation = specs
    if (hybrid.name, ablation.name) != ("hybrid", HYBRID_INTEGRAL):
        raise ValueError(f"only the hybrid and its ablation fly together, not {hybrid.name} and {ablation.name}")
    h = hybrid.gains or load_gains("hybrid")
    a = ablation.gains or HybridIntegralGains.shipped(load_gains("hybrid"))
    as_ablation = HybridIntegralGains(**dataclasses.asdict(h), ki_position=0.0, integral_limit_m_s=a.integral_limit_m_s)
    gains = HybridIntegralGains(**{f.name: np.concatenate([np.full(n, float(getattr(as_ablation, f.name))),
                                                             np.full(n, float(getattr(a, f.name)))])
                                   for f in fields(HybridIntegralGains)})
    return HybridIntegralController(vehicle, gains, BATCH)


@dataclass(frozen=True)
class FleetResult:
    """Every controller in the conditions of the chunks that every controller finished."""

    conditions: Conditions  # those flown (the first chunks_done chunks)
    figures: dict[str, FleetFigures]
    chunks_done: int
    chunks_total: int
    interrupted: bool
    requested: int

    def take(self, first: int, stop: int) -> FleetResult | None:
        """Conditions ``first`` to ``stop`` of the set, as far as they were flown (None if none was)."""
        wanted = stop - first
        stop = min(stop, len(self.conditions))
        if stop <= first or not self.figures:
            return None
        index = slice(first, stop)
        return FleetResult(self.conditions.take(index), {n: f.take(index) for n, f in self.figures.items()},
                           self.chunks_done, self.chunks_total, stop - first < wanted, wanted)


def plan_chunks(conditions: Conditions, controllers: Sequence[ControllerSpec], *,
                reference: MissionReference = MissionReference(), duration_s: float | None = None,
                chunk_size: int = DEFAULT_CHUNK_SIZE, mixer_mode: str = "desaturate") -> list[ChunkTask]:
    """The batch flights that fly ``conditions`` with every controller, chunk after chunk."""
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    return [ChunkTask(group, k, lo, conditions.take(slice(lo, min(lo + chunk_size, len(conditions)))), reference,
                      duration_s, mixer_mode)
            for k, lo in enumerate(range(0, len(conditions), chunk_size)) for group in batch_groups(controllers)]


def collect_chunks(conditions: Conditions, tasks: Sequence[ChunkTask], results: dict[int, dict[str, FleetFigures]],
                   interrupted: bool) -> FleetResult:
    """The chunks every controller finished (``results``: task index -> figures per controller), from the first on."""
    names = list(dict.fromkeys(s.name for t in tasks for s in t.specs))
    flown = {(name, t.chunk): fleet for i, t in enumerate(tasks) if i in results for name, fleet in results[i].items()}
    chunks = sorted({t.chunk for t in tasks})
    done = 0
    while done < len(chunks) and all((n, done) in flown for n in names):
        done += 1
    figures = {n: FleetFigures.concat([flown[(n, k)] for k in range(done)]) for n in names} if done else {}
    end = sum(len(t.conditions) for t in tasks if t.chunk < done and t.specs[0].name == names[0]) if names else 0
    return FleetResult(conditions.take(slice(0, end)), figures, done, len(chunks), interrupted or done < len(chunks),
                       len(conditions))


def fly_conditions(conditions: Conditions, controllers: Sequence[ControllerSpec] = PAPER_CONTROLLERS, *,
                   reference: MissionReference = MissionReference(), duration_s: float | None = None,
                   chunk_size: int = DEFAULT_CHUNK_SIZE, executor: Executor = ProcessPool(),
                   mixer_mode: str = "desaturate", progress: bool = True) -> FleetResult:
    """Fly ``conditions`` with every controller (module docstring) on ``executor`` (``parallel``: in this
    process, a pool, a Dask cluster: the same numbers on each); ``duration_s`` shortens every flight."""
    tasks = plan_chunks(conditions, controllers, reference=reference, duration_s=duration_s, chunk_size=chunk_size,
                        mixer_mode=mixer_mode)
    done = run_tasks(run_task, tasks, executor=executor, desc="batch flights", progress=progress)
    return collect_chunks(conditions, tasks, done.results, done.interrupted)


# ----- the Monte Carlo summary ----------------------------------------------------------------

@dataclass(frozen=True)
class Quantiles:
    """Median, 95th percentile and worst of one figure over the vehicles (inf: e.g. never converged)."""

    median: float
    p95: float
    worst: float
    samples: int  # vehicles with a defined value (NaN excluded, e.g. RMS of unconverged vehicles)


def quantiles(values: np.ndarray) -> Quantiles:
    """Median, p95 and worst (largest) of ``values`` ignoring NaN; each an actual sample (no interpolation),
    so an infinite value (never converged) stays infinite instead of turning into NaN."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[~np.isnan(v)]
    if len(v) == 0:
        return Quantiles(math.nan, math.nan, math.nan, 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        median = float(np.quantile(v, 0.5, method="inverted_cdf"))
        p95 = float(np.quantile(v, 0.95, method="inverted_cdf"))
    return Quantiles(median, p95, float(np.max(v)), len(v))


@dataclass(frozen=True)
class ControllerStudy:
    """One controller over the vehicles flown."""

    controller: str
    vehicles: int
    converged_fraction: float  # share of vehicles whose error ends below 0.1 m for good
    lost_fraction: float  # lost: non-finite, or farther than LOST_ERROR_M from the reference after the transient
    clipped_fraction: float  # asked for a rotor speed outside the range at some tick
    clipped_after_transient_fraction: float  # the same, from TRANSIENT_S on (the lift-off left out)
    figures: dict[str, Quantiles]
    steady_state_percent_of_a: Quantiles  # steady-state error in % of |A| (of the case (ii) amplitude)
    wall_time_s: float


@dataclass(frozen=True)
class MonteCarloResult:
    requested: int  # vehicles asked for
    vehicles: int  # vehicles flown by every controller (finished chunks only)
    chunks_done: int
    chunks_total: int
    interrupted: bool
    seed: int
    window_s: float  # flight time of each vehicle, s
    amplitude_m_s2: float
    controllers: dict[str, ControllerStudy] = field(default_factory=dict)

    def as_dict(self) -> dict:
        """Plain data for JSON (non-finite values are left as floats; the caller sanitises)."""
        return {
            "requested": self.requested, "vehicles": self.vehicles, "chunks_done": self.chunks_done,
            "chunks_total": self.chunks_total, "interrupted": self.interrupted, "seed": self.seed,
            "window_s": self.window_s, "amplitude_m_s2": self.amplitude_m_s2,
            "distribution": PAPER_DISTRIBUTION.as_dict(),
            "controllers": {
                name: {
                    "vehicles": s.vehicles, "converged_fraction": s.converged_fraction, "lost_fraction": s.lost_fraction,
                    "clipped_fraction": s.clipped_fraction,
                    "clipped_after_transient_fraction": s.clipped_after_transient_fraction, "wall_time_s": s.wall_time_s,
                    "figures": {k: dataclasses.asdict(q) for k, q in s.figures.items()},
                    "steady_state_percent_of_A": dataclasses.asdict(s.steady_state_percent_of_a),
                }
                for name, s in self.controllers.items()
            },
        }  # fmt: skip


def summarise(name: str, fleet: FleetFigures, amplitude: float = CASE_II_AMPLITUDE) -> ControllerStudy:
    """Median, p95 and worst of each figure, and the fractions lost and clipped, over ``fleet``'s vehicles."""
    m, c = fleet.metrics, fleet.claims
    figures = {key: quantiles(getattr(m, key)) for key in FIGURES}
    t_conv = np.asarray(m.convergence_time_s, dtype=float)
    late_clip = np.nan_to_num(np.asarray(c.time_clipped_after_transient_s, dtype=float))
    return ControllerStudy(
        name, len(fleet), float(np.mean(np.isfinite(t_conv))), float(np.mean(c.lost)),
        float(np.mean(np.asarray(m.time_clipped_s) > 0.0)), float(np.mean(late_clip > 0.0)), figures,
        quantiles(100.0 * np.asarray(m.steady_state_error_m) / amplitude), fleet.wall_time_s)


def run_monte_carlo(
    count: int,
    seed: int = HELD_OUT_SEED,
    *,
    reference: MissionReference = MissionReference(),
    duration_s: float | None = None,
    controllers: Sequence[str | ControllerSpec] = CONTROLLER_NAMES,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    executor: Executor = InProcess(),
    progress: bool = True,
) -> MonteCarloResult:
    """Fly ``count`` held-out vehicles per controller on ``executor``; ``duration_s`` (s) shortens every flight.

    KeyboardInterrupt ends the study early and the result reports on the chunks that finished
    (``interrupted``, ``chunks_done``).
    """
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    specs = [c if isinstance(c, ControllerSpec) else ControllerSpec(c) for c in controllers]
    fleet = fly_conditions(held_out_set(count, seed), specs, reference=reference, duration_s=duration_s,
                           chunk_size=chunk_size, executor=executor, progress=progress)
    return monte_carlo_result(fleet, seed, duration_s if duration_s is not None else reference.duration_s)


def monte_carlo_result(fleet: FleetResult, seed: int, window_s: float) -> MonteCarloResult:
    studies = {name: summarise(name, f) for name, f in fleet.figures.items()}
    return MonteCarloResult(fleet.requested, len(fleet.conditions), fleet.chunks_done, fleet.chunks_total,
                            fleet.interrupted, seed, window_s, PAPER_DISTRIBUTION.amplitude_max, studies)


def format_monte_carlo(result: MonteCarloResult) -> str:
    """A table per figure: rows = controllers, columns = median / p95 / worst."""
    d = PAPER_DISTRIBUTION
    head = (f"Monte Carlo (held out): {result.vehicles} of {result.requested} vehicles "
            f"({result.chunks_done}/{result.chunks_total} chunks), seed {result.seed}, {result.window_s:.1f} s flights, "
            f"random direction, frequency {d.frequency_rad_s[0]:g}-{d.frequency_rad_s[1]:g} rad/s, phase, "
            f"|A| up to {d.amplitude_max:g}, mass and inertia +-{100 * d.parameter_error:g} %")
    lines = [head]
    if result.interrupted:
        lines.append(f"  INTERRUPTED: reporting on the {result.chunks_done} chunk(s) that finished "
                     f"({result.vehicles} vehicles); the rest were not flown.")
    if not result.controllers:
        lines.append("  no chunk finished: nothing to report")
        return "\n".join(lines)
    name_w = 15
    header1 = f"  {'controller':<{name_w}} {'conv.':>6} {'lost':>6} {'clip':>6} {'clip>3s':>7}"
    header2 = f"  {'':<{name_w}} {'':>6} {'':>6} {'':>6} {'':>7}"
    cols = [(k, f"{label} [{unit}]") for k, (label, unit) in FIGURES.items()]
    for _, label in cols:
        w = max(len(label), 20)
        header1 += f"  {label:>{w}}"
        header2 += f"  {'median / p95 / worst':>{w}}"
    lines += [header1, header2]
    for name, s in result.controllers.items():
        row = (f"  {name:<{name_w}} {100.0 * s.converged_fraction:>5.0f}% {100.0 * s.lost_fraction:>5.0f}%"
               f" {100.0 * s.clipped_fraction:>5.0f}% {100.0 * s.clipped_after_transient_fraction:>6.0f}%")
        for key, label in cols:
            w = max(len(label), 20)
            q = s.figures[key]
            row += f"  {_num(q.median) + ' / ' + _num(q.p95) + ' / ' + _num(q.worst):>{w}}"
        lines.append(row)
    lines.append("  (conv.: error below 0.1 m to the end; lost: non-finite or farther than 5 m after 3 s; clip: a rotor "
                 "request outside the range at some tick, clip>3s: after the first 3 s; 'never': the quantile never "
                 "converges; RMS over converged vehicles only)")
    pct = ", ".join(f"{n} {_num(s.steady_state_percent_of_a.median)} / {_num(s.steady_state_percent_of_a.p95)} %"
                    for n, s in result.controllers.items())
    lines.append(f"  steady-state error in % of |A| = {result.amplitude_m_s2:g} (median / p95): {pct}")
    return "\n".join(lines)


def _num(v: float) -> str:
    if math.isnan(v):
        return "-"
    if math.isinf(v):
        return "never" if v > 0 else "-inf"
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"
