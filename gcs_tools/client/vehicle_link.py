"""The ground-station side of MAVLink: one link to one autopilot, typed waits, commands, parameters, missions.

Shared by the ground tools (upload / download / fly / monitor / param) and by users' scripts::

    from gcs_tools.client.vehicle_link import connect, paper_mission_items

    with connect("udpin:127.0.0.1:14540") as link:
        link.upload_mission(paper_mission_items())
        link.arm()
        link.start_mission()
        link.wait_for("MISSION_ITEM_REACHED", lambda m: m.seq == 8, timeout_s=60.0)

Threads: one reader thread owns the socket's receive side (``recv`` is never called from anywhere
else) and hands every message from the autopilot to the subscriptions that want it, so concurrent
waits and telemetry tracking never steal each other's messages; one thread sends the ground
station's HEARTBEAT. Sends are serialised by a lock. Every wait is bounded by a timeout and raises
:class:`LinkTimeoutError` naming what did not arrive; protocol refusals raise :class:`MissionError` /
:class:`CommandRejectedError`, and simple commands return their ``MavResult``.

Units: SI, degrees for latitude / longitude / headings as MAVLink carries them; vehicle time is the
autopilot's ``time_boot_ms`` [s] (it runs faster than the wall clock in lockstep). Timeouts are
wall-clock seconds.
"""

from __future__ import annotations

import math
import os
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import Any, NamedTuple

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from fcu.mavlink.vocabulary import MavLandedState as LandedState
from fcu.mavlink.vocabulary import MissionResult, MissionType, xy_scale
from fcu.mavlink.vocabulary import _to_int32 as _vocabulary_to_int32


def to_int32(v: float, scale: float) -> int:
    return _vocabulary_to_int32(v, scale, 0)
from quadrotor.geodesy import DEFAULT_ORIGIN, GeoPoint, LocalFrame, heading_ned_from_yaw_enu_rad

__all__ = [
    "AUTOPILOT_COMPONENT_ID", "DEFAULT_ORIGIN", "GCS_COMPONENT_ID", "GCS_SYSTEM_ID", "PX4_LAND", "PX4_LOITER",
    "PX4_MISSION", "PX4_POSCTL", "PX4_RTL", "PX4_TAKEOFF", "CommandRejectedError", "LandedState", "LinkTimeoutError",
    "MavResult", "MavlinkClientError", "MissionError", "MissionResult", "MissionType", "ParamEncoding",
    "ParamSetResult", "ParamValue", "PlanItem", "ProtocolError", "Px4Mode", "Stamped", "StatusText", "Subscription",
    "VehicleLink", "connect", "decode_param", "encode_param", "float32", "mavlink", "paper_mission_items",
]

GCS_SYSTEM_ID = 255  # QGroundControl's default
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER
AUTOPILOT_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
FORCE_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2: force arm / disarm (PX4)
_INT32_MAX = 2**31 - 1  # COMMAND_INT x / y: "not set"
# MAV_FRAME values whose x / y are latitude / longitude [deg], and those whose x / y are local metres.


# ---- errors -----------------------------------------------------------------------------------------


class MavlinkClientError(Exception):
    """Base class of this module's errors."""


class LinkTimeoutError(MavlinkClientError, TimeoutError):
    """Something awaited did not arrive in time; the message names it."""


class ProtocolError(MavlinkClientError):
    """The autopilot answered, but inconsistently (e.g. two parameter counts)."""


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


class CommandRejectedError(MavlinkClientError):
    """A command that must succeed for the call to return (e.g. REQUEST_MESSAGE) was not ACCEPTED."""

    def __init__(self, command: int, result: int, message: str) -> None:
        super().__init__(message)
        self.command = command
        self.result = result


# ---- small typed values -----------------------------------------------------------------------------


