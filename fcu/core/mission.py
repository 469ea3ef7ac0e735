"""A mission as the autopilot flies it: typed legs in the local ENU frame, and the path through them.

Pure: no MAVLink, no clock. The MAVLink edge parses the stored mission items into a
:class:`Mission` (and says which item kinds it accepts); the navigator resolves it against home and the
vehicle's position when the mission starts (:func:`plan_path`) and flies the path.

Frames and units: ENU [m], yaw [rad] counter-clockwise from east, speeds [m/s], times [s].
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import NamedTuple

from fcu.core.trajectory import MinimumSnapTrajectory, TimeAllocation, TrajectorySample, plan_minimum_snap
from quadrotor.vec import Vec3


class LegKind(Enum):
    WAYPOINT = "WAYPOINT"  # fly to the point (and hold there, if the leg says so)
    TAKEOFF = "TAKEOFF"  # climb straight up to the leg's altitude
    LAND = "LAND"  # fly above the point (or stay), then the LAND mode descends
    RETURN = "RETURN"  # the RTL mode takes over
    DELAY = "DELAY"  # stay where the previous leg ended for ``hold_s`` (NAV_DELAY)
    LOITER = "LOITER"  # fly to the point and stay there, the mission never finishing (NAV_LOITER_UNLIM)


@dataclass(frozen=True)
class MissionLeg:
    """One navigation item of the mission.

    seq: index of the MAVLink item it came from (MISSION_CURRENT / MISSION_ITEM_REACHED report it).
    position_m: ENU [m]; ``None`` where the item gives no position (LAND in place, RETURN, TAKEOFF
    without lat/lon uses the current x, y and ``position_m`` holds only the altitude, see ``alt_only``).
    alt_above_home: ``position_m[2]`` is above home's altitude (GLOBAL_RELATIVE_ALT frames) and is
    resolved when the mission starts; otherwise it is ENU z.
    alt_only: only ``position_m[2]`` is meaningful (TAKEOFF without a position).
    yaw_rad: heading to reach at the leg, ``None`` = keep the current heading.
    hold_s: time to stay at rest at the point before going on [s].
    acceptance_radius_m: reached within this distance; ``None`` = NAV_ACC_RAD.
    cruise_m_s: horizontal speed towards this leg set by a DO_CHANGE_SPEED before it; ``None`` = MPC_XY_CRUISE.
    roi_m: a region of interest (DO_SET_ROI) before it, ENU [m]: the yaw at this leg faces it (it overrides
    ``yaw_rad``); ``None`` = no ROI.
    """

    seq: int
    kind: LegKind
    position_m: Vec3 | None
    alt_above_home: bool = False
    alt_only: bool = False
    yaw_rad: float | None = None
    hold_s: float = 0.0
    acceptance_radius_m: float | None = None
    cruise_m_s: float | None = None
    roi_m: Vec3 | None = None


@dataclass(frozen=True)
class Mission:
    """The parsed mission: its legs in order and the number of MAVLink items it came from."""

    legs: tuple[MissionLeg, ...] = ()
    item_count: int = 0


# ---- the path through the legs -------------------------------------------------------------------

# A leg this close to the previous point (with the same yaw) adds no segment, only a pass time.
_COINCIDENT_M = 0.01
_COINCIDENT_YAW_RAD = 1e-9
# Speed-based segment time: never shorter, and longer by this factor where a piece starts or stops
# at rest (a rest-to-rest minimum-snap segment peaks at 35/16 of its mean speed).
_MIN_SEGMENT_S = 1.0
_REST_FACTOR = 1.5
# Neighbouring segment times differ at most by this factor. With the six continuous derivatives
# of minimum snap, a short fast segment before a long slow one throws the long one far off the
# polyline: on the paper's mission (3.6 s then 30 s for the climb-limited return) 71 m; capped at
# 2: 13 m; at 1.5: 5.5 m, like the snap-optimal allocation's 6.2 m.
_MAX_NEIGHBOUR_RATIO = 1.5
# The snap-optimal split (a BFGS over the segment times, each step a finite-difference gradient of one linear
# solve per segment) grows steeply with the segments of a piece: CPU here (one BLAS thread, load 3), random legs
# 8 segments 28 ms, 16 107 ms, 20 231 ms, 24 405 ms, 32 4.9 s; a lawnmower's 180-degree turns 8 57 ms, 12 97 ms,
# 16 269 ms, 20 467 ms. A piece of more segments takes the speed-based split scaled to its share of
# MIS_DURATION instead, and the path says so (MissionPath.notes). The paper's mission is one piece of 8.
SNAP_OPTIMAL_MAX_SEGMENTS = 16


@dataclass(frozen=True)
class PathSettings:
    """How the path through the legs is timed (PX4 parameter names where one exists)."""

    cruise_m_s: float = 5.0  # MPC_XY_CRUISE: horizontal speed [m/s]
    total_duration_s: float = 0.0  # MIS_DURATION: > 0: the path, holds excluded, takes this long [s]; 0: from speeds
    vertical_speed_m_s: float = 1.5  # climb and descent [m/s]
    yaw_rate_rad_s: float = math.radians(45.0)
    acceptance_radius_m: float = 2.0  # NAV_ACC_RAD [m]
    allocation: TimeAllocation = TimeAllocation.SNAP_OPTIMAL  # within a piece, when total_duration_s > 0

    def __post_init__(self) -> None:
        for name in ("cruise_m_s", "vertical_speed_m_s", "yaw_rate_rad_s", "acceptance_radius_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"PathSettings.{name} must be finite and positive, got {value!r}")
        if not (math.isfinite(self.total_duration_s) and self.total_duration_s >= 0.0):
            raise ValueError(
                f"PathSettings.total_duration_s must be finite and >= 0 (0 = from speeds), got {self.total_duration_s!r}"
            )
        TimeAllocation(self.allocation)  # raises ValueError on an unknown allocation


class LegPass(NamedTuple):
    """When the reference passes a leg: the point to be within [m, ENU] and the time [s from the path start]."""

    seq: int
    kind: LegKind
    position_m: Vec3
    acceptance_radius_m: float
    time_s: float


class _Hold:
    """At rest at one point: the stretch of the path where a leg's hold time runs."""

    __slots__ = ("_rest",)

    def __init__(self, rest: TrajectorySample) -> None:
        self._rest = rest

    def sample(self, t_s: float) -> TrajectorySample:
        return self._rest

    def position_at(self, t_s: float) -> Vec3:
        return self._rest.position


