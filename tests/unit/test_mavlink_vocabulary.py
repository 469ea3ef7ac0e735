"""The MAVLink vocabulary shared by the autopilot's edge and the ground station (fcu.mavlink.vocabulary).

GIVEN the one place where both sides' numbers are written, THEN they are MAVLink's (pymavlink's
generated constants) and PX4's, and every codec round-trips what it must.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink.vocabulary import (
    GLOBAL_AMSL_FRAMES,
    GLOBAL_FRAMES,
    GLOBAL_RELATIVE_ALT_FRAMES,
    INT32_MAX,
    INT32_MIN,
    LOCAL_FRAMES,
    PX4_LOITER,
    PX4_MISSION,
    PX4_POSCTL,
    FirmwareType,
    MavLandedState,
    MavResult,
    MissionResult,
    MissionType,
    ParamEncoding,
    Px4Mode,
    command_int_xy,
    decode_param,
    encode_param,
    enum_name,
    float32,
    float_xy,
    git_hash_prefix,
    int_xy,
    pack_sw_version,
    px4_base_mode,
    px4_custom_version,
    same_float,
    text_field,
    unpack_sw_version,
    xy_scale,
)


def _pymavlink_enum(name: str) -> dict[str, int]:
    """pymavlink's entries of a MAVLink enum, by the name after the enum's prefix."""
    prefix = {"MAV_MISSION_RESULT": "MAV_MISSION_"}.get(name, name + "_")
    return {e.name.removeprefix(prefix): value for value, e in mavlink.enums[name].items()
            if not e.name.endswith("_ENUM_END")}


@pytest.mark.parametrize(("ours", "theirs"), [(MavResult, "MAV_RESULT"), (MissionResult, "MAV_MISSION_RESULT"),
                                              (MissionType, "MAV_MISSION_TYPE"), (MavLandedState, "MAV_LANDED_STATE"),
                                              (FirmwareType, "FIRMWARE_VERSION_TYPE")])
def test_the_enums_carry_mavlinks_numbers(ours, theirs):
    # every entry pymavlink knows, with its number (pymavlink may lag the spec: MAV_RESULT_CANCELLED)
    assert {name: ours[name].value for name in _pymavlink_enum(theirs)} == _pymavlink_enum(theirs)


def test_frame_groups_split_degrees_from_metres():
    assert GLOBAL_FRAMES.isdisjoint(LOCAL_FRAMES)
    assert GLOBAL_AMSL_FRAMES | GLOBAL_RELATIVE_ALT_FRAMES <= GLOBAL_FRAMES
    assert GLOBAL_AMSL_FRAMES.isdisjoint(GLOBAL_RELATIVE_ALT_FRAMES)
    assert xy_scale(mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) == 1e7
    assert xy_scale(mavlink.MAV_FRAME_LOCAL_NED) == 1e4
    assert xy_scale(mavlink.MAV_FRAME_MISSION) == 1.0


def test_the_int_wire_form_of_x_and_y():
    # GIVEN a point in degrees, a point in local metres and a MISSION-frame item
    assert int_xy(mavlink.MAV_FRAME_GLOBAL_INT, 47.3977419, 8.5455941) == (473977419, 85455941)
    assert int_xy(mavlink.MAV_FRAME_LOCAL_ENU, 1.23456, -2.0) == (12346, -20000)
    assert int_xy(mavlink.MAV_FRAME_MISSION, 3.4, 7.0) == (3, 7)
    # THEN int32 has no NaN (0) and saturates instead of wrapping
    assert int_xy(mavlink.MAV_FRAME_GLOBAL_INT, math.nan, math.inf) == (0, 0)
    assert int_xy(mavlink.MAV_FRAME_LOCAL_NED, 1e9, -1e9) == (INT32_MAX, INT32_MIN)
    # AND COMMAND_INT says "not set" with INT32_MAX
    assert command_int_xy(mavlink.MAV_FRAME_GLOBAL_INT, math.nan, 8.5) == (INT32_MAX, 85000000)
    assert float_xy(mavlink.MAV_FRAME_GLOBAL_INT, 473977419, 85455941) == pytest.approx((47.3977419, 8.5455941))


@given(st.sampled_from(sorted(GLOBAL_FRAMES | LOCAL_FRAMES)), st.floats(-179.0, 179.0), st.floats(-89.0, 89.0))
def test_int_xy_round_trips_within_half_a_step(frame, x, y):
    back = float_xy(frame, *int_xy(frame, x, y))
    step = 1.0 / xy_scale(frame)
    assert abs(back[0] - x) <= step / 2 + 1e-12 and abs(back[1] - y) <= step / 2 + 1e-12


def test_px4_modes_pack_names_and_flags():
    assert PX4_MISSION.custom_mode == (4 << 16) | (4 << 24)
    assert Px4Mode.from_custom_mode(PX4_LOITER.custom_mode) == PX4_LOITER
    assert (PX4_MISSION.name, PX4_LOITER.name, PX4_POSCTL.name) == ("AUTO.MISSION", "AUTO.LOITER", "POSCTL")
    assert Px4Mode(4, 7).name == "AUTO.7" and Px4Mode(99, 0).name == "99" and Px4Mode(3, 2).name == "POSCTL.2"
    auto = px4_base_mode(4, armed=True)
    assert auto & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and auto & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert auto & mavlink.MAV_MODE_FLAG_AUTO_ENABLED and not auto & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    posctl = px4_base_mode(3, armed=False)
    assert posctl & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED and not posctl & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.mark.parametrize("value", [0, 1, 3, -1, INT32_MAX, INT32_MIN])
def test_int32_parameters_travel_bit_for_bit_in_px4s_encoding(value):
    raw = encode_param(value, mavlink.MAV_PARAM_TYPE_INT32, ParamEncoding.BYTEWISE)
    assert struct.pack("<f", raw) == struct.pack("<i", value)  # the int32's bytes in the float's
    assert decode_param(raw, mavlink.MAV_PARAM_TYPE_INT32, ParamEncoding.BYTEWISE) == value


def test_param_encodings_of_other_types():
    # C cast: the number as a float; floats travel as float32 whatever the encoding
    assert encode_param(3, mavlink.MAV_PARAM_TYPE_INT32, ParamEncoding.C_CAST) == 3.0
    assert encode_param(0.1, mavlink.MAV_PARAM_TYPE_REAL32, ParamEncoding.BYTEWISE) == float32(0.1) != 0.1
    # smaller integers use the low bytes; a value that does not fit is an error, not a wrap
    raw = encode_param(200, mavlink.MAV_PARAM_TYPE_UINT8, ParamEncoding.BYTEWISE)
    assert decode_param(raw, mavlink.MAV_PARAM_TYPE_UINT8, ParamEncoding.BYTEWISE) == 200
    with pytest.raises(ValueError, match="does not fit"):
        encode_param(300, mavlink.MAV_PARAM_TYPE_UINT8, ParamEncoding.BYTEWISE)
    assert float32(1e40) == math.inf and float32(-1e40) == -math.inf
    assert same_float(math.nan, math.nan) and same_float(1.5, 1.5) and not same_float(math.nan, 0.0)


def test_text_fields_and_enum_names():
    assert text_field(b"MPC_XY_CRUISE\x00\x00\x00") == "MPC_XY_CRUISE" == text_field("MPC_XY_CRUISE")
    assert enum_name(MavResult, 2) == "DENIED" and enum_name(MavResult, 99) == "99"


def test_autopilot_version_fields_as_px4_fills_them():
    # GIVEN version 0.1.0, a release, and a commit
    assert pack_sw_version(0, 1, 0, FirmwareType.OFFICIAL) == 0x0001_00FF
    assert unpack_sw_version(pack_sw_version(1, 14, 3, FirmwareType.RC)) == (1, 14, 3, 192)
    head = "4a0e65f2331b23b9c8352656e9ccb6edeaea5d6c"
    custom = px4_custom_version(head)
    # THEN the top five bytes of its first 16 hex digits go little-endian into bytes 3..7 (PX4's memcpy of
    # PX4_GIT_VERSION_BINARY & 0xFFFFFFFFFF000000), bytes 0..2 (the vendor version) stay zero
    assert custom == [0x00, 0x00, 0x00, 0x33, 0xF2, 0x65, 0x0E, 0x4A]
    assert git_hash_prefix(custom) == head[:10]
    # AND without a commit: zeros, and nothing to decode
    assert px4_custom_version(None) == [0] * 8 and git_hash_prefix([0] * 8) is None
