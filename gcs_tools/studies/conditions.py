"""The conditions the controllers are flown in: the paper's two cases, the tuner's training set and
compare's held-out set (docs/paper.md "Claims to reproduce").

A condition is what the world does to the vehicle (Eq. 30's disturbance: direction, frequency,
phase and amplitude; the true mass and inertia against the controller's model) and where the
vehicle starts: on the ground at the mission's start (the paper's), or in the air, hovering there,
so that the lift-off phase decides nothing. :class:`Conditions` holds M of them as (M,) arrays: a
batch flight (``closed_loop.fly(ops=BATCH)``) flies them all at once, repeated for P candidates.

- :func:`training_set`: the nominal case (i) and case (ii), then conditions drawn by a seeded Latin
  hypercube over the frequency (0.3-10 rad/s, log scale), the amplitude (0..|A|), the phase and the
  mass and inertia factors (1 +- 10 %), each with its own directions of Delta_1 and Delta_2 (uniform
  on the sphere).
- :func:`held_out_set`: the same distribution, drawn independently with another seed (plain random):
  the out-of-sample figures of compare and its Monte Carlo. The training seed is refused.

In the air: the mission and the start point are raised by ``AIR_START_ALTITUDE_M`` for that vehicle
(an offset of its reference), so the ground plane never acts; nothing else changes, the dynamics do
not depend on the altitude. With the default vehicle (no motor lag) the first command sets the
rotors, so a vehicle at rest there is hovering from the first tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fcu.core.trajectory import MinimumSnapTrajectory, TrajectorySample
from gcs_tools.studies.closed_loop import FlightSetup
from quadrotor.disturbance import Disturbance, Uncertainty
from quadrotor.scenario import CASE_I, CASE_II, CASE_II_AMPLITUDE, CASE_II_PARAMETER_ERROR, PAPER_MISSION, Scenario
from quadrotor.state import VehicleState, at_rest
from quadrotor.vec import Vec3

AIR_START_ALTITUDE_M = 10.0  # a start "in the air" raises mission and start by this much (the ground stays at 0)
TRAINING_SEED = 1414  # the tuner's training set; compare's held-out set must use another
HELD_OUT_SEED = 0  # compare's default (--seed)
DEFAULT_TRAINING_SIZE = 8  # case (i), case (ii) and 6 drawn conditions (see tuning_record.json for the arithmetic)


@dataclass(frozen=True)
class ConditionDistribution:
    """Where the drawn conditions come from (issue 14: "frequency 0.3-10 rad/s, amplitude up to |A|")."""

    amplitude_max: float = CASE_II_AMPLITUDE  # |A| uniform in [0, this], m/s^2 (Delta_1) and rad/s^2 (Delta_2)
    frequency_rad_s: tuple[float, float] = (0.3, 10.0)  # log-uniform
    parameter_error: float = CASE_II_PARAMETER_ERROR  # mass and inertia factors uniform in 1 +- this

    def as_dict(self) -> dict[str, Any]:
        return {"amplitude_max": self.amplitude_max, "frequency_rad_s": list(self.frequency_rad_s),
                "phase_rad": [0.0, 2.0 * math.pi], "parameter_error": self.parameter_error,
                "directions": "uniform on the sphere, Delta_1 and Delta_2 apart", "amplitude": "uniform",
                "frequency": "log-uniform"}


PAPER_DISTRIBUTION = ConditionDistribution()


@dataclass(frozen=True, eq=False)
class Conditions:
    """M flight conditions, (M,) arrays (see the module docstring)."""

    labels: tuple[str, ...]
    linear_amplitude_m_s2: np.ndarray  # (M, 3) A of Delta_1, world ENU
    angular_amplitude_rad_s2: np.ndarray  # (M, 3) A of Delta_2, body FLU
    frequency_rad_s: np.ndarray  # (M,)
    phase_rad: np.ndarray  # (M,)
    mass_factor: np.ndarray  # (M,) true mass / the controller's
    inertia_factor: np.ndarray  # (M,)
    airborne: np.ndarray  # (M,) bool: starts hovering, raised by AIR_START_ALTITUDE_M
    seed: int | None = None  # of the draws, None for hand-made ones

    def __post_init__(self) -> None:
        m = len(self.labels)
        shapes = {"linear_amplitude_m_s2": (m, 3), "angular_amplitude_rad_s2": (m, 3), "frequency_rad_s": (m,),
                  "phase_rad": (m,), "mass_factor": (m,), "inertia_factor": (m,), "airborne": (m,)}
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name), dtype=bool if name == "airborne" else float)
            if value.shape != shape:
                raise ValueError(f"Conditions.{name}: shape {value.shape}, expected {shape}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return len(self.labels)

    @classmethod
    def of(cls, scenario: Scenario, *, airborne: bool = False, label: str | None = None) -> Conditions:
        """One condition: ``scenario``'s disturbance and parameter error (CASE_I, CASE_II, ...)."""
        return cls.of_disturbance(scenario.disturbance, scenario.uncertainty, airborne=airborne,
                                  label=label or scenario.name)

    @classmethod
    def of_disturbance(cls, disturbance: Disturbance, uncertainty: Uncertainty, *, airborne: bool = False,
                       label: str) -> Conditions:
        d, u = disturbance, uncertainty
        return cls((label,), np.array([[float(v) for v in d.linear_amplitude_m_s2]]),
                   np.array([[float(v) for v in d.angular_amplitude_rad_s2]]), np.array([float(d.frequency_rad_s)]),
                   np.array([float(d.phase_rad)]), np.array([float(u.mass_factor)]),
                   np.array([float(u.inertia_factor)]), np.array([airborne]))

    @classmethod
    def concat(cls, parts: Sequence[Conditions]) -> Conditions:
        seeds = {p.seed for p in parts}
        return cls(tuple(label for p in parts for label in p.labels),
                   *(np.concatenate([getattr(p, name) for p in parts]) for name in _ARRAYS),
                   seed=seeds.pop() if len(seeds) == 1 else None)

    def take(self, index: Any) -> Conditions:
        """The conditions ``index`` (a slice, a mask or indices)."""
        picked = np.arange(len(self))[index]
        return Conditions(tuple(self.labels[i] for i in picked), *(getattr(self, n)[picked] for n in _ARRAYS),
                          seed=self.seed)

    def started(self, *, airborne: bool) -> Conditions:
        """The same conditions, every one started on the ground or in the air."""
        suffix = " (air start)" if airborne else ""
        return Conditions(tuple(label + suffix for label in self.labels),
                          *(getattr(self, n) for n in _ARRAYS[:-1]), np.full(len(self), airborne), seed=self.seed)

    @property
    def amplitude_m_s2(self) -> np.ndarray:
        """|A| of Delta_1 per condition."""
        return np.linalg.norm(self.linear_amplitude_m_s2, axis=1)

    def key(self, i: int) -> tuple[float, ...]:
        """Condition ``i`` as numbers (two conditions are the same one when their keys are)."""
        return (*self.linear_amplitude_m_s2[i], *self.angular_amplitude_rad_s2[i], self.frequency_rad_s[i],
                self.phase_rad[i], self.mass_factor[i], self.inertia_factor[i], float(self.airborne[i]))

    # -- flying them -------------------------------------------------------------------------
    def disturbance(self, repeat: int = 1) -> Disturbance:
        """Eq. 30 for M x ``repeat`` vehicles: vehicle ``j * M + i`` flies condition i (candidate j)."""
        tile = lambda a: np.tile(a, repeat)  # noqa: E731
        lin, ang = self.linear_amplitude_m_s2, self.angular_amplitude_rad_s2
        return Disturbance(Vec3(*(tile(lin[:, k]) for k in range(3))), Vec3(*(tile(ang[:, k]) for k in range(3))),
                           tile(self.frequency_rad_s), tile(self.phase_rad))

    def uncertainty(self, repeat: int = 1) -> Uncertainty:
        return Uncertainty(np.tile(self.mass_factor, repeat), np.tile(self.inertia_factor, repeat))

    def setup(self, trajectory: MinimumSnapTrajectory, duration_s: float | None = None, repeat: int = 1) -> FlightSetup:
        """One batch flight of M x ``repeat`` vehicles from the mission's start (``ops=BATCH``)."""
        lift = np.tile(np.where(self.airborne, AIR_START_ALTITUDE_M, 0.0), repeat)
        start = _start(lift)
        reference = RaisedReference(trajectory, lift) if np.any(lift) else trajectory
        return FlightSetup(reference, start, self.disturbance(repeat), self.uncertainty(repeat), duration_s)

    def single_setup(self, i: int, trajectory: MinimumSnapTrajectory, duration_s: float | None = None) -> FlightSetup:
        """Condition ``i`` for one vehicle (floats: ``ops=SCALAR``, a record can be kept)."""
        lift = AIR_START_ALTITUDE_M if self.airborne[i] else 0.0
        lin, ang = self.linear_amplitude_m_s2[i], self.angular_amplitude_rad_s2[i]
        disturbance = Disturbance(Vec3(*map(float, lin)), Vec3(*map(float, ang)), float(self.frequency_rad_s[i]),
                                  float(self.phase_rad[i]))
        uncertainty = Uncertainty(float(self.mass_factor[i]), float(self.inertia_factor[i]))
        reference = RaisedReference(trajectory, lift) if lift else trajectory
        return FlightSetup(reference, _start(lift), disturbance, uncertainty, duration_s)

    def rows(self) -> list[dict[str, Any]]:
        """One plain dict per condition (records, reports)."""
        return [{
            "label": self.labels[i], "linear_amplitude_m_s2": self.linear_amplitude_m_s2[i].tolist(),
            "angular_amplitude_rad_s2": self.angular_amplitude_rad_s2[i].tolist(),
            "amplitude_m_s2": float(self.amplitude_m_s2[i]), "frequency_rad_s": float(self.frequency_rad_s[i]),
            "phase_rad": float(self.phase_rad[i]), "mass_factor": float(self.mass_factor[i]),
            "inertia_factor": float(self.inertia_factor[i]), "start": "air" if self.airborne[i] else "ground",
        } for i in range(len(self))]  # fmt: skip


