"""Tests of fcu.core.trajectory (minimum snap) and its paper_trajectory (the mission's constants: test_scenario.py)."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from numpy.polynomial import polynomial as npp

from fcu.core.trajectory import (
    SNAP_GRAM,
    FeasibilityReport,
    MinimumSnapTrajectory,
    TimeAllocation,
    TrajectorySample,
    feasibility,
    paper_trajectory,
    plan_minimum_snap,
)
from quadrotor.scenario import PAPER_MISSION
from quadrotor.vec import Vec3

RNG_SEED = 20240611


@cache
def paper(allocation: TimeAllocation) -> MinimumSnapTrajectory:
    """Planned once per allocation: snap-optimal planning runs an optimiser."""
    return paper_trajectory(allocation)


def random_trajectory(seed: int, n_waypoints: int = 6) -> MinimumSnapTrajectory:
    """Random waypoints and very uneven prescribed segment times, to stress the solve."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-20.0, 20.0, (n_waypoints, 3))
    yaws = rng.uniform(-math.pi, math.pi, n_waypoints)
    durations = rng.uniform(0.3, 6.0, n_waypoints - 1)
    return plan_minimum_snap(points, yaws, None, segment_durations_s=durations)


ALL_TRAJECTORIES = [pytest.param(a, id=a.value) for a in TimeAllocation] + [pytest.param("random", id="random")]


def get(which: TimeAllocation | str) -> MinimumSnapTrajectory:
    return random_trajectory(RNG_SEED) if which == "random" else paper(which)


def derivative_at(traj: MinimumSnapTrajectory, segment: int, tau: float, order: int) -> np.ndarray:
    """Order-th time derivative of (x, y, z, yaw) in ``segment`` at normalised time ``tau``."""
    c = traj.coefficients[segment]
    duration = traj.segment_durations_s[segment]
    return (
        np.array(
            [npp.polyval(tau, npp.polyder(c[axis], order)) if order else npp.polyval(tau, c[axis]) for axis in range(4)]
        )
        / duration**order
    )


# ----- the conditions of the square system ------------------------------------------------------


@pytest.mark.parametrize("which", ALL_TRAJECTORIES)
def test_waypoints_and_yaws_are_hit_at_their_times(which: TimeAllocation | str) -> None:
    # GIVEN a planned trajectory
    traj = get(which)
    # WHEN it is sampled at each waypoint time
    for t, point, yaw in zip(traj.waypoint_times_s, traj.waypoints_m, traj.yaws_rad, strict=True):
        s = traj.sample(t)
        # THEN it is at that waypoint with that yaw
        np.testing.assert_allclose(s.position, point, atol=1e-9)
        assert s.yaw_rad == pytest.approx(yaw, abs=1e-9)


@pytest.mark.parametrize("which", ALL_TRAJECTORIES)
def test_derivatives_0_to_6_are_continuous_at_interior_knots(which: TimeAllocation | str) -> None:
    # GIVEN a planned trajectory
    traj = get(which)
    n_seg = len(traj.segment_durations_s)
    for order in range(7):
        # The scale of this derivative over the whole trajectory sets the tolerance.
        scale = max(np.max(np.abs(derivative_at(traj, i, tau, order))) for i in range(n_seg) for tau in (0.0, 0.5, 1.0))
        for i in range(n_seg - 1):
            # WHEN the order-th derivative is evaluated at the end of segment i and the start
            # of segment i + 1
            left = derivative_at(traj, i, 1.0, order)
            right = derivative_at(traj, i + 1, 0.0, order)
            # THEN both sides agree
            np.testing.assert_allclose(left, right, rtol=0, atol=1e-9 * scale, err_msg=f"order {order} at knot {i + 1}")


