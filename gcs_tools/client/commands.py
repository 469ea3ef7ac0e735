"""Commands to the autopilot (COMMAND_LONG / COMMAND_INT with retries): the command methods of a link.

:class:`CommandsMixin` adds them to :class:`~gcs_tools.client.link.Link`; a
:class:`~gcs_tools.client.vehicle_link.VehicleLink` has them. Simple commands return the
COMMAND_ACK's :class:`~fcu.mavlink.vocabulary.MavResult`; :meth:`CommandsMixin.request_message`,
which must succeed to return the message it asked for, raises
:class:`~gcs_tools.client.link.CommandRejectedError` otherwise.
"""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink.vocabulary import FORCE_ARM_DISARM_MAGIC, MavResult, command_int_xy
from gcs_tools.client.link import CommandRejectedError, Link, LinkTimeoutError, ProtocolError


def message_name(msg_id: int) -> str:
    """The MAVLink message's name (``AUTOPILOT_VERSION``) of a message id; ValueError if unknown."""
    cls = mavlink.mavlink_map.get(msg_id)
    if cls is None:
        raise ValueError(f"unknown MAVLink message id {msg_id}")
    return cls.msgname


def command_name(cmd: int) -> str:
    """``MAV_CMD_...`` of a command id (``MAV_CMD <number>`` for one this dialect does not know)."""
    entry = mavlink.enums["MAV_CMD"].get(cmd)
    return entry.name if entry is not None else f"MAV_CMD {cmd}"


def _force_param(force: bool) -> float:
    """MAV_CMD_COMPONENT_ARM_DISARM param2."""
    return float(FORCE_ARM_DISARM_MAGIC) if force else 0.0


class CommandsMixin(Link):
    """The command methods of :class:`~gcs_tools.client.vehicle_link.VehicleLink`."""

    def command(self, cmd: int, *params: float, use_int: bool = False, frame: int = mavlink.MAV_FRAME_GLOBAL,
                timeout_s: float = 0.5, retries: int = 3) -> MavResult:
        """Send MAV_CMD ``cmd`` with up to 7 params as COMMAND_LONG (``confirmation`` counts the re-sends)
        or COMMAND_INT (``frame``; params 5 / 6 are x / y: lat / lon [deg] in global frames, metres in
        local ones, NaN = unset), re-sent every ``timeout_s`` without an answer, at most ``retries``
        times; waits through IN_PROGRESS. Returns the COMMAND_ACK's result; LinkTimeoutError if none came."""
        if len(params) > 7:
            raise ValueError(f"a command has at most 7 params, got {len(params)}")
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        with self.subscribe("COMMAND_ACK", lambda m: m.command == cmd and self._addressed_to_us(m)) as sub:
            for attempt in range(retries + 1):
                if use_int:
                    self.send(mavlink.MAVLink_command_int_message(
                        self.target_system, self.target_component, frame, cmd, 0, 0, *p[:4],
                        *command_int_xy(frame, p[4], p[5]), p[6]))
                else:
                    self.send(mavlink.MAVLink_command_long_message(
                        self.target_system, self.target_component, cmd, min(attempt, 255), *p))
                deadline = time.monotonic() + timeout_s
                while True:
                    got = sub.poll(deadline - time.monotonic())
                    if got is None:
                        break  # re-send
                    if got.msg.result == MavResult.IN_PROGRESS:
                        deadline = time.monotonic() + timeout_s  # still working: keep waiting, do not re-send
                        continue
                    try:
                        return MavResult(got.msg.result)
                    except ValueError:
                        raise ProtocolError(f"COMMAND_ACK for {command_name(cmd)} with unknown result "
                                            f"{got.msg.result}") from None
        raise LinkTimeoutError(f"no COMMAND_ACK for {command_name(cmd)} ({cmd}) after {retries + 1} tries "
                               f"over {(retries + 1) * timeout_s:g} s")

    def arm(self, force: bool = False) -> MavResult:
        """MAV_CMD_COMPONENT_ARM_DISARM(1); ``force`` skips the checks (PX4's 21196)."""
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, _force_param(force))

    def disarm(self, force: bool = False) -> MavResult:
        """MAV_CMD_COMPONENT_ARM_DISARM(0); ``force`` also in the air (PX4's 21196)."""
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, _force_param(force))

    def takeoff(self, alt_amsl_m: float | None = None) -> MavResult:
        """MAV_CMD_NAV_TAKEOFF to ``alt_amsl_m`` [m above sea level, as PX4] where the vehicle is;
        None: the autopilot's MIS_TAKEOFF_ALT above home."""
        alt = math.nan if alt_amsl_m is None else alt_amsl_m
        return self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, alt)

    def land(self) -> MavResult:
        """MAV_CMD_NAV_LAND where the vehicle is."""
        return self.command(mavlink.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan)

    def rtl(self) -> MavResult:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        return self.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def start_mission(self, first_seq: int = 0, last_seq: int = 0) -> MavResult:
        """MAV_CMD_MISSION_START (param1 first item, param2 last item; 0, 0: the whole mission)."""
        return self.command(mavlink.MAV_CMD_MISSION_START, float(first_seq), float(last_seq))

    def set_px4_mode(self, main: int, sub: int = 0) -> MavResult:
        """MAV_CMD_DO_SET_MODE with PX4's main / sub mode (e.g. 4, 4 = AUTO.MISSION)."""
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                            float(main), float(sub))

    def reposition(self, lat_deg: float, lon_deg: float, alt_m: float, *, relative_alt: bool = True,
                   use_int: bool = True) -> MavResult:
        """MAV_CMD_DO_REPOSITION to a point: altitude relative to home (``relative_alt``) or AMSL [m]."""
        frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if relative_alt else mavlink.MAV_FRAME_GLOBAL_INT
        return self.command(mavlink.MAV_CMD_DO_REPOSITION, -1.0, float(mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE),
                            0.0, math.nan, lat_deg, lon_deg, alt_m, use_int=use_int, frame=frame)

    def set_message_interval(self, msg_id: int, interval_us: float) -> MavResult:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``interval_us`` [us] between messages (-1 stops, 0 default)."""
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), float(interval_us))

    def request_message(self, msg_id: int, *params: float, timeout_s: float = 2.0):
        """MAV_CMD_REQUEST_MESSAGE for message ``msg_id``; returns that message (the one it triggered).
        CommandRejectedError if refused, LinkTimeoutError if the message does not follow the ACK."""
        name = message_name(msg_id)
        with self.subscribe(name) as sub:
            result = self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, float(msg_id), *params)
            if result != MavResult.ACCEPTED:
                raise CommandRejectedError(mavlink.MAV_CMD_REQUEST_MESSAGE, result,
                                           f"REQUEST_MESSAGE({name}) refused: {result.name}")
            return sub.get(timeout_s, f"{name} after REQUEST_MESSAGE")
