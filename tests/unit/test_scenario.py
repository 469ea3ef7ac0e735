"""Tests of quadrotor.scenario: the paper's mission and its two cases, and that every reader of a case's
name (the vehicle's command line, the launcher, the fixture, the in-process runner) gets the same case."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_tools.sitl.launcher import Emulator, EmulatorOptions
from gcs_tools.studies.closed_loop import flight_setup
from quadrotor.disturbance import EXACT_MODEL, Uncertainty, uniform_disturbance
from quadrotor.scenario import (
    CASE_I,
    CASE_II,
    PAPER_MISSION,
    SCENARIO_NAMES,
    describe,
    scenario_named,
)
from sim.__main__ import build_parser, vehicle_scenario


def sim_command_line_scenario(*argv: str):
    """What ``python -m sim ARGV`` flies: its parsed command line read as a scenario."""
    return vehicle_scenario(build_parser().parse_args(list(argv)))


# ----- the mission ------------------------------------------------------------------------------


def test_paper_mission_constants() -> None:
    # GIVEN the mission constants  THEN they match docs/paper.md "Mission"
    m = PAPER_MISSION
    assert len(m.waypoints_m) == 9
    assert m.waypoints_m[7] == m.waypoints_m[3]
    assert m.waypoints_m[8] == m.waypoints_m[0] == m.home_m == (-5.0, 0.0, 0.0)
    assert len(m.yaws_deg) == 9
    assert m.yaws_deg[0] == 0.0 and m.yaws_deg[-1] == 180.0
    assert m.yaws_rad[3] == pytest.approx(math.pi / 2)
    assert m.duration_s == 25.0
    assert m.start_position_m == (-3.0, 2.0, 0.0)
    offset = np.subtract(m.start_position_m, m.home_m)
    assert float(np.linalg.norm(offset)) == pytest.approx(2.83, abs=0.005)  # |e0| of section 5.1


def test_paper_path_length_is_167_9_m() -> None:
    # GIVEN the paper's waypoints  WHEN the straight segment lengths are summed
    points = np.array(PAPER_MISSION.waypoints_m)
    length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
    # THEN it is the 167.9 m of the text
    assert length == pytest.approx(PAPER_MISSION.path_length_m, abs=0.05)


# ----- the two cases ----------------------------------------------------------------------------


def test_case_i_does_nothing_to_the_vehicle() -> None:
    assert CASE_I.disturbance.is_zero and CASE_I.uncertainty == EXACT_MODEL
    assert not CASE_I.disturbed
    assert describe(CASE_I) == "no disturbance, exact model"


def test_case_ii_is_the_disturbance_and_the_parameter_error() -> None:
    # GIVEN case (ii)  THEN Eq. 30 has |A| = 3 along (1, 1, 1)/sqrt(3) on position and attitude, w = 1 rad/s, phase 0
    d = CASE_II.disturbance
    for amplitude in (d.linear_amplitude_m_s2, d.angular_amplitude_rad_s2):
        assert math.hypot(*amplitude) == pytest.approx(3.0)
        np.testing.assert_allclose(amplitude, [3.0 / math.sqrt(3.0)] * 3, rtol=1e-15)
    assert (d.frequency_rad_s, d.phase_rad) == (1.0, 0.0)
    # AND the true mass and inertia are 10 % above the controllers' model, both
    assert CASE_II.uncertainty == Uncertainty(mass_factor=1.1, inertia_factor=1.1)
    assert CASE_II.disturbed and CASE_II.mission is PAPER_MISSION
    assert describe(CASE_II) == ("Delta(t) = A sin(t), |A| = 3 along (1,1,1)/sqrt(3) on all states, "
                                 "mass and inertia +10 %")


def test_eq30_of_case_ii_peaks_at_a_quarter_period() -> None:
    # GIVEN case (ii) WHEN Eq. 30 is evaluated at w t = pi/2 and at t = 0 THEN |Delta| = |A| and 0
    d = CASE_II.disturbance
    assert math.hypot(*d.linear(math.pi / 2)) == pytest.approx(3.0)
    assert math.hypot(*d.angular(math.pi / 2)) == pytest.approx(3.0)
    assert d.accelerations(0.0) == (0.0,) * 6


@pytest.mark.parametrize(("name", "case"), [("none", CASE_I), ("case-i", CASE_I), ("case-ii", CASE_II)])
def test_scenario_named_reads_each_name(name, case) -> None:
    assert scenario_named(name) is case
    assert name in SCENARIO_NAMES


def test_an_unknown_scenario_name_is_refused_with_the_known_ones() -> None:
    with pytest.raises(ValueError, match="unknown scenario 'case-iii'; known: none, case-i, case-ii"):
        scenario_named("case-iii")


# ----- every reader of a case's name gets the same case ------------------------------------------


@pytest.mark.parametrize("case", [CASE_I, CASE_II], ids=lambda c: c.name)
def test_the_vehicle_started_with_a_case_flies_that_whole_case(case) -> None:
    # GIVEN the vehicle's command line naming the case and nothing else
    flown = sim_command_line_scenario("--disturbance", case.name)
    # THEN it applies the case's disturbance AND its parameter error (case (ii) once lacked the latter)
    assert flown.disturbance == case.disturbance
    assert flown.uncertainty == case.uncertainty


def test_the_launcher_and_the_fixture_give_the_vehicle_the_same_case_as_the_in_process_runner() -> None:
    # GIVEN the emulator options the sitl command, the demo and the pytest fixture build for case (ii)
    emulator = Emulator(EmulatorOptions(lockstep=True, disturbance="case-ii"))
    # WHEN the vehicle's command line is read as the vehicle reads it
    argv = emulator.command("sim", 0)[3:]  # past: python -m sim
    flown = vehicle_scenario(build_parser().parse_args(argv))
    # THEN it is the in-process runner's case (ii), disturbance and uncertainty both
    in_process = flight_setup(CASE_II)
    assert (flown.disturbance, flown.uncertainty) == (in_process.disturbance, in_process.uncertainty) \
        == (CASE_II.disturbance, CASE_II.uncertainty)
    assert in_process.start.position_m == PAPER_MISSION.start_position_m


def test_an_unknown_case_is_refused_before_any_process_starts() -> None:
    with pytest.raises(ValueError, match="unknown scenario 'wind'"):
        EmulatorOptions(disturbance="wind")


def test_command_line_values_change_only_what_they_name() -> None:
    # GIVEN case (ii) with another |A| WHEN read THEN direction, frequency and the parameter error stay the case's
    flown = sim_command_line_scenario("--disturbance", "case-ii", "--amplitude", "2")
    assert flown.disturbance == uniform_disturbance(2.0, CASE_II.disturbance.frequency_rad_s)
    assert flown.uncertainty == CASE_II.uncertainty
    # AND a heavier vehicle without a disturbance is case (i) with that mass only
    heavy = sim_command_line_scenario("--mass-factor", "1.2")
    assert heavy.disturbance.is_zero and heavy.uncertainty == Uncertainty(1.2, 1.0)


@pytest.mark.parametrize("argv", [["--amplitude", "-1"], ["--frequency", "nan"], ["--mass-factor", "0"],
                                  ["--inertia-factor", "x"], ["--disturbance", "case-iii"]])
def test_the_vehicle_refuses_a_bad_case_value(argv, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        build_parser().parse_args(argv)
    assert exit_.value.code == 2
    assert argv[0] in capsys.readouterr().err