def _rest(position: Vec3, yaw_rad: float) -> TrajectorySample:
    zero = Vec3(0.0, 0.0, 0.0)
    return TrajectorySample(position, zero, zero, zero, zero, yaw_rad, 0.0, 0.0)


class MissionPath:
    """The reference through a mission's legs, from rest to rest; the ``Reference`` of ``fcu.core.loop``.

    Times [s] are from the path's start. Before 0 the reference is the start at rest, after
    ``duration_s`` the end at rest; during a hold, at rest at the hold point. The yaw is unwrapped
    (continuous across pieces), so it may leave (-pi, pi]. ``passes``: one per flown leg, in order
    (through the LAND or RETURN that ends the path; the legs after it are not flown).
    """

    __slots__ = ("_elements", "_end", "_start", "_starts_s", "duration_s", "end_kind", "notes", "passes")

    def __init__(
        self,
        elements: Sequence[tuple[float, MinimumSnapTrajectory | _Hold]],
        start: TrajectorySample,
        end: TrajectorySample,
        duration_s: float,
        passes: tuple[LegPass, ...],
        end_kind: LegKind | None,
        notes: tuple[str, ...] = (),
    ) -> None:
        """Use :func:`plan_path`. ``elements``: (start time [s], piece or hold) in time order; ``notes``: what the
        planner did otherwise than asked (a bound on its work), for a log line."""
        self._starts_s = [t for t, _ in elements]
        self._elements = [e for _, e in elements]
        self._start = start
        self._end = end
        self.duration_s = duration_s
        self.passes = passes
        self.end_kind = end_kind  # LAND, RETURN or LOITER when one of them cut the path, else None
        self.notes = notes

    def __repr__(self) -> str:
        return f"MissionPath(legs={len(self.passes)}, duration_s={self.duration_s:.6g}, end_kind={self.end_kind})"

    @property
    def end_position_m(self) -> Vec3:
        """Where the path ends at rest [m, ENU]."""
        return self._end.position

    @property
    def end_yaw_rad(self) -> float:
        """The yaw at the end [rad], unwrapped like the reference's."""
        return self._end.yaw_rad

    def _element(self, t_s: float) -> tuple[float, MinimumSnapTrajectory | _Hold] | None:
        """The piece or hold holding ``t_s`` and its start time, or ``None`` outside [0, duration]."""
        if not math.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s!r}")
        if t_s < 0.0 or t_s > self.duration_s or not self._elements:
            return None
        i = bisect.bisect_right(self._starts_s, t_s) - 1
        return self._starts_s[i], self._elements[i]

    def sample(self, t_s: float) -> TrajectorySample:
        """The desired state at ``t_s`` [s from the path's start]."""
        found = self._element(t_s)
        if found is None:
            return self._start if t_s < 0.0 else self._end
        t0, element = found
        return element.sample(t_s - t0)

    def position_at(self, t_s: float) -> Vec3:
        """The desired position only [m]: cheaper than :meth:`sample`."""
        found = self._element(t_s)
        if found is None:
            return self.sample(t_s).position
        t0, element = found
        return element.position_at(t_s - t0)


