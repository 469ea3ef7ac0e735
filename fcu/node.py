"""The autopilot process: autopilot cores against their vehicles' states over zenoh, MAVLink around each.

One process serves one vehicle or several (``python -m fcu --vehicles 0-7``): each a
:class:`VehicleAutopilot` (its core, its MAVLink edge with its own system id, ports, parameters and
state directory, its keys ``quad/<i>/...``, its failsafes and its recorder), all ticked by one
:class:`AutopilotNode` loop on one thread. It follows the vehicles' clock mode, which every state
sample carries:

- lockstep: each state sample is answered at once with the rotor command for that tick (the
  vehicle waits for it); a vehicle silent for ``lockstep_silence_s`` of wall time is reported.
  Serving one vehicle on the same host, the autopilot asks it for its local link (a zenoh query)
  after its first answer and takes the ticks over that unix socket (bus/local_link.py) from then
  on; anything amiss with it (not offered, another host, lost) is zenoh as before, said in the log.
- real time: one deadline scheduler at the attitude rate runs every vehicle's loop on its latest
  state; a state older than ``state_timeout_s`` stops that vehicle's commands (reported) until
  fresh state returns. Mission paths are planned off the loop (:attr:`AutopilotNode.plans`, fcu/planner.py:
  a worker process), each vehicle holding at rest until its path comes; in lockstep, in the tick.

Each tick of a vehicle: the autopilot's tick (supervisor, navigator, loop) on the state and on the
MAVLink input served after the previous tick -> rotor command on the bus -> then, off the vehicle's
wait (in lockstep it steps meanwhile): the vehicle's health at the position rate (sensors, rotor
speeds, attitude, battery failsafe), MAVLink output (acknowledgements, events, telemetry on vehicle
time) and the next tick's MAVLink input (bounded). So a request or a failsafe reaches the core one
tick (2 ms) after it was served, and a sensor sample is observed at the first position tick after
the state it was sent behind (:meth:`VehicleAutopilot._take_sensors`). With no vehicle state the
MAVLink side keeps going every ``idle_service_s`` of wall time: heartbeats say CRITICAL, commands
are answered TEMPORARILY_REJECTED, the supervisor runs its failsafe.

An autopilot process of one vehicle talks on the vehicle's own keys (``quad/<i>/state``, ``quad/<i>/rotors``,
``quad/<i>/sensors``); one of several talks in batches (bus/session.py): it takes every vehicle process's state
batches (``quad/fleet/*/states``, the vehicles it does not serve ignored) and answers each with one rotor batch
on that process's ``quad/fleet/<p>/rotors``: one sample per direction per process pair per tick.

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
from typing import TYPE_CHECKING, NamedTuple

from bus import wire
from bus.local_link import LinkLostError, LocalLinkClient, discover, reachable_name
from bus.process import YOUNG_COLLECTIONS, realtime_scheduling, set_log_vehicle
from bus.session import EVERY_SENSOR_BATCH, EVERY_STATE_BATCH, FleetKeys, Receiver, VehicleKeys, fleet_process
from bus.tick_phases import NO_PHASES, SharesPhases
from bus.timing import IDLE_MARGIN_S, DeadlineScheduler, run_idle
from fcu.core.arming_checks import HEALTHY_VEHICLE
from fcu.core.autopilot import Autopilot
from fcu.core.injected_failures import HEALTHY
from fcu.core.tick import TickInput, TickOutput
from fcu.mavlink.edge import MAX_MESSAGES_BETWEEN_TICKS, GcsInput, MavlinkEdge
from quadrotor.disturbance import DEFAULT_FREQUENCY_RAD_S, uniform_disturbance

if TYPE_CHECKING:
    from fcu.flight_log import FlightLog
    from fcu.planner import VehiclePlans
    from fcu.rerun.recorder import FlightRecorder

log = logging.getLogger("fcu")

HOUSEKEEPING_PERIOD_S = 0.01  # lockstep: silence and idle service looked at this often between answers (wall)
LINK_RETRY_S = 1.0  # lockstep: a vehicle's local link looked for again after this long (wall) without one
LINK_PENDING_WAIT_S = 0.001  # lockstep, a local link just connected: the wait on it between looks at zenoh
BUSY_PERIOD_S = 0.1  # lockstep: a BUSY sent this often while the loop works longer than this (wall)
BUSY_LONGEST_S = 30.0  # lockstep: no BUSY after this long at one piece of work (a loop stuck in a bug lets go)
MOTOR_FAILURE_RESEND_S = 0.5  # an injected motor failure the vehicle's state does not show is sent again this often (wall)
LINK_PENDING_S = 1.0  # lockstep: a link the vehicle has not used after this long (wall) is given up (zenoh goes on)
SENSORS_KIND = int(wire.Kind.SENSORS)  # a sample of this kind on the local link is a sensor sample, not a state
# A lockstep tick's phases on the autopilot's loop thread (bus.tick_phases), from the state's arrival to the wait
# for the next: edge_in is the injected sensor failures applied to the state (and, in a tick with nothing prepared,
# the MAVLink input), edge_out everything after the answer: the vehicle's health, the MAVLink output, the recorder,
# the flight log and the next tick's MAVLink input (VehicleAutopilot.report).
LOCKSTEP_PHASES = ("decode", "edge_in", "autopilot", "encode", "put", "edge_out")
NO_GCS_INPUT = GcsInput((), False, HEALTHY_VEHICLE)  # a tick's input when the MAVLink input failed (a bug)
SENSOR_SAMPLES_KEPT = 8  # sensor samples kept for the next observation (2 in lockstep; more while none is observed)


@dataclass(frozen=True)
class AutopilotNodeSettings:
    state_timeout_s: float = 0.05  # real time: wall age of the latest state before commands stop
    lockstep_silence_s: float = 1.0  # lockstep: wall time without a tick before it is reported
    idle_service_s: float = 0.1  # without vehicle state: MAVLink serviced this often (wall) [s]
    local_link: bool = True  # lockstep, one vehicle: hand the ticks over the vehicle's local link (bus/local_link.py)


def first_tick_now(index: int, loop_tick: int, slots: int, another_starts: bool) -> bool:
    """Whether vehicle ``index`` of a process serving several, its state there, takes its first tick in tick
    ``loop_tick`` of the real-time loop. Its first tick waits for its slot (``index`` mod ``slots``, the position
    ratio), so that the vehicles' position ticks and the telemetry paced on them fall on different ticks, not all
    on every 5th (8 vehicles' position ticks at once overran the 2 ms period every 5th tick); and for a tick no
    other vehicle starts in (``another_starts``): a vehicle's first tick costs 3-10 times a later one (code and
    data not warm yet; two in one tick made the next start 1-2 ms late on a quiet machine). At most a tick per
    vehicle: 16 ms for 8."""
    return not another_starts and loop_tick % slots == index % slots


class Decided(NamedTuple):
    """A vehicle's tick up to its rotor command (:meth:`VehicleAutopilot.decide`), before it is put and reported."""

    sample: wire.StateSample
    result: TickOutput
    payload: bytes  # the ROTORS sample
    started: float  # perf_counter at the tick's start
    wall: float  # monotonic time of the tick


