"""Unit tests of the fence and rally item converters (fcu.mavlink.fence_items) and their upload checks."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fcu.core.geofence import FenceCircle, FencePolygon
from fcu.mavlink.fence_items import (
    CIRCLE_EXCLUSION,
    CIRCLE_INCLUSION,
    POLYGON_EXCLUSION,
    POLYGON_INCLUSION,
    RALLY_POINT,
    parse_fence,
    parse_rally,
    validate_fence,
    validate_rally,
)
from fcu.mavlink.mission_items import make_validator
from fcu.mavlink.mission_protocol import MissionItem, MissionProtocol, MissionReplaced, MissionResult, Peer, SendAck
from quadrotor.geodesy import DEFAULT_ORIGIN, GeoPoint, LocalFrame

FRAME = LocalFrame(DEFAULT_ORIGIN)
FENCE, RALLY = 1, 2
STATUSTEXT_ROOM = 35


def at(east_m: float, north_m: float) -> tuple[float, float]:
    g = FRAME.geodetic_from_enu((east_m, north_m, 0.0))
    return g.lat_deg, g.lon_deg


def item(seq: int, command: int, east_m: float, north_m: float, p1: float = 0.0, *, mission_type: int = FENCE,
         int_form: bool = True, z: float = 0.0, frame: int = mavlink.MAV_FRAME_GLOBAL_INT) -> MissionItem:
    lat, lon = at(east_m, north_m)
    x, y = (round(lat * 1e7), round(lon * 1e7)) if int_form else (lat, lon)
    return MissionItem(seq=seq, frame=frame, command=command, param1=p1, x=x, y=y, z=z, mission_type=mission_type,
                       int_form=int_form)


def polygon(start: int, corners, command: int = POLYGON_INCLUSION, count: int | None = None, **kw):
    n = len(corners) if count is None else count
    return tuple(item(start + i, command, e, nn, float(n), **kw) for i, (e, nn) in enumerate(corners))


SQUARE = ((-20.0, -20.0), (20.0, -20.0), (20.0, 20.0), (-20.0, 20.0))


def test_polygons_and_circles_parse_to_enu_areas():
    # GIVEN an inclusion square, an exclusion triangle and circles of both kinds, as MAVSDK's Geofence sends them
    items = (polygon(0, SQUARE) + polygon(4, ((0.0, 0.0), (5.0, 0.0), (0.0, 5.0)), POLYGON_EXCLUSION)
             + (item(7, CIRCLE_INCLUSION, 50.0, 0.0, 10.0), item(8, CIRCLE_EXCLUSION, -5.0, -5.0, 2.5)))
    assert validate_fence(items) is None
    areas = parse_fence(items, FRAME)
    # THEN four areas in upload order, in metres around the origin
    assert [type(a) for a in areas] == [FencePolygon, FencePolygon, FenceCircle, FenceCircle]
    assert [a.inclusion for a in areas] == [True, False, True, False]
    for got, want in zip(areas[0].vertices_m, SQUARE):
        assert got == pytest.approx(want, abs=0.01)
    assert areas[2].center_m == pytest.approx((50.0, 0.0), abs=0.01) and areas[2].radius_m == 10.0
    # AND the legacy float form gives the same areas
    legacy = tuple(MissionItem(**{**i.__dict__, "x": i.x / 1e7, "y": i.y / 1e7, "int_form": False}) for i in items)
    assert validate_fence(legacy) is None
    flat = [c for v in parse_fence(legacy, FRAME)[0].vertices_m for c in v]
    assert flat == pytest.approx([c for v in areas[0].vertices_m for c in v], abs=1e-3)


NAN = math.nan
BAD_FENCES = [
    # a polygon that does not close: too few vertices, counts that disagree, items running out or changing command
    (polygon(0, SQUARE[:2]), 0, MissionResult.ERROR, "polygon needs 3+ vertices"),
    (polygon(0, SQUARE[:3], count=4), 2, MissionResult.ERROR, "polygon of 4 does not close"),
    (polygon(0, SQUARE[:2]) + polygon(2, SQUARE[2:], count=3), 0, MissionResult.ERROR, "needs 3+"),
    (polygon(0, SQUARE[:3])[:2] + (item(2, POLYGON_INCLUSION, 0.0, 0.0, 4.0),), 2, MissionResult.ERROR,
     "does not close"),
    (polygon(0, SQUARE[:2], count=3) + (item(2, POLYGON_EXCLUSION, 0.0, 0.0, 3.0),), 2, MissionResult.ERROR,
     "does not close"),
    (polygon(0, SQUARE[:3], count=NAN), 0, MissionResult.ERROR, "needs 3+"),
    # NaN and out-of-range positions, bad radii, wrong frames and wrong commands
    ((MissionItem(seq=0, frame=0, command=CIRCLE_INCLUSION, param1=5.0, x=NAN, y=8.5, mission_type=FENCE,
                  int_form=False),), 0, MissionResult.INVALID_PARAM5_X, "latitude NaN or out of range"),
    ((MissionItem(seq=0, frame=0, command=CIRCLE_INCLUSION, param1=5.0, x=-90.5, y=8.5, mission_type=FENCE,
                  int_form=False),), 0, MissionResult.INVALID_PARAM5_X, "latitude NaN or out of range"),
    ((MissionItem(seq=0, frame=0, command=CIRCLE_INCLUSION, param1=5.0, x=47.4, y=181.0, mission_type=FENCE,
                  int_form=False),), 0, MissionResult.INVALID_PARAM6_Y, "longitude NaN or out of range"),
    ((item(0, CIRCLE_INCLUSION, 0.0, 0.0, 0.0),), 0, MissionResult.INVALID_PARAM1, "radius"),
    ((item(0, CIRCLE_INCLUSION, 0.0, 0.0, NAN),), 0, MissionResult.INVALID_PARAM1, "radius"),
    ((item(0, CIRCLE_INCLUSION, 0.0, 0.0, 5.0, frame=mavlink.MAV_FRAME_LOCAL_NED),), 0,
     MissionResult.UNSUPPORTED_FRAME, "unsupported frame 1"),
    ((item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0),), 0, MissionResult.UNSUPPORTED, "not a fence item"),
    ((item(0, RALLY_POINT, 0.0, 0.0),), 0, MissionResult.UNSUPPORTED, "not a fence item"),
]


@pytest.mark.parametrize(("items", "index", "result", "message"), BAD_FENCES)
def test_bad_fences_are_refused_with_px4s_result(items, index, result, message):
    # WHEN a bad fence is validated THEN the error names the item, the MAV_MISSION_RESULT and a short reason
    error = validate_fence(items)
    assert error is not None
    assert (error.index, error.result) == (index, result)
    assert message in error.message and len(error.message) <= STATUSTEXT_ROOM


def test_rally_points_parse_and_bad_ones_are_refused():
    points = (item(0, RALLY_POINT, 30.0, -10.0, z=15.0, mission_type=RALLY, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT),
              item(1, RALLY_POINT, -40.0, 25.0, z=15.0, mission_type=RALLY))
    assert validate_rally(points) is None
    parsed = parse_rally(points, FRAME)
    assert [c for p in parsed for c in p] == pytest.approx([30.0, -10.0, -40.0, 25.0], abs=0.01)
    nan_alt = MissionItem(seq=0, frame=0, command=RALLY_POINT, x=47.4, y=8.5, z=NAN, mission_type=RALLY,
                          int_form=False)
    assert validate_rally((nan_alt,)).result == MissionResult.INVALID_PARAM7
    wrong = item(0, CIRCLE_INCLUSION, 0.0, 0.0, 5.0, mission_type=RALLY)
    assert validate_rally((wrong,)).result == MissionResult.UNSUPPORTED
    assert validate_rally((points[0], replace_lat(points[1], 95.0))).index == 1


def replace_lat(it: MissionItem, lat_deg: float) -> MissionItem:
    return MissionItem(**{**it.__dict__, "x": round(lat_deg * 1e7)})


def test_upload_of_each_type_goes_through_its_check_and_nothing_is_stored_half():
    # GIVEN the protocol with the vehicle's validator and the fence and rally types
    protocol = MissionProtocol(make_validator(FRAME), supported_types=frozenset({0, FENCE, RALLY}))
    gcs = Peer(255, 190)

    def upload(items, mission_type):
        out = list(protocol.on_count(0.0, gcs, len(items), mission_type))
        for i in items:
            out += protocol.on_item(0.1, gcs, i)
        return out

    good = polygon(0, SQUARE)
    assert any(isinstance(o, MissionReplaced) and o.mission_type == FENCE for o in upload(good, FENCE))
    # WHEN a fence that does not close is uploaded THEN MAV_MISSION_ERROR and the old fence stays
    out = upload(polygon(0, SQUARE[:3], count=4)[:3], FENCE)
    assert [o.result for o in out if isinstance(o, SendAck)] == [MissionResult.ERROR]
    assert protocol.items(FENCE) == good
    # AND a fence item in a mission upload is MAV_MISSION_ERROR as in PX4, the mission unchanged (empty)
    stray = MissionItem(**{**good[0].__dict__, "mission_type": 0})
    assert [o.result for o in upload((stray,), 0) if isinstance(o, SendAck)] == [MissionResult.ERROR]
    assert protocol.items(0) == () and protocol.items(FENCE) == good


def test_geodetic_helper_is_the_frame():
    lat, lon = at(0.0, 0.0)
    assert (lat, lon) == pytest.approx((DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg))
    assert isinstance(FRAME.geodetic_from_enu((1.0, 1.0, 0.0)), GeoPoint)