_ARRAYS = ("linear_amplitude_m_s2", "angular_amplitude_rad_s2", "frequency_rad_s", "phase_rad", "mass_factor",
           "inertia_factor", "airborne")


def _start(lift_m: Any) -> VehicleState:
    """At rest, level, at the mission's start point raised by ``lift_m`` (a float or (N,) array)."""
    x0 = PAPER_MISSION.start_position_m
    state = at_rest(x0)
    return state._replace(position_m=Vec3(x0.x, x0.y, x0.z + lift_m))


class RaisedReference:
    """A trajectory raised by ``lift_m`` (a float, or an (N,) array: one per vehicle of a batch)."""

    def __init__(self, trajectory: MinimumSnapTrajectory, lift_m: Any) -> None:
        self.trajectory = trajectory
        self.lift_m = lift_m

    @property
    def duration_s(self) -> float:
        return self.trajectory.duration_s

    @property
    def waypoint_times_s(self) -> tuple[float, ...]:
        return self.trajectory.waypoint_times_s

    def sample(self, t_s: float) -> TrajectorySample:
        s = self.trajectory.sample(t_s)
        p = s.position
        return s._replace(position=Vec3(p.x, p.y, p.z + self.lift_m))

    def position_at(self, t_s: float) -> Vec3:
        p = self.trajectory.position_at(t_s)
        return Vec3(p.x, p.y, p.z + self.lift_m)


