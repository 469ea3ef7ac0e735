"""Tests of the mission path planner (fcu.core.mission.plan_path / MissionPath)."""

from __future__ import annotations

import dataclasses
import math
import time
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcu.core.mission import LegKind, MissionLeg, MissionPath, PathSettings, plan_path
from fcu.core.trajectory import TimeAllocation, paper_trajectory, plan_minimum_snap
from quadrotor.scenario import PAPER_MISSION

ORIGIN = (0.0, 0.0, 0.0)
WP = LegKind.WAYPOINT
EPS_S = 1e-7


def wp(seq: int, position: tuple[float, float, float], **kw) -> MissionLeg:
    return MissionLeg(seq, WP, position, **kw)


def paper_legs() -> list[MissionLeg]:
    return [
        wp(i, p, yaw_rad=math.radians(y))
        for i, (p, y) in enumerate(zip(PAPER_MISSION.waypoints_m, PAPER_MISSION.yaws_deg, strict=True))
    ]


@cache
def paper_path(allocation: TimeAllocation = TimeAllocation.SNAP_OPTIMAL) -> MissionPath:
    return plan_path(paper_legs(), PAPER_MISSION.waypoints_m[0], 0.0, ORIGIN,
                     PathSettings(total_duration_s=PAPER_MISSION.duration_s, allocation=allocation))


def as_array(sample) -> np.ndarray:
    return np.concatenate([np.ravel(v) for v in sample])


def sample_times(path: MissionPath, n: int = 2001) -> np.ndarray:
    return np.linspace(0.0, path.duration_s, n)


def peak_horizontal_speed(path: MissionPath) -> float:
    return max(math.hypot(*path.sample(t).velocity[:2]) for t in sample_times(path))


# ---- the paper's mission ----------------------------------------------------------------------------


@pytest.mark.parametrize("allocation", list(TimeAllocation))
def test_paper_mission_equals_paper_trajectory(allocation):
    # GIVEN r1..r9 as waypoints, started at rest at r1 with yaw 0, MIS_DURATION = 25 s
    path = paper_path(allocation)
    reference = paper_trajectory(allocation)
    # THEN the path is the paper's minimum-snap reference: same samples, same pass times
    assert path.duration_s == reference.duration_s
    for t in [*np.linspace(-1.0, 26.0, 541), 0.0, PAPER_MISSION.duration_s]:
        assert np.max(np.abs(as_array(path.sample(t)) - as_array(reference.sample(t)))) <= 1e-9, t
        assert path.position_at(t) == pytest.approx(reference.position_at(t), abs=1e-9)
    assert [p.time_s for p in path.passes] == pytest.approx(reference.waypoint_times_s, abs=1e-9)
    assert [p.seq for p in path.passes] == list(range(9))
    assert path.end_kind is None
    assert path.end_position_m == pytest.approx(PAPER_MISSION.waypoints_m[-1])
    assert path.end_yaw_rad == pytest.approx(math.pi)


def test_coincident_first_point_adds_no_time():
    # GIVEN the speed-based paper mission with and without its first waypoint (the start point)
    start = PAPER_MISSION.waypoints_m[0]
    with_first = plan_path(paper_legs(), start, 0.0, ORIGIN)
    without = plan_path(paper_legs()[1:], start, 0.0, ORIGIN)
    # THEN the first leg is passed at t = 0 and the paths are the same
    assert with_first.passes[0].time_s == 0.0
    assert with_first.duration_s == without.duration_s
    for t in sample_times(with_first, 301):
        assert as_array(with_first.sample(t)) == pytest.approx(as_array(without.sample(t)), abs=1e-12)


