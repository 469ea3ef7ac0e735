"""The MAVLink vocabulary the autopilot's edge and the ground station share, written once.

Pure: pymavlink's generated constants, no sockets, no clocks. Everything here is something both
sides must agree on bit for bit, so the autopilot (:mod:`fcu.mavlink`) and the ground-station
client (:mod:`gcs_tools.client`) import it from here instead of each writing its own:

- results: :class:`MavResult` (COMMAND_ACK.result), :class:`MissionResult` (MISSION_ACK.type),
  :class:`MissionType`, :class:`MavLandedState` (EXTENDED_SYS_STATE.landed_state);
- MAV_FRAME groups: which frames carry latitude / longitude, which local metres, which altitude;
- the INT wire form of x / y (MISSION_ITEM_INT, COMMAND_INT): degrees x 1e7, local metres x 1e4;
- PX4's custom modes (:class:`Px4Mode`: main and sub mode <-> HEARTBEAT.custom_mode, their names)
  and the MAV_MODE_FLAG bits PX4 sets with them (:func:`px4_base_mode`);
- PX4's arm / disarm force magic, 21196;
- parameter values in the float field of PARAM_VALUE / PARAM_SET: PX4's bytewise encoding and the
  C cast (:class:`ParamEncoding`, :func:`encode_param`, :func:`decode_param`);
- STATUSTEXT's text length (longer texts go in chunks), char[N] fields as text;
- AUTOPILOT_VERSION as PX4 fills it: the version packed into a uint32, the git hash into the
  custom-version bytes.

Where a ground station sees a number, PX4's meaning of it is the one used (the emulated autopilot
announces itself as PX4).
"""

from __future__ import annotations

import math
import struct
from enum import IntEnum
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

# ---- results and states -------------------------------------------------------------------------


class MavResult(IntEnum):
    """MAV_RESULT (COMMAND_ACK.result)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6
    COMMAND_LONG_ONLY = 7
    COMMAND_INT_ONLY = 8
    UNSUPPORTED_MAV_FRAME = 9


class MissionResult(IntEnum):
    """MAV_MISSION_RESULT (MISSION_ACK.type)."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class MissionType(IntEnum):
    """MAV_MISSION_TYPE."""

    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255  # only meaningful in MISSION_CLEAR_ALL


class MavLandedState(IntEnum):
    """MAV_LANDED_STATE (EXTENDED_SYS_STATE.landed_state)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


def enum_name(enum_cls: type[IntEnum], value: int) -> str:
    """The member's name of ``value`` (e.g. ``DENIED``), or the number when the enum has none."""
    try:
        return enum_cls(value).name
    except ValueError:
        return str(value)


# ---- frames and the INT wire form of x / y ---------------------------------------------------------

# Altitude above mean sea level / above home / above terrain; x / y are latitude / longitude [deg].
GLOBAL_AMSL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})
GLOBAL_RELATIVE_ALT_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
GLOBAL_TERRAIN_ALT_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
GLOBAL_FRAMES = GLOBAL_AMSL_FRAMES | GLOBAL_RELATIVE_ALT_FRAMES | GLOBAL_TERRAIN_ALT_FRAMES
# x / y are metres.
LOCAL_FRAMES = frozenset({mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_ENU, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                          mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_LOCAL_FRD,
                          mavlink.MAV_FRAME_LOCAL_FLU})

INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
_DEGREES_SCALE = 1e7  # *_INT latitude / longitude: degrees x 1e7
_METRES_SCALE = 1e4  # *_INT local x / y: metres x 1e4


def xy_scale(frame: int) -> float:
    """How MISSION_ITEM_INT / COMMAND_INT scale x / y in ``frame``: 1e7 for degrees, 1e4 for local
    metres, 1 for anything else (frame MISSION: x / y are plain param5 / param6)."""
    if frame in GLOBAL_FRAMES:
        return _DEGREES_SCALE
    if frame in LOCAL_FRAMES:
        return _METRES_SCALE
    return 1.0


def _to_int32(value: float, scale: float, non_finite: int) -> int:
    if not math.isfinite(value):
        return non_finite
    return max(INT32_MIN, min(INT32_MAX, round(value * scale)))


def int_xy(frame: int, x: float, y: float) -> tuple[int, int]:
    """A mission item's x / y [deg or m] as MISSION_ITEM_INT carries them: scaled, rounded and clamped to
    int32. int32 has no NaN: a non-finite value becomes 0 (a validator that cares refuses such items)."""
    scale = xy_scale(frame)
    return _to_int32(x, scale, 0), _to_int32(y, scale, 0)


def float_xy(frame: int, x: int | float, y: int | float) -> tuple[float, float]:
    """MISSION_ITEM_INT's x / y back in degrees or metres (the inverse of :func:`int_xy`)."""
    scale = xy_scale(frame)
    return x / scale, y / scale


