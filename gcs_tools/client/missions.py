"""Missions: the plan's items (:class:`PlanItem`) and the client side of the mission protocol.

:class:`MissionsMixin` adds upload, download, clear and set-current to
:class:`~gcs_tools.client.link.Link`; a :class:`~gcs_tools.client.vehicle_link.VehicleLink` has them.
A transaction the autopilot refuses raises :class:`MissionError` with its MAV_MISSION_RESULT and the
reason from its STATUSTEXT; one it stops answering, :class:`~gcs_tools.client.link.LinkTimeoutError`.
The INT wire form of x / y is the vocabulary's (:func:`fcu.mavlink.vocabulary.int_xy`), the same the
autopilot decodes with.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink import vocabulary
from fcu.mavlink.vocabulary import MavResult, MissionResult, MissionType, enum_name, float32, same_float
from gcs_tools.client.commands import CommandsMixin
from gcs_tools.client.link import CommandRejectedError, LinkTimeoutError, MavlinkClientError, ProtocolError
from quadrotor.geodesy import DEFAULT_ORIGIN, GeoPoint, LocalFrame, heading_ned_from_yaw_enu_rad
from quadrotor.scenario import PAPER_MISSION


class MissionError(MavlinkClientError):
    """A mission transaction ended with a MISSION_ACK other than ACCEPTED."""

    def __init__(self, result_code: int, message: str) -> None:
        super().__init__(message)
        self.result_code = int(result_code)
        self.message = message

    @property
    def result(self) -> MissionResult | int:
        """The MAV_MISSION_RESULT as an enum when known."""
        try:
            return MissionResult(self.result_code)
        except ValueError:
            return self.result_code


# ---- mission items ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlanItem:
    """One mission item as a plan holds it, independent of its wire form.

    ``x`` / ``y``: latitude / longitude [deg] in global frames (0, 3, 5, 6), metres in local frames
    (1 LOCAL_NED, 4 LOCAL_ENU), the raw param5 / param6 otherwise (frame 2 MISSION). ``z``: metres
    (AMSL or relative to home, as the frame says). ``p1..p4``: the command's param1..param4
    (NAV_WAYPOINT: hold [s], acceptance radius [m], pass radius [m], yaw [deg, NED heading]).
    """

    command: int
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    p1: float = 0.0
    p2: float = 0.0
    p3: float = 0.0
    p4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: bool = True

    # -- constructors --
    @classmethod
    def waypoint(cls, lat_deg: float, lon_deg: float, rel_alt_m: float, *, hold_s: float = 0.0,
                 acceptance_radius_m: float = 0.0, yaw_deg: float = math.nan) -> PlanItem:
        """NAV_WAYPOINT in GLOBAL_RELATIVE_ALT_INT (what QGroundControl sends); yaw = NED heading [deg]."""
        return cls(mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, hold_s,
                   acceptance_radius_m, 0.0, yaw_deg, lat_deg, lon_deg, rel_alt_m)

    @classmethod
    def takeoff(cls, lat_deg: float, lon_deg: float, rel_alt_m: float) -> PlanItem:
        """NAV_TAKEOFF at a point to ``rel_alt_m`` above home (the *_INT form has no NaN for "here")."""
        return cls(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0.0, 0.0, 0.0, math.nan,
                   lat_deg, lon_deg, rel_alt_m)

    @classmethod
    def land(cls, lat_deg: float, lon_deg: float) -> PlanItem:
        """NAV_LAND at a point."""
        return cls(mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0.0, 0.0, 0.0, math.nan,
                   lat_deg, lon_deg, 0.0)

    @classmethod
    def return_to_launch(cls) -> PlanItem:
        return cls(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_FRAME_MISSION)

    @classmethod
    def change_speed(cls, speed_m_s: float) -> PlanItem:
        """DO_CHANGE_SPEED: ground speed (type 1) ``speed_m_s``, throttle unchanged (-1)."""
        return cls(mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_FRAME_MISSION, 1.0, speed_m_s, -1.0)

    # -- wire forms --
    def int_xy(self) -> tuple[int, int]:
        """x / y as MISSION_ITEM_INT carries them (deg x 1e7, m x 1e4, or raw; NaN -> 0)."""
        return vocabulary.int_xy(self.frame, self.x, self.y)

    def to_message(self, seq: int, target_system: int, target_component: int, *,
                   mission_type: int = MissionType.MISSION, int_form: bool = True, current: bool = False):
        """This item as a MISSION_ITEM_INT (``int_form``) or legacy MISSION_ITEM message."""
        common = dict(target_system=target_system, target_component=target_component, seq=seq, frame=self.frame,
                      command=self.command, current=int(current), autocontinue=int(self.autocontinue),
                      param1=self.p1, param2=self.p2, param3=self.p3, param4=self.p4, z=self.z,
                      mission_type=int(mission_type))
        if int_form:
            x, y = self.int_xy()
            return mavlink.MAVLink_mission_item_int_message(x=x, y=y, **common)
        return mavlink.MAVLink_mission_item_message(x=self.x, y=self.y, **common)

    @classmethod
    def from_message(cls, msg) -> PlanItem:
        """A MISSION_ITEM_INT or MISSION_ITEM back as a plan item (x / y in degrees or metres)."""
        x, y = float(msg.x), float(msg.y)
        if msg.get_type() == "MISSION_ITEM_INT":
            x, y = vocabulary.float_xy(msg.frame, msg.x, msg.y)
        return cls(msg.command, msg.frame, msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z,
                   bool(msg.autocontinue))

    def quantized(self, int_form: bool = True) -> PlanItem:
        """This item as it comes back from a round trip in that wire form (float32 fields, x / y on
        the 1e-7 deg / 1e-4 m grid of the *_INT form)."""
        p = [float32(v) for v in (self.p1, self.p2, self.p3, self.p4, self.z)]
        if int_form:
            x, y = vocabulary.float_xy(self.frame, *self.int_xy())
        else:
            x, y = float32(self.x), float32(self.y)
        return replace(self, p1=p[0], p2=p[1], p3=p[2], p4=p[3], x=x, y=y, z=p[4])

    def same_as(self, other: PlanItem) -> bool:
        """Field-by-field equality where NaN equals NaN (``==`` says NaN != NaN)."""
        if (self.command, self.frame, self.autocontinue) != (other.command, other.frame, other.autocontinue):
            return False
        return all(same_float(getattr(self, f), getattr(other, f)) for f in ("p1", "p2", "p3", "p4", "x", "y", "z"))


def paper_mission_items(origin: GeoPoint = DEFAULT_ORIGIN,
                        home_enu_m: tuple[float, float, float] = PAPER_MISSION.home_m) -> list[PlanItem]:
    """The paper's waypoints r1..r9 as NAV_WAYPOINT items in GLOBAL_RELATIVE_ALT_INT, as QGroundControl
    would upload them: lat / lon of each ENU point [m] around ``origin``, z = ENU up minus the home's up
    (altitude relative to home [m]), param4 = the NED heading [deg] of the paper's ENU yaw."""
    frame = LocalFrame(origin)
    items = []
    for enu_m, yaw_deg in zip(PAPER_MISSION.waypoints_m, PAPER_MISSION.yaws_deg, strict=True):
        point = frame.geodetic_from_enu(enu_m)
        heading_deg = math.degrees(heading_ned_from_yaw_enu_rad(math.radians(yaw_deg)))
        items.append(PlanItem.waypoint(point.lat_deg, point.lon_deg, enu_m[2] - home_enu_m[2], yaw_deg=heading_deg))
    return items


