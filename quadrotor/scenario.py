"""The paper's scenario (section 5), written once: the mission, and the two cases it is flown in.

Every user takes it from here: the vehicle (``python -m sim --disturbance case-ii``, ``--start
paper``), the autopilot (``python -m fcu --fly paper``), the launcher and the pytest fixture
(``disturbance="case-ii"``), the in-process studies (compare, tune, Monte Carlo, bench) and the
ground-station tools (``paper-mission``, the demo). ``scenario_named`` is the one reading of a
case's name, so "case-ii" means the same thing everywhere.

- :data:`PAPER_MISSION`: waypoints r1..r9, their yaws, the 25 s, and the start r1 + (2, 2, 0)
  (docs/paper.md "Mission").
- :data:`CASE_I`: no disturbance, exact model.
- :data:`CASE_II`: Eq. 30 with |A| = 3 [m/s^2 on the position states, rad/s^2 on the attitude
  states] along (1, 1, 1)/sqrt(3), w = 1 rad/s, phase 0, AND the true mass and inertia 10 % above
  what the controllers assume. The paper says "disturbance and/or parameter uncertainties"; the
  project reads it as both (docs/paper.md "Mission").

The planned reference through the mission is the autopilot's business
(``fcu.core.trajectory.paper_trajectory``): this module is plain data that the vehicle may import
without the autopilot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadrotor.disturbance import (
    DEFAULT_FREQUENCY_RAD_S,
    EXACT_MODEL,
    NO_DISTURBANCE,
    Disturbance,
    Uncertainty,
    uniform_disturbance,
)
from quadrotor.vec import Vec3, add


@dataclass(frozen=True)
class PaperMission:
    """Waypoints and yaws flown in ``duration_s``, from a start off the first waypoint (world ENU, m)."""

    waypoints_m: tuple[Vec3, ...]
    yaws_deg: tuple[float, ...]  # at each waypoint, counter-clockwise from east (ENU)
    duration_s: float
    start_offset_m: Vec3  # the vehicle starts at rest, level, yaw 0, at waypoints_m[0] + this
    path_length_m: float  # as quoted by the paper (sum of straight segment lengths)

    @property
    def home_m(self) -> Vec3:
        """r1: where the mission starts and ends (its take-off and landing point)."""
        return self.waypoints_m[0]

    @property
    def start_position_m(self) -> Vec3:
        return add(self.home_m, self.start_offset_m)

    @property
    def yaws_rad(self) -> tuple[float, ...]:
        return tuple(math.radians(y) for y in self.yaws_deg)


_R1 = Vec3(-5.0, 0.0, 0.0)
_R4 = Vec3(15.0, 20.0, 30.0)

PAPER_MISSION = PaperMission(
    # r1..r9; r8 = r4 and r9 = r1 as in the text.
    waypoints_m=(_R1, Vec3(10.0, -5.0, 15.0), Vec3(25.0, 15.0, 20.0), _R4, Vec3(5.0, 5.0, 30.0),
                 Vec3(15.0, -5.0, 30.0), Vec3(25.0, 5.0, 30.0), _R4, _R1),
    yaws_deg=(0.0, 30.0, 60.0, 90.0, 90.0, 90.0, 90.0, 90.0, 180.0),
    duration_s=25.0,
    # |e0| = 2 sqrt(2) = 2.83 m, the paper's initial error.
    start_offset_m=Vec3(2.0, 2.0, 0.0),
    path_length_m=167.9,
)

CASE_II_AMPLITUDE = 3.0  # |A| of Eq. 30: "|Delta(t)| <= 3" [m/s^2 on position, rad/s^2 on attitude]
CASE_II_FREQUENCY_RAD_S = DEFAULT_FREQUENCY_RAD_S  # w of Eq. 30 (not in the paper)
CASE_II_PHASE_RAD = 0.0  # Eq. 30 has none
CASE_II_PARAMETER_ERROR = 0.1  # the true mass and inertia are (1 + this) times the controllers' model


@dataclass(frozen=True)
class Scenario:
    """What is flown and what the world does to the vehicle meanwhile."""

    name: str  # as the command lines spell it: "case-i", "case-ii"
    title: str  # as the paper writes it: "Case (i)"
    mission: PaperMission
    disturbance: Disturbance  # Eq. 30
    uncertainty: Uncertainty  # the true vehicle against the nominal one

    @property
    def key(self) -> str:
        """The name as an identifier (JSON keys, file names): "case_ii"."""
        return self.name.replace("-", "_")

    @property
    def disturbed(self) -> bool:
        return not self.disturbance.is_zero or self.uncertainty != EXACT_MODEL


CASE_I = Scenario("case-i", "Case (i)", PAPER_MISSION, NO_DISTURBANCE, EXACT_MODEL)
CASE_II = Scenario(
    "case-ii", "Case (ii)", PAPER_MISSION,
    uniform_disturbance(CASE_II_AMPLITUDE, CASE_II_FREQUENCY_RAD_S, CASE_II_PHASE_RAD),
    Uncertainty(mass_factor=1.0 + CASE_II_PARAMETER_ERROR, inertia_factor=1.0 + CASE_II_PARAMETER_ERROR),
)
CASES: tuple[Scenario, ...] = (CASE_I, CASE_II)

# "none" is the command lines' word for case (i): nothing done to the vehicle.
_BY_NAME = {"none": CASE_I, **{case.name: case for case in CASES}}
SCENARIO_NAMES: tuple[str, ...] = tuple(_BY_NAME)


def scenario_named(name: str) -> Scenario:
    """The scenario a command line or an option names ("none", "case-i", "case-ii")."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIO_NAMES)}") from None


def describe(scenario: Scenario) -> str:
    """One line saying what the world does in ``scenario`` (for reports)."""
    if not scenario.disturbed:
        return "no disturbance, exact model"
    parts = []
    d, u = scenario.disturbance, scenario.uncertainty
    if not d.is_zero:
        wt = "t" if d.frequency_rad_s == 1.0 else f"{d.frequency_rad_s:g} t"
        phase = f" + {d.phase_rad:g}" if d.phase_rad else ""
        a = d.linear_amplitude_m_s2
        diagonal = d.angular_amplitude_rad_s2 == a and a.x == a.y == a.z
        parts.append(f"Delta(t) = A sin({wt}{phase}), |A| = {math.hypot(*a):g}"
                     + (" along (1,1,1)/sqrt(3) on all states" if diagonal else ""))
    if u != EXACT_MODEL:
        if u.mass_factor == u.inertia_factor:
            parts.append(f"mass and inertia {100.0 * (u.mass_factor - 1.0):+.0f} %")
        else:
            parts.append(f"mass x{u.mass_factor:g}, inertia x{u.inertia_factor:g}")
    return ", ".join(parts)
