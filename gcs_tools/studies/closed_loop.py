"""In-process closed loop: the autopilot's loops (fcu.core) against the vehicle model (sim).

The same code the processes run, driven by one loop at the configured rates: one physics step
per 1/physics_hz, one attitude tick per 1/attitude_hz (the position loop inside it every
n-th tick). With ``ops=BATCH`` the components are (N,) arrays: N vehicles at once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from fcu.core.controllers import Controller, make_controller
from fcu.core.loop import ControlLoop, Reference
from fcu.core.mixer import Mixer, RotorCommand
from fcu.core.tick import flight_sample
from fcu.core.trajectory import MinimumSnapTrajectory, paper_trajectory
from gcs_tools.studies.metrics import FlightMetrics, MetricsAccumulator
from quadrotor.backend import BATCH, SCALAR, Backend
from quadrotor.disturbance import EXACT_MODEL, NO_DISTURBANCE, Disturbance, Uncertainty
from quadrotor.flight_sample import COLUMN, COLUMNS, VECTORS, FlightTable
from quadrotor.params import VehicleParams, load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.scenario import CASE_I, Scenario
from quadrotor.state import VehicleState, at_rest
from quadrotor.vec import Vec3
from sim.dynamics import QuadrotorModel

# Sees one attitude tick: vehicle time [s], the vehicle's state, r_des(t) [m], the rotor command.
TickObserver = Callable[[float, VehicleState, Vec3, RotorCommand], None]


@dataclass(frozen=True)
class FlightSetup:
    """What is flown in-process: the reference, where the vehicle starts, and what the world does to it.

    Disturbance and uncertainty fields may be (N,) arrays for a batch (Monte Carlo, tuning)."""

    trajectory: MinimumSnapTrajectory
    start: VehicleState
    disturbance: Disturbance = NO_DISTURBANCE
    uncertainty: Uncertainty = EXACT_MODEL
    duration_s: float | None = None  # default: the trajectory's

    @property
    def flight_time_s(self) -> float:
        return self.duration_s if self.duration_s is not None else self.trajectory.duration_s


def flight_setup(scenario: Scenario = CASE_I, trajectory: MinimumSnapTrajectory | None = None) -> FlightSetup:
    """``scenario`` (section 5: CASE_I or CASE_II of quadrotor.scenario) flown in-process: at rest at its
    mission's start, along ``trajectory`` (default: the mission's minimum-snap reference)."""
    trajectory = trajectory or paper_trajectory(mission=scenario.mission)
    start = at_rest(scenario.mission.start_position_m)
    return FlightSetup(trajectory, start, scenario.disturbance, scenario.uncertainty)


# What a study records per attitude tick: the flight sample schema but the mission item (there is none) and
# the desired velocity (the desired position is r_des(t), sampled by position_at; the full sample would cost
# a second evaluation of the reference per tick).
RECORD_COLUMNS: tuple[str, ...] = tuple(c for c in COLUMNS if c != "mission_seq" and c not in VECTORS["velocity_des_m_s"])
_RECORD_INDEX = [COLUMN[c] for c in RECORD_COLUMNS]


@dataclass
class Flight:
    controller: str
    metrics: FlightMetrics | None  # None when flown with measure=False
    record: FlightTable | None  # every attitude tick, columns RECORD_COLUMNS of the flight sample schema
    wall_time_s: float = 0.0
    final_state: VehicleState | None = None


def fly(
    controller: str | Controller,
    setup: FlightSetup,
    *,
    vehicle: VehicleParams | None = None,
    gains: Any = None,
    rates: LoopRates = LoopRates(),
    ops: Backend = SCALAR,
    batch_size: int | None = None,
    record: bool = False,
    measure: bool = True,
    mixer_mode: str = "desaturate",
    observer: TickObserver | None = None,
) -> Flight:
    """Fly ``setup`` with ``controller`` and return its metrics (and its record if asked).

    ``mixer_mode``: how the rotor range is met, ``desaturate`` (as the autopilot) or ``clip`` (see
    :mod:`fcu.core.mixer`).

    ``observer`` (if given) sees every attitude tick after the command is made: ``observer(t_s, vehicle_state,
    reference_position_m, command)``, e.g. to accumulate figures the metrics do not have.

    ``measure=False`` flies the closed loop alone (no metrics: ``Flight.metrics`` is None), as
    the autopilot and the vehicle would, for benchmarks.

    For a batch (``ops=BATCH``) every component is an (N,) array: pass ``batch_size`` N (the
    start state is broadcast), and disturbances, uncertainty or gains as (N,) arrays where they
    differ between vehicles; the start state's components may be (N,) arrays too. A record is only kept
    for a single vehicle.
    """
    import time

    vehicle = vehicle or load_vehicle()
    if isinstance(controller, str):
        controller = make_controller(controller, vehicle, gains, ops)
    loop = ControlLoop(controller, Mixer(vehicle, ops, mixer_mode), rates)
    model = QuadrotorModel(vehicle, setup.disturbance, setup.uncertainty, ops)
    start = setup.start
    if ops is BATCH:
        n = batch_size or 1
        start = VehicleState(*(type(part)(*(np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy() for v in part))
                                for part in start))
    state = model.initial_state(start)
    reference: Reference = setup.trajectory
    duration = setup.flight_time_s
    ticks = int(round(duration * rates.attitude_hz))
    substeps = rates.physics_steps_per_attitude
    dt_att, dt_phys = rates.attitude_dt_s, rates.physics_dt_s
    metrics = MetricsAccumulator(duration, dt_att, ops) if measure or record else None
    rec = _Recorder() if record and ops is SCALAR else None
    sqrt = ops.sqrt
    started = time.perf_counter()
    with np.errstate(all="ignore"):
        for k in range(ticks):
            t = k * dt_att
            v = state.vehicle
            command = loop.tick(v, reference, t)
            if metrics is not None:
                # The error against r_des(t) now, not the sample the position loop holds (up to
                # one position period old: v * 10 ms is the size of the convergence threshold).
                ref = reference.position_at(t)
                p = v.position_m
                ex, ey, ez = ref.x - p.x, ref.y - p.y, ref.z - p.z
                metrics.update(t, sqrt(ex * ex + ey * ey + ez * ez), command.requested_rad_s, command.speed_rad_s,
                               command.saturated, v.body_rate_rad_s)
                if rec is not None:
                    rec.add(t, v, ref, loop, command, setup.disturbance.linear(t))
            if observer is not None:
                observer(t, v, reference.position_at(t), command)
            state = model.advance(state, command.speed_rad_s, t, substeps, dt_phys)
    wall = time.perf_counter() - started
    result = metrics.result(controller.faults) if metrics is not None else None
    return Flight(controller.name, result, rec.finish() if rec else None, wall,
                  final_state=state.vehicle)


class _Recorder:
    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def add(self, t: float, v: VehicleState, desired_m: Vec3, loop: ControlLoop, command: RotorCommand,
            disturbance: Vec3) -> None:
        self.rows.append(flight_sample(t, v, position_des_m=desired_m, target=loop.target, wrench=loop.wrench,
                                       sliding=loop.controller.diagnostics(), command=command,
                                       disturbance_m_s2=disturbance))

    def finish(self) -> FlightTable:
        rows = np.array(self.rows, dtype=float).reshape(-1, len(COLUMNS))
        return FlightTable(rows[:, _RECORD_INDEX], RECORD_COLUMNS)