@dataclass
class _Piece:
    """A rest-to-rest stretch under construction: its knots, and the hold at its end."""

    points: list[Vec3]
    yaws_rad: list[float]
    cruise_m_s: list[float] = field(default_factory=list)  # one per segment
    hold_s: float = 0.0

    def extend(self, point: Vec3, yaw_rad: float, cruise_m_s: float) -> None:
        """Add a knot unless it coincides with the last one."""
        last = self.points[-1]
        if math.dist(point, last) <= _COINCIDENT_M and abs(yaw_rad - self.yaws_rad[-1]) <= _COINCIDENT_YAW_RAD:
            return
        self.points.append(point)
        self.yaws_rad.append(yaw_rad)
        self.cruise_m_s.append(cruise_m_s)

    def speed_based_durations_s(self, settings: PathSettings) -> list[float]:
        """Segment times [s]: the slowest of horizontal (at the leg's cruise), vertical and yaw motion, at least 1 s."""
        out = []
        for (a, b), (yaw_a, yaw_b), cruise in zip(
            itertools.pairwise(self.points), itertools.pairwise(self.yaws_rad), self.cruise_m_s
        ):
            out.append(max(
                math.hypot(b[0] - a[0], b[1] - a[1]) / cruise,
                abs(b[2] - a[2]) / settings.vertical_speed_m_s,
                abs(yaw_b - yaw_a) / settings.yaw_rate_rad_s,
                _MIN_SEGMENT_S,
            ))
        if out:  # from rest and to rest (both for a single segment)
            out[0] *= _REST_FACTOR
            out[-1] *= _REST_FACTOR
        # Lengthen short segments next to long ones (forward then backward pass: both bounds hold).
        for i in range(1, len(out)):
            out[i] = max(out[i], out[i - 1] / _MAX_NEIGHBOUR_RATIO)
        for i in range(len(out) - 2, -1, -1):
            out[i] = max(out[i], out[i + 1] / _MAX_NEIGHBOUR_RATIO)
        return out


def _unwrap_near(yaw_rad: float, reference_rad: float) -> float:
    """``yaw_rad + 2 pi k`` nearest ``reference_rad``: keeps the yaw reference continuous.

    The step stays within [-pi, pi] in floating point, so numpy.unwrap in plan_minimum_snap
    leaves the knots as given (it would shift a step rounded to just over pi by 2 pi).
    """
    y = yaw_rad + math.tau * round((reference_rad - yaw_rad) / math.tau)
    while abs(y - reference_rad) > math.pi:
        y = math.nextafter(y, reference_rad)
    return y


def _finite_vec3(name: str, v: Sequence[float]) -> Vec3:
    if len(v) != 3 or not all(math.isfinite(c) for c in v):
        raise ValueError(f"{name} must be 3 finite numbers, got {v!r}")
    return Vec3(float(v[0]), float(v[1]), float(v[2]))


def _check_leg(leg: MissionLeg) -> None:
    where = f"mission leg {leg.seq} ({leg.kind.value})"
    if leg.position_m is not None:
        _finite_vec3(f"{where}: position_m", leg.position_m)
    elif leg.kind in (LegKind.WAYPOINT, LegKind.TAKEOFF, LegKind.LOITER):
        raise ValueError(f"{where} needs a position")
    if leg.roi_m is not None:
        _finite_vec3(f"{where}: roi_m", leg.roi_m)
    if leg.yaw_rad is not None and not math.isfinite(leg.yaw_rad):
        raise ValueError(f"{where}: yaw_rad must be finite or None, got {leg.yaw_rad!r}")
    if not (math.isfinite(leg.hold_s) and leg.hold_s >= 0.0):
        raise ValueError(f"{where}: hold_s must be finite and >= 0, got {leg.hold_s!r}")
    for name in ("acceptance_radius_m", "cruise_m_s"):
        value = getattr(leg, name)
        if value is not None and not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{where}: {name} must be finite and positive or None, got {value!r}")


