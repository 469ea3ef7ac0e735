"""DO_ORBIT, DO_CHANGE_SPEED, DO_SET_HOME and DO_FLIGHTTERMINATION decoded into the core's terms.

Pure (no sockets, no clocks): each function takes the command's fields as the edge's one
:class:`~fcu.mavlink.edge.Command` carries them (COMMAND_LONG: x / y / z are param5..7, degrees and AMSL
metres, ``frame`` None; COMMAND_INT: x / y in 1e7 degrees, INT32_MAX = not set, z in the frame's altitude)
and gives back either the value for the core or a :class:`Refusal` (the MAV_RESULT and the STATUSTEXT).

As PX4 answers them (Commander.cpp, FlightTaskOrbit.cpp, navigator_main.cpp):
- DO_ORBIT 34: p1 radius [m] (signed, NaN keep), p2 velocity [m/s] (NaN keep), p3 ORBIT_YAW_BEHAVIOUR (NaN or
  5 UNCHANGED keep), p5 / p6 the centre (NaN or INT32_MAX: the vehicle's position), p7 its AMSL altitude in any frame, as
  PX4 reads it (NaN: the vehicle's).
  A radius outside [1, MC_ORBIT_RAD_MAX] is DENIED ("Orbit radius limit exceeded"); the speed is clamped
  (fcu.core.orbit). Here also DENIED, with the reason: a negative or infinite velocity, an unknown yaw
  behaviour, a latitude / longitude out of range, a non-global COMMAND_INT frame.
- DO_CHANGE_SPEED 178: p2 > 0 the horizontal speed, up to the mission item's limit; p2 <= 0 (-1, -2) back
  to the default (PX4's navigator resets its cruising speed); NaN or above the limit DENIED.
- DO_SET_HOME 179: p1 = 1 the current position; else p5 / p6 / p7 (latitude, longitude, AMSL altitude):
  any of them not finite is DENIED (PX4's answer), out of range DENIED too.
- DO_FLIGHTTERMINATION 185: p1 > 0.5 terminates (PX4 refuses p1 <= 0.5 and a disarmed vehicle with DENIED);
  refused DENIED while CBRK_FLIGHTTERM is not 0.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.orbit import OrbitCommand, YawBehaviour
from fcu.mavlink.mission_items import MAX_SPEED_M_S
from fcu.mavlink.vocabulary import GLOBAL_FRAMES, GLOBAL_RELATIVE_ALT_FRAMES, INT32_MAX, INT32_MIN, MavResult
from quadrotor.geodesy import GeoPoint, LocalFrame


class Refusal(NamedTuple):
    result: MavResult
    reason: str


class GlobalPoint(NamedTuple):
    """A command's point: latitude / longitude [deg] (None: not given) and altitude (None: not given)."""

    lat_deg: float | None
    lon_deg: float | None
    alt_m: float | None
    alt_relative: bool  # alt_m is above home (a relative COMMAND_INT frame), else AMSL


