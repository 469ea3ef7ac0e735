"""The mission service of the MAVLink edge (PX4's MavlinkMissionManager): MISSION_* over the protocol machine.

Decodes the MISSION_* messages into calls of the pure :class:`~fcu.mavlink.mission_protocol.MissionProtocol`
and turns its outputs into messages, STATUSTEXTs and changes of the flown mission: a complete, valid
upload is parsed (:mod:`fcu.mavlink.mission_items`) and handed to the autopilot, and kept on disk
(restored at the next start). Flying it is the navigator's business, not this module's.

The three mission types (mission, fence, rally points) are kept in one file, each item with its type;
a fence upload becomes the autopilot's geofence areas, a rally upload its rally points
(:mod:`fcu.mavlink.fence_items`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from fcu import storage
from fcu.core.autopilot import Autopilot
from fcu.core.mission import Mission
from fcu.mavlink import mission_protocol as mp
from fcu.mavlink.fence_items import parse_fence, parse_rally
from fcu.mavlink.mission_items import make_validator, parse_mission
from fcu.mavlink.vocabulary import MissionType
from quadrotor.geodesy import LocalFrame

log = logging.getLogger("fcu.mavlink")


# What is stored and served, with the name a STATUSTEXT gives it.
STORED_TYPES = {MissionType.MISSION: "Mission", MissionType.FENCE: "Geofence", MissionType.RALLY: "Rally points"}


def _peer(message: Any) -> mp.Peer:
    return mp.Peer(message.get_srcSystem(), message.get_srcComponent())


class ProtocolClock:
    """The mission protocol's clock: it runs no faster than vehicle time nor wall time (the less of the two elapsed
    since it started), so that each timeout (an item re-requested after 250 ms, an upload cancelled after 1.5 s)
    lasts at least its length on both. A ground station answers in wall time: in unpaced lockstep at 30x real time
    250 ms of vehicle time is 8 ms of wall time, and a client on a loaded machine was asked for one item six
    times and gave up. In real time it is vehicle time; in lockstep slower than real time, vehicle time too.
    A vehicle restart (its time going back) continues it from where it was."""

    def __init__(self) -> None:
        self._base_s = 0.0
        self._start: tuple[float, float] | None = None  # (vehicle, wall) time it counts from
        self._last_vehicle_s = -float("inf")

    def now(self, vehicle_s: float, wall_s: float) -> float:
        if self._start is None:
            self._start = (vehicle_s, wall_s)
        elif vehicle_s < self._last_vehicle_s:  # a vehicle restart: on from where it was
            self._base_s = self._elapsed(self._last_vehicle_s, wall_s)
            self._start = (vehicle_s, wall_s)
        self._last_vehicle_s = vehicle_s
        return self._elapsed(vehicle_s, wall_s)

    def _elapsed(self, vehicle_s: float, wall_s: float) -> float:
        v0, w0 = self._start
        return self._base_s + max(min(vehicle_s - v0, wall_s - w0), 0.0)


class MissionService:
    def __init__(self, autopilot: Autopilot, frame: LocalFrame, send: Callable[[Any], None],
                 statustext: Callable[[int, str], None], send_current: Callable[[], None],
                 path: Path | None = None, wall_s: Callable[[], float] | None = None) -> None:
        """``wall_s``: the wall time of what is being served (the edge's); the protocol's timeouts then run on
        :class:`ProtocolClock` (without it, on vehicle time alone)."""
        self._wall_s = wall_s
        self._clock = ProtocolClock()
        self.autopilot = autopilot
        self.frame = frame
        self.send = send
        self.statustext = statustext
        self.send_current = send_current  # MISSION_CURRENT with the edge's view of the mission state
        self.path = path
        self.protocol = mp.MissionProtocol(make_validator(frame), supported_types=frozenset(STORED_TYPES))
        self._saved: tuple[mp.MissionItem, ...] | None = None  # what the file holds (None: not known)

    # ---- read-only ---------------------------------------------------------------------------------

    def items(self, mission_type: int = MissionType.MISSION) -> tuple[mp.MissionItem, ...]:
        return self.protocol.items(mission_type)

    @property
    def current_seq(self) -> int:
        return self.protocol.current_seq

    def fence_violation(self) -> str | None:
        """PX4's mission feasibility check against the geofence: why the stored mission may not start (a
        point outside the fence, as from home now), or None."""
        found = self.autopilot.mission_fence_violation()
        if found is None:
            return None
        seq, breach = found
        return f"Geofence violation for waypoint {seq}: {breach.describe()}"

    # ---- inbound -----------------------------------------------------------------------------------

    def on_count(self, m: Any, now_s: float) -> None:
        self._outputs(self.protocol.on_count(self._protocol_s(now_s), _peer(m), m.count, m.mission_type))

    def on_item(self, m: Any, now_s: float) -> None:
        item = mp.MissionItem(seq=m.seq, frame=m.frame, command=m.command, current=m.current,
                              autocontinue=m.autocontinue, param1=m.param1, param2=m.param2, param3=m.param3,
                              param4=m.param4, x=m.x, y=m.y, z=m.z, mission_type=m.mission_type,
                              int_form=m.get_type() == "MISSION_ITEM_INT")
        self._outputs(self.protocol.on_item(self._protocol_s(now_s), _peer(m), item))

    def on_request_list(self, m: Any, now_s: float) -> None:
        self._outputs(self.protocol.on_request_list(self._protocol_s(now_s), _peer(m), m.mission_type))

    def on_request(self, m: Any, now_s: float) -> None:
        int_form = m.get_type() == "MISSION_REQUEST_INT"
        self._outputs(self.protocol.on_request(self._protocol_s(now_s), _peer(m), m.seq, m.mission_type, int_form))

    def on_ack(self, m: Any, now_s: float) -> None:
        self._outputs(self.protocol.on_ack(self._protocol_s(now_s), _peer(m), m.type, m.mission_type))

    def on_clear_all(self, m: Any, now_s: float) -> None:
        self._outputs(self.protocol.on_clear_all(self._protocol_s(now_s), _peer(m), m.mission_type))

    def on_set_current(self, m: Any, now_s: float) -> None:
        self._outputs(self.protocol.on_set_current(self._protocol_s(now_s), m.seq))

    # ---- from the edge -----------------------------------------------------------------------------

    def poll(self, now_s: float) -> None:
        """The protocol's timeouts (on :class:`ProtocolClock`: no faster than vehicle time nor wall time)."""
        self._outputs(self.protocol.poll(self._protocol_s(now_s)))

    def set_current(self, now_s: float, seq: int) -> bool:
        """DO_SET_MISSION_CURRENT / MISSION_START's first item: True when ``seq`` is now the current item."""
        outputs = self.protocol.set_current(self._protocol_s(now_s), seq)
        self._outputs(outputs)
        return any(isinstance(o, mp.CurrentChanged) for o in outputs)

    def follow_navigator(self, now_s: float, seq: int) -> None:
        """The navigator moved on to item ``seq``: the protocol's current item (and MISSION_CURRENT) follow,
        without telling the navigator back."""
        for out in self.protocol.set_current(self._protocol_s(now_s), seq):
            if isinstance(out, mp.SendCurrent):
                self.send_current()

    def restore(self) -> None:
        """At start: the mission kept from the last run, validated again."""
        if self.path is None:
            return
        try:
            items = storage.load_mission(self.path)
        except storage.StoreError as exc:
            log.warning("mission not loaded: %s", exc)
            return
        for mission_type in STORED_TYPES:
            of_type = tuple(item for item in items if item.mission_type == mission_type)
            if of_type:
                self._outputs(self.protocol.restore(of_type, mission_type), saving=False)
        self._saved = items

    def _protocol_s(self, now_s: float) -> float:
        """The protocol's time for vehicle time ``now_s`` (:class:`ProtocolClock`)."""
        return now_s if self._wall_s is None else self._clock.now(now_s, self._wall_s())

    def _save(self) -> None:
        if self.path is None:
            return
        items = tuple(item for t in STORED_TYPES for item in self.protocol.items(t))
        if items == self._saved:  # nothing changed (a clear of an empty list): no write, no fsync on this thread
            return
        try:
            storage.save_mission(self.path, items)
            self._saved = items
        except OSError as exc:
            self.statustext(mavlink.MAV_SEVERITY_ERROR, f"Mission not saved: {exc.strerror}")

    def _outputs(self, outputs: mp.Outputs, saving: bool = True) -> None:
        for out in outputs:
            if isinstance(out, mp.SendRequest):
                cls = mavlink.MAVLink_mission_request_int_message if out.int_form else mavlink.MAVLink_mission_request_message
                self.send(cls(out.target_system, out.target_component, out.seq, out.mission_type))
            elif isinstance(out, mp.SendAck):
                self.send(mavlink.MAVLink_mission_ack_message(out.target_system, out.target_component,
                                                              int(out.result), out.mission_type))
            elif isinstance(out, mp.SendCount):
                self.send(mavlink.MAVLink_mission_count_message(out.target_system, out.target_component,
                                                                out.count, out.mission_type))
            elif isinstance(out, mp.SendItem):
                i = out.item
                cls = mavlink.MAVLink_mission_item_int_message if out.int_form else mavlink.MAVLink_mission_item_message
                self.send(cls(out.target_system, out.target_component, i.seq, i.frame, i.command, i.current,
                              i.autocontinue, i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z, i.mission_type))
            elif isinstance(out, mp.SendCurrent):
                self.send_current()
            elif isinstance(out, (mp.MissionReplaced, mp.MissionCleared)):
                items = out.items if isinstance(out, mp.MissionReplaced) else ()
                self._hand_over(out.mission_type, items)
                if saving:
                    self._save()
                if items:
                    what = STORED_TYPES[out.mission_type]
                    self.statustext(mavlink.MAV_SEVERITY_INFO, f"{what} accepted: {len(items)} items")
                else:
                    log.info("%s cleared", STORED_TYPES[out.mission_type].lower())
                violation = self.fence_violation() if out.mission_type != MissionType.RALLY else None
                if violation is not None:  # PX4 stores it and refuses to start it
                    self.statustext(mavlink.MAV_SEVERITY_WARNING, violation)
            elif isinstance(out, mp.CurrentChanged):
                self.autopilot.set_current(out.seq)
            elif isinstance(out, mp.Rejected):
                self.statustext(mavlink.MAV_SEVERITY_WARNING, out.reason)
            elif isinstance(out, mp.Ignored):
                log.debug("mission protocol: %s", out.reason)

    def _hand_over(self, mission_type: int, items: tuple[mp.MissionItem, ...]) -> None:
        """A stored mission, fence or rally list (empty: cleared) to the autopilot."""
        if mission_type == MissionType.MISSION:
            self.autopilot.set_mission(parse_mission(items, self.frame) if items else Mission())
        elif mission_type == MissionType.FENCE:
            self.autopilot.set_geofence_areas(parse_fence(items, self.frame))
        elif mission_type == MissionType.RALLY:
            self.autopilot.set_rally_points(parse_rally(items, self.frame))