def test_speed_based_paper_mission_stays_near_its_polyline():
    # GIVEN the paper's mission at 5 m/s cruise, 1.5 m/s climb (the long return is climb-limited)
    path = plan_path(paper_legs(), PAPER_MISSION.waypoints_m[0], 0.0, ORIGIN)
    # THEN the reference stays within 6 m of the straight segments (minimum snap rounds corners;
    # uncapped neighbouring segment times threw it 71 m off) and under the cruise speed
    points = np.array(PAPER_MISSION.waypoints_m)
    positions = np.array([path.position_at(t) for t in sample_times(path, 4001)])
    distance = np.full(len(positions), np.inf)
    for a, b in zip(points[:-1], points[1:]):
        d = b - a
        u = np.clip((positions - a) @ d / (d @ d), 0.0, 1.0)
        distance = np.minimum(distance, np.linalg.norm(positions - (a + u[:, None] * d), axis=1))
    assert distance.max() < 6.0
    assert peak_horizontal_speed(path) < PathSettings().cruise_m_s


# ---- holds, takeoff, land, return ------------------------------------------------------------------


def test_hold_is_at_rest_for_its_duration():
    # GIVEN A, B with a 3 s hold, C
    legs = [wp(0, (10.0, 0.0, 5.0)), wp(1, (20.0, 10.0, 5.0), hold_s=3.0), wp(2, (0.0, 20.0, 8.0))]
    path = plan_path(legs, (0.0, 0.0, 5.0), 0.0, ORIGIN)
    arrive = path.passes[1].time_s
    # THEN from its pass time for 3 s the reference is at B with every derivative zero
    for t in np.linspace(arrive, arrive + 3.0, 31):
        s = path.sample(t)
        assert s.position == pytest.approx((20.0, 10.0, 5.0), abs=1e-9)
        for v in (s.velocity, s.acceleration, s.jerk):
            assert v == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
        assert s.yaw_rate_rad_s == pytest.approx(0.0, abs=1e-9)
    # AND then it moves on to C
    assert math.dist(path.sample(arrive + 3.5).position, (20.0, 10.0, 5.0)) > 1e-3
    assert path.passes[2].time_s > arrive + 3.0


def test_total_duration_excludes_holds():
    # GIVEN MIS_DURATION = 20 s and holds of 2 s and 5 s
    legs = [wp(0, (10.0, 0.0, 5.0), hold_s=2.0), wp(1, (20.0, 10.0, 5.0), hold_s=5.0), wp(2, (0.0, 20.0, 8.0))]
    path = plan_path(legs, (0.0, 0.0, 5.0), 0.0, ORIGIN, PathSettings(total_duration_s=20.0))
    # THEN the path takes 20 s plus the holds
    assert path.duration_s == pytest.approx(27.0, abs=1e-9)
    assert path.passes[-1].time_s == pytest.approx(27.0, abs=1e-9)


def test_takeoff_climbs_straight_up():
    # GIVEN on the ground at (1, 2, 0), a TAKEOFF to 10 m above home (home at z = 0.5) without a position
    takeoff = MissionLeg(0, LegKind.TAKEOFF, (0.0, 0.0, 10.0), alt_above_home=True, alt_only=True)
    path = plan_path([takeoff, wp(1, (30.0, 2.0, 10.5))], (1.0, 2.0, 0.0), 0.0, (0.0, 0.0, 0.5))
    climb_top = path.passes[0]
    # THEN until the top the reference stays above the start, and it stops there
    assert climb_top.position_m == pytest.approx((1.0, 2.0, 10.5))
    for t in np.linspace(0.0, climb_top.time_s, 101):
        assert path.position_at(t)[:2] == pytest.approx((1.0, 2.0), abs=1e-9)
    assert path.sample(climb_top.time_s).velocity == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    # AND the climb takes |dz| / vertical speed x 1.5 x 1.5 (from and to rest)
    assert climb_top.time_s == pytest.approx(10.5 / 1.5 * 2.25)


