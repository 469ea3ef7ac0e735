"""Tests of quadrotor.geodesy: local ENU <-> WGS84, NED <-> ENU, heading <-> yaw."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from quadrotor.geodesy import (
    DEFAULT_ORIGIN,
    GeoPoint,
    LocalFrame,
    enu_from_ned,
    heading_ned_from_yaw_enu_rad,
    ned_from_enu,
    parse_geo_point,
    wrap_pi,
    yaw_enu_from_heading_ned_rad,
)

FRAME = LocalFrame(DEFAULT_ORIGIN)
# Textbook WGS84 radii at the origin, as an independent check of pymap3d: meridian M = a (1 - e2) / w^3,
# prime vertical N = a / w, w = sqrt(1 - e2 sin^2 lat), both plus the height h above the ellipsoid.
_A_M, _E2 = 6_378_137.0, 6.69437999014e-3
_LAT_RAD, _H_M = math.radians(DEFAULT_ORIGIN.lat_deg), DEFAULT_ORIGIN.alt_amsl_m
_W = math.sqrt(1.0 - _E2 * math.sin(_LAT_RAD) ** 2)
M_PER_DEG_LAT = math.radians(1.0) * (_A_M * (1.0 - _E2) / _W**3 + _H_M)  # 111.2 km
M_PER_DEG_LON = math.radians(1.0) * (_A_M / _W + _H_M) * math.cos(_LAT_RAD)  # 75.5 km

finite_m = st.floats(-5_000.0, 5_000.0)
angles = st.floats(-20.0, 20.0)


def test_origin_is_zero():
    # GIVEN the local frame WHEN converting its origin THEN ENU is zero and back is the origin
    assert FRAME.enu_from_geodetic(DEFAULT_ORIGIN) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    back = FRAME.geodetic_from_enu((0.0, 0.0, 0.0))
    assert (back.lat_deg, back.lon_deg, back.alt_amsl_m) == pytest.approx(
        (DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg, DEFAULT_ORIGIN.alt_amsl_m), abs=1e-8
    )


def test_known_offsets():
    # GIVEN points 0.001 deg north, 0.001 deg east and 10 m above the origin
    o = DEFAULT_ORIGIN
    north = FRAME.enu_from_geodetic(GeoPoint(o.lat_deg + 0.001, o.lon_deg, o.alt_amsl_m))
    east = FRAME.enu_from_geodetic(GeoPoint(o.lat_deg, o.lon_deg + 0.001, o.alt_amsl_m))
    up = FRAME.enu_from_geodetic(GeoPoint(o.lat_deg, o.lon_deg, o.alt_amsl_m + 10.0))
    # THEN north is ~111 m along +y, east ~75 m along +x (to 1 mm), up 10 m along +z
    assert 111.0 < north[1] < 111.4
    assert north == pytest.approx((0.0, 0.001 * M_PER_DEG_LAT, 0.0), abs=1e-3)
    assert east == pytest.approx((0.001 * M_PER_DEG_LON, 0.0, 0.0), abs=1e-3)
    assert up == pytest.approx((0.0, 0.0, 10.0), abs=1e-6)


@given(finite_m, finite_m, st.floats(-100.0, 1_000.0))
def test_enu_round_trip(e, n, u):
    # GIVEN any ENU point within 5 km WHEN converted to geodetic and back THEN it is the same to 1 mm
    assert FRAME.enu_from_geodetic(FRAME.geodetic_from_enu((e, n, u))) == pytest.approx((e, n, u), abs=1e-3)


@given(st.floats(-89.0, 89.0), st.floats(-179.0, 179.0), st.floats(-100.0, 5_000.0))
def test_geodetic_round_trip_any_origin(lat, lon, alt):
    # GIVEN a frame anywhere on Earth WHEN a point 1 km away goes to geodetic and back THEN it is unchanged
    frame = LocalFrame(GeoPoint(lat, lon, alt))
    assert frame.enu_from_geodetic(frame.geodetic_from_enu((700.0, -700.0, 20.0))) == pytest.approx(
        (700.0, -700.0, 20.0), abs=1e-3
    )


@pytest.mark.parametrize("values", [(91.0, 0.0, 0.0), (-90.5, 0.0, 0.0), (0.0, 180.5, 0.0), (math.nan, 0.0, 0.0),
                                    (0.0, 0.0, math.inf)])
def test_geo_point_rejects_out_of_range(values):
    # GIVEN out-of-range or non-finite values WHEN building a GeoPoint THEN ValueError
    with pytest.raises(ValueError):
        GeoPoint(*values)


def test_parse_geo_point():
    # GIVEN the text a person types WHEN parsed THEN the point; spaces are fine
    assert parse_geo_point("47.397742, 8.545594, 488") == DEFAULT_ORIGIN


@pytest.mark.parametrize(
    ("text", "hint"),
    [("47.4,8.5", "lat,lon,alt"), ("47.4,8.5,488,1", "lat,lon,alt"), ("north,8.5,488", "three numbers"),
     ("95,8.5,488", "latitude"), ("47,200,488", "longitude"), ("47,8,nan", "finite")],
)
def test_parse_geo_point_says_what_is_wrong(text, hint):
    # GIVEN a malformed point WHEN parsed THEN the ValueError names the problem and quotes the input
    with pytest.raises(ValueError, match=hint) as info:
        parse_geo_point(text)
    assert repr(text) in str(info.value)


def test_ned_enu():
    # GIVEN an ENU vector (1 east, 2 north, 3 up) THEN NED is (2 north, 1 east, -3 down), and back
    assert ned_from_enu((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)
    assert enu_from_ned((2.0, 1.0, -3.0)) == (1.0, 2.0, 3.0)


@given(st.tuples(finite_m, finite_m, finite_m))
def test_ned_enu_round_trip(v):
    assert enu_from_ned(ned_from_enu(v)) == v


@pytest.mark.parametrize(
    ("heading_deg", "yaw_deg"),
    [(0.0, 90.0), (90.0, 0.0), (180.0, -90.0), (270.0, 180.0), (-90.0, 180.0), (45.0, 45.0), (360.0, 90.0)],
)
def test_heading_yaw_known_values(heading_deg, yaw_deg):
    # GIVEN a heading (0 north, clockwise) THEN the ENU yaw (0 east, counter-clockwise), and back (wrapped)
    assert math.degrees(yaw_enu_from_heading_ned_rad(math.radians(heading_deg))) == pytest.approx(yaw_deg)
    back = math.degrees(heading_ned_from_yaw_enu_rad(math.radians(yaw_deg)))
    assert back == pytest.approx(math.degrees(wrap_pi(math.radians(heading_deg))))


@given(angles)
def test_heading_yaw_wrap(a):
    # GIVEN any angle THEN both conversions land in (-pi, pi] and undo each other modulo 2 pi
    yaw = yaw_enu_from_heading_ned_rad(a)
    heading = heading_ned_from_yaw_enu_rad(yaw)
    assert -math.pi < yaw <= math.pi
    assert -math.pi < heading <= math.pi
    assert math.isclose(math.cos(heading - a), 1.0, abs_tol=1e-12)


def test_wrap_pi_edges():
    # GIVEN the edges of the interval THEN -pi maps to pi and pi stays pi
    assert wrap_pi(-math.pi) == math.pi
    assert wrap_pi(math.pi) == math.pi
    assert wrap_pi(3.0 * math.pi) == pytest.approx(math.pi)
    assert wrap_pi(0.0) == 0.0


@given(st.floats(-20_000.0, 20_000.0), st.floats(-20_000.0, 20_000.0), st.floats(-500.0, 10_000.0),
       st.floats(-89.0, 89.0), st.floats(-180.0, 180.0), st.floats(-400.0, 4000.0))
def test_enu_to_geodetic_agrees_with_pymap3d_far_below_mavlinks_integer_resolution(east, north, up, lat0, lon0, alt0):
    # GIVEN an origin anywhere but at the poles and a point within 20 km of it
    import pymap3d

    frame = LocalFrame(GeoPoint(lat0, lon0, alt0))
    # WHEN the frame converts it (its own scalar copy of pymap3d's equations)
    point = frame.geodetic_from_enu((east, north, up))
    lat, lon, alt = (float(v) for v in pymap3d.enu2geodetic(east, north, up, lat0, lon0, alt0))
    # THEN it is pymap3d's point to 1e-9 deg and 1 um: a hundredth of MAVLink's 1e-7 deg and 1 mm
    assert abs(point.lat_deg - lat) < 1e-9 and abs(math.remainder(point.lon_deg - lon, 360.0)) < 1e-9
    assert abs(point.alt_amsl_m - alt) < 1e-6


def test_the_telemetrys_integers_are_pymap3ds_around_the_default_origin():
    # GIVEN points a vehicle flies to around PX4's default home (a 2 km square, up to 500 m)
    import pymap3d

    o = DEFAULT_ORIGIN
    for east in range(-2000, 2001, 250):
        for north in range(-2000, 2001, 250):
            for up in (-3.7, 0.0, 12.345, 499.9):
                enu = (east + 0.123, north - 0.456, up)
                # WHEN latitude, longitude (1e7 degrees) and altitude (mm) are rounded for MAVLink
                ours = FRAME.geodetic_tuple_from_enu(enu)
                theirs = tuple(float(v) for v in pymap3d.enu2geodetic(*enu, o.lat_deg, o.lon_deg, o.alt_amsl_m))
                # THEN they are the same integers
                assert (round(ours[0] * 1e7), round(ours[1] * 1e7), round(ours[2] * 1000)) == \
                    (round(theirs[0] * 1e7), round(theirs[1] * 1e7), round(theirs[2] * 1000))
