"""Stored MISSION_ITEM(_INT)s -> the typed mission in ENU (PX4's ``parse_`` converters at the MAVLink edge).

Pure: no sockets, no clock. ``make_validator`` gives the mission protocol (:mod:`fcu.mavlink.mission_protocol`)
the check it runs when an upload completes; ``parse_mission`` turns the accepted items into
:class:`fcu.core.mission.Mission` legs in the local ENU frame (yaw in ENU rad, alt-above-home kept
relative so that the navigator resolves it against home when the mission starts).

Supported commands (MAV_CMD) and their params:
- NAV_WAYPOINT 16: p1 hold [s] >= 0, p2 acceptance radius [m] >= 0 (0 = NAV_ACC_RAD), p4 yaw [deg,
  NED heading] or NaN (keep the heading), x / y / z position.
- NAV_TAKEOFF 22: z altitude, p4 yaw; lat = lon = 0 (global frames): climb where the vehicle is.
- NAV_LAND 21: p4 yaw; lat = lon = 0 (global frames): land where the vehicle is.
- NAV_RETURN_TO_LAUNCH 20.
- DO_CHANGE_SPEED 178: p1 speed type 0 / 1 (air / ground: both the horizontal speed), p2 [m/s] in
  (0, 20], -1 = no change, -2 = back to the default (MPC_XY_CRUISE); applies to the legs after it.

Position frames (MAV_FRAME): GLOBAL 0 / GLOBAL_INT 5 (altitude AMSL), GLOBAL_RELATIVE_ALT 3 /
GLOBAL_RELATIVE_ALT_INT 6 (altitude above home), LOCAL_NED 1 / LOCAL_ENU 4 (metres from the local
origin). RETURN and DO_CHANGE_SPEED also accept MISSION 2.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.mission import LegKind, Mission, MissionLeg
from fcu.mavlink.mission_protocol import ItemError, MissionItem, MissionResult, Validator
from fcu.mavlink.vocabulary import GLOBAL_AMSL_FRAMES, GLOBAL_RELATIVE_ALT_FRAMES
from quadrotor.geodesy import GeoPoint, LocalFrame, enu_from_ned, yaw_enu_from_heading_ned_rad
from quadrotor.vec import Vec3

# MAV_CMD
NAV_WAYPOINT = 16
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
DO_CHANGE_SPEED = 178

_GEO_FRAMES = GLOBAL_AMSL_FRAMES | GLOBAL_RELATIVE_ALT_FRAMES  # terrain-relative altitude: not flown
_POSITION_FRAMES = _GEO_FRAMES | {mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_ENU}
_NAV_KINDS = {NAV_WAYPOINT: LegKind.WAYPOINT, NAV_TAKEOFF: LegKind.TAKEOFF, NAV_LAND: LegKind.LAND}
_OTHER_COMMANDS = frozenset({NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED})

# Sanity limits on a mission point: horizontal distance from the local origin, altitude (AMSL, above
# home or local up, as the frame says). A point beyond them is a typo, not a mission.
MAX_DISTANCE_M = 10_000.0
MIN_ALTITUDE_M, MAX_ALTITUDE_M = -100.0, 10_000.0
# DO_CHANGE_SPEED
MAX_SPEED_M_S = 20.0
_SPEED_TYPES = (0.0, 1.0)  # SPEED_TYPE_AIRSPEED, SPEED_TYPE_GROUNDSPEED
_SPEED_NO_CHANGE = -1.0
_SPEED_DEFAULT = -2.0

_Problem = tuple[MissionResult, str]


def make_validator(frame: LocalFrame) -> Validator:
    """The mission protocol's upload check for a vehicle whose local frame is ``frame``."""

    def validate(items: tuple[MissionItem, ...]) -> ItemError | None:
        return validate_items(items, frame)

    return validate


def validate_items(items: tuple[MissionItem, ...], frame: LocalFrame) -> ItemError | None:
    """The first item ``parse_mission`` cannot fly, with the MAV_MISSION_RESULT and a short message.

    Messages stay under 35 characters: they go out in a STATUSTEXT after the protocol's prefix.
    """
    for index, item in enumerate(items):
        problem = _item_problem(item.in_form(False), frame)
        if problem is not None:
            return ItemError(index, *problem)
    return None


def _item_problem(item: MissionItem, frame: LocalFrame) -> _Problem | None:
    """Why this item (legacy float form) is refused, or None."""
    command = item.command
    if command not in _NAV_KINDS and command not in _OTHER_COMMANDS:
        return MissionResult.UNSUPPORTED, f"unsupported command {command}"
    frames = _POSITION_FRAMES if command in _NAV_KINDS else _POSITION_FRAMES | {mavlink.MAV_FRAME_MISSION}
    if item.frame not in frames:
        return MissionResult.UNSUPPORTED_FRAME, f"unsupported frame {item.frame}"
    if command == NAV_RETURN_TO_LAUNCH:
        return None
    if command == DO_CHANGE_SPEED:
        return _speed_problem(item)
    if command == NAV_WAYPOINT:
        if not (math.isfinite(item.param1) and item.param1 >= 0.0):
            return MissionResult.INVALID_PARAM1, "hold time must be >= 0 s"
        if not (math.isfinite(item.param2) and item.param2 >= 0.0):
            return MissionResult.INVALID_PARAM2, "acceptance radius must be >= 0"
    if math.isinf(item.param4):
        return MissionResult.INVALID_PARAM4, "yaw must be finite or NaN"
    return _position_problem(item, frame)


