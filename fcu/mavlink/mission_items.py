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

- NAV_LOITER_TIME 19: p1 time [s] >= 0 at the position (a waypoint with that hold).
- NAV_LOITER_UNLIM 17: fly to the position and hold there, the mission staying active (PX4 loiters).
- NAV_DELAY 93: p1 delay [s] >= 0 where the vehicle is (the time-of-day form, p1 = -1, is refused).
- DO_JUMP 177: p1 the item to jump to (an item of the mission other than the jump), p2 how many times
  (>= 0; PX4's repeat count). The jumps are unrolled when parsing, as PX4 flies them (each jump taken
  p2 times, then passed), into at most ``MAX_FLOWN_LEGS`` legs.
- DO_SET_ROI 201 (p1 MAV_ROI_LOCATION 3 with x / y / z, or MAV_ROI_NONE 0), DO_SET_ROI_LOCATION 195,
  DO_SET_ROI_NONE 197: the legs after it face the point (the yaw at each leg is towards it) until
  cleared.
- Camera and gimbal items (``CAMERA_AND_GIMBAL_COMMANDS``: mount, gimbal manager, image and video
  capture, trigger distance and interval, digicam, camera mode / zoom / focus): accepted and reported
  reached in their turn, with no effect (the vehicle has no camera), as PX4 accepts them.

Position frames (MAV_FRAME): GLOBAL 0 / GLOBAL_INT 5 (altitude AMSL), GLOBAL_RELATIVE_ALT 3 /
GLOBAL_RELATIVE_ALT_INT 6 (altitude above home), LOCAL_NED 1 / LOCAL_ENU 4 (metres from the local
origin). RETURN, DELAY, DO_JUMP, ROI_NONE, DO_CHANGE_SPEED and the camera items also accept
MISSION 2. Fence and rally commands in a mission are MAV_MISSION_ERROR, as in PX4.

``make_validator`` checks the upload of each mission type: missions here, fence and rally items in
:mod:`fcu.mavlink.fence_items`.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.mission import LegKind, Mission, MissionLeg
from fcu.mavlink.fence_items import FENCE_COMMANDS, RALLY_POINT, validate_fence, validate_rally
from fcu.mavlink.mission_protocol import ItemError, MissionItem, MissionResult, Validator
from fcu.mavlink.vocabulary import GLOBAL_AMSL_FRAMES, GLOBAL_RELATIVE_ALT_FRAMES, MissionType
from quadrotor.geodesy import GeoPoint, LocalFrame, enu_from_ned, yaw_enu_from_heading_ned_rad
from quadrotor.vec import Vec3

# MAV_CMD
NAV_WAYPOINT = 16
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_LOITER_UNLIM = 17
NAV_LOITER_TIME = 19
NAV_DELAY = 93
DO_CHANGE_SPEED = 178
DO_JUMP = 177
DO_SET_ROI_LOCATION = 195
DO_SET_ROI_NONE = 197
DO_SET_ROI = 201
MAV_ROI_NONE, MAV_ROI_LOCATION = 0, 3
# Accepted and passed with no effect: this vehicle has no camera or gimbal (PX4 accepts them in missions).
CAMERA_AND_GIMBAL_COMMANDS = frozenset({
    mavlink.MAV_CMD_DO_DIGICAM_CONTROL, mavlink.MAV_CMD_DO_MOUNT_CONFIGURE, mavlink.MAV_CMD_DO_MOUNT_CONTROL,
    mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST, mavlink.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL,
    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
    mavlink.MAV_CMD_IMAGE_START_CAPTURE, mavlink.MAV_CMD_IMAGE_STOP_CAPTURE,
    mavlink.MAV_CMD_VIDEO_START_CAPTURE, mavlink.MAV_CMD_VIDEO_STOP_CAPTURE,
    mavlink.MAV_CMD_SET_CAMERA_MODE, mavlink.MAV_CMD_SET_CAMERA_ZOOM, mavlink.MAV_CMD_SET_CAMERA_FOCUS,
})
MAX_FLOWN_LEGS = 10_000  # DO_JUMP repeats unrolled beyond this: refused (a typo in a repeat count)