def test_takeoff_with_a_position_climbs_then_goes_there():
    # GIVEN a TAKEOFF item with a horizontal position (PX4: climb in place, then fly to it)
    takeoff = MissionLeg(0, LegKind.TAKEOFF, (20.0, 0.0, 10.0))
    path = plan_path([takeoff], ORIGIN, 0.0, ORIGIN)
    # THEN the leg is passed at the point, after a vertical climb
    assert path.passes[0].position_m == pytest.approx((20.0, 0.0, 10.0))
    assert path.end_position_m == pytest.approx((20.0, 0.0, 10.0))
    times = sample_times(path)
    positions = np.array([path.position_at(t) for t in times])
    climbing = positions[:, 2] < 10.0 - 1e-6
    assert np.all(np.abs(positions[climbing, :2]) < 1e-9)
    assert climbing.any() and not climbing.all()


@pytest.mark.parametrize("land_position", [(30.0, 5.0, 0.0), None])
def test_land_cuts_the_path_above_the_landing_point(land_position):
    # GIVEN A at 12 m, then LAND (at a point / in place), then a waypoint that must not be flown
    legs = [wp(0, (10.0, 0.0, 12.0)), MissionLeg(1, LegKind.LAND, land_position), wp(2, (99.0, 99.0, 9.0))]
    path = plan_path(legs, (0.0, 0.0, 12.0), 0.0, ORIGIN)
    above = (30.0, 5.0, 12.0) if land_position else (10.0, 0.0, 12.0)
    # THEN the path ends at rest above the landing point at A's altitude; LAND is the last pass
    assert path.end_kind is LegKind.LAND
    assert path.end_position_m == pytest.approx(above)
    assert [p.seq for p in path.passes] == [0, 1]
    assert path.passes[-1].position_m == pytest.approx(above)
    assert path.passes[-1].time_s == pytest.approx(path.duration_s)
    assert path.sample(path.duration_s + 10.0).position == pytest.approx(above)
    if land_position is None:  # landing in place adds no segment
        assert path.passes[1].time_s == path.passes[0].time_s


def test_return_cuts_the_path_at_the_point_before_it():
    # GIVEN A, B, RETURN, C
    legs = [wp(0, (10.0, 0.0, 5.0)), wp(1, (20.0, 10.0, 6.0)), MissionLeg(2, LegKind.RETURN, None),
            wp(3, (99.0, 0.0, 5.0))]
    path = plan_path(legs, (0.0, 0.0, 5.0), 0.0, ORIGIN)
    # THEN it ends at B (the RTL mode takes over from there) and C is not flown
    assert path.end_kind is LegKind.RETURN
    assert path.end_position_m == pytest.approx((20.0, 10.0, 6.0))
    assert [(p.seq, p.kind) for p in path.passes] == [(0, WP), (1, WP), (2, LegKind.RETURN)]
    assert path.passes[2].time_s == path.passes[1].time_s == path.duration_s


# ---- timing and yaw ---------------------------------------------------------------------------------


def test_long_straight_leg_respects_cruise():
    # GIVEN a 200 m straight leg at the default 5 m/s cruise
    path = plan_path([wp(0, (200.0, 0.0, 0.0))], ORIGIN, 0.0, ORIGIN)
    # THEN one rest-to-rest segment of 200 / 5 x 1.5 x 1.5 s peaks at 35/16 / 2.25 = 0.97 x cruise
    assert path.duration_s == pytest.approx(90.0)
    assert 0.9 * 5.0 < peak_horizontal_speed(path) < 1.0 * 5.0


def test_straight_line_of_waypoints_respects_cruise_roughly():
    # GIVEN four 50 m segments along a line
    legs = [wp(i, (50.0 * (i + 1), 0.0, 0.0)) for i in range(4)]
    path = plan_path(legs, ORIGIN, 0.0, ORIGIN)
    # THEN it flies through them without stopping, peaking at 1.33 x cruise (the x 1.5 end segments)
    assert 0.8 * 5.0 < peak_horizontal_speed(path) < 1.5 * 5.0
    assert all(math.hypot(*path.sample(p.time_s).velocity[:2]) > 1.0 for p in path.passes[:-1])


