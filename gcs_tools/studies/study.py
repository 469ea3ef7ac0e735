"""What ``compare`` flies and works out, in one place: :func:`run_study` returns a :class:`Study`.

Flights (all independent, spread over ``options.executor``'s processes by ``parallel.run_tasks``):

- per controller, case (i) and case (ii) recorded (one vehicle each): the nominal figures, the
  paper-like plots, the error decomposition, the boundary layer's activity, the Rerun recording;
- per controller, one batch of the other conditions (``montecarlo.plan_chunks``): the readings'
  flights (both cases from the air, case (ii) with |A| = 3 per axis), the frequency and amplitude
  sweeps and the held-out Monte Carlo vehicles.

The four controllers are the paper's; the ablation (``hybrid_integral``, not in the paper) flies
beside them, in its own rows, never in the claims.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from fcu.core.controllers import CONTROLLER_NAMES
from fcu.core.controllers.hybrid_integral import NAME as HYBRID_INTEGRAL
from fcu.core.trajectory import MAX_TILT_DEG, FeasibilityReport, MinimumSnapTrajectory, feasibility
from gcs_tools.studies import conditions as cond
from gcs_tools.studies import sweeps as sw
from gcs_tools.studies.analysis import AxisError, LayerActivity, decompose_error, layer_activity
from gcs_tools.studies.compare import (
    CASES,
    CaseResult,
    Claim,
    RecordedFlights,
    RecordTask,
    RotorRange,
    case_as_dict,
    case_result,
    figures_as_dict,
    judge_claims,
)
from gcs_tools.studies.montecarlo import (
    ABLATION,
    DEFAULT_CHUNK_SIZE,
    PAPER_CONTROLLERS,
    FleetResult,
    MissionReference,
    MonteCarloResult,
    collect_chunks,
    monte_carlo_result,
    plan_chunks,
)
from gcs_tools.studies.parallel import DaskCluster, Executor, ProcessPool, run_task, run_tasks
from gcs_tools.studies.verdicts import ReadingFlights, VerdictTable, judge_readings
from quadrotor.params import VehicleParams
from quadrotor.scenario import CASE_II, CASE_II_AMPLITUDE


@dataclass(frozen=True)
class StudyOptions:
    allocation: str = "snap_optimal"
    mission_duration_s: float = 25.0
    duration_s: float | None = None  # fly only the first S seconds
    mixer_mode: str = "desaturate"
    monte_carlo: int = 256  # held-out vehicles (0: none)
    seed: int = cond.HELD_OUT_SEED
    chunk_size: int = DEFAULT_CHUNK_SIZE
    executor: Executor = ProcessPool()  # where the flights and figures are made (parallel)
    sweeps: bool = True
    ablation: bool = True
    progress: bool = True

    def __post_init__(self) -> None:
        if self.monte_carlo > 0 and self.seed == cond.TRAINING_SEED:
            raise ValueError(f"--seed {self.seed} is the tuner's training seed: the held-out set must be drawn with "
                             "another one")


@dataclass(frozen=True)
class FigureTask:
    """Some figures of ``gcs_tools.studies.plots`` (function name, args, kwargs), drawn in a worker."""

    calls: tuple[tuple[str, tuple, dict], ...]
    label: str

    def run(self) -> list[Path]:
        from gcs_tools.studies import plots

        out: list[Path] = []
        for function, args, kwargs in self.calls:
            args = tuple(a.trajectory() if isinstance(a, MissionReference) else a for a in args)
            drawn = getattr(plots, function)(*args, **kwargs)
            out += drawn if isinstance(drawn, list) else [drawn]
        return out

    def __str__(self) -> str:
        return self.label


@dataclass
class Outputs:
    plots: list[Path] = field(default_factory=list)
    rerun: Path | None = None


@dataclass
class Study:
    """Everything compare reports (module docstring); what was not flown (an interrupt) is absent."""

    options: StudyOptions
    trajectory: MinimumSnapTrajectory
    vehicle: VehicleParams
    feasibility: FeasibilityReport
    feasibility_warnings: list[str]
    window_s: float
    cases: dict[str, CaseResult]  # the four controllers, recorded, nominal
    records: dict[str, dict[str, Any]]  # case key -> controller -> record
    ablation: RecordedFlights | None
    fleet: FleetResult | None
    groups: dict[str, tuple[int, int]]  # group name -> (first, stop) in the fleet's conditions
    claims: list[Claim]
    verdicts: VerdictTable
    monte_carlo: MonteCarloResult | None
    sweeps: dict[str, list[sw.Sweep]]  # "frequency" / "amplitude" -> one per controller
    decomposition: dict[str, dict[str, tuple[AxisError, ...]]]  # case key -> controller -> per axis
    layers: dict[str, dict[str, tuple[LayerActivity, ...]]]  # case key -> controller -> per loop and axis
    interrupted: bool
    not_flown: list[str]
    wall: dict[str, float]
    tuning: dict[str, Any] | None

    @property
    def ablation_gains(self) -> Any:
        from fcu.core.controllers import load_gains
        from fcu.core.controllers.hybrid_integral import HybridIntegralGains

        return HybridIntegralGains.shipped(load_gains("hybrid"))

    @property
    def reference(self) -> MissionReference:
        return MissionReference(self.options.allocation, self.options.mission_duration_s)

    @property
    def rotor_range(self) -> RotorRange:
        return RotorRange.of(self.vehicle)

    def group(self, name: str) -> FleetResult | None:
        if self.fleet is None or name not in self.groups:
            return None
        return self.fleet.take(*self.groups[name])

    def write_outputs(self, out_dir: Path, *, plots: bool = True, rerun: bool = True, rerun_stride: int = 1,
                      log: Callable[[str], None] = lambda _: None) -> Outputs:
        """The PNG figures and the Rerun recording into ``out_dir`` (as asked)."""
        out = Outputs()
        rr = self.rotor_range
        if plots and self.records:
            t0 = time.perf_counter()
            tasks: list[FigureTask] = []
            for case, first_fig in CASES:
                flights = self.records.get(case.key, {})
                if not flights:
                    continue
                conv = {n: float(f.metrics.convergence_time_s) for n, f in self.cases[case.key].controllers.items()}
                sliding = {n: r for n, r in flights.items() if n in ("smc", "hybrid")}
                if self.ablation is not None and case.key in self.ablation.records:
                    sliding[HYBRID_INTEGRAL] = self.ablation.records[case.key]
                tasks.append(FigureTask((
                    ("plot_case", (flights, self.reference, (rr.min_rad_s, rr.max_rad_s), out_dir, case.key, case.title,
                                   first_fig), {"convergence_time_s": conv,
                                                "hover_rad_s": self.vehicle.hover_rotor_speed_rad_s}),
                    ("plot_sliding", (sliding, case.title, out_dir / f"{case.key}_sliding_variables.png"), {}),
                ), case.key))
            others: list[tuple[str, tuple, dict]] = []
            if self.sweeps:
                others.append(("plot_sweeps", (self.sweeps, (rr.min_rad_s, rr.max_rad_s), out_dir), {}))
            held_out = self.group("held_out")
            if held_out is not None and held_out.figures:
                others.append(("plot_held_out", (held_out.figures, out_dir / "held_out_distribution.png"), {}))
            if others:
                tasks.append(FigureTask(tuple(others), "sweeps and held out"))
            done = run_tasks(run_task, tasks, executor=_here(self.options.executor), desc="figures",
                             progress=self.options.progress)
            for i in range(len(tasks)):
                out.plots += done.results.get(i, [])
            self.wall["plots_s"] = time.perf_counter() - t0
            log(f"compare: {len(out.plots)} figures in {out_dir} ({self.wall['plots_s']:.1f} s)")
        if rerun and self.records:
            from fcu.rerun.layout import CONTROLLER_COLORS
            from gcs_tools.studies.recording import flight_entity, log_flight, open_recording, send_layout

            t0 = time.perf_counter()
            out.rerun = out_dir / "compare.rrd"
            with open_recording(out.rerun) as stream:
                send_layout(stream, [flight_entity(key, name) for key, flights in self.records.items() for name in flights])
                for key, flights in self.records.items():
                    for name, rec in flights.items():
                        log_flight(stream, flight_entity(key, name), rec, self.vehicle, label=f"{key} {name}",
                                   color=CONTROLLER_COLORS.get(name), stride=rerun_stride)
            self.wall["recording_s"] = time.perf_counter() - t0
            log(f"compare: recording {out.rerun} ({out.rerun.stat().st_size / 1e6:.1f} MB, "
                f"{self.wall['recording_s']:.1f} s)")
        return out

    def as_dict(self) -> dict[str, Any]:
        """The study's figures as plain data (the caller makes it strict JSON)."""
        import dataclasses

        rr = self.rotor_range
        return {
            "vehicle": {"rotor_speed_min_rad_s": rr.min_rad_s, "rotor_speed_max_rad_s": rr.max_rad_s,
                        "max_thrust_to_weight": self.vehicle.max_thrust_to_weight,
                        "hover_rotor_speed_rad_s": self.vehicle.hover_rotor_speed_rad_s},
            "amplitude_m_s2": CASE_II_AMPLITUDE,
            "trajectory": {"allocation": str(self.options.allocation), "duration_s": self.trajectory.duration_s,
                           "window_s": self.window_s},
            "feasibility": {**dataclasses.asdict(self.feasibility), "max_tilt_deg": MAX_TILT_DEG,
                            "warnings": self.feasibility_warnings},
            "cases": {key: case_as_dict(c) for key, c in self.cases.items()},
            "claims": [c.as_dict() for c in self.claims],
            "verdicts": self.verdicts.as_dict(),
            "monte_carlo": self.monte_carlo.as_dict() if self.monte_carlo else None,
            "sweeps": {k: [s.as_dict() for s in v] for k, v in self.sweeps.items()},
            "error_decomposition": {k: {n: [dataclasses.asdict(a) for a in axes] for n, axes in v.items()}
                                    for k, v in self.decomposition.items()},
            "boundary_layer": {k: {n: [dataclasses.asdict(a) for a in acts] for n, acts in v.items()}
                               for k, v in self.layers.items()},
            "ablation": ({"controller": HYBRID_INTEGRAL, "not_in_the_paper": True,
                          "cases": {k: figures_as_dict(f, self.window_s) for k, f in self.ablation.figures.items()}}
                         if self.ablation else None),
            "tuning": self.tuning,
            "interrupted": self.interrupted,
            "not_flown": self.not_flown,
        }  # fmt: skip


