"""The autopilot's MAVLink edge: inbound messages to the core, the core's answers and telemetry out.

One inbound switch (PX4's ``MavlinkReceiver``): COMMAND_LONG and COMMAND_INT become one
:class:`Command` and go through one table; PARAM_* drive the typed parameter table; MISSION_*
drive the pure mission protocol machine; supervisor requests (arm, takeoff, modes, ...) are
queued for the autopilot's next tick and acknowledged with its replies. Everything a person should
see becomes a STATUSTEXT (and a log line). Called on the control thread only::

    gcs = edge.handle_input(now_s, wall_s)            # for the autopilot's next tick: requests, link status
    out = autopilot.tick(TickInput(..., gcs.requests, gcs.gcs_link_lost))
    edge.handle_output(wall_s, out, loop_load)        # after it: ACKs, events, telemetry

The node (fcu/node.py) calls ``handle_input`` after the previous tick's ``handle_output``, once its command is
out (so in lockstep it runs while the vehicle steps), for the next tick. The requests it hands over are the
tick's to answer: they stay handed (and are handed again by another ``handle_input`` before that tick, never
twice answered) until ``handle_output`` acknowledges them with the tick's replies.

What the edge knows of the autopilot is the tick's telemetry snapshot and ``autopilot.status``
between ticks (:mod:`fcu.core.tick`); it changes the autopilot only through its inputs: the tick's
requests and link status, parameters (``apply_parameters``), the mission (``set_mission``,
``set_current``).

MAVLink's frames and units (NED, FRD, degrees, 1e7, AMSL altitudes) exist only here and in
:mod:`fcu.mavlink.telemetry` / :mod:`fcu.mavlink.mission_items`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from fcu import storage
from fcu.core import battery_monitor
from fcu.core.arming_checks import VehicleHealth
from fcu.core.autopilot import Autopilot
from fcu.core.battery_monitor import BatteryMonitor, BatteryThresholds, FailsafeAction
from fcu.core.follow_target import FollowTargetFound, FollowTargetLost
from fcu.core.geofence import FenceBreached
from fcu.core.injected_failures import NO_FAILURES, Fault, MotorFailureDetector, StateFaults, attitude_failed
from fcu.core.modes import (
    SETPOINT_MODES,
    Arm,
    CommandResult,
    Disarm,
    GoTo,
    Hold,
    Land,
    Mode,
    ModeChanged,
    Request,
    ReturnToLaunch,
    SetMode,
    StartMission,
    StartOrbit,
    Takeoff,
    Terminate,
)
from fcu.core.navigator import ItemMissed, ItemReached, MissionProgress, MissionTracking
from fcu.core.orbit import OrbitReference, resolve_orbit
from fcu.core.tick import Telemetry, TickOutput, ground_telemetry
from fcu.firmware import UNKNOWN, FirmwareVersion
from fcu.mavlink import mission_protocol as mp
from fcu.mavlink import signing
from fcu.mavlink.component_metadata import MSG_ID_COMPONENT_METADATA, ComponentMetadata
from fcu.mavlink.failure_injection import inject
from fcu.mavlink.flight_commands import (
    Refusal,
    decode_change_speed,
    decode_orbit,
    decode_set_home,
    global_point,
    termination_refusal,
)
from fcu.mavlink.follow_target import FollowTargetInput
from fcu.mavlink.ftp import FtpService
from fcu.mavlink.health import HealthInputs, arming_refusal_texts
from fcu.mavlink.link import UdpLinks
from fcu.mavlink.log_transfer import LogService
from fcu.mavlink.missions import MissionService
from fcu.mavlink.mode_codec import MAV_RESULTS, mode_from_px4
from fcu.mavlink.offboard import OffboardInputs
from fcu.mavlink.parameters import ParameterService
from fcu.mavlink.setpoint_decoding import Here
from fcu.mavlink.telemetry import Builders, StreamTable, VehicleView, first_turn_spacing_s, stream_phase_s
from fcu.mavlink.vocabulary import (
    FORCE_ARM_DISARM_MAGIC,
    GLOBAL_RELATIVE_ALT_FRAMES,
    STATUSTEXT_TEXT_LEN,
    MavResult,
    Px4Mode,
)
from fcu.served_files import LogDirectory, autopilot_files
from quadrotor.geodesy import GeoPoint, LocalFrame, euler_ned, yaw_enu_from_heading_ned_rad
from quadrotor.state import VehicleState, at_rest

log = logging.getLogger("fcu.mavlink")

SIGNING_SAVE_PERIOD_S = 10.0  # wall time between saves of the newest signing timestamp (and one at exit)
MAX_MESSAGES_PER_TICK = 32  # inbound work per tick is bounded (a flood waits in the link's queue)
MAX_MESSAGES_BETWEEN_TICKS = 8  # per wake-up between ticks
INPUT_BUDGET_S = 0.0003  # CPU time for MAVLink input per tick or wake-up: a flood costs the loop this much
HEARTBEAT_WALL_MAX_S = 2.0  # at most this much wall time between heartbeats while the vehicle ticks
REPEAT_WINDOW_S = 1.0  # the same STATUSTEXT is sent at most once per this much wall time


MISSION_STATES = {
    MissionProgress.NOT_STARTED: mavlink.MISSION_STATE_NOT_STARTED,
    MissionProgress.ACTIVE: mavlink.MISSION_STATE_ACTIVE,
    MissionProgress.PAUSED: mavlink.MISSION_STATE_PAUSED,
    MissionProgress.COMPLETE: mavlink.MISSION_STATE_COMPLETE,
}


class Command(NamedTuple):
    """COMMAND_LONG or COMMAND_INT, as one value. For COMMAND_INT, x / y are the int fields (1e7 degrees in
    global frames) and z is param7; for COMMAND_LONG, ``frame`` is None and x, y, z are param5..7."""

    command: int
    params: tuple[float, float, float, float]  # param1..4
    x: float
    y: float
    z: float
    frame: int | None
    sender: mp.Peer


class GcsInput(NamedTuple):
    """What the ground station asks of the next tick."""

    requests: tuple[Request, ...]  # supervisor requests since the last tick, acknowledged with its replies
    gcs_link_lost: bool  # COM_DL_LOSS_T passed without a ground-station HEARTBEAT
    health: VehicleHealth = VehicleHealth()  # the battery monitor's level, the injected GPS loss (pre-arm checks)


@dataclass
class EdgeStats:
    commands: int = 0
    unsupported_commands: int = 0
    ignored: int = 0  # messages for other systems, or of types we do not handle


class MavlinkEdge:
    def __init__(self, links: UdpLinks, autopilot: Autopilot, frame: LocalFrame, *,
                 state_dir: Path | None = None, signing_key_path: Path | None = None,
                 forward_to_vehicle: Callable[[dict[str, float]], None] | None = None,
                 firmware: FirmwareVersion = UNKNOWN, log_dir: Path | None = None) -> None:
        self.links = links
        self.autopilot = autopilot
        self.frame = frame
        # On disk (atomic writes): parameters, the mission, the signing key and its newest timestamps.
        self.signing_state_path = state_dir / "signing.json" if state_dir else None
        self.signing_key_path = signing_key_path or (state_dir / "signing.key" if state_dir else None)
        self._signing_saved_wall_s = -math.inf
        self.system_id, self.component_id = links.system_id, links.component_id
        tick_s = autopilot.rates.attitude_dt_s
        self.streams = StreamTable(phase_s=stream_phase_s(self.system_id, tick_s),
                                   first_turn_spacing_s=first_turn_spacing_s(tick_s))
        self.build = Builders(frame, firmware)
        self.parameters = ParameterService(autopilot, links.send, self.statustext,
                                           state_dir / "params.json" if state_dir else None, forward_to_vehicle)
        self.missions = MissionService(autopilot, frame, links.send, self.statustext, self._send_mission_current,
                                       state_dir / "mission.json" if state_dir else None,
                                       wall_s=lambda: self._wall_s)
        # Files and logs (read-only FTP over the state dir's files, log download from log_dir), paced per tick.
        self.component_metadata = ComponentMetadata(autopilot.params)
        self.files = FtpService(autopilot_files(state_dir, log_dir, self.component_metadata.files()), links.send,
                                self.statustext)
        self.logs = LogService(LogDirectory(log_dir), links.send, self.statustext, lambda: autopilot.status.armed)
        self.stats = EdgeStats()
        self._state = at_rest(tuple(autopilot.status.home_m))  # the latest vehicle state (body frames)
        self.offboard = OffboardInputs(autopilot, frame, self.system_id, self.statustext,
                                       lambda: Here(self._state.position_m, self._state.attitude))
        self.follow_target = FollowTargetInput(autopilot, frame, self.statustext)
        self._announced = (autopilot.status.mode, autopilot.status.selected_mode)
        self.last_gcs_heartbeat_s: float | None = None  # vehicle time of the last ground-station HEARTBEAT
        self.gcs_link_lost = False  # decided in handle_input (COM_DL_LOSS_T on vehicle and wall time)
        self._last_gcs_heartbeat_wall_s = 0.0
        self._wall_s = 0.0  # the wall time of the input being served
        self._pending: list[tuple[Command, Request]] = []  # queued for the autopilot, not handed to a tick yet
        self._handed: list[tuple[Command, Request]] = []  # handed to a tick (handle_input), waiting for its reply
        self._handed_failsafe: list[Request] = []  # the failsafes' requests handed to it (not acknowledged)
        self._statustext_id = 0
        self._texts_sent: dict[str, tuple[float, int]] = {}  # text -> (wall time sent, repeats held back)
        # Also given every STATUSTEXT as (vehicle time [s], MAV_SEVERITY, text), e.g. the Rerun log.
        self.text_sink: Callable[[float, int, str], None] | None = None
        self._now_s = 0.0  # vehicle time of the input or output being handled, for the text sink
        self._last_heartbeat_wall_s = -math.inf
        self._view: VehicleView | None = None
        self._last_progress = autopilot.status.mission_progress
        # Health, battery, sensors and injected failures (fcu.mavlink.health, fcu.core.battery_monitor,
        # fcu.core.injected_failures): the node hands in the vehicle's samples (observe_vehicle, apply_faults).
        self.sensors: Any = None  # the vehicle's latest bus.wire.SensorSample
        self.battery = BatteryMonitor()
        self.failures = NO_FAILURES
        self.state_faults = StateFaults()
        self.motor_detector = MotorFailureDetector()
        self.send_failure_to_vehicle: Callable[[tuple[float, float, float, float]], None] | None = None
        self._failsafe_requests: list[Request] = []  # the battery failsafe's, for the next tick
        self._battery_thresholds_of: tuple = (None, None)  # (the parameter values, the thresholds made of them)
        self._vehicle_health: tuple = (None, None, None, None)  # (sensors, battery, failures, their VehicleHealth)
        self._last_command_rad_s: tuple[float, ...] | None = None
        self._attitude_over_since_s: float | None = None
        self._attitude_failed = False
        self._handlers: dict[str, Callable[[Any, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "PARAM_REQUEST_LIST": self.parameters.on_request_list,
            "PARAM_REQUEST_READ": self.parameters.on_request_read,
            "PARAM_SET": self.parameters.on_set,
            "MISSION_COUNT": self.missions.on_count,
            "MISSION_ITEM_INT": self.missions.on_item,
            "MISSION_ITEM": self.missions.on_item,
            "MISSION_REQUEST_LIST": self.missions.on_request_list,
            "MISSION_REQUEST_INT": self.missions.on_request,
            "MISSION_REQUEST": self.missions.on_request,
            "MISSION_ACK": self.missions.on_ack,
            "MISSION_CLEAR_ALL": self.missions.on_clear_all,
            "MISSION_SET_CURRENT": self.missions.on_set_current,
            "SETUP_SIGNING": self._on_setup_signing,
            "FILE_TRANSFER_PROTOCOL": self.files.on_message,
            "LOG_REQUEST_LIST": self.logs.on_request_list,
            "LOG_REQUEST_DATA": self.logs.on_request_data,
            "LOG_REQUEST_END": self.logs.on_request_end,
            "LOG_ERASE": self.logs.on_erase,
            **self.offboard.handlers(),
            **self.follow_target.handlers(),
        }
        self._commands: dict[int, Callable[[Command, float], MavResult | None]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: lambda c, t: self._queue(c, Land()),
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda c, t: self._queue(c, ReturnToLaunch()),
            mavlink.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_DO_PAUSE_CONTINUE: self._cmd_pause_continue,
            mavlink.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_mission_current,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home_position,
            mavlink.MAV_CMD_PREFLIGHT_STORAGE: self._cmd_preflight_storage,
            mavlink.MAV_CMD_INJECT_FAILURE: self._cmd_inject_failure,
            mavlink.MAV_CMD_DO_ORBIT: self._cmd_orbit,
            mavlink.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            mavlink.MAV_CMD_DO_SET_HOME: self._cmd_set_home,
            mavlink.MAV_CMD_DO_FLIGHTTERMINATION: self._cmd_flight_termination,
        }

    # ==== per tick ================================================================================

    def handle_input(self, now_s: float, wall_s: float) -> GcsInput:
        """Handle what arrived (at most ``MAX_MESSAGES_PER_TICK``) and the mission timeouts; the supervisor
        requests that arrived since the last tick and the ground-station link status, for the next tick (with
        the requests handed before and not yet answered: a tick answers each once)."""
        self.service_input(now_s, wall_s)
        self._update_link(now_s, wall_s)
        self.missions.poll(now_s)
        requests: tuple[Request, ...] = ()
        if self._pending or self._failsafe_requests or self._handed or self._handed_failsafe:  # most ticks: none
            # acknowledged in handle_output, in this order; the failsafes' requests after them (not acknowledged)
            self._handed += self._pending
            self._handed_failsafe += self._failsafe_requests
            self._pending, self._failsafe_requests = [], []
            requests = tuple(request for _, request in self._handed) + tuple(self._handed_failsafe)
        return GcsInput(requests, self.gcs_link_lost, self.vehicle_health())

    def service_input(self, now_s: float, wall_s: float, max_messages: int = MAX_MESSAGES_PER_TICK,
                      budget_s: float = INPUT_BUDGET_S) -> None:
        """Handle at most ``max_messages`` of what arrived, for at most ``budget_s`` of CPU time (the rest waits
        in the link's queue); also between ticks (a few at a time, so the next tick is not late), so a
        mission upload or a parameter read is not paced by the loop. Supervisor requests wait for the tick."""
        self._wall_s = wall_s
        self._now_s = now_s
        take = self.links.take
        received = take()
        if received is None:  # most ticks: nothing arrived (and no clock read)
            return
        ends = time.perf_counter() + budget_s
        for n in range(max_messages):
            if n:
                received = take()
                if received is None:
                    break
            message = received.message
            handler = self._handlers.get(message.get_type())
            if handler is None or not self._for_us(message):
                self.stats.ignored += 1
                continue
            try:
                handler(message, now_s)
            except Exception:  # a message we mishandle must never stop the autopilot
                log.exception("error handling %s; ignored", message.get_type())
            if time.perf_counter() > ends:
                break

    def handle_output(self, wall_s: float, result: TickOutput, loop_load: float) -> None:
        """The tick's replies and events out, the mission's current item in step, telemetry when due."""
        telemetry = result.telemetry
        now_s = self._now_s = telemetry.time_s
        self._state = telemetry.state
        if self._handed or self._handed_failsafe or result.replies:  # most ticks: nothing to acknowledge
            self._acknowledge(result)
        self._last_command_rad_s = result.rotor_speed_rad_s
        status = telemetry.status
        announced = (status.mode, status.selected_mode)
        mode_changed = announced != self._announced  # also a mode selected while disarmed
        self._announced = announced
        for event in result.events:
            self._on_event(event)
            mode_changed |= isinstance(event, ModeChanged)
        navigator_seq = telemetry.status.mission_seq
        if navigator_seq != self.missions.current_seq and navigator_seq < len(self.missions.items()):
            self.missions.follow_navigator(now_s, navigator_seq)
        if self.links.signing is not None and wall_s - self._signing_saved_wall_s > SIGNING_SAVE_PERIOD_S:
            self.save_signing_state(wall_s)
        progress = telemetry.status.mission_progress
        progress_changed = progress is not self._last_progress
        self._last_progress = progress
        self.streams.wall_cap = bool(self.autopilot.params.get("MAV_WALL_CAP"))
        telemetry_on = self.links.has_peers and not self.failures.telemetry_off
        streams = self.streams.due(now_s, wall_s) if telemetry_on else ()
        # A mode or arming change goes out at once, not at the next 1 Hz heartbeat; and a heartbeat at least
        # every HEARTBEAT_WALL_MAX_S of wall time, so a ground station keeps the link on a lockstep run slower
        # than real time (within its 3 s or so of link timeout, rarely enough not to double a real-time rate).
        heartbeat_late = telemetry_on and (mode_changed or wall_s - self._last_heartbeat_wall_s > HEARTBEAT_WALL_MAX_S)
        if streams or heartbeat_late:
            view = self._view = self.view(telemetry, loop_load)
            for spec in streams:
                self._send_stream(spec.build, view, wall_s)
            if heartbeat_late and not any(s.build == "heartbeat" for s in streams):
                self._send_stream("heartbeat", view, wall_s)
                self.streams.sent(mavlink.MAVLINK_MSG_ID_HEARTBEAT, now_s)  # the next one an interval later
        if progress_changed and self.links.has_peers:  # the mission started, paused or completed: say so now
            self._send_mission_current()
        self.files.send_pending()  # bursts, CRCs, log entries and data: a CPU budget each per tick
        self.logs.send_pending()

    def _acknowledge(self, result: TickOutput) -> None:
        """The tick's replies to the requests handed to it (COMMAND_ACK, and what a refusal says)."""
        pending, self._handed, self._handed_failsafe = self._handed, [], []
        for (command, _), reply in zip(pending, result.replies):
            self._ack(command, MAV_RESULTS[reply.result])
            if reply.arming_failures:  # the core's pre-arm checks, worded as PX4 words them
                for severity, text in arming_refusal_texts(reply.arming_failures):
                    self.statustext(severity, text)
            elif reply.result is not CommandResult.ACCEPTED:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, reply.reason)
        for reply in result.replies[len(pending):]:  # a failsafe's request the supervisor refused
            if reply.result is not CommandResult.ACCEPTED:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, reply.reason)

    def service_without_vehicle(self, wall_s: float) -> None:
        """No vehicle state (the vehicle process is gone, silent or not yet there): keep the heartbeat going at
        1 Hz wall, reporting CRITICAL, so a ground station sees the autopilot and why it cannot fly."""
        self.files.send_pending()
        self.logs.send_pending()
        if wall_s - self._last_heartbeat_wall_s <= 1.0:
            return
        if self._view is None:
            status = self.autopilot.status
            self._view = self.view(ground_telemetry(status, 0.0, at_rest(status.home_m), False, (0.0, 0.0, 0.0, 0.0)),
                                   0.0)
        else:
            self._view = self._view._replace(telemetry=self._view.telemetry._replace(state_valid=False))
        self._send_stream("heartbeat", self._view, wall_s)

    # ==== telemetry ===============================================================================

    def view(self, telemetry: Telemetry, loop_load: float) -> VehicleView:
        """The snapshot for the builders, with the reference at its time and the mission protocol's state."""
        status = telemetry.status
        if not status.flying:
            reference = None
        elif status.mode in SETPOINT_MODES:  # the shaper's last sample (None while an attitude setpoint is flown)
            reference = telemetry.reference
        else:
            reference = status.plan.sample(telemetry.time_s)
        seq, total, state = self._mission_current()
        return VehicleView(telemetry, reference, seq, total, state, loop_load,
                           self.autopilot.vehicle.rotor_speed_max_rad_s, self.autopilot.vehicle.max_thrust_n,
                           self.health_inputs(telemetry), self.sensors)

    def health_inputs(self, telemetry: Telemetry | None = None) -> HealthInputs:
        """What SYS_STATUS's bits are made of, now (the pre-arm bit: the core's checks, in its status)."""
        status = telemetry.status if telemetry is not None else self.autopilot.status
        valid = telemetry.state_valid if telemetry is not None else (self._view is None or self._view.state_valid)
        s = self.sensors
        return HealthInputs(valid, status.arming_failures, s is not None and s.battery_present, self.battery.warning,
                            self.failures, self.motor_detector.any_failed)

    def vehicle_health(self) -> VehicleHealth:
        """The battery and sensors as this edge knows them, for the core's pre-arm checks (made again only when
        the sample, the battery monitor or the injected failures it is made of were replaced)."""
        s, battery, failures = self.sensors, self.battery, self.failures
        cached = self._vehicle_health
        if cached[0] is s and cached[1] is battery and cached[2] is failures:
            return cached[3]
        health = VehicleHealth(s is not None and s.battery_present, battery.warning, battery.remaining,
                               failures.gps is Fault.OFF)
        self._vehicle_health = (s, battery, failures, health)
        return health

    def _mission_current(self) -> tuple[int, int, int]:
        """MISSION_CURRENT's content as of now: the protocol's current item and count, the navigator's progress
        (``autopilot.status`` is refreshed by a new mission at once, so this is never a tick old)."""
        items = self.missions.items()
        progress = self.autopilot.status.mission_progress
        state = MISSION_STATES[progress] if items else mavlink.MISSION_STATE_NO_MISSION
        return self.missions.current_seq, len(items), state

    def _send_stream(self, build: str, view: VehicleView, wall_s: float) -> None:
        message = getattr(self.build, build)(view)
        if message is None:  # nothing to say now (a target on the ground, no sample from the vehicle yet)
            return
        self.links.send(message)
        if build == "heartbeat":
            self._last_heartbeat_wall_s = wall_s

    def _can_send_once(self, message_id: int) -> bool:
        if message_id in (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, MSG_ID_COMPONENT_METADATA):
            return True
        return self.streams.knows(message_id) and self._view is not None

    def _send_once(self, message_id: int) -> bool:
        """REQUEST_MESSAGE and friends: one message now (streams need a first vehicle state)."""
        if not self._can_send_once(message_id):
            return False
        if message_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.links.send(self.build.autopilot_version(self.system_id))
        elif message_id == MSG_ID_COMPONENT_METADATA:  # QGroundControl's first question: where the metadata is
            self.links.send(self.component_metadata.message(int(self._now_s * 1000)))
        else:
            self._send_stream(self.streams.specs[message_id].build, self._view, self._wall_s)
        return True

    def reject_requests(self, reason: str) -> None:
        """No vehicle state to tick the autopilot with: every queued or handed request is answered at once (the
        failsafes' dropped)."""
        refused = self._handed + self._pending
        for command, _ in refused:
            self._ack(command, MavResult.TEMPORARILY_REJECTED)
        if refused:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, reason)
        self._handed, self._handed_failsafe, self._pending = [], [], []

    # ==== STATUSTEXT ==============================================================================

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT, in 50-character chunks sharing an id when longer (MAVLink 2), and a log line. The same
        text again within ``REPEAT_WINDOW_S`` of wall time is counted, not sent (a flood of refused commands
        must not become a flood of texts), and the count rides on its next sending."""
        last = self._texts_sent.get(text)
        if last is not None and self._wall_s - last[0] < REPEAT_WINDOW_S:
            self._texts_sent[text] = (last[0], last[1] + 1)
            return
        if len(self._texts_sent) > 256:  # forget old texts rather than grow
            self._texts_sent.clear()
        self._texts_sent[text] = (self._wall_s, 0)
        if last is not None and last[1]:
            text = f"{text} (+{last[1]} more)"
        log.log(logging.WARNING if severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO, "%s", text)
        if self.text_sink is not None:
            self.text_sink(self._now_s, severity, text)
        data = text.encode("ascii", "replace")
        if len(data) <= STATUSTEXT_TEXT_LEN:
            self.links.send(mavlink.MAVLink_statustext_message(severity, data))
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        for chunk_seq, start in enumerate(range(0, len(data), STATUSTEXT_TEXT_LEN)):
            chunk = data[start:start + STATUSTEXT_TEXT_LEN]
            self.links.send(mavlink.MAVLink_statustext_message(severity, chunk, self._statustext_id, chunk_seq))

    def _on_event(self, event: Any) -> None:
        if isinstance(event, ModeChanged):
            failsafe = event.reason.startswith("Failsafe") or event.mode is Mode.TERMINATION
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL if failsafe else mavlink.MAV_SEVERITY_INFO, event.reason)
        elif isinstance(event, ItemReached):
            self.links.send(mavlink.MAVLink_mission_item_reached_message(event.seq))
            log.info("mission item %d reached", event.seq)
        elif isinstance(event, ItemMissed):
            self.statustext(mavlink.MAV_SEVERITY_WARNING,
                            f"Mission item {event.seq} missed (closest {event.closest_m:.1f} m)")
        elif isinstance(event, FenceBreached):
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL,
                            f"Geofence breached: {event.breach.describe()} (GF_ACTION {event.action})")
        elif isinstance(event, FollowTargetLost | FollowTargetFound):
            self.follow_target.on_event(event)
        elif isinstance(event, MissionTracking):
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"Mission tracking: RMS {event.rms_error_m:.3f} m, "
                            f"max {event.max_error_m:.3f} m over {event.duration_s:.1f} s")

    # ==== inbound helpers =========================================================================

    def _for_us(self, message: Any) -> bool:
        system = getattr(message, "target_system", 0)
        component = getattr(message, "target_component", 0)
        return system in (0, self.system_id) and component in (0, self.component_id)

    @staticmethod
    def _peer(message: Any) -> mp.Peer:
        return mp.Peer(message.get_srcSystem(), message.get_srcComponent())

    def _on_heartbeat(self, message: Any, now_s: float) -> None:
        if message.type == mavlink.MAV_TYPE_GCS:
            self.last_gcs_heartbeat_s = now_s
            self._last_gcs_heartbeat_wall_s = self._wall_s

    def _update_link(self, now_s: float, wall_s: float) -> None:
        """COM_DL_LOSS_T without a ground-station HEARTBEAT, once one was heard: link lost. It must pass in
        vehicle time and in wall time both, so a lockstep run far faster than real time does not see a
        ground station's 1 Hz wall-clock heartbeats as lost (a known field complaint), nor a slow one late."""
        if self.last_gcs_heartbeat_s is None:
            return
        timeout = self.autopilot.params.get("COM_DL_LOSS_T")
        lost = (now_s - self.last_gcs_heartbeat_s >= timeout and wall_s - self._last_gcs_heartbeat_wall_s >= timeout)
        if lost != self.gcs_link_lost:
            self.gcs_link_lost = lost
            if lost:
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Ground-station link lost ({timeout:g} s)")
            else:
                self.statustext(mavlink.MAV_SEVERITY_INFO, "Ground-station link regained")

    # ==== commands ================================================================================

    def _on_command_long(self, m: Any, now_s: float) -> None:
        self._command(Command(m.command, (m.param1, m.param2, m.param3, m.param4), m.param5, m.param6, m.param7, None,
                              self._peer(m)), now_s)

    def _on_command_int(self, m: Any, now_s: float) -> None:
        self._command(Command(m.command, (m.param1, m.param2, m.param3, m.param4), m.x, m.y, m.z, m.frame,
                              self._peer(m)), now_s)

    def _command(self, command: Command, now_s: float) -> None:
        self.stats.commands += 1
        handler = self._commands.get(command.command)
        if handler is None:
            self.stats.unsupported_commands += 1
            self._ack(command, MavResult.UNSUPPORTED)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Command {command.command} not supported")
            return
        result = handler(command, now_s)
        if result is not None:  # None: queued for the autopilot, acknowledged with its reply
            self._ack(command, result)

    def _ack(self, command: Command, result: MavResult) -> None:
        self.links.send(mavlink.MAVLink_command_ack_message(command.command, int(result), 0, 0, command.sender.system,
                                                            command.sender.component))

    def _queue(self, command: Command, request: Request) -> None:
        self._pending.append((command, request))

    def _refuse(self, command: Command, result: MavResult, reason: str) -> MavResult:
        self.statustext(mavlink.MAV_SEVERITY_WARNING, reason)
        return result

    def _cmd_arm_disarm(self, c: Command, now_s: float) -> MavResult | None:
        arm = c.params[0]
        if arm == 1.0:  # the core's pre-arm checks decide (fcu.core.arming_checks); forced: the health ones skipped
            return self._queue(c, Arm(force=c.params[1] == FORCE_ARM_DISARM_MAGIC))
        if arm == 0.0:
            return self._queue(c, Disarm(force=c.params[1] == FORCE_ARM_DISARM_MAGIC))
        return self._refuse(c, MavResult.DENIED, f"Arm/disarm: param1 must be 0 or 1, got {arm!r}")

    def _home_amsl_m(self) -> float:
        return self.frame.geodetic_from_enu(self.autopilot.status.home_m).alt_amsl_m

    def _altitude_above_home_m(self, c: Command, value: float) -> float | None:
        """A command's altitude: AMSL for COMMAND_LONG and global frames, relative in relative frames."""
        if not math.isfinite(value):
            return None
        if c.frame in GLOBAL_RELATIVE_ALT_FRAMES:
            return value
        return value - self._home_amsl_m()

    def _cmd_takeoff(self, c: Command, now_s: float) -> MavResult | None:
        return self._queue(c, Takeoff(self._altitude_above_home_m(c, c.z)))

    def _mission_refused(self, c: Command) -> MavResult | None:
        """A mission with a point outside the geofence does not start (PX4's feasibility check)."""
        violation = self.missions.fence_violation()
        return None if violation is None else self._refuse(c, MavResult.DENIED, f"Mission denied: {violation}")

    def _cmd_mission_start(self, c: Command, now_s: float) -> MavResult | None:
        if (refused := self._mission_refused(c)) is not None:
            return refused
        first = c.params[0]
        if math.isfinite(first) and first > 0:
            if not self.missions.set_current(now_s, int(first)):
                return self._refuse(c, MavResult.DENIED, f"Mission start: no item {int(first)}")
        return self._queue(c, StartMission())

    def _cmd_set_mode(self, c: Command, now_s: float) -> MavResult | None:
        base, main, sub = c.params[0], c.params[1], c.params[2]
        if not all(math.isfinite(v) for v in (base, main, sub)):
            return self._refuse(c, MavResult.DENIED, "Mode change: mode not finite")
        mode = mode_from_px4(int(base), Px4Mode(int(main), int(sub)))
        if mode is None:
            return self._refuse(c, MavResult.UNSUPPORTED, f"Mode {int(main)}.{int(sub)} not supported")
        if mode is Mode.MISSION and (refused := self._mission_refused(c)) is not None:
            return refused
        return self._queue(c, SetMode(mode))

    def _cmd_pause_continue(self, c: Command, now_s: float) -> MavResult | None:
        if c.params[0] == 1.0 and (refused := self._mission_refused(c)) is not None:
            return refused
        return self._queue(c, StartMission() if c.params[0] == 1.0 else Hold())

    def _cmd_reposition(self, c: Command, now_s: float) -> MavResult | None:
        here = self.autopilot.status.target_position_m or (0.0, 0.0, 0.0)
        position = self._view.state.position_m if self._view is not None else here
        # NaN (COMMAND_LONG) or INT32_MAX (COMMAND_INT) latitude / longitude: stay where it is, change the
        # altitude or yaw only; 0, 0 too (what some ground stations send for "here")
        point = global_point(c.x, c.y, c.z, c.frame, "Reposition")
        if isinstance(point, Refusal):
            return self._refuse(c, point.result, point.reason)
        east, north = position[0], position[1]
        if point.lat_deg is not None and point.lon_deg is not None and (point.lat_deg, point.lon_deg) != (0.0, 0.0):
            east, north, _ = self.frame.enu_from_geodetic(
                GeoPoint(point.lat_deg, point.lon_deg, self.frame.origin.alt_amsl_m))
        altitude = self._altitude_above_home_m(c, c.z)
        up = position[2] if altitude is None else self.autopilot.status.home_m[2] + altitude
        yaw_deg = c.params[3]
        yaw = yaw_enu_from_heading_ned_rad(math.radians(yaw_deg)) if math.isfinite(yaw_deg) else None
        if self.autopilot.fence_breach_at((east, north, up)) is not None:
            return self._refuse(c, MavResult.DENIED, "Reposition is outside geofence")  # PX4's navigator
        return self._queue(c, GoTo((east, north, up), yaw))


    # ---- DO_ORBIT, DO_CHANGE_SPEED, DO_SET_HOME, DO_FLIGHTTERMINATION (fcu.mavlink.flight_commands) ----

    def _position_m(self) -> tuple[float, float, float]:
        return tuple(self._state.position_m)

    def _cmd_orbit(self, c: Command, now_s: float) -> MavResult | None:
        command = decode_orbit(c.params, c.x, c.y, c.z, c.frame, self.frame, self.autopilot.status.home_m[2])
        if isinstance(command, Refusal):
            return self._refuse(c, command.result, command.reason)
        source = self.autopilot.status.plan.source
        flying = source.orbit if self.autopilot.status.mode is Mode.ORBIT and isinstance(source, OrbitReference) \
            else None
        resolved = resolve_orbit(command, flying, self._position_m(), self.autopilot.params.get("MC_ORBIT_RAD_MAX"))
        if resolved.orbit is None:
            return self._refuse(c, MavResult.DENIED, resolved.refused)
        if resolved.clamped is not None:
            self.statustext(mavlink.MAV_SEVERITY_INFO, resolved.clamped)
        return self._queue(c, StartOrbit(resolved.orbit))

    def _cmd_change_speed(self, c: Command, now_s: float) -> MavResult:
        change = decode_change_speed(c.params)
        if isinstance(change, Refusal):
            return self._refuse(c, change.result, change.reason)
        self.autopilot.change_speed(change.speed_m_s)
        self.statustext(mavlink.MAV_SEVERITY_INFO, "Speed: default (MPC_XY_CRUISE)" if change.speed_m_s is None
                        else f"Speed: {change.speed_m_s:g} m/s")
        return MavResult.ACCEPTED

    def _cmd_set_home(self, c: Command, now_s: float) -> MavResult:
        change = decode_set_home(c.params, c.x, c.y, c.z, c.frame, self.frame, self.autopilot.status.home_m[2])
        if isinstance(change, Refusal):
            return self._refuse(c, change.result, change.reason)
        if change.position_m is None and (self._view is None or not self._view.state_valid):
            return self._refuse(c, MavResult.TEMPORARILY_REJECTED, "Set home: no valid position yet")
        self.autopilot.set_home(change.position_m or self._position_m(), change.manual)
        home = self.frame.geodetic_from_enu(self.autopilot.status.home_m)
        self.statustext(mavlink.MAV_SEVERITY_INFO,
                        f"Home set: {home.lat_deg:.7f}, {home.lon_deg:.7f}, {home.alt_amsl_m:.1f} m")
        if self._view is not None:  # HOME_POSITION now (PX4 publishes it on a change), from the new status
            self._view = self._view._replace(telemetry=self._view.telemetry._replace(status=self.autopilot.status))
            self._ack(c, MavResult.ACCEPTED)
            self._send_once(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            return None
        return MavResult.ACCEPTED

    def _cmd_flight_termination(self, c: Command, now_s: float) -> MavResult | None:
        refusal = termination_refusal(c.params, self.autopilot.flight_termination_enabled)
        if refusal is not None:
            return self._refuse(c, refusal.result, refusal.reason)
        return self._queue(c, Terminate())

    def _cmd_set_mission_current(self, c: Command, now_s: float) -> MavResult:
        seq = c.params[0]
        if not math.isfinite(seq) or not self.missions.set_current(now_s, int(seq)):
            return MavResult.DENIED
        return MavResult.ACCEPTED

    def _cmd_set_message_interval(self, c: Command, now_s: float) -> MavResult:
        message_id, interval_us = c.params[0], c.params[1]
        if not (math.isfinite(message_id) and self.streams.knows(int(message_id))):
            return self._refuse(c, MavResult.UNSUPPORTED, f"Message interval: message {message_id:g} is not streamed")
        if not self.streams.set_interval(int(message_id), interval_us):
            return self._refuse(c, MavResult.DENIED, f"Message interval: {interval_us!r} us is not an interval "
                                                     "(-1 stop, 0 default, > 0 microseconds)")
        return MavResult.ACCEPTED

    def _cmd_request_message(self, c: Command, now_s: float) -> MavResult | None:
        message_id = int(c.params[0]) if math.isfinite(c.params[0]) else -1
        if not self._can_send_once(message_id):
            return self._refuse(c, MavResult.UNSUPPORTED, f"Request message: {c.params[0]:g} is not served")
        if not self._available(message_id):  # a sensor or battery message before the vehicle reported one
            return self._refuse(c, MavResult.TEMPORARILY_REJECTED,
                                f"Request message: {message_id} not available yet (no sample from the vehicle)")
        self._ack(c, MavResult.ACCEPTED)  # PX4 acknowledges first, then sends
        self._send_once(message_id)
        return None

    def _available(self, message_id: int) -> bool:
        spec = self.streams.specs.get(message_id)
        return spec is None or getattr(self.build, spec.build)(self._view) is not None

    def _cmd_request_capabilities(self, c: Command, now_s: float) -> MavResult:
        self._send_once(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        return MavResult.ACCEPTED

    def _cmd_get_home_position(self, c: Command, now_s: float) -> MavResult:
        return MavResult.ACCEPTED if self._send_once(mavlink.MAVLINK_MSG_ID_HOME_POSITION) else \
            MavResult.TEMPORARILY_REJECTED

    def _cmd_inject_failure(self, c: Command, now_s: float) -> MavResult:
        """MAV_CMD_INJECT_FAILURE (fcu.mavlink.failure_injection); a motor failure goes to the vehicle."""
        before = self.failures
        outcome = inject(before, self.autopilot.params.get("SYS_FAILURE_EN") == 1, *c.params[:3])
        if outcome.result is not MavResult.ACCEPTED:
            return self._refuse(c, outcome.result, outcome.text)
        self.failures = outcome.failures
        if outcome.failures.motor_thrust_factor != before.motor_thrust_factor and self.send_failure_to_vehicle:
            self.send_failure_to_vehicle(outcome.failures.motor_thrust_factor)
        self.statustext(mavlink.MAV_SEVERITY_WARNING, outcome.text)
        return MavResult.ACCEPTED

    # ==== the vehicle's samples (called by the node: apply_faults in the tick, observe_vehicle after it) ======

    def apply_faults(self, state: VehicleState, now_s: float, valid: bool) -> tuple[VehicleState, bool]:
        """The state the autopilot is given under the injected sensor failures (as it is when none; a delayed
        state is the one at the injection until the delay has passed)."""
        if self.failures.gps is Fault.NONE and self.failures.imu is Fault.NONE:
            return state, valid
        return self.state_faults.apply(self.failures, state, now_s, valid)

    def observe_vehicle(self, now_s: float, state: VehicleState, rotor_speed_rad_s: tuple) -> None:
        """The vehicle's reported rotor speeds against the last command (motor failures), its attitude
        (FD_FAIL_R / FD_FAIL_P) and the battery (BAT_*_THR, COM_LOW_BAT_ACT), each announced once."""
        self._now_s = now_s
        status = self.autopilot.status
        if self._last_command_rad_s is not None:
            for event in self.motor_detector.update(self._last_command_rad_s, rotor_speed_rad_s,
                                                    self.autopilot.vehicle.rotor_speed_max_rad_s, status.flying, now_s):
                if event.failed:
                    self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Motor {event.motor} failure detected")
                else:
                    self.statustext(mavlink.MAV_SEVERITY_INFO, f"Motor {event.motor} recovered")
        self._check_attitude(now_s, state, status.flying)
        s = self.sensors
        if s is not None and s.battery_present:
            decision = battery_monitor.step(self.battery, s.battery_soc, status.flying, self._battery_thresholds())
            self.battery = decision.monitor
            if decision.announce is not None:
                severity = mavlink.MAV_SEVERITY_WARNING if decision.action is FailsafeAction.NONE else \
                    mavlink.MAV_SEVERITY_CRITICAL
                self.statustext(severity, decision.announce)
            if decision.action is FailsafeAction.RETURN:
                self._failsafe_requests.append(ReturnToLaunch())
            elif decision.action is FailsafeAction.LAND:
                self._failsafe_requests.append(Land())

    def _battery_thresholds(self) -> BatteryThresholds:
        """BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR and COM_LOW_BAT_ACT as thresholds, made again only when one
        of them changed."""
        get = self.autopilot.params.get
        values = (get("BAT_LOW_THR"), get("BAT_CRIT_THR"), get("BAT_EMERGEN_THR"), get("COM_LOW_BAT_ACT"))
        if values != self._battery_thresholds_of[0]:
            self._battery_thresholds_of = (values, BatteryThresholds.from_parameters(self.autopilot.params))
        return self._battery_thresholds_of[1]

    def _check_attitude(self, now_s: float, state: VehicleState, flying: bool) -> None:
        params = self.autopilot.params
        over = False  # on the ground the attitude is not judged (nor computed)
        if flying:
            roll, pitch, _ = euler_ned(state)
            over = attitude_failed(roll, pitch, params.get("FD_FAIL_R"), params.get("FD_FAIL_P"))
        if not over:
            self._attitude_over_since_s = None
            self._attitude_failed = False
            return
        since = self._attitude_over_since_s = self._attitude_over_since_s if self._attitude_over_since_s is not None \
            else now_s
        trigger = min(params.get("FD_FAIL_R_TTRI"), params.get("FD_FAIL_P_TTRI"))
        if not self._attitude_failed and now_s - since >= trigger:
            self._attitude_failed = True
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL,
                            f"Attitude failure detected: roll {math.degrees(roll):.0f}, pitch {math.degrees(pitch):.0f} deg")

    def _cmd_preflight_storage(self, c: Command, now_s: float) -> MavResult:
        action = c.params[0]
        if action == 1.0:  # write: every accepted set is saved already
            return MavResult.ACCEPTED
        if action == 0.0:  # read back what is stored
            self.parameters.load()
            return MavResult.ACCEPTED
        return MavResult.UNSUPPORTED

    # ==== what is kept on disk ====================================================================

    def load_stored(self, unix_s: float) -> None:
        """At start: the parameters, the mission and the signing key kept from the last run."""
        self.parameters.load()
        self.missions.restore()
        if self.signing_key_path is not None and self.signing_key_path.exists():
            try:
                key = signing.parse_key(self.signing_key_path.read_bytes())
                last, streams = (storage.load_signing_state(self.signing_state_path) if self.signing_state_path
                                 else (0, {}))
            except (OSError, ValueError) as exc:  # StoreError is a ValueError
                raise ValueError(f"signing key {self.signing_key_path}: {exc}") from None
            # Seeded with the clock too: a frame from more than a minute before now is old whatever was saved.
            now = signing.timestamp_now(unix_s)
            self.links.set_signing(signing.SigningState(key, max(last, now), streams), now)
            log.info("MAVLink signing on (key %s)", self.signing_key_path)

    def save_signing_state(self, wall_s: float) -> None:
        self._signing_saved_wall_s = wall_s
        if self.signing_state_path is None or self.links.signing is None:
            return
        try:
            storage.save_signing_state(self.signing_state_path, self.links.newest_signing_timestamp(),
                                       dict(self.links.signing.streams))
        except OSError as exc:
            log.warning("signing timestamp not saved: %s", exc)

    def _on_setup_signing(self, m: Any, now_s: float) -> None:
        """SETUP_SIGNING as PX4: refused while armed; an all-zero key switches signing off. With signing on,
        only a message signed with the current key gets here (the link drops the others)."""
        if self.autopilot.status.armed:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Signing key change refused: armed")
            return
        key = bytes(m.secret_key)
        if self.signing_key_path is None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Signing: no place to keep a key (no state dir)")
            return
        try:
            if not any(key):
                self.signing_key_path.unlink(missing_ok=True)
                self.links.set_signing(None)
                self.statustext(mavlink.MAV_SEVERITY_NOTICE, "Signing disabled")
                return
            storage.save_signing_key(self.signing_key_path, key)
        except OSError as exc:
            self.statustext(mavlink.MAV_SEVERITY_ERROR, f"Signing key not saved: {exc.strerror}")
            return
        self.links.set_signing(signing.SigningState(key, int(m.initial_timestamp)), int(m.initial_timestamp))
        self.save_signing_state(self._wall_s)
        self.statustext(mavlink.MAV_SEVERITY_NOTICE, "Signing key set")

    def _send_mission_current(self) -> None:
        """MISSION_CURRENT now, from the mission's state now (the last telemetry view may be older)."""
        self.links.send(mavlink.MAVLink_mission_current_message(*self._mission_current()))
