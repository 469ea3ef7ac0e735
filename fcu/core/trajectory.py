"""Minimum-snap trajectory through waypoints, with yaw (paper section 5, docs/paper.md "Mission").

Pure: numpy and scipy only; no clock, no I/O, no logging.

Each of the ``n`` segments is a degree-7 polynomial in normalised time ``tau = (t - t_i) / T_i``
in [0, 1], so a derivative of order ``k`` with respect to time is the ``tau`` derivative times
``T_i**-k``. Working in ``tau`` keeps the linear system well conditioned whatever the segment
times are (raw powers of ``t`` up to 25**7 would not be).

Conditions per axis (8 n unknowns, 8 n equations, docs/paper.md "Mission"):

- position at both ends of every segment (2 n);
- velocity, acceleration and jerk zero at the first and last waypoint (6);
- derivatives 1..6 continuous at each of the n - 1 interior waypoints (6 (n - 1)).

Why the square system is the QP optimum: minimising the integral of squared snap with the
positions fixed at the knots gives, by the Euler-Lagrange equation, p^(8) = 0 on each segment
(degree 7), and the free interior boundary terms make derivatives 4..6 continuous as natural
conditions. Imposing them directly turns the equality-constrained QP into one linear solve
(tests/test_trajectory.py checks it against the KKT solution of the QP).
"""

from __future__ import annotations

import bisect
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from quadrotor.scenario import PAPER_MISSION, PaperMission
from quadrotor.vec import Vec3

DEGREE = 7
N_COEFFS = DEGREE + 1
# Derivative orders kept continuous at interior knots, and fixed to zero at both ends.
_CONTINUOUS_ORDERS = range(1, 7)
_END_ORDERS = range(1, 4)
# Output columns of the per-segment sampling matrix: 5 position derivatives x 3 axes, then yaw
# and its first two derivatives.
_N_POS_DERIVS = 5
_N_YAW_DERIVS = 3
_N_OUT = 3 * _N_POS_DERIVS + _N_YAW_DERIVS
_POWERS = np.arange(N_COEFFS, dtype=float)
# A segment between (nearly) identical waypoints still gets this share of the mean segment
# length (proportional) or of the mean segment time (snap-optimal floor), so that no segment
# time is zero and the solve stays regular.
_MIN_LENGTH_SHARE = 0.1


def _falling_factorials() -> NDArray[np.float64]:
    """``F[n, k] = k! / (k - n)!`` (0 for k < n): the n-th tau derivative of tau**k at tau = 1."""
    f = np.zeros((N_COEFFS, N_COEFFS))
    for n in range(N_COEFFS):
        for k in range(n, N_COEFFS):
            f[n, k] = math.factorial(k) / math.factorial(k - n)
    return f


_FALLING = _falling_factorials()


def _snap_gram() -> NDArray[np.float64]:
    """``Q[j, k] = int_0^1 d4(tau^j) d4(tau^k) dtau`` so that int snap^2 dt = T^-7 c^T Q c."""
    q = np.zeros((N_COEFFS, N_COEFFS))
    for j in range(4, N_COEFFS):
        for k in range(4, N_COEFFS):
            q[j, k] = _FALLING[4, j] * _FALLING[4, k] / (j + k - 7)
    return q


SNAP_GRAM = _snap_gram()


class TimeAllocation(StrEnum):
    """How the total duration is shared among the segments."""

    PROPORTIONAL = "proportional"  # segment time proportional to segment length
    SNAP_OPTIMAL = "snap_optimal"  # minimise total squared snap, total duration fixed
    EQUAL = "equal"  # every segment gets the same time


class TrajectorySample(NamedTuple):
    """Desired state at one instant: world frame ENU, SI units (m, m/s, ..., rad, rad/s)."""

    position: Vec3  # m
    velocity: Vec3  # m/s
    acceleration: Vec3  # m/s^2
    jerk: Vec3  # m/s^3
    snap: Vec3  # m/s^4
    yaw_rad: float  # unwrapped (continuous), so it may leave (-pi, pi]
    yaw_rate_rad_s: float
    yaw_acceleration_rad_s2: float