_GEO_FRAMES = GLOBAL_AMSL_FRAMES | GLOBAL_RELATIVE_ALT_FRAMES  # terrain-relative altitude: not flown
_POSITION_FRAMES = _GEO_FRAMES | {mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_ENU}
_NAV_KINDS = {NAV_WAYPOINT: LegKind.WAYPOINT, NAV_TAKEOFF: LegKind.TAKEOFF, NAV_LAND: LegKind.LAND,
              NAV_LOITER_TIME: LegKind.WAYPOINT, NAV_LOITER_UNLIM: LegKind.LOITER}
_ROI_AT_POINT = frozenset({DO_SET_ROI, DO_SET_ROI_LOCATION})
_OTHER_COMMANDS = frozenset({NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED, NAV_DELAY, DO_JUMP, DO_SET_ROI_NONE}
                            | _ROI_AT_POINT | CAMERA_AND_GIMBAL_COMMANDS)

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
    """The mission protocol's upload check for a vehicle whose local frame is ``frame``, per mission type
    (the items of one upload share it)."""

    def validate(items: tuple[MissionItem, ...]) -> ItemError | None:
        mission_type = items[0].mission_type if items else MissionType.MISSION
        if mission_type == MissionType.FENCE:
            return validate_fence(items)
        if mission_type == MissionType.RALLY:
            return validate_rally(items)
        return validate_items(items, frame)

    return validate


def validate_items(items: tuple[MissionItem, ...], frame: LocalFrame) -> ItemError | None:
    """The first item ``parse_mission`` cannot fly, with the MAV_MISSION_RESULT and a short message.

    Messages stay under 35 characters: they go out in a STATUSTEXT after the protocol's prefix.
    """
    for index, item in enumerate(items):
        problem = _item_problem(item.in_form(False), frame)
        if problem is None and item.command == DO_JUMP:
            problem = _jump_problem(item.in_form(False), index, len(items))
        if problem is not None:
            return ItemError(index, *problem)
    if len(flown_order(items)) > MAX_FLOWN_LEGS:
        return ItemError(0, MissionResult.NO_SPACE, f"jumps fly over {MAX_FLOWN_LEGS} items")
    return None


def _jump_problem(item: MissionItem, index: int, count: int) -> _Problem | None:
    target, repeat = item.param1, item.param2
    if not (math.isfinite(target) and target == int(target) and 0 <= target < count and target != index):
        return MissionResult.INVALID_PARAM1, f"jump to a missing item {target:g}"
    if not (math.isfinite(repeat) and repeat == int(repeat) and repeat >= 0):
        return MissionResult.INVALID_PARAM2, "repeat count must be >= 0"
    return None


def flown_order(items: tuple[MissionItem, ...], limit: int = MAX_FLOWN_LEGS + 1) -> list[int]:
    """The item indices in the order they are flown, DO_JUMPs taken (PX4: each jump ``p2`` times, then
    passed); at most ``limit`` of them. The jumps themselves are in it, each time they are passed or taken."""
    order: list[int] = []
    taken = [0] * len(items)
    index = 0
    while index < len(items) and len(order) < limit:
        order.append(index)
        item = items[index]
        if item.command == DO_JUMP and taken[index] < int(item.param2):
            taken[index] += 1
            index = int(item.param1)
            continue
        index += 1
    return order