def test_leg_cruise_overrides_the_default():
    # GIVEN a DO_CHANGE_SPEED to 2 m/s before a 200 m leg
    path = plan_path([wp(0, (200.0, 0.0, 0.0), cruise_m_s=2.0)], ORIGIN, 0.0, ORIGIN)
    # THEN the leg takes 2.5 times longer than at 5 m/s
    assert path.duration_s == pytest.approx(200.0 / 2.0 * 2.25)
    assert peak_horizontal_speed(path) < 2.0


def test_yaw_none_keeps_the_yaw():
    # GIVEN a start yaw of 1 rad and waypoints without yaw
    legs = [wp(0, (10.0, 0.0, 5.0)), wp(1, (20.0, 10.0, 5.0), hold_s=1.0), wp(2, (0.0, 20.0, 8.0))]
    path = plan_path(legs, (0.0, 0.0, 5.0), 1.0, ORIGIN)
    # THEN the yaw reference is 1 rad throughout
    for t in sample_times(path, 301):
        s = path.sample(t)
        assert s.yaw_rad == pytest.approx(1.0, abs=1e-9)
        assert s.yaw_rate_rad_s == pytest.approx(0.0, abs=1e-9)
    assert path.end_yaw_rad == pytest.approx(1.0)


def test_yaw_turns_the_short_way_across_pieces():
    # GIVEN yaws 170 deg, -170 deg (hold between), 170 deg: 20 deg apart the short way
    legs = [wp(0, (10.0, 0.0, 5.0), yaw_rad=math.radians(170.0), hold_s=1.0),
            wp(1, (20.0, 0.0, 5.0), yaw_rad=math.radians(-170.0), hold_s=1.0),
            wp(2, (30.0, 0.0, 5.0), yaw_rad=math.radians(170.0))]
    path = plan_path(legs, (0.0, 0.0, 5.0), math.radians(170.0), ORIGIN)
    # THEN the unwrapped yaw goes 170 -> 190 -> 170 deg, continuously
    yaws = np.degrees([path.sample(t).yaw_rad for t in sample_times(path)])
    assert yaws.min() == pytest.approx(170.0, abs=1e-6)
    assert yaws.max() == pytest.approx(190.0, abs=1e-6)
    assert path.end_yaw_rad == pytest.approx(math.radians(170.0))


def test_acceptance_radius_resolution():
    # GIVEN one leg with its own acceptance radius and one without
    legs = [wp(0, (10.0, 0.0, 0.0), acceptance_radius_m=0.5), wp(1, (20.0, 0.0, 0.0))]
    path = plan_path(legs, ORIGIN, 0.0, ORIGIN, PathSettings(acceptance_radius_m=3.0))
    # THEN the leg's wins, else NAV_ACC_RAD
    assert [p.acceptance_radius_m for p in path.passes] == [0.5, 3.0]


def test_alt_above_home_waypoint():
    # GIVEN home at z = 7 and a waypoint 10 m above home
    path = plan_path([wp(0, (5.0, 5.0, 10.0), alt_above_home=True)], (0.0, 0.0, 7.0), 0.0, (0.0, 0.0, 7.0))
    # THEN the point is at z = 17
    assert path.passes[0].position_m == pytest.approx((5.0, 5.0, 17.0))


def test_before_start_and_after_end_at_rest():
    legs = [wp(0, (10.0, 0.0, 5.0))]
    path = plan_path(legs, (0.0, 0.0, 5.0), 0.5, ORIGIN)
    before, after = path.sample(-3.0), path.sample(path.duration_s + 3.0)
    assert before.position == (0.0, 0.0, 5.0) and before.yaw_rad == 0.5
    assert after.position == pytest.approx((10.0, 0.0, 5.0))
    assert before.velocity == after.velocity == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        path.sample(math.nan)


