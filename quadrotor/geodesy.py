"""The local ENU frame and geodetic coordinates (WGS84 as pymap3d has it), NED/ENU, FRD/FLU and heading helpers.

Pure: no clock, no I/O. The autopilot flies in one local frame, ENU [m] around an origin (home at
boot); latitude / longitude / altitude and NED / heading exist only at the edges (MAVLink for autopilot
and ground tools, the flight log's ULog), which convert with the functions here so that all agree.

ENU z is pymap3d's ellipsoidal "up" from the origin: within a few km it equals altitude AMSL minus
the origin's altitude to within the Earth's curvature (d**2 / 2R, 8 cm at 1 km). Altitudes AMSL
are handed to pymap3d as heights above the ellipsoid (no geoid model): the offset cancels in
every difference, and both edges convert here, so they agree.

ENU to geodetic, which telemetry does several times per vehicle-tick, is pymap3d's own chain of
equations (``enu2ecef``, then ``ecef2geodetic``: You, 2000) written once here in scalar floats, with the
origin's ECEF position and rotation computed once per frame: pymap3d's numpy arrays cost ~20 us a call.
tests/unit/test_geodesy.py holds it to pymap3d within 1e-9 deg and 1e-6 m (MAVLink's integers: 1e-7 deg, 1 mm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import pymap3d

from quadrotor.rotation import quat_from_rotation, rotation_from_quat
from quadrotor.state import VehicleState
from quadrotor.vec import Mat3, Vec3


@dataclass(frozen=True)
class GeoPoint:
    """A WGS84 position: latitude, longitude [deg], altitude above mean sea level [m].

    Validated on construction: a GeoPoint is always finite and in range.
    """

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float

    def __post_init__(self) -> None:
        problem = geo_point_problem(self.lat_deg, self.lon_deg, self.alt_amsl_m)
        if problem is not None:
            raise ValueError(problem)


def geo_point_problem(lat_deg: float, lon_deg: float, alt_amsl_m: float) -> str | None:
    """Why these values are not a geodetic point, or ``None`` if they are (for callers that must not raise)."""
    if not all(math.isfinite(v) for v in (lat_deg, lon_deg, alt_amsl_m)):
        return f"latitude, longitude and altitude must be finite, got {lat_deg!r}, {lon_deg!r}, {alt_amsl_m!r}"
    if not -90.0 <= lat_deg <= 90.0:
        return f"latitude must be in [-90, 90] deg, got {lat_deg!r}"
    if not -180.0 <= lon_deg <= 180.0:
        return f"longitude must be in [-180, 180] deg, got {lon_deg!r}"
    return None


# PX4 SITL's default home (Zurich): PX4_HOME_LAT / PX4_HOME_LON / PX4_HOME_ALT.
DEFAULT_ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)


def parse_geo_point(text: str) -> GeoPoint:
    """``"lat,lon,alt"`` (deg, deg, m AMSL) as typed on a command line; ValueError says what to fix."""
    example = f"{DEFAULT_ORIGIN.lat_deg},{DEFAULT_ORIGIN.lon_deg},{DEFAULT_ORIGIN.alt_amsl_m:g}"
    parts = text.split(",")
    if len(parts) != 3:
        raise ValueError(
            f"expected 'lat,lon,alt' (deg, deg, m above sea level), e.g. '{example}', got {text!r}"
        )
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"'lat,lon,alt' must be three numbers, e.g. '{example}', got {text!r}") from None
    problem = geo_point_problem(lat, lon, alt)
    if problem is not None:
        raise ValueError(f"{problem} (in {text!r})")
    return GeoPoint(lat, lon, alt)


@dataclass(frozen=True)
class LocalFrame:
    """The local ENU frame [m] whose origin is ``origin`` (WGS84 ellipsoid)."""

    origin: GeoPoint

    def enu_from_geodetic(self, point: GeoPoint) -> Vec3:
        """East, north, up [m] of ``point`` from the origin."""
        o = self.origin
        e, n, u = pymap3d.geodetic2enu(point.lat_deg, point.lon_deg, point.alt_amsl_m, o.lat_deg, o.lon_deg,
                                       o.alt_amsl_m)
        return Vec3(float(e), float(n), float(u))

    def geodetic_from_enu(self, enu_m: tuple[float, float, float]) -> GeoPoint:
        """The geodetic point at east, north, up ``enu_m`` [m] from the origin."""
        return GeoPoint(*self.geodetic_tuple_from_enu(enu_m))

    def geodetic_tuple_from_enu(self, enu_m: tuple[float, float, float]) -> tuple[float, float, float]:
        """:meth:`geodetic_from_enu` as (latitude [deg], longitude [deg], altitude AMSL [m]), not validated (the
        telemetry's hot path: finite in, finite out)."""
        x0, y0, z0, sin_lat0, cos_lat0, sin_lon0, cos_lon0 = self._origin_ecef
        east, north, up = enu_m
        # enu2uvw, then enu2ecef: the ENU vector rotated into ECEF, from the origin's ECEF position
        t = cos_lat0 * up - sin_lat0 * north
        x = x0 + (cos_lon0 * t - sin_lon0 * east)
        y = y0 + (sin_lon0 * t + cos_lon0 * east)
        z = z0 + (sin_lat0 * up + cos_lat0 * north)
        return _geodetic_from_ecef(x, y, z)

    @cached_property
    def _origin_ecef(self) -> tuple[float, float, float, float, float, float, float]:
        """The origin's ECEF position [m] (pymap3d's geodetic2ecef) and the sines / cosines of its latitude and
        longitude: computed once per frame."""
        o = self.origin
        lat, lon = o.lat_deg * _RAD_PER_DEG, o.lon_deg * _RAD_PER_DEG
        sin_lat, cos_lat, sin_lon, cos_lon = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        n = _WGS84_A_M ** 2 / math.hypot(_WGS84_A_M * cos_lat, _WGS84_B_M * sin_lat)  # prime vertical radius
        return ((n + o.alt_amsl_m) * cos_lat * cos_lon, (n + o.alt_amsl_m) * cos_lat * sin_lon,
                (n * (_WGS84_B_M / _WGS84_A_M) ** 2 + o.alt_amsl_m) * sin_lat, sin_lat, cos_lat, sin_lon, cos_lon)


# WGS84 as pymap3d has it (pymap3d.Ellipsoid.from_name("wgs84")): semi-major and semi-minor axes [m].
_WGS84_A_M, _WGS84_B_M = 6378137.0, 6356752.31424518
_WGS84_E_M = math.sqrt(_WGS84_A_M ** 2 - _WGS84_B_M ** 2)  # linear eccentricity
_RAD_PER_DEG, _DEG_PER_RAD = math.pi / 180.0, 180.0 / math.pi  # numpy's deg2rad / rad2deg factors


def _geodetic_from_ecef(x: float, y: float, z: float) -> tuple[float, float, float]:
    """pymap3d's ecef2geodetic (You, 2000: eqs. 4a-4c, 7, 13, without iterations) for one point, in floats:
    (latitude [deg], longitude [deg], height above the ellipsoid [m])."""
    a, b, e = _WGS84_A_M, _WGS84_B_M, _WGS84_E_M
    r = math.sqrt(x ** 2 + y ** 2 + z ** 2)
    u = math.sqrt(0.5 * (r ** 2 - e ** 2) + 0.5 * math.hypot(r ** 2 - e ** 2, 2 * e * z))  # eq. 4a
    hxy = math.hypot(x, y)
    hue = math.hypot(u, e)
    if abs(u) <= 1e-8 or abs(hxy) <= 1e-8:  # on the axis: pymap3d's isclose(., 0) (its absolute tolerance 1e-8)
        beta = 0.0 if abs(z) <= 1e-8 else math.copysign(math.pi / 2, z)
    else:
        beta = math.atan(hue / u * z / hxy)  # eq. 4b
        beta += ((b * u - a * hue + e ** 2) * math.sin(beta)) / (a * hue * 1 / math.cos(beta) - e ** 2 * math.cos(beta))
    lat = math.atan(a / b * math.tan(beta))  # eq. 4c
    cos_beta = math.cos(beta)
    lim = math.pi / 2 - 2.220446049250313e-16  # pymap3d's patch for the poles
    if beta >= lim:
        lat, cos_beta = math.pi / 2, 0.0
    elif beta <= -lim:
        lat, cos_beta = -math.pi / 2, 0.0
    alt = math.hypot(z - b * math.sin(beta), hxy - a * cos_beta)  # eq. 7
    if x ** 2 / a ** 2 + y ** 2 / a ** 2 + z ** 2 / b ** 2 < 1:  # inside the ellipsoid
        alt = -alt
    return lat * _DEG_PER_RAD, math.atan2(y, x) * _DEG_PER_RAD, alt


def ned_from_enu(v: tuple[float, float, float]) -> Vec3:
    """(north, east, down) of an ENU vector (east, north, up): any unit."""
    return Vec3(v[1], v[0], -v[2])


def enu_from_ned(v: tuple[float, float, float]) -> Vec3:
    """(east, north, up) of a NED vector (north, east, down): the same swap, its own inverse."""
    return Vec3(v[1], v[0], -v[2])


def wrap_pi(angle_rad: float) -> float:
    """``angle_rad`` wrapped to (-pi, pi]."""
    a = math.remainder(angle_rad, math.tau)
    return math.pi if a == -math.pi else a


def yaw_enu_from_heading_ned_rad(heading_rad: float) -> float:
    """ENU yaw (0 = east, counter-clockwise) [rad] of a NED heading (0 = north, clockwise) [rad], in (-pi, pi]."""
    return wrap_pi(math.pi / 2.0 - heading_rad)


def heading_ned_from_yaw_enu_rad(yaw_rad: float) -> float:
    """NED heading (0 = north, clockwise) [rad] of an ENU yaw (0 = east, counter-clockwise) [rad], in (-pi, pi]."""
    return wrap_pi(math.pi / 2.0 - yaw_rad)


def ned_frd_from_enu_flu(r: Mat3) -> Mat3:
    """R_ned_frd = T R_enu_flu B (T: ENU -> NED, B: FRD -> FLU, both axis flips): its own inverse."""
    a, b, c, d, e, f, g, h, i = r
    # rows of ENU->NED: (0 1 0), (1 0 0), (0 0 -1); columns of FRD->FLU: diag(1, -1, -1)
    return Mat3(d, -e, -f, a, -b, -c, -g, h, i)


def attitude_ned(state: VehicleState) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """(roll, pitch, yaw) Z-Y-X [rad] and quaternion (w, x, y, z) of the FRD body in NED, MAVLink's convention."""
    r = ned_frd_from_enu_flu(rotation_from_quat(state.attitude))
    return _euler_ned(r), tuple(quat_from_rotation(r))


def euler_ned(state: VehicleState) -> tuple[float, float, float]:
    """(roll, pitch, yaw) Z-Y-X [rad] of the FRD body in NED: :func:`attitude_ned`'s angles without its
    quaternion (the health check's, at the position rate)."""
    return _euler_ned(ned_frd_from_enu_flu(rotation_from_quat(state.attitude)))


def _euler_ned(r: Mat3) -> tuple[float, float, float]:
    roll = math.atan2(r.m32, r.m33)
    pitch = -math.asin(max(-1.0, min(1.0, r.m31)))
    yaw = math.atan2(r.m21, r.m11)
    return roll, pitch, yaw


def rates_frd(state: VehicleState) -> tuple[float, float, float]:
    """The body rates about FRD's axes [rad/s]."""
    p, q, r = state.body_rate_rad_s
    return p, -q, -r


def frd_from_flu(v) -> tuple[float, float, float]:
    """A body FLU vector in FRD (the same axis flip): any unit."""
    return v[0], -v[1], -v[2]