def _resolve(leg: MissionLeg, previous_m: Vec3, home_z_m: float) -> Vec3:
    """The leg's point [m, ENU]; TAKEOFF: the top of the vertical climb above ``previous_m``."""
    p = leg.position_m
    if p is None:  # LAND in place, DELAY
        return previous_m
    z = home_z_m + p[2] if leg.alt_above_home else p[2]
    if leg.kind is LegKind.TAKEOFF:
        return Vec3(previous_m[0], previous_m[1], z)
    if leg.kind is LegKind.LAND:  # above the landing point; the LAND mode descends
        return Vec3(p[0], p[1], previous_m[2])
    return Vec3(p[0], p[1], z)


def _scaled_totals_s(durations_s: list[list[float]], total_duration_s: float) -> list[float]:
    """Each piece's speed-based total scaled so that they sum to ``total_duration_s`` [s]."""
    totals = [math.fsum(d) for d in durations_s]
    moving = [i for i, d in enumerate(durations_s) if d]
    if not moving:
        return totals
    scale = total_duration_s / math.fsum(totals)
    scaled = [t * scale for t in totals]
    # The last moving piece takes the rest: the sum is exact (a single piece gets total_duration_s itself).
    last = moving[-1]
    scaled[last] = total_duration_s - math.fsum(scaled[:last] + scaled[last + 1 :])
    return scaled


def plan_path(
    legs: Sequence[MissionLeg],
    start_position_m: Sequence[float],
    start_yaw_rad: float,
    home_m: Sequence[float],
    settings: PathSettings = PathSettings(),
) -> MissionPath:
    """The path from rest at ``start_position_m`` [m, ENU] and ``start_yaw_rad`` through ``legs``.

    Pieces (each a rest-to-rest minimum-snap trajectory, ``plan_minimum_snap``): consecutive
    waypoints form one piece; a leg with ``hold_s`` > 0 ends a piece and the path rests there for
    ``hold_s``; TAKEOFF climbs straight up from the point before it as a piece of its own, then
    (if it has a horizontal position, as PX4 flies it) goes on to it with the next waypoints.
    LAND ends the path above its point at the altitude before it (the LAND mode descends),
    RETURN ends it at the point before it (the RTL mode takes over), LOITER at its point (the vehicle
    stays there); later legs are not flown. DELAY rests ``hold_s`` where the path is. A leg with
    ``roi_m`` faces it (yaw at the leg's knot towards the point).
    ``home_m`` [m, ENU] resolves ``alt_above_home`` altitudes.

    Segment times: ``settings.total_duration_s`` == 0: each from the speeds, x 1.5 where a piece
    starts or stops, neighbours at most 1.5 apart (``_Piece.speed_based_durations_s``); > 0: the
    speed-based piece totals scaled to sum to it, shared within each piece by
    ``settings.allocation`` (a snap-optimal piece of more than ``SNAP_OPTIMAL_MAX_SEGMENTS`` segments: by its
    speed-based times scaled to its total instead, said in the path's ``notes``). Raises ValueError on bad input.
    """
    if not legs:
        raise ValueError("a mission path needs at least one leg")
    start = _finite_vec3("start_position_m", start_position_m)
    home = _finite_vec3("home_m", home_m)
    if not math.isfinite(start_yaw_rad):
        raise ValueError(f"start_yaw_rad must be finite, got {start_yaw_rad!r}")
    for leg in legs:
        _check_leg(leg)

    pieces = [_Piece([start], [start_yaw_rad])]
    # Per flown leg: (leg, point, piece index, knot index) of where the reference passes it.
    reached: list[tuple[MissionLeg, Vec3, int, int]] = []
    end_kind: LegKind | None = None
    previous, yaw = start, start_yaw_rad

    def close_piece() -> None:
        last = pieces[-1]
        if len(last.points) > 1 or last.hold_s > 0.0:
            pieces.append(_Piece([last.points[-1]], [last.yaws_rad[-1]]))

    for leg in legs:
        if leg.kind is LegKind.RETURN:
            reached.append((leg, previous, len(pieces) - 1, len(pieces[-1].points) - 1))
            end_kind = leg.kind
            break
        point = _resolve(leg, previous, home[2])
        if leg.roi_m is not None and math.hypot(leg.roi_m[0] - point[0], leg.roi_m[1] - point[1]) > _COINCIDENT_M:
            yaw = _unwrap_near(math.atan2(leg.roi_m[1] - point[1], leg.roi_m[0] - point[0]), yaw)
        elif leg.yaw_rad is not None:
            yaw = _unwrap_near(leg.yaw_rad, yaw)
        cruise = settings.cruise_m_s if leg.cruise_m_s is None else leg.cruise_m_s
        if leg.kind is LegKind.TAKEOFF:
            close_piece()
            pieces[-1].extend(point, yaw, cruise)
            close_piece()
            if leg.position_m is not None and not leg.alt_only:
                point = Vec3(leg.position_m[0], leg.position_m[1], point[2])
        pieces[-1].extend(point, yaw, cruise)
        reached.append((leg, point, len(pieces) - 1, len(pieces[-1].points) - 1))
        previous = pieces[-1].points[-1]  # the knot: a coincident leg may lie up to 1 cm from it
        if leg.kind in (LegKind.LAND, LegKind.LOITER):
            end_kind = leg.kind
            break
        if leg.hold_s > 0.0:
            pieces[-1].hold_s = leg.hold_s
            close_piece()

    durations = [p.speed_based_durations_s(settings) for p in pieces]
    piece_totals_s = _scaled_totals_s(durations, settings.total_duration_s) if settings.total_duration_s > 0.0 else None

    elements: list[tuple[float, MinimumSnapTrajectory | _Hold]] = []
    knot_times_s: list[list[float]] = []
    notes: list[str] = []
    t = 0.0
    for i, piece in enumerate(pieces):
        if durations[i]:
            bounded = (TimeAllocation(settings.allocation) is TimeAllocation.SNAP_OPTIMAL
                       and len(durations[i]) > SNAP_OPTIMAL_MAX_SEGMENTS)
            if piece_totals_s is not None and bounded:
                scale = piece_totals_s[i] / math.fsum(durations[i])
                notes.append(f"piece {i + 1}: {len(durations[i])} segments > {SNAP_OPTIMAL_MAX_SEGMENTS}: "
                             "speed-based segment times scaled to its share of the duration, not snap-optimal")
                trajectory = plan_minimum_snap(piece.points, piece.yaws_rad, None,
                                               segment_durations_s=[d * scale for d in durations[i]])
            elif piece_totals_s is not None:
                trajectory = plan_minimum_snap(piece.points, piece.yaws_rad, piece_totals_s[i], settings.allocation)
            else:
                trajectory = plan_minimum_snap(piece.points, piece.yaws_rad, None, segment_durations_s=durations[i])
            elements.append((t, trajectory))
            knot_times_s.append([t + k for k in trajectory.waypoint_times_s])
            t += trajectory.duration_s
        else:
            knot_times_s.append([t])
        if piece.hold_s > 0.0:
            elements.append((t, _Hold(_rest(piece.points[-1], piece.yaws_rad[-1]))))
            t += piece.hold_s

    passes = tuple(
        LegPass(
            seq=leg.seq,
            kind=leg.kind,
            position_m=point,
            acceptance_radius_m=settings.acceptance_radius_m
            if leg.acceptance_radius_m is None else leg.acceptance_radius_m,
            time_s=knot_times_s[piece][knot],
        )
        for leg, point, piece, knot in reached
    )
    last = pieces[-1]
    return MissionPath(
        elements,
        start=_rest(start, start_yaw_rad),
        end=_rest(last.points[-1], last.yaws_rad[-1]),
        duration_s=t,
        passes=passes,
        end_kind=end_kind,
        notes=tuple(notes),
    )