def _speed_problem(item: MissionItem) -> _Problem | None:
    if item.param1 not in _SPEED_TYPES:
        return MissionResult.INVALID_PARAM1, "speed type must be 0 or 1"
    speed = item.param2
    if speed in (_SPEED_NO_CHANGE, _SPEED_DEFAULT) or 0.0 < speed <= MAX_SPEED_M_S:
        return None
    return MissionResult.INVALID_PARAM2, f"speed must be in (0, {MAX_SPEED_M_S:g}] m/s"


def _position_problem(item: MissionItem, frame: LocalFrame) -> _Problem | None:
    if not math.isfinite(item.x):
        return MissionResult.INVALID_PARAM5_X, "x / latitude not finite"
    if not math.isfinite(item.y):
        return MissionResult.INVALID_PARAM6_Y, "y / longitude not finite"
    if not math.isfinite(item.z):
        return MissionResult.INVALID_PARAM7, "altitude not finite"
    if item.frame in _GEO_FRAMES and not _is_here(item):
        if not -90.0 <= item.x <= 90.0:
            return MissionResult.INVALID_PARAM5_X, "latitude out of range"
        if not -180.0 <= item.y <= 180.0:
            return MissionResult.INVALID_PARAM6_Y, "longitude out of range"
    position, _ = _position_enu(item, frame)
    distance_m = math.hypot(position[0], position[1])
    if distance_m > MAX_DISTANCE_M:
        return MissionResult.INVALID, f"too far: {distance_m / 1000.0:.3g} km from origin"
    altitude_m = -item.z if item.frame == mavlink.MAV_FRAME_LOCAL_NED else item.z
    if altitude_m < MIN_ALTITUDE_M:
        return MissionResult.INVALID, f"altitude below {MIN_ALTITUDE_M:g} m"
    if altitude_m > MAX_ALTITUDE_M:
        return MissionResult.INVALID, f"altitude above {MAX_ALTITUDE_M:g} m"
    return None


def _is_here(item: MissionItem) -> bool:
    """TAKEOFF / LAND at lat = lon = 0 exactly in a global frame: where the vehicle is when it gets there."""
    return (item.command in (NAV_TAKEOFF, NAV_LAND) and item.frame in _GEO_FRAMES
            and item.x == 0.0 and item.y == 0.0)


def _position_enu(item: MissionItem, frame: LocalFrame) -> tuple[Vec3, bool]:
    """ENU [m] of a position item (legacy float form; "here": the origin's x, y) and whether z is above home."""
    x, y, z = item.x, item.y, item.z
    if item.frame == mavlink.MAV_FRAME_LOCAL_NED:
        return enu_from_ned((x, y, z)), False
    if item.frame == mavlink.MAV_FRAME_LOCAL_ENU:
        return Vec3(x, y, z), False
    origin = frame.origin
    lat_deg, lon_deg = (origin.lat_deg, origin.lon_deg) if _is_here(item) else (x, y)
    if item.frame in GLOBAL_RELATIVE_ALT_FRAMES:
        east, north, _ = frame.enu_from_geodetic(GeoPoint(lat_deg, lon_deg, origin.alt_amsl_m))
        return Vec3(east, north, z), True
    return frame.enu_from_geodetic(GeoPoint(lat_deg, lon_deg, z)), False


def parse_mission(items: tuple[MissionItem, ...], frame: LocalFrame) -> Mission:
    """The legs of items that ``validate_items`` accepted (anything else: behaviour undefined)."""
    legs: list[MissionLeg] = []
    cruise_m_s: float | None = None
    for seq, stored in enumerate(items):
        item = stored.in_form(False)
        if item.command == DO_CHANGE_SPEED:
            if item.param2 == _SPEED_DEFAULT:
                cruise_m_s = None
            elif item.param2 != _SPEED_NO_CHANGE:
                cruise_m_s = item.param2
            continue
        if item.command == NAV_RETURN_TO_LAUNCH:
            legs.append(MissionLeg(seq, LegKind.RETURN, None, cruise_m_s=cruise_m_s))
            continue
        kind = _NAV_KINDS[item.command]
        position, above_home = _position_enu(item, frame)
        here = _is_here(item)
        if here:  # LAND in place; TAKEOFF: only the altitude
            position = None if kind is LegKind.LAND else Vec3(0.0, 0.0, position[2])
        is_waypoint = kind is LegKind.WAYPOINT
        legs.append(MissionLeg(
            seq,
            kind,
            position,
            alt_above_home=above_home,
            alt_only=here and kind is LegKind.TAKEOFF,
            yaw_rad=None if math.isnan(item.param4) else yaw_enu_from_heading_ned_rad(math.radians(item.param4)),
            hold_s=item.param1 if is_waypoint else 0.0,
            acceptance_radius_m=item.param2 if is_waypoint and item.param2 > 0.0 else None,
            cruise_m_s=cruise_m_s,
        ))
    return Mission(tuple(legs), item_count=len(items))