def command_int_xy(frame: int, x: float, y: float) -> tuple[int, int]:
    """COMMAND_INT's x / y [deg or m]: as a mission item's, but a non-finite value is "not set", INT32_MAX."""
    scale = xy_scale(frame)
    return _to_int32(x, scale, INT32_MAX), _to_int32(y, scale, INT32_MAX)


# ---- PX4 custom modes -----------------------------------------------------------------------------


class Px4MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE (``px4_custom_mode.h``)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO: the sub modes of AUTO."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3  # "Hold"
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


class Px4Mode(NamedTuple):
    """A PX4 flight mode: main mode and sub mode. PX4 packs them into HEARTBEAT.custom_mode as
    ``(main << 16) | (sub << 24)`` (``px4_custom_mode.h``: a union of ``uint16 reserved, uint8 main_mode,
    uint8 sub_mode`` over a little-endian uint32); DO_SET_MODE carries them as param2 and param3."""

    main: int
    sub: int = 0

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode:
        return cls((int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF)

    @property
    def custom_mode(self) -> int:
        return ((int(self.main) & 0xFF) << 16) | ((int(self.sub) & 0xFF) << 24)

    @property
    def name(self) -> str:
        """E.g. ``AUTO.MISSION``, ``POSCTL``; numbers where PX4 has no name."""
        main = enum_name(Px4MainMode, self.main)
        if self.main == Px4MainMode.AUTO:
            return f"{main}.{enum_name(Px4AutoSubMode, self.sub)}"
        if self.main == Px4MainMode.POSCTL and self.sub == PX4_SUB_MODE_POSCTL_ORBIT:
            return f"{main}.ORBIT"
        return main if self.sub == 0 else f"{main}.{self.sub}"


PX4_POSCTL = Px4Mode(Px4MainMode.POSCTL)
PX4_ALTCTL = Px4Mode(Px4MainMode.ALTCTL)
PX4_STABILIZED = Px4Mode(Px4MainMode.STABILIZED)
PX4_MANUAL = Px4Mode(Px4MainMode.MANUAL)  # also how PX4 announces flight termination
PX4_SUB_MODE_POSCTL_ORBIT = 1  # PX4_CUSTOM_SUB_MODE_POSCTL_ORBIT (px4_custom_mode.h)
PX4_ORBIT = Px4Mode(Px4MainMode.POSCTL, PX4_SUB_MODE_POSCTL_ORBIT)
PX4_OFFBOARD = Px4Mode(Px4MainMode.OFFBOARD)
PX4_READY = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.READY)
PX4_TAKEOFF = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF)
PX4_LOITER = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
PX4_MISSION = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.MISSION)
PX4_RTL = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.RTL)
PX4_LAND = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND)
PX4_FOLLOW_TARGET = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.FOLLOW_TARGET)

# The HEARTBEAT.base_mode flags PX4 sets with each main mode (``get_mavlink_navigation_mode`` in
# ``mavlink_messages.cpp``, for a multicopter), besides CUSTOM_MODE_ENABLED always and SAFETY_ARMED when armed.
_MANUAL_INPUT = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
_STABILIZE = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
_AUTO_FLAGS = mavlink.MAV_MODE_FLAG_AUTO_ENABLED | _STABILIZE | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
_PX4_MAIN_MODE_FLAGS = {
    Px4MainMode.MANUAL: _MANUAL_INPUT | _STABILIZE,
    Px4MainMode.ACRO: _MANUAL_INPUT,
    Px4MainMode.STABILIZED: _MANUAL_INPUT | _STABILIZE,
    Px4MainMode.ALTCTL: _MANUAL_INPUT | _STABILIZE,
    Px4MainMode.POSCTL: _MANUAL_INPUT | _STABILIZE | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED,
    Px4MainMode.AUTO: _AUTO_FLAGS,
    Px4MainMode.OFFBOARD: _AUTO_FLAGS,
}


def px4_base_mode(main_mode: int, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4 sends it in ``main_mode``."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _PX4_MAIN_MODE_FLAGS.get(main_mode, 0)
    return flags | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)