def global_point(x: float, y: float, z: float, frame: int | None, what: str) -> GlobalPoint | Refusal:
    """x / y / z of COMMAND_LONG (``frame`` None: degrees, NaN = not given) or COMMAND_INT (1e7 degrees,
    INT32_MAX = not given) as a :class:`GlobalPoint`; a frame that is not global, or a latitude / longitude
    out of range, is refused."""
    if frame is None:
        lat = x if math.isfinite(x) else None
        lon = y if math.isfinite(y) else None
    else:
        if frame not in GLOBAL_FRAMES or frame in (mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                                                   mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            return Refusal(MavResult.DENIED, f"{what}: frame {frame} is not a global frame (GLOBAL, GLOBAL_INT, "
                                             "GLOBAL_RELATIVE_ALT)")
        # INT32_MAX is "not set"; INT32_MIN is what a NaN degree becomes in a client's int cast (MAVSDK's
        # do_orbit with NaN latitude / longitude): not set either.
        lat = None if int(x) in (INT32_MAX, INT32_MIN) else int(x) * 1e-7
        lon = None if int(y) in (INT32_MAX, INT32_MIN) else int(y) * 1e-7
    if lat is not None and not -90.0 <= lat <= 90.0:
        return Refusal(MavResult.DENIED, f"{what}: latitude {lat:g} out of range [-90, 90]")
    if lon is not None and not -180.0 <= lon <= 180.0:
        return Refusal(MavResult.DENIED, f"{what}: longitude {lon:g} out of range [-180, 180]")
    alt = z if math.isfinite(z) else None
    return GlobalPoint(lat, lon, alt, frame in GLOBAL_RELATIVE_ALT_FRAMES)


def _up_m(point: GlobalPoint, frame: LocalFrame, home_up_m: float) -> float | None:
    """The point's altitude as ENU z [m] (None: not given)."""
    if point.alt_m is None:
        return None
    if point.alt_relative:
        return home_up_m + point.alt_m
    return frame.enu_from_geodetic(GeoPoint(frame.origin.lat_deg, frame.origin.lon_deg, point.alt_m))[2]


def decode_orbit(params: tuple[float, float, float, float], x: float, y: float, z: float, frame: int | None,
                 local: LocalFrame, home_up_m: float) -> OrbitCommand | Refusal:
    """DO_ORBIT as an :class:`~fcu.core.orbit.OrbitCommand` (PX4's limits applied by the core's resolve)."""
    radius, velocity, yaw = params[0], params[1], params[2]
    if math.isinf(radius):
        return Refusal(MavResult.DENIED, "Orbit: radius must be finite (NaN keeps it)")
    if math.isinf(velocity) or (math.isfinite(velocity) and velocity < 0.0):
        return Refusal(MavResult.DENIED, f"Orbit: velocity {velocity:g} m/s must be >= 0 (NaN keeps it; the "
                                         "radius' sign sets the direction)")
    behaviour = None
    if math.isfinite(yaw) and yaw != mavlink.ORBIT_YAW_BEHAVIOUR_UNCHANGED:  # 5: keep it, as NaN
        if yaw != int(yaw) or int(yaw) not in tuple(YawBehaviour):
            return Refusal(MavResult.DENIED, f"Orbit: yaw behaviour {yaw:g} unknown (ORBIT_YAW_BEHAVIOUR 0..5)")
        behaviour = YawBehaviour(int(yaw))
    elif math.isinf(yaw):
        return Refusal(MavResult.DENIED, "Orbit: yaw behaviour must be finite (NaN keeps it)")
    point = global_point(x, y, z, frame, "Orbit")
    if isinstance(point, Refusal):
        return point
    if (point.lat_deg is None) != (point.lon_deg is None):
        return Refusal(MavResult.DENIED, "Orbit: centre needs both latitude and longitude (or neither)")
    point = point._replace(alt_relative=False)  # PX4's orbit reads param7 as AMSL whatever the frame (MAVSDK's)
    center = None
    if point.lat_deg is not None:
        east, north, _ = local.enu_from_geodetic(GeoPoint(point.lat_deg, point.lon_deg, local.origin.alt_amsl_m))
        center = (east, north)
    return OrbitCommand(radius_m=radius if math.isfinite(radius) else None,
                        speed_m_s=velocity if math.isfinite(velocity) else None, yaw_behaviour=behaviour,
                        center_en_m=center, center_up_m=_up_m(point, local, home_up_m))


class SpeedChange(NamedTuple):
    speed_m_s: float | None  # None: back to MPC_XY_CRUISE


def decode_change_speed(params: tuple[float, float, float, float]) -> SpeedChange | Refusal:
    """DO_CHANGE_SPEED's p2 as PX4's navigator reads it (the speed type p1 is not told apart, as PX4)."""
    speed = params[1]
    if not math.isfinite(speed):
        return Refusal(MavResult.DENIED, f"Change speed: speed {speed!r} is not a number")
    if speed <= 0.0:
        return SpeedChange(None)
    if speed > MAX_SPEED_M_S:
        return Refusal(MavResult.DENIED, f"Change speed: {speed:g} m/s above {MAX_SPEED_M_S:g} m/s")
    return SpeedChange(speed)


class HomeChange(NamedTuple):
    position_m: tuple[float, float, float] | None  # ENU [m]; None: where the vehicle is
    manual: bool  # given coordinates (kept at arming)


def decode_set_home(params: tuple[float, float, float, float], x: float, y: float, z: float, frame: int | None,
                    local: LocalFrame, home_up_m: float) -> HomeChange | Refusal:
    """DO_SET_HOME: p1 > 0.5 the current position (PX4's test), else the given latitude / longitude / altitude."""
    if params[0] > 0.5:
        return HomeChange(None, False)
    point = global_point(x, y, z, frame, "Set home")
    if isinstance(point, Refusal):
        return point
    if point.lat_deg is None or point.lon_deg is None or point.alt_m is None:
        return Refusal(MavResult.DENIED, "Set home denied: latitude, longitude and altitude must be finite "
                                         "(or param1 = 1 for the current position)")
    east, north, _ = local.enu_from_geodetic(GeoPoint(point.lat_deg, point.lon_deg, local.origin.alt_amsl_m))
    return HomeChange((east, north, _up_m(point, local, home_up_m)), True)


def termination_refusal(params: tuple[float, float, float, float], enabled: bool) -> Refusal | None:
    """DO_FLIGHTTERMINATION's refusals before the core (which refuses it disarmed); None: pass it on."""
    if not params[0] > 0.5:  # also NaN
        return Refusal(MavResult.DENIED, f"Flight termination: param1 {params[0]!r} is not > 0.5 (terminate)")
    if not enabled:
        return Refusal(MavResult.DENIED, "Flight termination denied: disabled by CBRK_FLIGHTTERM (0 enables it)")
    return None
