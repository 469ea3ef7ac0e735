"""The autopilot process: the autopilot core against the vehicle's state over zenoh, MAVLink around it.

It follows the vehicle's clock mode, which every state sample carries:

- lockstep: each state sample is answered at once with the rotor command for that tick (the
  vehicle waits for it); no sample for ``lockstep_silence_s`` of wall time is reported.
- real time: its own deadline scheduler at the attitude rate runs the loop on the latest state;
  a state older than ``state_timeout_s`` stops the commands (reported) until fresh state returns.

Each tick: MAVLink input (bounded) -> the autopilot's tick (supervisor, navigator, loop) -> rotor
command on the bus -> MAVLink output (acknowledgements, events, telemetry on vehicle time). With no
vehicle state the MAVLink side keeps going every ``idle_service_s`` of wall time: heartbeats say
CRITICAL, commands are answered TEMPORARILY_REJECTED, the supervisor runs its failsafe.

Vehicle time going backwards means the vehicle restarted: the autopilot goes back to landed and
disarmed (a scripted flight starts again from its beginning).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import sys
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from bus import wire
from bus.session import Receiver, VehicleKeys
from bus.timing import DeadlineScheduler
from fcu.core.arming_checks import HEALTHY_VEHICLE
from fcu.core.autopilot import Autopilot
from fcu.core.injected_failures import HEALTHY
from fcu.core.tick import TickInput, TickOutput
from fcu.mavlink.edge import MAX_MESSAGES_BETWEEN_TICKS, MavlinkEdge
from quadrotor.disturbance import DEFAULT_FREQUENCY_RAD_S, uniform_disturbance

if TYPE_CHECKING:
    from fcu.flight_log import FlightLog
    from fcu.rerun.recorder import FlightRecorder

log = logging.getLogger("fcu")


@dataclass(frozen=True)
class AutopilotNodeSettings:
    state_timeout_s: float = 0.05  # real time: wall age of the latest state before commands stop
    lockstep_silence_s: float = 1.0  # lockstep: wall time without a tick before it is reported
    idle_service_s: float = 0.1  # without vehicle state: MAVLink serviced this often (wall) [s]


def _finite(sample: wire.StateSample) -> bool:
    v = sample.vehicle
    return all(math.isfinite(x) for x in (*v.position_m, *v.velocity_m_s, *v.attitude, *v.body_rate_rad_s))


class AutopilotNode:
    def __init__(self, autopilot: Autopilot, edge: MavlinkEdge | None, session, keys: VehicleKeys,
                 settings: AutopilotNodeSettings, stop: threading.Event) -> None:
        self.autopilot = autopilot
        self.edge = edge
        self.settings = settings
        self.stop = stop
        self._states = Receiver(session, keys.state)
        self._rotors_pub = session.declare_publisher(keys.rotors, express=True)
        self._disturbance_pub = session.declare_publisher(keys.disturbance)
        self._sensors = Receiver(session, keys.sensors)  # battery, IMU, barometer (kept: the latest)
        self._failure_pub = session.declare_publisher(keys.failure)
        self._failure_seq = 0
        self.ready = threading.Event()
        self.ticks = 0
        self.rejected = 0
        self.last: wire.StateSample | None = None
        self.last_received = 0.0  # monotonic time of the latest state
        self.state_lost = False
        self.safe_output = False
        self.scheduler: DeadlineScheduler | None = None
        self.loop_load = 0.0  # compute time per tick / tick period, smoothed
        self._silent_since: float | None = None
        self._disturbance_seq = 0
        self._mavlink_input = threading.Event()  # set by the receiver thread, cleared when served
        self.errors = 0  # exceptions caught around the tick (bugs); see _note_error
        self._errors_logged: set[tuple[str, type]] = set()
        self.recorder: FlightRecorder | None = None  # Rerun telemetry (--rerun), fed at the position rate
        self.flight_log: FlightLog | None = None  # the ULog per flight (SDLOG_MODE), fed at the position rate

    def wake(self) -> None:
        """MAVLink input arrived (receiver thread): serve it now rather than at the next tick. Edge-triggered,
        so a flood wakes the loop once per service, not once per datagram."""
        if not self._mavlink_input.is_set():
            self._mavlink_input.set()
            if self.last is None or self.last.lockstep:
                self._states.wake()

    def interrupt(self) -> None:
        """Wake a blocked read at once (on SIGINT/SIGTERM): the loop then sees ``stop`` and ends."""
        self._states.close()

    def run(self) -> None:
        self.ready.set()  # MAVLink is up before the vehicle: a ground station sees the autopilot at once
        try:
            while not self.stop.is_set():
                sample = self._next_state(self.settings.idle_service_s)
                if sample is None:
                    if self.state_lost or self.last is None:  # silent for lockstep_silence_s, or never heard
                        self._guarded("MAVLink without vehicle state", self._service_without_state)
                    else:  # woken for MAVLink input, or a short pause: no failsafe for that
                        self._guarded("MAVLink between ticks", self._serve_between_ticks)
                    continue
                if sample.lockstep:
                    self._answer(sample)
                else:
                    self._run_realtime()
        finally:
            self._states.close()
            self._sensors.close()

    # ---- vehicle state -------------------------------------------------------------------------

    def _next_state(self, timeout_s: float) -> wire.StateSample | None:
        payload = self._states.recv(timeout_s)
        if payload is None and self._mavlink_input.is_set():
            return None  # woken for MAVLink input, not silence
        if payload is None:
            now = time.monotonic()
            self._silent_since = self._silent_since or now
            if (not self.state_lost and self.last is not None
                    and now - self._silent_since >= self.settings.lockstep_silence_s):
                self.state_lost = True
                log.warning("no vehicle state for %.2f s: not commanding", now - self._silent_since)
            return None
        self._silent_since = None
        return self._accept(payload)

    def _accept(self, payload: bytes) -> wire.StateSample | None:
        try:
            sample = wire.decode_state(payload)
        except wire.WireError as exc:
            self.rejected += 1
            log.warning("rejected a state sample (%s); keeping the last good state", exc)
            return None
        previous = self.last
        if previous is not None and sample.time_s < previous.time_s:
            log.warning("vehicle time went back from %.3f s to %.3f s: vehicle restarted, autopilot reset",
                        previous.time_s, sample.time_s)
            self.autopilot.vehicle_restarted()
            if self.edge is not None:
                self.edge.streams.restart()
        elif previous is not None and sample.time_s - previous.time_s > self.settings.state_timeout_s:
            log.warning("vehicle state resumed after a gap of %.3f s of vehicle time", sample.time_s - previous.time_s)
        if self.state_lost:
            self.state_lost = False
            log.info("vehicle state back at t = %.3f s: commanding", sample.time_s)
        if self.last is None and self.edge is not None:
            self.edge.parameters.forward_disturbance()  # the vehicle listens now
        restarted = previous is not None and sample.time_s < previous.time_s
        if (self.last is None or restarted) and self.edge is not None:
            if self.edge.failures.motor_thrust_factor != HEALTHY:  # a new vehicle process keeps the injection
                self.send_motor_failure(self.edge.failures.motor_thrust_factor)
        self.last = sample
        self.last_received = time.monotonic()
        return sample

    # ---- one tick ------------------------------------------------------------------------------

    def _answer(self, sample: wire.StateSample) -> None:
        started = time.perf_counter()
        self._mavlink_input.clear()  # served in this tick
        edge = self.edge
        wall = time.monotonic()
        state, valid = sample.vehicle, _finite(sample)
        if edge is not None:
            if self.ticks % self.autopilot.rates.attitude_ticks_per_position == 0:  # health at the position rate
                self._take_sensors()
                self._guarded("vehicle health", edge.observe_vehicle, sample.time_s, state, sample.rotor_speed_rad_s)
            state, valid = edge.apply_faults(state, sample.time_s, valid)
        gcs = self._guarded("MAVLink input", edge.handle_input, sample.time_s, wall) if edge is not None else None
        inp = TickInput(state, sample.time_s, sample.on_ground, valid,
                        gcs.requests if gcs is not None else (), gcs.gcs_link_lost if gcs is not None else False,
                        gcs.health if gcs is not None else HEALTHY_VEHICLE)
        try:
            result = self.autopilot.tick(inp)
        except Exception:  # a bug must not stop the loop: the safe command, said once per kind of error
            self._note_error("autopilot tick")
            result = self.autopilot.safe_output(inp)
        self._report_safe_output(result, sample.time_s)
        self._rotors_pub.put(wire.encode_rotors(sample.seq, sample.time_s, result.rotor_speed_rad_s,
                                                result.safe_output))
        self.ticks += 1
        if edge is not None:
            self._guarded("MAVLink output", edge.handle_output, wall, result, self.loop_load)
        recorder = self.recorder
        if recorder is not None:
            if result.events:
                recorder.events(sample.time_s, result.events)
            if self.ticks % self.autopilot.rates.attitude_ticks_per_position == 0:
                recorder.record(result.telemetry, self.scheduler.overruns if self.scheduler is not None else 0)
        flight_log = self.flight_log
        if flight_log is not None and self.ticks % self.autopilot.rates.attitude_ticks_per_position == 0:
            self._guarded("flight log", flight_log.record, result.telemetry, edge.sensors if edge is not None else None,
                          edge.battery.warning if edge is not None else 0)
        busy = (time.perf_counter() - started) / self.autopilot.rates.attitude_dt_s
        self.loop_load += 0.01 * (busy - self.loop_load)

    def _guarded(self, what: str, function, *args):
        """``function(*args)``, or None when it raised: logged (once per kind of error) and the loop goes on."""
        try:
            return function(*args)
        except Exception:
            self._note_error(what)
            return None

    def _note_error(self, what: str) -> None:
        self.errors += 1
        kind = (what, sys.exc_info()[0])
        if kind not in self._errors_logged:
            self._errors_logged.add(kind)
            log.exception("%s failed (the loop goes on; later errors of this kind are counted, not logged)", what)

    def _report_safe_output(self, result: TickOutput, t_s: float) -> None:
        if result.safe_output != self.safe_output:  # say it once when it starts and once when it ends
            self.safe_output = result.safe_output
            if result.safe_output:
                text = f"Failsafe: non-finite value in the loop at {t_s:.2f} s, safe output"
            else:
                text = f"Control loop finite again at {t_s:.2f} s"
            if self.edge is not None:  # a STATUSTEXT for the ground station, and the log line
                self.edge.statustext(2 if result.safe_output else 6, text)  # MAV_SEVERITY_CRITICAL / INFO
            else:
                log.warning("%s", text)

    def _serve_between_ticks(self) -> None:
        self._mavlink_input.clear()
        if self.edge is not None and self.last is not None:
            self.edge.service_input(self.last.time_s, time.monotonic(), MAX_MESSAGES_BETWEEN_TICKS)

    def _service_without_state(self) -> None:
        """MAVLink without a vehicle: answer commands, run the failsafe, keep the heartbeat (CRITICAL)."""
        edge = self.edge
        if edge is None:
            return
        wall = time.monotonic()
        if self.last is None:
            edge.handle_input(0.0, wall)
            edge.reject_requests("No vehicle state yet")
            edge.service_without_vehicle(wall)
            return
        t = self.last.time_s
        gcs = edge.handle_input(t, wall)
        result = self.autopilot.tick_without_state(TickInput(self.last.vehicle, t, requests=gcs.requests,
                                                             gcs_link_lost=gcs.gcs_link_lost, health=gcs.health))
        edge.handle_output(wall, result, self.loop_load)
        edge.service_without_vehicle(wall)

    def _run_realtime(self) -> None:
        """Own deadline scheduler; back to the event loop if the vehicle switches to lockstep."""
        period = self.autopilot.rates.attitude_dt_s
        scheduler = self.scheduler = DeadlineScheduler(period)
        report_every = round(10 * self.autopilot.rates.attitude_hz)
        idle_every = max(1, round(self.settings.idle_service_s / period))
        while not self.stop.is_set():
            if scheduler.wait(self._mavlink_input) is None:  # MAVLink input before the deadline
                self._guarded("MAVLink between ticks", self._serve_between_ticks)
                continue
            while (payload := self._states.try_recv()) is not None:
                self._accept(payload)
            sample = self.last
            if sample is None:
                continue
            if sample.lockstep:
                return
            age = time.monotonic() - self.last_received
            if age > self.settings.state_timeout_s:
                if not self.state_lost:
                    self.state_lost = True
                    log.warning("vehicle state %.0f ms old: not commanding", 1000 * age)
                if scheduler.ticks % idle_every == 0:
                    self._guarded("MAVLink without vehicle state", self._service_without_state)
                continue
            self._answer(sample)
            if scheduler.ticks % report_every == 0:
                log.info("real-time loop: %s", scheduler.report().line())

    def _take_sensors(self) -> None:
        latest = None
        while (payload := self._sensors.try_recv()) is not None:
            latest = payload
        if latest is None:
            return
        try:
            self.edge.sensors = wire.decode_sensors(latest)
        except wire.WireError as exc:
            self.rejected += 1
            log.warning("rejected a sensor sample (%s); keeping the last good one", exc)

    # ---- to the vehicle ------------------------------------------------------------------------

    def send_motor_failure(self, thrust_factor: tuple[float, float, float, float]) -> None:
        """Injected motor failures (MAV_CMD_INJECT_FAILURE) to the vehicle, which applies them."""
        self._failure_seq += 1
        t = self.last.time_s if self.last is not None else 0.0
        self._failure_pub.put(wire.encode_failure(self._failure_seq, t, thrust_factor))
        log.warning("motor thrust factors sent to the vehicle: %s", thrust_factor)

    def forward_to_vehicle(self, values: dict[str, float]) -> None:
        """SIM_DIST_AMP / SIM_DIST_FREQ -> the vehicle's disturbance (Eq. 30, the same |A| on every axis
        of Delta_1 and Delta_2 along (1, 1, 1) / sqrt(3): quadrotor.disturbance.uniform_disturbance)."""
        d = uniform_disturbance(values.get("SIM_DIST_AMP", 0.0), values.get("SIM_DIST_FREQ", DEFAULT_FREQUENCY_RAD_S))
        self._disturbance_seq += 1
        t = self.last.time_s if self.last is not None else 0.0
        self._disturbance_pub.put(wire.encode_disturbance(self._disturbance_seq, t, d.linear_amplitude_m_s2,
                                                          d.angular_amplitude_rad_s2, d.frequency_rad_s, d.phase_rad))
        log.info("disturbance sent to the vehicle: |A| = %.3g, w = %.3g rad/s", values.get("SIM_DIST_AMP", 0.0),
                 d.frequency_rad_s)

    def stats(self) -> dict:
        """Figures for a benchmark or a status report."""
        out = {"ticks": self.ticks, "rejected": self.rejected, "loop_load": self.loop_load, "errors": self.errors}
        if self.edge is not None:
            out["mavlink"] = dataclasses.asdict(self.edge.links.stats)
        if self.scheduler is not None:
            out["realtime"] = dataclasses.asdict(self.scheduler.report())
        return out