@pytest.mark.parametrize("which", ALL_TRAJECTORIES)
def test_sampled_outputs_are_continuous_across_knots(which: TimeAllocation | str) -> None:
    # GIVEN a planned trajectory and instants just left and right of each interior knot
    traj = get(which)
    eps = 1e-7
    for t in traj.waypoint_times_s[1:-1]:
        # WHEN sampled on both sides
        left, right = traj.sample(t - eps), traj.sample(t + eps)
        # THEN position..snap and yaw terms match to first order in eps
        for a, b in zip(left, right, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("which", ALL_TRAJECTORIES)
def test_rest_at_both_ends(which: TimeAllocation | str) -> None:
    # GIVEN a planned trajectory
    traj = get(which)
    for t in (0.0, traj.duration_s):
        # WHEN sampled at its first and last instant
        s = traj.sample(t)
        # THEN velocity, acceleration and jerk (and yaw rate, yaw acceleration) are zero
        for v in (s.velocity, s.acceleration, s.jerk):
            np.testing.assert_allclose(v, 0.0, atol=1e-9)
        assert s.yaw_rate_rad_s == pytest.approx(0.0, abs=1e-9)
        assert s.yaw_acceleration_rad_s2 == pytest.approx(0.0, abs=1e-9)
    # AND the yaw jerk is zero too (same treatment as the position axes)
    np.testing.assert_allclose(derivative_at(traj, 0, 0.0, 3)[3], 0.0, atol=1e-9)
    np.testing.assert_allclose(derivative_at(traj, -1, 1.0, 3)[3], 0.0, atol=1e-9)


def test_outside_the_time_range_the_end_points_are_held_at_rest() -> None:
    # GIVEN the paper trajectory
    traj = paper(TimeAllocation.SNAP_OPTIMAL)
    first, last = traj.waypoints_m[0], traj.waypoints_m[-1]
    # WHEN sampled before 0 and after the end
    before, after = traj.sample(-1.0), traj.sample(traj.duration_s + 1.0)
    # THEN it returns the first / last point with every derivative zero
    zero = Vec3(0.0, 0.0, 0.0)
    assert before == TrajectorySample(Vec3(*first), zero, zero, zero, zero, traj.yaws_rad[0], 0.0, 0.0)
    assert after == TrajectorySample(Vec3(*last), zero, zero, zero, zero, traj.yaws_rad[-1], 0.0, 0.0)


# ----- the square system is the QP optimum ---------------------------------------------------


def kkt_minimum_snap(traj: MinimumSnapTrajectory, axis: int) -> np.ndarray:
    """Solve the equality-constrained QP of Mellinger & Kumar directly, via its KKT system.

    Minimise sum_i int snap^2 dt subject to the waypoints, rest (orders 1..3) at both ends and
    continuity of orders 1..3 only at interior knots: orders 4..6 are left for the optimum to
    choose. Returns coefficients (segments, 8) in normalised time.
    """
    durations = np.array(traj.segment_durations_s)
    n_seg = len(durations)
    size = 8 * n_seg
    points = np.column_stack((np.array(traj.waypoints_m), np.array(traj.yaws_rad)))[:, axis]

    def row(segment: int, tau: float, order: int) -> np.ndarray:
        """Coefficients of the order-th time derivative at tau in segment (raw 1/T^n scaling)."""
        r = np.zeros(size)
        for k in range(order, 8):
            r[8 * segment + k] = (
                math.factorial(k) / math.factorial(k - order) * tau ** (k - order) / durations[segment] ** order
            )
        return r

    rows, rhs = [], []
    for i in range(n_seg):
        rows += [row(i, 0.0, 0), row(i, 1.0, 0)]
        rhs += [points[i], points[i + 1]]
    for order in (1, 2, 3):
        rows += [row(0, 0.0, order), row(n_seg - 1, 1.0, order)]
        rhs += [0.0, 0.0]
        for i in range(n_seg - 1):
            rows.append(row(i, 1.0, order) - row(i + 1, 0.0, order))
            rhs.append(0.0)
    a = np.array(rows)
    b = np.array(rhs)
    hessian = np.zeros((size, size))
    for i in range(n_seg):
        block = slice(8 * i, 8 * i + 8)
        hessian[block, block] = 2.0 * SNAP_GRAM / durations[i] ** 7
    m = len(b)
    kkt = np.block([[hessian, a.T], [a, np.zeros((m, m))]])
    solution = np.linalg.solve(kkt, np.concatenate((np.zeros(size), b)))
    return solution[:size].reshape(n_seg, 8)


@pytest.mark.parametrize("which", ALL_TRAJECTORIES)
@pytest.mark.parametrize("axis", [0, 1, 2, 3], ids=["x", "y", "z", "yaw"])
def test_square_system_solution_equals_the_qp_optimum(which: TimeAllocation | str, axis: int) -> None:
    # GIVEN a planned trajectory and its segment times
    traj = get(which)
    # WHEN the minimum-snap QP is solved independently with the same times
    qp = kkt_minimum_snap(traj, axis)
    # THEN both give the same polynomials
    ours = traj.coefficients[:, axis, :]
    np.testing.assert_allclose(ours, qp, rtol=0, atol=1e-7 * np.max(np.abs(qp)))


def test_perturbations_that_keep_the_constraints_never_lower_the_cost() -> None:
    # GIVEN a random trajectory and its snap cost (x, y, z)
    traj = random_trajectory(RNG_SEED + 1, n_waypoints=4)
    base = traj.snap_cost_m2_s7
    rng = np.random.default_rng(RNG_SEED)
    durations = np.array(traj.segment_durations_s)
    # WHEN the polynomials are perturbed by piecewise polynomials that vanish with their first
    # three derivatives at every knot (so waypoints, rest and C^3 continuity are kept)
    tau = np.linspace(0.0, 1.0, 2001)
    for _ in range(20):
        bump = rng.normal(size=(len(durations), 3, 4)) * 0.1
        # tau^4 (1 - tau)^4 * cubic: zero with derivatives 1..3 at tau = 0 and 1
        base_poly = npp.polymul(npp.polypow([0.0, 1.0], 4), npp.polypow([1.0, -1.0], 4))
        cost = 0.0
        for i, duration in enumerate(durations):
            for axis in range(3):
                coeffs = npp.polyadd(traj.coefficients[i, axis], npp.polymul(base_poly, bump[i, axis]))
                snap = npp.polyval(tau, npp.polyder(coeffs, 4)) / duration**4
                cost += np.trapezoid(snap**2, tau) * duration
        # THEN the cost never drops below the planned one
        assert cost >= base * (1.0 - 1e-6)


# ----- the paper mission --------------------------------------------------------------------


def test_paper_trajectory_passes_the_missions_waypoints_and_yaws_in_its_duration() -> None:
    # GIVEN the paper's reference, planned for the mission's 25 s and for 20 s
    full, short = paper(TimeAllocation.SNAP_OPTIMAL), paper_trajectory(duration_s=20.0)
    # THEN each passes r1..r9 with their yaws, at rest at both ends, in the time asked
    assert (full.duration_s, short.duration_s) == pytest.approx((PAPER_MISSION.duration_s, 20.0))
    for traj in (full, short):
        for t, point, yaw in zip(traj.waypoint_times_s, PAPER_MISSION.waypoints_m, PAPER_MISSION.yaws_rad, strict=True):
            sample = traj.sample(t)
            np.testing.assert_allclose(sample.position, point, atol=1e-9)
            assert sample.yaw_rad == pytest.approx(yaw, abs=1e-9)
        assert traj.sample(traj.duration_s).velocity == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


# The docs/paper.md table: peak speed m/s, accel m/s^2, thrust/weight, tilt deg (None: "infeasible").
PAPER_TABLE = {
    TimeAllocation.PROPORTIONAL: (13.0, 8.2, 1.65, 54.5),
    TimeAllocation.SNAP_OPTIMAL: (12.0, 7.0, 1.43, 41.8),
    TimeAllocation.EQUAL: (24.6, 19.4, 2.45, None),
}


@pytest.mark.parametrize("allocation", list(PAPER_TABLE), ids=lambda a: a.value)
def test_feasibility_figures_match_the_paper_table(allocation: TimeAllocation) -> None:
    # GIVEN the paper trajectory with this allocation
    traj = paper(allocation)
    # WHEN its feasibility is computed
    report = feasibility(traj)
    speed, accel, ratio, tilt = PAPER_TABLE[allocation]
    # THEN the peaks are those of the table (within 2 %; they agree to the printed digit)
    assert report.peak_speed_m_s == pytest.approx(speed, rel=0.02)
    assert report.peak_acceleration_m_s2 == pytest.approx(accel, rel=0.02)
    assert report.peak_thrust_to_weight == pytest.approx(ratio, rel=0.02)
    if tilt is None:
        # "infeasible": the thrust would have to point below the horizon (a_z < -g)
        assert report.peak_tilt_deg > 90.0
    else:
        assert report.peak_tilt_deg == pytest.approx(tilt, rel=0.02)


def test_snap_optimal_keeps_the_total_duration_and_lowers_the_cost() -> None:
    # GIVEN the three allocations of the paper mission
    optimal = paper(TimeAllocation.SNAP_OPTIMAL)
    # THEN the snap-optimal total duration is still 25 s
    assert optimal.duration_s == pytest.approx(25.0, abs=1e-9)
    assert sum(optimal.segment_durations_s) == pytest.approx(25.0, abs=1e-9)
    assert optimal.waypoint_times_s[-1] == pytest.approx(25.0, abs=1e-9)
    # AND its snap cost is below the other two allocations
    for other in (TimeAllocation.PROPORTIONAL, TimeAllocation.EQUAL):
        assert optimal.snap_cost_m2_s7 < paper(other).snap_cost_m2_s7
    # AND shifting time between any two segments (total fixed) does not lower it
    base = np.array(optimal.segment_durations_s)
    for i in range(len(base)):
        for j in range(len(base)):
            if i != j:
                d = base.copy()
                d[i] += 0.05
                d[j] -= 0.05
                moved = plan_minimum_snap(optimal.waypoints_m, optimal.yaws_rad, None, segment_durations_s=d)
                assert moved.snap_cost_m2_s7 >= optimal.snap_cost_m2_s7 * (1.0 - 1e-9)


def test_proportional_and_equal_allocations() -> None:
    # GIVEN the paper mission  WHEN allocated proportionally and equally
    prop = np.array(paper(TimeAllocation.PROPORTIONAL).segment_durations_s)
    equal = np.array(paper(TimeAllocation.EQUAL).segment_durations_s)
    lengths = np.linalg.norm(np.diff(np.array(PAPER_MISSION.waypoints_m), axis=0), axis=1)
    # THEN the times are proportional to the lengths, or all 25/8 s
    np.testing.assert_allclose(prop / lengths, 25.0 / np.sum(lengths), rtol=1e-12)
    np.testing.assert_allclose(equal, 25.0 / 8.0, rtol=1e-12)


# ----- sampling ---------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ALL_TRAJECTORIES)
def test_sample_equals_sample_many(which: TimeAllocation | str) -> None:
    # GIVEN a trajectory and times inside, on the knots and outside its range
    traj = get(which)
    rng = np.random.default_rng(RNG_SEED)
    t = np.concatenate((rng.uniform(-2.0, traj.duration_s + 2.0, 200), traj.waypoint_times_s, [-1e-12]))
    # WHEN sampled one by one and all at once
    many = traj.sample_many(t)
    # THEN they agree
    assert many.position.shape == (len(t), 3)
    assert many.yaw_rad.shape == (len(t),)
    for k, tk in enumerate(t.tolist()):
        s = traj.sample(tk)
        for field in ("position", "velocity", "acceleration", "jerk", "snap"):
            np.testing.assert_allclose(getattr(s, field), getattr(many, field)[k], rtol=1e-12, atol=1e-9)
        for field in ("yaw_rad", "yaw_rate_rad_s", "yaw_acceleration_rad_s2"):
            assert getattr(s, field) == pytest.approx(float(getattr(many, field)[k]), rel=1e-12, abs=1e-9)


def test_sample_returns_python_floats_in_vec3() -> None:
    # GIVEN the paper trajectory  WHEN sampled mid-mission
    s = paper(TimeAllocation.SNAP_OPTIMAL).sample(12.3)
    # THEN every field is a Vec3 of Python floats or a Python float (cheap in float code)
    for vec in s[:5]:
        assert isinstance(vec, Vec3)
        assert all(type(c) is float for c in vec)
    assert all(type(v) is float for v in s[5:])


def test_derivatives_are_consistent_with_finite_differences() -> None:
    # GIVEN a random trajectory and a time inside a segment
    traj = random_trajectory(RNG_SEED + 2)
    t, h = 0.5 * (traj.waypoint_times_s[1] + traj.waypoint_times_s[2]), 1e-5
    a, b = traj.sample(t - h), traj.sample(t + h)
    s = traj.sample(t)
    # WHEN each output is differenced  THEN it matches the next one
    for lower, upper in (
        ("position", "velocity"),
        ("velocity", "acceleration"),
        ("acceleration", "jerk"),
        ("jerk", "snap"),
    ):
        fd = (np.array(getattr(b, lower)) - np.array(getattr(a, lower))) / (2 * h)
        np.testing.assert_allclose(fd, getattr(s, upper), rtol=1e-5, atol=1e-4)
    assert (b.yaw_rad - a.yaw_rad) / (2 * h) == pytest.approx(s.yaw_rate_rad_s, rel=1e-5, abs=1e-6)
    assert (b.yaw_rate_rad_s - a.yaw_rate_rad_s) / (2 * h) == pytest.approx(
        s.yaw_acceleration_rad_s2, rel=1e-5, abs=1e-5
    )


def test_yaw_is_unwrapped_before_planning() -> None:
    # GIVEN yaws that cross the +-pi seam (3.0 rad then -3.0 rad: 0.28 rad apart the short way)
    traj = plan_minimum_snap([[0, 0, 0], [1, 0, 0]], [3.0, -3.0], 2.0)
    # THEN the planned yaw goes the short way and ends at 2 pi - 3 rad
    assert traj.yaws_rad[-1] == pytest.approx(2 * math.pi - 3.0)
    yaw = traj.sample_many(np.linspace(0.0, 2.0, 101)).yaw_rad
    assert np.ptp(yaw) == pytest.approx(2 * math.pi - 6.0, abs=1e-9)


def test_two_waypoints_give_one_segment() -> None:
    # GIVEN two waypoints  WHEN planned with any allocation
    for allocation in TimeAllocation:
        traj = plan_minimum_snap([[0, 0, 0], [3, 4, 0]], [0.0, 1.0], 5.0, allocation)
        # THEN one segment of the whole duration, symmetric: half way at half time
        assert traj.segment_durations_s == (5.0,)
        np.testing.assert_allclose(traj.sample(2.5).position, (1.5, 2.0, 0.0), atol=1e-12)


def test_identical_consecutive_waypoints_still_solve() -> None:
    # GIVEN a waypoint repeated (a hover stop)
    points = [[0, 0, 0], [10, 0, 5], [10, 0, 5], [20, 0, 5]]
    for allocation in TimeAllocation:
        # WHEN planned
        traj = plan_minimum_snap(points, [0, 0, 0, 0], 12.0, allocation)
        # THEN every segment has time, the result is finite and passes the waypoints
        assert min(traj.segment_durations_s) > 0.1
        samples = traj.sample_many(np.linspace(0.0, 12.0, 501))
        assert np.all(np.isfinite(samples.position))
        for t, p in zip(traj.waypoint_times_s, points, strict=True):
            np.testing.assert_allclose(traj.sample(t).position, p, atol=1e-9)
    # AND a stationary trajectory (all waypoints equal) is planned too
    still = plan_minimum_snap([[1, 2, 3]] * 3, [0.0, 0.5, 1.0], 4.0)
    np.testing.assert_allclose(still.sample(1.7).position, (1, 2, 3), atol=1e-12)


def test_prescribed_segment_durations_are_used_as_given() -> None:
    # GIVEN explicit segment times
    traj = plan_minimum_snap(PAPER_MISSION.waypoints_m, [0.0] * 9, None, segment_durations_s=[3.0] * 4 + [2.0] * 4)
    # THEN they are used, and the total is their sum
    assert traj.segment_durations_s == (3.0,) * 4 + (2.0,) * 4
    assert traj.duration_s == 20.0
    assert traj.waypoint_times_s[4] == 12.0
    # AND passing the matching total is accepted
    plan_minimum_snap(PAPER_MISSION.waypoints_m, [0.0] * 9, 20.0, segment_durations_s=[3.0] * 4 + [2.0] * 4)


def test_trajectory_is_immutable() -> None:
    # GIVEN a trajectory
    traj = paper(TimeAllocation.EQUAL)
    # THEN attributes cannot be set and the coefficient array is read-only
    with pytest.raises(AttributeError):
        traj.duration_s = 3.0  # type: ignore[misc]
    with pytest.raises(AttributeError):
        traj._duration = 3.0
    with pytest.raises(ValueError):
        traj.coefficients[0, 0, 0] = 1.0


# ----- bad input ------------------------------------------------------------------------------

GOOD_POINTS = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]]
GOOD_YAWS = [0.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(waypoints_m=[[0.0, 0.0, 0.0]], yaws_rad=[0.0]), "at least 2 waypoints"),
        (dict(waypoints_m=[], yaws_rad=[]), "shape"),
        (dict(waypoints_m=[[0, 0], [1, 1]], yaws_rad=[0, 0]), "shape"),
        (dict(yaws_rad=[0.0, 0.0]), "one yaw per waypoint"),
        (dict(waypoints_m=[[0, 0, 0], [1, math.nan, 0], [2, 0, 0]]), "finite"),
        (dict(waypoints_m=[[0, 0, 0], [1, math.inf, 0], [2, 0, 0]]), "finite"),
        (dict(yaws_rad=[0.0, math.nan, 0.0]), "yaws_rad must be finite"),
        (dict(waypoints_m=[[0, 0, 0], ["a", 0, 0], [2, 0, 0]]), "waypoints_m must be numbers"),
        (dict(total_duration_s=0.0), "total_duration_s must be finite and positive"),
        (dict(total_duration_s=-3.0), "total_duration_s must be finite and positive"),
        (dict(total_duration_s=math.nan), "total_duration_s must be finite and positive"),
        (dict(total_duration_s=None), "total_duration_s is required"),
        (dict(allocation="fastest"), "unknown allocation"),
        (dict(total_duration_s=None, segment_durations_s=[1.0]), "need 2"),
        (dict(total_duration_s=None, segment_durations_s=[1.0, 0.0]), "must all be positive"),
        (dict(total_duration_s=None, segment_durations_s=[1.0, -1.0]), "must all be positive"),
        (dict(total_duration_s=None, segment_durations_s=[1.0, math.inf]), "finite"),
        (dict(total_duration_s=5.0, segment_durations_s=[1.0, 2.0]), "sum to"),
    ],
)
def test_bad_input_raises_value_error_naming_the_problem(kwargs: dict, message: str) -> None:
    # GIVEN otherwise good arguments with one problem
    args = dict(waypoints_m=GOOD_POINTS, yaws_rad=GOOD_YAWS, total_duration_s=5.0) | kwargs
    # WHEN planning  THEN a ValueError says what is wrong
    with pytest.raises(ValueError, match=message):
        plan_minimum_snap(**args)