class TrajectorySamples(NamedTuple):
    """Many samples at once: (N, 3) arrays for the position terms, (N,) for time and yaw."""

    t_s: NDArray[np.float64]
    position: NDArray[np.float64]  # m
    velocity: NDArray[np.float64]  # m/s
    acceleration: NDArray[np.float64]  # m/s^2
    jerk: NDArray[np.float64]  # m/s^3
    snap: NDArray[np.float64]  # m/s^4
    yaw_rad: NDArray[np.float64]
    yaw_rate_rad_s: NDArray[np.float64]
    yaw_acceleration_rad_s2: NDArray[np.float64]


def _rest_sample(position: NDArray[np.float64], yaw_rad: float) -> TrajectorySample:
    zero = Vec3(0.0, 0.0, 0.0)
    x, y, z = position.tolist()
    return TrajectorySample(Vec3(x, y, z), zero, zero, zero, zero, float(yaw_rad), 0.0, 0.0)


class MinimumSnapTrajectory:
    """Piecewise degree-7 minimum-snap trajectory in x, y, z and yaw. Immutable.

    Build it with :func:`plan_minimum_snap` (or :meth:`MinimumSnapTrajectory.plan`).
    """

    __slots__ = (
        "_coeffs",
        "_duration",
        "_durations",
        "_end",
        "_knots",
        "_knots_list",
        "_position_coeffs",
        "_sampling",
        "_start",
        "_waypoints",
        "_yaws",
    )

    def __init__(
        self,
        waypoints_m: NDArray[np.float64],
        yaws_rad: NDArray[np.float64],
        segment_durations_s: NDArray[np.float64],
        coefficients: NDArray[np.float64],
    ) -> None:
        """Wrap an already solved trajectory; use :func:`plan_minimum_snap` to make one.

        ``coefficients`` has shape (segments, 4, 8): axis x, y, z, yaw; power of tau 0..7.
        """
        waypoints_m = np.array(waypoints_m, dtype=float)  # own, read-only copies
        yaws_rad = np.array(yaws_rad, dtype=float)
        durations = np.array(segment_durations_s, dtype=float)
        knots = np.concatenate(([0.0], np.cumsum(durations)))
        coeffs = np.array(coefficients, dtype=float)
        sampling = _sampling_matrices(coeffs, durations)
        for arr in (waypoints_m, yaws_rad, durations, knots, coeffs, sampling):
            arr.flags.writeable = False
        setattr_ = object.__setattr__
        setattr_(self, "_waypoints", waypoints_m)
        setattr_(self, "_yaws", yaws_rad)
        setattr_(self, "_durations", durations)
        setattr_(self, "_knots", knots)
        # bisect on a list is several times faster than np.searchsorted for one float.
        setattr_(self, "_knots_list", knots.tolist())
        setattr_(self, "_coeffs", coeffs)
        # Highest power first, as Python floats, for Horner's rule in position_at.
        setattr_(self, "_position_coeffs", [[axis[::-1] for axis in seg[:3].tolist()] for seg in coeffs])
        setattr_(self, "_sampling", sampling)
        setattr_(self, "_duration", float(knots[-1]))
        setattr_(self, "_start", _rest_sample(waypoints_m[0], yaws_rad[0]))
        setattr_(self, "_end", _rest_sample(waypoints_m[-1], yaws_rad[-1]))

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable")

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(waypoints={len(self._waypoints)}, duration_s={self._duration:.6g})"

    def __reduce__(self):
        """Pickled whole (a plan made in a planner process, fcu/planner.py, is taken up on a loop thread: nothing
        is computed again there), the same bits."""
        return _restore_trajectory, (tuple(getattr(self, name) for name in self.__slots__),)

    @classmethod
    def plan(
        cls,
        waypoints_m: Sequence[Sequence[float]] | NDArray[np.float64],
        yaws_rad: Sequence[float] | NDArray[np.float64],
        total_duration_s: float | None,
        allocation: TimeAllocation | str = TimeAllocation.SNAP_OPTIMAL,
        segment_durations_s: Sequence[float] | NDArray[np.float64] | None = None,
    ) -> MinimumSnapTrajectory:
        """Same as :func:`plan_minimum_snap`."""
        return plan_minimum_snap(waypoints_m, yaws_rad, total_duration_s, allocation, segment_durations_s)

    # ----- properties -------------------------------------------------------------------------

    @property
    def duration_s(self) -> float:
        """Total duration, s."""
        return self._duration

    @property
    def segment_durations_s(self) -> tuple[float, ...]:
        """Duration of each segment, s."""
        return tuple(self._durations.tolist())

    @property
    def waypoint_times_s(self) -> tuple[float, ...]:
        """Time at which each waypoint is reached, s (first 0, last ``duration_s``)."""
        return tuple(self._knots_list)

    @property
    def waypoints_m(self) -> tuple[tuple[float, float, float], ...]:
        """Waypoints, m, world ENU."""
        return tuple(tuple(row) for row in self._waypoints.tolist())

    @property
    def yaws_rad(self) -> tuple[float, ...]:
        """Yaw at each waypoint after numpy.unwrap, rad: the values the trajectory passes."""
        return tuple(self._yaws.tolist())

    @property
    def coefficients(self) -> NDArray[np.float64]:
        """Read-only (segments, 4, 8) array: axis x, y, z, yaw; coefficient of tau**k.

        Segment i is ``p(t) = sum_k c[i, axis, k] tau**k`` with ``tau = (t - t_i) / T_i``.
        """
        return self._coeffs

    @property
    def snap_cost_m2_s7(self) -> float:
        """Integral of |snap|^2 over the trajectory (x, y, z only), m^2/s^7."""
        return float(_snap_cost(self._coeffs[:, :3, :], self._durations))

    # ----- sampling ---------------------------------------------------------------------------

    def sample(self, t_s: float) -> TrajectorySample:
        """Desired state at time ``t_s`` (s). Before 0 / after the end: start / end at rest."""
        if not t_s >= 0.0:
            if t_s < 0.0:
                return self._start
            raise ValueError(f"t_s must be finite, got {t_s!r}")
        if t_s > self._duration:
            if t_s == math.inf:
                raise ValueError(f"t_s must be finite, got {t_s!r}")
            return self._end
        knots = self._knots_list
        # Segment i holds [t_i, t_{i+1}); the final instant belongs to the last segment.
        i = min(bisect.bisect_right(knots, t_s) - 1, len(knots) - 2)
        t0 = knots[i]
        tau = (t_s - t0) / (knots[i + 1] - t0)
        v = ((tau**_POWERS) @ self._sampling[i]).tolist()
        return TrajectorySample(
            Vec3(v[0], v[1], v[2]),
            Vec3(v[3], v[4], v[5]),
            Vec3(v[6], v[7], v[8]),
            Vec3(v[9], v[10], v[11]),
            Vec3(v[12], v[13], v[14]),
            v[15],
            v[16],
            v[17],
        )

    def position_at(self, t_s: float) -> Vec3:
        """Desired position only, m: cheaper than :meth:`sample` (for errors at a high rate)."""
        if not 0.0 <= t_s <= self._duration:
            return self.sample(t_s).position
        knots = self._knots_list
        i = min(bisect.bisect_right(knots, t_s) - 1, len(knots) - 2)
        t0 = knots[i]
        tau = (t_s - t0) / (knots[i + 1] - t0)
        out = []
        for c in self._position_coeffs[i]:
            acc = c[0]
            for ck in c[1:]:
                acc = acc * tau + ck
            out.append(acc)
        return Vec3(out[0], out[1], out[2])

    def sample_many(self, t_s: ArrayLike) -> TrajectorySamples:
        """Vectorised :meth:`sample` over a 1-D array of times, s."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"t_s must be a scalar or 1-D array, got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("t_s must be finite")
        knots = self._knots
        idx = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
        tau = (t - knots[idx]) / self._durations[idx]
        powers = tau[:, None] ** _POWERS
        out = np.einsum("nk,nkj->nj", powers, self._sampling[idx])
        # Outside [0, duration]: hold the end points at rest (all derivatives zero).
        before, after = t < 0.0, t > self._duration
        out[before | after] = 0.0
        out[before, 0:3] = self._waypoints[0]
        out[before, 15] = self._yaws[0]
        out[after, 0:3] = self._waypoints[-1]
        out[after, 15] = self._yaws[-1]
        return TrajectorySamples(
            t,
            out[:, 0:3],
            out[:, 3:6],
            out[:, 6:9],
            out[:, 9:12],
            out[:, 12:15],
            out[:, 15],
            out[:, 16],
            out[:, 17],
        )


def _restore_trajectory(values: tuple) -> MinimumSnapTrajectory:
    """A pickled :class:`MinimumSnapTrajectory` back from its slots' values (``__slots__`` order)."""
    trajectory = object.__new__(MinimumSnapTrajectory)
    for name, value in zip(MinimumSnapTrajectory.__slots__, values, strict=True):
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
        object.__setattr__(trajectory, name, value)
    return trajectory


