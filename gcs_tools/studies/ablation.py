"""NOT IN THE PAPER: the integral gain of the hybrid's ablation, and what the tuner's objective says of it.

``python -m gcs_tools.studies.ablation [--out FILE.toml]``

The ablation (``fcu.core.controllers.hybrid_integral``) is the shipped hybrid with S_I = e_dot + C e
+ K_I integral(e) in its position loop; its other gains stay the hybrid's tuned ones. This flies a
grid of K_I = factor x C^2 over the tuner's training set in one batch and records, per candidate,
the tuner's objective (mean over the training conditions of ITAE plus the rotor-range penalties)
and its parts. The objective is not what picks the shipped K_I: the hybrid's gains were tuned up to
the rotor ceiling without an integrator, so any integral action buys ITAE with clipping, and the
objective's minimum is K_I = 0, which is no ablation at all. The ablation flies the design value
K_I = C^2 / 4 instead (the added pair s^2 + C s + K_I critically damped), and the record says what
it costs in the objective's terms. Written as the table ``[hybrid_integral]`` of
``fcu/core/controllers/hybrid_integral_gains.toml``, the grid in its JSON record.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from fcu.core.controllers import load_gains
from fcu.core.controllers.gains import SlidingModeGains
from fcu.core.controllers.hybrid_integral import (
    NAME,
    SHIPPED_GAINS_FILE,
    HybridIntegralController,
    HybridIntegralGains,
)
from gcs_tools.studies.closed_loop import fly
from gcs_tools.studies.tune import Training, case_cost
from quadrotor import config
from quadrotor.backend import BATCH
from quadrotor.params import VehicleParams, load_vehicle

# K_I = factor x C^2; 0 is the hybrid itself, 1/4 the critically damped added pair
FACTORS: tuple[float, ...] = (0.0, 1 / 64, 1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0, 2.0)


DESIGN_FACTOR = 0.25  # K_I = C^2 / 4: the added pair critically damped


@dataclass(frozen=True)
class Candidate:
    factor: float  # K_I / C^2
    ki_position: float
    cost: float  # the tuner's objective over the training set
    mean_itae_m_s2: float
    mean_time_clipped_s: float


def integral_gain_grid(hybrid: SlidingModeGains, training: Training, vehicle: VehicleParams | None = None,
                       factors: tuple[float, ...] = FACTORS) -> list[Candidate]:
    """The objective and its parts for each K_I = factor x C^2 (one batch flight)."""
    vehicle = vehicle or load_vehicle()
    m, k = len(training.conditions), len(factors)
    c = hybrid.c_position
    base = HybridIntegralGains(**dataclasses.asdict(hybrid), ki_position=0.0)
    values = {f.name: np.repeat(np.full(k, float(getattr(base, f.name))), m) for f in dataclasses.fields(base)}
    values["ki_position"] = np.repeat(np.asarray(factors) * c * c, m)  # vehicle j * M + i: candidate j, condition i
    setup = training.conditions.setup(training.trajectory, training.duration_s, repeat=k)
    flight = fly(HybridIntegralController(vehicle, HybridIntegralGains(**values), BATCH), setup, vehicle=vehicle,
                 ops=BATCH, batch_size=k * m)
    cost, clipped, _, _ = case_cost(flight.metrics, vehicle)
    itae = np.asarray(flight.metrics.itae_m_s2, dtype=float)
    return [Candidate(f, f * c * c, float(cost[j * m:(j + 1) * m].mean()), float(itae[j * m:(j + 1) * m].mean()),
                      float(clipped[j * m:(j + 1) * m].mean())) for j, f in enumerate(factors)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcs_tools.studies.ablation", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(SHIPPED_GAINS_FILE).name,
                        help="TOML to write (its JSON record next to it)")
    args = parser.parse_args(argv)
    training = Training.paper()
    hybrid = load_gains("hybrid")
    started = time.perf_counter()
    grid = integral_gain_grid(hybrid, training)
    wall = time.perf_counter() - started
    gains = HybridIntegralGains.critically_damped(hybrid)
    best = min(grid, key=lambda g: g.cost)
    record = {"date_utc": datetime.now(UTC).isoformat(timespec="seconds"), "command": " ".join(["python", "-m",
              "gcs_tools.studies.ablation", *(argv if argv is not None else sys.argv[1:])]),
              "shipped_ki_position": gains.ki_position, "shipped_factor_of_c_squared": DESIGN_FACTOR,
              "c_position": hybrid.c_position, "objective_minimum_factor": best.factor,
              "objective": "gcs_tools.studies.tune: mean over the training conditions of ITAE + rotor-range penalties",
              "training": {"size": len(training.conditions), "seed": training.conditions.seed},
              "wall_time_s": round(wall, 1), "grid": [dataclasses.asdict(g) for g in grid]}
    header = (f"# NOT IN THE PAPER: the ablation {NAME} (fcu/core/controllers/hybrid_integral.py): the shipped hybrid gains\n"
              f"# and K_I = C^2 / 4 (the design value; the tuner's objective alone prefers K_I = {best.factor:g} C^2: the\n"
              f"# integral buys ITAE with rotor clipping, see {args.out.with_suffix('.json').name}). Written by\n"
              f"# gcs_tools/studies/ablation.py.\n\n[{NAME}]\n")
    args.out.write_text(header + config.to_toml(gains))
    args.out.with_suffix(".json").write_text(json.dumps(record, indent=2) + "\n")
    for g in grid:
        print(f"K_I = {g.factor:g} C^2 = {g.ki_position:.4g} 1/s^2: cost {g.cost:.4g} (mean ITAE {g.mean_itae_m_s2:.4g} m s^2, "
              f"clipped {g.mean_time_clipped_s:.3f} s)")
    print(f"shipped K_I = {gains.ki_position:.4g} 1/s^2; wrote {args.out} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
