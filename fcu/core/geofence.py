"""The geofence: polygons and circles in the local ENU frame, and the distance limits from home (PX4's Geofence).

Pure: no MAVLink, no clock. The MAVLink edge turns the uploaded fence items (mission type 1) into a
:class:`Geofence`; the autopilot asks :meth:`Geofence.breach` at every position tick and the supervisor
acts on the answer (GF_ACTION); the mission feasibility check asks :meth:`Geofence.breach` of each
mission point before a mission may start.

As PX4's ``Geofence::isInsidePolygonOrCircle``: a position is inside the fence when it is inside at
least one inclusion area (if there are any) and outside every exclusion area; areas bound the
horizontal position only (PX4 flies a 2-D fence; the vertical limit is GF_MAX_VER_DIST). Besides the
areas, GF_MAX_HOR_DIST bounds the horizontal distance from home and GF_MAX_VER_DIST the height above
home (0 disables either, as in PX4).

Frames and units: ENU [m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class FencePolygon:
    """A polygon of at least 3 vertices (east, north [m]), closed implicitly (last vertex to first)."""

    vertices_m: tuple[Vec2, ...]
    inclusion: bool = True

    def __post_init__(self) -> None:
        if len(self.vertices_m) < 3:
            raise ValueError(f"a fence polygon needs at least 3 vertices, got {len(self.vertices_m)}")
        if not all(len(v) == 2 and math.isfinite(v[0]) and math.isfinite(v[1]) for v in self.vertices_m):
            raise ValueError("fence polygon vertices must be finite (east, north) pairs")

    def contains(self, east_m: float, north_m: float) -> bool:
        """Inside by the even-odd rule (ray casting towards +east), as PX4's insidePolygon."""
        inside = False
        vertices = self.vertices_m
        for i, (x1, y1) in enumerate(vertices):
            x0, y0 = vertices[i - 1]
            if (y1 > north_m) != (y0 > north_m):
                crossing_east_m = x0 + (north_m - y0) * (x1 - x0) / (y1 - y0)
                if east_m < crossing_east_m:
                    inside = not inside
        return inside


@dataclass(frozen=True)
class FenceCircle:
    """A circle of ``radius_m`` > 0 around ``center_m`` (east, north [m])."""

    center_m: Vec2
    radius_m: float
    inclusion: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.center_m[0]) and math.isfinite(self.center_m[1])):
            raise ValueError("fence circle centre must be finite")
        if not (math.isfinite(self.radius_m) and self.radius_m > 0.0):
            raise ValueError(f"fence circle radius must be finite and > 0, got {self.radius_m!r}")

    def contains(self, east_m: float, north_m: float) -> bool:
        return math.hypot(east_m - self.center_m[0], north_m - self.center_m[1]) <= self.radius_m


FenceArea = FencePolygon | FenceCircle


class BreachKind(Enum):
    """Which limit a position breaks (the first found, in this order)."""

    MAX_HORIZONTAL_DISTANCE = "beyond GF_MAX_HOR_DIST from home"
    MAX_VERTICAL_DISTANCE = "above GF_MAX_VER_DIST over home"
    OUTSIDE_INCLUSION = "outside the inclusion fence"
    INSIDE_EXCLUSION = "inside an exclusion fence"


class Breach(NamedTuple):
    """A broken limit: its kind and, for an exclusion area, the area's index in :attr:`Geofence.areas`."""

    kind: BreachKind
    area_index: int | None = None

    def describe(self) -> str:
        return self.kind.value if self.area_index is None else f"{self.kind.value} {self.area_index}"


@dataclass(frozen=True)
class Geofence:
    """The uploaded areas and the distance limits (GF_MAX_HOR_DIST, GF_MAX_VER_DIST [m]; 0 = off)."""

    areas: tuple[FenceArea, ...] = ()
    max_horizontal_distance_m: float = 0.0
    max_vertical_distance_m: float = 0.0

    @property
    def enabled(self) -> bool:
        """Anything to check at all."""
        return bool(self.areas) or self.max_horizontal_distance_m > 0.0 or self.max_vertical_distance_m > 0.0

    def breach(self, position_m: Vec3, home_m: Vec3) -> Breach | None:
        """The limit ``position_m`` breaks (ENU [m]), or None when it is inside the fence."""
        east, north, up = position_m
        if self.max_horizontal_distance_m > 0.0 and \
                math.hypot(east - home_m[0], north - home_m[1]) > self.max_horizontal_distance_m:
            return Breach(BreachKind.MAX_HORIZONTAL_DISTANCE)
        if self.max_vertical_distance_m > 0.0 and up - home_m[2] > self.max_vertical_distance_m:
            return Breach(BreachKind.MAX_VERTICAL_DISTANCE)
        has_inclusion = inside_inclusion = False
        for index, area in enumerate(self.areas):
            inside = area.contains(east, north)
            if area.inclusion:
                has_inclusion = True
                inside_inclusion |= inside
            elif inside:
                return Breach(BreachKind.INSIDE_EXCLUSION, index)
        if has_inclusion and not inside_inclusion:
            return Breach(BreachKind.OUTSIDE_INCLUSION)
        return None


class FenceBreached(NamedTuple):
    """Event: the vehicle in the air left the fence (the supervisor takes GF_ACTION; the edge says so)."""

    breach: Breach
    action: str  # GF_ACTION's label, for the text


def nearest_point(position_m: Vec3, candidates_m: tuple[Vec3, ...]) -> Vec3 | None:
    """The candidate nearest ``position_m`` horizontally (the first of equals), None without candidates.
    RTL_TYPE's "closest safe point" (home or a rally point)."""
    best: Vec3 | None = None
    best_m = math.inf
    for point in candidates_m:
        distance_m = math.hypot(point[0] - position_m[0], point[1] - position_m[1])
        if distance_m < best_m:
            best, best_m = point, distance_m
    return best


def first_mission_breach(points_m: tuple[tuple[int, Vec3], ...], fence: Geofence, home_m: Vec3) -> tuple[int, Breach] | None:
    """PX4's geofence feasibility check: the first (item seq, breach) of mission points (seq, ENU [m]) outside
    the fence, or None. Only with fence areas or limits (an empty fence admits everything)."""
    if not fence.enabled:
        return None
    for seq, point in points_m:
        breach = fence.breach(point, home_m)
        if breach is not None:
            return seq, breach
    return None