# ----- the nominal conditions and the drawn sets -------------------------------------------------

def nominal(*, airborne: bool = False) -> Conditions:
    """The paper's case (i) and case (ii) (quadrotor.scenario)."""
    return Conditions.concat([Conditions.of(CASE_I, airborne=airborne), Conditions.of(CASE_II, airborne=airborne)])


def _directions(rng: np.random.Generator, count: int) -> np.ndarray:
    v = rng.normal(size=(count, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _conditions_from_unit(u: np.ndarray, rng: np.random.Generator, distribution: ConditionDistribution,
                          prefix: str, airborne: bool, seed: int) -> Conditions:
    """Conditions from points ``u`` of the unit cube (columns: log frequency, amplitude, phase, mass, inertia)."""
    count = len(u)
    lo, hi = np.log(distribution.frequency_rad_s[0]), np.log(distribution.frequency_rad_s[1])
    frequency = np.exp(lo + (hi - lo) * u[:, 0])
    amplitude = distribution.amplitude_max * u[:, 1]
    phase = 2.0 * math.pi * u[:, 2]
    err = distribution.parameter_error
    mass, inertia = 1.0 - err + 2.0 * err * u[:, 3], 1.0 - err + 2.0 * err * u[:, 4]
    linear = amplitude[:, None] * _directions(rng, count)
    angular = amplitude[:, None] * _directions(rng, count)
    labels = tuple(f"{prefix} {i + 1}" for i in range(count))
    return Conditions(labels, linear, angular, frequency, phase, mass, inertia, np.full(count, airborne), seed=seed)


def training_set(size: int = DEFAULT_TRAINING_SIZE, seed: int = TRAINING_SEED, *, airborne: bool = True,
                 distribution: ConditionDistribution = PAPER_DISTRIBUTION) -> Conditions:
    """Case (i), case (ii) and ``size - 2`` conditions of a seeded Latin hypercube (module docstring)."""
    if size < 2:
        raise ValueError(f"a training set holds at least the two nominal cases, got size {size}")
    from scipy.stats import qmc

    rng = np.random.default_rng(seed)
    parts = [nominal(airborne=airborne)]
    if size > 2:
        u = qmc.LatinHypercube(d=5, rng=rng).random(size - 2)
        parts.append(_conditions_from_unit(u, rng, distribution, "training", airborne, seed))
    out = Conditions.concat(parts)
    return Conditions(out.labels, *(getattr(out, n) for n in _ARRAYS), seed=seed)


def held_out_set(count: int, seed: int = HELD_OUT_SEED, *, airborne: bool = False,
                 distribution: ConditionDistribution = PAPER_DISTRIBUTION) -> Conditions:
    """``count`` conditions drawn at random (not stratified) from ``distribution`` with ``seed``.

    Vehicle k is the same whatever ``count`` beyond k (each condition takes its numbers in turn).
    """
    if seed == TRAINING_SEED:
        raise ValueError(f"seed {seed} is the training set's: a held-out set must be drawn with another seed")
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    rng = np.random.default_rng(seed)
    u, lin_dir, ang_dir = np.empty((count, 5)), np.empty((count, 3)), np.empty((count, 3))
    for i in range(count):  # vehicle by vehicle: the first k are the same for any count >= k
        u[i], lin_dir[i], ang_dir[i] = rng.uniform(size=5), rng.normal(size=3), rng.normal(size=3)
    lin_dir /= np.linalg.norm(lin_dir, axis=1, keepdims=True)
    ang_dir /= np.linalg.norm(ang_dir, axis=1, keepdims=True)
    lo, hi = np.log(distribution.frequency_rad_s[0]), np.log(distribution.frequency_rad_s[1])
    amplitude = distribution.amplitude_max * u[:, 1]
    err = distribution.parameter_error
    return Conditions(
        tuple(f"held-out {i + 1}" for i in range(count)), amplitude[:, None] * lin_dir, amplitude[:, None] * ang_dir,
        np.exp(lo + (hi - lo) * u[:, 0]), 2.0 * math.pi * u[:, 2],
        1.0 - err + 2.0 * err * u[:, 3], 1.0 - err + 2.0 * err * u[:, 4], np.full(count, airborne), seed=seed,
    )


def per_axis(*, airborne: bool = False) -> Conditions:
    """Case (ii) read as |A| = 3 on each axis (3, 3, 3) instead of along the diagonal (|A| = 3 in all)."""
    a = Vec3(CASE_II_AMPLITUDE, CASE_II_AMPLITUDE, CASE_II_AMPLITUDE)
    d = CASE_II.disturbance
    return Conditions.of_disturbance(Disturbance(a, a, d.frequency_rad_s, d.phase_rad), CASE_II.uncertainty,
                                     airborne=airborne, label="case-ii per axis")