def _sampling_matrices(coeffs: NDArray[np.float64], durations: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per segment, the (8, 18) matrix W with ``[tau**0 .. tau**7] @ W`` = all outputs.

    Column (n, axis) holds the n-th time derivative: coefficient of tau**m is
    ``c[m + n] (m + n)! / m! / T**n``.
    """
    n_seg = coeffs.shape[0]
    w = np.zeros((n_seg, N_COEFFS, _N_OUT))
    columns = [(n, a) for n in range(_N_POS_DERIVS) for a in range(3)]
    columns += [(n, 3) for n in range(_N_YAW_DERIVS)]
    for col, (n, axis) in enumerate(columns):
        m = np.arange(N_COEFFS - n)
        scale = _FALLING[n, m + n] / durations[:, None] ** n
        w[:, m, col] = coeffs[:, axis, m + n] * scale
    return w


def _snap_cost(coeffs: NDArray[np.float64], durations: NDArray[np.float64]) -> float:
    """Sum over segments and axes of int snap^2 dt = T^-7 c^T Q c; ``coeffs`` (seg, axes, 8)."""
    per_segment = np.einsum("sak,kl,sal->s", coeffs, SNAP_GRAM, coeffs)
    return float(np.sum(per_segment / durations**7))


def _constraint_matrix(durations: NDArray[np.float64]) -> NDArray[np.float64]:
    """The square (8 n, 8 n) matrix of the conditions listed in the module docstring.

    Unknown ``8 i + k`` is coefficient k of segment i. Continuity of the order-n time derivative
    at the knot between segments i and i + 1, ``d^n p_i(1) / T_i^n = d^n p_{i+1}(0) / T_{i+1}^n``,
    is multiplied by ``(T_i T_{i+1})^(n/2) / n!`` so that both sides carry only a duration ratio
    to the power n/2 and entries stay O(10) (raw 1/T^n rows would span decades).

    The rows that do not depend on the durations come from a cached matrix per segment count, the
    continuity rows are filled as arrays (the snap-optimal split solves this thousands of times);
    each entry is the same floating-point operation as row by row, so the same bits.
    """
    n_seg = len(durations)
    a = _fixed_rows(n_seg).copy()
    if n_seg > 1:
        d = durations.tolist()  # Python floats: the same C pow as numpy's scalar one, cheaper to call
        ratios = [d[i + 1] / d[i] for i in range(n_seg - 1)]
        up = np.array([[r ** (n / 2) for n in _CONTINUOUS_ORDERS] for r in ratios])  # (n - 1, 6)
        down = np.array([[-(r ** (-n / 2)) for n in _CONTINUOUS_ORDERS] for r in ratios])
        rows, left, right = _continuity_indices(n_seg)
        a[rows[:, :, None], left] = up[:, :, None] * _CONTINUITY_FALLING / _CONTINUITY_FACTORIALS
        a[rows, right] = down
    return a


_CONTINUITY_FALLING = _FALLING[list(_CONTINUOUS_ORDERS)][None, :, :]  # (1, 6, 8)
_CONTINUITY_FACTORIALS = np.array([float(math.factorial(n)) for n in _CONTINUOUS_ORDERS])[None, :, None]


@functools.cache
def _fixed_rows(n_seg: int) -> NDArray[np.float64]:
    """The rows of :func:`_constraint_matrix` that do not depend on the durations (read-only)."""
    size = N_COEFFS * n_seg
    a = np.zeros((size, size))
    row = 0
    for i in range(n_seg):
        cols = slice(N_COEFFS * i, N_COEFFS * (i + 1))
        a[row, N_COEFFS * i] = 1.0  # p_i(0)
        a[row + 1, cols] = 1.0  # p_i(1)
        row += 2
    for n in _END_ORDERS:  # rest at both ends; the RHS is 0, so the 1/T^n factor drops out
        a[row, n] = 1.0
        a[row + 1, size - N_COEFFS : size] = _FALLING[n] / math.factorial(n)
        row += 2
    assert row + len(_CONTINUOUS_ORDERS) * (n_seg - 1) == size
    a.flags.writeable = False
    return a


@functools.cache
def _continuity_indices(n_seg: int) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """Row of each (knot, order) continuity condition (n - 1, 6), the columns of the segment before the knot
    (n - 1, 1, 8) and of the derivative's coefficient in the segment after it (n - 1, 6)."""
    orders = np.array(list(_CONTINUOUS_ORDERS))
    knots = np.arange(n_seg - 1)
    first = 2 * n_seg + 2 * len(_END_ORDERS)
    rows = first + len(orders) * knots[:, None] + (orders[None, :] - 1)
    left = (N_COEFFS * knots[:, None] + np.arange(N_COEFFS)[None, :])[:, None, :]
    right = N_COEFFS * (knots[:, None] + 1) + orders[None, :]
    for arr in (rows, left, right):
        arr.flags.writeable = False
    return rows, left, right


def _constraint_matrix_by_rows(durations: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`_constraint_matrix` row by row, as it was written first: the reference its tests compare with."""
    n_seg = len(durations)
    size = N_COEFFS * n_seg
    a = np.zeros((size, size))
    row = 0
    for i in range(n_seg):
        cols = slice(N_COEFFS * i, N_COEFFS * (i + 1))
        a[row, N_COEFFS * i] = 1.0  # p_i(0)
        a[row + 1, cols] = 1.0  # p_i(1)
        row += 2
    for n in _END_ORDERS:
        a[row, n] = 1.0
        a[row + 1, size - N_COEFFS : size] = _FALLING[n] / math.factorial(n)
        row += 2
    for i in range(n_seg - 1):
        ratio = durations[i + 1] / durations[i]
        left = slice(N_COEFFS * i, N_COEFFS * (i + 1))
        for n in _CONTINUOUS_ORDERS:
            a[row, left] = ratio ** (n / 2) * _FALLING[n] / math.factorial(n)
            a[row, N_COEFFS * (i + 1) + n] = -(ratio ** (-n / 2))
            row += 1
    assert row == size
    return a


def _solve_coefficients(points: NDArray[np.float64], durations: NDArray[np.float64]) -> NDArray[np.float64]:
    """Coefficients (segments, axes, 8) through ``points`` (waypoints, axes)."""
    n_seg = len(durations)
    rhs = np.zeros((N_COEFFS * n_seg, points.shape[1]))
    rhs[0 : 2 * n_seg : 2] = points[:-1]
    rhs[1 : 2 * n_seg : 2] = points[1:]
    sol = np.linalg.solve(_constraint_matrix(durations), rhs)
    return sol.reshape(n_seg, N_COEFFS, points.shape[1]).transpose(0, 2, 1)


def _proportional_durations(waypoints: NDArray[np.float64], total_duration_s: float) -> NDArray[np.float64]:
    lengths = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    total = float(np.sum(lengths))
    if total <= 0.0:  # every waypoint the same: nothing to be proportional to
        return np.full(len(lengths), total_duration_s / len(lengths))
    lengths = np.maximum(lengths, _MIN_LENGTH_SHARE * total / len(lengths))
    return total_duration_s * lengths / np.sum(lengths)


def _snap_optimal_durations(waypoints: NDArray[np.float64], total_duration_s: float) -> NDArray[np.float64]:
    """Segment times minimising total squared snap of x, y, z with their sum fixed.

    Variables are log-fractions z: T = D (s_min + (1 - n s_min) softmax(z)), so the sum is D by
    construction and every T keeps at least the share s_min = _MIN_LENGTH_SHARE / n. The floor
    matters only between (nearly) identical waypoints: there the optimum drives the segment time
    to zero (two knots merge at no cost) and the system would become singular. The objective is
    log(cost), smooth and O(1) in z because the cost follows power laws in T. Yaw is left out
    of the cost: rad and m do not add up.
    """
    start = _proportional_durations(waypoints, total_duration_s)
    n_seg = len(start)
    if n_seg == 1:
        return start
    share_min = _MIN_LENGTH_SHARE / n_seg
    free = 1.0 - n_seg * share_min

    def durations_of(z: NDArray[np.float64]) -> NDArray[np.float64]:
        e = np.exp(z - np.max(z))
        return total_duration_s * (share_min + free * e / np.sum(e))

    def objective(z: NDArray[np.float64]) -> float:
        durations = durations_of(z)
        cost = _snap_cost(_solve_coefficients(waypoints, durations), durations)
        # A stationary trajectory (cost 0) is optimal for any split: keep log finite.
        return math.log(cost + 1e-300)

    share = start / total_duration_s
    # Proportional shares can sit just under the floor (lengths are floored before
    # normalising); start those just above it.
    z0 = np.log(np.maximum(share - share_min, 1e-3 * share) / free)
    # gtol 1e-5 (the default): tighter only hits finite-difference noise, same T to 1e-4 s.
    # Imported here: 0.6 s of an autopilot's 1.3 s start, and in real time the planner's worker does the planning
    # (fcu/planner.py; it imports this at its start), so the autopilot process never needs it there.
    import scipy.optimize

    result = scipy.optimize.minimize(objective, z0, method="BFGS")
    z = result.x if np.all(np.isfinite(result.x)) and result.fun <= objective(z0) else z0
    return durations_of(z)


def _as_finite_array(name: str, values: object, shape_tail: tuple[int, ...]) -> NDArray:
    try:
        arr = np.array(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numbers: {exc}") from None
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        want = "(N, 3)" if shape_tail else "(N,)"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return arr


def plan_minimum_snap(
    waypoints_m: Sequence[Sequence[float]] | NDArray[np.float64],
    yaws_rad: Sequence[float] | NDArray[np.float64],
    total_duration_s: float | None,
    allocation: TimeAllocation | str = TimeAllocation.SNAP_OPTIMAL,
    segment_durations_s: Sequence[float] | NDArray[np.float64] | None = None,
) -> MinimumSnapTrajectory:
    """Plan a minimum-snap trajectory through ``waypoints_m`` (N x 3, m, ENU), yaw ``yaws_rad``.

    The vehicle is at rest (velocity, acceleration, jerk zero) at the first and last waypoint.
    Segment times come from ``allocation`` over ``total_duration_s`` (s) or, when given, from
    ``segment_durations_s`` (N - 1 values, s; ``allocation`` is then ignored and
    ``total_duration_s`` must be None or their sum). Yaw is unwrapped (numpy.unwrap) and then
    gets the same minimum-snap treatment with the same segment times.

    Raises ValueError on bad input.
    """
    points = _as_finite_array("waypoints_m", waypoints_m, (3,))
    if len(points) < 2:
        raise ValueError(f"need at least 2 waypoints, got {len(points)}")
    yaws = _as_finite_array("yaws_rad", yaws_rad, ())
    if len(yaws) != len(points):
        raise ValueError(
            f"yaws_rad has {len(yaws)} entries but waypoints_m has {len(points)}: give one yaw per waypoint"
        )
    yaws = np.unwrap(yaws)
    n_seg = len(points) - 1

    if total_duration_s is not None:
        try:
            total = float(total_duration_s)
        except (TypeError, ValueError):
            raise ValueError(f"total_duration_s must be a number, got {total_duration_s!r}") from None
        if not math.isfinite(total) or total <= 0.0:
            raise ValueError(f"total_duration_s must be finite and positive, got {total}")

    if segment_durations_s is not None:
        durations = _as_finite_array("segment_durations_s", segment_durations_s, ())
        if len(durations) != n_seg:
            raise ValueError(
                f"segment_durations_s has {len(durations)} entries, need {n_seg} "
                f"(one per segment between {len(points)} waypoints)"
            )
        if np.any(durations <= 0.0):
            raise ValueError(f"segment_durations_s must all be positive, got {durations.tolist()}")
        if total_duration_s is not None and not math.isclose(total, float(np.sum(durations)), rel_tol=1e-9):
            raise ValueError(
                f"total_duration_s = {total} but segment_durations_s sum to "
                f"{float(np.sum(durations))}: pass None or their sum"
            )
    else:
        if total_duration_s is None:
            raise ValueError("total_duration_s is required unless segment_durations_s is given")
        try:
            allocation = TimeAllocation(allocation)
        except ValueError:
            options = ", ".join(a.value for a in TimeAllocation)
            raise ValueError(f"unknown allocation {allocation!r}; use one of {options}") from None
        if allocation is TimeAllocation.EQUAL:
            durations = np.full(n_seg, total / n_seg)
        elif allocation is TimeAllocation.PROPORTIONAL:
            durations = _proportional_durations(points, total)
        else:
            durations = _snap_optimal_durations(points, total)

    coeffs = _solve_coefficients(np.column_stack((points, yaws)), durations)
    return MinimumSnapTrajectory(points, yaws, durations, coeffs)


def paper_trajectory(
    allocation: TimeAllocation | str = TimeAllocation.SNAP_OPTIMAL,
    duration_s: float | None = None,
    mission: PaperMission = PAPER_MISSION,
) -> MinimumSnapTrajectory:
    """The minimum-snap reference through the paper's mission (section 5) over ``duration_s`` [s]
    (default: the mission's 25 s) with the given time allocation."""
    total_s = mission.duration_s if duration_s is None else duration_s
    return plan_minimum_snap(mission.waypoints_m, mission.yaws_rad, total_s, allocation)


# ----- feasibility -----------------------------------------------------------------------------


@dataclass(frozen=True)
class FeasibilityReport:
    """Peaks along a trajectory for a point-mass thrust model (thrust along a + g e3)."""

    peak_speed_m_s: float
    peak_acceleration_m_s2: float
    peak_thrust_to_weight: float  # max |a + g e3| / g
    peak_tilt_deg: float  # max angle between a + g e3 and e3 (above 90: thrust points down)
    peak_thrust_to_weight_time_s: float
    peak_tilt_time_s: float

    def violations(self, max_thrust_to_weight: float, max_tilt_deg: float) -> list[str]:
        """Human-readable warnings for every limit the trajectory exceeds; empty if feasible."""
        if not max_thrust_to_weight > 0.0 or not 0.0 < max_tilt_deg <= 180.0:
            raise ValueError(
                "max_thrust_to_weight must be > 0 and max_tilt_deg in (0, 180], got "
                f"{max_thrust_to_weight!r}, {max_tilt_deg!r}"
            )
        out = []
        if self.peak_thrust_to_weight > max_thrust_to_weight:
            out.append(
                f"peak thrust-to-weight {self.peak_thrust_to_weight:.2f} at "
                f"t = {self.peak_thrust_to_weight_time_s:.2f} s exceeds the limit "
                f"{max_thrust_to_weight:.2f}"
            )
        if self.peak_tilt_deg > max_tilt_deg:
            out.append(
                f"peak tilt {self.peak_tilt_deg:.1f} deg at t = {self.peak_tilt_time_s:.2f} s "
                f"exceeds the limit {max_tilt_deg:.1f} deg"
            )
        return out


# The tilt beyond which a trajectory is reported as not flyable (the attitude loops are tuned well below it).
MAX_TILT_DEG = 60.0


def feasibility(
    trajectory: MinimumSnapTrajectory, gravity_m_s2: float = 9.81, samples: int = 10_001
) -> FeasibilityReport:
    """Peak speed, acceleration, thrust-to-weight and tilt over ``samples`` uniform instants.

    The thrust a multirotor needs to follow the path is m (a + g e3) (Eq. 1), so its ratio to
    the weight is |a + g e3| / g and the body z axis must tilt by the angle of a + g e3 from e3.
    """
    if not (math.isfinite(gravity_m_s2) and gravity_m_s2 > 0.0):
        raise ValueError(f"gravity_m_s2 must be finite and positive, got {gravity_m_s2!r}")
    if int(samples) != samples or samples < 2:
        raise ValueError(f"samples must be an integer >= 2, got {samples!r}")
    t = np.linspace(0.0, trajectory.duration_s, int(samples))
    s = trajectory.sample_many(t)
    thrust = s.acceleration + np.array([0.0, 0.0, gravity_m_s2])
    ratio = np.linalg.norm(thrust, axis=1) / gravity_m_s2
    # atan2 keeps tilts above 90 deg (a_z < -g) instead of folding them back like acos of a clip
    tilt = np.degrees(np.arctan2(np.hypot(thrust[:, 0], thrust[:, 1]), thrust[:, 2]))
    i_ratio, i_tilt = int(np.argmax(ratio)), int(np.argmax(tilt))
    return FeasibilityReport(
        peak_speed_m_s=float(np.max(np.linalg.norm(s.velocity, axis=1))),
        peak_acceleration_m_s2=float(np.max(np.linalg.norm(s.acceleration, axis=1))),
        peak_thrust_to_weight=float(ratio[i_ratio]),
        peak_tilt_deg=float(tilt[i_tilt]),
        peak_thrust_to_weight_time_s=float(t[i_ratio]),
        peak_tilt_time_s=float(t[i_tilt]),
    )
