"""Unit tests of the pure land detector (fcu.core.land_detector), GIVEN / WHEN / THEN."""

from __future__ import annotations

import math

from fcu.core.land_detector import LandDetectorSettings, LandDetectorState, detect_landed


def test_slow_and_low_thrust_for_the_trigger_time_is_landed_and_thrust_ends_it():
    # GIVEN a vehicle in the air descending fast with thrust
    d = LandDetectorState(landed=False)
    d = detect_landed(d, 0.0, on_ground=False, velocity_mps=(0.0, 0.0, -1.0), thrust_fraction_of_hover=0.8)
    assert not d.landed and d.candidate_since_s is None
    # WHEN it becomes slow with little thrust, THEN it is a candidate from then on
    d = detect_landed(d, 1.0, on_ground=False, velocity_mps=(0.0, 0.0, -0.1), thrust_fraction_of_hover=0.1)
    assert not d.landed and d.candidate_since_s == 1.0
    d = detect_landed(d, 1.9, on_ground=False, velocity_mps=(0.0, 0.0, 0.0), thrust_fraction_of_hover=0.1)
    assert not d.landed
    # AND landed after the trigger time (1 s) of vehicle time
    d = detect_landed(d, 2.0, on_ground=False, velocity_mps=(0.0, 0.0, 0.0), thrust_fraction_of_hover=0.1)
    assert d.landed
    # WHEN thrust comes back, THEN it is in the air again
    d = detect_landed(d, 2.1, on_ground=False, velocity_mps=(0.0, 0.0, 0.0), thrust_fraction_of_hover=1.0)
    assert not d.landed
    # AND contact reported by the model is landed whatever the rest says (even non-finite)
    assert detect_landed(d, 2.2, on_ground=True, velocity_mps=(math.nan,) * 3, thrust_fraction_of_hover=1.0).landed


def test_non_finite_inputs_are_not_a_landing_candidate():
    d = LandDetectorState(landed=False)
    for t in (0.0, 1.0, 5.0):
        d = detect_landed(d, t, on_ground=False, velocity_mps=(math.nan, 0.0, 0.0), thrust_fraction_of_hover=0.0)
        assert not d.landed and d.candidate_since_s is None
        d = detect_landed(d, t, on_ground=False, velocity_mps=(0.0, 0.0, 0.0), thrust_fraction_of_hover=math.nan)
        assert not d.landed and d.candidate_since_s is None


def test_settings_change_the_thresholds():
    settings = LandDetectorSettings(max_speed_mps=0.05, trigger_time_s=0.5)
    d = LandDetectorState(landed=False)
    d = detect_landed(d, 0.0, on_ground=False, velocity_mps=(0.1, 0.0, 0.0), thrust_fraction_of_hover=0.0,
                      settings=settings)
    assert d.candidate_since_s is None  # 0.1 m/s is too fast for these settings
    d = detect_landed(d, 0.0, on_ground=False, velocity_mps=(0.0, 0.0, 0.0), thrust_fraction_of_hover=0.0,
                      settings=settings)
    d = detect_landed(d, 0.5, on_ground=False, velocity_mps=(0.0, 0.0, 0.0), thrust_fraction_of_hover=0.0,
                      settings=settings)
    assert d.landed
