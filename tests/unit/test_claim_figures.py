"""The claim figures accumulated online (gcs_tools.studies.claim_figures) against the flight's record, and one
vehicle against a batch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcu.core.trajectory import paper_trajectory
from gcs_tools.studies.claim_figures import (
    CONVERGENCE_THRESHOLDS_M,
    TRANSIENT_S,
    TURN_HALF_WINDOW_S,
    ClaimFiguresAccumulator,
)
from gcs_tools.studies.closed_loop import fly
from gcs_tools.studies.conditions import Conditions, nominal
from quadrotor.backend import BATCH
from quadrotor.rates import LoopRates
from quadrotor.scenario import CASE_II

DURATION_S = 7.0
TRAJECTORY = paper_trajectory()
TURNS = TRAJECTORY.waypoint_times_s[1:-1]


def test_online_figures_match_the_record():
    # GIVEN the hybrid in case (ii) for 7 s, recorded, with the accumulator watching every tick
    setup = Conditions.of(CASE_II).single_setup(0, TRAJECTORY, DURATION_S)
    acc = ClaimFiguresAccumulator(DURATION_S, LoopRates().attitude_dt_s, TURNS)
    flight = fly("hybrid", setup, record=True, observer=acc)
    got = acc.result()
    rec = flight.record
    t = rec.t_s
    error = np.linalg.norm(TRAJECTORY.sample_many(t).position - rec.position_m, axis=1)
    late = t >= TRANSIENT_S
    near = np.min(np.abs(t[:, None] - np.asarray(TURNS)[None, :]), axis=1) <= TURN_HALF_WINDOW_S
    second_half = t >= DURATION_S / 2
    # THEN each figure is what the record says
    assert got.max_error_after_transient_m == pytest.approx(error[late].max(), abs=1e-9)
    assert got.max_error_after_transient_time_s == pytest.approx(t[late][np.argmax(error[late])])
    assert got.max_error_at_turns_m == pytest.approx(error[late & near].max(), abs=1e-9)
    assert got.max_error_between_turns_m == pytest.approx(error[late & ~near].max(), abs=1e-9)
    assert got.steady_state_max_m == pytest.approx(error[second_half].max(), abs=1e-9)
    assert got.steady_state_rms_m == pytest.approx(math.sqrt(np.mean(error[second_half] ** 2)), rel=1e-6)
    assert got.rotor_speed_max_after_transient_rad_s == pytest.approx(rec.rotor_speed_requested_rad_s[late].max())
    for threshold in CONVERGENCE_THRESHOLDS_M:
        above = np.nonzero(error > threshold)[0]
        expected = t[above[-1]] + LoopRates().attitude_dt_s if len(above) else 0.0
        expected = expected if expected < DURATION_S else math.inf
        assert got.convergence_time_s[threshold] == pytest.approx(expected, abs=1e-9), threshold
    assert got.lost is False
    # AND the 0.1 m reading is the metrics' own convergence time
    assert got.convergence_time_s[0.1] == pytest.approx(flight.metrics.convergence_time_s)


def test_a_batch_gives_each_vehicle_its_own_flight():
    # GIVEN case (i) and case (ii) in one batch, and case (ii) alone
    acc = ClaimFiguresAccumulator(DURATION_S, LoopRates().attitude_dt_s, TURNS, BATCH)
    fly("geometric", nominal().setup(TRAJECTORY, DURATION_S), ops=BATCH, batch_size=2, observer=acc)
    one = ClaimFiguresAccumulator(DURATION_S, LoopRates().attitude_dt_s, TURNS)
    fly("geometric", nominal().single_setup(1, TRAJECTORY, DURATION_S), observer=one)
    batch, alone = acc.result().at(1), one.result()
    # THEN vehicle 1 of the batch is the flight alone
    for name in ("max_error_after_transient_m", "steady_state_rms_m", "max_error_at_turns_m",
                 "rotor_speed_max_after_transient_rad_s", "time_clipped_after_transient_s"):
        assert getattr(batch, name) == pytest.approx(getattr(alone, name), rel=1e-9, abs=1e-12), name
    assert batch.convergence_time_s == pytest.approx(alone.convergence_time_s)
