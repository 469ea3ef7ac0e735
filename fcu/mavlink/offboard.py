"""The offboard and manual-control inputs of the MAVLink edge: setpoint and stick messages to the core.

SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT, SET_ATTITUDE_TARGET (decoded by
:mod:`fcu.mavlink.setpoint_decoding`) and MANUAL_CONTROL go to the autopilot's
:class:`~fcu.core.setpoint_flight.SetpointFlight` (through :meth:`Autopilot.offboard_setpoint` and
:meth:`Autopilot.manual_control`), which keeps the latest good one, stamped with vehicle time. The edge's inbound switch has already dropped setpoints for another system or component (PX4
takes its own ids or 0); MANUAL_CONTROL names its system in ``target`` and is dropped here unless it is
ours or 0, as PX4 does.

Bad input gets a clear answer and loses nothing: a setpoint that cannot be flown (non-finite field, a
type_mask or frame PX4 would not fly) is counted and said in a STATUSTEXT, the last good setpoint stays;
one beyond the limits is clamped and said too. The edge's STATUSTEXT sends the same text at most once a
second of wall time (the repeats counted), so a 1,000/s stream of bad setpoints gives one text a second.
Cost per message: a decode and a check, tens of microseconds, inside the edge's input budget per tick.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from fcu.core.autopilot import Autopilot
from fcu.core.setpoints import Accepted, Rejected
from fcu.mavlink import setpoint_decoding as sd
from quadrotor.geodesy import LocalFrame

_LIMITS = {
    "velocity_xy_m_s": "MPC_XY_VEL_MAX", "velocity_z_m_s": "MPC_Z_VEL_MAX_UP/_DN",
    "acceleration_xy_m_s2": "MPC_ACC_HOR", "acceleration_z_m_s2": "MPC_ACC_UP_MAX/MPC_ACC_DOWN_MAX",
    "yaw_rate_rad_s": "MPC_YAWRAUTO_MAX", "thrust_normalised": "0..1", "body_rate_rad_s": "MC_*RATE_MAX",
}


@dataclass
class OffboardStats:
    setpoints: int = 0  # taken (clamped ones included)
    rejected: int = 0  # not finite or not flyable: ignored, the last good one kept
    clamped: int = 0
    sticks: int = 0
    foreign_sticks: int = 0  # MANUAL_CONTROL for another system


class OffboardInputs:
    """The four inbound handlers; ``here`` gives the vehicle's latest (position ENU, attitude) for body frames."""

    def __init__(self, autopilot: Autopilot, frame: LocalFrame, system_id: int,
                 statustext: Callable[[int, str], None], here: Callable[[], sd.Here]) -> None:
        self.autopilot = autopilot
        self.frame = frame
        self.system_id = system_id
        self.statustext = statustext
        self.here = here
        self.stats = OffboardStats()

    def handlers(self) -> dict[str, Callable[[Any, float], None]]:
        return {
            "SET_POSITION_TARGET_LOCAL_NED": self.on_local_ned,
            "SET_POSITION_TARGET_GLOBAL_INT": self.on_global_int,
            "SET_ATTITUDE_TARGET": self.on_attitude_target,
            "MANUAL_CONTROL": self.on_manual_control,
        }

    def on_local_ned(self, m: Any, now_s: float) -> None:
        decoded = sd.decode_local_ned(m.type_mask, m.coordinate_frame, (m.x, m.y, m.z), (m.vx, m.vy, m.vz),
                                      (m.afx, m.afy, m.afz), m.yaw, m.yaw_rate, self.here())
        self._take("SET_POSITION_TARGET_LOCAL_NED", decoded, now_s)

    def on_global_int(self, m: Any, now_s: float) -> None:
        home_amsl = self.frame.geodetic_from_enu(tuple(self.autopilot.status.home_m)).alt_amsl_m
        decoded = sd.decode_global_int(m.type_mask, m.coordinate_frame, m.lat_int, m.lon_int, m.alt,
                                       (m.vx, m.vy, m.vz), (m.afx, m.afy, m.afz), m.yaw, m.yaw_rate, self.frame,
                                       home_amsl)
        self._take("SET_POSITION_TARGET_GLOBAL_INT", decoded, now_s)

    def on_attitude_target(self, m: Any, now_s: float) -> None:
        decoded = sd.decode_attitude_target(m.type_mask, tuple(m.q), (m.body_roll_rate, m.body_pitch_rate,
                                                                      m.body_yaw_rate), m.thrust)
        self._take("SET_ATTITUDE_TARGET", decoded, now_s)

    def _take(self, name: str, decoded: Any, now_s: float) -> None:
        if isinstance(decoded, Rejected):
            self._reject(decoded.reason)
            return
        result = self.autopilot.offboard_setpoint(decoded, now_s)
        if isinstance(result, Rejected):
            self._reject(f"{name}: {result.reason}")
            return
        self.stats.setpoints += 1
        if result.clamped:
            self.stats.clamped += 1
            limits = ", ".join(f"{f} ({_LIMITS.get(f, 'limit')})" for f in result.clamped)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"{name} clamped: {limits}")

    def _reject(self, reason: str) -> None:
        self.stats.rejected += 1
        self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Setpoint ignored: {reason}")

    def on_manual_control(self, m: Any, now_s: float) -> None:
        if m.target not in (0, self.system_id):  # PX4: its own id or 0 (mavlink_receiver "Check target")
            self.stats.foreign_sticks += 1
            return
        result = self.autopilot.manual_control(m.x, m.y, m.z, m.r, now_s)
        if isinstance(result, Accepted):
            self.stats.sticks += 1
            if result.clamped:
                self.statustext(mavlink.MAV_SEVERITY_WARNING,
                                f"MANUAL_CONTROL clamped: {', '.join(result.clamped)} beyond +-1000 (z 0..1000)")
        else:
            self.stats.rejected += 1
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Sticks ignored: {result.reason}")