class VehicleAutopilot:
    """One vehicle's autopilot in the process: its core, edge, keys, failsafe state and recorder."""

    def __init__(self, autopilot: Autopilot, edge: MavlinkEdge | None, session, keys: VehicleKeys,
                 settings: AutopilotNodeSettings, *, batched: bool = False) -> None:
        """``batched``: in an autopilot process of several vehicles, whose node hands it its sensor samples
        (:meth:`sensors_arrived`) from the batches rather than its own key."""
        self.autopilot = autopilot
        self.edge = edge
        self.keys = keys
        self.instance = keys.instance
        self.settings = settings
        self._rotors_pub = session.declare_publisher(keys.rotors, express=True)
        self._disturbance_pub = session.declare_publisher(keys.disturbance)
        # battery, IMU, barometer; from the node's batches when batched, from the local link once it is up
        self._sensors = Receiver(session, keys.sensors) if not batched else None
        self._sensor_samples: list[bytes] = []  # arrived, not observed yet (_take_sensors)
        self._next_input: GcsInput | None = None  # the next tick's MAVLink input, served after this one (report)
        self.fleet_process: int | None = None  # batched: the vehicle process whose batch carried the latest state
        self._failure_pub = session.declare_publisher(keys.failure)
        self._failure_seq = 0
        self._failure_sent = -math.inf  # monotonic time of the latest FAILURE sample sent
        self._failure_resent = False  # said so in the log
        self.ticks = 0
        self.rejected = 0
        self.last: wire.StateSample | None = None
        self.last_received = 0.0  # monotonic time of the latest state
        self.last_answered = 0.0  # monotonic time the latest tick's work ended (a long tick is no silence)
        self.last_serviced = -math.inf  # monotonic time MAVLink was last served without a state
        self.state_lost = False
        self.state_losses = 0  # times the stale-state failsafe stopped the commands
        self.safe_output = False
        self.loop_load = 0.0  # compute time per tick / tick period, smoothed
        self._disturbance_seq = 0
        self.mavlink_input = False  # set by the receiver thread (through the node), cleared when served
        self.errors = 0  # exceptions caught around the tick (bugs); see _note_error
        self._errors_logged: set[tuple[str, type]] = set()
        self.recorder: FlightRecorder | None = None  # Rerun telemetry (--rerun), fed at the position rate
        self.flight_log: FlightLog | None = None  # the ULog per flight (SDLOG_MODE), fed at the position rate
        self.phases = NO_PHASES  # or a bus.tick_phases.TickPhases(LOCKSTEP_PHASES) (--stats)
        self.reply_link: LocalLinkClient | None = None  # the local link the state being answered came on (or zenoh)

    def close(self) -> None:
        if self._sensors is not None:
            self._sensors.close()

    # ---- vehicle state -------------------------------------------------------------------------

    def accept(self, payload: bytes) -> wire.StateSample | None:
        set_log_vehicle(self.instance)
        try:
            sample = wire.decode_state(payload)
        except wire.WireError as exc:
            self.rejected += 1
            log.warning("rejected a state sample (%s); keeping the last good state", exc)
            return None
        return self.accept_sample(sample)

    def accept_sample(self, sample: wire.StateSample) -> wire.StateSample:
        """A decoded state (from :meth:`accept`, or handed over as an object in one process: the same work without
        the bus, gcs_tools/bench/same_work.py): the vehicle's clock and failures looked at, kept as the latest."""
        previous = self.last
        if (previous is not None and not self.state_lost
                and 0.0 <= sample.time_s - previous.time_s <= self.settings.state_timeout_s):
            self.last = sample  # the next tick of a vehicle heard from: nothing to say or reset (most ticks)
            self.last_received = time.monotonic()
            if sample.motor_failure is not self._motor_failure_injected:
                self._send_motor_failure_again()
            return sample
        if previous is not None and sample.time_s < previous.time_s:
            log.warning("vehicle time went back from %.3f s to %.3f s: vehicle restarted, autopilot reset",
                        previous.time_s, sample.time_s)
            self.autopilot.vehicle_restarted()
            self._sensor_samples.clear()  # the old run's (its ticks are later than the new run's first)
            if self.edge is not None:
                self.edge.streams.restart()
        elif previous is not None and sample.time_s - previous.time_s > self.settings.state_timeout_s:
            log.warning("vehicle state resumed after a gap of %.3f s of vehicle time", sample.time_s - previous.time_s)
        if self.state_lost:
            self.state_lost = False
            log.info("vehicle state back at t = %.3f s: commanding", sample.time_s)
        if self.last is None and self.edge is not None:
            self.edge.parameters.forward_disturbance()  # the vehicle listens now
        self.last = sample
        self.last_received = time.monotonic()
        if sample.motor_failure is not self._motor_failure_injected:  # e.g. a new vehicle process
            self._send_motor_failure_again()
        return sample

    def lose_state(self, why: str) -> None:
        """No fresh state (``why`` says how old): stop commanding, said once."""
        set_log_vehicle(self.instance)
        if not self.state_lost:
            self.state_lost = True
            self.state_losses += 1
            log.warning("%s: not commanding", why)

    # ---- one tick ------------------------------------------------------------------------------

    def answer(self, sample: wire.StateSample, overruns: int = 0) -> None:
        """One tick on its own key: decided, the command put back where its state came from (the local link or
        ``quad/<i>/rotors``), then reported."""
        decided = self.decide(sample)
        self._put_rotors(decided.payload)
        self.phases.lap("put")
        self.report(decided, overruns)

    def decide(self, sample: wire.StateSample, encode: bool = True) -> Decided:
        """The tick up to the rotor command, all that the vehicle waits for: the injected sensor failures applied to
        the state, the autopilot's tick on it with the MAVLink input served after the previous tick (:meth:`report`;
        in a tick with none prepared, the first or the first after ticks without a state, served here), encoded
        (``encode`` False: not, the payload empty; the command handed over as an object in one process)."""
        set_log_vehicle(self.instance)
        started = time.perf_counter()
        edge = self.edge
        wall = time.monotonic()
        state, valid = sample.vehicle, True  # wire.decode_state refuses a state with a non-finite number
        gcs = None
        if edge is not None:
            state, valid = edge.apply_faults(state, sample.time_s, valid)  # it needs this state: in the tick
            gcs = self._next_input
            if gcs is None:
                gcs = self._serve_input(sample.time_s, wall)
            self._next_input = None
        inp = TickInput(state, sample.time_s, sample.on_ground, valid,
                        gcs.requests if gcs is not None else (), gcs.gcs_link_lost if gcs is not None else False,
                        gcs.health if gcs is not None else HEALTHY_VEHICLE)
        self.phases.lap("edge_in")
        try:
            result = self.autopilot.tick(inp)
        except Exception:  # a bug must not stop the loop: the safe command, said once per kind of error
            self._note_error("autopilot tick")
            result = self.autopilot.safe_output(inp)
        self._report_safe_output(result, sample.time_s)
        self.phases.lap("autopilot")
        payload = wire.encode_rotors(sample.seq, sample.time_s, result.rotor_speed_rad_s, result.safe_output) \
            if encode else b""
        self.phases.lap("encode")
        return Decided(sample, result, payload, started, wall)

    def report(self, decided: Decided, overruns: int = 0) -> None:
        """The tick after its command is on its way (in lockstep the vehicle steps meanwhile): at the position rate
        the vehicle observed (its sensors, rotor speeds, attitude and battery: health and failsafes, against the
        command before this one, which these rotor speeds answer); the MAVLink output; the recorder; the flight
        log; then the next tick's MAVLink input (:meth:`_serve_input`); the loop load.

        What the observation and the input decide (a failsafe's request, the health, a ground station's request
        or lost link) feeds the next tick: 2 ms after the state they were served at, on that state's time, the
        latest vehicle time there is (in real time the next state's is not known yet)."""
        set_log_vehicle(self.instance)
        sample, result, _, started, wall = decided
        edge = self.edge
        if edge is not None and self.ticks % self.autopilot.rates.attitude_ticks_per_position == 0:
            self._take_sensors(sample.seq)  # health at the position rate
            self._guarded("vehicle health", edge.observe_vehicle, sample.time_s, sample.vehicle,
                          sample.rotor_speed_rad_s)
        self.ticks += 1
        if edge is not None:
            try:  # as _guarded does, inline: once a tick
                edge.handle_output(wall, result, self.loop_load)
            except Exception:
                self._note_error("MAVLink output")
        recorder = self.recorder
        if recorder is not None:
            if result.events:
                recorder.events(sample.time_s, result.events)
            if self.ticks % self.autopilot.rates.attitude_ticks_per_position == 0:
                recorder.record(result.telemetry, overruns)
        flight_log = self.flight_log
        if flight_log is not None and self.ticks % self.autopilot.rates.attitude_ticks_per_position == 0:
            self._guarded("flight log", flight_log.record, result.telemetry, edge.sensors if edge is not None else None,
                          edge.battery.warning if edge is not None else 0)
        if edge is not None:
            self._next_input = self._serve_input(sample.time_s, time.monotonic())
        busy = (time.perf_counter() - started) / self.autopilot.rates.attitude_dt_s
        self.loop_load += 0.01 * (busy - self.loop_load)
        self.last_answered = time.monotonic()  # lockstep: the vehicle's next state is due from here, not before
        self.phases.lap("edge_out")

    def _serve_input(self, now_s: float, wall_s: float) -> GcsInput:
        """The MAVLink input for the next tick (``edge.handle_input``), at vehicle time ``now_s``."""
        self.mavlink_input = False  # served now
        try:  # as _guarded does, inline: once a tick
            return self.edge.handle_input(now_s, wall_s)
        except Exception:
            self._note_error("MAVLink input")
            return NO_GCS_INPUT

    def _put_rotors(self, payload: bytes) -> None:
        """The command back where its state came from: the local link, or zenoh (also if the link is lost: the
        vehicle then waits on zenoh)."""
        link = self.reply_link
        if link is not None:
            try:
                link.send(payload)
                return
            except LinkLostError:
                self.reply_link = None  # the node sees the loss at its next read and says so
        self._rotors_pub.put(payload)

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

    def serve_between_ticks(self) -> None:
        set_log_vehicle(self.instance)
        self.mavlink_input = False
        if self.edge is not None and self.last is not None:
            self._guarded("MAVLink between ticks", self.edge.service_input, self.last.time_s, time.monotonic(),
                          MAX_MESSAGES_BETWEEN_TICKS)

    def service_without_state(self) -> None:
        set_log_vehicle(self.instance)
        self.mavlink_input = False
        self.last_serviced = time.monotonic()
        self._next_input = None  # its requests are answered here: the next tick serves the input afresh
        self._guarded("MAVLink without vehicle state", self._service_without_state)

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

    def sensors_arrived(self, payload: bytes) -> None:
        """A sensor sample of the vehicle's (from a sensor batch, the local link or, in one process, the same work),
        kept until a position tick observes it (:meth:`_take_sensors`; the oldest dropped beyond
        ``SENSOR_SAMPLES_KEPT``, while no tick observes them)."""
        samples = self._sensor_samples
        if len(samples) >= SENSOR_SAMPLES_KEPT:
            del samples[0]
        samples.append(payload)

    def _take_sensors(self, seq: int) -> None:
        """The newest sensor sample of a vehicle tick before ``seq`` (the tick of the state observed) to the edge;
        those of ``seq`` or later kept for the next position tick.

        The vehicle sends a sensor tick's sample after that tick's state (sim/node.py
        ``SimulatedVehicle.before_command``), while the autopilot decides: it arrives in front of the next state on
        the local link, by chance before or after this observation on zenoh. Observing only earlier ticks' makes it
        the same on every path (local link, zenoh, sensor batches, real time, the same work): at a position tick,
        the sample of the vehicle's previous sensor tick (with both at 100 Hz in lockstep: the one sent a period
        ago)."""
        while self._sensors is not None and (payload := self._sensors.try_recv()) is not None:
            self.sensors_arrived(payload)
        samples = self._sensor_samples
        if not samples:
            return
        newest, newest_seq, kept = None, -1, []
        for payload in samples:
            at = wire.sample_seq(payload)
            if at is None:  # too short to have a tick
                self._reject_sensors(payload)
            elif at >= seq:
                kept.append(payload)
            elif at >= newest_seq:
                newest, newest_seq = payload, at
        self._sensor_samples = kept
        if newest is None:
            return
        try:
            self.edge.sensors = wire.decode_sensors(newest)
        except wire.WireError as exc:
            self.rejected += 1
            log.warning("rejected a sensor sample (%s); keeping the last good one", exc)

    def _reject_sensors(self, payload: bytes) -> None:
        try:
            wire.decode_sensors(payload)
        except wire.WireError as exc:
            self.rejected += 1
            log.warning("rejected a sensor sample (%s); keeping the last good one", exc)

    # ---- to the vehicle ------------------------------------------------------------------------

    @property
    def _motor_failure_injected(self) -> bool:
        return self.edge is not None and self.edge.failures.motor_thrust_factor != HEALTHY

    def send_motor_failure(self, thrust_factor: tuple[float, float, float, float], *, again: bool = False) -> None:
        """Injected motor failures (MAV_CMD_INJECT_FAILURE) to the vehicle, which applies them."""
        self._failure_seq += 1
        t = self.last.time_s if self.last is not None else 0.0
        self._failure_pub.put(wire.encode_failure(self._failure_seq, t, thrust_factor))
        self._failure_sent = time.monotonic()
        if not again:
            self._failure_resent = False
            log.warning("motor thrust factors sent to the vehicle: %s", thrust_factor)

    def _send_motor_failure_again(self) -> None:
        """The vehicle's state says it does not apply the injection held here (a restarted vehicle process, a
        sample lost before its subscriber was up): sent again, at most every MOTOR_FAILURE_RESEND_S of wall time
        (the states until it arrives still show the old factors), said once per injection."""
        if time.monotonic() - self._failure_sent < MOTOR_FAILURE_RESEND_S:
            return
        factors = self.edge.failures.motor_thrust_factor if self.edge is not None else HEALTHY
        if not self._failure_resent:
            log.warning("the vehicle's state says it does not apply the motor thrust factors %s held here: sent again",
                        factors)
            self._failure_resent = True
        self.send_motor_failure(factors, again=True)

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
        out = {"ticks": self.ticks, "rejected": self.rejected, "loop_load": self.loop_load, "errors": self.errors,
               "state_losses": self.state_losses}
        if self.edge is not None:
            out["mavlink"] = dataclasses.asdict(self.edge.links.stats)
        return out


