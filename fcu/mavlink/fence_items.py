"""Stored fence (mission type 1) and rally (mission type 2) items <-> the core's geofence and rally points.

Pure: no sockets, no clock. ``validate_fence`` / ``validate_rally`` are the mission protocol's upload
checks of those types (nothing is stored unless the whole upload passes); ``parse_fence`` and
``parse_rally`` turn accepted items into :class:`fcu.core.geofence.Geofence` areas and rally points in
the local ENU frame.

Items (MAV_CMD, as PX4's MavlinkMissionManager reads them, see
docs/field-notes.md "Geofence, rally points and the legacy form (PX4)"):
- NAV_FENCE_POLYGON_VERTEX_INCLUSION 5001 / _EXCLUSION 5002: param1 the polygon's vertex count, x / y
  one vertex (lat / lon). A polygon is that many consecutive items of one command, all with the same
  count. Fewer than 3 vertices is MAV_MISSION_ERROR (PX4's "Fence: too few vertices"), and so is a
  polygon that does not close (counts that disagree, the items running out or changing command
  before the count is reached).
- NAV_FENCE_CIRCLE_INCLUSION 5003 / _EXCLUSION 5004: param1 the radius [m] > 0, x / y the centre.
- NAV_RALLY_POINT 5100: x / y / z a safe point for the return (RTL_TYPE).
Frames: the global ones (relative or AMSL altitude, int or float; fences bound the horizontal position
only, so their altitude is not used). NaN or out-of-range latitude / longitude: INVALID_PARAM5_X /
INVALID_PARAM6_Y; a command of another type: UNSUPPORTED (a mission command in a fence upload, a
fence item in a rally upload).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.geofence import FenceArea, FenceCircle, FencePolygon
from fcu.mavlink.mission_protocol import ItemError, MissionItem, MissionResult
from fcu.mavlink.vocabulary import GLOBAL_AMSL_FRAMES, GLOBAL_RELATIVE_ALT_FRAMES
from quadrotor.geodesy import GeoPoint, LocalFrame

POLYGON_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
POLYGON_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
CIRCLE_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
RALLY_POINT = mavlink.MAV_CMD_NAV_RALLY_POINT
POLYGON_COMMANDS = frozenset({POLYGON_INCLUSION, POLYGON_EXCLUSION})
CIRCLE_COMMANDS = frozenset({CIRCLE_INCLUSION, CIRCLE_EXCLUSION})
FENCE_COMMANDS = POLYGON_COMMANDS | CIRCLE_COMMANDS
GEO_FRAMES = GLOBAL_AMSL_FRAMES | GLOBAL_RELATIVE_ALT_FRAMES
MAX_FENCE_RADIUS_M = 100_000.0  # a bigger circle is a typo


def _lat_lon_problem(item: MissionItem) -> tuple[MissionResult, str] | None:
    """NaN or out of range latitude / longitude (legacy float form), or None."""
    if item.frame not in GEO_FRAMES:
        return MissionResult.UNSUPPORTED_FRAME, f"unsupported frame {item.frame}"
    if not (math.isfinite(item.x) and -90.0 <= item.x <= 90.0):
        return MissionResult.INVALID_PARAM5_X, "latitude NaN or out of range"
    if not (math.isfinite(item.y) and -180.0 <= item.y <= 180.0):
        return MissionResult.INVALID_PARAM6_Y, "longitude NaN or out of range"
    return None


def validate_fence(items: tuple[MissionItem, ...]) -> ItemError | None:
    """The first fence item that cannot be stored, with the MAV_MISSION_RESULT and a short message."""
    index = 0
    while index < len(items):
        item = items[index].in_form(False)
        if item.command not in FENCE_COMMANDS:
            return ItemError(index, MissionResult.UNSUPPORTED, f"command {item.command} is not a fence item")
        problem = _lat_lon_problem(item)
        if problem is not None:
            return ItemError(index, *problem)
        if item.command in CIRCLE_COMMANDS:
            if not (math.isfinite(item.param1) and 0.0 < item.param1 <= MAX_FENCE_RADIUS_M):
                return ItemError(index, MissionResult.INVALID_PARAM1, "circle radius must be > 0 m")
            index += 1
            continue
        error = _polygon_error(items, index)
        if error is not None:
            return error
        index += int(item.param1)
    return None


def _polygon_error(items: tuple[MissionItem, ...], start: int) -> ItemError | None:
    """The polygon starting at ``start``: at least 3 vertices, all its items of one command and count."""
    first = items[start]
    count = first.param1
    if not (math.isfinite(count) and count == int(count) and count >= 3):
        return ItemError(start, MissionResult.ERROR, f"polygon needs 3+ vertices, got {count:g}")
    count = int(count)
    if start + count > len(items):
        return ItemError(len(items) - 1, MissionResult.ERROR, f"polygon of {count} does not close")
    for index in range(start + 1, start + count):
        vertex = items[index].in_form(False)
        if vertex.command != first.command or vertex.param1 != first.param1:
            return ItemError(index, MissionResult.ERROR, f"polygon of {count} does not close")
        problem = _lat_lon_problem(vertex)
        if problem is not None:
            return ItemError(index, *problem)
    return None


def validate_rally(items: tuple[MissionItem, ...]) -> ItemError | None:
    """The first rally item that cannot be stored."""
    for index, stored in enumerate(items):
        item = stored.in_form(False)
        if item.command != RALLY_POINT:
            return ItemError(index, MissionResult.UNSUPPORTED, f"command {item.command} is not a rally point")
        problem = _lat_lon_problem(item)
        if problem is None and not math.isfinite(item.z):
            problem = MissionResult.INVALID_PARAM7, "altitude not finite"
        if problem is not None:
            return ItemError(index, *problem)
    return None


def _east_north(item: MissionItem, frame: LocalFrame) -> tuple[float, float]:
    east, north, _ = frame.enu_from_geodetic(GeoPoint(item.x, item.y, frame.origin.alt_amsl_m))
    return east, north


def parse_fence(items: tuple[MissionItem, ...], frame: LocalFrame) -> tuple[FenceArea, ...]:
    """The areas of fence items that ``validate_fence`` accepted, in upload order."""
    areas: list[FenceArea] = []
    index = 0
    while index < len(items):
        item = items[index].in_form(False)
        if item.command in CIRCLE_COMMANDS:
            areas.append(FenceCircle(_east_north(item, frame), item.param1, item.command == CIRCLE_INCLUSION))
            index += 1
            continue
        count = int(item.param1)
        vertices = tuple(_east_north(items[i].in_form(False), frame) for i in range(index, index + count))
        areas.append(FencePolygon(vertices, item.command == POLYGON_INCLUSION))
        index += count
    return tuple(areas)


def parse_rally(items: tuple[MissionItem, ...], frame: LocalFrame) -> tuple[tuple[float, float], ...]:
    """The rally points (east, north [m]) of accepted rally items. Their altitude is not used: the return
    climbs and lands relative to the ground (flat here, at home's height), as RTL_RETURN_ALT says."""
    return tuple(_east_north(item.in_form(False), frame) for item in items)