def _groups(options: StudyOptions) -> tuple[cond.Conditions | None, dict[str, tuple[int, int]]]:
    """The batch's conditions: the readings' flights, the sweeps, the held-out set; and where each group is."""
    parts: list[tuple[str, cond.Conditions]] = [("air", cond.nominal(airborne=True)), ("per_axis", cond.per_axis())]
    if options.sweeps:
        parts += [("frequency", sw.frequency_conditions()), ("amplitude", sw.amplitude_conditions())]
    if options.monte_carlo > 0:
        parts.append(("held_out", cond.held_out_set(options.monte_carlo, options.seed)))
    groups, at = {}, 0
    for name, c in parts:
        groups[name] = (at, at + len(c))
        at += len(c)
    return cond.Conditions.concat([c for _, c in parts]), groups


def _here(executor: Executor) -> Executor:
    """Where the figures are drawn: on this machine, which is where their files go (a scheduler's workers may
    be elsewhere)."""
    return ProcessPool() if isinstance(executor, DaskCluster) and executor.scheduler is not None else executor


def run_study(options: StudyOptions, vehicle: VehicleParams, *, log: Callable[[str], None] = lambda _: None) -> Study:
    """Fly everything compare reports and work out its figures (module docstring)."""
    started = time.perf_counter()
    reference = MissionReference(options.allocation, options.mission_duration_s)
    trajectory = reference.trajectory()
    duration = (None if options.duration_s is None or options.duration_s >= trajectory.duration_s
                else float(options.duration_s))
    window = duration if duration is not None else trajectory.duration_s
    report = feasibility(trajectory, vehicle.gravity_m_s2)
    warnings = report.violations(vehicle.max_thrust_to_weight, MAX_TILT_DEG)

    specs = list(PAPER_CONTROLLERS) + ([ABLATION] if options.ablation else [])
    batch, groups = _groups(options)
    chunk_tasks = plan_chunks(batch, specs, reference=reference, duration_s=duration, chunk_size=options.chunk_size,
                              mixer_mode=options.mixer_mode)
    record_tasks = [RecordTask(s, reference, duration, options.mixer_mode) for s in specs]
    tasks: list[Any] = [*chunk_tasks, *record_tasks]  # the long ones first: the workers end together
    log(f"compare: {len(record_tasks)} recorded flights and {len(chunk_tasks)} batch flights of up to "
        f"{min(options.chunk_size, len(batch))} vehicles on {options.executor}")
    done = run_tasks(run_task, tasks, executor=options.executor, desc="flights", progress=options.progress)
    flights_wall = time.perf_counter() - started

    recorded: dict[str, RecordedFlights] = {}
    for i, t in enumerate(tasks):
        if i in done.results and isinstance(t, RecordTask):
            recorded[t.spec.name] = done.results[i]
    chunk_results = {i: done.results[i] for i in range(len(chunk_tasks)) if i in done.results}
    fleet = collect_chunks(batch, chunk_tasks, chunk_results, done.interrupted)
    not_flown = [f"{s.name} (recorded)" for s in specs if s.name not in recorded]
    if fleet.chunks_done < fleet.chunks_total:
        not_flown.append(f"batch chunks {fleet.chunks_done + 1}..{fleet.chunks_total} of {fleet.chunks_total}")

    cases, records = {}, {}
    for case, _ in CASES:
        figures = {n: recorded[n].figures[case.key] for n in CONTROLLER_NAMES if n in recorded}
        cases[case.key] = case_result(case, trajectory, window, figures)
        records[case.key] = {n: recorded[n].records[case.key] for n in CONTROLLER_NAMES
                             if n in recorded and case.key in recorded[n].records}
    rotor_range = RotorRange.of(vehicle)
    case_i, case_ii = cases["case_i"], cases["case_ii"]
    claims = judge_claims(case_i, case_ii, rotor_range, CASE_II_AMPLITUDE)

    def fleets(name: str) -> dict[str, Any] | None:
        part = fleet.take(*groups[name]) if name in groups else None
        return part.figures if part is not None and part.figures and not part.interrupted else None

    held_out = fleet.take(*groups["held_out"]) if "held_out" in groups else None
    verdicts = judge_readings(ReadingFlights(case_i, case_ii, air=fleets("air"), per_axis=fleets("per_axis"),
                                             held_out=held_out.figures if held_out is not None else None),
                              rotor_range, CASE_II_AMPLITUDE)
    mc = monte_carlo_result(held_out, options.seed, window) if held_out is not None else None

    sweeps: dict[str, list[sw.Sweep]] = {}
    for group, quantity, values in (("frequency", "frequency_rad_s", sw.FREQUENCIES_RAD_S),
                                    ("amplitude", "amplitude", sw.AMPLITUDES)):
        found = fleets(group) if options.sweeps else None
        if found:
            sweeps[group] = [sw.sweep_of(quantity, name, values, f) for name, f in found.items()]

    decomposition: dict[str, dict[str, tuple[AxisError, ...]]] = {}
    layers: dict[str, dict[str, tuple[LayerActivity, ...]]] = {}
    ablation = recorded.get(HYBRID_INTEGRAL)
    for case, _ in CASES:
        frequency = float(CASE_II.disturbance.frequency_rad_s) if case.disturbed else None
        flown = dict(records[case.key])
        if ablation is not None and case.key in ablation.records:
            flown[HYBRID_INTEGRAL] = ablation.records[case.key]
        decomposition[case.key] = {
            n: decompose_error(r.t_s, trajectory.sample_many(r.t_s).position - r.position_m, frequency)
            for n, r in flown.items()}
        layers[case.key] = {n: a for n, r in flown.items() if (a := layer_activity(r))}

    return Study(options, trajectory, vehicle, report, warnings, window, cases, records, ablation, fleet, groups,
                 claims, verdicts, mc, sweeps, decomposition, layers, done.interrupted or bool(not_flown), not_flown,
                 {"flights_s": flights_wall}, shipped_tuning_summary())