def _import_planning() -> bool:
    """Lockstep plans a mission in the tick (fcu.core.navigator), and a first plan imports scipy.optimize (0.6 s;
    real time plans in fcu/planner.py's worker and never needs it here). Imported before the first lockstep answer,
    where the vehicle waits for every autopilot as long as it takes, not in a mission's first tick in flight,
    which the vehicle waits for at most lockstep_wait_s."""
    import scipy.optimize  # noqa: F401

    return True


class BusySignal:
    """Lockstep: a thread that tells the vehicles the loop is still at work (a BUSY sample every
    ``period_s`` while one piece of work, from the return of a read to the next read, lasts longer than that).

    The vehicle waits a bounded wall time for an answer (sim/node.py ``lockstep_wait_s``), so that a frozen or
    killed autopilot does not stop it; a tick that is merely long (a mission planned in it, a loaded machine)
    would then break lockstep's bit-for-bit flight. A frozen process sends nothing (its threads are stopped too),
    a killed one neither; a loop stuck for ``longest_s`` stops the signal. The thread wakes every ``period_s``
    only in lockstep (a real-time loop has no other Python thread working beside it)."""

    def __init__(self, send, period_s: float = BUSY_PERIOD_S, longest_s: float = BUSY_LONGEST_S) -> None:
        """``send()``: sends one BUSY (from this thread)."""
        self.working_since: float | None = None  # monotonic time the loop's current work began (None: in a read)
        self.sent = 0
        self._send = send
        self._period_s, self._longest_s = period_s, longest_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lockstep-busy", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            since = self.working_since
            if since is not None and self._period_s <= time.monotonic() - since <= self._longest_s:
                try:
                    self._send()
                    self.sent += 1
                except Exception:  # the link or session is closing: the loop says so itself
                    pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)


