"""The paper's mission (section 5; docs/paper.md "Mission"): waypoints, yaws, duration, start point."""

from __future__ import annotations

import math

from fcu.core.trajectory import MinimumSnapTrajectory, TimeAllocation, plan_minimum_snap

_R1 = (-5.0, 0.0, 0.0)
_R4 = (15.0, 20.0, 30.0)

# r1..r9, m, world ENU; r8 = r4 and r9 = r1 as in the text.
WAYPOINTS_M: tuple[tuple[float, float, float], ...] = (
    _R1,
    (10.0, -5.0, 15.0),
    (25.0, 15.0, 20.0),
    _R4,
    (5.0, 5.0, 30.0),
    (15.0, -5.0, 30.0),
    (25.0, 5.0, 30.0),
    _R4,
    _R1,
)
# Yaw at each waypoint, deg (counter-clockwise from east, ENU).
YAWS_DEG: tuple[float, ...] = (0.0, 30.0, 60.0, 90.0, 90.0, 90.0, 90.0, 90.0, 180.0)
DURATION_S = 25.0
# The vehicle starts at r1 + offset, at rest, level, yaw 0: |e0| = 2 sqrt(2) = 2.83 m.
START_OFFSET_M = (2.0, 2.0, 0.0)
START_POSITION_M = tuple(r + d for r, d in zip(_R1, START_OFFSET_M, strict=True))
# Path length quoted in the paper, m (sum of straight segment lengths).
PATH_LENGTH_M = 167.9


def paper_trajectory(
    allocation: TimeAllocation | str = TimeAllocation.SNAP_OPTIMAL, duration_s: float = DURATION_S,
) -> MinimumSnapTrajectory:
    """The paper's minimum-snap reference over ``duration_s`` (the paper's 25 s) with the given time allocation."""
    return plan_minimum_snap(WAYPOINTS_M, [math.radians(y) for y in YAWS_DEG], duration_s, allocation)