# ---- the mission protocol, ground-station side ------------------------------------------------------


class MissionsMixin(CommandsMixin):
    """The mission methods of :class:`~gcs_tools.client.vehicle_link.VehicleLink`."""

    def _mission_filter(self, mission_type: int) -> Callable[[Any], bool]:
        return lambda m: self._addressed_to_us(m) and getattr(m, "mission_type", 0) == mission_type

    def _mission_error(self, result: int, what: str, texts_from: int) -> MissionError:
        name = enum_name(MissionResult, result)
        # The autopilot says why in a STATUSTEXT, usually right after the ACK.
        try:
            reason = self.wait_statustext("mission", 0.5, after=texts_from).text
        except LinkTimeoutError:
            reason = ""
        return MissionError(result, f"{what}: {name}" + (f" ({reason})" if reason else ""))

    def upload_mission(self, items: Sequence[PlanItem], mission_type: int = MissionType.MISSION, *,
                       item_form: str = "auto", item_timeout_s: float = 0.5, retries: int = 5,
                       timeout_s: float | None = None) -> None:
        """Upload ``items`` (the client side of the mission protocol). ``item_form``: ``"auto"`` and
        ``"int"`` answer either request with MISSION_ITEM_INT (1e-7 degrees; an autopilot that asked with a
        legacy MISSION_REQUEST takes it and goes on in that form, as PX4 does), ``"float"`` always sends
        the legacy MISSION_ITEM (float32 degrees: about 0.4 m). COUNT or the last item is re-sent after ``item_timeout_s``
        [s] without an answer (at most ``retries`` times in a row); re-requested items are re-sent.
        MissionError on a non-ACCEPTED MISSION_ACK, LinkTimeoutError when the autopilot stops answering."""
        if item_form not in ("auto", "int", "float"):
            raise ValueError(f"item_form must be 'auto', 'int' or 'float', got {item_form!r}")
        n = len(items)
        deadline = time.monotonic() + (timeout_s if timeout_s is not None else 10.0 + 0.1 * n)
        texts_from = len(self.statustexts())
        kinds = ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK")
        with self.subscribe(kinds, self._mission_filter(mission_type)) as sub:
            def send_count() -> None:
                self.send(mavlink.MAVLink_mission_count_message(self.target_system, self.target_component, n,
                                                                int(mission_type)))

            resend: Callable[[], None] = send_count
            waiting_for = "MISSION_REQUEST for item 0"
            resend()
            tries_left = retries
            highest = -1
            while True:
                got = sub.poll(min(item_timeout_s, deadline - time.monotonic()))
                if got is None:
                    if tries_left == 0 or time.monotonic() >= deadline:
                        raise LinkTimeoutError(f"mission upload ({n} items): no {waiting_for} after {retries} re-sends")
                    tries_left -= 1
                    resend()
                    continue
                msg = got.msg
                if msg.get_type() == "MISSION_ACK":
                    if msg.type != MissionResult.ACCEPTED:
                        raise self._mission_error(msg.type, f"mission upload ({n} items) refused", texts_from)
                    if highest < n - 1:  # a late ACK of an earlier transaction (duplicated or delayed): not ours
                        continue
                    return
                seq = msg.seq
                if not 0 <= seq < n:
                    raise ProtocolError(f"mission upload: the autopilot asked for item {seq} of {n}")
                int_form = item_form != "float"
                item_msg = items[seq].to_message(seq, self.target_system, self.target_component,
                                                 mission_type=mission_type, int_form=int_form)

                def resend_item(m=item_msg) -> None:
                    self.send(m)

                resend = resend_item
                resend()
                if seq > highest:
                    highest = seq
                    tries_left = retries
                else:  # a re-request counts as a retry, so a stuck autopilot cannot keep us forever
                    if tries_left == 0:
                        raise LinkTimeoutError(f"mission upload: item {seq} re-requested more than {retries} times")
                    tries_left -= 1
                waiting_for = "MISSION_ACK" if seq == n - 1 else f"MISSION_REQUEST for item {seq + 1}"

    def download_mission(self, mission_type: int = MissionType.MISSION, *, use_int: bool = True,
                         item_timeout_s: float = 0.5, retries: int = 5) -> list[PlanItem]:
        """Download the stored mission: MISSION_REQUEST_LIST, then each item with MISSION_REQUEST_INT
        (``use_int``) or legacy MISSION_REQUEST, then our MISSION_ACK. Re-sends after ``item_timeout_s``."""
        texts_from = len(self.statustexts())
        kinds = ("MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_ACK")
        with self.subscribe(kinds, self._mission_filter(mission_type)) as sub:
            def wait(kind: str, ok: Callable[[Any], bool], send: Callable[[], None], what: str):
                for _ in range(retries + 1):
                    send()
                    end = time.monotonic() + item_timeout_s
                    while (got := sub.poll(end - time.monotonic())) is not None:
                        m = got.msg
                        if m.get_type() == "MISSION_ACK":
                            if m.type == MissionResult.ACCEPTED:  # a late ACK of an earlier upload: not ours
                                continue
                            raise self._mission_error(m.type, f"mission download refused at {what}", texts_from)
                        if m.get_type() == kind and ok(m):
                            return m
                raise LinkTimeoutError(f"mission download: no {what} after {retries + 1} tries")

            count_msg = wait("MISSION_COUNT", lambda m: True, lambda: self.send(
                mavlink.MAVLink_mission_request_list_message(self.target_system, self.target_component,
                                                             int(mission_type))), "MISSION_COUNT")
            items = []
            kind = "MISSION_ITEM_INT" if use_int else "MISSION_ITEM"
            request = (mavlink.MAVLink_mission_request_int_message if use_int
                       else mavlink.MAVLink_mission_request_message)
            for seq in range(count_msg.count):
                m = wait(kind, lambda m, s=seq: m.seq == s, lambda s=seq: self.send(
                    request(self.target_system, self.target_component, s, int(mission_type))), f"{kind} {seq}")
                items.append(PlanItem.from_message(m))
            self.send(mavlink.MAVLink_mission_ack_message(self.target_system, self.target_component,
                                                         MissionResult.ACCEPTED, int(mission_type)))
            return items

    def clear_mission(self, mission_type: int = MissionType.MISSION, *, timeout_s: float = 0.5,
                      retries: int = 3) -> None:
        """MISSION_CLEAR_ALL; MissionError unless ACKed ACCEPTED."""
        texts_from = len(self.statustexts())
        with self.subscribe("MISSION_ACK", self._mission_filter(mission_type)) as sub:
            for _ in range(retries + 1):
                self.send(mavlink.MAVLink_mission_clear_all_message(self.target_system, self.target_component,
                                                                   int(mission_type)))
                got = sub.poll(timeout_s)
                if got is not None:
                    if got.msg.type != MissionResult.ACCEPTED:
                        raise self._mission_error(got.msg.type, "mission clear refused", texts_from)
                    return
        raise LinkTimeoutError(f"no MISSION_ACK for MISSION_CLEAR_ALL after {retries + 1} tries")

    def set_current(self, seq: int, *, use_command: bool = False, timeout_s: float = 1.0, retries: int = 3):
        """Make item ``seq`` current with MISSION_SET_CURRENT, or MAV_CMD_DO_SET_MISSION_CURRENT
        (``use_command``); returns the MISSION_CURRENT that reports it. CommandRejectedError if the command is
        refused, LinkTimeoutError if no MISSION_CURRENT with that seq follows."""
        with self.subscribe("MISSION_CURRENT", lambda m: m.seq == seq) as sub:
            if use_command:
                result = self.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, float(seq))
                if result != MavResult.ACCEPTED:
                    raise CommandRejectedError(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, result,
                                          f"DO_SET_MISSION_CURRENT({seq}) refused: {result.name}")
                return sub.get(timeout_s, f"MISSION_CURRENT seq {seq}")
            for _ in range(retries + 1):
                self.send(mavlink.MAVLink_mission_set_current_message(self.target_system, self.target_component,
                                                                     seq))
                got = sub.poll(timeout_s)
                if got is not None:
                    return got.msg
        raise LinkTimeoutError(f"no MISSION_CURRENT with seq {seq} after MISSION_SET_CURRENT")