class MavResult(IntEnum):
    """MAV_RESULT (COMMAND_ACK.result)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6
    COMMAND_LONG_ONLY = 7
    COMMAND_INT_ONLY = 8
    UNSUPPORTED_MAV_FRAME = 9


_PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
_PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
                 9: "PRECLAND"}


class Px4Mode(NamedTuple):
    """A PX4 flight mode: main mode and sub mode, as packed in HEARTBEAT.custom_mode."""

    main: int
    sub: int = 0

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode:
        """Decode PX4's ``custom_mode = (main << 16) | (sub << 24)``."""
        return cls((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | (self.sub << 24)

    @property
    def name(self) -> str:
        """E.g. ``AUTO.MISSION``, ``POSCTL``; numbers for modes PX4 does not name."""
        main = _PX4_MAIN.get(self.main, str(self.main))
        if self.main == 4:
            return f"{main}.{_PX4_AUTO_SUB.get(self.sub, str(self.sub))}"
        return main if self.sub == 0 else f"{main}.{self.sub}"


PX4_POSCTL = Px4Mode(3, 0)
PX4_TAKEOFF = Px4Mode(4, 2)
PX4_LOITER = Px4Mode(4, 3)  # "Hold"
PX4_MISSION = Px4Mode(4, 4)
PX4_RTL = Px4Mode(4, 5)
PX4_LAND = Px4Mode(4, 6)


class Stamped(NamedTuple):
    """A received message with its wall arrival time [s, time.monotonic] and the vehicle time then [s]."""

    msg: Any
    wall_s: float
    vehicle_s: float | None


@dataclass(frozen=True)
class StatusText:
    """One STATUSTEXT (chunks joined): MAV_SEVERITY, text, wall arrival time [s, time.monotonic] and
    the vehicle time [s] then (None before any timestamped message)."""

    severity: int
    text: str
    wall_s: float
    vehicle_s: float | None = None


@dataclass(frozen=True)
class ParamValue:
    """One PARAM_VALUE: name, value (decoded: an integer parameter's number, whatever the encoding),
    MAV_PARAM_TYPE, index, count, and ``raw_value``: the float32 field as it was on the wire."""

    name: str
    value: float
    param_type: int
    index: int
    count: int
    raw_value: float


@dataclass(frozen=True)
class ParamSetResult:
    """The answer to a PARAM_SET: ``value`` is what the autopilot echoed (the old value when refused)."""

    name: str
    accepted: bool
    value: float
    requested: float
    param_type: int


# MAV_PARAM_TYPE of the integer types up to 32 bits -> struct format of their bytes (little-endian).
_INT_PARAM_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


class ParamEncoding(IntEnum):
    """How integer parameters travel in PARAM_VALUE / PARAM_SET's float field."""

    C_CAST = 0  # the number cast to float (ArduPilot; MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
    BYTEWISE = 1  # the integer's bytes in the float's bytes (PX4; MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)


def decode_param(raw_value: float, param_type: int, encoding: ParamEncoding) -> float:
    """The value a PARAM_VALUE means: integer types decoded per ``encoding``; floats as they are."""
    fmt = _INT_PARAM_FORMATS.get(param_type)
    if fmt is None:
        return raw_value
    if encoding is ParamEncoding.BYTEWISE:
        size = struct.calcsize(fmt)
        return float(struct.unpack(fmt, struct.pack("<f", raw_value)[:size])[0])
    return raw_value


def encode_param(value: float, param_type: int, encoding: ParamEncoding) -> float:
    """The float32 field that carries ``value`` of ``param_type`` (a non-integer value for an integer
    type is sent cast, bytewise or not: there are no bits for it, the autopilot will refuse it)."""
    fmt = _INT_PARAM_FORMATS.get(param_type)
    if fmt is None or encoding is ParamEncoding.C_CAST or not float(value).is_integer():
        return float32(float(value))
    size = struct.calcsize(fmt)
    try:
        raw = struct.pack(fmt, int(value)) + b"\x00" * (4 - size)
    except struct.error:
        raise ValueError(f"{value!r} does not fit MAV_PARAM_TYPE {param_type}") from None
    return struct.unpack("<f", raw)[0]


def float32(value: float) -> float:
    """``value`` rounded to float32, as a Python float (what MAVLink's float fields carry)."""
    try:
        return struct.unpack("<f", struct.pack("<f", value))[0]
    except OverflowError:
        return math.copysign(math.inf, value)


def _same_float(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def _int_or_unset(value: float, scale: float) -> int:
    return _INT32_MAX if not math.isfinite(value) else to_int32(value, scale)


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
        scale = xy_scale(self.frame)
        return to_int32(self.x, scale), to_int32(self.y, scale)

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
            scale = xy_scale(msg.frame)
            x, y = x / scale, y / scale
        return cls(msg.command, msg.frame, msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z,
                   bool(msg.autocontinue))

    def quantized(self, int_form: bool = True) -> PlanItem:
        """This item as it comes back from a round trip in that wire form (float32 fields, x / y on
        the 1e-7 deg / 1e-4 m grid of the *_INT form)."""
        p = [float32(v) for v in (self.p1, self.p2, self.p3, self.p4, self.z)]
        if int_form:
            scale = xy_scale(self.frame)
            xi, yi = self.int_xy()
            x, y = xi / scale, yi / scale
        else:
            x, y = float32(self.x), float32(self.y)
        return replace(self, p1=p[0], p2=p[1], p3=p[2], p4=p[3], x=x, y=y, z=p[4])

    def same_as(self, other: PlanItem) -> bool:
        """Field-by-field equality where NaN equals NaN (``==`` says NaN != NaN)."""
        if (self.command, self.frame, self.autocontinue) != (other.command, other.frame, other.autocontinue):
            return False
        return all(_same_float(getattr(self, f), getattr(other, f)) for f in ("p1", "p2", "p3", "p4", "x", "y", "z"))


def paper_mission_items(origin: GeoPoint = DEFAULT_ORIGIN,
                        home_enu_m: tuple[float, float, float] = (-5.0, 0.0, 0.0)) -> list[PlanItem]:
    """The paper's waypoints r1..r9 as NAV_WAYPOINT items in GLOBAL_RELATIVE_ALT_INT, as QGroundControl
    would upload them: lat / lon of each ENU point [m] around ``origin``, z = ENU up minus the home's up
    (altitude relative to home [m]), param4 = the NED heading [deg] of the paper's ENU yaw."""
    from fcu.core.paper_mission import WAYPOINTS_M, YAWS_DEG

    frame = LocalFrame(origin)
    items = []
    for enu_m, yaw_deg in zip(WAYPOINTS_M, YAWS_DEG, strict=True):
        point = frame.geodetic_from_enu(enu_m)
        heading_deg = math.degrees(heading_ned_from_yaw_enu_rad(math.radians(yaw_deg)))
        items.append(PlanItem.waypoint(point.lat_deg, point.lon_deg, enu_m[2] - home_enu_m[2], yaw_deg=heading_deg))
    return items


# ---- subscriptions ----------------------------------------------------------------------------------


class Subscription:
    """A queue of the messages of some types (and matching a predicate) received since it was made.

    Made by :meth:`VehicleLink.subscribe`; filled by the reader thread; use as a context manager
    (or :meth:`close`) so the link stops feeding it.
    """

    def __init__(self, link: VehicleLink, types: frozenset[str], predicate: Callable[[Any], bool] | None,
                 maxlen: int) -> None:
        self.types = types
        self._link = link
        self._predicate = predicate
        self._items: deque[Stamped] = deque(maxlen=maxlen)
        self._cond = threading.Condition()
        self._error: BaseException | None = None

    def _offer(self, stamped: Stamped) -> None:
        """Reader thread: queue ``stamped`` if it matches (a predicate that raises fails the waiter)."""
        try:
            if self._predicate is not None and not self._predicate(stamped.msg):
                return
        except Exception as exc:  # surfaced in the waiting thread, never kills the reader
            with self._cond:
                self._error = exc
                self._cond.notify_all()
            return
        with self._cond:
            self._items.append(stamped)
            self._cond.notify_all()

    def _wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def poll(self, timeout_s: float) -> Stamped | None:
        """The next matching message, or None after ``timeout_s`` [s] (wall)."""
        deadline = time.monotonic() + max(timeout_s, 0.0)
        with self._cond:
            while not self._items:
                if self._error is not None:
                    raise self._error
                self._link._raise_if_dead()
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return None
                self._cond.wait(min(left, 0.25))
            return self._items.popleft()

    def get_stamped(self, timeout_s: float, what: str | None = None) -> Stamped:
        """The next matching message with its stamps; LinkTimeoutError naming ``what`` after ``timeout_s``."""
        got = self.poll(timeout_s)
        if got is None:
            raise LinkTimeoutError(f"no {what or '/'.join(sorted(self.types))} from system "
                                   f"{self._link.target_system} within {timeout_s:g} s")
        return got

    def get(self, timeout_s: float, what: str | None = None):
        """The next matching message; LinkTimeoutError naming ``what`` after ``timeout_s`` [s]."""
        return self.get_stamped(timeout_s, what).msg

    def drain(self) -> list[Stamped]:
        """Everything queued now, oldest first (the queue is emptied)."""
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def close(self) -> None:
        self._link._unsubscribe(self)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---- the link ---------------------------------------------------------------------------------------


def connect(url: str, *, system_id: int | None = None, timeout_s: float = 10.0,
            source_system: int = GCS_SYSTEM_ID, source_component: int = GCS_COMPONENT_ID,
            heartbeat_period_s: float = 1.0, query_version: bool = True) -> VehicleLink:
    """Open ``url`` (pymavlink form, e.g. ``udpin:127.0.0.1:14540``), wait for an autopilot's HEARTBEAT
    (component 1; of ``system_id`` if given) and return the link to it, sending our own HEARTBEAT every
    ``heartbeat_period_s`` [s]. With ``query_version`` it asks for AUTOPILOT_VERSION (as QGroundControl
    does) to learn the capabilities and the parameter encoding. LinkTimeoutError if no autopilot shows
    up within ``timeout_s`` [s]."""
    os.environ["MAVLINK20"] = "1"  # pymavlink picks the v2.0 dialect from this (process-wide)
    conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component,
                                      dialect="common")
    if not conn.mavlink20():
        conn.close()
        raise MavlinkClientError("pymavlink did not load the MAVLink 2 dialect")
    link = VehicleLink(conn, heartbeat_period_s=heartbeat_period_s)
    try:
        link._attach(system_id, timeout_s, query_version)
    except BaseException:
        link.close()
        raise
    return link


class VehicleLink:
    """A MAVLink link to one autopilot (made by :func:`connect`)."""

    def __init__(self, conn, *, heartbeat_period_s: float = 1.0) -> None:
        self._conn = conn
        self.source_system: int = conn.mav.srcSystem
        self.source_component: int = conn.mav.srcComponent
        self.target_system: int | None = None
        self.target_component: int = AUTOPILOT_COMPONENT_ID
        self.heartbeat_period_s = heartbeat_period_s
        self.autopilot_type: int | None = None  # MAV_AUTOPILOT of its HEARTBEAT
        self.capabilities: int | None = None  # AUTOPILOT_VERSION.capabilities (MAV_PROTOCOL_CAPABILITY bits)
        self.param_encoding = ParamEncoding.C_CAST
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._subs: list[Subscription] = []
        self._latest: dict[str, Stamped] = {}
        self._counts: dict[str, int] = {}
        self._statustexts: list[StatusText] = []
        self._chunks: dict[int, list[str]] = {}
        self._params: dict[str, ParamValue] = {}
        self._vehicle_s: float | None = None
        self._reader_error: BaseException | None = None
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read_loop, name="mavlink-reader", daemon=True)
        self._heartbeat = threading.Thread(target=self._heartbeat_loop, name="mavlink-heartbeat", daemon=True)
        self._reader.start()

    # -- lifecycle --
    def _attach(self, system_id: int | None, timeout_s: float, query_version: bool) -> None:
        def is_autopilot(m) -> bool:
            return (m.get_srcComponent() == AUTOPILOT_COMPONENT_ID and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID
                    and m.type != mavlink.MAV_TYPE_GCS and (system_id is None or m.get_srcSystem() == system_id))

        with self.subscribe("HEARTBEAT", is_autopilot) as sub:
            which = "an autopilot" if system_id is None else f"autopilot system {system_id}"
            try:
                hb = sub.get(timeout_s)
            except LinkTimeoutError:
                raise LinkTimeoutError(f"no HEARTBEAT from {which} (component 1) on {self._conn.address} "
                                       f"within {timeout_s:g} s") from None
        with self._state_lock:
            self.target_system = hb.get_srcSystem()
            self._latest = {k: v for k, v in self._latest.items() if v.msg.get_srcSystem() == self.target_system}
        self.autopilot_type = hb.autopilot
        self.param_encoding = (ParamEncoding.BYTEWISE if hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
                               else ParamEncoding.C_CAST)  # what QGroundControl assumes without capabilities
        self._send_heartbeat()
        self._heartbeat.start()
        if query_version:
            try:
                version = self.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout_s=2.0)
            except (LinkTimeoutError, CommandRejectedError):
                return  # keep the assumption from the autopilot type
            self.capabilities = version.capabilities
            if version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
                self.param_encoding = ParamEncoding.BYTEWISE
            elif version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST:
                self.param_encoding = ParamEncoding.C_CAST

    def close(self) -> None:
        """Stop the threads and close the socket (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        for t in (self._heartbeat, self._reader):
            if t.is_alive() and t is not threading.current_thread():
                t.join(2.0)
        self._conn.close()

    def __enter__(self) -> VehicleLink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _raise_if_dead(self) -> None:
        if self._reader_error is not None:
            raise MavlinkClientError(f"the link's reader stopped: {self._reader_error!r}")
        if self._stop.is_set():
            raise MavlinkClientError("the link is closed")

    # -- threads --
    def _read_loop(self) -> None:
        conn = self._conn
        try:
            while not self._stop.is_set():
                msg = conn.recv_msg()
                if msg is None:
                    conn.select(0.05)
                    continue
                self._dispatch(msg)
        except Exception as exc:  # a closed socket at close() is normal; anything else is reported to waiters
            if not self._stop.is_set():
                self._reader_error = exc
        finally:
            with self._state_lock:
                subs = list(self._subs)
            for s in subs:
                s._wake()

    def _dispatch(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        if self.target_system is not None and msg.get_srcSystem() != self.target_system:
            return
        now = time.monotonic()
        boot_ms = getattr(msg, "time_boot_ms", None)
        with self._state_lock:
            if boot_ms is not None and msg.get_srcComponent() == self.target_component:
                self._vehicle_s = boot_ms / 1000.0
            stamped = Stamped(msg, now, self._vehicle_s)
            self._latest[kind] = stamped
            self._counts[kind] = self._counts.get(kind, 0) + 1
            if kind == "STATUSTEXT":
                self._collect_statustext(msg, now)
            elif kind == "PARAM_VALUE":
                pv = self._decode_param(msg)
                self._params[pv.name] = pv
            subs = [s for s in self._subs if kind in s.types]
        for s in subs:
            s._offer(stamped)

    def _collect_statustext(self, msg, now: float) -> None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
        chunk_id = getattr(msg, "id", 0)
        if chunk_id == 0:
            self._statustexts.append(StatusText(msg.severity, text, now, self._vehicle_s))
            return
        parts = self._chunks.setdefault(chunk_id, [])
        parts.append(text)
        if len(text) < 50:  # the last chunk of a long text is shorter than the field
            self._statustexts.append(StatusText(msg.severity, "".join(parts), now, self._vehicle_s))
            del self._chunks[chunk_id]

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(self.heartbeat_period_s):
            self._send_heartbeat()

    def _send_heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    mavlink.MAV_STATE_ACTIVE, 3))

    # -- raw access --
    def send(self, msg) -> None:
        """Send a pymavlink message object (e.g. ``mavlink.MAVLink_mission_count_message(...)``) with our ids."""
        with self._send_lock:
            self._conn.mav.send(msg)

    def subscribe(self, types: str | Iterable[str], predicate: Callable[[Any], bool] | None = None, *,
                  maxlen: int = 100_000) -> Subscription:
        """Queue, from now on, every message of ``types`` from the autopilot for which ``predicate`` holds."""
        names = frozenset([types] if isinstance(types, str) else types)
        sub = Subscription(self, names, predicate, maxlen)
        with self._state_lock:
            self._subs.append(sub)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        with self._state_lock:
            if sub in self._subs:
                self._subs.remove(sub)

    # -- telemetry --
    def latest(self, msg_type: str):
        """The last message of ``msg_type`` received from the autopilot, or None."""
        with self._state_lock:
            got = self._latest.get(msg_type)
        return None if got is None else got.msg

    def latest_stamped(self, msg_type: str) -> Stamped | None:
        with self._state_lock:
            return self._latest.get(msg_type)

    def count(self, msg_type: str) -> int:
        """How many messages of ``msg_type`` arrived from the autopilot so far."""
        with self._state_lock:
            return self._counts.get(msg_type, 0)

    def vehicle_time_s(self) -> float | None:
        """The autopilot's latest ``time_boot_ms`` [s] (vehicle time; faster than the wall in lockstep)."""
        with self._state_lock:
            return self._vehicle_s

    def wait_for(self, msg_type: str, predicate: Callable[[Any], bool] | None = None, timeout_s: float = 5.0, *,
                 include_latest: bool = False, what: str | None = None):
        """The next ``msg_type`` message for which ``predicate`` holds (or the latest one already received
        when ``include_latest``). LinkTimeoutError naming ``what`` (default the type) after ``timeout_s``."""
        with self.subscribe(msg_type, predicate) as sub:
            if include_latest:
                last = self.latest(msg_type)
                if last is not None and (predicate is None or predicate(last)):
                    return last
            return sub.get(timeout_s, what or msg_type)

    def statustexts(self) -> list[StatusText]:
        """Every STATUSTEXT received so far, in order."""
        with self._state_lock:
            return list(self._statustexts)

    def wait_statustext(self, contains: str, timeout_s: float = 5.0, *, after: int = 0) -> StatusText:
        """The first STATUSTEXT (from index ``after`` of :meth:`statustexts`) containing ``contains``
        (case-insensitive); LinkTimeoutError if none does within ``timeout_s``."""
        needle = contains.lower()
        deadline = time.monotonic() + timeout_s
        with self.subscribe("STATUSTEXT") as sub:
            while True:
                for t in self.statustexts()[after:]:
                    if needle in t.text.lower():
                        return t
                if sub.poll(deadline - time.monotonic()) is None:
                    seen = [t.text for t in self.statustexts()[after:]]
                    raise LinkTimeoutError(f"no STATUSTEXT containing {contains!r} within {timeout_s:g} s (got {seen})")

    def mode(self) -> Px4Mode | None:
        """The PX4 mode of the latest HEARTBEAT, or None."""
        hb = self.latest("HEARTBEAT")
        return None if hb is None else Px4Mode.from_custom_mode(hb.custom_mode)

    def is_armed(self) -> bool | None:
        hb = self.latest("HEARTBEAT")
        return None if hb is None else bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def wait_mode(self, mode: Px4Mode | tuple[int, int], timeout_s: float = 5.0):
        """The first HEARTBEAT (the latest counts) whose custom_mode is ``mode``; LinkTimeoutError otherwise."""
        want = Px4Mode(*mode)
        try:
            return self.wait_for("HEARTBEAT", lambda m: Px4Mode.from_custom_mode(m.custom_mode) == want, timeout_s,
                                 include_latest=True)
        except LinkTimeoutError:
            now = self.mode()
            raise LinkTimeoutError(f"mode {want.name} not reported within {timeout_s:g} s "
                                   f"(HEARTBEAT says {now.name if now else 'nothing'})") from None

    def wait_armed(self, armed: bool = True, timeout_s: float = 5.0):
        """The first HEARTBEAT (the latest counts) saying armed == ``armed``."""
        flag = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        try:
            return self.wait_for("HEARTBEAT", lambda m: bool(m.base_mode & flag) == armed, timeout_s,
                                 include_latest=True)
        except LinkTimeoutError:
            raise LinkTimeoutError(f"not {'armed' if armed else 'disarmed'} within {timeout_s:g} s") from None

    def wait_landed_state(self, *states: LandedState | int, timeout_s: float = 10.0):
        """The first EXTENDED_SYS_STATE (the latest counts) whose landed_state is one of ``states``."""
        wanted = {int(s) for s in states}
        try:
            return self.wait_for("EXTENDED_SYS_STATE", lambda m: m.landed_state in wanted, timeout_s,
                                 include_latest=True)
        except LinkTimeoutError:
            last = self.latest("EXTENDED_SYS_STATE")
            now = "nothing" if last is None else _enum_name(LandedState, last.landed_state)
            names = "/".join(_enum_name(LandedState, s) for s in sorted(wanted))
            raise LinkTimeoutError(f"landed state {names} not reported within {timeout_s:g} s (last: {now})") from None

    # -- commands --
    def _addressed_to_us(self, msg) -> bool:
        target = getattr(msg, "target_system", 0)
        return target in (0, self.source_system)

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
                    scale = xy_scale(frame)
                    self.send(mavlink.MAVLink_command_int_message(
                        self.target_system, self.target_component, frame, cmd, 0, 0, *p[:4],
                        _int_or_unset(p[4], scale), _int_or_unset(p[5], scale), p[6]))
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
                        raise ProtocolError(f"COMMAND_ACK for {_cmd_name(cmd)} with unknown result "
                                            f"{got.msg.result}") from None
        raise LinkTimeoutError(f"no COMMAND_ACK for {_cmd_name(cmd)} ({cmd}) after {retries + 1} tries "
                               f"over {(retries + 1) * timeout_s:g} s")

    def arm(self, force: bool = False) -> MavResult:
        """MAV_CMD_COMPONENT_ARM_DISARM(1); ``force`` skips the checks (PX4's 21196)."""
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, FORCE_MAGIC if force else 0.0)

    def disarm(self, force: bool = False) -> MavResult:
        """MAV_CMD_COMPONENT_ARM_DISARM(0); ``force`` also in the air (PX4's 21196)."""
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE_MAGIC if force else 0.0)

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
        name = _msg_name(msg_id)
        with self.subscribe(name) as sub:
            result = self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, float(msg_id), *params)
            if result != MavResult.ACCEPTED:
                raise CommandRejectedError(mavlink.MAV_CMD_REQUEST_MESSAGE, result,
                                      f"REQUEST_MESSAGE({name}) refused: {result.name}")
            return sub.get(timeout_s, f"{name} after REQUEST_MESSAGE")

    # -- parameters --
    def _decode_param(self, msg) -> ParamValue:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
        raw = float(msg.param_value)
        return ParamValue(name.split("\x00", 1)[0], decode_param(raw, msg.param_type, self.param_encoding),
                          int(msg.param_type), int(msg.param_index), int(msg.param_count), raw)

    def param_get(self, name: str, *, timeout_s: float = 1.0, retries: int = 3) -> ParamValue:
        """PARAM_REQUEST_READ by name; the PARAM_VALUE answer. LinkTimeoutError if none."""
        with self.subscribe("PARAM_VALUE", lambda m: m.param_id == name) as sub:
            for _ in range(retries + 1):
                self.send(mavlink.MAVLink_param_request_read_message(self.target_system, self.target_component,
                                                                    name.encode(), -1))
                got = sub.poll(timeout_s)
                if got is not None:
                    return self._decode_param(got.msg)
        raise LinkTimeoutError(f"no PARAM_VALUE for {name} after {retries + 1} PARAM_REQUEST_READ")

    def param_get_index(self, index: int, *, timeout_s: float = 1.0, retries: int = 3) -> ParamValue:
        """PARAM_REQUEST_READ by index; the PARAM_VALUE answer."""
        with self.subscribe("PARAM_VALUE", lambda m: m.param_index == index) as sub:
            for _ in range(retries + 1):
                self.send(mavlink.MAVLink_param_request_read_message(self.target_system, self.target_component,
                                                                    b"", index))
                got = sub.poll(timeout_s)
                if got is not None:
                    return self._decode_param(got.msg)
        raise LinkTimeoutError(f"no PARAM_VALUE for index {index} after {retries + 1} PARAM_REQUEST_READ")

    def param_set(self, name: str, value: float, *, param_type: int | None = None, timeout_s: float = 1.0,
                  retries: int = 3) -> ParamSetResult:
        """PARAM_SET ``name`` = ``value`` (in the float field per :attr:`param_encoding`; ``param_type``
        defaults to the parameter's own, read first if not known yet). Returns what the autopilot echoed:
        ``accepted`` when the echo is the value asked for (a refusal echoes the old value).
        LinkTimeoutError if no PARAM_VALUE came."""
        if param_type is None:
            known = self._params.get(name)
            param_type = (known or self.param_get(name, timeout_s=timeout_s, retries=retries)).param_type
        raw = encode_param(value, param_type, self.param_encoding)
        requested = decode_param(raw, param_type, self.param_encoding)
        with self.subscribe("PARAM_VALUE", lambda m: m.param_id == name) as sub:
            for _ in range(retries + 1):
                self.send(mavlink.MAVLink_param_set_message(self.target_system, self.target_component, name.encode(),
                                                           raw, param_type))
                got = sub.poll(timeout_s)
                if got is not None:
                    pv = self._decode_param(got.msg)
                    accepted = pv.param_type == param_type and _same_float(pv.value, requested)
                    return ParamSetResult(name, accepted, pv.value, requested, pv.param_type)
        raise LinkTimeoutError(f"no PARAM_VALUE echo for PARAM_SET {name} after {retries + 1} tries")

    def param_list(self, *, timeout_s: float = 10.0, idle_s: float = 0.5, retries: int = 3) -> list[ParamValue]:
        """PARAM_REQUEST_LIST; every parameter, ordered by index. Missing indices are asked for one by one
        (as QGroundControl does) after ``idle_s`` [s] of silence. ProtocolError if the answers disagree on
        the count or on an index; LinkTimeoutError naming the missing indices after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        by_index: dict[int, ParamValue] = {}
        counts: set[int] = set()
        tries_left = retries
        with self.subscribe("PARAM_VALUE") as sub:
            self.send(mavlink.MAVLink_param_request_list_message(self.target_system, self.target_component))
            while True:
                got = sub.poll(min(idle_s, deadline - time.monotonic()))
                if got is not None:
                    pv = self._decode_param(got.msg)
                    counts.add(pv.count)
                    if len(counts) > 1:
                        raise ProtocolError(f"PARAM_VALUE param_count differs: {sorted(counts)}")
                    old = by_index.get(pv.index)
                    if old is not None and old.name != pv.name:
                        raise ProtocolError(f"parameter index {pv.index} is both {old.name} and {pv.name}")
                    if not 0 <= pv.index < pv.count:
                        raise ProtocolError(f"{pv.name}: index {pv.index} outside 0..{pv.count - 1}")
                    by_index[pv.index] = pv
                    if len(by_index) == pv.count:
                        return [by_index[i] for i in range(pv.count)]
                    continue
                if time.monotonic() >= deadline or tries_left == 0:
                    count = next(iter(counts), None)
                    missing = "all" if count is None else sorted(set(range(count)) - set(by_index))
                    raise LinkTimeoutError(f"parameter list incomplete after {timeout_s:g} s: missing indices {missing}")
                tries_left -= 1
                if not counts:
                    self.send(mavlink.MAVLink_param_request_list_message(self.target_system, self.target_component))
                else:
                    for i in sorted(set(range(next(iter(counts)))) - set(by_index)):
                        self.send(mavlink.MAVLink_param_request_read_message(self.target_system,
                                                                            self.target_component, b"", i))

    # -- missions --
    def _mission_filter(self, mission_type: int) -> Callable[[Any], bool]:
        return lambda m: self._addressed_to_us(m) and getattr(m, "mission_type", 0) == mission_type

    def _mission_error(self, result: int, what: str, texts_from: int) -> MissionError:
        name = _enum_name(MissionResult, result)
        # The autopilot says why in a STATUSTEXT, usually right after the ACK.
        try:
            reason = self.wait_statustext("mission", 0.5, after=texts_from).text
        except LinkTimeoutError:
            reason = ""
        return MissionError(result, f"{what}: {name}" + (f" ({reason})" if reason else ""))

    def upload_mission(self, items: Sequence[PlanItem], mission_type: int = MissionType.MISSION, *,
                       item_form: str = "auto", item_timeout_s: float = 0.5, retries: int = 5,
                       timeout_s: float | None = None) -> None:
        """Upload ``items`` (the client side of the mission protocol). ``item_form``: ``"auto"`` answers
        MISSION_REQUEST_INT with MISSION_ITEM_INT and legacy MISSION_REQUEST with MISSION_ITEM; ``"int"``
        / ``"float"`` always send that form. COUNT or the last item is re-sent after ``item_timeout_s``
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
                int_form = {"auto": msg.get_type() == "MISSION_REQUEST_INT", "int": True, "float": False}[item_form]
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


# ---- helpers ----------------------------------------------------------------------------------------


def _msg_name(msg_id: int) -> str:
    cls = mavlink.mavlink_map.get(msg_id)
    if cls is None:
        raise ValueError(f"unknown MAVLink message id {msg_id}")
    return cls.msgname


def _cmd_name(cmd: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(cmd)
    return entry.name if entry is not None else f"MAV_CMD {cmd}"


def _enum_name(enum_cls: type[IntEnum], value: int) -> str:
    try:
        return enum_cls(value).name
    except ValueError:
        return str(value)