def test_single_leg_at_the_start_is_a_zero_length_path():
    path = plan_path([wp(0, (1.0, 2.0, 3.0))], (1.0, 2.0, 3.0), 0.0, ORIGIN, PathSettings(total_duration_s=10.0))
    assert path.duration_s == 0.0
    assert path.passes[0].time_s == 0.0
    assert path.sample(0.0).position == (1.0, 2.0, 3.0)


# ---- continuity (property) --------------------------------------------------------------------------

_coordinate = st.floats(-50.0, 50.0, allow_nan=False)
_legs = st.lists(
    st.tuples(
        st.tuples(_coordinate, _coordinate, st.floats(0.0, 30.0)),
        st.one_of(st.none(), st.floats(-math.pi, math.pi)),
        st.sampled_from([0.0, 0.0, 1.5]),
        st.sampled_from([WP, WP, WP, LegKind.TAKEOFF]),
    ),
    min_size=1,
    max_size=6,
)


@settings(max_examples=40, deadline=None)
@given(_legs, st.floats(-math.pi, math.pi))
def test_reference_is_continuous(raw_legs, start_yaw):
    # GIVEN random waypoints, takeoffs, holds and yaws
    legs = [MissionLeg(i, kind, p, yaw_rad=yaw, hold_s=hold) for i, (p, yaw, hold, kind) in enumerate(raw_legs)]
    path = plan_path(legs, ORIGIN, start_yaw, ORIGIN)
    # THEN position, velocity and yaw are continuous at every pass and at the end of every hold,
    # and the path passes each leg at its time
    boundaries = [p.time_s for p in path.passes] + [p.time_s + leg.hold_s for p, leg in zip(path.passes, legs)]
    for t in boundaries:
        if not 0.0 < t < path.duration_s:
            continue
        a, b = path.sample(t - EPS_S), path.sample(t + EPS_S)
        assert a.position == pytest.approx(b.position, abs=1e-5)
        assert a.velocity == pytest.approx(b.velocity, abs=1e-4)
        assert a.yaw_rad == pytest.approx(b.yaw_rad, abs=1e-5)
    for p in path.passes:  # a leg within 1 cm of the point before it adds no segment
        assert math.dist(path.position_at(p.time_s), p.position_m) <= 0.01 + 1e-6
    times = [p.time_s for p in path.passes]
    assert times == sorted(times)


# ---- bad input ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("legs", "start", "match"),
    [
        ([], ORIGIN, "at least one leg"),
        ([wp(0, (1.0, 0.0, 0.0))], (math.nan, 0.0, 0.0), "start_position_m"),
        ([wp(0, (1.0, math.inf, 0.0))], ORIGIN, "leg 0"),
        ([MissionLeg(3, WP, None)], ORIGIN, "leg 3 .* needs a position"),
        ([wp(0, (1.0, 0.0, 0.0), hold_s=-1.0)], ORIGIN, "hold_s"),
        ([wp(0, (1.0, 0.0, 0.0), yaw_rad=math.nan)], ORIGIN, "yaw_rad"),
        ([wp(0, (1.0, 0.0, 0.0), cruise_m_s=0.0)], ORIGIN, "cruise_m_s"),
    ],
)
def test_bad_input_raises(legs, start, match):
    with pytest.raises(ValueError, match=match):
        plan_path(legs, start, 0.0, ORIGIN)


@pytest.mark.parametrize("kw", [{"cruise_m_s": 0.0}, {"total_duration_s": -1.0}, {"yaw_rate_rad_s": math.inf},
                                {"allocation": "fastest"}])
def test_bad_settings_raise(kw):
    with pytest.raises(ValueError):
        PathSettings(**kw)


def test_sampling_is_cheap():
    # GIVEN the paper's path WHEN sampled 2000 times THEN well under the 10 ms of a 100 Hz tick each
    path = paper_path()
    t0 = time.perf_counter()
    for t in np.linspace(0.0, path.duration_s, 2000):
        path.sample(float(t))
    assert (time.perf_counter() - t0) / 2000 < 1e-3


