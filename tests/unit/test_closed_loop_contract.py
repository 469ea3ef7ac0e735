"""The contract every controller meets in closed loop (gcs_tools.studies.closed_loop.fly), and the
runner's own guarantees: SCALAR = BATCH, and a flight survives a non-finite input.

Short flights (the first seconds of the paper mission, case (i)) keep this file fast.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cache

import numpy as np
import pytest

from fcu.core.controllers import CONTROLLER_NAMES, load_gains
from fcu.core.controllers.sliding_mode import HybridController
from fcu.core.trajectory import TrajectorySample
from gcs_tools.studies.closed_loop import Flight, FlightSetup, flight_setup, fly
from gcs_tools.studies.metrics import CONVERGENCE_THRESHOLD_M
from quadrotor.backend import BATCH
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.scenario import CASE_I
from quadrotor.state import VehicleState
from quadrotor.vec import Vec3

VEHICLE = load_vehicle()
CONTRACT_DURATION_S = 6.0
SHORT_DURATION_S = 3.0
VEHICLE_ATTITUDE_HZ = LoopRates().attitude_hz  # fly() default rates: one record row per attitude tick

# Largest tracking error |r_des(t) - r(t)| allowed over the last second of the first 6 s of the
# paper mission, case (i) (no disturbance), from |e0| = 2.83 m, with the shipped (tuned) gains.
# The tuner keeps the rotors inside their range at take-off, which makes every controller softer
# than hand-set gains that clip; measured when the tuned gains were shipped, and why the bound:
# - geometric 0.053 m, hybrid 0.056 m: converged in the paper's sense (error below the 0.1 m
#   convergence threshold of the comparison) by 3.3-3.4 s. Bound: that threshold.
# - smc 0.12 m: sign(S) with the 100 Hz position loop chatters; it tracks but does not settle.
#   Bound 0.3 m.
# - pid 0.08 m: near-hover small-angle inversion on a trajectory tilting to ~40 deg; the paper
#   says its error is large at sharp turns (over the whole mission it is). Bound 0.5 m.
FINAL_ERROR_BOUND_M = {"geometric": CONVERGENCE_THRESHOLD_M, "hybrid": CONVERGENCE_THRESHOLD_M, "smc": 0.3, "pid": 0.5}


@cache
def scenario(duration_s: float) -> FlightSetup:
    return dataclasses.replace(flight_setup(CASE_I), duration_s=duration_s)


@cache
def flight(name: str, duration_s: float = CONTRACT_DURATION_S) -> Flight:
    return fly(name, scenario(duration_s), vehicle=VEHICLE, record=True)


def tracking_error(f: Flight) -> np.ndarray:
    """|r_des(t) - r(t)| at every attitude tick, with r_des sampled at t (the paper's error)."""
    rec = f.record
    desired = scenario(CONTRACT_DURATION_S).trajectory.sample_many(rec.t_s).position
    return np.linalg.norm(desired - rec.position_m, axis=1)


def assert_sane(f: Flight) -> None:
    """Finite figures, no controller faults, rotor commands inside the design range."""
    m = f.metrics
    for field in ("max_error_m", "itae_m_s2", "steady_state_error_m", "rotor_speed_max_rad_s", "rotor_speed_min_rad_s",
                  "time_clipped_s", "rotor_speed_change_rad_s_per_ms", "body_rate_variation_rad_s"):
        assert math.isfinite(getattr(m, field)), field
    rec = f.record
    assert np.all(np.isfinite(rec.position_m)) and np.all(np.isfinite(rec.body_rate_rad_s))
    assert np.all(np.isfinite(rec.rotor_speed_requested_rad_s))
    assert np.all(rec.rotor_speed_rad_s >= VEHICLE.rotor_speed_min_rad_s)
    assert np.all(rec.rotor_speed_rad_s <= VEHICLE.rotor_speed_max_rad_s)
    # the clip is reported exactly when a request left the range
    outside = np.any((rec.rotor_speed_requested_rad_s > VEHICLE.rotor_speed_max_rad_s)
                     | (rec.rotor_speed_requested_rad_s < VEHICLE.rotor_speed_min_rad_s), axis=1)
    np.testing.assert_array_equal(rec.saturated, outside)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_contract_every_controller_converges_on_the_paper_mission(name: str) -> None:
    # GIVEN a controller with its shipped gains, the vehicle at rest 2.83 m from the start of
    # the paper mission, no disturbance (case (i))
    # WHEN it flies the first 6 s
    f = flight(name)
    err = tracking_error(f)
    assert err[0] == pytest.approx(2 * math.sqrt(2), abs=1e-6)
    # THEN the error has fallen below the controller's bound over the last second ...
    final = err[-round(VEHICLE_ATTITUDE_HZ):].max()
    assert final < FINAL_ERROR_BOUND_M[name], f"{name}: {final:.3f} m"
    # ... without a fault, with finite figures and rotor commands inside the range
    assert f.metrics.faults == 0
    assert_sane(f)



def test_the_boundary_layer_removes_the_chattering_of_smc() -> None:
    # GIVEN the hybrid and plain SMC with ERL on the same 6 s (their only difference is sat(S/phi)
    # against sign(S))
    hybrid, smc = flight("hybrid").metrics, flight("smc").metrics
    # THEN SMC's rotor speeds jump several times more per ms (paper: SMC chatters in rotor speeds;
    # measured 3.0 against 0.38 rad/s per ms)
    assert smc.rotor_speed_change_rad_s_per_ms > 3.0 * hybrid.rotor_speed_change_rad_s_per_ms


def test_the_flight_record_and_metrics_use_the_reference_at_the_current_time() -> None:
    # GIVEN a recorded flight
    f = flight("geometric")
    rec = f.record
    # THEN the desired position it records at tick t is r_des(t) ...
    desired = scenario(CONTRACT_DURATION_S).trajectory.sample_many(rec.t_s).position
    np.testing.assert_allclose(rec.position_des_m, desired, atol=1e-9)
    # ... so that its steady-state figure is the true error's
    second_half = rec.t_s >= CONTRACT_DURATION_S / 2
    assert f.metrics.steady_state_error_m == pytest.approx(tracking_error(f)[second_half].max(), rel=1e-9)


def test_scalar_and_batch_give_the_same_metrics() -> None:
    # GIVEN the hybrid on the first 3 s of the mission
    scalar = fly("hybrid", scenario(SHORT_DURATION_S), vehicle=VEHICLE).metrics
    # WHEN three identical vehicles fly it as one batch
    batch = fly("hybrid", scenario(SHORT_DURATION_S), vehicle=VEHICLE, ops=BATCH, batch_size=3).metrics
    # THEN each has the single vehicle's metrics to 1e-9
    for field, value in scalar.as_dict().items():
        got = np.broadcast_to(np.asarray(getattr(batch, field), dtype=float), (3,))
        np.testing.assert_allclose(got, value, rtol=1e-9, atol=1e-12, err_msg=field)


# ----- a non-finite input mid-flight -------------------------------------------------------------

GLITCH_AT_S = 1.5


class GlitchyReference:
    """The mission, except that one sample (the first at or after ``t_bad``) has a NaN position."""

    def __init__(self, trajectory, t_bad_s: float) -> None:
        self.trajectory = trajectory
        self.t_bad_s = t_bad_s
        self.glitches = 0
        self.glitch_tick_s: float | None = None

    @property
    def duration_s(self) -> float:
        return self.trajectory.duration_s

    def sample(self, t_s: float) -> TrajectorySample:
        s = self.trajectory.sample(t_s)
        if self.glitches == 0 and t_s >= self.t_bad_s:
            self.glitches += 1
            return s._replace(position=s.position._replace(x=math.nan))
        return s

    def position_at(self, t_s: float):
        # The metrics see the glitch too (at the tick the controller first got it), without using it up.
        p = self.trajectory.position_at(t_s)
        if self.glitches == 1 and self.glitch_tick_s is None:
            self.glitch_tick_s = t_s
        return p._replace(x=math.nan) if t_s == self.glitch_tick_s else p


class GlitchySensorHybrid(HybridController):
    """The hybrid, fed a NaN roll rate once (a sensor glitch) at its ``bad_tick``-th attitude update."""

    bad_tick = round(GLITCH_AT_S * VEHICLE_ATTITUDE_HZ)

    def reset(self) -> None:
        super().reset()
        self.ticks = 0

    def attitude_update(self, state: VehicleState, target, dt_s: float):
        self.ticks += 1
        if self.ticks == self.bad_tick:
            state = state._replace(body_rate_rad_s=Vec3(math.nan, 0.0, 0.0))
        return super().attitude_update(state, target, dt_s)


def glitch_flight(name: str) -> Flight:
    sc = scenario(SHORT_DURATION_S)
    reference = GlitchyReference(sc.trajectory, GLITCH_AT_S)
    f = fly(name, dataclasses.replace(sc, trajectory=reference), vehicle=VEHICLE, record=True)
    assert reference.glitches == 1
    return f


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_a_nan_reference_sample_mid_flight_is_survived(name: str) -> None:
    # GIVEN a controller flying the mission, and a reference that returns a NaN position once at 1.5 s
    # WHEN it flies 3 s
    f = glitch_flight(name)
    # THEN the flight completes, the fault is counted, and what the vehicle got stayed finite and in range
    assert f.metrics.faults >= 1
    rec = f.record
    assert np.all(np.isfinite(rec.rotor_speed_rad_s)) and np.all(np.isfinite(rec.position_m))
    assert np.all((rec.rotor_speed_rad_s >= VEHICLE.rotor_speed_min_rad_s)
                  & (rec.rotor_speed_rad_s <= VEHICLE.rotor_speed_max_rad_s))
    # and one 10 ms safe-target period later the controller is back: the error at the end is
    # that of a clean flight (measured within 0.005 m)
    clean = flight(name, SHORT_DURATION_S)
    assert abs(tracking_error(f)[-1] - tracking_error(clean)[-1]) < 0.05


def test_a_nan_sensor_sample_mid_flight_is_survived() -> None:
    # GIVEN the hybrid, fed a NaN body rate at one attitude update (1.5 s)
    ctrl = GlitchySensorHybrid(VEHICLE, load_gains("hybrid"))
    # WHEN it flies 3 s
    f = fly(ctrl, scenario(SHORT_DURATION_S), vehicle=VEHICLE, record=True)
    # THEN the safe wrench replaced that update (counted), all figures stay finite, and the
    # flight ends as a clean one does
    assert ctrl.ticks == round(SHORT_DURATION_S * VEHICLE_ATTITUDE_HZ)
    assert f.metrics.faults == 1
    assert_sane(f)
    clean = flight("hybrid", SHORT_DURATION_S)
    assert abs(tracking_error(f)[-1] - tracking_error(clean)[-1]) < 0.05


def test_a_nan_reference_sample_leaves_the_metrics_finite() -> None:
    # GIVEN the hybrid flying through a NaN reference sample at 1.5 s
    f = glitch_flight("hybrid")
    # THEN its figures are still numbers, and the one bad tick is counted and left out
    assert_sane(f)
    assert f.metrics.bad_samples == 1