def test_non_finite_sample_time_raises() -> None:
    traj = paper(TimeAllocation.EQUAL)
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError, match="finite"):
            traj.sample(bad)
        with pytest.raises(ValueError, match="finite"):
            traj.sample_many([0.0, bad])
    # -inf is simply "before the start"
    assert traj.sample(-math.inf) == traj.sample(-1.0)


# ----- feasibility ------------------------------------------------------------------------------


def test_feasibility_violations_empty_for_snap_optimal_at_the_vehicle_limits() -> None:
    # GIVEN the snap-optimal paper trajectory and the vehicle's limits (2 m g, 60 deg)
    report = feasibility(paper(TimeAllocation.SNAP_OPTIMAL))
    # THEN nothing is violated
    assert report.violations(max_thrust_to_weight=2.0, max_tilt_deg=60.0) == []


def test_feasibility_violations_name_the_predicted_peaks_for_equal_allocation() -> None:
    # GIVEN the equal-time paper trajectory
    report = feasibility(paper(TimeAllocation.EQUAL))
    # WHEN checked against the same limits
    warnings = report.violations(max_thrust_to_weight=2.0, max_tilt_deg=60.0)
    # THEN both limits are reported with the predicted peaks
    assert len(warnings) == 2
    assert "thrust-to-weight" in warnings[0] and f"{report.peak_thrust_to_weight:.2f}" in warnings[0]
    assert "tilt" in warnings[1] and f"{report.peak_tilt_deg:.1f}" in warnings[1]