def shipped_tuning_summary() -> dict[str, Any] | None:
    """What the shipped gains came from (fcu/core/controllers/tuning_record.json), in brief."""
    try:
        with resources.as_file(resources.files("fcu.core.controllers") / "tuning_record.json") as p:
            record = json.loads(Path(p).read_text())
    except (OSError, ValueError):
        return None
    budget = record.get("budget", {})
    out: dict[str, Any] = {
        "date_utc": record.get("date_utc"), "command": record.get("command"),
        "population": budget.get("population"), "generations": budget.get("generations"),
        "seeds": budget.get("seeds"), "evaluations_per_seed": budget.get("evaluations_per_seed"),
        "training": {k: record.get("training", {}).get(k) for k in ("size", "seed", "duration_s")},
        "wall_time_s": record.get("wall_time_s", {}).get("total"),
        "cpu_time_s": record.get("cpu_time_s", {}).get("total") if isinstance(record.get("cpu_time_s"), dict) else None,
        "plan": (record.get("plan") or {}).get("arithmetic"),
        "controllers": {},
    }
    for name, c in record.get("controllers", {}).items():
        seeds = c.get("seeds") or []
        out["controllers"][name] = {
            "status": c.get("status"), "best_cost": c.get("best_cost"), "evaluations": c.get("evaluations"),
            "seed_costs": [s.get("best_cost") for s in seeds],
            "relative_cost_spread": (c.get("spread_across_seeds") or {}).get("relative_cost_spread"),
            "converged_seeds": sum(bool((s.get("convergence") or {}).get("converged")) for s in seeds),
            "seeds": len(seeds),
            "near_bounds": [f"{b['parameter']} at its {b['bound']} bound ({b['action']})" for b in c.get("near_bounds", [])],
        }
    return out


def finite_or_none(v: float) -> float | None:
    return float(v) if isinstance(v, (float, int, np.floating)) and math.isfinite(v) else None