class AutopilotNode(SharesPhases):
    """The process's loop: every vehicle's autopilot on one thread, one state subscription for all."""

    def __init__(self, vehicles: list[VehicleAutopilot], session, settings: AutopilotNodeSettings,
                 stop: threading.Event) -> None:
        if not vehicles:
            raise ValueError("an autopilot process needs at least one vehicle")
        self.vehicles = vehicles
        self._by_instance = {v.instance: v for v in vehicles}
        self.settings = settings
        self.stop = stop
        self._session = session
        # One vehicle: its own key; several: every vehicle process's state batches (one channel, one blocking read),
        # the entries of vehicles not served here ignored, and their sensor batches.
        self._single = vehicles[0] if len(vehicles) == 1 else None
        self._single_state_key = vehicles[0].keys.state  # VehicleKeys formats its keys at each read
        self._states = Receiver(session, vehicles[0].keys.state if self._single else EVERY_STATE_BATCH)
        self._sensor_batches = Receiver(session, EVERY_SENSOR_BATCH) if self._single is None else None
        self._rotor_batches: dict[int, object] = {}  # vehicle process -> its rotor batch publisher
        self.batches_received = 0
        self.batches_sent = 0
        self.batches_rejected = 0  # state or sensor batches rejected whole
        self.ready = threading.Event()
        self.scheduler: DeadlineScheduler | None = None
        self._mavlink_input = threading.Event()  # some vehicle's receiver thread has input; cleared when served
        self._lockstep = True  # the clock mode of the latest sample (the receiver is woken for input in lockstep)
        self.ignored = 0  # state samples of vehicles this process does not serve
        self._phases = NO_PHASES
        self._next_housekeeping = 0.0
        self._link: LocalLinkClient | None = None  # lockstep, one vehicle: its local link, once connected
        self._link_pending = False  # connected, no state on it yet (the vehicle switches at its next tick)
        self._link_pending_until = 0.0  # monotonic time a pending link is given up
        self._next_link_try = 0.0  # monotonic time the vehicle's link may be looked for again
        self._link_failure: str | None = None  # why the latest look found no link (said once per reason)
        self.link_ticks = 0  # states answered over the local link
        self.link_spin: dict | None = None  # the spin figures of the last local link dropped
        self._planning_imported = False  # scipy.optimize, before the first lockstep answer (_import_planning)
        self._busy: BusySignal | None = None  # lockstep: started with the first lockstep state
        self._busy_pubs = [session.declare_publisher(v.keys.busy) for v in vehicles]  # each vehicle's quad/<i>/busy
        self.plans: VehiclePlans | None = None  # real time: mission paths planned off the loop (fcu/planner.py)

    @property
    def ticks(self) -> int:
        return sum(v.ticks for v in self.vehicles)

    @property
    def rejected(self) -> int:
        return sum(v.rejected for v in self.vehicles) + self.batches_rejected

    def wake(self, vehicle: VehicleAutopilot) -> None:
        """MAVLink input arrived for ``vehicle`` (its receiver thread): serve it now rather than at the next tick.
        Edge-triggered, so a flood wakes the loop once per service, not once per datagram."""
        vehicle.mavlink_input = True
        if not self._mavlink_input.is_set():
            self._mavlink_input.set()
            if self._lockstep:
                self._states.wake()
                if self._link is not None:
                    self._link.wake()

    def interrupt(self) -> None:
        """Wake a blocked read at once (on SIGINT/SIGTERM): the loop then sees ``stop`` and ends."""
        self._states.close()
        if self._sensor_batches is not None:
            self._sensor_batches.close()
        if self._link is not None:
            self._link.close()

    def run(self) -> None:
        self.ready.set()  # MAVLink is up before the vehicles: a ground station sees the autopilot at once
        try:
            while not self.stop.is_set():
                busy = self._busy
                if busy is not None:
                    busy.working_since = None
                received = self._next_states(self.settings.idle_service_s)
                if busy is not None:
                    busy.working_since = time.monotonic()
                if received:
                    self._lockstep = received[0][1].lockstep
                    if not self._lockstep:
                        if busy is not None:  # no other Python thread beside a real-time loop
                            busy.close()
                            self._busy = None
                        self._run_realtime()
                        continue
                    if busy is None:
                        self._busy = BusySignal(self._send_busy)
                    if not self._planning_imported:
                        self._planning_imported = _import_planning()
                    self._answer(received)
                    if self._link is None and self._single is not None and self.settings.local_link:
                        self._look_for_link()
                    if not self._mavlink_input.is_set() and time.monotonic() < self._next_housekeeping:
                        continue  # between answers only now and then: it looks at every vehicle
                self._housekeeping()
        finally:
            self.interrupt()
            if self._busy is not None:
                self._busy.close()
            for v in self.vehicles:
                v.close()

    # ---- vehicle state -------------------------------------------------------------------------

    def _next_states(self, timeout_s: float) -> list[tuple[VehicleAutopilot, wire.StateSample]]:
        """The next state sample (one vehicle: on zenoh or its local link) or batch (several), accepted: the
        vehicles to answer."""
        link = self._link  # only ever set for a single vehicle
        on_link = False
        if link is None:
            received = self._states.recv_keyed(timeout_s)
        else:  # the link; between its waits zenoh, where a state still comes at the hand-over
            if self._link_pending and time.monotonic() > self._link_pending_until:
                self._drop_link(f"the vehicle did not use it within {LINK_PENDING_S:g} s")
                self._next_link_try = time.monotonic() + LINK_RETRY_S
                return self._next_states(timeout_s)
            received = self._link_state(LINK_PENDING_WAIT_S if self._link_pending else timeout_s)
            on_link = received is not None
            if received is None:
                received = self._states.try_recv_keyed()
        if received is None:
            return []
        phases = self._phases
        if phases is not NO_PHASES:  # one vehicle: the state's tick, so both processes measure the same ticks
            phases.start(wire.sample_seq(received[1]) if self._single is not None else None)
        accepted = self._accept(*received)
        if self._single is not None:
            self._single.reply_link = link if on_link else None
        self._phases.lap("decode")
        return accepted

    def _accept(self, key: str, payload: bytes) -> list[tuple[VehicleAutopilot, wire.StateSample]]:
        single = self._single
        if single is not None:
            sample = single.accept(payload)
            return [(single, sample)] if sample is not None else []
        self._take_sensor_batches()  # the sensors the vehicle process put before these states
        self.batches_received += 1
        try:
            entries = wire.split_batch(wire.Kind.STATE_BATCH, payload)
            process = fleet_process(key)
        except (wire.WireError, ValueError) as exc:
            self.batches_rejected += 1
            log.warning("rejected a state batch on %s (%s); keeping the last good states", key, exc)
            return []
        accepted = []
        for instance, state in entries:
            vehicle = self._by_instance.get(instance)
            if vehicle is None:
                self.ignored += 1
                continue
            sample = vehicle.accept(state)
            if sample is not None:
                vehicle.fleet_process = process
                accepted.append((vehicle, sample))
        return accepted

    def _take_sensor_batches(self) -> None:
        while (payload := self._sensor_batches.try_recv()) is not None:
            try:
                entries = wire.split_batch(wire.Kind.SENSOR_BATCH, payload)
            except wire.WireError as exc:
                self.batches_rejected += 1
                log.warning("rejected a sensor batch (%s); keeping the last good sensors", exc)
                continue
            for instance, sensors in entries:
                vehicle = self._by_instance.get(instance)
                if vehicle is not None:
                    vehicle.sensors_arrived(sensors)  # observed at a later position tick (_take_sensors)

    # ---- the local link (lockstep, one vehicle) ------------------------------------------------

    def _link_state(self, timeout_s: float) -> tuple[str, bytes] | None:
        """The next state on the link; a sensor sample before it is kept for the vehicle (observed at a position
        tick after this state's: VehicleAutopilot._take_sensors)."""
        while True:
            try:
                payload = self._link.recv(timeout_s)
            except LinkLostError as exc:
                self._drop_link(str(exc))
                return None
            if payload is None:
                return None
            if len(payload) < 3 or payload[2] != SENSORS_KIND:
                break
            self._single.sensors_arrived(payload)
        self._link_pending = False
        self.link_ticks += 1
        return self._single_state_key, payload

    def _drop_link(self, why: str) -> None:
        set_log_vehicle(self._single.instance)
        log.warning("local link %s lost (%s): zenoh from now on", self._link.name, why)
        self.link_spin = self._link.spin_figures()
        self._link.close()
        self._link.drop()  # its socket closed now, not when the client is collected (a vehicle restarts often)
        self._link = self._single.reply_link = None
        self._link_pending = False
        self._next_link_try = 0.0  # a restarted vehicle offers a new one at once

    def _look_for_link(self) -> None:
        """Ask the vehicle for its local link (a zenoh query) and connect to it; any failure: zenoh as before,
        said once, looked for again after ``LINK_RETRY_S``."""
        now = time.monotonic()
        if now < self._next_link_try:
            return
        self._next_link_try = now + LINK_RETRY_S
        vehicle = self._single
        key = vehicle.keys.local_link
        try:
            offer = discover(self._session, key, timeout_s=0.2)
            name = reachable_name(offer) if offer is not None else None
            if name is None:
                self._link_unavailable("no local link offered" if offer is None else "the vehicle is on another host")
                return
            self._link = LocalLinkClient.connect(name, timeout_s=0.2)
        except (OSError, ValueError) as exc:
            self._link_unavailable(f"{type(exc).__name__}: {exc}")
            return
        self._link_pending = True
        self._link_pending_until = time.monotonic() + LINK_PENDING_S
        self._link_failure = None
        log.info("lockstep hand-over on the local link %s (unix socket; zenoh stays the fallback)", name)

    def _link_unavailable(self, why: str) -> None:
        if why != self._link_failure:
            self._link_failure = why
            log.info("lockstep over zenoh: %s", why)

    def _drain_states(self) -> None:
        while (received := self._states.try_recv_keyed()) is not None:
            self._accept(*received)

    def _answer(self, received: list[tuple[VehicleAutopilot, wire.StateSample]], overruns: int = 0) -> None:
        """Answer the vehicles: one alone on its own key; several with one rotor batch per vehicle process,
        put once every vehicle of it has its command, before any tick's MAVLink output."""
        if self._single is not None:
            for vehicle, sample in received:
                vehicle.answer(sample, overruns)
            return
        decided = [(vehicle, vehicle.decide(sample)) for vehicle, sample in received]
        by_process: dict[int, list[tuple[int, bytes]]] = {}
        for vehicle, d in decided:
            by_process.setdefault(vehicle.fleet_process, []).append((vehicle.instance, d.payload))
        for process, entries in by_process.items():
            self._rotor_batch(process).put(wire.encode_batch(wire.Kind.ROTOR_BATCH, entries))
            self.batches_sent += 1
        self._phases.lap("put")
        for vehicle, d in decided:
            vehicle.report(d, overruns)

    def _send_busy(self) -> None:
        """One BUSY to each vehicle served (the busy signal's thread): on zenoh, and on the local link if one is
        up (one vehicle)."""
        for vehicle, publisher in zip(self.vehicles, self._busy_pubs, strict=True):
            last = vehicle.last
            if last is None:
                continue  # not heard from yet: nothing to say it is busy with
            payload = wire.encode_busy(last.seq, last.time_s)
            link = self._link
            if link is not None:
                try:
                    link.send(payload)
                except LinkLostError:
                    pass  # the loop sees the loss at its next read
            publisher.put(payload)

    def _rotor_batch(self, process: int):
        publisher = self._rotor_batches.get(process)
        if publisher is None:
            publisher = self._rotor_batches[process] = self._session.declare_publisher(FleetKeys(process).rotors,
                                                                                       express=True)
        return publisher

    def _housekeeping(self) -> None:
        """Lockstep, between answers: a vehicle silent for ``lockstep_silence_s`` loses its state; MAVLink input
        is served between ticks; a vehicle without state is served every ``idle_service_s``."""
        now = time.monotonic()
        self._next_housekeeping = now + HOUSEKEEPING_PERIOD_S
        if self._mavlink_input.is_set():  # a clear takes the event's lock: only when set
            self._mavlink_input.clear()
        idle = self.settings.idle_service_s
        for v in self.vehicles:
            silent_s = now - max(v.last_received, v.last_answered)
            if v.last is not None and not v.state_lost and silent_s >= self.settings.lockstep_silence_s:
                v.lose_state(f"no vehicle state for {silent_s:.2f} s")
            if v.state_lost or v.last is None:
                if v.mavlink_input or now - v.last_serviced >= idle:
                    v.service_without_state()
            elif v.mavlink_input:
                v.serve_between_ticks()

    def _run_realtime(self) -> None:
        """One deadline scheduler for every vehicle; back to the event loop if a vehicle switches to lockstep."""
        # The tick phases (--stats) split a lockstep tick; in real time their dozen CPU-clock reads a vehicle-tick
        # (0.5-1 us each here, a system call) would only add to the ticks they measure.
        measured, self.phases = self.phases, NO_PHASES
        if self.plans is not None:
            self.plans.set_off_tick(True)
        # No other Python thread while the loop ticks: the flight logs written and the young collections run in the
        # loop's slack (a thread that takes the GIL in the loop's sends and is preempted holding it makes ticks
        # late: docs/field-notes.md, "Real-time loops: no other Python thread while the loop ticks (issue 15)").
        logs = [v.flight_log for v in self.vehicles if v.flight_log is not None]
        for flight_log in logs:
            flight_log.hand_to_loop()
        YOUNG_COLLECTIONS.by_loop = True
        try:
            with realtime_scheduling():  # SCHED_FIFO where permitted (bus.process); lockstep runs without
                self._realtime_loop([YOUNG_COLLECTIONS.idle, *(flight_log.write_some for flight_log in logs)])
        finally:
            YOUNG_COLLECTIONS.by_loop = False
            for flight_log in logs:
                flight_log.hand_to_thread()
            self.phases = measured
            if self.plans is not None:
                self.plans.set_off_tick(False)  # lockstep plans in the tick (a request still waiting too)

    def _realtime_loop(self, idle_work: list) -> None:
        period = self.vehicles[0].autopilot.rates.attitude_dt_s
        scheduler = self.scheduler = DeadlineScheduler(period)
        timeout = self.settings.state_timeout_s
        idle = self.settings.idle_service_s
        slots = self.vehicles[0].autopilot.rates.attitude_ticks_per_position  # several vehicles: first_tick_now
        answering: list[tuple[VehicleAutopilot, wire.StateSample]] = []
        self._prepare_realtime()
        plans = self.plans
        while not self.stop.is_set():
            if scheduler.wait(self._mavlink_input) is None:  # MAVLink input before the deadline
                for v in self.vehicles:
                    if v.mavlink_input:
                        v.serve_between_ticks()
                continue
            self._drain_states()
            if self._sensor_batches is not None:
                self._take_sensor_batches()
            now = time.monotonic()
            answering.clear()
            starting = False  # a vehicle's first tick is in this one
            for k, v in enumerate(self.vehicles):
                sample = v.last
                if sample is None:  # not heard yet: the MAVLink side only
                    if now - v.last_serviced >= idle:
                        v.service_without_state()
                    continue
                if sample.lockstep:
                    self._lockstep = True
                    return
                age = now - v.last_received
                if age > timeout:
                    v.lose_state(f"vehicle state {1000 * age:.0f} ms old")
                    if now - v.last_serviced >= idle:
                        v.service_without_state()
                    continue
                if v.ticks == 0 and len(self.vehicles) > 1:
                    if not first_tick_now(k, scheduler.ticks, slots, starting):
                        continue
                    starting = True
                answering.append((v, sample))
            self._answer(answering, scheduler.overruns)
            if plans is not None:  # after the commands are out: requests to the planner, its paths delivered
                plans.service()
            run_idle(idle_work, scheduler.next_deadline - IDLE_MARGIN_S)  # the slack, after the commands are out

    def _prepare_realtime(self) -> None:
        """Before the first deadline: the states queued since the first one (the vehicle process published while
        this one started: up to 1.5 ms of them were taken in the first tick), and the rotor batch publisher of
        every vehicle process heard from (declared in its first tick otherwise)."""
        self._drain_states()
        if self._sensor_batches is not None:
            self._take_sensor_batches()
        if self._single is None:
            for v in self.vehicles:
                if v.fleet_process is not None:
                    self._rotor_batch(v.fleet_process)

    def log_report(self) -> None:
        """The real-time loop's jitter so far, as a log line (from the main thread: bus.process.run_node)."""
        if self.scheduler is not None and not self._lockstep:
            log.info("real-time loop: %s", self.scheduler.report().line())

    def stats(self) -> dict:
        """Figures for a benchmark or a status report: the first vehicle's at the top (one vehicle: all of
        them), each vehicle's under ``vehicles``."""
        out = {**self.vehicles[0].stats(), "ticks": self.ticks, "rejected": self.rejected,
               "vehicles": {str(v.instance): v.stats() for v in self.vehicles}, "ignored": self.ignored,
               "busy_sent": self._busy.sent if self._busy is not None else 0,
               "lockstep_link": "local" if self.link_ticks else "zenoh", "local_link_ticks": self.link_ticks}
        spin = self._link.spin_figures() if self._link is not None else self.link_spin
        if spin is not None:
            out["local_link_spin"] = spin
        if self._single is None:
            out["fleet"] = {"batches_received": self.batches_received, "batches_sent": self.batches_sent,
                            "batches_rejected": self.batches_rejected}
        if self.scheduler is not None:
            out["realtime"] = dataclasses.asdict(self.scheduler.report())
        if self.plans is not None:
            out["mission_planner"] = self.plans.stats()
        if any(v.last is not None and v.last.lockstep for v in self.vehicles) and self.phases is not NO_PHASES:
            out["lockstep_phases"] = self.phases.report()
        return out