@dataclass(frozen=True)
class PlanRequest:
    """A mission path to be planned: :func:`plan_path`'s arguments as one value, numbered by the navigator that
    asks (``serial``), so that a plan delivered after a newer request (a mode change, a new mission, a speed
    change) is known stale and dropped. Pure and picklable: a planner process may run it (fcu/planner.py)."""

    serial: int
    legs: tuple[MissionLeg, ...]
    start_position_m: Vec3
    start_yaw_rad: float
    home_m: tuple[float, float, float]
    settings: PathSettings

    def plan(self) -> MissionPath:
        """The path (raises ValueError on bad input, as :func:`plan_path`)."""
        return plan_path(self.legs, self.start_position_m, self.start_yaw_rad, self.home_m, self.settings)


def leg_points_m(mission: Mission, home_m: Sequence[float]) -> tuple[tuple[int, Vec3], ...]:
    """(seq, ENU [m]) of each leg that names a point (altitudes above home resolved against ``home_m``):
    what a geofence feasibility check looks at. TAKEOFF without a position and LAND in place have none."""
    points = []
    for leg in mission.legs:
        p = leg.position_m
        if p is None or leg.alt_only:
            continue
        points.append((leg.seq, Vec3(p[0], p[1], home_m[2] + p[2] if leg.alt_above_home else p[2])))
    return tuple(points)
