"""Tests of the MAVLink mission item converters (fcu.mavlink.mission_items)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from fcu.core.mission import LegKind, plan_path
from fcu.mavlink.mission_items import (
    DO_CHANGE_SPEED,
    NAV_LAND,
    NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    make_validator,
    parse_mission,
    validate_items,
)
from fcu.mavlink.mission_protocol import ItemError, MissionItem, MissionProtocol, MissionReplaced, MissionResult, Peer
from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

FRAME = LocalFrame(DEFAULT_ORIGIN)
LAT0, LON0 = DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg
NAN = math.nan
# 0.001 deg near 47.4 N, at the origin's altitude: north 111.19 m, east 75.50 m (test_geodesy checks them).
NORTH_M_PER_MDEG, EAST_M_PER_MDEG = 111.187, 75.496
STATUSTEXT_ROOM = 35  # what is left of a 50-character STATUSTEXT after "mission rejected, item N: "


def global_item(seq: int, command: int, lat_deg: float, lon_deg: float, z: float,
                frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, int_form: bool = True, **params) -> MissionItem:
    """A global-frame item as a GCS sends it: lat/lon in degrees x 1e7 (int form) or degrees (legacy)."""
    x, y = (round(lat_deg * 1e7), round(lon_deg * 1e7)) if int_form else (lat_deg, lon_deg)
    return MissionItem(seq=seq, frame=frame, command=command, x=x, y=y, z=z, int_form=int_form, **params)


def qgc_mission(int_form: bool = True) -> tuple[MissionItem, ...]:
    """What QGroundControl uploads: frame 3 / 6 (above home), takeoff in place, a speed change, RTL."""
    frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if int_form else mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT

    def g(seq, command, lat, lon, z, **params):
        return global_item(seq, command, lat, lon, z, frame=frame, int_form=int_form, **params)

    return (
        g(0, NAV_TAKEOFF, 0.0, 0.0, 10.0, param4=NAN),
        g(1, NAV_WAYPOINT, LAT0 + 0.001, LON0, 20.0, param4=NAN),
        g(2, NAV_WAYPOINT, LAT0 + 0.001, LON0 + 0.001, 20.0, param1=5.0, param2=3.0, param4=90.0),
        MissionItem(seq=3, frame=mavlink.MAV_FRAME_MISSION, command=DO_CHANGE_SPEED, param1=1.0, param2=8.0, param3=-1.0,
                    int_form=int_form),
        g(4, NAV_WAYPOINT, LAT0, LON0 + 0.001, 15.0, param4=0.0),
        MissionItem(seq=5, frame=mavlink.MAV_FRAME_MISSION, command=NAV_RETURN_TO_LAUNCH, int_form=int_form),
    )


# ---- parsing ------------------------------------------------------------------------------------


def test_qgc_mission_parses_to_enu_legs_around_the_origin():
    # GIVEN a QGC-like mission in frame 6 around DEFAULT_ORIGIN
    items = qgc_mission()
    assert validate_items(items, FRAME) is None
    mission = parse_mission(items, FRAME)
    # THEN five legs (the speed change is not one) with ENU points, altitudes kept above home
    assert mission.item_count == 6
    assert [(leg.seq, leg.kind) for leg in mission.legs] == [
        (0, LegKind.TAKEOFF), (1, LegKind.WAYPOINT), (2, LegKind.WAYPOINT), (4, LegKind.WAYPOINT),
        (5, LegKind.RETURN)]
    takeoff, north, north_east, east, rtl = mission.legs
    assert takeoff.alt_only and takeoff.alt_above_home and takeoff.position_m == (0.0, 0.0, 10.0)
    assert takeoff.yaw_rad is None
    assert north.position_m == pytest.approx((0.0, NORTH_M_PER_MDEG, 20.0), abs=0.01)
    assert north_east.position_m == pytest.approx((EAST_M_PER_MDEG, NORTH_M_PER_MDEG, 20.0), abs=0.01)
    assert east.position_m == pytest.approx((EAST_M_PER_MDEG, 0.0, 15.0), abs=0.01)
    assert all(leg.alt_above_home for leg in (north, north_east, east))
    # AND the params: hold, acceptance radius, heading -> ENU yaw (90 deg = east = 0; 0 deg = north = pi/2)
    assert (north.hold_s, north.acceptance_radius_m, north.yaw_rad) == (0.0, None, None)
    assert (north_east.hold_s, north_east.acceptance_radius_m) == (5.0, 3.0)
    assert north_east.yaw_rad == pytest.approx(0.0, abs=1e-12)
    assert east.yaw_rad == pytest.approx(math.pi / 2)
    # AND DO_CHANGE_SPEED applies to the legs after it
    assert [leg.cruise_m_s for leg in mission.legs] == [None, None, None, 8.0, 8.0]
    assert rtl.position_m is None


def test_legacy_float_items_give_the_same_legs():
    # GIVEN the same mission as legacy MISSION_ITEMs (frame 3, lat/lon as float degrees)
    int_legs = parse_mission(qgc_mission(int_form=True), FRAME).legs
    float_items = qgc_mission(int_form=False)
    assert validate_items(float_items, FRAME) is None
    float_legs = parse_mission(float_items, FRAME).legs
    # THEN the legs agree to the 1e-7 deg (1 cm) of the int form
    assert len(float_legs) == len(int_legs)
    for a, b in zip(int_legs, float_legs, strict=True):
        assert replace(a, position_m=None) == replace(b, position_m=None)
        if a.position_m is not None:
            assert a.position_m == pytest.approx(b.position_m, abs=0.01)


def test_amsl_frames():
    # GIVEN a waypoint 0.001 deg north at 500 m AMSL (origin at 488 m), in GLOBAL_INT and legacy GLOBAL
    for item in (global_item(0, NAV_WAYPOINT, LAT0 + 0.001, LON0, 500.0, frame=mavlink.MAV_FRAME_GLOBAL_INT),
                 global_item(0, NAV_WAYPOINT, LAT0 + 0.001, LON0, 500.0, frame=mavlink.MAV_FRAME_GLOBAL, int_form=False)):
        assert validate_items((item,), FRAME) is None
        (leg,) = parse_mission((item,), FRAME).legs
        # THEN ENU z is the height above the origin (less 1 mm of curvature over 111 m) and not above home
        assert leg.position_m == pytest.approx((0.0, NORTH_M_PER_MDEG, 12.0), abs=0.01)
        assert not leg.alt_above_home


@pytest.mark.parametrize("int_form", [True, False])
def test_local_frames(int_form):
    # GIVEN 10 m north, 5 m east, 20 m up in LOCAL_NED and the same point in LOCAL_ENU
    scale = 1e4 if int_form else 1.0
    ned = MissionItem(seq=0, frame=mavlink.MAV_FRAME_LOCAL_NED, command=NAV_WAYPOINT, x=round(10.0 * scale) if int_form else 10.0,
                      y=round(5.0 * scale) if int_form else 5.0, z=-20.0, int_form=int_form)
    enu = MissionItem(seq=1, frame=mavlink.MAV_FRAME_LOCAL_ENU, command=NAV_WAYPOINT, x=round(5.0 * scale) if int_form else 5.0,
                      y=round(10.0 * scale) if int_form else 10.0, z=20.0, int_form=int_form)
    assert validate_items((ned, enu), FRAME) is None
    legs = parse_mission((ned, enu), FRAME).legs
    # THEN both are (5, 10, 20) in ENU
    assert legs[0].position_m == pytest.approx((5.0, 10.0, 20.0))
    assert legs[1].position_m == pytest.approx((5.0, 10.0, 20.0))
    assert not legs[0].alt_above_home


def test_takeoff_and_land_in_place():
    # GIVEN TAKEOFF and LAND at lat = lon = 0 (frame 6), and a TAKEOFF in AMSL with a position
    items = (global_item(0, NAV_TAKEOFF, 0.0, 0.0, 15.0, param4=180.0),
             global_item(1, NAV_LAND, 0.0, 0.0, 0.0),
             global_item(2, NAV_TAKEOFF, 0.0, 0.0, 500.0, frame=mavlink.MAV_FRAME_GLOBAL_INT),
             global_item(3, NAV_LAND, LAT0 + 0.001, LON0, 0.0))
    assert validate_items(items, FRAME) is None
    takeoff, land_here, takeoff_amsl, land_there = parse_mission(items, FRAME).legs
    # THEN TAKEOFF keeps only its altitude, LAND in place has no position, LAND elsewhere has one
    assert takeoff.alt_only and takeoff.position_m == (0.0, 0.0, 15.0)
    assert takeoff.yaw_rad == pytest.approx(-math.pi / 2)  # heading south
    assert land_here.kind is LegKind.LAND and land_here.position_m is None
    assert takeoff_amsl.alt_only and not takeoff_amsl.alt_above_home
    assert takeoff_amsl.position_m == pytest.approx((0.0, 0.0, 12.0), abs=1e-6)
    assert land_there.position_m[:2] == pytest.approx((0.0, NORTH_M_PER_MDEG), abs=0.01)


def test_do_change_speed():
    # GIVEN speed changes: 3 m/s, -1 (no change), -2 (back to the default), 12 m/s airspeed
    def speed(seq, speed_m_s, speed_type=1.0):
        return MissionItem(seq=seq, frame=mavlink.MAV_FRAME_MISSION, command=DO_CHANGE_SPEED, param1=speed_type,
                           param2=speed_m_s)

    def waypoint(seq):
        return global_item(seq, NAV_WAYPOINT, LAT0 + 1e-4 * seq, LON0, 10.0)

    items = (waypoint(0), speed(1, 3.0), waypoint(2), speed(3, -1.0), waypoint(4), speed(5, -2.0), waypoint(6),
             speed(7, 12.0, speed_type=0.0), waypoint(8))
    assert validate_items(items, FRAME) is None
    legs = parse_mission(items, FRAME).legs
    # THEN each waypoint carries the speed in force, and the speed items are not legs
    assert [(leg.seq, leg.cruise_m_s) for leg in legs] == [(0, None), (2, 3.0), (4, 3.0), (6, None), (8, 12.0)]


# ---- rejections ---------------------------------------------------------------------------------


def waypoint_item(**changes) -> MissionItem:
    return replace(global_item(1, NAV_WAYPOINT, LAT0 + 0.001, LON0, 20.0), **changes)


def legacy_waypoint(**changes) -> MissionItem:
    return replace(global_item(1, NAV_WAYPOINT, LAT0 + 0.001, LON0, 20.0, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                               int_form=False), **changes)


def speed_item(**changes) -> MissionItem:
    return replace(MissionItem(seq=1, frame=mavlink.MAV_FRAME_MISSION, command=DO_CHANGE_SPEED, param1=1.0, param2=5.0), **changes)


def local_item(frame: int, x: float, y: float, z: float) -> MissionItem:
    return MissionItem(seq=1, frame=frame, command=NAV_WAYPOINT, x=x, y=y, z=z, int_form=False)


REJECTIONS = [
    (waypoint_item(command=183), MissionResult.UNSUPPORTED, "unsupported command 183"),
    (waypoint_item(command=NAV_LAND + 100), MissionResult.UNSUPPORTED, "unsupported command 121"),
    (waypoint_item(frame=10), MissionResult.UNSUPPORTED_FRAME, "unsupported frame 10"),
    (waypoint_item(frame=mavlink.MAV_FRAME_MISSION), MissionResult.UNSUPPORTED_FRAME, "unsupported frame 2"),
    (MissionItem(seq=1, frame=7, command=NAV_RETURN_TO_LAUNCH), MissionResult.UNSUPPORTED_FRAME, "frame 7"),
    (waypoint_item(param1=-1.0), MissionResult.INVALID_PARAM1, "hold time"),
    (waypoint_item(param1=NAN), MissionResult.INVALID_PARAM1, "hold time"),
    (waypoint_item(param2=-0.5), MissionResult.INVALID_PARAM2, "acceptance radius"),
    (waypoint_item(param2=math.inf), MissionResult.INVALID_PARAM2, "acceptance radius"),
    (waypoint_item(param4=math.inf), MissionResult.INVALID_PARAM4, "yaw"),
    (waypoint_item(command=NAV_TAKEOFF, param4=-math.inf), MissionResult.INVALID_PARAM4, "yaw"),
    (legacy_waypoint(x=NAN), MissionResult.INVALID_PARAM5_X, "latitude not finite"),
    (legacy_waypoint(y=math.inf), MissionResult.INVALID_PARAM6_Y, "longitude not finite"),
    (waypoint_item(z=NAN), MissionResult.INVALID_PARAM7, "altitude not finite"),
    (legacy_waypoint(x=91.0), MissionResult.INVALID_PARAM5_X, "latitude out of range"),
    (waypoint_item(x=-910_000_000), MissionResult.INVALID_PARAM5_X, "latitude out of range"),
    (legacy_waypoint(y=180.5), MissionResult.INVALID_PARAM6_Y, "longitude out of range"),
    (waypoint_item(x=round((LAT0 + 0.1) * 1e7)), MissionResult.INVALID, "too far: 11.1 km"),
    (waypoint_item(x=0, y=0), MissionResult.INVALID, "too far"),  # null island is not "here" for a waypoint
    (local_item(mavlink.MAV_FRAME_LOCAL_NED, 8_000.0, 8_000.0, -10.0), MissionResult.INVALID, "too far: 11.3 km"),
    (waypoint_item(z=10_500.0), MissionResult.INVALID, "altitude above 10000 m"),
    (local_item(mavlink.MAV_FRAME_LOCAL_NED, 0.0, 0.0, 200.0), MissionResult.INVALID, "altitude below -100 m"),
    (local_item(mavlink.MAV_FRAME_LOCAL_ENU, 0.0, 0.0, -101.0), MissionResult.INVALID, "altitude below -100 m"),
    (speed_item(param1=2.0), MissionResult.INVALID_PARAM1, "speed type must be 0 or 1"),
    (speed_item(param1=NAN), MissionResult.INVALID_PARAM1, "speed type must be 0 or 1"),
    (speed_item(param2=0.0), MissionResult.INVALID_PARAM2, "speed must be in (0, 20] m/s"),
    (speed_item(param2=20.5), MissionResult.INVALID_PARAM2, "speed must be"),
    (speed_item(param2=NAN), MissionResult.INVALID_PARAM2, "speed must be"),
    (speed_item(frame=11), MissionResult.UNSUPPORTED_FRAME, "unsupported frame 11"),
]


@pytest.mark.parametrize(("bad", "result", "message"), REJECTIONS)
def test_rejections(bad, result, message):
    # GIVEN a valid first and last item and a bad one at index 1
    items = (global_item(0, NAV_TAKEOFF, 0.0, 0.0, 10.0), replace(bad, seq=1),
             MissionItem(seq=2, frame=mavlink.MAV_FRAME_MISSION, command=NAV_RETURN_TO_LAUNCH))
    # WHEN validated THEN the error names index 1, the result code and a message that fits a STATUSTEXT
    error = validate_items(items, FRAME)
    assert error is not None
    assert (error.index, error.result) == (1, result)
    assert message in error.message
    assert len(error.message) <= STATUSTEXT_ROOM


def test_first_error_wins():
    items = (waypoint_item(seq=0), waypoint_item(seq=1, command=183), waypoint_item(seq=2, frame=10))
    assert validate_items(items, FRAME) == ItemError(1, MissionResult.UNSUPPORTED, "unsupported command 183")


def test_accepted_edge_values():
    # GIVEN values on the edges of their ranges THEN all accepted
    items = (
        waypoint_item(seq=0, param1=0.0, param2=0.0, param4=NAN),
        waypoint_item(seq=1, z=-100.0, param4=-180.0),
        local_item(mavlink.MAV_FRAME_LOCAL_ENU, 10_000.0, 0.0, 10_000.0),
        speed_item(param2=20.0),
        speed_item(param2=-1.0, param1=0.0),
        MissionItem(seq=5, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=NAV_RETURN_TO_LAUNCH),
    )
    assert validate_items(items, FRAME) is None


def test_make_validator_plugs_into_the_protocol():
    # GIVEN the protocol with this validator WHEN a mission with an unsupported command is uploaded
    protocol = MissionProtocol(make_validator(FRAME))
    gcs = Peer(255, 190)
    protocol.on_count(0.0, gcs, 2)
    protocol.on_item(0.1, gcs, waypoint_item(seq=0))
    outputs = protocol.on_item(0.2, gcs, waypoint_item(seq=1, command=183))
    # THEN it is refused with UNSUPPORTED and nothing is stored; a good one is stored
    assert any(getattr(o, "result", None) == MissionResult.UNSUPPORTED for o in outputs)
    assert protocol.items() == ()
    protocol.on_count(1.0, gcs, 1)
    assert any(isinstance(o, MissionReplaced) for o in protocol.on_item(1.1, gcs, waypoint_item(seq=0)))


# ---- properties ---------------------------------------------------------------------------------

_any_float = st.floats(allow_nan=True, allow_infinity=True)
_frames = st.sampled_from([0, 1, 2, 3, 4, 5, 6, 7, 10, 11])
_commands = st.sampled_from([NAV_WAYPOINT, NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH,
                             DO_CHANGE_SPEED, 183])


@st.composite
def near_valid_items(draw) -> MissionItem:
    """Items around the origin with params drawn from valid, edge and invalid values."""
    frame = draw(st.sampled_from([0, 1, 3, 4, 5, 6, 2]))
    int_form = draw(st.booleans())
    if frame in (0, 3, 5, 6):
        here = draw(st.booleans()) and draw(st.booleans())
        lat = 0.0 if here else LAT0 + draw(st.floats(-0.1, 0.1))
        lon = 0.0 if here else LON0 + draw(st.floats(-0.1, 0.1))
        x, y = (round(lat * 1e7), round(lon * 1e7)) if int_form else (lat, lon)
    else:
        x_m, y_m = draw(st.floats(-8_000.0, 8_000.0)), draw(st.floats(-8_000.0, 8_000.0))
        x, y = (round(x_m * 1e4), round(y_m * 1e4)) if int_form else (x_m, y_m)
    return MissionItem(
        seq=0, frame=frame, command=draw(_commands), int_form=int_form, x=x, y=y,
        z=draw(st.sampled_from([0.0, 10.0, 30.0, 500.0, -150.0, NAN])) + draw(st.floats(-5.0, 5.0)),
        param1=draw(st.sampled_from([0.0, 0.0, 1.0, 3.0, -1.0, NAN])),
        param2=draw(st.sampled_from([0.0, 2.0, 8.0, -1.0, -2.0, 25.0])),
        param4=draw(st.sampled_from([NAN, NAN, 0.0, 90.0, -170.0, math.inf])),
    )


@st.composite
def wild_items(draw) -> MissionItem:
    """Anything the wire can carry."""
    int_form = draw(st.booleans())
    coordinate = st.integers(-(2**31), 2**31 - 1) if int_form else _any_float
    return MissionItem(seq=0, frame=draw(_frames), command=draw(st.one_of(_commands, st.integers(0, 65535))),
                       param1=draw(_any_float), param2=draw(_any_float), param3=draw(_any_float),
                       param4=draw(_any_float), x=draw(coordinate), y=draw(coordinate), z=draw(_any_float),
                       int_form=int_form)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(near_valid_items(), wild_items()), min_size=1, max_size=6))
def test_validate_never_raises(raw):
    # GIVEN any items WHEN validated THEN no exception; an error points at an item and fits a STATUSTEXT
    items = tuple(replace(item, seq=i) for i, item in enumerate(raw))
    error = validate_items(items, FRAME)
    if error is not None:
        assert 0 <= error.index < len(items)
        assert len(error.message) <= STATUSTEXT_ROOM


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(near_valid_items(), min_size=1, max_size=4))
def test_accepted_missions_parse_and_plan(raw):
    # GIVEN items near the origin, many of them valid
    items = tuple(replace(item, seq=i) for i, item in enumerate(raw))
    accepted = validate_items(items, FRAME) is None
    event("accepted" if accepted else "rejected")
    if not accepted:
        return
    # WHEN accepted THEN they parse, one leg per item but the speed changes, and the navigator can plan them
    mission = parse_mission(items, FRAME)
    assert mission.item_count == len(items)
    assert [leg.seq for leg in mission.legs] == [i for i, item in enumerate(items) if item.command != DO_CHANGE_SPEED]
    if mission.legs:
        plan_path(mission.legs, (0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0))


# ---- items PX4 accepts besides the navigation ones ------------------------------------------------------


def mission_frame_item(seq: int, command: int, **params) -> MissionItem:
    return MissionItem(seq=seq, frame=mavlink.MAV_FRAME_MISSION, command=command, **params)


def test_camera_and_gimbal_items_are_accepted_and_fly_nothing():
    # GIVEN a MAVSDK-like mission: waypoints with gimbal and camera items between them
    items = (
        waypoint_item(seq=0),
        mission_frame_item(1, mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, param1=-45.0, param2=30.0, param3=NAN,
                           param4=NAN),
        mission_frame_item(2, mavlink.MAV_CMD_IMAGE_START_CAPTURE, param3=1.0),
        mission_frame_item(3, mavlink.MAV_CMD_DO_MOUNT_CONTROL, param1=-90.0),
        mission_frame_item(4, mavlink.MAV_CMD_VIDEO_START_CAPTURE),
        mission_frame_item(5, mavlink.MAV_CMD_VIDEO_STOP_CAPTURE),
        mission_frame_item(6, mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST, param1=5.0),
        mission_frame_item(7, mavlink.MAV_CMD_DO_DIGICAM_CONTROL),
        mission_frame_item(8, mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, param1=-2.0, param2=-2.0),
        mission_frame_item(9, mavlink.MAV_CMD_IMAGE_STOP_CAPTURE),
        waypoint_item(seq=10, x=round((LAT0 + 0.0002) * 1e7)),
    )
    # WHEN validated and parsed THEN accepted, and only the waypoints are legs (the items between are counted)
    assert validate_items(items, FRAME) is None
    mission = parse_mission(items, FRAME)
    assert [leg.seq for leg in mission.legs] == [0, 10] and mission.item_count == 11


def test_delay_and_loiter_items():
    items = (
        waypoint_item(seq=0),
        mission_frame_item(1, mavlink.MAV_CMD_NAV_DELAY, param1=4.0, param2=-1.0, param3=-1.0, param4=-1.0),
        waypoint_item(seq=2, command=mavlink.MAV_CMD_NAV_LOITER_TIME, param1=6.0, param4=1.0,
                      x=round((LAT0 + 0.0002) * 1e7)),
        waypoint_item(seq=3, command=mavlink.MAV_CMD_NAV_LOITER_UNLIM, x=round((LAT0 + 0.0004) * 1e7)),
    )
    assert validate_items(items, FRAME) is None
    legs = parse_mission(items, FRAME).legs
    # THEN NAV_DELAY rests 4 s where the vehicle is, LOITER_TIME is a waypoint held 6 s (its p4 is no yaw),
    # LOITER_UNLIM a point the mission stays at
    assert [(leg.kind, leg.hold_s) for leg in legs] == [(LegKind.WAYPOINT, 0.0), (LegKind.DELAY, 4.0),
                                                        (LegKind.WAYPOINT, 6.0), (LegKind.LOITER, 0.0)]
    assert legs[1].position_m is None and legs[2].yaw_rad is None
    path = plan_path(legs, (0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0))
    assert path.end_kind is LegKind.LOITER
    assert path.end_position_m[1] == pytest.approx(0.4 * NORTH_M_PER_MDEG, abs=0.05)
    # AND the delay is a rest at the first point: the reference stays there for 4 s
    t_first = path.passes[0].time_s
    assert path.position_at(t_first + 3.9) == pytest.approx(path.position_at(t_first), abs=1e-9)
    refused = validate_items((mission_frame_item(0, mavlink.MAV_CMD_NAV_DELAY, param1=-1.0),), FRAME)
    assert refused.result == MissionResult.INVALID_PARAM1


def test_do_jump_is_flown_its_repeat_count_then_passed():
    # GIVEN 0 wp, 1 wp, 2 jump to 1 twice, 3 wp
    items = (waypoint_item(seq=0), waypoint_item(seq=1, x=round((LAT0 + 0.0002) * 1e7)),
             mission_frame_item(2, mavlink.MAV_CMD_DO_JUMP, param1=1.0, param2=2.0),
             waypoint_item(seq=3, y=round((LON0 + 0.0002) * 1e7)))
    assert validate_items(items, FRAME) is None
    # THEN items 1 is flown three times (once, then two jumps back), then 3
    assert [leg.seq for leg in parse_mission(items, FRAME).legs] == [0, 1, 1, 1, 3]


@pytest.mark.parametrize(("jump", "result"), [
    (dict(param1=7.0, param2=1.0), MissionResult.INVALID_PARAM1),  # a jump to a missing item
    (dict(param1=-1.0, param2=1.0), MissionResult.INVALID_PARAM1),
    (dict(param1=1.0, param2=1.0), MissionResult.INVALID_PARAM1),  # to itself
    (dict(param1=NAN, param2=1.0), MissionResult.INVALID_PARAM1),
    (dict(param1=0.0, param2=-1.0), MissionResult.INVALID_PARAM2),
    (dict(param1=0.0, param2=NAN), MissionResult.INVALID_PARAM2),
    (dict(param1=0.0, param2=20000.0), MissionResult.NO_SPACE),  # unrolls beyond MAX_FLOWN_LEGS
])
def test_bad_jumps_are_refused(jump, result):
    items = (waypoint_item(seq=0), mission_frame_item(1, mavlink.MAV_CMD_DO_JUMP, **jump))
    error = validate_items(items, FRAME)
    assert error is not None and error.result == result and len(error.message) <= STATUSTEXT_ROOM


def test_roi_turns_the_yaw_towards_the_point_until_cleared():
    # GIVEN an ROI 100 m east of the origin, two waypoints north of the origin, ROI_NONE, a third with yaw 0 (north)
    roi_lat, roi_lon = LAT0, LON0 + 100.0 / EAST_M_PER_MDEG / 1000.0
    items = (
        global_item(0, mavlink.MAV_CMD_DO_SET_ROI_LOCATION, roi_lat, roi_lon, 0.0),
        waypoint_item(seq=1, x=round((LAT0 + 0.0001) * 1e7)),
        waypoint_item(seq=2, x=round((LAT0 + 0.0009) * 1e7)),
        mission_frame_item(3, mavlink.MAV_CMD_DO_SET_ROI_NONE),
        waypoint_item(seq=4, param4=0.0),
        global_item(5, mavlink.MAV_CMD_DO_SET_ROI, roi_lat, roi_lon, 0.0, param1=3.0),
        waypoint_item(seq=6),
    )
    assert validate_items(items, FRAME) is None
    legs = parse_mission(items, FRAME).legs
    assert [leg.roi_m is not None for leg in legs] == [True, True, False, True]
    path = plan_path(legs, (0.0, 0.0, 10.0), 0.0, (0.0, 0.0, 0.0))
    yaws = [path.sample(p.time_s).yaw_rad for p in path.passes]
    north1, north2 = 0.1 * NORTH_M_PER_MDEG, 0.9 * NORTH_M_PER_MDEG
    # THEN at each ROI leg the yaw (ENU) points from the leg to the ROI; after ROI_NONE the item's own yaw
    assert math.remainder(yaws[0] - math.atan2(-north1, 100.0), math.tau) == pytest.approx(0.0, abs=1e-3)
    assert math.remainder(yaws[1] - math.atan2(-north2, 100.0), math.tau) == pytest.approx(0.0, abs=1e-3)
    assert math.remainder(yaws[2] - math.pi / 2, math.tau) == pytest.approx(0.0, abs=1e-3)
    bad_mode = global_item(0, mavlink.MAV_CMD_DO_SET_ROI, roi_lat, roi_lon, 0.0, param1=4.0)
    assert validate_items((bad_mode,), FRAME).result == MissionResult.INVALID_PARAM1


def test_fence_and_rally_items_in_a_mission_are_an_error_as_in_px4():
    stray = global_item(0, mavlink.MAV_CMD_NAV_RALLY_POINT, LAT0, LON0, 10.0)
    assert validate_items((stray,), FRAME).result == MissionResult.ERROR