def test_feasibility_of_a_hover_and_a_level_line() -> None:
    # GIVEN a trajectory that does not move
    still = plan_minimum_snap([[0, 0, 1], [0, 0, 1]], [0, 0], 3.0)
    # THEN thrust is exactly the weight and the tilt is zero
    report = feasibility(still, gravity_m_s2=9.81)
    assert report == FeasibilityReport(0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        report.violations(0.0, 60.0)
    with pytest.raises(ValueError):
        feasibility(still, samples=1)
    with pytest.raises(ValueError):
        feasibility(still, gravity_m_s2=-9.81)


# ---- the constraint matrix filled as arrays: the same bits as row by row ----------------------------------------


@pytest.mark.parametrize("segments", [1, 2, 3, 8, 17, 40])
def test_the_constraint_matrix_is_the_row_by_row_one_bit_for_bit(segments):
    from fcu.core.trajectory import _constraint_matrix, _constraint_matrix_by_rows

    # GIVEN segment times over four decades (the snap-optimal split's floor to long climbs)
    rng = np.random.default_rng(segments)
    for _ in range(50):
        durations = np.exp(rng.uniform(math.log(0.01), math.log(100.0), segments))
        # THEN every entry is the same floating-point number
        assert _constraint_matrix(durations).tobytes() == _constraint_matrix_by_rows(durations).tobytes()