# ---- the bound on the snap-optimal split, and a path pickled (a planner process makes it) -------------------


def lawnmower(count: int) -> list[MissionLeg]:
    return [wp(k, (8.0 * (k % 10 if (k // 10) % 2 == 0 else 9 - k % 10), 8.0 * (k // 10), 3.0)) for k in range(count)]


def test_a_piece_of_up_to_the_bound_is_snap_optimal_and_a_longer_one_speed_based_scaled_and_said(monkeypatch):
    import fcu.core.mission as mission

    monkeypatch.setattr(mission, "SNAP_OPTIMAL_MAX_SEGMENTS", 4)  # the rule at a small bound: fast to plan
    # GIVEN MIS_DURATION > 0 and one piece of exactly the bound's segments (the start and 4 legs)
    settings = PathSettings(total_duration_s=12.0)
    legs = lawnmower(4)
    at_bound = plan_path(legs, ORIGIN, 0.0, ORIGIN, settings)
    # THEN it is the snap-optimal split of its points, and nothing is said
    assert at_bound.notes == ()
    points = [ORIGIN] + [leg.position_m for leg in legs]
    optimal = plan_minimum_snap(points, [0.0] * len(points), 12.0, TimeAllocation.SNAP_OPTIMAL)
    assert [p.time_s for p in at_bound.passes] == list(optimal.waypoint_times_s[1:])
    # WHEN the piece has one segment more
    longer = plan_path(lawnmower(5), ORIGIN, 0.0, ORIGIN, settings)
    # THEN its times are the speed-based ones (MIS_DURATION 0) scaled to the duration, and the path says so
    assert len(longer.notes) == 1 and "5 segments > 4" in longer.notes[0] and "speed-based" in longer.notes[0]
    assert longer.duration_s == pytest.approx(12.0, abs=1e-9)
    speed_based = plan_path(lawnmower(5), ORIGIN, 0.0, ORIGIN)
    scale = 12.0 / speed_based.duration_s
    assert [p.time_s for p in longer.passes] == pytest.approx([p.time_s * scale for p in speed_based.passes],
                                                              abs=1e-9)


def test_holds_split_a_long_mission_into_pieces_each_within_the_bound(monkeypatch):
    import fcu.core.mission as mission

    monkeypatch.setattr(mission, "SNAP_OPTIMAL_MAX_SEGMENTS", 4)
    # GIVEN 10 legs with a hold after every 4th: pieces of 4, 4 and 2 segments
    legs = [dataclasses.replace(leg, hold_s=1.0) if (leg.seq + 1) % 4 == 0 else leg for leg in lawnmower(10)]
    path = plan_path(legs, ORIGIN, 0.0, ORIGIN, PathSettings(total_duration_s=20.0))
    # THEN no piece is over the bound: nothing said, the moving time is MIS_DURATION (holds excluded)
    assert path.notes == ()
    assert path.duration_s == pytest.approx(20.0 + 2.0, abs=1e-9)


def test_the_paper_s_mission_is_within_the_bound():
    from fcu.core.mission import SNAP_OPTIMAL_MAX_SEGMENTS

    assert len(PAPER_MISSION.waypoints_m) - 1 <= SNAP_OPTIMAL_MAX_SEGMENTS and paper_path().notes == ()


def test_a_path_pickled_and_back_is_the_same_bit_for_bit():
    import pickle

    path = paper_path()
    again = pickle.loads(pickle.dumps(path, pickle.HIGHEST_PROTOCOL))
    assert again.passes == path.passes and again.duration_s == path.duration_s and again.notes == path.notes
    for t in np.linspace(-1.0, path.duration_s + 1.0, 3001):
        assert again.sample(t) == path.sample(t) and again.position_at(t) == path.position_at(t)
