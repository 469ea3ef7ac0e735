"""Monte Carlo study: the four controllers on the paper's mission under N random disturbances.

Each vehicle draws (``quadrotor.disturbance.draw_disturbances``) a disturbance direction (separately
for Delta_1 and Delta_2, |A| = 3 as in case (ii)), frequency, phase and mass/inertia factors (within
case (ii)'s 10 % either way). All N are drawn once from the seeded generator, so vehicle k is
the same whatever the chunk size. Vehicles are flown in chunks, each chunk as one BATCH flight
((N,) arrays, no per-tick history: the metrics are accumulated online) per controller; every
controller flies the same chunk before the next one starts, so an interrupted study still compares the controllers on the same vehicles.

Ctrl-C (KeyboardInterrupt) stops after the chunk being flown is dropped; the result covers the
chunks that finished and says how many.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from fcu.core.controllers import CONTROLLER_NAMES
from fcu.core.trajectory import MinimumSnapTrajectory, paper_trajectory
from gcs_tools.studies.closed_loop import FlightSetup, fly
from gcs_tools.studies.metrics import FlightMetrics
from quadrotor.backend import BATCH
from quadrotor.disturbance import Disturbance, DisturbanceDraws, Uncertainty, draw_disturbances
from quadrotor.scenario import CASE_II_AMPLITUDE, CASE_II_PARAMETER_ERROR, PAPER_MISSION
from quadrotor.state import at_rest
from quadrotor.vec import Vec3

DEFAULT_CHUNK_SIZE = 256
# Figures summarised per controller: FlightMetrics field -> (label, unit).
FIGURES: dict[str, tuple[str, str]] = {
    "convergence_time_s": ("convergence time", "s"),
    "rms_error_after_convergence_m": ("RMS error after convergence", "m"),
    "steady_state_error_m": ("steady-state error", "m"),
    "itae_m_s2": ("ITAE", "m s^2"),
    "rotor_speed_max_rad_s": ("max requested rotor speed", "rad/s"),
    "time_clipped_s": ("time clipped", "s"),
}


@dataclass(frozen=True)
class Quantiles:
    """Median and 95th percentile of one figure over the vehicles (inf: e.g. never converged)."""

    median: float
    p95: float
    samples: int  # vehicles with a defined value (NaN excluded, e.g. RMS of unconverged vehicles)


@dataclass(frozen=True)
class ControllerStudy:
    """One controller over the vehicles flown."""

    controller: str
    vehicles: int
    converged_fraction: float  # share of vehicles whose error ends below 0.1 m for good
    figures: dict[str, Quantiles]
    steady_state_percent_of_a: Quantiles  # steady-state error in % of |A|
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
            "controllers": {
                name: {
                    "vehicles": s.vehicles, "converged_fraction": s.converged_fraction, "wall_time_s": s.wall_time_s,
                    "figures": {k: {"median": q.median, "p95": q.p95, "samples": q.samples} for k, q in s.figures.items()},
                    "steady_state_percent_of_A": {"median": s.steady_state_percent_of_a.median,
                                                  "p95": s.steady_state_percent_of_a.p95},
                }
                for name, s in self.controllers.items()
            },
        }  # fmt: skip


def quantiles(values: np.ndarray) -> Quantiles:
    """Median and p95 of ``values`` ignoring NaN; each an actual sample (no interpolation), so an
    infinite value (never converged) stays infinite instead of turning into NaN."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[~np.isnan(v)]
    if len(v) == 0:
        return Quantiles(math.nan, math.nan, 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        median = float(np.quantile(v, 0.5, method="inverted_cdf"))
        p95 = float(np.quantile(v, 0.95, method="inverted_cdf"))
    return Quantiles(median, p95, len(v))


def slice_draws(draws: DisturbanceDraws, index: slice) -> DisturbanceDraws:
    """Vehicles ``index`` of a set of draws (every (N,) field sliced alike)."""
    d, u = draws.disturbance, draws.uncertainty

    def vec(v: Vec3) -> Vec3:
        return Vec3(*(np.asarray(c)[index] for c in v))

    return DisturbanceDraws(
        Disturbance(vec(d.linear_amplitude_m_s2), vec(d.angular_amplitude_rad_s2),
                    np.asarray(d.frequency_rad_s)[index], np.asarray(d.phase_rad)[index]),
        Uncertainty(np.asarray(u.mass_factor)[index], np.asarray(u.inertia_factor)[index]),
    )


def run_monte_carlo(
    count: int,
    seed: int = 0,
    *,
    trajectory: MinimumSnapTrajectory | None = None,
    duration_s: float | None = None,
    controllers: Sequence[str] = CONTROLLER_NAMES,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    magnitude_m_s2: float = CASE_II_AMPLITUDE,
    progress: bool = True,
) -> MonteCarloResult:
    """Fly ``count`` random vehicles per controller; ``duration_s`` (s) shortens every flight.

    The progress bar (tqdm, on stderr) counts chunks. KeyboardInterrupt ends the study early and
    the result reports on the chunks that finished (``interrupted``, ``chunks_done``).
    """
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    trajectory = trajectory or paper_trajectory()
    start = at_rest(PAPER_MISSION.start_position_m)
    draws = draw_disturbances(np.random.default_rng(seed), count, magnitude_m_s2, CASE_II_PARAMETER_ERROR)
    bounds = [(i, min(i + chunk_size, count)) for i in range(0, count, chunk_size)]
    collected: dict[str, list[FlightMetrics]] = {name: [] for name in controllers}
    walls = dict.fromkeys(controllers, 0.0)
    done, interrupted = 0, False
    window = duration_s if duration_s is not None else trajectory.duration_s
    bar = tqdm(total=len(bounds), desc="Monte Carlo", unit="chunk", disable=not progress, leave=False)
    try:
        for lo, hi in bounds:
            chunk = slice_draws(draws, slice(lo, hi))
            setup = FlightSetup(trajectory, start, chunk.disturbance, chunk.uncertainty, duration_s)
            flown: dict[str, FlightMetrics] = {}
            for name in controllers:
                bar.set_postfix_str(f"vehicles {lo}-{hi - 1}: {name}")
                started = time.perf_counter()
                flown[name] = fly(name, setup, ops=BATCH, batch_size=hi - lo).metrics
                walls[name] += time.perf_counter() - started
            for name, metrics in flown.items():  # only whole chunks count
                collected[name].append(metrics)
            done += 1
            bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    vehicles = bounds[done - 1][1] if done else 0
    studies = {name: _summarise(name, collected[name], walls[name], magnitude_m_s2) for name in controllers} if done else {}
    return MonteCarloResult(count, vehicles, done, len(bounds), interrupted, seed, window, magnitude_m_s2, studies)


def _summarise(name: str, chunks: list[FlightMetrics], wall_s: float, amplitude: float) -> ControllerStudy:
    def column(field_name: str) -> np.ndarray:
        return np.concatenate([np.atleast_1d(np.asarray(getattr(m, field_name), dtype=float)) for m in chunks])

    figures = {key: quantiles(column(key)) for key in FIGURES}
    t_conv = column("convergence_time_s")
    steady_pct = 100.0 * column("steady_state_error_m") / amplitude
    return ControllerStudy(name, len(t_conv), float(np.mean(np.isfinite(t_conv))), figures, quantiles(steady_pct), wall_s)


def format_monte_carlo(result: MonteCarloResult) -> str:
    """A table per figure: rows = controllers, columns = median and p95."""
    head = (f"Monte Carlo: {result.vehicles} of {result.requested} vehicles "
            f"({result.chunks_done}/{result.chunks_total} chunks), seed {result.seed}, "
            f"{result.window_s:.1f} s flights, random direction/frequency/phase, |A| = {result.amplitude_m_s2:g}, "
            f"mass and inertia +-{100 * CASE_II_PARAMETER_ERROR:g} %")
    lines = [head]
    if result.interrupted:
        lines.append(f"  INTERRUPTED: reporting on the {result.chunks_done} chunk(s) that finished "
                     f"({result.vehicles} vehicles); the rest were not flown.")
    if not result.controllers:
        lines.append("  no chunk finished: nothing to report")
        return "\n".join(lines)
    cols = [(k, f"{label} [{unit}]") for k, (label, unit) in FIGURES.items()]
    name_w = 10
    header1 = f"  {'controller':<{name_w}} {'converged':>9}"
    header2 = f"  {'':<{name_w}} {'share':>9}"
    for _, label in cols:
        w = max(len(label), 17)
        header1 += f"  {label:>{w}}"
        header2 += f"  {'median / p95':>{w}}"
    lines += [header1, header2]
    for name, s in result.controllers.items():
        row = f"  {name:<{name_w}} {100.0 * s.converged_fraction:>8.0f}%"
        for key, label in cols:
            w = max(len(label), 17)
            q = s.figures[key]
            row += f"  {_num(q.median) + ' / ' + _num(q.p95):>{w}}"
        lines.append(row)
    lines.append("  (converged: error below 0.1 m to the end; 'never': more than half / 5 % of the vehicles never converge;"
                 " RMS over converged vehicles only)")
    pct = ", ".join(f"{n} {_num(s.steady_state_percent_of_a.median)} / {_num(s.steady_state_percent_of_a.p95)} %"
                    for n, s in result.controllers.items())
    lines.append(f"  steady-state error in % of |A| (median / p95): {pct}")
    return "\n".join(lines)


def _num(v: float) -> str:
    if math.isnan(v):
        return "-"
    if math.isinf(v):
        return "never" if v > 0 else "-inf"
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"