def _item_problem(item: MissionItem, frame: LocalFrame) -> _Problem | None:
    """Why this item (legacy float form) is refused, or None."""
    command = item.command
    if command in FENCE_COMMANDS or command == RALLY_POINT:  # PX4: a fence or rally item in a mission
        return MissionResult.ERROR, f"fence/rally item {command} in mission"
    if command not in _NAV_KINDS and command not in _OTHER_COMMANDS:
        return MissionResult.UNSUPPORTED, f"unsupported command {command}"
    at_point = command in _NAV_KINDS or command == DO_SET_ROI_LOCATION or (
        command == DO_SET_ROI and item.param1 == MAV_ROI_LOCATION)
    frames = _POSITION_FRAMES if at_point else _POSITION_FRAMES | {mavlink.MAV_FRAME_MISSION}
    if item.frame not in frames:
        return MissionResult.UNSUPPORTED_FRAME, f"unsupported frame {item.frame}"
    if command in (NAV_RETURN_TO_LAUNCH, DO_JUMP, DO_SET_ROI_NONE) or command in CAMERA_AND_GIMBAL_COMMANDS:
        return None
    if command == DO_CHANGE_SPEED:
        return _speed_problem(item)
    if command == NAV_DELAY:
        if not (math.isfinite(item.param1) and item.param1 >= 0.0):
            return MissionResult.INVALID_PARAM1, "delay must be >= 0 s"
        return None
    if command == DO_SET_ROI and item.param1 not in (MAV_ROI_NONE, MAV_ROI_LOCATION):
        return MissionResult.INVALID_PARAM1, "ROI mode must be 0 or 3"
    if command == DO_SET_ROI and item.param1 == MAV_ROI_NONE:
        return None
    if command in _ROI_AT_POINT:
        return _position_problem(item, frame)
    if command == NAV_LOITER_TIME and not (math.isfinite(item.param1) and item.param1 >= 0.0):
        return MissionResult.INVALID_PARAM1, "loiter time must be >= 0 s"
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
    """The legs of items that ``validate_items`` accepted (anything else: behaviour undefined), in the
    order they are flown (DO_JUMPs unrolled: a leg may come more than once, with its item's seq)."""
    legs: list[MissionLeg] = []
    cruise_m_s: float | None = None
    roi_m: Vec3 | None = None
    for seq in flown_order(items):
        item = items[seq].in_form(False)
        command = item.command
        if command == DO_CHANGE_SPEED:
            if item.param2 == _SPEED_DEFAULT:
                cruise_m_s = None
            elif item.param2 != _SPEED_NO_CHANGE:
                cruise_m_s = item.param2
            continue
        if command == DO_SET_ROI_NONE or (command == DO_SET_ROI and item.param1 == MAV_ROI_NONE):
            roi_m = None
            continue
        if command in _ROI_AT_POINT:
            roi_m = _roi_point(item, frame)
            continue
        if command == NAV_RETURN_TO_LAUNCH:
            legs.append(MissionLeg(seq, LegKind.RETURN, None, cruise_m_s=cruise_m_s))
            continue
        if command == NAV_DELAY:
            legs.append(MissionLeg(seq, LegKind.DELAY, None, hold_s=item.param1, cruise_m_s=cruise_m_s, roi_m=roi_m))
            continue
        if command not in _NAV_KINDS:  # DO_JUMP (unrolled above), camera and gimbal items: nothing to fly
            continue
        kind = _NAV_KINDS[command]
        position, above_home = _position_enu(item, frame)
        here = _is_here(item)
        if here:  # LAND in place; TAKEOFF: only the altitude
            position = None if kind is LegKind.LAND else Vec3(0.0, 0.0, position[2])
        holds = command in (NAV_WAYPOINT, NAV_LOITER_TIME)
        has_yaw = command != NAV_LOITER_TIME and not math.isnan(item.param4)  # LOITER_TIME's p4 is no yaw
        legs.append(MissionLeg(
            seq,
            kind,
            position,
            alt_above_home=above_home,
            alt_only=here and kind is LegKind.TAKEOFF,
            yaw_rad=yaw_enu_from_heading_ned_rad(math.radians(item.param4)) if has_yaw else None,
            hold_s=item.param1 if holds else 0.0,
            acceptance_radius_m=item.param2 if command == NAV_WAYPOINT and item.param2 > 0.0 else None,
            cruise_m_s=cruise_m_s,
            roi_m=roi_m,
        ))
    return Mission(tuple(legs), item_count=len(items))


def _roi_point(item: MissionItem, frame: LocalFrame) -> Vec3:
    """Where an ROI item points (only its horizontal position is used: the yaw turns towards it)."""
    return _position_enu(item, frame)[0]
