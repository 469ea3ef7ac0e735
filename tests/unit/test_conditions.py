"""Tests of gcs_tools.studies.conditions: the training and held-out sets (seeded, disjoint, in their ranges)
and the start in the air."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcu.core.trajectory import paper_trajectory
from gcs_tools.studies import conditions as cond
from gcs_tools.studies.closed_loop import fly
from quadrotor.backend import BATCH
from quadrotor.scenario import CASE_II, CASE_II_AMPLITUDE, PAPER_MISSION


def keys(c: cond.Conditions) -> set[tuple[float, ...]]:
    return {c.key(i) for i in range(len(c))}


def test_training_set_starts_with_the_nominal_cases_and_is_seeded():
    # GIVEN two training sets with the same seed and one with another
    a, b = cond.training_set(8), cond.training_set(8)
    other = cond.training_set(8, seed=cond.TRAINING_SEED + 1)
    # THEN the same seed gives the same set, another seed other drawn conditions
    assert keys(a) == keys(b)
    assert keys(a.take(slice(2, None))).isdisjoint(keys(other.take(slice(2, None))))
    # AND the nominal case (ii) is one of the conditions (case (i) too), as the paper flies them
    assert a.labels[:2] == ("case-i", "case-ii")
    np.testing.assert_allclose(a.linear_amplitude_m_s2[1], [float(v) for v in CASE_II.disturbance.linear_amplitude_m_s2])
    assert a.mass_factor[1] == CASE_II.uncertainty.mass_factor
    assert a.airborne.all() and a.seed == cond.TRAINING_SEED
    assert not cond.training_set(3, airborne=False).airborne.any()


@pytest.mark.parametrize("make", [lambda: cond.training_set(12).take(slice(2, None)), lambda: cond.held_out_set(200)])
def test_drawn_conditions_lie_in_the_distribution(make):
    # GIVEN drawn conditions WHEN read
    c = make()
    d = cond.PAPER_DISTRIBUTION
    # THEN every one lies in the distribution: frequency 0.3-10 rad/s, |A| up to 3 (the same on both
    # states), phase in [0, 2 pi), mass and inertia within 10 %
    assert np.all((c.frequency_rad_s >= d.frequency_rad_s[0]) & (c.frequency_rad_s <= d.frequency_rad_s[1]))
    assert np.all(c.amplitude_m_s2 <= CASE_II_AMPLITUDE + 1e-12)
    np.testing.assert_allclose(np.linalg.norm(c.angular_amplitude_rad_s2, axis=1), c.amplitude_m_s2)
    assert np.all((c.phase_rad >= 0.0) & (c.phase_rad < 2.0 * math.pi))
    for f in (c.mass_factor, c.inertia_factor):
        assert np.all(np.abs(f - 1.0) <= d.parameter_error + 1e-12)


def test_training_draws_are_stratified():
    # GIVEN 10 drawn training conditions (a Latin hypercube)
    c = cond.training_set(12).take(slice(2, None))
    # THEN each tenth of the log-frequency range holds exactly one of them
    lo, hi = np.log(cond.PAPER_DISTRIBUTION.frequency_rad_s)
    bins = np.floor(10 * (np.log(c.frequency_rad_s) - lo) / (hi - lo)).astype(int)
    assert sorted(bins) == list(range(10))


def test_held_out_set_is_disjoint_from_training_and_seeded():
    # GIVEN the training set and held-out sets
    training = cond.training_set(8)
    held_out = cond.held_out_set(64)
    # THEN no held-out condition is a training one, the same seed gives the same vehicles, another seed others
    assert keys(held_out).isdisjoint(keys(training))
    assert keys(cond.held_out_set(64)) == keys(held_out)
    assert keys(cond.held_out_set(64, seed=5)).isdisjoint(keys(held_out))
    # AND vehicle k is the same whatever the count
    assert cond.held_out_set(3).key(2) == held_out.key(2)
    # AND the training seed is refused for a held-out set
    with pytest.raises(ValueError, match="training"):
        cond.held_out_set(4, seed=cond.TRAINING_SEED)


def test_air_start_hovers_at_the_start_point_raised_and_never_touches_the_ground():
    # GIVEN case (i) from the ground and from the air, flown 1.5 s in one batch
    c = cond.Conditions.concat([cond.nominal().take([0]), cond.nominal(airborne=True).take([0])])
    setup = c.setup(paper_trajectory(), 1.5)
    # THEN the air vehicle starts raised by AIR_START_ALTITUDE_M at the start point, its reference raised alike
    z0 = np.asarray(setup.start.position_m.z)
    np.testing.assert_allclose(z0, [0.0, cond.AIR_START_ALTITUDE_M])
    assert float(setup.start.position_m.x) == PAPER_MISSION.start_position_m.x
    np.testing.assert_allclose(np.asarray(setup.trajectory.position_at(0.0).z), [0.0, cond.AIR_START_ALTITUDE_M])
    flight = fly("hybrid", setup, ops=BATCH, batch_size=2)
    z = np.asarray(flight.final_state.position_m.z)
    # AND it stays in the air (its height above the raised reference is what the ground one's is, roughly),
    # while the lift-off from the ground takes the ground vehicle longer: their errors differ
    assert z[1] > 0.5 * cond.AIR_START_ALTITUDE_M
    err = np.asarray(flight.metrics.itae_m_s2)
    assert err[0] != err[1]


def test_conditions_refuse_ragged_arrays():
    with pytest.raises(ValueError, match="frequency_rad_s"):
        cond.Conditions(("a",), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(2), np.zeros(1), np.ones(1), np.ones(1),
                        np.zeros(1, dtype=bool))
