"""NOT IN THE PAPER: the integral gain of the hybrid's ablation, chosen by the tuner's own objective.

``python -m gcs_tools.studies.ablation [--out FILE.toml]``

The ablation (``fcu.core.controllers.hybrid_integral``) is the shipped hybrid with S_I = e_dot + C e
+ K_I integral(e) in its position loop. Its other gains stay the hybrid's tuned ones; K_I is the one
number left, so it is chosen the way the four controllers' gains were: the objective of
``gcs_tools.studies.tune`` (mean over the training conditions of ITAE plus the rotor-range penalties)
over a grid of K_I = factor x C^2, all flown in one batch. The result is written as the table
``[hybrid_integral]`` of ``fcu/core/controllers/hybrid_integral_gains.toml`` with the costs of every
candidate in its JSON record; without that file the ablation flies K_I = C^2 / 4.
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
from typing import Any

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


@dataclass(frozen=True)
class Choice:
    gains: HybridIntegralGains
    factors: tuple[float, ...]
    costs: tuple[float, ...]  # the objective per factor

    def as_dict(self) -> dict[str, Any]:
        return {"chosen_ki_position": self.gains.ki_position, "c_position": self.gains.c_position,
                "candidates": [{"factor_of_c_squared": f, "ki_position": f * self.gains.c_position ** 2, "cost": c}
                               for f, c in zip(self.factors, self.costs)]}


def choose_integral_gain(hybrid: SlidingModeGains, training: Training, vehicle: VehicleParams | None = None,
                         factors: tuple[float, ...] = FACTORS) -> Choice:
    """The K_I of the grid with the lowest objective over ``training`` (one batch flight)."""
    vehicle = vehicle or load_vehicle()
    m, k = len(training.conditions), len(factors)
    c = hybrid.c_position
    base = HybridIntegralGains(**dataclasses.asdict(hybrid), ki_position=0.0)
    values = {f.name: np.repeat(np.full(k, float(getattr(base, f.name))), m) for f in dataclasses.fields(base)}
    values["ki_position"] = np.repeat(np.asarray(factors) * c * c, m)  # vehicle j * M + i: candidate j, condition i
    gains = HybridIntegralGains(**values)
    setup = training.conditions.setup(training.trajectory, training.duration_s, repeat=k)
    flight = fly(HybridIntegralController(vehicle, gains, BATCH), setup, vehicle=vehicle, ops=BATCH, batch_size=k * m)
    cost = case_cost(flight.metrics, vehicle)[0].reshape(k, m).mean(axis=1)
    best = int(np.argmin(cost))
    return Choice(dataclasses.replace(base, ki_position=float(factors[best] * c * c)), tuple(factors),
                  tuple(float(x) for x in cost))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcs_tools.studies.ablation", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(SHIPPED_GAINS_FILE).name,
                        help="TOML to write (its JSON record next to it)")
    args = parser.parse_args(argv)
    training = Training.paper()
    started = time.perf_counter()
    choice = choose_integral_gain(load_gains("hybrid"), training)
    wall = time.perf_counter() - started
    record = {"date_utc": datetime.now(UTC).isoformat(timespec="seconds"), "command": " ".join(["python", "-m",
              "gcs_tools.studies.ablation", *(argv if argv is not None else sys.argv[1:])]),
              "objective": "gcs_tools.studies.tune: mean over the training conditions of ITAE + rotor-range penalties",
              "training": {"size": len(training.conditions), "seed": training.conditions.seed}, "wall_time_s": round(wall, 1),
              **choice.as_dict()}
    header = (f"# NOT IN THE PAPER: the ablation {NAME} (fcu/core/controllers/hybrid_integral.py): the shipped hybrid gains\n"
              f"# and K_I chosen over K_I = factor x C^2, factors {list(FACTORS)}, by the tuner's objective on its training\n"
              f"# set (gcs_tools/studies/ablation.py); record: {args.out.with_suffix('.json').name}.\n\n[{NAME}]\n")
    args.out.write_text(header + config.to_toml(choice.gains))
    args.out.with_suffix(".json").write_text(json.dumps(record, indent=2) + "\n")
    print(f"K_I = {choice.gains.ki_position:.4g} 1/s^2 (costs {', '.join(f'{c:.4g}' for c in choice.costs)}); "
          f"wrote {args.out} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