def is_custom_mode(base_mode: int) -> bool:
    """The base mode says "custom_mode (PX4's modes) is meaningful" (DO_SET_MODE param1, HEARTBEAT)."""
    return bool(int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


def is_armed(base_mode: int) -> bool:
    return bool(int(base_mode) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


# MAV_CMD_COMPONENT_ARM_DISARM param2: arm without the pre-arm checks, or disarm even in the air (PX4).
FORCE_ARM_DISARM_MAGIC = 21196

# ---- parameter values -----------------------------------------------------------------------------


class ParamEncoding(IntEnum):
    """How integer parameters travel in the float field of PARAM_VALUE / PARAM_SET."""

    C_CAST = 0  # the number cast to float (ArduPilot; MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
    BYTEWISE = 1  # the integer's bytes in the float's bytes (PX4; MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)


# MAV_PARAM_TYPE of the integer types up to 32 bits -> struct format of their bytes (little-endian).
_INT_PARAM_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


def float32(value: float) -> float:
    """``value`` rounded to float32, as a Python float (what MAVLink's float fields carry); beyond
    float32's range, the infinity a float32 cast gives."""
    try:
        return struct.unpack("<f", struct.pack("<f", value))[0]
    except OverflowError:
        return math.copysign(math.inf, value)


def same_float(a: float, b: float) -> bool:
    """Two float fields say the same: equal, or both NaN (MAVLink's "not set", which ``==`` never matches)."""
    return a == b or (math.isnan(a) and math.isnan(b))


def encode_param(value: float, param_type: int, encoding: ParamEncoding) -> float:
    """The float32 field that carries ``value`` of MAV_PARAM_TYPE ``param_type``. A non-integer value
    for an integer type is sent cast, bytewise or not: there are no bits for it (the autopilot refuses
    it). ValueError when an integer does not fit the type."""
    fmt = _INT_PARAM_FORMATS.get(param_type)
    if fmt is None or encoding is ParamEncoding.C_CAST or not float(value).is_integer():
        return float32(float(value))
    size = struct.calcsize(fmt)
    try:
        raw = struct.pack(fmt, int(value)) + b"\x00" * (4 - size)
    except struct.error:
        raise ValueError(f"{value!r} does not fit MAV_PARAM_TYPE {param_type}") from None
    return struct.unpack("<f", raw)[0]


def decode_param(raw_value: float, param_type: int, encoding: ParamEncoding) -> float:
    """The value a PARAM_VALUE / PARAM_SET float field means: integer types decoded per ``encoding``
    (an integral float), floats as they are."""
    fmt = _INT_PARAM_FORMATS.get(param_type)
    if fmt is None or encoding is ParamEncoding.C_CAST:
        return raw_value
    size = struct.calcsize(fmt)
    return float(struct.unpack(fmt, struct.pack("<f", raw_value)[:size])[0])


# ---- text ---------------------------------------------------------------------------------------

STATUSTEXT_TEXT_LEN = 50  # STATUSTEXT.text is char[50]: a longer text goes in chunks sharing an id (MAVLink 2)


def text_field(field: Any) -> str:
    """A char[N] field as text (pymavlink gives str or bytes, NUL-padded or not)."""
    if isinstance(field, bytes):
        field = field.decode("utf-8", "replace")
    return str(field).split("\x00", 1)[0]


# ---- AUTOPILOT_VERSION --------------------------------------------------------------------------


class FirmwareType(IntEnum):
    """FIRMWARE_VERSION_TYPE, the low byte of a packed version (PX4's FIRMWARE_TYPE in ``version.c``)."""

    DEV = 0
    ALPHA = 64
    BETA = 128
    RC = 192
    OFFICIAL = 255  # a release


def pack_sw_version(major: int, minor: int, patch: int, firmware_type: FirmwareType) -> int:
    """AUTOPILOT_VERSION.flight_sw_version as PX4 packs it: ``major.minor.patch`` and the type, one byte each
    from the most significant (``version_tag_to_number``)."""
    return ((major & 0xFF) << 24) | ((minor & 0xFF) << 16) | ((patch & 0xFF) << 8) | int(firmware_type)


def unpack_sw_version(packed: int) -> tuple[int, int, int, int]:
    """(major, minor, patch, FIRMWARE_VERSION_TYPE) of a packed version."""
    return (packed >> 24) & 0xFF, (packed >> 16) & 0xFF, (packed >> 8) & 0xFF, packed & 0xFF


_GIT_HASH_DIGITS = 16  # PX4_GIT_VERSION_BINARY: the first 16 hex digits of the commit, as a uint64
_GIT_HASH_KEPT = 0xFFFF_FFFF_FF00_0000  # of which PX4 sends the top five bytes (the first ten digits)
_VENDOR_BYTES = 3  # the low three bytes of flight_custom_version: the vendor version (none here)


def px4_custom_version(git_hash: str | None) -> list[int]:
    """AUTOPILOT_VERSION's flight_custom_version (and middleware_custom_version) as PX4 fills it
    (``mavlink_main.cpp``, ``send_autopilot_capabilities``): the first 16 hex digits of the commit read
    as a uint64 (``PX4_GIT_VERSION_BINARY``), masked to its top five bytes and copied little-endian, so
    bytes 3..7 hold the first ten hex digits in reverse byte order, and bytes 0..2 the vendor version
    (a tag like ``v1.14.0-1.2.3``; none here, zeros). No commit known (``None``): eight zeros."""
    if not git_hash:
        return [0] * 8
    binary = int(git_hash[:_GIT_HASH_DIGITS].ljust(_GIT_HASH_DIGITS, "0"), 16) & _GIT_HASH_KEPT
    return list(binary.to_bytes(8, "little"))


def git_hash_prefix(custom_version: Any) -> str | None:
    """The commit's first ten hex digits in AUTOPILOT_VERSION's flight (or middleware) custom version as
    PX4 fills it (:func:`px4_custom_version`), or None when it carries none (all zeros)."""
    data = bytes(custom_version)[_VENDOR_BYTES:8]
    if not any(data):
        return None
    return data[::-1].hex()
