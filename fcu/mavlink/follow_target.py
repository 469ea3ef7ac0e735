"""FOLLOW_TARGET in: a follow-me target's position for the core (PX4's ``handle_message_follow_target``).

The message (MAVLink common): ``lat`` / ``lon`` [1e-7 deg], ``alt`` [m AMSL], ``vel`` [m/s, NED], ``acc``,
``attitude_q``, ``rates``, ``position_cov``, ``est_capabilities`` (bit 0 position, 1 velocity, 2 acceleration,
3 attitude, 4 rates) and the sender's ``timestamp`` [ms]. MAVSDK's FollowMe sends it once a second and at
every ``set_target_location`` while the vehicle is in AUTO.FOLLOW_TARGET, with bit 0 only and its velocity
(NaN unless the user gives one). As PX4 reads it: the sample is stamped with its arrival (vehicle time, the
sender's clock is not ours), lat, lon, alt and the velocity are taken, the rest is not used, and the velocity
counts whenever its three components are finite (PX4 does not look at the bits either). NED becomes ENU and
the geodetic position a local one here and only here.

Bad input gets a clear answer and loses nothing: a latitude or longitude out of range or not finite, an
altitude not finite, or no position at all (bit 0 clear with lat = lon = 0, where PX4 would fly to the
Gulf of Guinea) is dropped with a STATUSTEXT (the edge sends the same text at most once a second) and
counted; the last good target stays. A velocity that is not all finite makes the sample position-only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.autopilot import Autopilot
from fcu.core.follow_target import FollowTargetEvent, FollowTargetFound, FollowTargetLost, TargetSample
from quadrotor.geodesy import GeoPoint, LocalFrame, enu_from_ned, geo_point_problem

POSITION_BIT = 1  # FOLLOW_TARGET.est_capabilities bit 0: the position is given
DEG_E7 = 1e-7


@dataclass
class FollowTargetStats:
    samples: int = 0  # decoded and handed to the core
    fused: int = 0  # of those, used by the estimator (PX4 fuses a position at most every 0.5 s)
    rejected: int = 0  # dropped as bad input


def decode_follow_target(lat_e7: int, lon_e7: int, alt_amsl_m: float, velocity_ned_m_s, est_capabilities: int,
                         frame: LocalFrame, now_s: float) -> TargetSample | str:
    """FOLLOW_TARGET's fields as the core's :class:`TargetSample` at vehicle time ``now_s``, or why not."""
    lat, lon = lat_e7 * DEG_E7, lon_e7 * DEG_E7
    if not est_capabilities & POSITION_BIT and lat_e7 == 0 and lon_e7 == 0:
        return "no position (est_capabilities bit 0 clear, lat = lon = 0)"
    problem = geo_point_problem(lat, lon, alt_amsl_m)
    if problem is not None:
        return problem
    position = frame.enu_from_geodetic(GeoPoint(lat, lon, float(alt_amsl_m)))
    velocity = tuple(float(v) for v in velocity_ned_m_s)
    velocity_enu = enu_from_ned(velocity) if all(math.isfinite(v) for v in velocity) else None
    return TargetSample(position, velocity_enu, now_s)


class FollowTargetInput:
    """The FOLLOW_TARGET handler and the texts of the core's follow-me events."""

    def __init__(self, autopilot: Autopilot, frame: LocalFrame, statustext: Callable[[int, str], None]) -> None:
        self.autopilot = autopilot
        self.frame = frame
        self.statustext = statustext
        self.stats = FollowTargetStats()

    def handlers(self) -> dict[str, Callable[[Any, float], None]]:
        return {"FOLLOW_TARGET": self.on_follow_target}

    def on_follow_target(self, m: Any, now_s: float) -> None:
        decoded = decode_follow_target(m.lat, m.lon, m.alt, m.vel, m.est_capabilities, self.frame, now_s)
        if isinstance(decoded, str):
            self.stats.rejected += 1
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"FOLLOW_TARGET ignored: {decoded}; last target kept")
            return
        self.stats.samples += 1
        self.stats.fused += bool(self.autopilot.follow_target(decoded))

    def on_event(self, event: FollowTargetEvent) -> None:
        if isinstance(event, FollowTargetLost):
            self.statustext(mavlink.MAV_SEVERITY_WARNING,
                            f"Follow-me: target lost (no FOLLOW_TARGET for {event.silence_s:.1f} s), holding")
        elif isinstance(event, FollowTargetFound):
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Follow-me: target found, following")
