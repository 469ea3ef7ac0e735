"""Unit tests of the pure geofence (fcu.core.geofence): areas, limits from home, the feasibility check."""

from __future__ import annotations

import pytest

from fcu.core.geofence import (
    Breach,
    BreachKind,
    FenceCircle,
    FencePolygon,
    Geofence,
    first_mission_breach,
    nearest_point,
)

HOME = (0.0, 0.0, 0.0)
SQUARE = ((-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0))  # 20 m around the origin
# A concave "L": the notch (5..10, 5..10) is outside.
ELL = ((0.0, 0.0), (10.0, 0.0), (10.0, 5.0), (5.0, 5.0), (5.0, 10.0), (0.0, 10.0))


@pytest.mark.parametrize(("point", "inside"), [
    ((0.0, 0.0), True), ((9.9, 9.9), True), ((10.1, 0.0), False), ((0.0, -10.1), False), ((-30.0, 0.0), False),
])
def test_square_polygon(point, inside):
    assert FencePolygon(SQUARE).contains(*point) is inside


@pytest.mark.parametrize(("point", "inside"), [((2.0, 2.0), True), ((7.0, 2.0), True), ((2.0, 7.0), True),
                                               ((7.0, 7.0), False), ((11.0, 1.0), False)])
def test_concave_polygon(point, inside):
    assert FencePolygon(ELL).contains(*point) is inside


def test_polygon_and_circle_refuse_what_is_no_area():
    with pytest.raises(ValueError, match="at least 3 vertices"):
        FencePolygon(((0.0, 0.0), (1.0, 0.0)))
    with pytest.raises(ValueError, match="finite"):
        FencePolygon(((0.0, 0.0), (1.0, float("nan")), (1.0, 1.0)))
    with pytest.raises(ValueError, match="radius"):
        FenceCircle((0.0, 0.0), 0.0)


def test_inside_one_inclusion_and_outside_every_exclusion_as_px4():
    # GIVEN two inclusion areas (a square and a circle east of it) and an exclusion circle inside the square
    fence = Geofence((FencePolygon(SQUARE), FenceCircle((40.0, 0.0), 5.0), FenceCircle((5.0, 5.0), 2.0, inclusion=False)))
    # THEN inside either inclusion area is inside; inside the exclusion, or in neither inclusion, is a breach
    assert fence.breach((0.0, 0.0, 3.0), HOME) is None
    assert fence.breach((41.0, 1.0, 3.0), HOME) is None
    assert fence.breach((5.5, 5.5, 3.0), HOME) == Breach(BreachKind.INSIDE_EXCLUSION, 2)
    assert fence.breach((25.0, 0.0, 3.0), HOME) == Breach(BreachKind.OUTSIDE_INCLUSION)


def test_only_exclusions_allow_everything_else():
    fence = Geofence((FencePolygon(SQUARE, inclusion=False),))
    assert fence.breach((50.0, 0.0, 3.0), HOME) is None
    assert fence.breach((0.0, 0.0, 3.0), HOME).kind is BreachKind.INSIDE_EXCLUSION


def test_distance_limits_from_home_zero_disables():
    # GIVEN GF_MAX_HOR_DIST 30 m and GF_MAX_VER_DIST 10 m with home at (5, 5, 2)
    home = (5.0, 5.0, 2.0)
    fence = Geofence(max_horizontal_distance_m=30.0, max_vertical_distance_m=10.0)
    assert fence.enabled
    assert fence.breach((34.0, 5.0, 11.9), home) is None
    assert fence.breach((35.1, 5.0, 3.0), home).kind is BreachKind.MAX_HORIZONTAL_DISTANCE
    assert fence.breach((5.0, 5.0, 12.1), home).kind is BreachKind.MAX_VERTICAL_DISTANCE
    # AND 0 disables them (PX4): nothing to check
    assert not Geofence().enabled and Geofence().breach((1e4, 1e4, 1e4), home) is None


def test_mission_feasibility_names_the_first_point_outside():
    fence = Geofence((FencePolygon(SQUARE),))
    points = ((0, (0.0, 0.0, 5.0)), (2, (5.0, 5.0, 5.0)), (3, (15.0, 0.0, 5.0)), (4, (30.0, 0.0, 5.0)))
    assert first_mission_breach(points, fence, HOME) == (3, Breach(BreachKind.OUTSIDE_INCLUSION))
    assert first_mission_breach(points[:2], fence, HOME) is None
    assert first_mission_breach(points, Geofence(), HOME) is None


def test_nearest_point_is_horizontal():
    points = ((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (0.0, 4.0, 0.0))
    assert nearest_point((1.0, 3.0, 50.0), points) == (0.0, 4.0, 0.0)
    assert nearest_point((9.0, 0.0, 0.0), points) == (10.0, 0.0, 0.0)
    assert nearest_point((0.0, 0.0, 0.0), ()) is None
